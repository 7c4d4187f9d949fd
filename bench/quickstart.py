"""`bottlefarm bench quickstart`: the quickstart from cold, timed over several runs.

Each run is a fresh `bottlefarm quickstart` process with empty caches (JAX's compilation cache
and the project's program cache in new temporary folders) and its own output folder, so nothing
carries from one run to the next but the operating system's file cache. Per run: the wall-clock
from process start to exit (`wall_s`, what a user waits for), the CPU seconds of the process and
its children (`cpu_s`), the quickstart's own step times (its summary.json's `step_s`), the
seconds a fixed pure-Python loop took just before (`probe_s`, to compare runs of different
hours), and what else the machine did meanwhile (from /proc/stat, on Linux): the CPU seconds of
every other process (`other_cpu_s`) and those the hypervisor gave to other guests (`steal_s`).
A run where those two together exceed `max_other` per second of wall-clock (default 0.1: a tenth
of one core) is marked `busy`; the summary (`median_wall_s`, `min_wall_s`, `max_wall_s`) is over
the quiet runs when there are any.

With `tests=True` the default suite (`bash scripts/test.sh`, the README's test command) is timed
once after the quickstarts: its wall-clock, exit status and pytest's last line ("277 passed ...").
Writes JSON (default `results/bench/quickstart_cpu.json`). A quickstart that refuses its input
(exit status 2, e.g. a bad `--set`) stops the benchmark with its one-line error; one that fails
otherwise stops it with its output.
"""

from __future__ import annotations

import datetime
import json
import os
import pathlib
import platform
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any

REPO = pathlib.Path(__file__).resolve().parent.parent


def cpu_model() -> str:
    """The CPU's model name ('AMD EPYC 7B13'), or the platform's processor string."""
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _cpu_ticks() -> tuple[float, float] | None:
    """Machine-wide (busy, stolen) CPU seconds so far, from /proc/stat; None off Linux."""
    try:
        fields = pathlib.Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
    except OSError:
        return None
    # user nice system idle iowait irq softirq steal (guest time is inside user already)
    user, nice, system, _idle, _iowait, irq, softirq, steal = (int(v) for v in fields[:8])
    hz = os.sysconf("SC_CLK_TCK")
    return (user + nice + system + irq + softirq) / hz, steal / hz


def probe_s(n: int = 2_000_000) -> float:
    """Seconds of a fixed pure-Python loop: the CPU's speed at this moment, for context."""
    t0 = time.perf_counter()
    acc = 0
    for i in range(n):
        acc += i * i % 7
    return time.perf_counter() - t0


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _command() -> list[str]:
    """This environment's `bottlefarm` program (beside its interpreter); failing that, this
    interpreter running the CLI as the program does."""
    exe = pathlib.Path(sys.executable).parent / "bottlefarm"
    if exe.is_file():
        return [str(exe)]
    return [sys.executable, "-c", "from bottlefarm.cli import entry; entry()"]


def time_quickstart(args: list[str], work: pathlib.Path, index: int) -> dict[str, Any]:
    """One cold quickstart in a fresh process; its timings, or its exit status and output tail."""
    run_dir = work / f"run_{index}"
    env = {**os.environ, "BOTTLEFARM_JAX_CACHE": str(run_dir / "jax_cache"),
           "BOTTLEFARM_PROGRAM_CACHE": str(run_dir / "program_cache")}
    out = run_dir / "quickstart"
    probe = probe_s()
    cpu0, ticks0 = _children_cpu_s(), _cpu_ticks()
    t0 = time.perf_counter()
    proc = subprocess.run([*_command(), "quickstart", "--out", str(out), *args], env=env,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    cpu, ticks1 = _children_cpu_s() - cpu0, _cpu_ticks()
    row: dict[str, Any] = {"wall_s": wall, "cpu_s": cpu, "returncode": proc.returncode,
                           "other_cpu_s": None, "steal_s": None, "probe_s": probe}
    if ticks0 is not None and ticks1 is not None:
        row["other_cpu_s"] = max(0.0, ticks1[0] - ticks0[0] - cpu)
        row["steal_s"] = ticks1[1] - ticks0[1]
    if proc.returncode != 0:
        row["output_tail"] = (proc.stdout + proc.stderr)[-2000:]
        return row
    summary = json.loads((out / "summary.json").read_text())
    row |= {"device": summary.get("device"), "inside_wall_s": summary["wall_s"], "step_s": summary["step_s"],
            "pipeline_successes": summary.get("pipeline_successes")}
    shutil.rmtree(run_dir, ignore_errors=True)
    return row


def time_tests() -> dict[str, Any]:
    """The default suite, as the README runs it: wall-clock, exit status, pytest's last line."""
    t0 = time.perf_counter()
    proc = subprocess.run(["bash", str(REPO / "scripts" / "test.sh")], cwd=REPO,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    lines = [ln for ln in proc.stdout.splitlines() if re.search(r"\d+ (passed|failed)", ln)]
    return {"wall_s": wall, "returncode": proc.returncode,
            "result": lines[-1].strip("= ") if lines else (proc.stdout + proc.stderr)[-500:]}


def main(runs: int = 3, args: list[str] | None = None, max_other: float = 0.1, tests: bool = False,
         out: str = "results/bench/quickstart_cpu.json") -> dict[str, Any]:
    """Time `runs` cold quickstarts (and the suite with `tests`); write and return the JSON."""
    if runs < 1:
        raise ValueError(f"runs must be at least 1, got {runs}")
    if tests and not (REPO / "tests").is_dir():
        raise ValueError(f"tests: no test suite at {REPO / 'tests'}; time it from a source checkout "
                         "installed with the test extra (pip install -e \".[test]\")")
    args = list(args or [])
    rows = []
    with tempfile.TemporaryDirectory(prefix="bottlefarm_bench_qs_") as tmp:
        for i in range(runs):
            row = time_quickstart(args, pathlib.Path(tmp), i)
            other = (row["other_cpu_s"] or 0.0) + (row["steal_s"] or 0.0)
            row["busy"] = other > max_other * row["wall_s"]
            rows.append(row)
            if row["returncode"] == 2:  # the quickstart refused an input (its one-line error)
                lines = [ln for ln in row["output_tail"].splitlines() if ln.strip()]
                raise ValueError(f"the quickstart refused its input: {lines[-1] if lines else '?'}")
            if row["returncode"] != 0:
                print(row["output_tail"], file=sys.stderr)
                raise RuntimeError(f"quickstart run {i} exited with status {row['returncode']}; "
                                   "its output is above")
            print(f"quickstart {i + 1}/{runs}: {row['wall_s']:.1f} s wall, {row['cpu_s']:.0f} CPU s, "
                  f"others {other:.1f} CPU s{' (busy)' if row['busy'] else ''}", flush=True)
    quiet = [r["wall_s"] for r in rows if not r["busy"]] or [r["wall_s"] for r in rows]
    result: dict[str, Any] = {
        "benchmark": "quickstart", "command": " ".join(["bottlefarm", "quickstart", *args]),
        "date": datetime.date.today().isoformat(), "host": platform.node(), "cpu": cpu_model(),
        "cpu_count": os.cpu_count(), "python": platform.python_version(), "max_other": max_other,
        "runs": rows, "quiet_runs": sum(not r["busy"] for r in rows),
        "median_wall_s": statistics.median(quiet), "min_wall_s": min(quiet), "max_wall_s": max(quiet),
    }
    path = pathlib.Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))  # kept if the suite's timing is interrupted
    print(f"quickstart: median {result['median_wall_s']:.1f} s over {result['quiet_runs'] or runs} "
          f"{'quiet ' if result['quiet_runs'] else ''}runs", flush=True)
    if tests:
        print("test suite: bash scripts/test.sh", flush=True)
        result["tests"] = time_tests()
        print(f"  {result['tests']['wall_s']:.0f} s: {result['tests']['result']}", flush=True)
        path.write_text(json.dumps(result, indent=2))
    print(f"wrote {path}")
    return result
