# Source from the repo root before running the benchmarks from a source tree:
#   source scripts/gpu/setup.sh
# Puts the source tree on the path (bottlefarm/__init__.py resolves bottlefarm.<folder> from it),
# installs wheels from .whl_gpu/ into .site/ where that folder exists (for a GPU host with CUDA jax
# preinstalled and no package index), points the project at .robotdata/ where it exists, and
# defines `nowarp` and `card`. An installed checkout (`pip install -e .`) needs none of the
# wheels: the function and the path are then all this adds.
#
# .whl_gpu/ (optional): `pip download --no-deps --only-binary=:all: --python-version 3.12
#   --platform manylinux_2_28_x86_64 ...` of mujoco, mujoco-mjx, brax, flax, optax, stable-baselines3,
#   gymnasium and their pure-Python dependencies (`pip install -e . --dry-run --report` lists them).
# .robotdata/ (optional): example-robot-data/robots/tiago_description/robots/tiago_dual.urdf copied
#   from a venv's cmeel.prefix/share (the MJX scenes load no meshes).
if [ -d .whl_gpu ] && ls .whl_gpu/*.whl >/dev/null 2>&1; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
    --target "$PWD/.site" .whl_gpu/*.whl || return 1
  # Bytecode at install, as a plain `pip install` does: otherwise the first process compiles it
  # on import and its start-up is slower than every later process's.
  python3 -m compileall -q -j 0 "$PWD/.site" >/dev/null
fi
python3 -m compileall -q -j 0 assets bench bottlefarm deploy evaluation mjx_env pipeline train >/dev/null
export PYTHONPATH="$PWD/.site:$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
[ -d .robotdata ] && export BOTTLEFARM_ROBOT_DATA="$PWD/.robotdata"
# mujoco.mjx's own import lines about its optional Warp backend, dropped from the output.
nowarp() { grep --line-buffered -v "import warp\|import mujoco_warp"; }
# card: the accelerator's short name for file names, e.g. h100, h200, h100x2 (two cards), cpu.
card() {
  local names n
  names=$(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null)
  if [ -z "$names" ]; then
    names=$(python3 -c "import jax; d = jax.devices(); print('\n'.join(x.device_kind for x in d))" 2>/dev/null)
  fi
  n=$(printf '%s\n' "$names" | grep -c .)
  names=$(printf '%s\n' "$names" | head -1 | tr 'A-Z' 'a-z' | sed 's/^nvidia //')
  names=$(printf '%s\n' "$names" | grep -o '^[a-z]*[0-9]*' | head -1)
  [ -z "$names" ] && names=cpu
  if [ "$n" -gt 1 ]; then echo "${names}x$n"; else echo "$names"; fi
}
