"""`bottlefarm bench env`: control and physics steps/s of the MJX env vs bare `mjx.step`.

For each batch size: compile time and rate of `jit(vmap(env.step))`, and in the same process
the rate of `jit(vmap(n_substeps x mjx.step))` on the same model as the env's substeps step it
(`floor.physics_model`: sensors off) with the arm targets moving as in the env, so the env's
overhead (IK, force control, observation) is a ratio: `overhead_vs_bare` = bare physics steps/s
/ env physics steps/s - 1. Writes JSON (default `results/bench/env.json`).
"""

from __future__ import annotations

import datetime
import json
import pathlib
import platform
import time

import jax
import jax.numpy as jnp
from mujoco import mjx

from bottlefarm import mjx_env
from bottlefarm.bench import floor
from bottlefarm.bench.quickstart import cpu_model


def _time(fn, args, n_steps):
    t0 = time.perf_counter()
    out = fn(*args)
    jax.block_until_ready(out)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(n_steps):
        out = fn(*((out,) + args[1:]))
    jax.block_until_ready(out)
    return compile_s, (time.perf_counter() - t0) / n_steps


def main(env_name: str = "unscrew_thread", batch_sizes=(1024, 4096, 16384, 32768), n_steps: int = 20,
         out: str = "results/bench/env.json", overrides: dict | None = None) -> dict:
    env = mjx_env.make(env_name, **(overrides or {}))
    n_sub = env.cfg.n_substeps
    dev = jax.devices()[0]
    rows = []
    for n in batch_sizes:
        keys = jax.device_put(jax.random.split(jax.random.PRNGKey(0), n), dev)
        state = jax.jit(jax.vmap(env.reset))(keys)
        action = jax.device_put(jnp.tile(jnp.array([0.5, -0.5]), (n, 1)), dev)
        step = jax.jit(jax.vmap(env.step))
        env_compile, env_dt = _time(step, (state, action), n_steps)

        model = floor.physics_model(env)
        # Bare physics moves the arms as the env does (each control step adds the first IK
        # increment to the targets): resting arms would let the solver exit early and make
        # the comparison unfair to the env.
        moved = step(state, action).pipeline_state
        d_ctrl = moved.ctrl - state.pipeline_state.ctrl

        def physics(d, d_ctrl, m=model):  # this batch size's model (the loop's current one)
            d = d.replace(ctrl=d.ctrl + d_ctrl)
            return jax.lax.fori_loop(0, n_sub, lambda _, dd: mjx.step(m, dd), d)

        bare = jax.jit(jax.vmap(physics))
        bare_compile, bare_dt = _time(bare, (state.pipeline_state, d_ctrl), n_steps)
        row = {
            "num_worlds": n,
            "env_compile_s": env_compile,
            "control_steps_per_s": n / env_dt,
            "physics_steps_per_s": n * n_sub / env_dt,
            "bare_compile_s": bare_compile,
            "bare_physics_steps_per_s": n * n_sub / bare_dt,
            "overhead_vs_bare": env_dt / bare_dt - 1.0,
        }
        rows.append(row)
        _write(out, env_name, n_sub, dev, n_steps, rows, env)  # a killed run keeps the sizes done
        print(f"{n:>7} worlds  env {_rate(row['physics_steps_per_s'])} phys/s "
              f"({_rate(row['control_steps_per_s'])} ctrl/s, compile {env_compile:5.1f}s)  "
              f"bare {_rate(row['bare_physics_steps_per_s'])} phys/s  overhead {100 * row['overhead_vs_bare']:5.1f}%",
              flush=True)
    return _write(out, env_name, n_sub, dev, n_steps, rows, env)


def _rate(per_s: float) -> str:
    """Steps/s with a unit: '3.89M', '155.7k', '7.5k', '12' (padded to one width)."""
    if per_s >= 1e6:
        return f"{per_s / 1e6:6.2f}M"
    return f"{per_s / 1e3:6.1f}k" if per_s >= 1e3 else f"{per_s:7.0f}"


def _write(out, env_name, n_sub, dev, n_steps, rows, env=None) -> dict:
    result = {
        "benchmark": "env",
        "env": env_name,
        "n_substeps": n_sub,
        "timestep_s": None if env is None else env.cfg.timestep_s,
        "integrator": None if env is None else env.cfg.integrator,
        "mjx_solver_iterations": None if env is None else [env.cfg.mjx_solver_iterations, env.cfg.mjx_ls_iterations],
        "lean_scene": None if env is None else env.cfg.lean_scene,
        "nv": None if env is None else env.mj_model.nv,
        "nbody": None if env is None else env.mj_model.nbody,
        "fuse_static": None if env is None else env.cfg.fuse_static,
        "mjx_solver_tolerance": None if env is None else env.cfg.mjx_solver_tolerance,
        "device": dev.device_kind,
        "platform": dev.platform,
        "jax": jax.__version__,
        "host": platform.node(),
        "cpu": cpu_model(),  # the host CPU compiles the programs: cold compiles vary with it
        "date": datetime.date.today().isoformat(),
        "timed_control_steps": n_steps,
        "rows": rows,
    }
    path = pathlib.Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))
    print(f"wrote {path}")
    return result
