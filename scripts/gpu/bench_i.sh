# GPU call I (under 10 minutes, one H100): the 100-run DR study (configs/paper.yaml) cold with
# the persistent cache filling, cold again with XLA's parallel LLVM module compilation, then
# warm from the cache (a researcher's rerun); the no-DR `unscrew` study (paper_no_dr.yaml, the
# 30 s target) with its SB3 baseline; last the env at 32k worlds (one SVD per arm now).
source scripts/gpu/setup.sh || exit 1
PAR=--xla_gpu_enable_llvm_module_compilation_parallelism=true
XLA_FLAGS=$PAR python3 -c "import jax.numpy as j; j.ones(2).block_until_ready()" 2>/dev/null \
  || { echo "flag $PAR not accepted"; PAR=; }
export BOTTLEFARM_JAX_CACHE=$PWD/.cache/jax_gpu
rm -rf "$BOTTLEFARM_JAX_CACHE"
farm 170 paper farm_cold --no-sb3
[ -n "$PAR" ] && BOTTLEFARM_JAX_CACHE=off XLA_FLAGS=$PAR farm 170 paper farm_cold_par --no-sb3
farm 120 paper farm_warm --no-sb3
BOTTLEFARM_JAX_CACHE=off farm 160 paper_no_dr farm_unscrew --sb3-steps 2048
BOTTLEFARM_JAX_CACHE=off timeout 100 python3 -m bottlefarm.cli bench env --batch-sizes 32768 --out $OUT/env_32k.json 2>&1 | nowarp
ls -la $OUT
