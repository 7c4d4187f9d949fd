"""The CPU full task (Fig. 2): obtain positions -> pick bottle -> grasp cap -> unscrew, Table 1.

`bottlefarm pipeline --policy policy.zip --runs 10` runs it on CPU MuJoCo with randomized bottle
placements, one `.rrd` per run, and writes `table1.md` / `table1.json` beside the paper's
numbers. A failed stage (perception error, no IK, planning timeout, slipped grasp, policy not
converging) fails that run only, with its reason; the next run starts from a clean scene. The table
is rewritten after every run, so a crash or Ctrl-C keeps the finished runs' (`complete` false).
Simulated time of "obtain positions" is the wall time the robot waits for perception.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import time
from typing import Any

from bottlefarm.assets.gl import default_mujoco_gl
from bottlefarm.common.errors import UserError
from bottlefarm.common.files import atomic_write_bytes

default_mujoco_gl()  # before mujoco's import, which reads MUJOCO_GL

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from bottlefarm.assets import constants as C  # noqa: E402
from bottlefarm.assets import ids as I  # noqa: E402
from bottlefarm.assets import robot, scenes  # noqa: E402
from bottlefarm.pipeline import camera as cam  # noqa: E402
from bottlefarm.pipeline import grasp, kinematics, motion, perception, pick, planning, unscrew  # noqa: E402

STAGES = ("obtain_positions", "pick_bottle", "grasp_cap", "unscrew")
PAPER_TABLE1_S = {"obtain_positions": (1.4, 0.2), "pick_bottle": (20.6, 0.8), "grasp_cap": (22.1, 0.5),
                  "unscrew": (16.3, 1.4), "total": (60.4, 2.9)}


# The table top the bottle may stand on (x from the front edge, y across), in the robot's base frame.
TABLE_X_RANGE_M = (C.TABLE_X_M - C.TABLE_SIZE_M[0] / 2, C.TABLE_X_M + C.TABLE_SIZE_M[0] / 2)
TABLE_Y_RANGE_M = (-C.TABLE_SIZE_M[1] / 2, C.TABLE_SIZE_M[1] / 2)


class PipelineConfigError(UserError, ValueError):
    """A pipeline setting out of range; the message names it (and its command-line option)."""


class PipelineInterrupted(KeyboardInterrupt):
    """Ctrl-C during the runs; the message says how many finished and where their Table 1 is."""


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
    runs: int = 10
    """Full-task executions (`--runs`), at least 1."""
    seed: int = 0
    """Seed of the bottle placements (`--seed`), an integer >= 0 (NumPy's `default_rng`)."""
    x_range_m: tuple[float, float] = (0.62, 0.70)
    """Bottle placement on the table, x (the table top spans TABLE_X_RANGE_M, front edge 0.55 m)."""
    y_range_m: tuple[float, float] = (0.0, 0.15)
    """Bottle placement, y (left of centre: the left arm picks); within TABLE_Y_RANGE_M."""
    out_dir: str = "results/pipeline"
    """Table 1 and the .rrd files go here."""
    rrd: bool = True
    """Write one rerun recording per run."""
    spawn: bool = False
    """Also open a rerun viewer."""

    def __post_init__(self):
        for key, flag, low in (("runs", "--runs", 1), ("seed", "--seed", 0)):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise PipelineConfigError(f"pipeline {key}={value!r} ({flag}): need an integer >= {low}")
        for key, table in (("x_range_m", TABLE_X_RANGE_M), ("y_range_m", TABLE_Y_RANGE_M)):
            pair = getattr(self, key)
            ok = isinstance(pair, (tuple, list)) and len(pair) == 2 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in pair)
            if not ok:
                raise PipelineConfigError(f"pipeline {key}={pair!r}: need a (low, high) pair of finite metres")
            lo, hi = pair
            if lo > hi:
                raise PipelineConfigError(f"pipeline {key}={(lo, hi)}: low > high")
            if lo < table[0] or hi > table[1]:
                raise PipelineConfigError(f"pipeline {key}={(lo, hi)}: the bottle must stand on the table "
                                          f"top, {key[0]} in [{table[0]:.2f}, {table[1]:.2f}] m")


def load_policy(path: str | pathlib.Path):
    """An SB3 PPO zip (as `bottlefarm deploy` writes) whose spaces are the task's (24 observation
    floats, 2 actions); anything else is a `deploy.convert.CheckpointError`, raised before any
    pipeline stage runs."""
    from bottlefarm.deploy import convert

    path = pathlib.Path(path)
    if (path / "checkpoints").is_dir() or (path / "params.npz").is_file():  # a sweep or one run's checkpoint
        hint = (f"; the pipeline runs an SB3 zip: `bottlefarm deploy {path} --out policy.zip`, then "
                f"--policy policy.zip" if (path / "checkpoints").is_dir() else
                "; the pipeline runs an SB3 zip: `bottlefarm deploy <its sweep> --run N --out policy.zip`")
    else:
        hint = f": make one with `bottlefarm deploy results/<sweep> --out {path}`"
    return convert.load_sb3_policy(path, hint=hint)


def _settled_scene(bottle_xy) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = scenes.full_task_at(tuple(bottle_xy))  # the scene compiled once per process, then placed
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    data.ctrl[:] = data.qpos[[model.joint(j).qposadr[0] for j in robot.actuated_joints()]]
    motion.hold(model, data, 0.2)
    return model, data


def run_once(policy, bottle_xy, rrd_path: pathlib.Path | None = None, spawn: bool = False) -> dict[str, Any]:
    """One full task; returns per-stage sim/wall seconds, success and failure reason."""
    model, data = _settled_scene(bottle_xy)
    kin = kinematics.load()
    log = None
    if rrd_path is not None:
        from bottlefarm.pipeline.rrlog import RunLogger

        log = RunLogger(rrd_path, spawn=spawn)
    record: dict[str, Any] = {"bottle_xy": [float(v) for v in bottle_xy], "sim_s": {}, "wall_s": {},
                              "success": False, "failed_stage": None, "failure": None}
    stage = STAGES[0]
    try:
        # 1. Obtain positions (Fig. 5).
        t0, w0 = data.time, time.perf_counter()
        head = cam.HeadCamera(model)
        pos = perception.obtain_positions(model, data, head, kin)
        wall = time.perf_counter() - w0
        motion.hold(model, data, wall)  # the robot waits for perception
        _stage_done(record, log, stage, t0, data.time, wall)
        if log is not None:
            log.images(t0, pos.rgb, pos.depth_m, head.intrinsics, pos.T_base_cam)
            r = pos.roi
            log.perception(t0, (r.x0, r.y0, r.x1 - r.x0, r.y1 - r.y0), pos.body_mask, tuple(pos.body_centroid_px),
                           tuple(pos.cap_centroid_px), pos.bottle_body_xyz, pos.cap_xyz)
        record["perception_error_m"] = {
            "body": float(np.linalg.norm(pos.bottle_body_xyz - data.body(C.BOTTLE).xpos)),
            "cap": float(np.linalg.norm(pos.cap_xyz - data.body(C.CAP).xpos)),
        }

        # 2. Pick the bottle (Fig. 6) and carry it to the Fig. 9 pose.
        stage = STAGES[1]
        t0, w0 = data.time, time.perf_counter()
        on_step = _robot_logger(log, model, data, kin)
        picked = pick.pick_bottle(model, data, pos.bottle_body_xyz, on_step=on_step)
        _stage_done(record, log, stage, t0, data.time, time.perf_counter() - w0)
        _log_motions(log, "pick", picked.motions)

        # 3. Grasp the cap: reach it, calibrate K_b (gripper under gravity only), close.
        stage = STAGES[2]
        t0, w0 = data.time, time.perf_counter()
        moves, cap_pred = pick.reach_cap(model, data, pos.cap_xyz, picked.bottle_translation_m, on_step=on_step)
        _log_motions(log, "grasp", moves)
        k_b = grasp.calibrate_k_b(model, data)
        ids = I.scene_ids(model)
        gcfg = grasp.GraspConfig()
        grasp._close(model, data, ids.right, C.FINGER_CLOSED_ON["right"], gcfg.right_beyond_contact_m, gcfg)
        record["k_b_n"] = k_b
        record["cap_prediction_error_m"] = float(np.linalg.norm(cap_pred - data.body(C.CAP).xpos))
        _stage_done(record, log, stage, t0, data.time, time.perf_counter() - w0)

        # 4. Unscrew (Eq. 2, Fig. 8) and lift the cap off.
        stage = STAGES[3]
        t0, w0 = data.time, time.perf_counter()
        res = unscrew.run_unscrew(model, data, policy, log=log, k_b_n=k_b)
        _stage_done(record, log, stage, t0, data.time, time.perf_counter() - w0)
        record["unscrew"] = {"steps": int(len(res.time_s) - 1), "unscrew_time_s": res.unscrew_time_s,
                             "cap_rise_m": res.cap_rise_m}
        if not res.success:
            raise _StageFailed(res.failure)
        record["success"] = True
    except _StageFailed as exc:
        record["failed_stage"], record["failure"] = stage, str(exc)
    except (perception.PerceptionError, pick.PickError, grasp.GraspError, RuntimeError, ValueError) as exc:
        record["failed_stage"], record["failure"] = stage, f"{type(exc).__name__}: {exc}"
    finally:
        if log is not None:
            log.close()
    record["sim_s"]["total"] = float(sum(record["sim_s"].values()))
    record["wall_s"]["total"] = float(sum(record["wall_s"].values()))
    return record


class _StageFailed(RuntimeError):
    pass


def _stage_done(record, log, stage, t0, t1, wall) -> None:
    record["sim_s"][stage] = float(t1 - t0)
    record["wall_s"][stage] = float(wall)
    if log is not None:
        log.stage(stage, t0, t1)


def _robot_logger(log, model, data, kin, every: int = 5):
    if log is None:
        return None
    count = [0]

    def on_step():
        count[0] += 1
        if count[0] % every == 0:
            log.robot_q(data.time, grasp.pin_q(model, data, kin))

    return on_step


def _log_motions(log, prefix, motions) -> None:
    if log is None:
        return
    for k, m in enumerate(motions):
        if len(m.t_s):
            log.path(f"executed/{prefix}_{k}_{m.side}", float(m.t_s[-1]), m.grasp_xyz)


def placements(cfg: PipelineConfig) -> np.ndarray:
    rng = np.random.default_rng(cfg.seed)
    return np.stack([rng.uniform(*cfg.x_range_m, cfg.runs), rng.uniform(*cfg.y_range_m, cfg.runs)], -1)


def table1(records: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in records if r["success"]]
    rows = {}
    for stage in (*STAGES, "total"):
        sim = np.array([r["sim_s"][stage] for r in ok]) if ok else np.array([])
        wall = np.array([r["wall_s"][stage] for r in ok]) if ok else np.array([])
        rows[stage] = {
            "sim_mean_s": float(sim.mean()) if sim.size else None, "sim_std_s": float(sim.std()) if sim.size else None,
            "wall_mean_s": float(wall.mean()) if wall.size else None,
            "paper_mean_s": PAPER_TABLE1_S[stage][0], "paper_std_s": PAPER_TABLE1_S[stage][1],
        }
    return {"runs": len(records), "successes": len(ok), "success_rate": len(ok) / max(1, len(records)),
            "stages": rows, "records": records}


def table1_markdown(t: dict[str, Any]) -> str:
    def fmt(m, s):
        return "-" if m is None else f"{m:.1f} ± {s:.1f}"

    partial = "" if t.get("complete", True) else f" ({t['runs']} of {t['runs_requested']} runs finished)"
    lines = [f"Table 1 (CPU MuJoCo full task): {t['successes']}/{t['runs']} successes{partial}", "",
             "| sub-task | sim time (s) | wall time (s) | paper, real robot (s) |", "|---|---|---|---|"]
    for stage, row in t["stages"].items():
        wall = "-" if row["wall_mean_s"] is None else f"{row['wall_mean_s']:.1f}"
        lines.append(f"| {stage.replace('_', ' ')} | {fmt(row['sim_mean_s'], row['sim_std_s'])} | {wall} | "
                     f"{row['paper_mean_s']} ± {row['paper_std_s']} |")
    failed = [r for r in t["records"] if not r["success"]]
    if failed:
        lines += ["", "Failures:"]
        lines += [f"- run {t['records'].index(r)}: {r['failed_stage']}: {r['failure']}" for r in failed]
    return "\n".join(lines) + "\n"


def write_table1(out: pathlib.Path, records: list[dict[str, Any]], runs: int, policy_path: str) -> dict[str, Any]:
    """`table1(records)` with the policy, `runs_requested` and `complete` (all of them done), written
    atomically to `out`/table1.json and table1.md."""
    t = table1(records)
    t["policy"] = str(policy_path)
    t["runs_requested"], t["complete"] = runs, len(records) == runs
    atomic_write_bytes(out / "table1.json", json.dumps(t, indent=2, default=float).encode())
    atomic_write_bytes(out / "table1.md", table1_markdown(t).encode())
    return t


def run_pipeline(policy_path: str, cfg: PipelineConfig = PipelineConfig(), progress=print) -> dict[str, Any]:
    """All `cfg.runs` full tasks, one planning server for them all (started first, so its OMPL
    import and scene compile overlap the policy load; ended when the runs end, also on errors).
    Table 1 is rewritten after each run (first with none, replacing an earlier run's); Ctrl-C raises
    `PipelineInterrupted`, which names the runs finished and their table."""
    out = pathlib.Path(cfg.out_dir)
    records = []
    planning.start_server()
    try:
        policy = load_policy(policy_path)
        out.mkdir(parents=True, exist_ok=True)
        stale = sorted(out.glob("run_[0-9][0-9].rrd"))  # an earlier run's: Table 1 would not describe them
        for path in stale:
            path.unlink()
        if stale:
            progress(f"removed {len(stale)} recordings of an earlier pipeline run in {out}")
        t = write_table1(out, records, cfg.runs, policy_path)
        for k, xy in enumerate(placements(cfg)):
            rrd = out / f"run_{k:02d}.rrd" if cfg.rrd else None
            rec = run_once(policy, xy, rrd, cfg.spawn)
            rec["rrd"] = None if rrd is None else str(rrd)
            records.append(rec)
            t = write_table1(out, records, cfg.runs, policy_path)
            status = "ok" if rec["success"] else f"FAILED at {rec['failed_stage']}: {rec['failure']}"
            progress(f"run {k + 1}/{cfg.runs} bottle at {np.round(xy, 3).tolist()}: {status} "
                     f"(sim {rec['sim_s']['total']:.1f} s, wall {rec['wall_s']['total']:.1f} s)")
    except KeyboardInterrupt:
        table = f"; their Table 1: {out / 'table1.md'}, {out / 'table1.json'}" if records else ""
        raise PipelineInterrupted(f"interrupted: {len(records)} of {cfg.runs} runs finished{table}") from None
    finally:
        planning.shutdown_server()
    progress(table1_markdown(t))
    return t
