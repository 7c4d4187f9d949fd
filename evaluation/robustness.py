"""Robustness of one or several policies across thread pitch x cap friction, in MJX `unscrew_thread`.

A grid that extends beyond the training ranges (pitch 1.5-4.5 mm/turn x friction 0.05-1.0 N*m;
configs/paper.yaml trains on 2.0-3.5 mm/turn x 0.1-0.6 N*m), `episodes` episodes per cell. All
cells x episodes run as one batch of worlds through one jitted, vmapped step (one compile for every
cell and every policy: the params are an argument): after `reset`, each world's
`state.info["pitch"]` / `["friction"]` are overwritten with its cell's values, which the env's
`world_model(params)` reads in every `step` (reset's kinematics do not depend on them).

The env steps the physics the policies trained with (their physics step, integrator, servo ramp
and solver options, `training_physics`; the env's defaults for policies of another env), the
other worlds' parameters nominal. A deterministic policy in a noiseless world repeats one
episode, so the grid env adds a little observation noise by default (`DEFAULT_ENV_OVERRIDES`)
and the episodes of a cell differ.

`--side real` runs the same grid in the CPU full-task unscrew stage instead (the "real"
stand-in of `bottlefarm gap`: friction grasps that can slip, Z force control, realism
defaults), one episode at a time; it writes robustness_real.png / .json.

Per cell: success rate (Eq. 5 met with the cap itself turned most of the way, `CAP_TURN_FRACTION`:
a grip that slipped meets Eq. 5 without opening anything) and mean steps to goal (successful episodes). Writes
`<out_dir>/robustness.png` (heatmaps side by side per policy, success on top and steps below,
each policy's training DR range outlined) and `<out_dir>/robustness.json`.

Defaults are CPU-sized: 4 x 4 cells x 4 episodes = 64 worlds in one batch. The full study,
`--pitches 5 --frictions 5 --episodes 8` (200 worlds, one batch), is sized for a GPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from bottlefarm.common.errors import UserError, check_at_least
from bottlefarm.evaluation import policies
from bottlefarm.evaluation.realism import MM_PER_TURN_TO_M_PER_RAD

ENV = "unscrew_thread"
DEFAULT_PITCH_MM = (1.5, 4.5)
DEFAULT_FRICTION_NM = (0.05, 1.0)
DEFAULT_N = 4  # the full study: 5 x 5 x 8 (GPU)
DEFAULT_EPISODES = 4
DEFAULT_ENV_OVERRIDES = {"obs_noise": 0.002}


def grid_axes(pitch_mm=DEFAULT_PITCH_MM, friction_nm=DEFAULT_FRICTION_NM, n_pitch: int = DEFAULT_N,
              n_friction: int = DEFAULT_N) -> tuple[np.ndarray, np.ndarray]:
    """Evenly spaced pitches (mm/turn) `[n_pitch]` and frictions (N*m) `[n_friction]` over the ranges."""
    return np.linspace(*pitch_mm, n_pitch), np.linspace(*friction_nm, n_friction)


def world_table(pitches_mm: np.ndarray, frictions_nm: np.ndarray, episodes: int):
    """Per world `[n_pitch * n_friction * episodes]`: pitch (m/rad), friction (N*m), cell index
    (row-major: pitch i, friction j -> i * n_friction + j)."""
    P, F = np.meshgrid(np.asarray(pitches_mm, float), np.asarray(frictions_nm, float), indexing="ij")
    cell = np.repeat(np.arange(P.size), episodes)
    return P.ravel()[cell] * MM_PER_TURN_TO_M_PER_RAD, F.ravel()[cell], cell


class GridPhysicsError(UserError, ValueError):
    """The grid's policies trained under different physics (`training_physics`)."""


def training_physics(loaded: Mapping[str, policies.LoadedPolicy]) -> dict[str, Any]:
    """The TaskConfig overrides the policies trained `unscrew_thread` under, less what the grid
    sets itself (the DR ranges and noise stds: each cell is one pitch and friction, the rest
    nominal): their physics step, integrator, servo ramp, solver and task options, so that a
    policy meets the dynamics it trained with. Policies of another env add nothing. Raises where
    two policies trained under different values (a grid steps one env for all of them)."""
    from bottlefarm.mjx_env import task  # pure Python: no JAX import

    out: dict[str, Any] = {}
    owner: dict[str, str] = {}
    for label, pol in loaded.items():
        if pol.env != ENV:
            continue
        for key, value in pol.training_overrides().items():
            if key in task.DR_FIELDS:
                continue
            value = tuple(value) if isinstance(value, list) else value
            if key in out and out[key] != value:
                raise GridPhysicsError(f"grid policies {owner[key]!r} and {label!r} trained under different "
                                 f"{key} ({out[key]!r} and {value!r}); one grid steps one env, so map them "
                                 f"in separate runs")
            out.setdefault(key, value)
            owner.setdefault(key, label)
    return out


def make_batched(env_overrides: Mapping[str, Any] | None, width: int):
    """`(env, reset, step, width)` for `unscrew_thread`, jitted and vmapped over `width` worlds."""
    policies.prepare_jax()
    from bottlefarm import mjx_env

    env = mjx_env.make(ENV, **dict(DEFAULT_ENV_OVERRIDES if env_overrides is None else env_overrides))
    return mjx_env.jit_batched(env, width)


def grid_episodes(params, pitch_m_per_rad: np.ndarray, friction_nm: np.ndarray, batched,
                  seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The deterministic JAX policy on worlds with the given pitch and friction `[N]`:
    (success `[N]` bool: Eq. 5 met and the cap turned `CAP_TURN_FRACTION` of the way on the
    bottle, steps to done `[N]`). Runs `width` worlds at a time (the last chunk
    padded with repeats, so the compiled shapes never change)."""
    import jax
    import jax.numpy as jnp

    from bottlefarm.mjx_env import episodes
    from bottlefarm.train import networks

    env, reset, step, width = batched
    if not env.has_thread:
        raise ValueError(f"the grid needs an env with the thread (unscrew_thread), got scene {env.scene!r}")
    act = networks.jit_deterministic_action
    params = jax.tree_util.tree_map(jnp.asarray, params)
    n = len(pitch_m_per_rad)
    n_total = -(-n // width) * width
    idx = np.arange(n_total) % n
    keys = jax.random.split(jax.random.PRNGKey(seed), n_total)
    succ, steps = np.zeros(n_total, bool), np.zeros(n_total, int)
    for start in range(0, n_total, width):
        sl = slice(start, start + width)
        s = reset(keys[sl])
        s = s.replace(info={**s.info, "pitch": jnp.asarray(pitch_m_per_rad[idx[sl]], jnp.float32),
                            "friction": jnp.asarray(friction_nm[idx[sl]], jnp.float32)})
        caps: list[np.ndarray] = []
        _, ok, steps[sl] = episodes.run_until_done(
            s, step, lambda o: act(params, o), env.cfg.max_episode_steps,
            on_step=lambda st, rec=caps: rec.append(np.asarray(st.info["cap_angle_rad"], float)))
        cap_at_done = np.stack(caps, 1)[np.arange(width), np.minimum(steps[sl], len(caps)) - 1]
        # Eq. 5 is met by the grippers' relative angle; a grip that slipped met it without turning
        # the cap, so success also needs the cap itself turned most of the way on the bottle.
        succ[sl] = ok & (cap_at_done >= CAP_TURN_FRACTION * (math.pi - env.cfg.success_tol_rad))
    return succ[:n], steps[:n]


def real_grid_episodes(sb3_model, pitch_m_per_rad: np.ndarray, friction_nm: np.ndarray,
                       seed: int = 0, tol_rad: float = 0.05) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """The SB3 policy in the CPU full-task unscrew stage (friction grasps, Z force control and
    `RealismConfig`'s defaults) with each world's pitch and friction `[N]`: (success `[N]`
    bool, control steps to |pi - dtheta| < tol `[N]`, the step limit where never, and each
    episode's realism draws).

    Success is the stage's own: the cap left the thread with neither grasp slipping."""
    import dataclasses as dc

    from bottlefarm.evaluation import gap
    from bottlefarm.evaluation.realism import RealismConfig

    succ, steps, draws = np.zeros(len(pitch_m_per_rad), bool), np.zeros(len(pitch_m_per_rad), int), []
    limit = real_step_limit()
    for i, (p, f) in enumerate(zip(pitch_m_per_rad, friction_nm, strict=True)):
        p_mm = float(p) / MM_PER_TURN_TO_M_PER_RAD
        realism = dc.replace(RealismConfig(), pitch_ranges_mm_per_turn=((p_mm, p_mm),),
                             friction_range_nm=(float(f), float(f)))
        curves, records = gap.real_curves(sb3_model, 1, realism, seed + i)
        draws.append(records[0]["realism_draws"])
        hit = curves.steps_to_goal(tol_rad)[0]
        succ[i] = bool(curves.success[0])
        steps[i] = int(hit) if np.isfinite(hit) else limit
    return succ, steps, draws


def real_step_limit() -> int:
    """The real side's episode length in control steps: the full-task unscrew stage's time limit
    over its control step (20 s / 0.1 s = 200)."""
    from bottlefarm.pipeline import unscrew

    cfg = unscrew.UnscrewConfig()
    return int(round(cfg.time_limit_s / cfg.task.control_dt_s))


CAP_TURN_FRACTION = 0.8
"""A sim episode succeeds where Eq. 5 is met and the cap turned at least this fraction of
pi - tol on the bottle. The grip's hold is compliant: under the nominal 5 N*m grip the cap lags
the grippers by about 0.25 rad per N*m of cap friction when Eq. 5 is met (0.01 rad at 0.05 N*m,
0.33 rad at 1.5 N*m, i.e. still 89 % of the turn), while a grip that slips leaves the cap far
behind (a 0.15 N*m grip on a 1 N*m cap: it hardly turns)."""
SIDES = ("sim", "real")

def _training_box(pol: policies.LoadedPolicy) -> dict[str, list[float]] | None:
    """The policy's training pitch (mm/turn) and friction ranges, if it trained with the thread."""
    if pol.env != ENV:
        return None
    from bottlefarm.mjx_env import task

    cfg = task.make_task_config(**pol.training_overrides())
    return {"pitch_mm_per_turn": [p / MM_PER_TURN_TO_M_PER_RAD for p in cfg.pitch_range_m_per_rad],
            "friction_nm": list(cfg.friction_range_nm)}


def plot_heatmaps(res: dict[str, Any], out: pathlib.Path) -> None:
    """Success rate (top) and mean steps to goal (bottom) per cell, one column per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patches as mpatches
    import matplotlib.pyplot as plt

    labels = list(res["policies"])
    P, F = np.asarray(res["pitches_mm_per_turn"]), np.asarray(res["frictions_nm"])
    fig, axes = plt.subplots(2, len(labels), figsize=(4.2 * len(labels) + 0.8, 7.5), squeeze=False)
    dp = (P[1] - P[0]) if P.size > 1 else 1.0
    df = (F[1] - F[0]) if F.size > 1 else 1.0
    extent = (F[0] - df / 2, F[-1] + df / 2, P[0] - dp / 2, P[-1] + dp / 2)
    max_steps = res["max_episode_steps"]
    marks = set()  # which training-range marks were drawn, for the legend line
    for k, label in enumerate(labels):
        r = res["policies"][label]
        for row, (key, cmap, vmax, title) in enumerate((
                ("success_rate", "viridis", 1.0, "success rate"),
                ("steps_to_goal_mean", "magma_r", max_steps, "mean steps to goal"))):
            ax = axes[row, k]
            z = np.array(r[key], dtype=float)  # None -> nan
            im = ax.imshow(z, origin="lower", aspect="auto", extent=extent, cmap=cmap, vmin=0, vmax=vmax)
            for i, p in enumerate(P):
                for j, f in enumerate(F):
                    txt = "-" if not np.isfinite(z[i, j]) else (f"{z[i, j]:.2f}" if row == 0 else f"{z[i, j]:.0f}")
                    dark = np.isfinite(z[i, j]) and (z[i, j] < 0.5 if row == 0 else z[i, j] > 0.6 * vmax)
                    ax.text(f, p, txt, ha="center", va="center", fontsize=8, color="w" if dark else "k")
            box = r.get("training_box")
            if box:
                (p0, p1), (f0, f1) = box["pitch_mm_per_turn"], box["friction_nm"]
                no_dr = p1 - p0 < 1e-6 or f1 - f0 < 1e-6  # the one trained world
                marks.add("x" if no_dr else "box")
                if no_dr:
                    ax.plot([(f0 + f1) / 2], [(p0 + p1) / 2], "rx", markersize=10, markeredgewidth=2)
                else:
                    ax.add_patch(mpatches.Rectangle((f0, p0), f1 - f0, p1 - p0, fill=False,
                                                    edgecolor="r", linewidth=1.5, linestyle="--"))
            trained = "" if r.get("train_env", ENV) == ENV else f" (trained on {r['train_env']})"
            ax.set_title(f"{label}{trained}: {title}", fontsize=10)
            ax.set_xlabel("cap friction (N·m)")
            ax.set_ylabel("thread pitch (mm/turn)")
            fig.colorbar(im, ax=ax, fraction=0.046)
    legend = [text for mark, text in (("box", "red dashed: training DR range"),
                                       ("x", "x: the one training world without DR")) if mark in marks]
    title = f"{res['env']}, {res['episodes_per_cell']} episodes/cell"
    fig.suptitle(title + (f"\n({'; '.join(legend)})" if legend else ""), fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def run_grid(policies_by_label: Mapping[str, str | pathlib.Path | policies.LoadedPolicy],
             pitches: Sequence[float] | None = None, frictions: Sequence[float] | None = None,
             out_dir: str | pathlib.Path | None = "results/gap", *, episodes: int = DEFAULT_EPISODES, seed: int = 0,
             env_overrides: Mapping[str, Any] | None = None, batched=None, batch_size: int | None = None,
             side: str = "sim") -> dict[str, Any]:
    """Success rate and mean steps to goal of each policy over pitch (mm/turn) x friction (N*m).

    `side`: "sim" (MJX `unscrew_thread`, batched) or "real" (the CPU full-task unscrew stage,
    one episode at a time: the cap is held by friction, so it can slip).

    `pitches`/`frictions`: the grid's values (default `grid_axes()`: 4 x 4 over 1.5-4.5 mm/turn
    x 0.05-1.0 N*m). `env_overrides`: TaskConfig overrides of `unscrew_thread` (default
    `DEFAULT_ENV_OVERRIDES` over the policies' training physics, `training_physics`).
    `batched`: `(env, reset, step, width)` to reuse a compiled env (its overrides then apply);
    otherwise one is compiled with `batch_size` worlds (default all cells x episodes). Writes
    robustness.png / robustness.json under `out_dir` (None: nothing).
    """
    if not policies_by_label:
        raise ValueError("run_grid needs at least one policy (label -> path)")
    if episodes < 1:
        raise ValueError(f"grid episodes={episodes}: need at least 1 per cell")
    policies.prepare_jax()
    dp, df = grid_axes()
    P = np.asarray(dp if pitches is None else pitches, float)
    F = np.asarray(df if frictions is None else frictions, float)
    if P.ndim != 1 or F.ndim != 1 or (P <= 0).any() or (F < 0).any():
        raise ValueError(f"grid pitches {P.tolist()} (mm/turn, > 0) and frictions {F.tolist()} (N*m, >= 0): "
                         f"need 1-D lists")
    if side not in SIDES:
        raise ValueError(f"grid side={side!r}: expected one of {SIDES}")
    if side == "real" and (batch_size is not None or batched is not None or env_overrides is not None):
        raise ValueError("grid side='real' steps the CPU full task one episode at a time: batch_size, batched "
                         "and env_overrides (--batch-size) apply to the MJX sim side only")
    pitch, fric, cell = world_table(P, F, episodes)
    loaded = {label: src if isinstance(src, policies.LoadedPolicy) else policies.load_policy(src)
              for label, src in policies_by_label.items()}  # fail on a bad path before the compile
    t0 = time.perf_counter()
    res: dict[str, Any] = {
        "pitches_mm_per_turn": P.tolist(), "frictions_nm": F.tolist(), "episodes_per_cell": episodes,
        "seed": seed, "side": side, "policies": {},
    }
    if side == "sim":
        if batched is None:
            if env_overrides is None:  # the policies' own physics, with the grid's default noise
                env_overrides = {**DEFAULT_ENV_OVERRIDES, **training_physics(loaded)}
            batched = make_batched(env_overrides, batch_size or len(pitch))
        env = batched[0]
        res |= {"env": ENV, "env_config": dataclasses.asdict(env.cfg), "max_episode_steps": env.cfg.max_episode_steps}
    else:
        from bottlefarm.evaluation.realism import RealismConfig

        # The default realism with each cell's own pitch and friction (`real_grid_episodes`).
        realism = RealismConfig().to_dict() | {"pitch_ranges_mm_per_turn": "per cell", "friction_range_nm": "per cell"}
        res |= {"env": "CPU full-task unscrew stage", "realism": realism, "max_episode_steps": real_step_limit()}
    for label, pol in loaded.items():
        t1 = time.perf_counter()
        if side == "sim":
            ok, steps = grid_episodes(pol.params, pitch, fric, batched, seed)
        else:
            ok, steps, _ = real_grid_episodes(pol.sb3, pitch, fric, seed)
        rate = np.zeros(P.size * F.size)
        mean_steps = np.full(P.size * F.size, np.nan)
        for c in range(rate.size):
            m = cell == c
            rate[c] = ok[m].mean()
            if ok[m].any():
                mean_steps[c] = steps[m][ok[m]].mean()
        shape = (P.size, F.size)
        res["policies"][label] = {
            "source": pol.source, "train_env": pol.env, "training_box": _training_box(pol),
            "success_rate": rate.reshape(shape).tolist(),
            "steps_to_goal_mean": [[None if not math.isfinite(v) else float(v) for v in row]
                                   for row in mean_steps.reshape(shape)],
            "overall_success_rate": float(ok.mean()), "wall_s": time.perf_counter() - t1,
        }
    res["wall_s"] = time.perf_counter() - t0
    if out_dir is not None:
        out_dir = pathlib.Path(out_dir)
        stem = "robustness" if side == "sim" else "robustness_real"
        res["png"], res["json"] = f"{stem}.png", f"{stem}.json"
        plot_heatmaps(res, out_dir / res["png"])
        (out_dir / res["json"]).write_text(json.dumps(res, indent=2))
    return res


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="bottlefarm gap --grid", description=__doc__.split("\n")[0])
    p.add_argument("--policy", action="append", required=True, metavar="[LABEL=]PATH",
                   help="policy (SB3 zip, checkpoint or sweep folder), repeatable; LABEL defaults to the file name")
    p.add_argument("--pitch-range", type=float, nargs=2, default=DEFAULT_PITCH_MM, metavar=("LOW", "HIGH"),
                   help="thread pitch, mm/turn (default {:g} {:g})".format(*DEFAULT_PITCH_MM))
    p.add_argument("--friction-range", type=float, nargs=2, default=DEFAULT_FRICTION_NM, metavar=("LOW", "HIGH"),
                   help="cap friction, N*m (default {:g} {:g})".format(*DEFAULT_FRICTION_NM))
    p.add_argument("--pitches", type=int, default=DEFAULT_N, help="grid rows (default %(default)s)")
    p.add_argument("--frictions", type=int, default=DEFAULT_N, help="grid columns (default %(default)s)")
    p.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="episodes per cell (default %(default)s)")
    p.add_argument("--batch-size", type=int, default=None, help="worlds per jitted step (default: all)")
    p.add_argument("--side", choices=SIDES, default="sim",
                   help="sim: MJX unscrew_thread (batched); real: the CPU full-task unscrew stage (grasps can slip)")
    p.add_argument("--out", default="results/gap",
                   help="output folder for robustness.png and .json, robustness_real.* with --side real "
                        "(default results/gap)")
    p.add_argument("--seed", type=int, default=0, help="seed of the episodes' draws (default 0)")
    return p


def parse_policies(items: Sequence[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        label, sep, path = item.partition("=")
        if not sep:
            label, path = pathlib.Path(item).stem if pathlib.Path(item).is_file() else pathlib.Path(item).name, item
        if label in out:
            raise ValueError(f"policy label {label!r} given twice: use LABEL=PATH")
        out[label] = path
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """`bottlefarm gap --grid ...`; a bad option raises a `UserError` (`bottlefarm.cli` reports it, exit 2)."""
    args = build_parser().parse_args(argv)
    try:
        pols = parse_policies(args.policy)
    except ValueError as e:
        raise UserError(str(e)) from None
    check_at_least({"--pitches": (args.pitches, 1, "grid rows"), "--frictions": (args.frictions, 1, "grid columns"),
                    "--episodes": (args.episodes, 1, "episodes per cell"),
                    "--batch-size": (args.batch_size, 1, "worlds per jitted step"),
                    "--seed": (args.seed, 0, "episode seeds")})
    for option, (lo, hi) in (("--pitch-range", args.pitch_range), ("--friction-range", args.friction_range)):
        if not 0 < lo <= hi:
            raise UserError(f"{option} {lo:g} {hi:g}: need 0 < LOW <= HIGH")
    P, F = grid_axes(tuple(args.pitch_range), tuple(args.friction_range), args.pitches, args.frictions)
    try:
        res = run_grid(pols, P, F, args.out, episodes=args.episodes, seed=args.seed, batch_size=args.batch_size,
                       side=args.side)
    except UserError:  # e.g. a CheckpointError, which is a ValueError too
        raise
    except ValueError as e:  # names the policy or option
        raise UserError(str(e)) from e
    rates = {k: {"overall_success_rate": v["overall_success_rate"]} for k, v in res["policies"].items()}
    print(json.dumps(rates, indent=2))
    print(f"wrote {pathlib.Path(args.out) / res['png']}, {pathlib.Path(args.out) / res['json']}")
    return 0


if __name__ == "__main__":
    from bottlefarm import cli

    raise SystemExit(cli.main(["gap", "--grid", *sys.argv[1:]]))
