"""The physics compile under XLA flags: bare `mjx.step` (`bench.floor.bare_rate`) of a study's
env at the study's width, compiled cold in a fresh process per flag set, and its rate after.

    python3 scripts/gpu/compile_flags.py configs/paper.yaml OUT.json [NAME ...] [KEY=VALUE ...]

Each flag set (`FLAG_SETS`, or the NAMEs given) runs in its own process with its own empty
compilation cache and `XLA_FLAGS` set to the set's flags: the env built, then
`jit(vmap(n_substeps x mjx.step))` at slots x envs per run worlds compiled (timed), then five
control steps timed. A flag this jaxlib does not know aborts that process; the set is recorded
with its exit status and no times. The JSON: the study, the card, and one row per set
(compile_s, rate, and both relative to the first set's).

The sets `split4` and `split6` keep XLA's defaults and split each physics step instead into four
or six programs (`SPLITS`: positions, or kinematics / inertia / constraints; velocities,
actuation and smooth acceleration; the constraint solver; the integrator), compiled at once in
as many threads and stepped one after the other from Python (48 or 72 dispatches per control
step at 12 substeps): whether the physics compiles sooner in pieces compiled side by side than
as one program, and what the extra dispatches and the Data written between pieces cost. Each
also checks on four worlds that its pieces step as `mjx.step` does (`max_gap_vs_mjx_step`).
"""

from __future__ import annotations

import datetime
import json
import os
import subprocess
import sys
import time

FLAG_SETS = {
    "default": "",
    "no_triton_gemm": "--xla_gpu_enable_triton_gemm=false",
    "autotune0": "--xla_gpu_autotune_level=0",
    "llvm_cheap": "--xla_llvm_disable_expensive_passes=true",
    "ptxas_O0": "--xla_gpu_disable_gpuasm_optimizations=true",
    "split4": "",
    "split6": "",
    "all_four": ("--xla_gpu_enable_triton_gemm=false --xla_gpu_autotune_level=0 "
                 "--xla_llvm_disable_expensive_passes=true --xla_gpu_disable_gpuasm_optimizations=true"),
}


# The pieces of one physics step for the `split` sets: each a list of `mujoco.mjx` stages, in
# `mjx.forward`'s order (the sensors are off, as in the env's substeps); "integrate" is the
# model's integrator.
_POSITION = ["kinematics", "com_pos", "camlight", "tendon", "crb", "tendon_armature", "factor_m",
             "collision", "make_constraint", "transmission"]
_VELOCITY = ["fwd_velocity", "fwd_actuation", "fwd_acceleration"]
SPLITS = {
    "split4": [_POSITION, _VELOCITY, ["solve"], ["integrate"]],
    "split6": [_POSITION[:3], _POSITION[3:7], _POSITION[7:], _VELOCITY, ["solve"], ["integrate"]],
}


def split_rate(env, pieces_stages: list[list[str]], n_worlds: int, n_calls: int = 5) -> dict:
    """`floor.bare_rate`'s loop with each `mjx.step` as one program per piece of `pieces_stages`,
    compiled at once in as many threads."""
    import concurrent.futures as cf

    import jax
    import jax.numpy as jnp
    import mujoco
    from mujoco import mjx

    from bottlefarm.bench import floor

    model = floor.physics_model(env)
    integrate = mjx.implicit if env.mj_model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST else mjx.euler

    def piece(stages):
        fns = [integrate if s == "integrate" else getattr(mjx, s) for s in stages]

        def run(d):
            for fn in fns:
                d = fn(model, d)
            return d
        return run

    pieces = [piece(stages) for stages in pieces_stages]
    data = floor.bare_data(env, n_worlds)
    data = data.replace(ctrl=data.ctrl + floor.CTRL_STEP)
    t0 = time.perf_counter()
    with cf.ThreadPoolExecutor(len(pieces)) as pool:
        def build(fn):
            t = time.perf_counter()
            compiled = jax.jit(jax.vmap(fn)).lower(data).compile()
            return compiled, time.perf_counter() - t
        built = list(pool.map(build, pieces))
    compile_s = time.perf_counter() - t0
    programs = [program for program, _ in built]
    nudge = jax.jit(lambda d: d.replace(ctrl=d.ctrl + floor.CTRL_STEP))

    def control_step(d):
        d = nudge(d)
        for _ in range(env.cfg.n_substeps):
            for program in programs:
                d = program(d)
        return d

    # The pieces against `mjx.step` on four worlds (small programs of their own: the full-width
    # ones would recompile for another width).
    check = jax.tree_util.tree_map(lambda x: x[:4], data)
    a = jax.jit(jax.vmap(lambda d: mjx.step(model, d)))(check)
    b = check
    for fn in pieces:
        b = jax.jit(jax.vmap(fn))(b)
    step_gap = float(max(jnp.max(jnp.abs(a.qpos - b.qpos)), jnp.max(jnp.abs(a.qvel - b.qvel))))
    data = jax.block_until_ready(control_step(data))  # warm-up
    t0 = time.perf_counter()
    for _ in range(n_calls):
        data = control_step(data)
    jax.block_until_ready(data)
    timed_s = time.perf_counter() - t0
    return {"bare_rate_steps_per_s": n_worlds * env.cfg.n_substeps * n_calls / timed_s,
            "bare_compile_s": compile_s, "pieces": ["+".join(st) for st in pieces_stages],
            "piece_compile_s": [t for _, t in built],
            "bare_timed_s": timed_s, "bare_calls": n_calls, "max_gap_vs_mjx_step": step_gap}


def one(config: str, sets: list[str], split: str | None = None) -> dict:
    """In this process: the bare physics of `config`'s env, compiled and timed."""
    from bottlefarm.mjx_env import xla

    xla.prepare_jax()
    import jax

    from bottlefarm import mjx_env
    from bottlefarm.bench import floor
    from bottlefarm.train.sweep import load_sweep, task_overrides

    jax.config.update("jax_enable_compilation_cache", False)
    cfg = load_sweep(config, sets)
    t0 = time.perf_counter()
    env = mjx_env.make(cfg.env, **task_overrides(cfg))
    build_s = time.perf_counter() - t0
    n_worlds = cfg.n_runs * cfg.ppo.n_envs
    row = split_rate(env, SPLITS[split], n_worlds) if split else floor.bare_rate(env, n_worlds, n_calls=5)
    return {"n_worlds": n_worlds, "env_build_s": build_s, "device": jax.devices()[0].device_kind,
            "jax": jax.__version__, **row}


def main(config: str, out: str, args: list[str]) -> None:
    sets = [a for a in args if "=" in a]
    names = [a for a in args if "=" not in a] or list(FLAG_SETS)
    unknown = [n for n in names if n not in FLAG_SETS]
    if unknown:
        sys.exit(f"compile_flags: unknown flag set(s) {unknown}; known: {list(FLAG_SETS)}")
    rows = []
    for name in names:
        flags = FLAG_SETS[name]
        env = {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} {flags}".strip(),
               "BOTTLEFARM_JAX_CACHE": "off", "BOTTLEFARM_PROGRAM_CACHE": "off"}
        t0 = time.perf_counter()
        mode = f"--split={name}" if name in SPLITS else "--one"
        proc = subprocess.run([sys.executable, __file__, mode, config, *sets], env=env,
                              capture_output=True, text=True)
        row = {"name": name, "xla_flags": flags, "returncode": proc.returncode,
               "process_s": time.perf_counter() - t0}
        if proc.returncode == 0:
            row.update(json.loads(proc.stdout.strip().splitlines()[-1]))
        else:
            row["stderr_tail"] = proc.stderr.strip().splitlines()[-3:]
        rows.append(row)
        ok = [r for r in rows if r["returncode"] == 0]
        if ok and "bare_compile_s" in row:
            base = ok[0]
            row["compile_vs_first"] = row["bare_compile_s"] / base["bare_compile_s"]
            row["rate_vs_first"] = row["bare_rate_steps_per_s"] / base["bare_rate_steps_per_s"]
            print(f"{name:16s} compile {row['bare_compile_s']:6.1f} s ({row['compile_vs_first']:.2f}x)  "
                  f"rate {row['bare_rate_steps_per_s'] / 1e6:5.2f} M/s ({row['rate_vs_first']:.2f}x)", flush=True)
        else:
            print(f"{name:16s} failed (exit {proc.returncode}): {row.get('stderr_tail')}", flush=True)
        result = {"benchmark": "compile_flags", "config": config, "sets": sets,
                  "date": datetime.date.today().isoformat(), "rows": rows}
        with open(out, "w") as f:  # after every set: a later crash keeps the finished ones
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    if len(sys.argv) >= 3 and (sys.argv[1] == "--one" or sys.argv[1].startswith("--split=")):
        split = sys.argv[1].partition("=")[2] or None
        print(json.dumps(one(sys.argv[2], sys.argv[3:], split=split)))
    elif len(sys.argv) >= 3:
        main(sys.argv[1], sys.argv[2], sys.argv[3:])
    else:
        sys.exit(__doc__)
