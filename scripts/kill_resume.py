"""Kill `bottlefarm train` with SIGKILL at random moments, resume it each time, and check that the
finished sweep equals an uninterrupted one.

    python scripts/kill_resume.py --kills 24 --work /tmp/kill_resume

A tiny sweep (configs/quick.yaml, 2 runs, 8 chunks of one update) is trained once without
interruption (the reference), then again in another folder, killed and restarted with
`bottlefarm train ... --resume` (without --resume while no chunk has landed, as its message
says) until it finishes; a finished sweep is compared and, while kills remain, a new one
starts. Kill moments rotate over three kinds:

- `random`: uniformly within the reference run's wall time (imports, compile, chunks, writes);
- `append`: a few milliseconds after metrics.csv grows (the chunk's checkpoint and state writes);
- `tmp`: as soon as a temporary file of an atomic write (`*.tmp`) appears.

Each finished sweep must match the reference in metrics.csv (byte for byte: values and line
endings), every array of state.npz, every checkpoint (`params`/`best`, arrays and JSON),
status.json (but this call's timings) and the TensorBoard scalars of every run. All restarts
share one JAX compilation cache (`BOTTLEFARM_JAX_CACHE`), so each one recompiles nothing. Prints
and writes `<work>/summary.json`; exit status 0 when every sweep matched.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import random
import signal
import subprocess
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
SETS = ("n_runs=2", "total_timesteps=4096", "chunk_updates=1")  # 512 env steps per update: 8 chunks
MODES = ("random", "append", "tmp")


def train_command(out: pathlib.Path, sets=SETS) -> list[str]:
    """`bottlefarm train` of the tiny sweep into `out`, with --resume once a chunk has landed
    (state.npz); before that, `--resume` says to start again without it, which is what this does."""
    cmd = [sys.executable, "-m", "bottlefarm.cli", "train", "--config", str(ROOT / "configs/quick.yaml"),
           "--out", str(out), "--no-progress", *[x for s in sets for x in ("--set", s)]]
    return cmd + (["--resume"] if (out / "state.npz").exists() else [])


def _env(cache: pathlib.Path) -> dict[str, str]:
    return {**os.environ, "BOTTLEFARM_JAX_CACHE": str(cache), "PYTHONUNBUFFERED": "1"}


def _tmp_files(out: pathlib.Path) -> bool:
    return any(out.rglob("*.tmp")) if out.exists() else False


def _size(path: pathlib.Path) -> int:
    try:
        return path.stat().st_size
    except FileNotFoundError:
        return -1


def run_killed(out: pathlib.Path, cache: pathlib.Path, mode: str, window_s: float, rng: random.Random,
               sets=SETS, log=None) -> tuple[str, bool]:
    """Start training into `out` and SIGKILL it at a moment of kind `mode`; returns ('killed' or
    'finished' when it exited first, with rc 0) and whether it was started with --resume."""
    cmd = train_command(out, sets)
    proc = subprocess.Popen(cmd, env=_env(cache), stdout=subprocess.DEVNULL, stderr=log or subprocess.DEVNULL)
    t0 = time.monotonic()
    deadline = t0 + (rng.uniform(0.0, window_s) if mode == "random" else 10 * window_s)
    metrics_size = _size(out / "metrics.csv")
    fire_at = None
    while proc.poll() is None:
        now = time.monotonic()
        if mode == "append" and fire_at is None and _size(out / "metrics.csv") > metrics_size:
            fire_at = now + rng.uniform(0.0, 0.05)
        if mode == "tmp" and _tmp_files(out):
            fire_at = now
        if now >= deadline or (fire_at is not None and now >= fire_at):
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            return "killed", "--resume" in cmd
        time.sleep(0.001)
    if proc.returncode != 0:
        raise RuntimeError(f"train into {out} exited {proc.returncode} unkilled ({mode}); see its log")
    return "finished", "--resume" in cmd


def _npz(path: pathlib.Path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _same_npz(a: pathlib.Path, b: pathlib.Path) -> bool:
    x, y = _npz(a), _npz(b)
    return x.keys() == y.keys() and all(np.array_equal(x[k], y[k], equal_nan=True) and x[k].dtype == y[k].dtype
                                        for k in x)


def compare(ref: pathlib.Path, got: pathlib.Path) -> list[str]:
    """What differs between two finished sweep folders (empty: identical; see the module doc)."""
    sys.path.insert(0, str(ROOT))
    from tests.sweep_checks import read_scalars

    diffs = []
    if (ref / "metrics.csv").read_bytes() != (got / "metrics.csv").read_bytes():
        diffs.append("metrics.csv")
    if not _same_npz(ref / "state.npz", got / "state.npz"):
        diffs.append("state.npz")
    ref_ck = sorted(p.relative_to(ref) for p in (ref / "checkpoints").rglob("*") if p.is_file())
    got_ck = sorted(p.relative_to(got) for p in (got / "checkpoints").rglob("*") if p.is_file())
    if ref_ck != got_ck:
        diffs.append(f"checkpoint files {sorted(set(map(str, ref_ck)) ^ set(map(str, got_ck)))}")
    for rel in set(ref_ck) & set(got_ck):
        same = (_same_npz(ref / rel, got / rel) if rel.suffix == ".npz"
                else json.loads((ref / rel).read_text()) == json.loads((got / rel).read_text()))
        if not same:
            diffs.append(str(rel))
    status = [{k: v for k, v in json.loads((d / "status.json").read_text()).items() if k != "this_call"}
              for d in (ref, got)]
    if status[0] != status[1]:
        diffs.append("status.json")
    for run_dir in sorted((ref / "tb").iterdir()):
        if read_scalars(run_dir) != read_scalars(got / "tb" / run_dir.name):
            diffs.append(f"tb/{run_dir.name}")
    return diffs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--kills", type=int, default=24, help="SIGKILLs in all (default 24)")
    p.add_argument("--work", default="/tmp/kill_resume", help="folder for the sweeps and the compile cache")
    p.add_argument("--seed", type=int, default=0, help="seed of the kill moments")
    p.add_argument("--cache", default=None, help="JAX compilation cache folder (default <work>/jax-cache)")
    args = p.parse_args(argv)
    work = pathlib.Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    cache, rng = pathlib.Path(args.cache or work / "jax-cache"), random.Random(args.seed)
    ref = work / "reference"
    log = open(work / "train.log", "ab")
    if not (ref / "status.json").exists() or not json.loads((ref / "status.json").read_text()).get("done"):
        subprocess.run(train_command(ref), env=_env(cache), check=True, stdout=subprocess.DEVNULL, stderr=log)
    t0 = time.monotonic()  # a second uninterrupted run, with a warm cache: the window of `random`
    scratch = work / "timing"
    subprocess.run(train_command(scratch), env=_env(cache), check=True, stdout=subprocess.DEVNULL, stderr=log)
    window_s = time.monotonic() - t0
    sweeps, kills, resumes, by_mode = [], 0, 0, dict.fromkeys(MODES, 0)
    while kills < args.kills:
        out = work / f"killed_{len(sweeps):02d}"
        if out.exists():
            raise SystemExit(f"{out} exists: give a fresh --work folder")
        n_kills = 0
        while True:
            mode = MODES[kills % len(MODES)] if kills < args.kills else None
            if mode is None:  # the kills are spent: train to the end
                outcome, resumed = run_killed(out, cache, "random", float("inf"), rng, log=log)
            else:
                outcome, resumed = run_killed(out, cache, mode, window_s, rng, log=log)
            resumes += resumed
            if outcome == "finished":
                break
            kills, n_kills, by_mode[mode] = kills + 1, n_kills + 1, by_mode[mode] + 1
        diffs = compare(ref, out)
        sweeps.append({"folder": str(out), "kills": n_kills, "identical": not diffs, "differs": diffs})
        print(f"{out.name}: {n_kills} kills, " + ("identical" if not diffs else f"DIFFERS in {diffs}"), flush=True)
    summary = {"kills": kills, "resumes_with_resume_flag": resumes, "kills_by_mode": by_mode, "sweeps": sweeps,
               "identical_sweeps": sum(s["identical"] for s in sweeps), "restart_window_s": window_s}
    (work / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps({k: v for k, v in summary.items() if k != "sweeps"}, indent=2))
    return 0 if all(s["identical"] for s in sweeps) else 1


if __name__ == "__main__":
    raise SystemExit(main())
