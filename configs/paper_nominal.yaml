# The paper's training setting (no domain randomization) on the bottle-and-thread scene of
# paper.yaml: one thread pitch (PCO 1881's 2.7 mm per turn), one cap friction (0.3 N*m), the
# nominal grip (5 N*m) and ideal actuation, every episode. The no-DR baseline of the DR study:
# same scene, physics, PPO and budget as paper.yaml and paper_full_dr.yaml.
name: paper_nominal
env: unscrew_thread
env_overrides:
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
