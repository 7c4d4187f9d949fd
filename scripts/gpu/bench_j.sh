# GPU call J (under 10 minutes, one H100): the kinematic no-DR study (configs/paper_kinematic.yaml,
# the `unscrew` 30 s target) cold with its SB3 baseline; then the DR study (configs/paper.yaml)
# cold under two XLA GEMM-autotuning settings, to see what the chunk's compile spends there.
source scripts/gpu/setup.sh || exit 1
nowarp() { grep -v "import warp\|import mujoco_warp"; }
export BOTTLEFARM_JAX_CACHE=off
farm() { timeout $1 python3 -m bottlefarm.cli bench farm --config configs/$2.yaml --out $OUT/$3.json "${@:4}" 2>&1 | nowarp | tr '\r' '\n' | grep -v "^ *[0-9]*%\|it/s" | tail -5; }
farm 200 paper_kinematic farm_kinematic --sb3-steps 2048
for F in --xla_gpu_autotune_level=0 --xla_gpu_enable_triton_gemm=false; do
  XLA_FLAGS=$F python3 -c "import jax.numpy as j; j.ones(2).block_until_ready()" >/dev/null 2>&1 || { echo "flag $F not accepted"; continue; }
  echo "== $F"; XLA_FLAGS=$F farm 150 paper farm_cold_${F#--xla_gpu_} --no-sb3
done
ls -la $OUT
