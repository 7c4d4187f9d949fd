"""`bottlefarm bench farm`: wall-clock of the 100-run x 100k-step study vs stable-baselines3.

Farm: the sweep config (default configs/paper.yaml, sizes from `--runs`, `--timesteps`) trained
in its jitted chunks on the visible devices, start-up timed apart from training (`init_s`: the
env and farm built (`build_s`), then the init program compiled and run on the host CPU
(`init_program_s`) while the update's two programs compile in worker threads; `compile_s`:
the wait for those compiles after the init);
nothing is written but the JSON. SB3: PPO with the same hyperparameters on the CPU MuJoCo twin
(`mjx_env.make_gym`), one env per process (n_steps = the farm's samples per update), once alone
and once as `--sb3-procs` processes at the same time (default one per CPU core, one torch
thread each), each for `--sb3-steps` env steps; rates are extrapolated to the study's
runs x timesteps. Writes JSON (default `results/bench/farm.json`).

The physics floor (`bench.floor`), measured in the same process right after the study: the
study's physics steps (`physics_steps` = runs x env steps per run x n_substeps) over bare
`mjx.step`'s rate (`bare_rate_steps_per_s`) at the width one program steps (slots x envs per
run, sharded as the runs), `floor_s` = physics_steps / bare rate, and `ratio` = the study's cold
wall-clock (`wall_s`, compiles included) / floor_s.
"""

from __future__ import annotations

import concurrent.futures as cf
import datetime
import json
import multiprocessing
import os
import pathlib
import platform
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from bottlefarm.bench.quickstart import cpu_model
from bottlefarm.train.sweep import SweepConfig, load_sweep, task_overrides


def time_farm(cfg: SweepConfig) -> dict[str, Any]:
    """Compile and train the sweep's farm; seconds, env steps/s and the final mean reward."""
    import jax

    from bottlefarm.train import farm as F

    t0 = time.perf_counter()
    farm = F.build_farm(cfg)
    build_s = time.perf_counter() - t0
    sizes = cfg.chunk_sizes()
    farm.start_compile()  # in worker threads, overlapping the init
    state, failed = farm.init_state()
    jax.block_until_ready(state)
    init_s = time.perf_counter() - t0
    compile_s = farm.compile()
    chunk_s, metrics = [], None
    t_train = time.perf_counter()
    for n in sizes:
        t = time.perf_counter()
        state, failed, metrics = farm.chunk(state, failed, n)
        jax.block_until_ready(metrics)
        chunk_s.append(time.perf_counter() - t)
    train_s = time.perf_counter() - t_train
    steps = cfg.n_runs * cfg.n_updates * cfg.ppo.samples_per_update
    final = F.to_host(metrics, cfg.n_runs)["rollout/ep_rew_mean"][:, -1]
    wall_s = init_s + compile_s + train_s
    return {
        "n_runs": cfg.n_runs, "n_slots": farm.n_slots, "timesteps_per_run": cfg.total_timesteps,
        "n_updates": cfg.n_updates, "chunk_updates": cfg.chunk_updates,
        "env_steps": steps, "init_s": init_s, "build_s": build_s,
        "init_program_s": init_s - build_s, "compile_s": compile_s, "train_s": train_s,
        "wall_s": wall_s, "chunk_s": chunk_s,
        "env_steps_per_s": steps / train_s,
        # None where no run finished an episode (a tiny budget), not numpy's empty-slice warning.
        "final_ep_rew_mean": float(np.nanmean(final)) if np.isfinite(final).any() else None,
        "failed_runs": int(np.sum(
            F.to_host(failed, cfg.n_runs))),
        **_floor(farm, steps, wall_s), **_devices(),
    }


def _floor(farm, env_steps: int, wall_s: float) -> dict[str, Any]:
    """The study's physics floor and ratio (`bench.floor`), bare `mjx.step` timed at the farm's
    width (slots x envs per run) on its env's model, sharded over the runs' devices. A kinematic
    study steps no physics (the arms jump to their IK targets): 0 physics steps, and no floor
    or ratio (None)."""
    from bottlefarm.bench import floor

    width = farm.n_slots * farm.cfg.ppo.n_envs
    if getattr(farm.env.cfg, "mode", "dynamic") == "kinematic":
        return {"physics_steps": 0, "bare_rate_steps_per_s": None, "floor_s": None, "ratio": None,
                "n_substeps": 0, "bare_worlds": width}
    bare = floor.bare_rate(farm.env, width, farm.sharding)  # the 'runs' mesh over the leading axis
    return {**floor.floor(env_steps * farm.env.cfg.n_substeps, bare["bare_rate_steps_per_s"], wall_s),
            "n_substeps": farm.env.cfg.n_substeps, "bare_worlds": width,
            **{k: v for k, v in bare.items() if k != "bare_rate_steps_per_s"}}


def _devices() -> dict[str, Any]:
    import jax

    dev = jax.devices()[0]
    return {"devices": len(jax.devices()), "device": dev.device_kind, "platform": dev.platform,
            "jax": jax.__version__}


def train_farm(cfg: SweepConfig) -> dict[str, Any]:
    """`bottlefarm train` of the sweep into `cfg.out_dir` (metrics, checkpoints), timed from
    its status.json: the same programs as `time_farm`, plus the per-chunk result writes."""
    from bottlefarm.train import farm as F
    from bottlefarm.train.loop import run_sweep

    status = run_sweep(cfg)
    call = status["this_call"]
    steps = cfg.n_runs * cfg.n_updates * cfg.ppo.samples_per_update
    final = [v for v in status["ep_rew_mean_last"] if v is not None]
    return {
        "n_runs": cfg.n_runs, "timesteps_per_run": cfg.total_timesteps, "n_updates": cfg.n_updates,
        "chunk_updates": cfg.chunk_updates, "env_steps": steps, "compile_s": call["compile_s"],
        "train_s": call["train_s"], "wall_s": call["wall_s"], "env_steps_per_s": steps / call["train_s"],
        "final_ep_rew_mean": float(np.mean(final)) if final else float("nan"),
        "failed_runs": len(status["failed_runs"]), "results": str(cfg.out_dir),
        **_floor(F.build_farm(cfg), steps, call["wall_s"]), **_devices(),
    }


def _sb3_worker(env_name: str, overrides: dict, ppo: dict, steps: int, seed: int) -> dict:
    """One SB3 PPO run on the CPU twin for `steps` env steps (runs in a spawned process)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger

    from bottlefarm import mjx_env

    torch.set_num_threads(1)
    env = mjx_env.make_gym(env_name, **overrides)
    n_steps = min(ppo["samples_per_update"], steps)
    model = PPO(
        "MlpPolicy", env, n_steps=n_steps, batch_size=min(ppo["batch_size"], n_steps),
        n_epochs=ppo["n_epochs"], learning_rate=ppo["learning_rate"], gamma=ppo["gamma"],
        gae_lambda=ppo["gae_lambda"], clip_range=ppo["clip_range"], ent_coef=ppo["ent_coef"],
        vf_coef=ppo["vf_coef"], max_grad_norm=ppo["max_grad_norm"], seed=seed, device="cpu",
        policy_kwargs={"net_arch": list(ppo["hidden_sizes"]), "log_std_init": ppo["log_std_init"]},
        verbose=0,
    )
    # A logger of our own: SB3's default makes a folder under /tmp on every learn() call.
    model.set_logger(Logger(folder=None, output_formats=[]))
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    wall = time.perf_counter() - t0
    return {"env_steps": int(model.num_timesteps), "wall_s": wall, "n_steps": n_steps,
            "steps_per_s": model.num_timesteps / wall}


def time_sb3(cfg: SweepConfig, steps: int, procs: int) -> dict[str, Any]:
    """SB3 alone (1 process) and `procs` processes at once; rates and the study extrapolated."""
    ppo = {**{k: getattr(cfg.ppo, k) for k in (
        "batch_size", "n_epochs", "learning_rate", "gamma", "gae_lambda", "clip_range",
        "ent_coef", "vf_coef", "max_grad_norm", "hidden_sizes", "log_std_init")},
        "samples_per_update": cfg.ppo.samples_per_update}
    args = (cfg.env, task_overrides(cfg), ppo, steps)
    ctx = multiprocessing.get_context("spawn")
    out: dict[str, Any] = {"steps_per_process": steps, "procs": procs}
    for label, n in (("alone", 1), ("parallel", procs)):
        with cf.ProcessPoolExecutor(max_workers=n, mp_context=ctx) as pool:
            t0 = time.perf_counter()
            runs = list(pool.map(_sb3_worker, *zip(*[(*args, seed) for seed in range(n)], strict=True)))
            wall = time.perf_counter() - t0  # includes process start and imports
        total = sum(r["env_steps"] for r in runs)
        learn_wall = max(r["wall_s"] for r in runs)
        out[label] = {"runs": runs, "wall_s_with_startup": wall,
                      "env_steps_per_s": total / learn_wall}
    study_steps = cfg.n_runs * cfg.n_updates * cfg.ppo.samples_per_update
    rate = out["parallel"]["env_steps_per_s"]
    out["study_env_steps"] = study_steps
    out["study_s_extrapolated"] = study_steps / rate
    out["ten_million_steps_s_extrapolated"] = 10_000_000 / rate
    out["one_process_ten_million_steps_s"] = 10_000_000 / out["alone"]["env_steps_per_s"]
    return out


def main(config: str = "configs/paper.yaml", sets: Sequence[str] = (), runs: int | None = None,
         timesteps: int | None = None, sb3_steps: int = 4096, sb3_procs: int | None = None,
         out: str = "results/bench/farm.json", results_out: str | None = None,
         sb3: bool = True) -> dict[str, Any]:
    """Time the farm (and SB3 unless `sb3` is False); with `results_out` the farm trains for
    real into that folder (as `bottlefarm train --out`), so the timed study is also kept."""
    sets = list(sets)
    if runs is not None:
        sets.append(f"n_runs={runs}")
    if timesteps is not None:
        sets.append(f"total_timesteps={timesteps}")
    if results_out is not None:
        sets.append(f"out={results_out}")
    cfg = load_sweep(config, sets)  # fails on a bad config before any compile
    from bottlefarm.train import distributed

    if distributed.initialize() > 1:  # every process times its share; process 0 reports
        import jax

        sb3 = sb3 and jax.process_index() == 0
        if jax.process_index() > 0:
            out = None
    procs = sb3_procs or os.cpu_count() or 1
    print(f"farm: {cfg.n_runs} runs x {cfg.total_timesteps} steps of {cfg.env}", flush=True)
    farm = train_farm(cfg) if results_out is not None else time_farm(cfg)
    print(f"  compile {farm['compile_s']:.1f}s, wall {farm['wall_s']:.1f}s, train "
          f"{farm['train_s']:.1f}s, {farm['env_steps_per_s']:.0f} env steps/s", flush=True)
    if farm["floor_s"] is None:
        print("  physics floor: none (kinematic: no physics steps)", flush=True)
    else:
        print(f"  physics floor {farm['floor_s']:.2f}s ({farm['physics_steps']} physics steps at bare mjx.step "
              f"{farm['bare_rate_steps_per_s']:.0f} steps/s, {farm['bare_worlds']} worlds); wall / floor "
              f"{farm['ratio']:.1f}", flush=True)
    result = {
        "benchmark": "farm", "config": str(config), "sets": sets, "sweep": cfg.to_dict(),
        "host": platform.node(), "date": datetime.date.today().isoformat(), "cpu": cpu_model(),
        "cpu_count": os.cpu_count(), "farm": farm,
        "study_farm_wall_s": farm["wall_s"],
    }
    if out is None:
        return result
    path = pathlib.Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2))  # kept if the SB3 part is killed
    if sb3:
        print(f"sb3: {sb3_steps} steps per process, alone and {procs} in parallel", flush=True)
        base = time_sb3(cfg, sb3_steps, procs)
        print(f"  alone {base['alone']['env_steps_per_s']:.0f} steps/s, {procs} procs "
              f"{base['parallel']['env_steps_per_s']:.0f} steps/s; study extrapolated "
              f"{base['study_s_extrapolated']:.0f} s ({base['study_s_extrapolated'] / 3600:.2f} h)", flush=True)
        result |= {
            "sb3": base,
            "farm_speedup_vs_sb3_parallel": farm["env_steps_per_s"] / base["parallel"]["env_steps_per_s"],
            "farm_speedup_vs_sb3_alone": farm["env_steps_per_s"] / base["alone"]["env_steps_per_s"],
            "study_speedup_vs_sb3_parallel": base["study_s_extrapolated"] / farm["wall_s"],
        }
        path.write_text(json.dumps(result, indent=2))
    print(f"wrote {path}")
    return result
