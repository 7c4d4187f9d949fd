# GPU call N (one H100, about 6 minutes): the DR chunk's compile and run time piece by piece
# (env step, rollout, learning; scripts/gpu/profile_chunk.py), then the DR study cold with XLA's
# compile-time flags, GPU autotuning off and the compile thread count forced (each its own
# empty cache).
source scripts/gpu/setup.sh || exit 1
BOTTLEFARM_JAX_CACHE=off timeout 200 python3 scripts/gpu/profile_chunk.py configs/paper.yaml $OUT/profile_chunk.json 2>&1 | nowarp
cold() { BOTTLEFARM_JAX_CACHE=$PWD/.cache/$1 farm "${@:2}"; }  # cold NAME farm-args: own empty cache
XLA_FLAGS=--xla_gpu_autotune_level=0 cold at0 110 paper farm_cold_autotune0 --no-sb3
XLA_FLAGS=--xla_gpu_force_compilation_parallelism=16 cold par 110 paper farm_cold_par16 --no-sb3
ls -la $OUT
