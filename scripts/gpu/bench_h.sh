# GPU call H (short; under 8 minutes): env bench at 16,384 worlds with the session-4 defaults
# (static bodies fused, solver tolerance 1e-6), the DR study (configs/paper.yaml, no result
# writes) with its SB3 baseline, then the 16k env bench of the session-3 model (unfused, 1e-8)
# as the same-card reference. Cold compiles. One JSON each under $OUT.
source scripts/gpu/setup.sh || exit 1
export BOTTLEFARM_JAX_CACHE=off
b() { name=$1; shift; timeout 110 python3 -m bottlefarm.cli bench env --batch-sizes 16384 --out $OUT/env_$name.json "$@" 2>&1 | nowarp | sed "s/^/$name /"; }
b s4
timeout 220 python3 -m bottlefarm.cli bench farm --config configs/paper.yaml --sb3-steps 2048 --out $OUT/farm.json 2>&1 | nowarp | tr '\r' '\n' | grep -v "step/s" | tail -20
b s3 --set fuse_static=false --set mjx_solver_tolerance=1e-8
ls -la $OUT
