# paper.yaml's study with the rest of what a real TIAGo++ does differently drawn every episode
# too: the thread pitch (2 to 3.5 mm per turn) and cap friction (0.1 to 0.6 N*m) of paper.yaml,
# plus the torque the right gripper's hold transmits before the cap slips in it (0.3 to 1.5 N*m,
# around the real pads' 1.2 N*m; where it is below the cap's friction the cap slips: 9 of 80
# CPU-twin episodes of the opening action slipped more than 0.3 rad), the arm servos' stiffness (kp x 0.6 to 1.2), actuation latency (0 or 1 control step of
# 0.1 s), Gaussian noise on the action (std 0.02 in action units, 0.002 rad of the 0.1 rad step)
# and on the Eq. 3 observation (0.002, rotation entries and metres alike).
# Same scene, physics, PPO and budget as paper.yaml and paper_nominal.yaml.
name: paper_full_dr
env: unscrew_thread
env_overrides:
  pitch_range_m_per_rad: [3.1831e-4, 5.5704e-4]   # 2.0 and 3.5 mm / (2 pi rad)
  friction_range_nm: [0.1, 0.6]
  grip_torque_range_nm: [0.3, 1.5]
  servo_kp_scale_range: [0.6, 1.2]
  latency_steps_range: [0, 1]
  action_noise_std: 0.02
  obs_noise: 0.002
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
