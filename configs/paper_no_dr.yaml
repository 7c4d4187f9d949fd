# The paper's exact training setting (Fig. 9): no bottle model, nominal values, dynamic sim.
# 100 PPO runs x 100k env steps, SB3 defaults with lr 1e-3 and gamma 0.99.
# 2048 samples per update from 128 envs x 16 steps (12,800 worlds per rollout step, as
# paper.yaml). Physics stays at the default 25 x 4 ms: paper.yaml's coarser 12 x 1/120 s
# changes this scene's dynamics more than the thread scene's (full-action episodes get shorter).
name: paper_no_dr
env: unscrew
n_runs: 100
seed: 0
total_timesteps: 100000
chunk_updates: 7
ppo:
  n_envs: 128
  n_steps: 16
  learning_rate: 1.0e-3
  gamma: 0.99
