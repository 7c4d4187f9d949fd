# GPU call B (probe, under 10 minutes): does XLA's autotuner make the compiles slow, and how
# fast is the 100-run study with 128 envs x 16 steps per run (12,800 worlds) and with fewer
# physics substeps? Cold compiles (no persistent cache). Everything lands in $OUT.
source scripts/gpu/setup.sh || exit 1
export BOTTLEFARM_JAX_CACHE=off
nowarp() { grep -v "import warp\|import mujoco_warp"; }
FAST="--xla_gpu_autotune_level=0"
XLA_FLAGS="$FAST" python3 -c "import jax.numpy as j; print('flags ok', (j.ones(3) @ j.ones(3)))" || FAST=""
echo "FAST=$FAST"
mkdir -p $OUT/noflag
OUT=$OUT/noflag timeout 90 python3 scripts/gpu/profile_variants.py 16384 env 2>&1 | nowarp
XLA_FLAGS="$FAST" timeout 120 python3 -m bottlefarm.cli bench env --batch-sizes 16384 --out $OUT/env16k.json 2>&1 | nowarp
XLA_FLAGS="$FAST" timeout 70 python3 scripts/gpu/profile_variants.py 16384 envit4 2>&1 | nowarp
small="--set ppo.n_envs=128 --set ppo.n_steps=16 --timesteps 28672 --no-sb3"
XLA_FLAGS="$FAST" timeout 150 python3 -m bottlefarm.cli bench farm --config configs/paper.yaml $small --out $OUT/farm_128x16.json 2>&1 | nowarp
XLA_FLAGS="$FAST" timeout 130 python3 -m bottlefarm.cli bench farm --config configs/paper.yaml $small --set env_overrides.timestep_s=0.008333333 --set env_overrides.n_substeps=12 --out $OUT/farm_128x16_dt120.json 2>&1 | nowarp
ls -la $OUT $OUT/noflag
