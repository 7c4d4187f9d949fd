# GPU call M (one H100, about 8 minutes): the farm's update as two programs (collect, learn;
# compiled at once) against session 6's one-scan chunk, both after the flat runs x envs step and
# with the carried packages byte-compiled at install. The DR study cold (own empty cache) with
# the SB3 baseline after it (16 processes and one alone, same machine), the same with the
# baseline code, the kinematic study cold with its SB3 baseline, the DR study cold again, the
# dynamic `unscrew` study cold. The baseline code (commit 3ec4171's packages and configs) is
# carried in .whl_gpu/base: `git archive 3ec4171 assets bottlefarm deploy evaluation mjx_env
# train configs | tar -x -C .whl_gpu/base`.
source scripts/gpu/setup.sh || exit 1
python3 -m compileall -q -j 0 .whl_gpu/base >/dev/null
cold() { BOTTLEFARM_JAX_CACHE=$PWD/.cache/$1 farm "${@:2}"; }  # cold NAME farm-args: own empty cache
base() { (cd .whl_gpu/base && PYTHONPATH="$OLDPWD/.site:$PWD" BOTTLEFARM_JAX_CACHE=$OLDPWD/.cache/$1 farm "${@:2}"); }  # the baseline code
cold dr1 200 paper farm_cold --sb3-steps 2048
base drb 120 paper farm_cold_base --no-sb3
cold kin 100 paper_kinematic farm_kinematic_cold --sb3-steps 2048
cold dr2 120 paper farm_cold_2 --no-sb3
cold nodr 90 paper_no_dr farm_no_dr_cold --no-sb3
ls -la $OUT
