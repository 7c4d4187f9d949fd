"""What a sweep writes under `results/<sweep>/`, and how it is read back.

    config.yaml            the fully resolved SweepConfig
    metrics.csv            one row per (run, update): run, update, env_steps, failed, SB3's keys
    tb/run_007/            TensorBoard events of run 7 under SB3's tags (`train.tb_log`)
    status.json            progress, failed_runs, timings (rewritten after every chunk)
    state.npz              the whole stacked TrainState (params, Adam, env state, keys) + progress
    checkpoints/run_007/   params.npz + params.json (latest), best.npz + best.json (best chunk)

Every file is written to a temporary name and renamed, so a kill leaves the previous version.
`state.npz` is the commit point of a chunk: `--resume` restarts from it and drops the rows of
`metrics.csv` beyond it.
"""

from __future__ import annotations

import csv
import io
import json
import os
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import numpy as np
from flax import traverse_util

from bottlefarm.common.files import atomic_write_bytes

FIRST_COLUMNS = ("run", "update", "env_steps", "failed")
# What `bottlefarm train --trainer brax` writes instead of metrics.csv and checkpoints/ (`train.brax_ppo`).
BRAX_STATUS = "brax_status.json"


def atomic_write_json(path: pathlib.Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2) + "\n").encode())


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return buf.getvalue()


# --- metrics.csv --------------------------------------------------------------------------------

def metric_rows(metrics: Mapping[str, np.ndarray], first_update: int, failed_at: np.ndarray):
    """Rows for one chunk: metrics[k] is [n_runs, n]; failed_at [n_runs] (-1: healthy)."""
    names = sorted(metrics)
    n_runs, n = np.asarray(metrics[names[0]]).shape
    for run in range(n_runs):
        for j in range(n):
            update = first_update + j + 1
            failed = int(0 <= failed_at[run] <= update)
            row = {"run": run, "update": update,
                   "env_steps": int(metrics["time/total_timesteps"][run, j]), "failed": failed}
            for name in names:
                value = float(metrics[name][run, j])
                row[name] = "nan" if failed or not np.isfinite(value) else repr(value)
            yield row


def append_metrics(path: pathlib.Path, rows: Sequence[dict]) -> None:
    """Append rows to metrics.csv (header on first write), flushed to disk; lines end in LF, as
    `truncate_metrics` rewrites them, so the file keeps one line ending through any resume.

    An existing file keeps its header: a sweep resumed by a version that logs other metrics
    goes on with the file's columns (a column the rows lack is written "nan", a column the file
    lacks is left out), so every line keeps the header's layout."""
    rows = list(rows)
    if not rows:
        return
    fields = list(rows[0])
    if path.exists() and path.stat().st_size:
        with open(path, newline="") as f:
            fields = next(csv.reader(f))
    new = not path.exists() or not path.stat().st_size
    with open(path, "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields, restval="nan", extrasaction="ignore", lineterminator="\n")
        if new:
            writer.writeheader()
        writer.writerows(rows)
        f.flush()
        os.fsync(f.fileno())


def truncate_metrics(path: pathlib.Path, max_update: int) -> None:
    """Drop rows of metrics.csv with update > max_update (a chunk lost to a kill), and a last
    line a kill tore mid-append (fewer fields than the header: it belongs to that chunk)."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        fields = reader.fieldnames
        rows = [r for r in reader if None not in r.values() and int(r["update"]) <= max_update]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_bytes(path, buf.getvalue().encode())


def read_metrics(path: str | pathlib.Path) -> dict[str, np.ndarray]:
    """metrics.csv as arrays [n_runs, n_updates] per column (rows sorted by run, update)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path} has no rows")
    runs = sorted({int(r["run"]) for r in rows})
    updates = sorted({int(r["update"]) for r in rows})
    out = {k: np.full((len(runs), len(updates)), np.nan) for k in rows[0]}
    r_index = {r: i for i, r in enumerate(runs)}
    u_index = {u: i for i, u in enumerate(updates)}
    for row in rows:
        i, j = r_index[int(row["run"])], u_index[int(row["update"])]
        for k, v in row.items():
            out[k][i, j] = float(v)
    return out


# --- checkpoints --------------------------------------------------------------------------------

def flat_params(params: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """Params -> {'mlp_extractor.policy_net.0.kernel': array, ...} (flax [in, out] kernels), the
    key names of a checkpoint's `.npz`."""
    return {k: np.asarray(v) for k, v in traverse_util.flatten_dict(params, sep=".").items()}


def unflat_params(flat: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Inverse of `flat_params`: the nested dict of NumPy arrays."""
    return traverse_util.unflatten_dict({k: np.asarray(v) for k, v in flat.items()}, sep=".")


def write_run_checkpoint(folder: pathlib.Path, stem: str, params: Mapping[str, Any],
                         meta: Mapping[str, Any]) -> None:
    """`<stem>.npz` (params) and `<stem>.json` (network config, env, DR, steps, sweep)."""
    atomic_write_bytes(folder / f"{stem}.npz", npz_bytes(flat_params(params)))
    atomic_write_json(folder / f"{stem}.json", dict(meta))


def load_run_checkpoint(folder: str | pathlib.Path, stem: str = "params"):
    """(params as nested dict of NumPy arrays, metadata dict) of one run's checkpoint."""
    folder = pathlib.Path(folder)
    with np.load(folder / f"{stem}.npz") as z:
        params = unflat_params({k: z[k] for k in z.files})
    return params, json.loads((folder / f"{stem}.json").read_text())


# --- the whole stacked state --------------------------------------------------------------------

def save_state(path: pathlib.Path, state: Any, progress: Mapping[str, np.ndarray]) -> None:
    """Leaves of the host TrainState [S, ...] in flatten order, plus `progress` arrays.

    A leaf that is all zeros is stored as its shape alone (`zero_XXXXX`): env states hold many
    such arrays (see `Farm.host_state`), and at 12,800 worlds the state is hundreds of MB."""
    arrays = {}
    for i, x in enumerate(jax.tree_util.tree_leaves(state)):
        x = np.asarray(x)
        if x.size and not x.any():
            arrays[f"zero_{i:05d}"] = np.asarray(x.shape, np.int64)
        else:
            arrays[f"leaf_{i:05d}"] = x
    arrays.update({f"progress_{k}": np.asarray(v) for k, v in progress.items()})
    atomic_write_bytes(path, npz_bytes(arrays))


def load_state(path: pathlib.Path, shapes: Any) -> tuple[Any, dict[str, np.ndarray]]:
    """Inverse of `save_state` against `shapes` (the TrainState as ShapeDtypeStructs)."""
    leaves, treedef = jax.tree_util.tree_flatten(shapes)
    with np.load(path) as z:
        saved = {int(k[5:]): k for k in z.files if k.startswith(("leaf_", "zero_"))}
        if sorted(saved) != list(range(len(leaves))):
            raise ValueError(f"{path} holds {len(saved)} arrays, this sweep's state has "
                             f"{len(leaves)}: it was written by a different env or PPO config")
        arrays = []
        for i, want in enumerate(leaves):
            name = saved[i]
            if name.startswith("zero_"):
                shape = tuple(int(n) for n in z[name])
                x = np.zeros(shape, want.dtype)
            else:
                x = z[name]
            if x.shape != tuple(want.shape) or x.dtype != want.dtype:
                raise ValueError(f"{path}: {name} is {x.dtype}{list(x.shape)}, expected "
                                 f"{want.dtype}{list(want.shape)}: a different sweep shape")
            arrays.append(x)
        progress = {k[len("progress_"):]: z[k] for k in z.files if k.startswith("progress_")}
    return jax.tree_util.tree_unflatten(treedef, arrays), progress
