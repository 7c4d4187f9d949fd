# GPU call L (session 6, one H100, about 7 minutes): the studies after session 5's compile
# cuts (reset without kinematics) and session 6's IK on the arm chains' FK: the DR study
# (configs/paper.yaml) and the kinematic `unscrew` study (configs/paper_kinematic.yaml), each
# cold with the persistent cache filling and then warm (a rerun); where the kinematic cold
# start and the DR one go (scripts/gpu/profile_init.py: trace apart from XLA's compile).
source scripts/gpu/setup.sh || exit 1
export BOTTLEFARM_JAX_CACHE=$PWD/.cache/jax_gpu
rm -rf "$BOTTLEFARM_JAX_CACHE"
farm 100 paper_kinematic farm_kinematic_cold --no-sb3
farm 60 paper_kinematic farm_kinematic_warm --no-sb3
farm 150 paper farm_cold --no-sb3
farm 90 paper farm_warm --no-sb3
BOTTLEFARM_JAX_CACHE=off timeout 60 python3 scripts/gpu/profile_init.py configs/paper_kinematic.yaml 2>&1 | nowarp
BOTTLEFARM_JAX_CACHE=off timeout 90 python3 scripts/gpu/profile_init.py configs/paper.yaml 2>&1 | nowarp
ls -la $OUT
