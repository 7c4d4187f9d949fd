# GPU call N (one H100, about 4 minutes): the DR study cold with XLA's compile-time flags, GPU
# autotuning off and the compile thread count forced (each its own empty cache).
source scripts/gpu/setup.sh || exit 1
cold() { BOTTLEFARM_JAX_CACHE=$PWD/.cache/$1 farm "${@:2}"; }  # cold NAME farm-args: own empty cache
XLA_FLAGS=--xla_gpu_autotune_level=0 cold at0 110 paper farm_cold_autotune0 --no-sb3
XLA_FLAGS=--xla_gpu_force_compilation_parallelism=16 cold par 110 paper farm_cold_par16 --no-sb3
ls -la $OUT
