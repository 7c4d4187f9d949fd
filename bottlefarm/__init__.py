"""bottlefarm: dual-arm (TIAGo++) bottle opening, from MJX training to a CPU full-task pipeline.

The subpackages live in the repository's top-level folders (`assets/`, `mjx_env/`, `train/`,
`deploy/`, `pipeline/`, `evaluation/`); `pyproject.toml` installs them as `bottlefarm.<name>`.
Run from a source tree without installing (`PYTHONPATH=<repo>`), the repository root joins this
package's path, so the same `bottlefarm.<name>` imports resolve to those folders.
"""

from pathlib import Path as _Path

__version__ = "0.1.0"

_here = _Path(__file__).resolve().parent
if not (_here / "mjx_env").is_dir() and (_here.parent / "mjx_env" / "__init__.py").is_file():
    __path__.append(str(_here.parent))  # noqa: F821 (a package's own __path__)
del _Path, _here
