"""bottlefarm: dual-arm (TIAGo++) bottle opening, from MJX training to a CPU full-task pipeline.

The subpackages live in the repository's top-level folders (`assets/`, `mjx_env/`, `train/`,
`deploy/`, `pipeline/`, `evaluation/`); `pyproject.toml` installs them as `bottlefarm.<name>`.
Run from a source tree without installing (`PYTHONPATH=<repo>`), the repository root joins this
package's path, so the same `bottlefarm.<name>` imports resolve to those folders.

Importing it sets two process-wide defaults before JAX and MuJoCo load (`mjx_env.xla.prepare_jax`):
an XLA CPU flag in `XLA_FLAGS` and `MUJOCO_GL=egl` where libEGL is installed; a value you set wins.
"""

from pathlib import Path as _Path

__version__ = "0.1.0"

_here = _Path(__file__).resolve().parent
if not (_here / "mjx_env").is_dir() and (_here.parent / "mjx_env" / "__init__.py").is_file():
    __path__.append(str(_here.parent))  # noqa: F821 (a package's own __path__)
del _Path, _here

# Before anything imports jax or mujoco: the XLA CPU flag without which vmapped MJX can hang, and
# the MUJOCO_GL default (mjx_env/xla.py); a warning, once, where jax came first.
from bottlefarm.mjx_env.xla import prepare_jax as _prepare_jax  # noqa: E402

_prepare_jax()
del _prepare_jax
