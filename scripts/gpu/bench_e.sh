# GPU call E (under 10 minutes): the DR study (configs/paper.yaml) timed twice in fresh
# processes, cold and then with the persistent compilation cache warm (a researcher's rerun),
# then the no-DR study (configs/paper_no_dr.yaml, `unscrew`, 30 s target) trained for real
# with its SB3 baseline; that study comes back as $OUT/paper_no_dr.tgz (no state.npz).
source scripts/gpu/setup.sh || exit 1
export BOTTLEFARM_JAX_CACHE=$PWD/.cache/jax_gpu
rm -rf "$BOTTLEFARM_JAX_CACHE"
timeout 200 python3 -m bottlefarm.cli bench farm --config configs/paper.yaml --no-sb3 --out $OUT/farm_cold.json 2>&1 | nowarp
timeout 150 python3 -m bottlefarm.cli bench farm --config configs/paper.yaml --no-sb3 --out $OUT/farm_warm.json 2>&1 | nowarp
timeout 200 python3 -m bottlefarm.cli bench farm --config configs/paper_no_dr.yaml --sb3-steps 2048 --results-out results/paper_no_dr --out $OUT/farm_unscrew.json 2>&1 | nowarp | tr '\r' '\n' | tail -8
tar czf $OUT/paper_no_dr.tgz --exclude=state.npz results/paper_no_dr 2>/dev/null
ls -la $OUT
