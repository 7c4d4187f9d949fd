"""Where a farm's chunk spends its compile and its run time, piece by piece (run from the repo
root: `python3 scripts/gpu/profile_chunk.py configs/paper.yaml [OUT.json [KEY=VALUE ...]]`):
each piece is compiled on its own for the farm's shapes and timed, then run and timed (median
of 5): the env step of all runs' envs as one flat batch [S * E] (what `rollout.flat_runs_step`
steps), one update's rollout of every run (`n_steps` env steps, policy, auto-reset), one
update's learning of every run (`n_epochs` x minibatches of Adam steps on a rollout's data),
then the farm's own compile of its two programs (`collect`, `learn`: traces, then both
compiles at once in two threads) and one chunk's run. Piece compile times are XLA's alone
(lowering timed apart)."""
import functools
import json
import sys
import time

from mjx_env import xla

xla.prepare_jax()
import jax
import jax.numpy as jnp
import numpy as np

from train import farm as F
from train import losses, ppo, rollout
from train.sweep import load_sweep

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
    jax.block_until_ready(compiled(*args))  # warm-up
    runs = []
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t)
    rows[name] = {"trace_lower_s": t1 - t0, "compile_s": t2 - t1, "run_s": float(np.median(runs))}
    print(f"{name:10s} trace+lower {t1 - t0:6.2f} s  compile {t2 - t1:6.2f} s  "
          f"run {rows[name]['run_s'] * 1e3:8.2f} ms", flush=True)


flat = jax.tree_util.tree_map(lambda x: x.reshape((S * E,) + x.shape[2:]), state.env_state)
actions = jnp.zeros((S * E, farm.env.action_size), jnp.float32)
piece("env_step", rollout.batch_step(farm.env), flat, actions)

step_envs = rollout.flat_runs_step(farm.env)


def one_rollout(s):
    return rollout.collect_rollout(
        farm.env, s.params, s.env_state, s.episode_stats, s.key, n_steps=T,
        gamma=s.hparams.gamma, action_low=cfg.ppo.action_low, action_high=cfg.ppo.action_high,
        env_params=s.env_params, step_envs=step_envs)


piece("rollout", jax.vmap(one_rollout), state)

n = cfg.ppo.samples_per_update
obs_size = state.env_state.obs.shape[-1]
key = jax.random.PRNGKey(0)
data = losses.Minibatch(
    obs=jax.random.normal(key, (S, n, obs_size)), actions=jax.random.normal(key, (S, n, 2)),
    old_values=jnp.zeros((S, n)), old_log_prob=jnp.full((S, n), -2.0),
    advantages=jax.random.normal(key, (S, n)), returns=jax.random.normal(key, (S, n)))
learn = functools.partial(ppo.learn, cfg.ppo)
piece("learn", jax.vmap(learn), state.params, state.opt_state, state.hparams, data,
      jax.random.split(key, S))

# The farm's own way: both programs traced, then compiled at once in two threads.
jax.clear_caches()  # it would not compile the same programs again
t0 = time.perf_counter()
farm.compiled.clear()
farm.start_compile()
farm.compile()
t1 = time.perf_counter()
n_updates = cfg.chunk_sizes()[0]
jax.block_until_ready(farm.chunk(state, failed, n_updates))
t2 = time.perf_counter()
rows[f"farm_chunk_{n_updates}"] = {"trace_lower_compile_s": t1 - t0, "run_s": t2 - t1}
print(f"farm: collect and learn traced and compiled {t1 - t0:6.2f} s, "
      f"chunk({n_updates}) run {t2 - t1:6.2f} s")
device = jax.devices()[0]
result = {"config": sys.argv[1], "device": getattr(device, "device_kind", device.platform),
          "jax": jax.__version__, "runs": S, "envs": E, "n_steps": T, "pieces": rows}
if len(sys.argv) > 2:
    with open(sys.argv[2], "w") as f:
        json.dump(result, f, indent=1)
