# One GPU call (under 10 minutes): env benchmark, then the 100-run DR study (configs/paper.yaml)
# trained for real and timed, with the SB3 baseline on the machine's CPU cores; the study's
# metrics and checkpoints come back as $OUT/paper.tgz (without state.npz).
source scripts/gpu/setup.sh || exit 1
timeout ${ENV_S:-240} python3 -m bottlefarm.cli bench env --batch-sizes 16384 4096 32768 1024 --out $OUT/env.json 2>&1 | nowarp
timeout ${FARM_S:-330} python3 -m bottlefarm.cli bench farm --config configs/paper.yaml --results-out results/paper --out $OUT/farm.json 2>&1 | nowarp
tar czf $OUT/paper.tgz --exclude=state.npz results/paper 2>/dev/null
ls -la $OUT
