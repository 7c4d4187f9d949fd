# GPU call F (under 10 minutes): env bench at 16,384 worlds for four model/solver variants,
# cold compiles, all in one call so they share the card: the lean scene with static bodies
# fused (the default since session 4), the unfused lean scene (the layout before), and the
# fused scene with solver tolerance 1e-6 and with 4 solver iterations. One JSON per variant.
source scripts/gpu/setup.sh || exit 1
export BOTTLEFARM_JAX_CACHE=off
nowarp() { grep -v "import warp\|import mujoco_warp"; }
b() { name=$1; shift; timeout 135 python3 -m bottlefarm.cli bench env --batch-sizes 16384 --out $OUT/env_$name.json "$@" 2>&1 | nowarp | sed "s/^/$name /"; }
b fused
b unfused --set fuse_static=false
b tol6 --set mjx_solver_tolerance=1e-6
b it4 --set mjx_solver_iterations=4 --set mjx_ls_iterations=4
ls -la $OUT
