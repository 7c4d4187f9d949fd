# GPU call L (session 6, one H100, about 8 minutes): the studies after session 5's compile
# cuts (reset without kinematics) and session 6's (IK on the arm chains' FK, the wrist sensor
# once per control step, 4 solver iterations): the DR study (configs/paper.yaml) and the kinematic `unscrew` study
# (configs/paper_kinematic.yaml), each cold with the persistent cache filling and then warm (a
# rerun); where the kinematic and the DR start-up go (scripts/gpu/profile_init.py: trace apart
# from XLA's compile); both cold with LLVM at -O1; the DR study cold with autotuning off.
# Ran in session 6 on an H100 up to farm_warm (406 s: the session's device time ran out before
# the autotuning row); results/bench/farm_h100_s6_*.json, profile_init_h100_s6.json.
source scripts/gpu/setup.sh || exit 1
# Most wanted first (device time is short): both studies cold, the start-up splits, then warm.
export BOTTLEFARM_JAX_CACHE=$PWD/.cache/jax_gpu
rm -rf "$BOTTLEFARM_JAX_CACHE"
farm 150 paper farm_cold --no-sb3
# LLVM at -O1 instead of -O3 (on this 2-core CPU: quick.yaml 29.5 -> 23.0 s, training 7.7 -> 8.2 s).
O1=--xla_backend_optimization_level=1
BOTTLEFARM_JAX_CACHE=$PWD/.cache/o1 XLA_FLAGS=$O1 farm 150 paper farm_cold_o1 --no-sb3
farm 80 paper_kinematic farm_kinematic_cold --no-sb3
BOTTLEFARM_JAX_CACHE=$PWD/.cache/o1k XLA_FLAGS=$O1 farm 80 paper_kinematic farm_kinematic_cold_o1 --no-sb3
BOTTLEFARM_JAX_CACHE=off timeout 90 python3 scripts/gpu/profile_init.py configs/paper.yaml 2>&1 | nowarp
BOTTLEFARM_JAX_CACHE=off timeout 60 python3 scripts/gpu/profile_init.py configs/paper_kinematic.yaml 2>&1 | nowarp
farm 90 paper farm_warm --no-sb3
# The DR study cold once more with XLA's GPU autotuning off (its own empty cache): is autotuning
# a part of the cold compile? (Session 5's try of it ran on an H200, beside no same-card default.)
BOTTLEFARM_JAX_CACHE=$PWD/.cache/jax_gpu_at0 XLA_FLAGS=--xla_gpu_autotune_level=0 farm 130 paper farm_cold_autotune0 --no-sb3
ls -la $OUT
