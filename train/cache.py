"""The farm's program cache: its jitted programs traced and lowered once, kept as `jax.export`s.

JAX's persistent compilation cache (`BOTTLEFARM_JAX_CACHE`) skips a rerun's XLA compiles, but
every run still traces and lowers the init, `collect` and `learn` programs to StableHLO (the
Python work of the env step, the PPO update and MJX's solver). This cache keeps those lowered
programs: on a miss a program is traced, exported (`jax.export.export`) and its serialized
bytes written; on a hit they are read back and the program is the exported module called under
`jax.jit` (with the farm's shardings and donation), whose XLA compile then hits JAX's cache.
Both paths compile the same exported module, so a cold and a warm run run the same executable.

`jax.export` serializes a pytree structure only of registered node types, and the farm's
state holds flax, optax, brax and MJX dataclasses; so each program is exported flat (a list
of leaves in, a list out) and its output structure is pickled beside it (a `PyTreeDef`
pickles with its node types, which every process that loads it has imported).

Key (`program_key`): the contents of the project's Python files (every `*.py` of the
package's folders), the scene (`mujoco.mj_saveModel` bytes of the env's model), the sweep
fields that shape the programs (env and its overrides, PPO config, slots, whether runs carry
env params), the versions of jax, jaxlib, mujoco, mujoco-mjx, brax, flax, optax and numpy, and
the devices (platform, kind, count, processes); each program's entry adds its name and its
inputs' shapes, dtypes and shardings. Any change is another key: a miss, never a stale hit.

Folder: `$BOTTLEFARM_PROGRAM_CACHE`; unset, `<JAX's cache folder>_programs` beside JAX's
persistent cache when that is on (`JAX_COMPILATION_CACHE_DIR` / `jax_compilation_cache_dir`),
else off (without JAX's cache an exported program compiles in full anyway);
`BOTTLEFARM_PROGRAM_CACHE=off` turns it off.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import os
import pathlib
import pickle
import re
import tempfile
import threading
from collections.abc import Callable, Sequence
from typing import Any

import jax
from jax import export

ENV_VAR = "BOTTLEFARM_PROGRAM_CACHE"
OFF = ("", "off", "0", "false")
PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "optax", "numpy")
"""Distributions whose versions enter the key (a different version may trace otherwise)."""
SOURCE_FOLDERS = ("bottlefarm", "common", "assets", "mjx_env", "train")
"""The project's folders whose `*.py` files the programs are traced from."""
ROOT = pathlib.Path(__file__).resolve().parents[1]


def cache_folder() -> pathlib.Path | None:
    """The folder in use (see module docstring), or None when the cache is off."""
    value = os.environ.get(ENV_VAR)
    if value is not None:
        return None if value.strip().lower() in OFF else pathlib.Path(value).expanduser()
    jax_dir = jax.config.jax_compilation_cache_dir
    if not jax_dir:
        return None
    jax_dir = pathlib.Path(jax_dir).expanduser()
    return jax_dir.with_name(jax_dir.name + "_programs")


def source_digest(root: pathlib.Path | None = None, folders: Sequence[str] = SOURCE_FOLDERS) -> str:
    """sha256 over the relative paths and contents of every `*.py` under `folders` of `root`
    (default `ROOT`, the repository or installed package root)."""
    root = ROOT if root is None else root
    h = hashlib.sha256()
    for folder in folders:
        for path in sorted((root / folder).rglob("*.py")):
            h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def versions(packages: Sequence[str] = PACKAGES) -> dict[str, str]:
    """{distribution: version} ('absent' for one not installed)."""
    def version(name):
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            return "absent"
    return {name: version(name) for name in packages}


def devices_key(devices: Sequence[jax.Device]) -> dict[str, Any]:
    """What of the devices shapes a program: platform, kind and count, and the processes."""
    return {"platform": devices[0].platform, "kinds": sorted({d.device_kind for d in devices}),
            "count": len(devices), "processes": jax.process_count()}


def program_key(parts: dict[str, Any]) -> str:
    """sha256 of `parts` (each a str()-able value; dict order does not matter)."""
    return hashlib.sha256(repr(sorted((k, repr(v)) for k, v in parts.items())).encode()).hexdigest()


def _tree_signature(tree: Any) -> str:
    """The structure's repr without object addresses: MJX's static numpy fields show as
    `<... object at 0x...>`, which differ per process (their values are the scene's, in the key)."""
    return re.sub(r" at 0x[0-9a-fA-F]+", "", str(tree))


def _arg_signature(leaves: Sequence[Any]) -> str:
    return repr([(tuple(x.shape), str(x.dtype), str(getattr(x, "sharding", None))) for x in leaves])


class ProgramCache:
    """Exported programs under `folder/<key>/<name>-<inputs digest>.{exported,tree}`."""

    def __init__(self, folder: pathlib.Path, key: str):
        self.folder = pathlib.Path(folder) / key
        self.key = key
        self.hits: list[str] = []
        """Names of the programs this cache served from disk."""
        self.misses: list[str] = []
        """Names of the programs it traced and exported (then wrote)."""
        self._entries: dict[str, tuple[export.Exported, Any]] = {}
        self._lock = threading.Lock()

    def entry(self, name: str, fn: Callable, args: Sequence[Any], platform: str) -> tuple[export.Exported, Any]:
        """(Exported flat program, output PyTreeDef) of `fn(*args)` for `platform`: read from
        the folder, else exported (traced and lowered) and written. `args`: arrays or
        ShapeDtypeStructs (with their shardings), a pytree per argument."""
        leaves, in_tree = jax.tree_util.tree_flatten(tuple(args))
        signature = f"{_tree_signature(in_tree)}|{_arg_signature(leaves)}|{platform}"
        digest = hashlib.sha256(signature.encode()).hexdigest()[:16]
        stem = f"{name}-{digest}"
        with self._lock:
            if stem in self._entries:
                return self._entries[stem]
            exp_path, tree_path = self.folder / f"{stem}.exported", self.folder / f"{stem}.tree"
            if exp_path.is_file() and tree_path.is_file():
                entry = export.deserialize(bytearray(exp_path.read_bytes())), pickle.loads(tree_path.read_bytes())
                self.hits.append(name)
            else:
                out_tree = []

                def flat(*xs):
                    out = fn(*jax.tree_util.tree_unflatten(in_tree, xs))
                    out_leaves, tree = jax.tree_util.tree_flatten(out)
                    out_tree.append(tree)
                    return out_leaves

                exported = export.export(jax.jit(flat), platforms=[platform])(*leaves)
                entry = exported, out_tree[0]
                self.folder.mkdir(parents=True, exist_ok=True)
                _atomic_write(tree_path, pickle.dumps(out_tree[0]))
                _atomic_write(exp_path, bytes(exported.serialize()))  # last: it marks the entry complete
                self.misses.append(name)
            self._entries[stem] = entry
            return entry

    def out_shapes(self, name: str, fn: Callable, args: Sequence[Any], platform: str) -> Any:
        """`jax.eval_shape(fn, *args)` from the entry (no trace on a hit)."""
        exported, out_tree = self.entry(name, fn, args, platform)
        return jax.tree_util.tree_unflatten(out_tree, [jax.ShapeDtypeStruct(a.shape, a.dtype)
                                                       for a in exported.out_avals])

    def jitted(self, name: str, fn: Callable, args: Sequence[Any], platform: str, **jit_kwargs) -> Callable:
        """`jax.jit` of the exported `fn`, with `jit_kwargs` (out_shardings, donate_argnums):
        called with `args`' pytrees, returns `fn`'s."""
        exported, out_tree = self.entry(name, fn, args, platform)

        def call(*call_args):
            return jax.tree_util.tree_unflatten(out_tree, exported.call(*jax.tree_util.tree_leaves(call_args)))

        call.__name__ = name  # the jit's name in JAX's logs
        return jax.jit(call, **jit_kwargs)


def _atomic_write(path: pathlib.Path, data: bytes) -> None:
    """Write through a temporary file and rename, so a reader sees the whole file or none."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)
