# GPU call L (next session, one H100, about 7 minutes): the studies after session 5's compile
# cuts (reset without kinematics, IK Jacobians from the kinematics): the DR study
# (configs/paper.yaml) and the kinematic `unscrew` study (configs/paper_kinematic.yaml), each
# cold with the persistent cache filling and then warm (a rerun); where the kinematic cold
# start goes (scripts/gpu/profile_init.py); the env at 16k worlds with the same code.
source scripts/gpu/setup.sh || exit 1
export BOTTLEFARM_JAX_CACHE=$PWD/.cache/jax_gpu
rm -rf "$BOTTLEFARM_JAX_CACHE"
farm 100 paper_kinematic farm_kinematic_cold --no-sb3
farm 60 paper_kinematic farm_kinematic_warm --no-sb3
farm 150 paper farm_cold --no-sb3
farm 90 paper farm_warm --no-sb3
BOTTLEFARM_JAX_CACHE=off timeout 60 python3 scripts/gpu/profile_init.py configs/paper_kinematic.yaml 2>&1 | nowarp
BOTTLEFARM_JAX_CACHE=off timeout 90 python3 -m bottlefarm.cli bench env --batch-sizes 16384 --out $OUT/env_16k.json 2>&1 | nowarp
ls -la $OUT
