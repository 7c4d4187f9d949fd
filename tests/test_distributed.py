"""Two local processes train one sweep through `jax.distributed` (gloo collectives on the CPU),
as two hosts of a cluster would: the same results as one process, files only from process 0,
a resume with another process count refused, and a killed process ending the other."""

import csv
import json
import os
import pathlib
import re
import shutil
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from bottlefarm.train import distributed, results
from tests.sweep_checks import metric_atol

ROOT = pathlib.Path(__file__).resolve().parents[1]
SWEEP = ["--config", str(ROOT / "configs/quick.yaml"), "--set", "n_runs=4", "--no-progress"]
CLI = "import sys; from bottlefarm.cli import main; sys.exit(main(sys.argv[1:]))"
LOST_PEER_BOUND_S = 90  # the heartbeat (30 s) bounds it; a closed connection ends it at once


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _train(cwd: pathlib.Path, args: list[str], cache: pathlib.Path, process: tuple | None = None):
    """`bottlefarm train` in `cwd` (its --out relative to it); `process` = (port, n, i)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "SLURM_", "OMPI_"))}
    env.update(JAX_PLATFORMS="cpu", BOTTLEFARM_JAX_CACHE=str(cache), PYTHONUNBUFFERED="1")
    if process is not None:
        port, n, i = process
        env.update(JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}", JAX_NUM_PROCESSES=str(n),
                   JAX_PROCESS_ID=str(i))
    cwd.mkdir(parents=True, exist_ok=True)
    return subprocess.Popen([sys.executable, "-c", CLI, "train", *SWEEP, *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(procs, timeout=900):
    outs = [p.communicate(timeout=timeout) for p in procs]
    return [(p.returncode, out, err) for p, (out, err) in zip(procs, outs, strict=True)]


def _files(folder: pathlib.Path) -> list[str]:
    """Files under `folder`, TensorBoard's write time and host taken out of event file names."""
    names = (str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())
    return sorted(re.sub(r"tfevents\.\d+\.[^/]*?\.updates", "tfevents.updates", n) for n in names)


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    """The same 4-run sweep on one process and on two (each process its own working folder)."""
    base = tmp_path_factory.mktemp("distributed")
    cache = base / "cache"
    args = ["--set", "total_timesteps=4096", "--out", "results/s"]
    port = _port()
    procs = [_train(base / "one", args, cache),
             _train(base / "p0", args, cache, (port, 2, 0)),
             _train(base / "p1", args, cache, (port, 2, 1))]
    done = _finish(procs)
    for rc, _, err in done:
        assert rc == 0, err[-3000:]
    return base, done


def _metrics(path: pathlib.Path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return rows


def _assert_metrics_close(want: list[dict], got: list[dict]) -> None:
    """Row by row, every column within float32 rounding of per-device batches of another size
    (the tolerance of tests/test_farm_sharding.py); NaN only where NaN."""
    for a, b in zip(want, got, strict=True):
        for key in a:
            x, y = float(a[key] or "nan"), float(b[key] or "nan")
            assert (np.isnan(x) and np.isnan(y)) or np.isclose(x, y, rtol=1e-4, atol=metric_atol(key)), (key, a, b)


def _wait_for_a_chunk(procs, folder: pathlib.Path, timeout_s: float = 600) -> None:
    """Until process 0 has written `folder/results/s/status.json` (its first chunk is done),
    every process still running."""
    deadline = time.monotonic() + timeout_s
    while not (folder / "results/s/status.json").exists():
        assert all(p.poll() is None for p in procs), [p.stderr.read() for p in procs]
        assert time.monotonic() < deadline, f"no chunk finished in {timeout_s} s"
        time.sleep(0.2)


@pytest.mark.slow
def test_two_processes_train_the_one_process_sweep(sweeps):
    base, _ = sweeps
    one, two = _metrics(base / "one/results/s/metrics.csv"), _metrics(base / "p0/results/s/metrics.csv")
    assert len(one) == len(two) > 0 and one[0].keys() == two[0].keys()
    _assert_metrics_close(one, two)
    for run in range(4):
        p1, _ = results.load_run_checkpoint(base / f"one/results/s/checkpoints/run_{run:03d}")
        p2, _ = results.load_run_checkpoint(base / f"p0/results/s/checkpoints/run_{run:03d}")
        p1, p2 = results.flat_params(p1), results.flat_params(p2)
        assert p1.keys() == p2.keys()
        for k, v in p1.items():
            np.testing.assert_allclose(p2[k], v, rtol=1e-4, atol=1e-5, err_msg=k)


@pytest.mark.slow
def test_only_process_zero_writes(sweeps):
    base, _ = sweeps
    assert _files(base / "p1") == []
    assert _files(base / "p0") == _files(base / "one")


@pytest.mark.slow
def test_mpirun_trains_the_one_process_sweep(sweeps, tmp_path):
    """Open MPI's `mpirun -n 2` (Debian's openmpi-bin, Open MPI 4), no `JAX_*` variables: JAX finds
    the job by itself, both processes share one working folder, and the sweep is the one process's."""
    base, _ = sweeps
    mpirun = shutil.which("mpirun")
    assert mpirun, "the slow tier launches through Open MPI: install it (Debian: apt-get install openmpi-bin)"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "SLURM_", "OMPI_"))}
    env.update(JAX_PLATFORMS="cpu", BOTTLEFARM_JAX_CACHE=str(base / "cache"), PYTHONUNBUFFERED="1")
    root = ["--allow-run-as-root"] if os.geteuid() == 0 else []
    cmd = [mpirun, "-n", "2", "--oversubscribe", *root, sys.executable, "-c", CLI, "train", *SWEEP,
           "--set", "total_timesteps=4096", "--out", "results/s"]
    done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    for rank in range(2):
        assert f"task {rank} of 2 (Open MPI): joining the sweep's processes" in done.stderr, done.stderr[-3000:]
    status = json.loads((tmp_path / "results/s/status.json").read_text())
    assert status["processes"] == 2 and status["done"], status
    _assert_metrics_close(_metrics(base / "one/results/s/metrics.csv"), _metrics(tmp_path / "results/s/metrics.csv"))
    assert _files(tmp_path / "results/s") == _files(base / "one/results/s")


@pytest.mark.slow
def test_resume_with_another_process_count_is_refused(sweeps):
    base, _ = sweeps
    def stamps():
        return {p: p.stat().st_mtime_ns for p in (base / "p0").rglob("*") if p.is_file()}

    before = stamps()
    proc = _train(base / "p0", ["--set", "total_timesteps=4096", "--out", "results/s", "--resume"],
                  base / "cache")
    [(rc, _, err)] = _finish([proc], timeout=300)
    assert rc == 2 and "Traceback" not in err, err[-3000:]
    assert "2 processes" in err and "JAX_NUM_PROCESSES=2" in err, err
    assert stamps() == before


@pytest.mark.slow
def test_two_processes_resume_a_killed_sweep(sweeps, tmp_path):
    """Both processes killed after a chunk, both restarted with --resume: the sweep ends as the
    uninterrupted one (chunks of one update here, of four there: the same updates)."""
    base, _ = sweeps
    args = ["--set", "total_timesteps=4096", "--set", "chunk_updates=1", "--out", "results/s"]
    port = _port()
    procs = [_train(tmp_path / f"p{i}", args, base / "cache", (port, 2, i)) for i in range(2)]
    try:
        _wait_for_a_chunk(procs, tmp_path / "p0")
    finally:
        for p in procs:
            p.kill()
            p.communicate()
    done = max(int(r["update"]) for r in _metrics(tmp_path / "p0/results/s/metrics.csv"))
    assert done < 8, "the sweep finished before the kill"
    port = _port()
    resumed = _finish([_train(tmp_path / f"p{i}", [*args, "--resume"], base / "cache", (port, 2, i))
                       for i in range(2)])
    for rc, _, err in resumed:
        assert rc == 0, err[-3000:]
    assert _files(tmp_path / "p1") == []

    def rows(folder):
        return sorted(_metrics(folder / "p0/results/s/metrics.csv"), key=lambda r: (int(r["run"]), int(r["update"])))

    want, got = rows(base), rows(tmp_path)
    assert [(r["run"], r["update"]) for r in got] == [(r["run"], r["update"]) for r in want]
    _assert_metrics_close(want, got)


@pytest.mark.slow
def test_a_killed_process_ends_the_other(sweeps, tmp_path):
    base, _ = sweeps  # its compilation cache: the same programs, a longer sweep
    port = _port()
    args = ["--set", "total_timesteps=400000", "--out", "results/s"]
    p0 = _train(tmp_path / "p0", args, base / "cache", (port, 2, 0))
    p1 = _train(tmp_path / "p1", args, base / "cache", (port, 2, 1))
    try:
        _wait_for_a_chunk([p0, p1], tmp_path / "p0")
        p1.send_signal(signal.SIGKILL)
        t0 = time.monotonic()
        _, err = p0.communicate(timeout=LOST_PEER_BOUND_S)
        took = time.monotonic() - t0
    finally:
        for p in (p0, p1):
            if p.poll() is None:
                p.kill()
    assert p0.returncode == 2, (p0.returncode, err[-3000:])
    assert "another process of the sweep died" in err and "--resume" in err, err[-3000:]
    assert took < LOST_PEER_BOUND_S


@pytest.mark.parametrize("env, message", [
    ({"JAX_COORDINATOR_ADDRESS": "127.0.0.1:1234"}, "JAX_NUM_PROCESSES, JAX_PROCESS_ID not"),
    ({"JAX_COORDINATOR_ADDRESS": "localhost", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "0"}, "HOST:PORT"),
    ({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "two", "JAX_PROCESS_ID": "0"}, "an integer"),
    ({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "2"}, "0 <= ID < N"),
])
def test_bad_settings_are_named(env, message):
    with pytest.raises(distributed.DistributedError, match=message):
        distributed.settings_from_env(env)


def test_settings_and_cluster_detection():
    assert distributed.settings_from_env({}) is None
    env = {"JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234", "JAX_NUM_PROCESSES": "4", "JAX_PROCESS_ID": "3"}
    assert distributed.settings_from_env(env) == {
        "coordinator_address": "10.0.0.1:1234", "num_processes": 4, "process_id": 3}
    step = {"SLURM_JOB_ID": "77", "SLURM_STEP_NODELIST": "node[001-002]", "SLURM_NTASKS": "2",
            "SLURM_PROCID": "1", "SLURM_LOCALID": "0"}  # what srun sets in each task
    assert distributed.cluster_detected(step)
    assert not distributed.cluster_detected({**step, "SLURM_NTASKS": "1"})
    # An salloc shell or sbatch script outside srun: no step, one process.
    assert not distributed.cluster_detected({"SLURM_JOB_ID": "77", "SLURM_NTASKS": "2"})
    mpi = {"OMPI_MCA_orte_hnp_uri": "1234.0;tcp://10.0.0.1:5000", "OMPI_COMM_WORLD_SIZE": "8",
           "OMPI_COMM_WORLD_RANK": "3"}
    assert distributed.cluster_detected(mpi)
    assert not distributed.cluster_detected({"OMPI_COMM_WORLD_SIZE": "8"})  # no launcher URI (Open MPI 5)
    assert not distributed.cluster_detected({})
    assert distributed.initialize({}) == 1  # one process: JAX's runtime is not started
    assert distributed.initialization_timeout_s({}) == distributed.INIT_TIMEOUT_S
    assert distributed.initialization_timeout_s({"BOTTLEFARM_INIT_TIMEOUT_S": "60"}) == 60
    with pytest.raises(distributed.DistributedError, match=r"BOTTLEFARM_INIT_TIMEOUT_S='1m'.*seconds >= 1"):
        distributed.initialization_timeout_s({"BOTTLEFARM_INIT_TIMEOUT_S": "1m"})


@pytest.mark.slow
def test_processes_given_different_sweeps_are_refused(tmp_path):
    """Another --set on one process would train its shard of runs with another config into
    process 0's folder: every process refuses, before any compile, naming the one that differs."""
    port = _port()
    args = ["--set", "total_timesteps=4096", "--out", "results/s"]
    p0 = _train(tmp_path / "p0", args, tmp_path / "cache", (port, 2, 0))
    p1 = _train(tmp_path / "p1", [*args, "--set", "seed=1"], tmp_path / "cache", (port, 2, 1))
    for rc, out, err in _finish([p0, p1], timeout=300):
        assert rc == 2, err[-3000:]
        assert "process 1 got another sweep than process 0" in err, err[-3000:]
        assert "joining the sweep's processes at 127.0.0.1" in err and "updates_done" not in out
    assert not (tmp_path / "p0/results/s").exists()
