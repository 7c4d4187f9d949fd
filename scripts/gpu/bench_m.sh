# GPU call M (one H100, about 8 minutes): the studies after the flat runs x envs step
# (train.rollout.flat_runs_step) and with the carried packages byte-compiled at install: the DR
# study cold twice (each its own empty cache: is 90 s met by a first process too?), the first
# with the SB3 baseline after it (16 processes and one alone, same machine), the kinematic study
# cold with its SB3 baseline, the dynamic `unscrew` study cold, then the DR start-up split.
# Compile-time flags (autotuning off, compile thread count) are call N (bench_n.sh).
source scripts/gpu/setup.sh || exit 1
cold() { BOTTLEFARM_JAX_CACHE=$PWD/.cache/$1 farm "${@:2}"; }  # cold NAME farm-args: own empty cache
cold dr1 200 paper farm_cold
cold dr2 120 paper farm_cold_2 --no-sb3
cold kin 110 paper_kinematic farm_kinematic_cold
cold nodr 90 paper_no_dr farm_no_dr_cold --no-sb3
BOTTLEFARM_JAX_CACHE=off timeout 60 python3 scripts/gpu/profile_init.py configs/paper.yaml 2>&1 | nowarp
ls -la $OUT
