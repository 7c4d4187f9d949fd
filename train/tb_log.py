"""TensorBoard event files of a sweep, one folder per run, under stable-baselines3's tags.

    results/<sweep>/tb/run_007/events.out.tfevents.<time>.<host>.updates_000015

Each run's scalars are written with SB3's tags (`rollout/ep_rew_mean`, `train/approx_kl`, ...:
the metrics.csv column names, which are SB3's logger keys) at step = the run's env timesteps
(`time/total_timesteps`, SB3's `num_timesteps`), so `tensorboard --logdir results/` overlays the
farm's runs with SB3 runs of one's own. The keys SB3 keeps out of TensorBoard
(`time/total_timesteps`, `time/episodes`, `train/n_updates`) are left out here too, and so are
NaN values (an update before any episode ended, a failed run's updates): SB3 records no value
there.

Every chunk adds one event file per run holding that chunk's updates; its name ends in
`.updates_<first update>`. `--resume` deletes the files of chunks beyond `state.npz` (a chunk
whose state never landed), so no update is written twice; a sweep folder without a `tb/`
folder gets one from its metrics.csv.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import math
import pathlib
import re
import sys
from collections.abc import Iterable, Mapping
from typing import Any

NOT_IN_TENSORBOARD = ("run", "update", "env_steps", "failed", "time/total_timesteps",
                      "time/episodes", "train/n_updates")
"""metrics.csv columns that are no TensorBoard scalar (bookkeeping, or SB3's exclude="tensorboard")."""

_SUFFIX = re.compile(r"\.updates_(\d+)$")


UNUSED_BY_TENSORBOARDX = ("torch", "boto3", "google.cloud.storage")
"""Modules tensorboardX imports where installed but the farm never needs: torch (to accept torch
tensors; the farm logs Python floats), boto3 and google-cloud-storage (for s3:// and gs://
log folders; the farm writes a local folder)."""


def tensorboardx() -> Any:
    """The `tensorboardX` module, imported without the modules of `UNUSED_BY_TENSORBOARDX` that
    are not loaded yet.

    tensorboardX's writer imports torch whenever it is installed (SB3 installs it), and its
    record writer boto3 and google-cloud-storage, so a training process would load those
    libraries (torch alone is hundreds of MB) for nothing. While tensorboardX imports,
    `sys.modules[name] = None` makes each such `import` fail as if the module were absent (the
    case tensorboardX handles); the entries are removed afterwards, so a later import works as
    usual.
    """
    if "tensorboardX" not in sys.modules:
        blocked = [name for name in UNUSED_BY_TENSORBOARDX if name not in sys.modules]
        for name in blocked:
            sys.modules[name] = None  # type: ignore[assignment]
        try:
            import tensorboardX
        finally:
            for name in blocked:
                del sys.modules[name]
    import tensorboardX
    import tensorboardX.proto.summary_pb2

    return tensorboardX


def run_folder(tb_dir: pathlib.Path, run: int) -> pathlib.Path:
    """`tb/run_007/`: one TensorBoard run per farm run, named like its checkpoint folder."""
    return pathlib.Path(tb_dir) / f"run_{run:03d}"


def write_rows(tb_dir: pathlib.Path, rows: Iterable[Mapping[str, object]]) -> None:
    """Write metrics.csv rows (dicts of column -> value, as `results.metric_rows` yields or
    `csv.DictReader` reads) as scalars: one new event file per run, named after its first update.

    Through `tensorboardX.FileWriter` (what `SummaryWriter` writes with), one event per update
    holding all its scalars: `SummaryWriter.add_scalar` makes one event per scalar, and a chunk
    of a 100-run sweep has ten thousand of them. TensorBoard reads both alike."""
    tbx = tensorboardx()
    summary = tbx.proto.summary_pb2.Summary
    by_run: dict[int, list[Mapping[str, object]]] = {}
    for row in rows:
        by_run.setdefault(int(row["run"]), []).append(row)

    def write(run_rows: list[Mapping[str, object]]) -> None:
        run, first = int(run_rows[0]["run"]), min(int(r["update"]) for r in run_rows)
        writer = tbx.FileWriter(str(run_folder(tb_dir, run)), filename_suffix=f".updates_{first:06d}")
        try:
            for row in sorted(run_rows, key=lambda r: int(r["update"])):
                values = [summary.Value(tag=tag, simple_value=float(raw)) for tag, raw in row.items()
                          if tag not in NOT_IN_TENSORBOARD and math.isfinite(float(raw))]
                if values:
                    writer.add_summary(summary(value=values), global_step=int(row["env_steps"]))
        finally:
            writer.close()

    # A few threads at once, as each writer fsyncs its file when it opens and closes.
    with cf.ThreadPoolExecutor(max_workers=max(1, min(8, len(by_run)))) as pool:
        list(pool.map(write, by_run.values()))  # list(): re-raise a failed write


def drop_after(tb_dir: pathlib.Path, max_update: int) -> None:
    """Delete the event files whose first update is beyond `max_update` (chunks lost to a kill)."""
    for path in pathlib.Path(tb_dir).glob("run_*/events.out.tfevents.*"):
        match = _SUFFIX.search(path.name)
        if match and int(match.group(1)) > max_update:
            path.unlink()


def rebuild(folder: pathlib.Path, max_update: int) -> None:
    """Make `folder/tb/` hold exactly the updates 1..max_update of `folder/metrics.csv`: drop the
    files of later chunks, or write every row where the sweep has no `tb/` folder yet."""
    tb_dir = pathlib.Path(folder) / "tb"
    if tb_dir.is_dir():
        drop_after(tb_dir, max_update)
        return
    path = pathlib.Path(folder) / "metrics.csv"
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if int(r["update"]) <= max_update]
    write_rows(tb_dir, rows)
