"""Several policies on the CPU full task's "real" side over conditions training never saw.

The "real" side is the CPU full-task unscrew stage with `evaluation.realism`'s imperfections
(friction grasps that can slip, Z force control, encoder offsets, F/T noise and bias,
observation noise). Two maps, each a grid of cells with `episodes` episodes per cell, every cell
reaching outside the training ranges of `configs/paper*.yaml`:

- thread pitch (mm/turn) x cap friction (N*m), at no latency and the model's servo gains;
- actuation latency (control steps of 0.1 s) x servo stiffness (factor on kp), at the nominal
  pitch (2.7 mm/turn) and friction (0.3 N*m).

Per episode (`episode_metrics`): success (the stage's own: the cap left the thread with neither
grasp slipping), control steps until |pi - dtheta| < 0.05 rad, the final |pi - dtheta|, the slip
(the grippers' relative rotation minus the cap's rotation on the bottle, at the end) and whether
dtheta passed pi + 0.05 rad before the stage ended (overshoot). Episode k of a cell uses the same
seed for every policy (paired draws of the encoder offsets and F/T bias).

Every finished episode is appended to `<out>/episodes.jsonl` at once, with what determines it
(the policy's sha256, the cell's conditions, its seed), so an interrupted evaluation resumes where
it stopped (`--resume`). A resume reuses a logged episode only where this run would run it the
same way, and refuses a log written under other options (another policy file, axis values,
`--seed` or `--episodes`: episode k of cell n has seed `seed + n * episodes + k`), naming what
differs; logged episodes of policies this run does not evaluate are left out. `<out>/heldout.json`
(per-cell metrics per policy, and the summary table), `<out>/heldout.md` (the table) and
`<out>/heldout_<map>.png` (heatmaps, each policy's training range outlined) are written from the
episodes.

    bottlefarm gap --heldout --policy no_dr=results/paper_nominal --policy dr=results/paper \
        --policy full_dr=results/paper_full_dr --episodes 10 --out results/heldout
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import json
import math
import multiprocessing
import os
import pathlib
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from bottlefarm.common.errors import UserError, check_at_least
from bottlefarm.evaluation.realism import MM_PER_TURN_TO_M_PER_RAD

TOL_RAD = 0.05
"""Goal tolerance on |pi - dtheta| (Eq. 5's), and the overshoot margin past pi."""
NOMINAL = {"pitch_mm_per_turn": 2.7, "friction_nm": 0.3, "latency_steps": 0, "servo_gain_scale": 1.0}
"""The value of each axis in the map that does not vary it (PCO 1881's pitch, the scene's friction,
ideal actuation)."""
MAPS = {"pitch_friction": ("pitch_mm_per_turn", "friction_nm"), "latency_servo": ("latency_steps", "servo_gain_scale")}
"""Each map's (row axis, column axis)."""
DEFAULT_AXES = {  # each holds the nominal value, so a policy trained without DR has its own cell
    "pitch_mm_per_turn": (1.5, 2.7, 3.5, 4.5),  # trained: 2.0-3.5 (DR), 2.7 (no DR)
    "friction_nm": (0.05, 0.3, 0.6, 1.0),  # trained: 0.1-0.6 (DR), 0.3 (no DR)
    "latency_steps": (0, 1, 2, 3),  # trained: 0-1 (full DR), 0
    "servo_gain_scale": (0.3, 0.6, 1.0, 1.4),  # trained: 0.6-1.2 (full DR), 1
}
AXIS_LABELS = {"pitch_mm_per_turn": "thread pitch (mm/turn)", "friction_nm": "cap friction (N·m)",
               "latency_steps": "latency (control steps)", "servo_gain_scale": "servo stiffness (× kp)"}
METRICS = ("success_rate", "steps_to_goal", "final_error_rad", "slip_rad", "overshoot_rate")
"""The per-cell and summary metrics: success fraction, mean control steps to the goal (successful
episodes), mean final |pi - dtheta| (rad), mean slip (rad), fraction of episodes past pi + 0.05."""


class HeldoutError(UserError, ValueError):
    """A held-out evaluation option or policy list that cannot run; the message says which."""


@dataclasses.dataclass(frozen=True)
class Cell:
    """One grid cell: its map and the four conditions."""

    map: str
    index: tuple[int, int]  # (row, column) in its map
    conditions: dict[str, float]  # every axis of NOMINAL

    def realism(self):
        """`RealismConfig` defaults with this cell's pitch, friction, latency and servo scale."""
        from bottlefarm.evaluation.realism import RealismConfig

        c = self.conditions
        return dataclasses.replace(
            RealismConfig(), pitch_ranges_mm_per_turn=((c["pitch_mm_per_turn"],) * 2,),
            friction_range_nm=(c["friction_nm"],) * 2, latency_steps=int(c["latency_steps"]),
            servo_gain_scale=float(c["servo_gain_scale"]))


def make_cells(axes: Mapping[str, Sequence[float]] = DEFAULT_AXES) -> list[Cell]:
    """Both maps' cells, row-major within a map."""
    cells = []
    for name, (row, col) in MAPS.items():
        for i, a in enumerate(axes[row]):
            for j, b in enumerate(axes[col]):
                cells.append(Cell(name, (i, j), {**NOMINAL, row: float(a), col: float(b)}))
    return cells


def episode_metrics(result) -> dict[str, Any]:
    """The five per-episode metrics of a `pipeline.unscrew.UnscrewResult` (the unscrew rows only,
    not the lift)."""
    turn = ~np.asarray(result.lifting, bool)
    dtheta = np.asarray(result.relative_angle_rad, float)[turn]
    cap = np.asarray(result.cap_angle_rad, float)[turn]
    hit = np.flatnonzero(np.abs(math.pi - dtheta) < TOL_RAD)
    return {
        "success": bool(result.success),
        "steps_to_goal": int(hit[0]) if hit.size else None,
        "final_error_rad": float(abs(math.pi - dtheta[-1])),
        "slip_rad": float(dtheta[-1] - cap[-1]),
        "overshoot": bool((dtheta > math.pi + TOL_RAD).any()),
        "failure_kind": result.failure_kind,
    }


# --- the episodes, in worker processes ------------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _init_worker(sources: Mapping[str, str]) -> None:
    import torch

    torch.set_num_threads(1)  # one episode per process: threads would only contend
    from bottlefarm.evaluation import policies

    _WORKER["policies"] = {label: policies.load_policy(path) for label, path in sources.items()}
    _WORKER["base"] = None


def _episode(label: str, cell: Cell, episode: int, seed: int) -> dict[str, Any]:
    import mujoco

    from bottlefarm.assets import scenes
    from bottlefarm.evaluation.realism import RealWorld
    from bottlefarm.pipeline import grasp, unscrew

    if _WORKER["base"] is None:  # the hand-over is the same for every episode: the draws apply after it
        base = scenes.load("full_task").__copy__()
        handed = mujoco.MjData(base)
        _WORKER["base"] = (base, handed, grasp.set_up_unscrew(base, handed).k_b_n)
    base, handed, k_b_n = _WORKER["base"]
    m = base.__copy__()
    d = mujoco.MjData(m)
    mujoco.mj_copyData(d, m, handed)
    world = RealWorld(cell.realism(), seed)
    world.apply_to_model(m)
    pol = _WORKER["policies"][label]
    r = unscrew.run_unscrew(m, d, pol.sb3, unscrew.UnscrewConfig(), k_b_n=k_b_n, realism=world)
    return {"policy": label, "map": cell.map, "index": list(cell.index), "episode": episode, "seed": seed,
            "policy_sha256": pol.source["sha256"], "conditions": cell.conditions, **episode_metrics(r),
            "wall_s": r.wall_time_s}


# --- aggregation and plots ------------------------------------------------------------------------

def _training_ranges(pol) -> dict[str, tuple[float, float]]:
    """The policy's training range of each axis (a point where it trained without DR)."""
    from bottlefarm.mjx_env import task

    cfg = task.make_task_config(**pol.training_overrides())
    thread = pol.env == "unscrew_thread"
    return {
        "pitch_mm_per_turn": tuple(p / MM_PER_TURN_TO_M_PER_RAD for p in cfg.pitch_range_m_per_rad)
        if thread else (NOMINAL["pitch_mm_per_turn"],) * 2,
        "friction_nm": tuple(cfg.friction_range_nm) if thread else (NOMINAL["friction_nm"],) * 2,
        "latency_steps": tuple(float(v) for v in cfg.latency_steps_range),
        "servo_gain_scale": tuple(cfg.servo_kp_scale_range),
    }


def _mean(values: list) -> float | None:
    v = [x for x in values if x is not None]
    return float(np.mean(v)) if v else None


def _summarize(eps: list[dict]) -> dict[str, Any]:
    return {
        "episodes": len(eps),
        "success_rate": _mean([float(e["success"]) for e in eps]),
        "steps_to_goal": _mean([e["steps_to_goal"] for e in eps if e["success"]]),
        "final_error_rad": _mean([e["final_error_rad"] for e in eps]),
        "slip_rad": _mean([e["slip_rad"] for e in eps]),
        "overshoot_rate": _mean([float(e["overshoot"]) for e in eps]),
    }


def _outside_every_range(cell: Cell, ranges: Mapping[str, Mapping[str, tuple[float, float]]]) -> bool:
    """Is one of the cell's conditions outside the training range of every policy?"""
    return any(all(not lo - 1e-9 <= cell.conditions[axis] <= hi + 1e-9 for lo, hi in (r[axis] for r in ranges.values()))
               for axis in NOMINAL)


def aggregate(episodes: list[dict], cells: list[Cell], axes: Mapping[str, Sequence[float]],
              ranges: Mapping[str, Mapping[str, tuple[float, float]]]) -> dict[str, Any]:
    """Per map and policy the cell grids of every metric, and per policy the summary over all cells
    and over the cells outside every policy's training ranges."""
    by_cell: dict[tuple, list[dict]] = {}
    for e in episodes:
        by_cell.setdefault((e["policy"], e["map"], tuple(e["index"])), []).append(e)
    held = {(c.map, c.index) for c in cells if _outside_every_range(c, ranges)}
    out: dict[str, Any] = {"maps": {}, "summary": {}}
    for name, (row, col) in MAPS.items():
        shape = (len(axes[row]), len(axes[col]))
        grids = {}
        for label in ranges:
            g = {k: np.full(shape, np.nan) for k in METRICS}
            for i in range(shape[0]):
                for j in range(shape[1]):
                    s = _summarize(by_cell.get((label, name, (i, j)), []))
                    for k in METRICS:
                        g[k][i, j] = np.nan if s[k] is None else s[k]
            grids[label] = {k: [[None if math.isnan(v) else float(v) for v in r] for r in g[k].tolist()]
                            for k in METRICS}
        out["maps"][name] = {"rows": row, "columns": col, "row_values": list(axes[row]),
                             "column_values": list(axes[col]), "policies": grids}
    for label in ranges:
        mine = [e for e in episodes if e["policy"] == label]
        out["summary"][label] = {
            "all_cells": _summarize(mine),
            "outside_training": _summarize([e for e in mine if (e["map"], tuple(e["index"])) in held]),
            "training_ranges": {k: list(v) for k, v in ranges[label].items()},
        }
    return out


def table_markdown(res: dict[str, Any]) -> str:
    """The summary table: one row per policy and cell set."""
    head = ("| policy | cells | episodes | success | steps to goal | final \\|π − δθ\\| (rad) | slip (rad) "
            "| overshoot |\n|---|---|---:|---:|---:|---:|---:|---:|\n")

    def f(v, fmt):
        return "–" if v is None else format(v, fmt)

    rows = []
    for label, s in res["summary"].items():
        for key, name in (("all_cells", "all"), ("outside_training", "outside every training range")):
            m = s[key]
            rows.append(f"| {label} | {name} | {m['episodes']} | {f(m['success_rate'], '.0%')} "
                        f"| {f(m['steps_to_goal'], '.1f')} | {f(m['final_error_rad'], '.3f')} "
                        f"| {f(m['slip_rad'], '.3f')} | {f(m['overshoot_rate'], '.0%')} |")
    return head + "\n".join(rows) + "\n"


def plot_map(res: dict[str, Any], name: str, out: pathlib.Path) -> None:
    """One map: a column per policy; rows success rate, mean steps to goal, overshoot rate; each
    policy's training range outlined."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patches as mpatches
    import matplotlib.pyplot as plt

    mp = res["maps"][name]
    rv, cv = np.asarray(mp["row_values"], float), np.asarray(mp["column_values"], float)
    labels = list(mp["policies"])
    rows = (("success_rate", "viridis", 1.0, "success rate", ".0%"),
            ("steps_to_goal", "magma_r", None, "steps to goal", ".0f"),
            ("overshoot_rate", "Reds", 1.0, "overshoot rate", ".0%"))
    fig, axes = plt.subplots(len(rows), len(labels), figsize=(3.6 * len(labels) + 0.8, 2.9 * len(rows)),
                             squeeze=False)
    # cells drawn at index positions (the axes' values need not be evenly spaced), ticks labelled
    for k, label in enumerate(labels):
        grids = mp["policies"][label]
        rng = res["summary"][label]["training_ranges"]
        for r, (key, cmap, vmax, title, fmt) in enumerate(rows):
            ax = axes[r, k]
            z = np.array([[np.nan if v is None else v for v in row] for row in grids[key]], float)
            top = vmax if vmax is not None else (np.nanmax(z) if np.isfinite(z).any() else 1.0)
            im = ax.imshow(z, origin="lower", aspect="auto", cmap=cmap, vmin=0, vmax=top)
            for i in range(z.shape[0]):
                for j in range(z.shape[1]):
                    txt = "–" if not np.isfinite(z[i, j]) else format(z[i, j], fmt)
                    high = z[i, j] < 0.5 if key == "success_rate" else z[i, j] > 0.6 * top
                    dark = bool(np.isfinite(z[i, j]) and high)
                    ax.text(j, i, txt, ha="center", va="center", fontsize=8, color="w" if dark else "k")
            _outline(ax, mpatches, rng[mp["rows"]], rng[mp["columns"]], rv, cv)
            ax.set_xticks(range(cv.size), [f"{v:g}" for v in cv])
            ax.set_yticks(range(rv.size), [f"{v:g}" for v in rv])
            ax.set_xlabel(AXIS_LABELS[mp["columns"]])
            ax.set_ylabel(AXIS_LABELS[mp["rows"]])
            ax.set_title(f"{label}: {title}", fontsize=10)
            fig.colorbar(im, ax=ax, fraction=0.046)
    fig.suptitle(f'"real" side (CPU full task), {res["episodes_per_cell"]} episodes/cell; '
                 "red dashed: training range (one cell wide where it trained on one value)", fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _to_index(values: np.ndarray, x: float) -> float:
    """Position of value `x` on an axis drawn at index positions (linear between the values)."""
    return float(np.interp(x, values, np.arange(values.size), left=-0.5, right=values.size - 0.5))


def _outline(ax, mpatches, row_range, col_range, rv, cv) -> None:
    """A red dashed box around the training range; an axis trained on one value gets a band one
    cell wide (so a policy trained without DR gets a box around its one cell)."""
    (r0, r1), (c0, c1) = (_to_index(rv, v) for v in row_range), (_to_index(cv, v) for v in col_range)
    pad_r = 0.5 if abs(r1 - r0) < 1e-6 else 0.0
    pad_c = 0.5 if abs(c1 - c0) < 1e-6 else 0.0
    ax.add_patch(mpatches.Rectangle((c0 - pad_c, r0 - pad_r), c1 - c0 + 2 * pad_c, r1 - r0 + 2 * pad_r,
                                    fill=False, edgecolor="r", linewidth=1.5, linestyle="--", clip_on=False))


# --- the evaluation -------------------------------------------------------------------------------

def _read_done(path: pathlib.Path) -> list[dict]:
    """The finished episodes of an earlier run (a torn last line, from a kill, is dropped)."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def _reusable(done: list[dict], plan: Mapping[tuple, tuple[Cell, int]], sha256: Mapping[str, str],
              log: pathlib.Path) -> dict[tuple, dict]:
    """The logged episodes this run plans, by (policy, map, cell index, episode), each checked to have
    run under the policy file, conditions and seed this run gives it. A log written under other
    options is refused, naming what differs; episodes this run does not plan are left out."""
    keep: dict[tuple, dict] = {}
    diffs: dict[str, str] = {}
    for e in done:
        if "policy_sha256" not in e or "conditions" not in e:
            raise HeldoutError(f"--resume: {log} predates the record of each episode's policy sha256 and conditions, "
                               "so its episodes cannot be checked against this run; drop --resume and choose "
                               "another --out to start over")
        key = (e["policy"], e["map"], tuple(e["index"]), e["episode"])
        if key not in plan:
            continue
        cell, seed = plan[key]
        where = f"{e['policy']}'s episode {e['episode']} of {cell.map} cell {cell.index}"
        if e["policy_sha256"] != sha256[e["policy"]]:
            diffs.setdefault(f"policy {e['policy']}", f"sha256 {e['policy_sha256'][:12]}… in the log, "
                                                      f"{sha256[e['policy']][:12]}… now")
        for axis, v in cell.conditions.items():
            if e["conditions"].get(axis) != v:
                diffs.setdefault(f"--{axis.replace('_', '-')}",
                                 f"{e['conditions'].get(axis)} in the log, {v} now ({where})")
        if e["seed"] != seed:
            diffs.setdefault("the episode seeds (--seed, --episodes)", f"{e['seed']} in the log, {seed} now ({where})")
        keep.setdefault(key, e)
    if diffs:
        raise HeldoutError(f"--resume: {log} was written under other options: "
                           + "; ".join(f"{k}: {v}" for k, v in diffs.items())
                           + "; resume with that run's options to finish it, or drop --resume and choose another "
                             "--out to start over")
    return keep


def run_heldout(policies_by_label: Mapping[str, str | pathlib.Path], out_dir: str | pathlib.Path, *,
                episodes: int = 10, axes: Mapping[str, Sequence[float]] = DEFAULT_AXES, seed: int = 0,
                jobs: int | None = None, resume: bool = False, progress: bool = True) -> dict[str, Any]:
    """Run every policy over both maps (`episodes` per cell) in `jobs` processes (default: the
    CPU count) and write the results under `out_dir` (see the module doc: `resume` reuses only the
    logged episodes run as this run would run them, and refuses a log of other options)."""
    from bottlefarm.evaluation import policies

    if not policies_by_label:
        raise HeldoutError("held-out evaluation needs at least one --policy LABEL=PATH")
    if episodes < 1:
        raise HeldoutError(f"--episodes {episodes}: need at least 1 per cell")
    for key, values in axes.items():
        if key not in NOMINAL or not values or not all(math.isfinite(float(v)) for v in values):
            raise HeldoutError(f"held-out axis {key}={values!r}: expected finite values of one of {sorted(NOMINAL)}")
        if key == "latency_steps" and any(float(v) < 0 or not float(v).is_integer() for v in values):
            raise HeldoutError(f"held-out latency_steps={list(values)!r}: need whole control steps >= 0")
    cells = make_cells(axes)
    from bottlefarm.evaluation.realism import RealismConfigError

    for c in cells:  # each cell's realism is checked here, not first in a worker after episodes ran
        try:
            c.realism()
        except RealismConfigError as e:
            raise HeldoutError(f"held-out cell {c.conditions}: {e}") from None
    out = pathlib.Path(out_dir)
    log = out / "episodes.jsonl"
    if log.exists() and not resume:
        raise HeldoutError(f"{log} exists: pass --resume to finish that evaluation, or choose another --out")
    if resume and not log.is_file():
        raise HeldoutError(f"--resume: {log} does not exist, so there is no evaluation to finish in {out}; "
                           f"drop --resume to start one, or give the --out of the interrupted one")
    loaded = {label: policies.load_policy(path) for label, path in policies_by_label.items()}  # fail early
    ranges = {label: _training_ranges(p) for label, p in loaded.items()}
    out.mkdir(parents=True, exist_ok=True)
    plan = {(label, c.map, c.index, k): (c, seed + n * episodes + k) for label in loaded
            for n, c in enumerate(cells) for k in range(episodes)}
    have = _reusable(_read_done(log), plan, {label: p.source["sha256"] for label, p in loaded.items()},
                     log) if resume else {}
    done = list(have.values())
    todo = [(key[0], c, key[3], s) for key, (c, s) in plan.items() if key not in have]
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo) or 1))
    t0 = time.perf_counter()
    if todo:
        from tqdm import tqdm

        bar = tqdm(total=len(todo), desc="held-out episodes", unit="ep", disable=not progress)
        sources = {label: str(path) for label, path in policies_by_label.items()}
        ctx = multiprocessing.get_context("spawn")  # torch and MuJoCo in a forked child are not safe
        with cf.ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_worker, initargs=(sources,)) as pool, \
                log.open("a") as f:
            futures = [pool.submit(_episode, *t) for t in todo]
            for fut in cf.as_completed(futures):
                e = fut.result()
                f.write(json.dumps(e) + "\n")
                f.flush()
                done.append(e)
                bar.update(1)
        bar.close()
    res = {"side": '"real" (CPU full-task unscrew stage)', "episodes_per_cell": episodes, "seed": seed,
           "axes": {k: list(v) for k, v in axes.items()}, "nominal": NOMINAL, "tol_rad": TOL_RAD,
           "realism": cells[0].realism().to_dict() | {"pitch_ranges_mm_per_turn": "per cell",
                                                      "friction_range_nm": "per cell", "latency_steps": "per cell",
                                                      "servo_gain_scale": "per cell"},
           "policies": {label: p.source for label, p in loaded.items()},
           "wall_s": time.perf_counter() - t0, "jobs": jobs}
    res |= aggregate(done, cells, axes, ranges)
    (out / "heldout.md").write_text(table_markdown(res))
    res["png"] = {}
    for name in MAPS:
        res["png"][name] = f"heldout_{name}.png"
        plot_map(res, name, out / res["png"][name])
    (out / "heldout.json").write_text(json.dumps(res, indent=2))
    return res


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="bottlefarm gap --heldout", description=__doc__.split("\n")[0])
    p.add_argument("--policy", action="append", required=True, metavar="[LABEL=]PATH",
                   help="policy (SB3 zip, checkpoint or sweep folder: its best run), repeatable; LABEL "
                        "defaults to the file name")
    p.add_argument("--episodes", type=int, default=10, help="episodes per cell (default 10)")
    for key, values in DEFAULT_AXES.items():
        p.add_argument(f"--{key.replace('_', '-')}", type=float, nargs="+", default=list(values), metavar="V",
                       help=f"{AXIS_LABELS[key]} values (default {' '.join(f'{v:g}' for v in values)})")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: the CPU count)")
    p.add_argument("--resume", action="store_true", help="finish an interrupted evaluation in --out")
    p.add_argument("--out", default="results/heldout",
                   help="output folder (heldout.json, heldout.md, a heatmap PNG per map)")
    p.add_argument("--seed", type=int, default=0,
                   help="first episode seed (realism draws); every policy gets the same seeds (paired episodes)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from bottlefarm.evaluation.robustness import parse_policies

    args = build_parser().parse_args(argv)
    try:
        pols = parse_policies(args.policy)
    except ValueError as e:
        raise HeldoutError(str(e)) from None
    check_at_least({"--jobs": (args.jobs, 1, "worker processes"), "--seed": (args.seed, 0, "episode seeds")})
    axes = {key: tuple(getattr(args, key)) for key in DEFAULT_AXES}
    res = run_heldout(pols, args.out, episodes=args.episodes, axes=axes, seed=args.seed, jobs=args.jobs,
                      resume=args.resume)
    print(table_markdown(res), end="")
    print(f"wrote {args.out}/heldout.json, heldout.md, " + ", ".join(res["png"].values()))
    return 0


if __name__ == "__main__":
    from bottlefarm import cli

    raise SystemExit(cli.main(["gap", "--heldout", *sys.argv[1:]]))
