"""Sim-to-real gap (the paper's Fig. 11): one policy in its training sim and in the "real" stand-in.

(a) sim: the MJX env the policy was trained in (name and overrides from the checkpoint's or the
    zip's metadata; default `unscrew`), `runs` worlds batched (vmap), the deterministic JAX policy
    (`train.networks.policy_mean`, clipped), until each episode is done (success or truncation);
(b) "real": the CPU full-task unscrew stage (`pipeline.grasp.set_up_unscrew` then
    `pipeline.unscrew.run_unscrew`: bottle, thread, Z force control, friction grasps), the same
    weights as an SB3 model, with the imperfections of `evaluation.realism.RealismConfig`
    (latency, joint calibration offsets, softer servos, F/T noise and bias, observation noise,
    held-out pitch and friction), one `RealWorld` draw per run (seed `seed + i`).

Both record the relative angle dtheta = theta_l - theta_r (Eq. 5) at the start and after every
control step; the "real" curve ends when the thread releases the cap (the lift is not part of
it). Curves are padded with their final value to a common length, and compared:

- `rmse_rad`: RMSE between the mean curves over the common steps;
- `steps_to_goal_diff`: mean steps until |pi - dtheta| < the env's `success_tol_rad`, real - sim;
- `success_rate` of each (sim: the env's success; real: the stage's, the cap released and lifted
  off) and `goal_reached_rate` (the same angle criterion for both);
- `final_angle_gap_rad`: |mean final angle real - mean final angle sim|.

Writes `<out_dir>/fig11.png` (mean +- std bands, goal pi dashed, and the mean curves' difference
below, like the paper's figure) and `<out_dir>/gap.json` (the metrics, both mean/std curves, the
realism settings and draws, the policy source). Default: 5 runs per side.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from bottlefarm.common.errors import UserError, check_at_least, describe_yaml_error
from bottlefarm.evaluation import policies
from bottlefarm.evaluation.realism import RealismConfig, RealWorld
from bottlefarm.mjx_env.task import ENV_NAMES

GOAL_RAD = math.pi
DEFAULT_RUNS = 5


@dataclasses.dataclass
class Curves:
    """Relative-angle curves of several runs (ragged) and their outcomes."""

    angles: list[np.ndarray]  # per run [n_i + 1]: dtheta (rad) at the start and after each control step
    success: np.ndarray  # [runs] bool

    @property
    def runs(self) -> int:
        return len(self.angles)

    @property
    def length(self) -> int:
        return max(a.shape[0] for a in self.angles)

    def padded(self, length: int | None = None) -> np.ndarray:
        """`[runs, length]`, each run padded with its final value."""
        length = length or self.length
        out = np.empty((self.runs, length))
        for i, a in enumerate(self.angles):
            n = min(a.shape[0], length)
            out[i, :n] = a[:n]
            out[i, n:] = a[n - 1]
        return out

    def steps_to_goal(self, tol_rad: float) -> np.ndarray:
        """`[runs]` first control step with |pi - dtheta| < tol (NaN: never)."""
        out = np.full(self.runs, np.nan)
        for i, a in enumerate(self.angles):
            hit = np.flatnonzero(np.abs(GOAL_RAD - a) < tol_rad)
            if hit.size:
                out[i] = float(hit[0])
        return out

    def final(self) -> np.ndarray:
        return np.array([a[-1] for a in self.angles])


def _stat(x: np.ndarray) -> tuple[float | None, float | None]:
    x = x[np.isfinite(x)]
    return (float(x.mean()), float(x.std())) if x.size else (None, None)


def _side(c: Curves, tol_rad: float) -> dict[str, Any]:
    steps = c.steps_to_goal(tol_rad)
    s_mean, s_std = _stat(steps)
    f_mean, f_std = _stat(c.final())
    return {
        "runs": c.runs, "success_rate": float(np.mean(c.success)),
        "goal_reached_rate": float(np.mean(np.isfinite(steps))),
        "steps_to_goal_mean": s_mean, "steps_to_goal_std": s_std,
        "steps_to_goal": [None if not np.isfinite(s) else s for s in steps],
        "final_angle_rad_mean": f_mean, "final_angle_rad_std": f_std,
        "final_goal_error_rad_mean": float(np.mean(np.abs(GOAL_RAD - c.final()))),
    }


def gap_metrics(sim: Curves, real: Curves, tol_rad: float) -> dict[str, Any]:
    """The gap between two sets of curves (see the module doc); JSON-ready."""
    length = max(sim.length, real.length)
    ms, mr = sim.padded(length).mean(0), real.padded(length).mean(0)
    a, b = _side(sim, tol_rad), _side(real, tol_rad)
    diff = None
    if a["steps_to_goal_mean"] is not None and b["steps_to_goal_mean"] is not None:
        diff = b["steps_to_goal_mean"] - a["steps_to_goal_mean"]
    return {
        "steps": length, "goal_rad": GOAL_RAD, "success_tol_rad": tol_rad,
        "rmse_rad": float(np.sqrt(np.mean((ms - mr) ** 2))), "max_abs_diff_rad": float(np.max(np.abs(ms - mr))),
        "steps_to_goal_diff": diff,
        "final_angle_gap_rad": abs(b["final_angle_rad_mean"] - a["final_angle_rad_mean"]),
        "sim": a, "real": b,
    }


# --- (a) the training sim, batched in MJX -----------------------------------------------------

def sim_curves(params, env_name: str, overrides: dict, runs: int, seed: int = 0, batched=None) -> Curves:
    """The deterministic JAX policy in the MJX env, `runs` worlds (keys from `seed`).

    `batched` may pass `(env, reset, step, width)` (jitted, vmapped over `width` worlds) to reuse
    a compile, as `deploy.closed_loop.mjx_episodes` takes; runs then go `width` at a time.
    """
    policies.prepare_jax()
    import jax
    import jax.numpy as jnp

    from bottlefarm import mjx_env
    from bottlefarm.mjx_env import episodes
    from bottlefarm.train import networks

    if batched is None:
        # a few dozen episodes compile for longer than they step: the CPU's lighter options
        batched = mjx_env.jit_batched(mjx_env.make(env_name, **overrides), runs, short_run=runs <= 64)
    env, reset, step, width = batched
    act = networks.jit_deterministic_action
    params = jax.tree_util.tree_map(jnp.asarray, params)
    n_total = -(-runs // width) * width
    keys = jax.random.split(jax.random.PRNGKey(seed), n_total)
    angles, success = [], []
    for start in range(0, n_total, width):
        s = reset(keys[start:start + width])
        recorded = [np.asarray(s.info["relative_angle"], float)]
        _, ok, ends = episodes.run_until_done(
            s, step, lambda o: act(params, o), env.cfg.max_episode_steps,
            on_step=lambda st, rec=recorded: rec.append(np.asarray(st.info["relative_angle"], float)))
        rows = np.stack(recorded, 1)  # [width, steps + 1]
        angles += [rows[i, : ends[i] + 1].copy() for i in range(width)]
        success.append(ok)
    return Curves(angles=angles[:runs], success=np.concatenate(success)[:runs])


# --- (b) the "real" stand-in: the CPU full-task unscrew stage ------------------------------------

def real_curves(model, runs: int, realism: RealismConfig, seed: int = 0,
                time_limit_s: float | None = None) -> tuple[Curves, list[dict[str, Any]]]:
    """The SB3 policy `model` in the CPU unscrew stage with `realism`; run i draws with seed `seed + i`.

    Returns the curves (until the thread releases the cap, or the failure) and per-run records
    (the stage's summary and the realism draws). `time_limit_s` replaces the stage's limit.
    """
    import mujoco

    from bottlefarm.assets import scenes
    from bottlefarm.pipeline import grasp, unscrew

    cfg = unscrew.UnscrewConfig() if time_limit_s is None else unscrew.UnscrewConfig(time_limit_s=time_limit_s)
    base = scenes.load("full_task").__copy__()
    handed = mujoco.MjData(base)
    hand_over = grasp.set_up_unscrew(base, handed)  # the same for every run: the draws apply after it
    angles, success, records = [], [], []
    for i in range(runs):
        m = base.__copy__()
        d = mujoco.MjData(m)
        mujoco.mj_copyData(d, m, handed)
        world = RealWorld(realism, seed + i)
        world.apply_to_model(m)
        r = unscrew.run_unscrew(m, d, model, cfg, k_b_n=hand_over.k_b_n, realism=world)
        angles.append(r.relative_angle_rad[~r.lifting].copy())
        success.append(r.success)
        records.append({**r.summary(), "realism_draws": world.draws()})
    return Curves(angles=angles, success=np.array(success, bool)), records


# --- Fig. 11 ------------------------------------------------------------------------------------

def plot_fig11(sim: Curves, real: Curves, out: pathlib.Path, labels=("simulation", '"real" (CPU full task)')) -> None:
    """Relative angle over control steps, mean +- std over runs; goal pi dashed; |mean difference| below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    length = max(sim.length, real.length)
    steps = np.arange(length)
    fig, (ax, ax_err) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    means = []
    for c, label, color in ((sim, labels[0], "tab:blue"), (real, labels[1], "tab:orange")):
        x = c.padded(length)
        m, s = x.mean(0), x.std(0)
        means.append(m)
        ax.plot(steps, m, color=color, label=f"{label} (n={c.runs})")
        ax.fill_between(steps, m - s, m + s, color=color, alpha=0.25, linewidth=0)
    ax.axhline(GOAL_RAD, color="k", linestyle="--", linewidth=1, label="goal $\\pi$")
    ax.set_ylabel("relative angle $\\Delta\\theta$ (rad)")
    ax.legend(loc="lower right")
    ax.set_title("Relative angle over steps, simulation vs \"real\" (mean $\\pm$ std)")
    ax_err.plot(steps, np.abs(means[0] - means[1]), color="tab:red")
    ax_err.set_ylabel("|error| (rad)")
    ax_err.set_xlabel("control step (0.1 s)")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


# --- the whole comparison --------------------------------------------------------------------------

def run_gap(policy: str | pathlib.Path | policies.LoadedPolicy, runs: int = DEFAULT_RUNS,
            out_dir: str | pathlib.Path | None = "results/gap", realism: RealismConfig | None = None, *,
            seed: int = 0, sim_env: str | None = None, sim_overrides: dict | None = None,
            real_time_limit_s: float | None = None, sim_batched=None) -> dict[str, Any]:
    """Run the policy in its training sim and in the "real" stand-in, compare, write fig11.png and
    gap.json under `out_dir` (None: write nothing). Returns gap.json's content.

    `realism`: default `RealismConfig()`; `RealismConfig.off()` for none. The sim side steps the
    policy's training env with its run's overrides (`LoadedPolicy.training_overrides`), or
    `sim_env` from no overrides; `sim_overrides` (TaskConfig fields) go over either, and a
    combination the scene cannot run is a `UserError`. `real_time_limit_s`: default the sim
    episode's length (`max_episode_steps` control steps), so both get the same horizon.
    `sim_batched`: `(env, reset, step, width)` to reuse a compiled MJX env (its env is then used).
    """
    if runs < 1:
        raise ValueError(f"gap runs={runs}: need at least 1")
    if real_time_limit_s is not None and not real_time_limit_s > 0:
        raise ValueError(f"gap real_time_limit_s={real_time_limit_s}: need a time > 0 s")
    policies.prepare_jax()
    realism = RealismConfig() if realism is None else realism
    pol = policy if isinstance(policy, policies.LoadedPolicy) else policies.load_policy(policy)
    env_name = sim_env or pol.env
    base = pol.training_overrides() if env_name == pol.env else {}
    overrides = {**base, **(sim_overrides or {})}
    if sim_batched is None:
        from bottlefarm.mjx_env import task

        try:  # before the sim compiles
            task.check_scene(env_name, task.make_task_config(**overrides))
        except (TypeError, ValueError) as e:
            raise UserError(f"the sim side's env {env_name!r} with {overrides} cannot run: {e} "
                            f"(--sim-env, --sim-set)") from None
    t0 = time.perf_counter()
    sim = sim_curves(pol.params, env_name, overrides, runs, seed, batched=sim_batched)
    t_sim = time.perf_counter() - t0
    if sim_batched is not None:
        env_name, overrides, env_cfg = sim_batched[0].scene, None, sim_batched[0].cfg
    else:
        from bottlefarm.mjx_env import task

        env_cfg = task.make_task_config(**overrides)
    limit = real_time_limit_s if real_time_limit_s is not None else env_cfg.max_episode_steps * env_cfg.control_dt_s
    t0 = time.perf_counter()
    real, records = real_curves(pol.sb3, runs, realism, seed, time_limit_s=limit)
    t_real = time.perf_counter() - t0
    metrics = gap_metrics(sim, real, env_cfg.success_tol_rad)
    metrics["real"]["records"] = records
    out = {
        **metrics,
        "policy": pol.source,
        "sim_env": {"name": env_name, "overrides": overrides, "config": dataclasses.asdict(env_cfg)},
        "realism": realism.to_dict(),
        "real_time_limit_s": limit,
        "seed": seed,
        "wall_s": {"sim": t_sim, "real": t_real},
    }
    length = out["steps"]
    for name, c in (("sim", sim), ("real", real)):
        x = c.padded(length)
        out[f"curve_{name}"] = {"mean": x.mean(0).tolist(), "std": x.std(0).tolist()}
    if out_dir is not None:
        out_dir = pathlib.Path(out_dir)
        plot_fig11(sim, real, out_dir / "fig11.png")
        (out_dir / "gap.json").write_text(json.dumps(out, indent=2))
    return out


def _parse_sets(items: Sequence[str], what: str) -> dict[str, Any]:
    """`--<what> KEY=VALUE` items -> {key: YAML value}; a malformed item is a `UserError` naming it."""
    import yaml

    from bottlefarm.train.keyvalue import parse_sets

    out = {}
    for item in items or ():
        try:
            out.update(parse_sets([item], what))
        except ValueError as e:  # names the option and the item
            raise UserError(str(e)) from None
        except yaml.YAMLError as e:
            raise UserError(f"--{what} {item}: {describe_yaml_error(e, item)}") from None
    return out


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(
        prog="bottlefarm gap", description=__doc__.split("\n")[0],
        epilog="bottlefarm gap --grid ... runs the robustness grid instead (pitch x friction, "
               "one or several --policy LABEL=PATH); see bottlefarm gap --grid --help")
    p.add_argument("--policy", required=True, help="SB3 policy.zip, farm checkpoint folder or sweep folder")
    p.add_argument("--runs", type=int, default=DEFAULT_RUNS, help=f"runs on each side (default {DEFAULT_RUNS})")
    p.add_argument("--out", default="results/gap",
                   help="output folder for fig11.png and gap.json (default results/gap)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first run, run i using seed + i (default 0)")
    p.add_argument("--realism", action="append", metavar="KEY=VALUE",
                   help="override a RealismConfig field, e.g. latency_steps=3 or friction_range_nm=[0.6,0.8]")
    p.add_argument("--no-realism", action="store_true", help="start from RealismConfig.off() instead of the defaults")
    p.add_argument("--sim-env", default=None,
                   help=f"MJX env instead of the policy's training env ({', '.join(ENV_NAMES)})")
    p.add_argument("--sim-set", action="append", metavar="KEY=VALUE",
                   help="TaskConfig override of the sim env, over the policy's training env (repeatable)")
    p.add_argument("--real-time-limit-s", type=float, default=None,
                   help="time limit of a real-side unscrew, s (default: the sim episode's length)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """`bottlefarm gap ...`; a bad option raises a `UserError` (`bottlefarm.cli` reports it, exit 2)."""
    args = build_parser().parse_args(argv)
    if args.runs < 1:
        raise UserError(f"--runs {args.runs}: need at least 1 run on each side")
    if args.real_time_limit_s is not None and not args.real_time_limit_s > 0:
        raise UserError(f"--real-time-limit-s {args.real_time_limit_s}: need a time > 0 s")
    check_at_least({"--seed": (args.seed, 0, "run seeds")})
    if args.sim_env is not None and args.sim_env not in ENV_NAMES:
        raise UserError(f"--sim-env {args.sim_env!r}: unknown env; expected one of {', '.join(ENV_NAMES)}")
    base = RealismConfig.off() if args.no_realism else RealismConfig()
    realism = RealismConfig.from_dict(_parse_sets(args.realism, "realism"), base)
    sim_overrides = _parse_sets(args.sim_set, "sim-set") if args.sim_set else None
    if sim_overrides:
        from bottlefarm.mjx_env import task

        try:  # before the policy loads or the sim compiles
            task.make_task_config(**sim_overrides)
        except (TypeError, ValueError) as e:
            raise UserError(f"--sim-set: {e}") from None
    res = run_gap(args.policy, args.runs, args.out, realism, seed=args.seed, sim_env=args.sim_env,
                  sim_overrides=sim_overrides, real_time_limit_s=args.real_time_limit_s)
    keys = ("rmse_rad", "steps_to_goal_diff", "final_angle_gap_rad")
    print(json.dumps({**{k: res[k] for k in keys},
                      **{f"{s}_{k}": res[s][k] for s in ("sim", "real")
                         for k in ("success_rate", "steps_to_goal_mean")}}, indent=2))
    print(f"wrote {pathlib.Path(args.out) / 'fig11.png'}, {pathlib.Path(args.out) / 'gap.json'}")
    return 0


if __name__ == "__main__":
    from bottlefarm import cli

    raise SystemExit(cli.main(["gap", *sys.argv[1:]]))
