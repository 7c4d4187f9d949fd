# GPU call G (under 10 minutes): env bench at 16,384 worlds with the session-4 defaults (static
# bodies fused, solver tolerance 1e-6) and with the session-3 model (unfused, 1e-8) in the
# same call, then the DR study (configs/paper.yaml) trained for real with its SB3 baseline, cold
# compiles; the study comes back as $OUT/paper_s4.tgz (no state.npz).
source scripts/gpu/setup.sh || exit 1
export BOTTLEFARM_JAX_CACHE=off
b() { name=$1; shift; timeout 115 python3 -m bottlefarm.cli bench env --batch-sizes 16384 --out $OUT/env_$name.json "$@" 2>&1 | nowarp | sed "s/^/$name /"; }
b s4
b s3 --set fuse_static=false --set mjx_solver_tolerance=1e-8
timeout 320 python3 -m bottlefarm.cli bench farm --config configs/paper.yaml --sb3-steps 2048 --results-out results/paper_s4 --out $OUT/farm.json 2>&1 | nowarp | tr '\r' '\n' | grep -v "it/s\]$" | tail -25
tar czf $OUT/paper_s4.tgz --exclude=state.npz results/paper_s4 2>/dev/null
ls -la $OUT
