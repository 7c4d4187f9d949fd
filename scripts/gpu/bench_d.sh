# GPU call D (under 10 minutes; meant for an H100, the card the targets name): the env
# benchmark at 1k-32k worlds, cold compiles. Rows land in $OUT/env.json as they finish.
source scripts/gpu/setup.sh || exit 1
export BOTTLEFARM_JAX_CACHE=off
timeout 560 python3 -m bottlefarm.cli bench env --batch-sizes 16384 1024 4096 32768 --out $OUT/env.json 2>&1 | grep -v "import warp\|import mujoco_warp"
ls -la $OUT
