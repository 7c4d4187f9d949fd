# A CPU-sized sweep that clearly learns: kinematic unscrew (IK + FK, no dynamics), 8 runs x 20k
# env steps; 512 samples per update (8 envs x 64 steps), 4 epochs of 4 minibatches.
name: quick
env: unscrew
env_overrides:
  mode: kinematic
n_runs: 8
seed: 0
total_timesteps: 20480
chunk_updates: 4
ppo:
  n_envs: 8
  n_steps: 64
  n_epochs: 4
  batch_size: 128
  learning_rate: 1.0e-3
  gamma: 0.99
