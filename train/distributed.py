"""One sweep over several processes (hosts) on JAX's own multi-process runtime, `jax.distributed`.

Start the same command in every process, with either

    JAX_COORDINATOR_ADDRESS=host0:1234 JAX_NUM_PROCESSES=2 JAX_PROCESS_ID=0|1 bottlefarm train ...

or under a cluster manager that JAX detects by itself (SLURM's `srun`, Open MPI's `mpirun`).
`jax.devices()` is then every device of every process: the farm's 'runs' mesh spans them all,
each process steps only the runs on its own devices, and process 0 gathers what it writes
(`train.farm.to_host`, `is_writer`). On one process without those variables nothing changes.

A process that dies ends the others: the next collective of a sweep (the gather at every
chunk's end) fails at once when a peer's connection closes, and JAX's coordination service
declares a silent process dead after `HEARTBEAT_TIMEOUT_S`. `PeerLostError` names that.
Before any compile the processes compare their sweeps (`check_same_sweep`): one started with
another config or `--set` would otherwise train its shard of the runs differently.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Mapping

from bottlefarm.common.errors import UserError

ENV_VARS = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
HEARTBEAT_TIMEOUT_S = 30
"""A process silent this long is declared dead by the coordinator (JAX's default is 100 s)."""
SHUTDOWN_TIMEOUT_S = 30
"""How long a finishing process waits for the others at JAX's shutdown barrier."""
INIT_TIMEOUT_S = 300
"""How long a starting process waits for the others to join (JAX's default)."""


class DistributedError(UserError, RuntimeError):
    """The multi-process settings are wrong, or the processes disagree."""


class PeerLostError(DistributedError):
    """Another process of the sweep died or became unreachable."""


def settings_from_env(environ: Mapping[str, str] = os.environ) -> dict | None:
    """`jax.distributed.initialize` keywords from `ENV_VARS`, or None where none is set.

    Raises DistributedError naming the variable that is missing or malformed."""
    given = {k: environ[k] for k in ENV_VARS if environ.get(k, "").strip()}
    if not given:
        return None
    missing = [k for k in ENV_VARS if k not in given]
    if missing:
        raise DistributedError(f"{', '.join(given)} set but {', '.join(missing)} not: set all three of "
                               f"{', '.join(ENV_VARS)} in every process (or none, for one process)")
    address = given["JAX_COORDINATOR_ADDRESS"].strip()
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise DistributedError(f"JAX_COORDINATOR_ADDRESS={address!r}: expected HOST:PORT, e.g. 127.0.0.1:1234")
    numbers = {}
    for key in ("JAX_NUM_PROCESSES", "JAX_PROCESS_ID"):
        try:
            numbers[key] = int(given[key])
        except ValueError:
            raise DistributedError(f"{key}={given[key]!r}: expected an integer") from None
    n, i = numbers["JAX_NUM_PROCESSES"], numbers["JAX_PROCESS_ID"]
    if n < 1 or not 0 <= i < n:
        raise DistributedError(f"JAX_NUM_PROCESSES={n}, JAX_PROCESS_ID={i}: expected N >= 1 and 0 <= ID < N")
    return {"coordinator_address": address, "num_processes": n, "process_id": i}


# What `jax.distributed` reads to configure itself (jax/_src/clusters): a SLURM step (`srun`)
# sets all of these, an `salloc` shell or `sbatch` script outside `srun` not the step's node list;
# Open MPI up to 4 sets the launcher's URI (Open MPI 5 does not: set the JAX_* variables there).
_SLURM_STEP = ("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_NTASKS", "SLURM_PROCID", "SLURM_LOCALID")
_OMPI_JOB = ("OMPI_MCA_orte_hnp_uri", "OMPI_COMM_WORLD_SIZE", "OMPI_COMM_WORLD_RANK")


# (launcher, its variables, the task count's, this task's rank's)
_CLUSTERS = (("SLURM", _SLURM_STEP, "SLURM_NTASKS", "SLURM_PROCID"),
             ("Open MPI", _OMPI_JOB, "OMPI_COMM_WORLD_SIZE", "OMPI_COMM_WORLD_RANK"))


def _cluster_task(environ: Mapping[str, str]) -> str | None:
    """'task R of N (LAUNCHER)' for a SLURM step or Open MPI job of more than one task that
    `jax.distributed` configures by itself (every variable it reads is set), else None."""
    for launcher, keys, count, rank in _CLUSTERS:
        if all(k in environ for k in keys) and environ[count].isdigit():
            n = int(environ[count])
            return f"task {environ[rank]} of {n} ({launcher})" if n > 1 else None
    return None


def cluster_detected(environ: Mapping[str, str] = os.environ) -> bool:
    """A SLURM step or Open MPI job of more than one task that `jax.distributed` configures by
    itself (every variable it reads is set)."""
    return _cluster_task(environ) is not None


def initialization_timeout_s(environ: Mapping[str, str] = os.environ) -> int:
    """How long a process waits for the others to join (`BOTTLEFARM_INIT_TIMEOUT_S`, default
    `INIT_TIMEOUT_S`); past it JAX ends the process with a fatal error."""
    raw = environ.get("BOTTLEFARM_INIT_TIMEOUT_S", "").strip()
    if not raw:
        return INIT_TIMEOUT_S
    if not raw.isdigit() or int(raw) < 1:
        raise DistributedError(f"BOTTLEFARM_INIT_TIMEOUT_S={raw!r}: expected a whole number of seconds >= 1")
    return int(raw)


def initialize(environ: Mapping[str, str] = os.environ) -> int:
    """Start `jax.distributed` from `ENV_VARS` or a detected cluster; the process count (1,
    and JAX untouched, when neither is there). Call before anything else uses JAX's devices."""
    settings = settings_from_env(environ)
    if settings is None and not cluster_detected(environ):
        return 1
    timeout = initialization_timeout_s(environ)
    import jax

    # CPU devices of several processes talk through gloo (the CPU backend has no collectives
    # across processes by default); GPUs keep NCCL.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    where = settings["coordinator_address"] if settings else "the cluster's coordinator"
    if settings:
        who = f"process {settings['process_id']} of {settings['num_processes']}"
    else:
        who = _cluster_task(environ)
    # JAX waits silently and then ends the process (a fatal error, no exception) when a peer
    # never comes: say what it waits for first.
    print(f"{who}: joining the sweep's processes at {where} (waits up to {timeout} s; "
          f"BOTTLEFARM_INIT_TIMEOUT_S sets it)", file=sys.stderr, flush=True)
    try:
        jax.distributed.initialize(**(settings or {}), initialization_timeout=timeout,
                                   heartbeat_timeout_seconds=HEARTBEAT_TIMEOUT_S,
                                   shutdown_timeout_seconds=SHUTDOWN_TIMEOUT_S)
    except (RuntimeError, ValueError) as e:  # jaxlib's XlaRuntimeError is a RuntimeError
        raise DistributedError(f"could not join the other processes at {where}: {_first_line(e)}") from e
    if settings and jax.process_count() != settings["num_processes"]:
        raise DistributedError(f"JAX_NUM_PROCESSES={settings['num_processes']} but the coordinator at {where} "
                               f"runs {jax.process_count()} processes: set the same JAX_NUM_PROCESSES everywhere")
    return jax.process_count()


def check_same_sweep(config: Mapping, resume: bool) -> None:
    """Every process was given the same sweep (config, `--resume`): a DistributedError on every
    process naming those that differ from process 0. Without it, runs sharded on another
    process would train another config into process 0's folder."""
    import jax
    import numpy as np
    from jax.experimental import multihost_utils

    text = json.dumps({"config": {k: v for k, v in config.items() if k != "out"}, "resume": resume},
                      sort_keys=True, default=str)
    digest = np.frombuffer(hashlib.sha256(text.encode()).digest()[:16], np.int32)
    every = np.asarray(multihost_utils.process_allgather(digest)).reshape(jax.process_count(), -1)
    differ = [i for i in range(len(every)) if not np.array_equal(every[i], every[0])]
    if differ:
        names = ", ".join(map(str, differ))
        raise DistributedError(f"process{'es' if len(differ) > 1 else ''} {names} got another sweep than "
                               f"process 0 (config, --set or --resume): start every process with the same "
                               f"command and config file")


def lost_peer(error: BaseException) -> PeerLostError | None:
    """The PeerLostError for a JAX runtime error that says a peer went away (a collective's
    closed connection, a heartbeat timeout), or None for any other error or on one process."""
    import jax

    if jax.process_count() == 1 or not isinstance(error, RuntimeError | ValueError):
        return None
    text = str(error)
    signs = ("Gloo", "Connection closed", "heartbeat", "UNAVAILABLE", "Socket closed", "NCCL")
    if not any(s in text for s in signs):
        return None
    return PeerLostError(f"process {jax.process_index()} of {jax.process_count()}: another process of the "
                         f"sweep died or became unreachable ({_first_line(error)}); restart every "
                         f"process with --resume to continue from the last finished chunk")


def _first_line(error: BaseException) -> str:
    return (str(error).strip().splitlines() or [type(error).__name__])[0][:300]
