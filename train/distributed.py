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
"""

from __future__ import annotations

import os
from collections.abc import Mapping

from bottlefarm.common.errors import UserError

ENV_VARS = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
HEARTBEAT_TIMEOUT_S = 30
"""A process silent this long is declared dead by the coordinator (JAX's default is 100 s)."""
SHUTDOWN_TIMEOUT_S = 30
"""How long a finishing process waits for the others at JAX's shutdown barrier."""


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


def cluster_detected(environ: Mapping[str, str] = os.environ) -> bool:
    """A SLURM step or Open MPI job of more than one task, which `jax.distributed` configures
    by itself."""
    for key in ("SLURM_STEP_NUM_TASKS", "SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE"):
        value = environ.get(key, "")
        if value.isdigit():
            return int(value) > 1
    return False


def initialize(environ: Mapping[str, str] = os.environ) -> int:
    """Start `jax.distributed` from `ENV_VARS` or a detected cluster; the process count (1,
    and JAX untouched, when neither is there). Call before anything else uses JAX's devices."""
    settings = settings_from_env(environ)
    if settings is None and not cluster_detected(environ):
        return 1
    import jax

    # CPU devices of several processes talk through gloo (the CPU backend has no collectives
    # across processes by default); GPUs keep NCCL.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    try:
        jax.distributed.initialize(**(settings or {}), heartbeat_timeout_seconds=HEARTBEAT_TIMEOUT_S,
                                   shutdown_timeout_seconds=SHUTDOWN_TIMEOUT_S)
    except (RuntimeError, ValueError) as e:  # jaxlib's XlaRuntimeError is a RuntimeError
        where = settings["coordinator_address"] if settings else "the cluster's coordinator"
        raise DistributedError(f"could not join the other processes at {where}: {_first_line(e)}") from e
    return jax.process_count()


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
