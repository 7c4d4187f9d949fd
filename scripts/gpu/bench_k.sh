# GPU call K (H200 when no H100 comes; about 6 minutes): the kinematic no-DR study
# (configs/paper_kinematic.yaml) cold with its SB3 baseline, then the DR study (configs/paper.yaml)
# cold with the defaults and with XLA's GEMM autotuning off, same card, to see what the
# chunk's compile spends there.
source scripts/gpu/setup.sh || exit 1
export BOTTLEFARM_JAX_CACHE=off
farm 150 paper_kinematic farm_kinematic --sb3-steps 2048
farm 130 paper farm_cold --no-sb3
XLA_FLAGS=--xla_gpu_autotune_level=0 farm 130 paper farm_cold_autotune0 --no-sb3
ls -la $OUT
