"""Checks of a sweep folder before `--resume` builds an env or compiles: `check_resume_folder`.

A resume reads `state.npz` (the commit point of the last chunk), `status.json` (progress and
timings) and `metrics.csv` (one row per run and update). Every write is atomic (temporary file,
then rename) except the appended metrics rows, so a kill can tear only the last line of
`metrics.csv` (no newline at its end), and that line belongs to the chunk that never reached
`state.npz`, which `--resume` drops. Anything else that does not parse was damaged outside the
farm: the check refuses it with a `ResumeError` naming the file and what to do. NumPy only.
"""

from __future__ import annotations

import csv
import io
import json
import pathlib
import zipfile

import numpy as np

from bottlefarm.common.errors import UserError

FIRST_COLUMNS = ("run", "update", "env_steps", "failed")  # train.results.FIRST_COLUMNS, without JAX


class ResumeError(UserError, RuntimeError):
    """The output folder and the request (fresh run or --resume) do not fit together, or a file
    that `--resume` reads is damaged; the message names the file and what to do."""


def check_resume_folder(out: str | pathlib.Path) -> None:
    """Raise a `ResumeError` if `out/state.npz`, `out/status.json` or `out/metrics.csv` cannot be
    read back (a missing status.json or metrics.csv is fine: both are rebuilt)."""
    out = pathlib.Path(out)
    check_state_file(out / "state.npz")
    if (out / "status.json").exists():
        check_status_file(out / "status.json")
    if (out / "metrics.csv").exists():
        check_metrics_file(out / "metrics.csv")


def _damaged(path: pathlib.Path, why: str, fix: str) -> ResumeError:
    return ResumeError(f"--resume: {path} is damaged ({why}); {fix}")


def check_state_file(path: pathlib.Path) -> None:
    """Every array of state.npz reads back (zip CRCs included) without pickles, and the progress
    counter is there."""
    fix = (f"the farm writes it atomically, so it was changed outside training: put back a good "
           f"copy of {path.name}, or train again into a new folder (--out)")
    if not path.is_file():
        raise ResumeError(f"--resume: no {path}; start the sweep without --resume")
    try:
        with np.load(path, allow_pickle=False) as z:
            names = list(z.files)
            for name in names:
                z[name]
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as e:
        raise _damaged(path, f"{type(e).__name__}: {e}", fix) from None
    if "progress_updates_done" not in names or not any(n.startswith(("leaf_", "zero_")) for n in names):
        raise _damaged(path, "it holds no training state (no progress_updates_done or leaf_* arrays)", fix)


def check_status_file(path: pathlib.Path) -> None:
    """status.json is a JSON object with an integer `updates_done`."""
    fix = (f"delete {path.name} and resume again (state.npz holds the progress; status.json is "
           f"rewritten after the next chunk)")
    try:
        status = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise _damaged(path, f"not JSON: {e}", fix) from None
    if not isinstance(status, dict) or not isinstance(status.get("updates_done", 0), int):
        raise _damaged(path, "not an object with an integer updates_done", fix)


def check_metrics_file(path: pathlib.Path) -> None:
    """metrics.csv has the farm's header and, in every line but a torn last one (a kill during
    the append), integer run/update/env_steps/failed and float values."""
    fix = (f"put back a good copy of {path.name}, or train again into a new folder (--out); "
           f"deleting it loses the curves of the chunks before")
    try:
        text = path.read_bytes().decode()
    except (OSError, UnicodeDecodeError) as e:
        raise _damaged(path, f"unreadable: {e}", fix) from None
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith(("\n", "\r")):
        lines = lines[:-1]  # torn by a kill mid-append: beyond state.npz, dropped by --resume
    rows = list(csv.reader(io.StringIO("".join(lines))))
    if not rows:
        return
    header = rows[0]
    if tuple(header[:len(FIRST_COLUMNS)]) != FIRST_COLUMNS:
        raise _damaged(path, f"its header starts {header[:len(FIRST_COLUMNS)]}, not {list(FIRST_COLUMNS)}", fix)
    for number, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise _damaged(path, f"line {number} has {len(row)} fields, the header {len(header)}", fix)
        try:
            for v in row[:len(FIRST_COLUMNS)]:
                int(v)
            for v in row[len(FIRST_COLUMNS):]:
                float(v)
        except ValueError as e:
            raise _damaged(path, f"line {number}: {e}", fix) from None
