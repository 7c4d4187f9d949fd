# The paper's study (Sec. 3.1): 100 PPO runs x 100k env steps, SB3 defaults with lr 1e-3 and
# gamma 0.99, here on the bottle-and-thread scene with domain randomization of the thread pitch
# (2 to 3.5 mm per turn) and the cap's hinge friction (0.1 to 0.6 N*m), redrawn every episode.
# 2048 samples per update from 128 envs x 16 steps, so one program steps 12,800 worlds at a time
# (16 envs x 128 steps would step only 1,600, too few to keep a GPU busy); 49 updates = 7 chunks
# of 7. Physics: 8 steps of 1/80 s per 0.1 s control step instead of the default 25 x 4 ms
# (a third of the cost per control step), with MuJoCo's implicitfast integrator (under Euler the
# arms' servos ring at that step) and the servo targets ramped from the previous command to the
# new one over the substeps, as a joint trajectory controller and the full task's unscrew stage
# move them: stepped targets clamp the servos at their effort limits, where MJX and CPU MuJoCo
# part, and the coarse step no longer follows the fine one (README, "Known limits").
name: paper
env: unscrew_thread
env_overrides:
  pitch_range_m_per_rad: [3.1831e-4, 5.5704e-4]   # 2.0 and 3.5 mm / (2 pi rad)
  friction_range_nm: [0.1, 0.6]
  timestep_s: 0.0125
  n_substeps: 8
  integrator: implicitfast   # the servos' damping implicit: Euler lets the arms ring at 1/80 s
  ctrl_ramp: true            # servo targets ramped over the substeps, as the full task moves them
n_runs: 100
seed: 0
total_timesteps: 100000
chunk_updates: 7
ppo:
  n_envs: 128
  n_steps: 16
  learning_rate: 1.0e-3
  gamma: 0.99
