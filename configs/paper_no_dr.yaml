# The paper's exact training setting (Fig. 9): no bottle model, nominal values, dynamic sim.
# 100 PPO runs x 100k env steps, SB3 defaults with lr 1e-3 and gamma 0.99.
# 2048 samples per update from 128 envs x 16 steps (12,800 worlds per rollout step, as
# paper.yaml). Physics: 10 steps of 1/100 s per 0.1 s control step under implicitfast, the servo
# targets ramped over the substeps (as paper.yaml): it follows 25 x 4 ms within 0.01 rad and
# MJX the CPU twin within 0.002 rad over 50 steps. paper.yaml's 8 x 1/80 s is too coarse for
# this scene (the arms alone, without the bottle's and cap's constraints: MJX and the twin part).
name: paper_no_dr
env: unscrew
env_overrides:
  timestep_s: 0.01
  n_substeps: 10
  integrator: implicitfast
  ctrl_ramp: true
n_runs: 100
seed: 0
total_timesteps: 100000
chunk_updates: 7
ppo:
  n_envs: 128
  n_steps: 16
  learning_rate: 1.0e-3
  gamma: 0.99
