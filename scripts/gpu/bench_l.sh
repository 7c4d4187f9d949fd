# GPU call L (next session, one H100, about 7 minutes): where the cold start of the kinematic
# and the DR study goes (scripts/gpu/profile_init.py, no compile thread), then the DR study cold
# with XLA's GEMM autotuning off against the defaults in the same call.
source scripts/gpu/setup.sh || exit 1
nowarp() { grep -v "import warp\|import mujoco_warp"; }
export BOTTLEFARM_JAX_CACHE=off
timeout 120 python3 scripts/gpu/profile_init.py configs/paper_kinematic.yaml 2>&1 | nowarp
timeout 150 python3 scripts/gpu/profile_init.py configs/paper.yaml 2>&1 | nowarp
farm() { timeout $1 python3 -m bottlefarm.cli bench farm --config configs/$2.yaml --out $OUT/$3.json "${@:4}" 2>&1 | nowarp | tr '\r' '\n' | grep -v "^ *[0-9]*%\|it/s" | tail -3; }
farm 150 paper farm_cold --no-sb3
XLA_FLAGS=--xla_gpu_autotune_level=0 farm 150 paper farm_cold_autotune0 --no-sb3
ls -la $OUT
