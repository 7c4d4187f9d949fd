"""A farm's start-up as it runs, concurrently: `python3 scripts/gpu/startup_timeline.py
configs/paper.yaml [OUT.json [KEY=VALUE ...]]` (from the repo root).

Builds the farm, starts its compile workers and runs its init as `bench farm` does, with each
step wrapped to record when it started and ended and on which thread: the init program's trace
(`traced_init`, shared with the workers), its lowering and compile, its run, the state's round
trip onto the devices, and the workers' `collect` and `learn` traces and compiles. Prints one line
per step (start, end, seconds, thread) and writes them as JSON. Where `profile_init.py` times the
same steps one after the other, this shows which of them wait on which (the Python traces share
one interpreter lock; XLA's compiles do not hold it). `STARTUP_ORDER=after_trace` starts the init
only once the workers have traced `collect` (the farm starts both at once)."""

import json
import os
import sys
import threading
import time

from bottlefarm.mjx_env import xla

xla.prepare_jax()
import jax  # noqa: E402  (after prepare_jax: XLA_FLAGS must be set before jax is imported)

from bottlefarm.train import farm as F  # noqa: E402
from bottlefarm.train.sweep import load_sweep  # noqa: E402

T0 = time.perf_counter()
EVENTS: list[dict] = []


def timed(name, fn):
    """`fn` recording one event (name, start, end, thread) per call."""
    def run(*args, **kwargs):
        start = time.perf_counter() - T0
        try:
            return fn(*args, **kwargs)
        finally:
            EVENTS.append({"step": name, "start_s": start, "end_s": time.perf_counter() - T0,
                           "thread": threading.current_thread().name})
    return run


class _Timed:
    """A lowered (or traced) program whose `lower` and `compile` are recorded under `name`."""

    def __init__(self, program, name):
        self._program, self._name = program, name

    def lower(self, *args, **kwargs):
        return _Timed(timed(f"{self._name} lower", self._program.lower)(*args, **kwargs), self._name)

    def compile(self, *args, **kwargs):
        return timed(f"{self._name} compile", self._program.compile)(*args, **kwargs)

    def __getattr__(self, attr):
        return getattr(self._program, attr)


def main(argv: list[str]) -> None:
    config = argv[0]
    out = argv[1] if len(argv) > 1 and argv[1].endswith(".json") else None
    sets = argv[2:] if out else argv[1:]
    jax.numpy.ones(1).block_until_ready()
    cfg = load_sweep(config, ["out=/tmp/startup_timeline", *sets])
    farm = timed("build_farm", F.build_farm)(cfg)
    # Instance attributes over the methods, before the workers start: they call these too.
    traced_init, lower_collect, lower_learn = farm.traced_init, farm.lower_collect, farm.lower_learn
    # (The farm is a frozen dataclass: object.__setattr__ past its guard.)
    object.__setattr__(farm, "traced_init", lambda: _Timed(timed("init trace", traced_init)(), "init"))
    traced = threading.Event()

    def lower_collect_timed():
        try:
            return _Timed(timed("collect trace + lower", lower_collect)(), "collect")
        finally:
            traced.set()

    object.__setattr__(farm, "lower_collect", lower_collect_timed)
    object.__setattr__(farm, "lower_learn", lambda c: _Timed(timed("learn trace + lower", lower_learn)(c), "learn"))
    farm.start_compile()
    if os.environ.get("STARTUP_ORDER") == "after_trace":  # the init only once collect is traced
        timed("wait for the collect trace", traced.wait)()
    state, _ = timed("init_state (whole)", farm.init_state)()
    jax.block_until_ready(state)
    timed("compile wait", farm.compile)()
    EVENTS.sort(key=lambda e: e["start_s"])
    for e in EVENTS:
        print(f"{e['step']:28s} {e['start_s']:7.2f} -> {e['end_s']:7.2f} s  ({e['end_s'] - e['start_s']:6.2f} s)"
              f"  {e['thread']}", flush=True)
    if out:
        with open(out, "w") as f:
            json.dump({"config": config, "sets": sets, "order": os.environ.get("STARTUP_ORDER", "farm"),
                       "device": jax.devices()[0].device_kind,
                       "jax": jax.__version__, "events": EVENTS}, f, indent=1)
        print(f"wrote {out}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
