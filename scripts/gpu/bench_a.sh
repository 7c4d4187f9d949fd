# GPU call A: env benchmark at 1k-32k worlds, the full-robot scene at 16k for comparison, then
# the no-DR study (unscrew) trained for real; results tarred into $OUT.
source scripts/gpu/setup.sh || exit 1
timeout 300 python3 -m bottlefarm.cli bench env --batch-sizes 1024 4096 16384 32768 --out $OUT/env.json 2>&1 | grep -v "warp"
timeout 100 python3 -m bottlefarm.cli bench env --batch-sizes 16384 --set lean_scene=false --out $OUT/env_full_robot.json 2>&1 | grep -v "warp"
timeout ${FARM_S:-170} python3 -m bottlefarm.cli bench farm --config configs/paper_no_dr.yaml --results-out results/paper_no_dr --no-sb3 --out $OUT/farm_unscrew.json 2>&1 | grep -v "warp"
tar czf $OUT/paper_no_dr.tgz results/paper_no_dr 2>/dev/null
ls -la $OUT
