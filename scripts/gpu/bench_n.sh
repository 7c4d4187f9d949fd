# GPU call N (one H100, about 8 minutes, after call M on the same machine): the DR update's
# compile and run time piece by piece (env step, rollout, learning, the farm's two programs;
# scripts/gpu/profile_chunk.py), the kinematic study cold with the baseline code (.whl_gpu/base,
# see bench_m.sh), then the DR study cold with XLA's GPU autotuning off and with the compile
# thread count forced and with while loops in CUDA graphs (each its own empty cache).
source scripts/gpu/setup.sh || exit 1
python3 -m compileall -q -j 0 .whl_gpu/base >/dev/null
cold() { BOTTLEFARM_JAX_CACHE=$PWD/.cache/$1 farm "${@:2}"; }  # cold NAME farm-args: own empty cache
base() { (cd .whl_gpu/base && PYTHONPATH="$OLDPWD/.site:$PWD" BOTTLEFARM_JAX_CACHE=$OLDPWD/.cache/$1 farm "${@:2}"); }  # the baseline code
BOTTLEFARM_JAX_CACHE=off timeout 200 python3 scripts/gpu/profile_chunk.py configs/paper.yaml $OUT/profile_chunk.json 2>&1 | nowarp
base kinb 60 paper_kinematic farm_kinematic_cold_base --no-sb3
XLA_FLAGS=--xla_gpu_autotune_level=0 cold at0 110 paper farm_cold_autotune0 --no-sb3
XLA_FLAGS=--xla_gpu_force_compilation_parallelism=16 cold par 110 paper farm_cold_par16 --no-sb3
# Training-speed probe: MJX's Newton loop as CUDA-graph while nodes (the physics is ~80 % of the
# DR training and its many small kernels may be launch-bound).
XLA_FLAGS=--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL cold cb 110 paper farm_cold_cmdbuf --no-sb3
ls -la $OUT
