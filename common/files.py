"""Writing a file so that a reader, or a kill, sees its old content or its new one, never a part.
This module imports nothing beyond the standard library (the CPU pipeline writes through it too)."""

from __future__ import annotations

import os
import pathlib


def atomic_write_bytes(path: pathlib.Path, data: bytes) -> None:
    """Write `data` to `path` via a temporary file and `os.replace` (atomic on POSIX)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
