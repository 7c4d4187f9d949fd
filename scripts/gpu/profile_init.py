"""Where a farm's start-up goes, step by step, without the farm's compile threads (run from the
repo root: `python3 scripts/gpu/profile_init.py configs/paper.yaml [KEY=VALUE ...]`).

Prints the seconds of each step in turn: jax's backend, the imports, the env and farm build, the
per-run inputs put on the host CPU, the init program's trace, compile and run, the state's round
trip to the host and back onto the devices, then the traces and compiles of the update's two
programs (`collect`, `learn`), one after the other (the farm compiles these two at once while its
init runs, so their sum here is an upper bound of its compile wait)."""

import sys
import time

from bottlefarm.mjx_env import xla

xla.prepare_jax()
import jax  # noqa: E402  (after prepare_jax: XLA_FLAGS must be set before jax is imported)

_last = [time.perf_counter()]


def lap(step: str) -> None:
    """Print the seconds since the previous lap under the name `step`."""
    now = time.perf_counter()
    print(f"{step:44s} {now - _last[0]:6.2f} s", flush=True)
    _last[0] = now


jax.numpy.ones(1).block_until_ready()
lap("jax backend")
from bottlefarm.train import farm as F  # noqa: E402
from bottlefarm.train.sweep import load_sweep  # noqa: E402

lap("imports")
cfg = load_sweep(sys.argv[1], ["out=/tmp/profile_init", *sys.argv[2:]])
farm = F.build_farm(cfg)
lap("build_farm (env make)")
inputs = jax.device_put(farm.run_inputs(), F.host_device())
lap("run_inputs (to the host CPU)")
lowered = farm.init_fn.lower(*inputs)
lap("init trace + lower")
init = lowered.compile(F.SHORT_RUN_COMPILER_OPTIONS)
lap("init compile")
state = init(*inputs)
jax.block_until_ready(state)
lap("init run")
host = F.to_host(state)
lap("to_host")
jax.block_until_ready(farm.shard(host))
lap("shard onto the devices")
farm.input_shapes()
lap("input_shapes (eval_shape)")
print(f"state {sum(x.nbytes for x in jax.tree_util.tree_leaves(host)) / 1e6:.1f} MB", flush=True)
collect = farm.lower_collect()
lap("collect trace + lower")
learn = farm.lower_learn(collect)
lap("learn trace + lower")
collect.compile(farm.chunk_options())
lap("collect compile")
learn.compile(farm.chunk_options())
lap("learn compile")
