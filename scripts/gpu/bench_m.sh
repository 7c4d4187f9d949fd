# GPU call M (next session, one H100, about 8 minutes): the studies after the flat runs x envs
# step (train.rollout.flat_runs_step) and with the carried packages byte-compiled at install:
# the DR study cold twice (each its own empty cache: is 90 s met by a first process too?), the
# kinematic and the dynamic `unscrew` studies cold, the DR start-up split, then the DR study cold
# with XLA's GPU autotuning off and with the compile thread count forced (compile-time flags;
# the last rows may meet the 600 s limit).
source scripts/gpu/setup.sh || exit 1
cold() { BOTTLEFARM_JAX_CACHE=$PWD/.cache/$1 farm "${@:2}"; }  # cold NAME farm-args: own empty cache
cold dr1 120 paper farm_cold --no-sb3
cold dr2 120 paper farm_cold_2 --no-sb3
cold kin 45 paper_kinematic farm_kinematic_cold --no-sb3
cold nodr 90 paper_no_dr farm_no_dr_cold --no-sb3
BOTTLEFARM_JAX_CACHE=off timeout 60 python3 scripts/gpu/profile_init.py configs/paper.yaml 2>&1 | nowarp
XLA_FLAGS=--xla_gpu_autotune_level=0 cold at0 110 paper farm_cold_autotune0 --no-sb3
XLA_FLAGS=--xla_gpu_force_compilation_parallelism=16 cold par 110 paper farm_cold_par16 --no-sb3
ls -la $OUT
