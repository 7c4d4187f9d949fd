# Source on a GPU machine (CUDA jax preinstalled, Python 3.12, no network) from the repo root:
# installs the carried wheels into .site and points the project at the carried robot data.
#
# Build both here first (git-ignored):
#   .whl_gpu/   `pip download --no-deps --only-binary=:all: --python-version 3.12
#               --platform manylinux_2_28_x86_64 ...` of mujoco, mujoco-core, mujoco-mjx, brax,
#               flax, optax, jaxopt, ml_collections, etils, absl-py, trimesh, glfw, pyopengl,
#               tensorboardx, protobuf, msgpack, rich, markdown-it-py, mdurl, pygments, humanize,
#               treescope, simplejson, zipp, fsspec, aiofiles, prometheus-client,
#               stable-baselines3==2.9.2, gymnasium==1.4.0, cloudpickle, farama-notifications,
#               pyyaml, tqdm (about 27 MB; not tensorstore/orbax/uvloop: too big, unused)
#   .robotdata/example-robot-data/robots/tiago_description/robots/tiago_dual.urdf
#               copied from the venv's cmeel.prefix/share (the MJX scenes load no meshes)
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
  --target "$PWD/.site" .whl_gpu/*.whl || return 1
# Bytecode now, as a plain `pip install` does: with `--no-compile` alone the first process of a
# call compiles it on import, most likely why session 6's first process built its env in 9.1 s
# and the next ones in 4.8-5.2 s.
python3 -m compileall -q -j 0 "$PWD/.site" assets bottlefarm deploy evaluation mjx_env train >/dev/null
export PYTHONPATH="$PWD/.site:$PWD" BOTTLEFARM_ROBOT_DATA="$PWD/.robotdata" PYTHONUNBUFFERED=1
export MUJOCO_GL="${MUJOCO_GL:-glfw}"  # no EGL loaders there; the MJX work renders nothing
export OUT="${OUT:-$PWD/results/gpu}"
mkdir -p "$OUT" && OUT="$(cd "$OUT" && pwd)"  # absolute: some calls run commands from subfolders
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
# mujoco.mjx's own import lines about its optional Warp backend, dropped from the calls' output.
nowarp() { grep -v "import warp\|import mujoco_warp"; }
# farm TIMEOUT CONFIG NAME [bench farm flags]: `bench farm` of configs/CONFIG.yaml into
# $OUT/NAME.json under a timeout, its last summary lines kept (no progress bar).
farm() { timeout $1 python3 -m bottlefarm.cli bench farm --config configs/$2.yaml --out $OUT/$3.json "${@:4}" 2>&1 | nowarp | tr '\r' '\n' | grep -v "^ *[0-9]*%\|it/s" | tail -6; }
