"""Where a farm's chunk spends its compile and its run time, piece by piece (run from the repo
root: `python3 scripts/gpu/profile_chunk.py configs/paper.yaml [OUT.json [KEY=VALUE ...]]`):
each piece is compiled on its own for the farm's shapes and timed, then run and timed (median
of 5): the env step of all runs' envs as one flat batch [S * E] (what `rollout.flat_runs_step`
steps) and its parts (Eq. 2 and the IK; the physics substeps on the worlds' own models; bare
`mjx.step` on the env's one model, as `bench.floor` times it), the farm's two halves of an
update on their own: `collect` (every run's `n_steps` env steps, policy, auto-reset, GAE) and
`learn` (every run's `n_epochs` x minibatches of Adam steps on that rollout), then the farm's
own compile of its two programs (`collect`, `learn`: traces, then both compiles at once in two
threads) and one chunk's run. Piece compile times are XLA's alone (lowering timed apart).
`PROFILE_PIECES=env` times the env step and its parts only, `PROFILE_PIECES=command` the env
step and its Eq. 2 and IK only."""
import json
import os
import sys
import time

from bottlefarm.mjx_env import xla

xla.prepare_jax()  # XLA_FLAGS must be set before jax is imported
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bottlefarm.bench import floor  # noqa: E402
from bottlefarm.train import farm as F  # noqa: E402
from bottlefarm.train import ppo, rollout  # noqa: E402
from bottlefarm.train.sweep import load_sweep  # noqa: E402

cfg = load_sweep(sys.argv[1], ["out=/tmp/profile_chunk", *sys.argv[3:]])
farm = F.build_farm(cfg)
state, failed = farm.init_state()
jax.block_until_ready(state)
S, E, T = farm.n_slots, cfg.ppo.n_envs, cfg.ppo.n_steps
print(f"{cfg.env}: {S} runs x {E} envs, {T} steps per update", flush=True)
rows = {}


def piece(name, fn, *args, repeat=5):
    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile(farm.chunk_options())
    t2 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))  # warm-up
    runs = []
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t)
    rows[name] = {"trace_lower_s": t1 - t0, "compile_s": t2 - t1, "run_s": float(np.median(runs))}
    print(f"{name:10s} trace+lower {t1 - t0:6.2f} s  compile {t2 - t1:6.2f} s  "
          f"run {rows[name]['run_s'] * 1e3:8.2f} ms", flush=True)
    return out


flat = jax.tree_util.tree_map(lambda x: x.reshape((S * E,) + x.shape[2:]), state.env_state)
actions = jnp.zeros((S * E, farm.env.action_size), jnp.float32)
piece("env_step", rollout.batch_step(farm.env), flat, actions)
# The env step's parts: Eq. 2 and the IK (`_command`), the physics substeps on the worlds' own
# models (`_substeps`: pitch, friction and grip per world, the wrist sensor once), and bare
# `mjx.step` on the env's one model for as many substeps (`bench.floor`'s loop), from the same Data.
env, d = farm.env, flat.pipeline_state
piece("env_command", jax.vmap(env._command), flat, actions)
PIECES = os.environ.get("PROFILE_PIECES", "all")
if PIECES != "command":  # PROFILE_PIECES=command: the env step and its Eq. 2 and IK only
    piece("env_substeps", lambda p, d: env._substeps(p, d, True, d.ctrl), env.state_world(flat.info), d)
    piece("bare_substeps", jax.vmap(floor.bare_substeps(env)), d)


def update_pieces():
    """The farm's two halves of an update, without its donation (each piece runs 6 times), then
    the farm's own way: both programs traced, then compiled at once in two threads."""
    train = ppo.make_train(cfg.ppo, farm.env, step_envs=rollout.flat_runs_step(farm.env))
    after, batch, _ = piece("collect", jax.vmap(train.collect), state)
    piece("learn", jax.vmap(train.learn_update), after, batch)
    jax.clear_caches()  # it would not compile the same programs again
    t0 = time.perf_counter()
    farm.compiled.clear()
    farm.compile()
    t1 = time.perf_counter()
    n_updates = cfg.chunk_sizes()[0]
    jax.block_until_ready(farm.chunk(state, failed, n_updates))
    t2 = time.perf_counter()
    rows[f"farm_chunk_{n_updates}"] = {"trace_lower_compile_s": t1 - t0, "run_s": t2 - t1}
    print(f"farm: collect and learn traced and compiled {t1 - t0:6.2f} s, "
          f"chunk({n_updates}) run {t2 - t1:6.2f} s")


if PIECES == "all":  # PROFILE_PIECES=env or command: the env step's pieces only
    update_pieces()
device = jax.devices()[0]
result = {"config": sys.argv[1], "device": getattr(device, "device_kind", device.platform),
          "jax": jax.__version__, "runs": S, "envs": E, "n_steps": T, "pieces": rows}
if len(sys.argv) > 2:
    with open(sys.argv[2], "w") as f:
        json.dump(result, f, indent=1)
