# GPU call C (under 10 minutes): compile with and without XLA's autotuner, the 16k env row, then
# the 100-run DR study as configs/paper.yaml now sets it (128 envs x 16 steps per run, 1/120 s
# x 12 physics steps per control step) trained for real and timed, with the SB3 baseline on
# the machine's cores. Cold compiles. The study comes back as $OUT/paper.tgz (no state.npz).
source scripts/gpu/setup.sh || exit 1
export BOTTLEFARM_JAX_CACHE=off
FAST="--xla_gpu_autotune_level=0"
XLA_FLAGS="$FAST" python3 -c "import jax.numpy as j; print('flags ok', (j.ones(3) @ j.ones(3)))" || FAST=""
echo "FAST=$FAST"
mkdir -p $OUT/noflag
OUT=$OUT/noflag timeout 80 python3 scripts/gpu/profile_variants.py 16384 env 2>&1 | nowarp
XLA_FLAGS="$FAST" timeout 100 python3 -m bottlefarm.cli bench env --batch-sizes 16384 --out $OUT/env16k.json 2>&1 | nowarp
XLA_FLAGS="$FAST" timeout ${FARM_S:-330} python3 -m bottlefarm.cli bench farm --config configs/paper.yaml --sb3-steps 2048 --results-out results/paper --out $OUT/farm.json 2>&1 | nowarp | tr '\r' '\n' | grep -v "^paper: *[0-9]*%.*it/s\]$" | tail -40
tar czf $OUT/paper.tgz --exclude=state.npz results/paper 2>/dev/null
XLA_FLAGS="$FAST" timeout 60 python3 scripts/gpu/profile_variants.py 16384 envit4 2>&1 | nowarp
ls -la $OUT $OUT/noflag
