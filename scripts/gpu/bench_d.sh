# GPU call D (under 10 minutes; meant for an H100, the card the targets name): the env
# benchmark at 16k, 1k, 4k and 32k worlds with the defaults (fused lean scene, tolerance 1e-6),
# then the pre-session-4 model (unfused, tolerance 1e-8) at 16k as the same-card reference.
# Cold compiles; rows land in $OUT/env.json and $OUT/env_s3.json as they finish.
source scripts/gpu/setup.sh || exit 1
export BOTTLEFARM_JAX_CACHE=off
timeout 380 python3 -m bottlefarm.cli bench env --batch-sizes 16384 1024 4096 32768 --out $OUT/env.json 2>&1 | nowarp
timeout 150 python3 -m bottlefarm.cli bench env --batch-sizes 16384 --out $OUT/env_s3.json \
  --set fuse_static=false --set mjx_solver_tolerance=1e-8 2>&1 | nowarp
ls -la $OUT
