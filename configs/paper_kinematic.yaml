# The paper's training setting (Sec. 3.1, Fig. 9) with ideal arm tracking: no bottle model,
# nominal values, and `unscrew`'s kinematic mode (each control step applies the IK result and
# reads the grippers' poses by forward kinematics; no physics), as the paper's agent learned
# "the increments needed to achieve the rotation". Much cheaper than paper_no_dr.yaml's
# dynamics; a full-action episode takes pi / 0.2 rad = 16 control steps.
# 100 PPO runs x 100k env steps, SB3 defaults with lr 1e-3 and gamma 0.99; 2048 samples per
# update from 128 envs x 16 steps (12,800 worlds per rollout step); 49 updates = 7 chunks of 7.
name: paper_kinematic
env: unscrew
env_overrides:
  mode: kinematic
n_runs: 100
seed: 0
total_timesteps: 100000
chunk_updates: 7
ppo:
  n_envs: 128
  n_steps: 16
  learning_rate: 1.0e-3
  gamma: 0.99
