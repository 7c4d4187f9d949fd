"""Joint-space motion planning for one arm: OMPL's SBL in a planning server process.

OMPL 1.7.0's wheel segfaults at interpreter exit after any `import ompl` (exit status 139, even
for `python -c "import ompl.base"`), so OMPL lives only in a `spawn`ed server process (one per
process that plans, `start_server`; `shutdown_server` or interpreter exit ends it). It imports
OMPL and compiles the scene once (`assets.scenes.load(scene)`), then answers each request over a
pipe from a `fork` of itself: the fork makes its own `ArmCollisionChecker`, plans with `og.SBL` in
`RealVectorStateSpace(7)` bounded by the arm's URDF limits, simplifies the path (OMPL's
`PathSimplifier`: vertex reduction and shortcuts, no B-spline smoothing, so the path stays a
polyline of few straight segments that `pipeline.trajectory` can time exactly), interpolates it
at the validity-checking resolution, sends it back as plain numpy, and ends with `os._exit(0)`,
skipping the crashing teardown. A fork per plan keeps what a fresh process per plan gave: the
same seed gives the same path, and a crash ends one plan only. This module never imports OMPL.

Errors: `PlanningError` (bad request, start/goal in collision, worker crash or hang, any
planner failure) and its subclass `PlanningTimeout` (SBL found no path in time).
"""

from __future__ import annotations

import atexit
import dataclasses
import multiprocessing
import os
import signal
import sys
import time
import traceback

import numpy as np

from bottlefarm.assets import constants as C
from bottlefarm.pipeline import collision

STARTUP_GRACE_S = 60.0  # worker start (Python, MuJoCo, OMPL imports, scene compile) on a busy CPU


class PlanningError(RuntimeError):
    """The planner could not produce a path (the message says why and what to try)."""


class PlanningTimeout(PlanningError):
    """SBL found no collision-free path within the time budget."""


@dataclasses.dataclass(frozen=True)
class PlanRequest:
    side: str
    q_start: np.ndarray  # [7] rad
    q_goal: np.ndarray  # [7] rad
    scene_qpos: np.ndarray  # [nq] qpos of `scene`: every joint but this arm's (other arm, torso, bottle)
    timeout_s: float
    scene: str = "full_task"
    clearance_m: float = 0.01
    allowed_bodies: tuple[str, ...] = ()
    attached_body: str | None = None
    resolution_rad: float = 0.01
    """Validity-checking step along motions (joint-space L2), also the output waypoint spacing."""
    sbl_range_rad: float = 0.0
    """SBL's maximum motion per tree extension; 0 lets OMPL choose (a fraction of the extent)."""
    simplify_rounds: int = 3
    simplify_min_gain: float = 0.01
    """A simplification round that shortens the path by less than this fraction is the last (on
    the full task's SBL paths the first round takes them from about 14 to 5.8 rad, the second
    gains 0.2 % and a third nothing, at 0.2 s of shortcut attempts each)."""
    try_direct: bool = True
    """Return the straight segment when it is free (checked at resolution_rad) without running SBL."""
    seed: int = 0
    debug: str = ""
    """Test hooks: "crash" makes the plan's process abort before answering, "hang" makes it sleep."""


@dataclasses.dataclass(frozen=True)
class PlanResult:
    path: np.ndarray  # [N, 7] waypoints, start to goal, at most resolution_rad apart
    vertices: np.ndarray  # [K, 7] the simplified path's vertices (straight segments between)
    plan_time_s: float  # SBL's solve
    simplify_time_s: float
    worker_wall_s: float  # request to answer, as seen by the parent (the first includes the server's start)
    raw_states: int  # SBL's path before simplification
    planner: str  # "SBL", or "direct" when the straight segment was free (try_direct)
    worker_exitcode: int | None  # the plan's fork: 0 once it sent its answer


def _checker_for(req: PlanRequest, model) -> collision.ArmCollisionChecker:
    return collision.ArmCollisionChecker(
        model, req.side, req.scene_qpos, clearance_m=req.clearance_m,
        allowed_bodies=tuple(req.allowed_bodies), attached_body=req.attached_body,
    )


def _solve_in_worker(req: PlanRequest) -> dict:
    """Runs in a fork of the planning server only."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    from bottlefarm.assets import scenes

    ou.setLogLevel(ou.LOG_ERROR)
    ou.RNG.setSeed(int(req.seed) + 1)  # OMPL treats seed 0 as "unset"
    checker = _checker_for(req, scenes.load(req.scene))  # compiled once, in the server before the fork
    if req.debug == "crash":
        os.abort()
    if req.debug == "hang":
        time.sleep(3600.0)

    space = ob.RealVectorStateSpace(7)
    bounds = ob.RealVectorBounds(7)
    for i in range(7):
        bounds.setLow(i, float(checker.q_low[i]))
        bounds.setHigh(i, float(checker.q_high[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    buf = np.empty(7)

    def valid(state) -> bool:
        for i in range(7):
            buf[i] = state[i]
        return checker.is_valid(buf)

    ss.setStateValidityChecker(ob.StateValidityCheckerFn(valid))
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(req.resolution_rad / space.getMaximumExtent())
    start, goal = ob.State(space), ob.State(space)
    for i in range(7):
        start()[i] = float(req.q_start[i])
        goal()[i] = float(req.q_goal[i])
    ss.setStartAndGoalStates(start, goal)
    planner = og.SBL(si)
    if req.sbl_range_rad > 0:
        planner.setRange(req.sbl_range_rad)
    ss.setPlanner(planner)
    ss.setup()

    def as_array(p):
        return np.array([[p.getState(k)[i] for i in range(7)] for k in range(p.getStateCount())])

    t0 = time.perf_counter()
    if req.try_direct and si.checkMotion(start(), goal()):
        line = og.PathGeometric(si, start(), goal())
        vertices = as_array(line)
        line.interpolate()
        return {
            "status": "exact", "planner": "direct", "path": as_array(line), "vertices": vertices,
            "plan_time_s": time.perf_counter() - t0, "simplify_time_s": 0.0, "raw_states": 2,
        }
    t0 = time.perf_counter()
    status = ss.solve(float(req.timeout_s))
    plan_time = time.perf_counter() - t0
    code = status.getStatus()
    if code != ob.PlannerStatus.EXACT_SOLUTION or not ss.haveExactSolutionPath():
        kind = "timeout" if code == ob.PlannerStatus.TIMEOUT else "failed"
        return {"status": kind, "ompl_status": status.asString(), "plan_time_s": plan_time}

    path = ss.getSolutionPath()
    raw_states = path.getStateCount()
    t0 = time.perf_counter()
    ps = og.PathSimplifier(si)
    for _ in range(req.simplify_rounds):
        length = path.length()
        changed = ps.reduceVertices(path)
        changed |= ps.ropeShortcutPath(path)
        changed |= ps.partialShortcutPath(path)
        changed |= ps.collapseCloseVertices(path)
        if not changed or path.length() > (1.0 - req.simplify_min_gain) * length:
            break
    simplify_time = time.perf_counter() - t0
    vertices = as_array(path)
    if not path.check():
        return {"status": "failed", "ompl_status": "simplified path failed PathGeometric.check()",
                "plan_time_s": plan_time}
    path.interpolate()
    return {
        "status": "exact", "planner": "SBL", "path": as_array(path), "vertices": vertices, "plan_time_s": plan_time,
        "simplify_time_s": simplify_time, "raw_states": raw_states,
    }


def _error_answer(exc: BaseException) -> dict:
    return {"status": "error", "message": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}


def _solve_forked(conn, req: PlanRequest) -> None:
    """In a fork of the server: plan, send one answer, leave without OMPL's teardown (exit status
    0 only once the answer went out)."""
    code = 3
    try:
        try:
            result = _solve_in_worker(req)
        except BaseException as exc:  # noqa: BLE001 - everything must reach the parent
            result = _error_answer(exc)
        conn.send(result)
        code = 0
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def _serve(conn) -> None:
    """Server process entry: import OMPL, compile the default scene, then answer each request.

    Every request is solved in a `fork` of this process, so each plan starts from the state a
    fresh interpreter has after the imports (OMPL's global seed generator untouched, so
    `RNG.setSeed(seed + 1)` yields the same samples for the same request) and a crash or an OMPL
    abort ends that plan only. The server's own process group lets the parent kill it together
    with a fork that hangs. `None` or the parent's end of the pipe closing ends it.
    """
    os.setpgid(0, 0)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the parent, which shuts this down
    from bottlefarm.assets import scenes

    setup_error = None
    try:
        from ompl import base, geometric, util  # noqa: F401 - imported once, before any fork

        scenes.load(PlanRequest.scene)
    except BaseException as exc:  # noqa: BLE001 - reported with the first request
        setup_error = _error_answer(exc)
    while True:
        try:
            req = conn.recv()
        except (EOFError, OSError):
            break
        if req is None:
            break
        answer = setup_error
        if answer is None:
            try:
                scenes.load(req.scene)  # compiled once per scene here; the forks inherit it
            except BaseException as exc:  # noqa: BLE001
                answer = _error_answer(exc)
        if answer is None:
            pid = os.fork()
            if pid == 0:
                _solve_forked(conn, req)
            _, status = os.waitpid(pid, 0)
            rc = os.waitstatus_to_exitcode(status)
            if rc != 0:
                answer = {"status": "died", "exitcode": rc}
        if answer is not None:
            try:
                conn.send(answer)
            except OSError:
                break
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


class PlanningServer:
    """The process that owns OMPL (spawned once, see `_serve`), and the parent's end of its pipe.

    `solve(req)` sends one request and waits at most `timeout_s + STARTUP_GRACE_S` for its
    answer; a server that sends nothing in time, or an interrupt while waiting, is killed with
    its process group, and the next `solve` starts a fresh one. `close()` ends it.
    """

    def __init__(self):
        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_serve, args=(child,), name="sbl-server", daemon=True)
        self.proc.start()
        child.close()  # the parent keeps only its end, so a dead server reads as EOF

    def alive(self) -> bool:
        return self.proc.is_alive() and not self.conn.closed

    def solve(self, req: PlanRequest) -> tuple[dict, float]:
        """(answer, wall seconds from request to answer); raises PlanningError if none came."""
        wait_s = req.timeout_s + STARTUP_GRACE_S
        t0 = time.perf_counter()
        msg = None
        try:
            self.conn.send(req)
            if self.conn.poll(wait_s):
                msg = self.conn.recv()
        except (EOFError, OSError):
            msg = None
        except BaseException:  # KeyboardInterrupt while a plan runs: end it, then pass it on
            self.kill()
            raise
        wall = time.perf_counter() - t0
        if msg is None:
            hung = self.proc.is_alive()
            self.kill()
            what = (f"planning the {req.side} arm from {np.round(req.q_start, 3).tolist()} to "
                    f"{np.round(req.q_goal, 3).tolist()} (scene {req.scene!r})")
            if hung:
                raise PlanningError(
                    f"the SBL worker sent nothing within {wait_s:.0f} s (timeout_s {req.timeout_s} + "
                    f"{STARTUP_GRACE_S:.0f} s start-up) while {what}, and was killed. OMPL's solve should "
                    "return at timeout_s: look for a validity checker that blocks.")
            raise PlanningError(
                f"the SBL worker process died with exit code {self.proc.exitcode} while {what}. Its stderr "
                "is this process's stderr; check that `python -c 'from ompl import base, geometric'` prints "
                "no ImportError.")
        return msg, wall

    def kill(self) -> None:
        """End the server and any plan it runs now (its whole process group)."""
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            if self.proc.is_alive():
                self.proc.kill()
        self.proc.join(10.0)
        self.conn.close()

    def close(self, timeout_s: float = 10.0) -> None:
        """Ask the server to leave, wait for it, kill it if it does not."""
        if not self.conn.closed:
            try:
                self.conn.send(None)
            except OSError:
                pass
        self.proc.join(timeout_s)
        if self.proc.is_alive() or not self.conn.closed:
            self.kill()


_SERVER: PlanningServer | None = None


def start_server() -> PlanningServer:
    """This process's planning server, started if there is none (its imports and scene compile
    then run beside what the caller does next). `shutdown_server` or interpreter exit ends it."""
    global _SERVER
    if _SERVER is None or not _SERVER.alive():
        if _SERVER is not None:
            _SERVER.kill()
        _SERVER = PlanningServer()
    return _SERVER


def shutdown_server() -> None:
    """End this process's planning server, if any (the next plan starts a new one)."""
    global _SERVER
    server, _SERVER = _SERVER, None
    if server is not None:
        server.close()


atexit.register(shutdown_server)


def _run_worker(req: PlanRequest) -> tuple[dict, int | None, float]:
    """Solve `req` in the planning server; (answer, exit code of the plan's fork, wall seconds)."""
    msg, wall = start_server().solve(req)
    if msg["status"] == "died":
        rc = msg["exitcode"]
        raise PlanningError(
            f"the SBL worker for the {req.side} arm died with exit code {rc} before sending a path "
            f"(negative = killed by signal {-rc if rc and rc < 0 else '?'}) while planning from "
            f"{np.round(req.q_start, 3).tolist()} to {np.round(req.q_goal, 3).tolist()} (scene {req.scene!r}). "
            "Its stderr is this process's stderr; the server stays up for the next plan."
        )
    return msg, 0, wall


def _as_arm_q(name: str, q, lo, hi) -> np.ndarray:
    q = np.asarray(q, float)
    if q.shape != (7,) or not np.all(np.isfinite(q)):
        raise PlanningError(f"{name} must be 7 finite joint values (rad), got {q!r}")
    bad = np.flatnonzero((q < lo - 1e-9) | (q > hi + 1e-9))
    if bad.size:
        raise PlanningError(
            f"{name} is outside the URDF joint limits at joints {[int(i) + 1 for i in bad]}: "
            f"{np.round(q[bad], 4).tolist()} not in {np.round(np.stack([lo[bad], hi[bad]], 1), 4).tolist()}"
        )
    return q


def plan_request(req: PlanRequest) -> PlanResult:
    """Plan `req` (checked here first with MuJoCo alone, then solved in the SBL worker)."""
    from bottlefarm.assets import scenes

    if req.side not in C.SIDES:
        raise PlanningError(f"side must be one of {C.SIDES}, got {req.side!r}")
    for name, ok, rule in (
        ("timeout_s", req.timeout_s > 0, "> 0"),
        ("resolution_rad", req.resolution_rad > 0, "> 0"),
        ("clearance_m", req.clearance_m >= 0, ">= 0"),
        ("sbl_range_rad", req.sbl_range_rad >= 0, ">= 0 (0 lets OMPL choose)"),
        ("simplify_rounds", isinstance(req.simplify_rounds, int) and req.simplify_rounds >= 0, "an integer >= 0"),
        ("simplify_min_gain", 0 <= req.simplify_min_gain < 1, "in [0, 1)"),
    ):
        if not ok:  # NaN fails every comparison, so it lands here too
            raise PlanningError(f"{name} must be {rule}, got {getattr(req, name)!r}")
    checker = _checker_for(req, scenes.load(req.scene))
    q_start = _as_arm_q("q_start", req.q_start, checker.q_low, checker.q_high)
    q_goal = _as_arm_q("q_goal", req.q_goal, checker.q_low, checker.q_high)
    for name, q in (("start", q_start), ("goal", q_goal)):
        contacts = checker.contacts(q)
        if contacts:
            raise PlanningError(
                f"the {name} configuration of the {req.side} arm {np.round(q, 4).tolist()} is in collision "
                f"(clearance {req.clearance_m * 1e3:.0f} mm): {collision.describe(contacts)}. "
                "Pick another IK solution, lower clearance_m, or list the touched object in allowed_bodies."
            )
    req = dataclasses.replace(req, q_start=q_start, q_goal=q_goal, scene_qpos=np.asarray(req.scene_qpos, float))
    msg, rc, wall = _run_worker(req)
    status = msg["status"]
    if status == "timeout":
        raise PlanningTimeout(
            f"SBL found no collision-free path for the {req.side} arm from {np.round(q_start, 3).tolist()} to "
            f"{np.round(q_goal, 3).tolist()} in {req.timeout_s} s (OMPL: {msg['ompl_status']}). Give it more "
            "time, lower clearance_m, or pick a goal IK solution with more room around it."
        )
    if status == "error":
        raise PlanningError(f"the SBL worker raised {msg['message']}\n{msg['traceback']}")
    if status != "exact":
        raise PlanningError(f"SBL failed for the {req.side} arm: {msg['ompl_status']}")
    path = msg["path"]
    path[0], path[-1] = q_start, q_goal
    return PlanResult(
        path=path, vertices=msg["vertices"], plan_time_s=msg["plan_time_s"], simplify_time_s=msg["simplify_time_s"],
        worker_wall_s=wall, raw_states=msg["raw_states"], planner=msg["planner"], worker_exitcode=rc,
    )


def plan(
    side: str,
    q_start: np.ndarray,
    q_goal: np.ndarray,
    scene_qpos: np.ndarray,
    timeout_s: float,
    **options,
) -> np.ndarray:
    """Collision-free joint path [N, 7] of `side`'s arm from q_start [7] to q_goal [7].

    scene_qpos: [nq] qpos of the scene (default `full_task`) giving every other joint: torso,
    head, the other arm, the bottle's free joint. options: the other `PlanRequest` fields
    (clearance_m, allowed_bodies, attached_body, resolution_rad, seed, scene, ...).
    Raises `PlanningTimeout` or `PlanningError`. See `plan_request` for timings and vertices.
    """
    req = PlanRequest(side=side, q_start=q_start, q_goal=q_goal, scene_qpos=scene_qpos, timeout_s=timeout_s, **options)
    return plan_request(req).path
