"""Collision checking, SBL planning (in the planning server process) and trajectory timing.

The pytest process never imports OMPL (its wheel segfaults at interpreter exit): every plan
runs through `pipeline.planning`'s server, in a fork of it.
"""

import dataclasses
import pathlib
import signal
import subprocess
import sys
import textwrap

import mujoco
import numpy as np
import pytest

from bottlefarm.assets import constants as C
from bottlefarm.assets import scenes
from bottlefarm.pipeline import collision, ik, kinematics, motion, pick, planning, trajectory

BOTTLE_XYZ = np.array([*C.FULL_TASK_BOTTLE_XY_M, C.TABLE_HEIGHT_M + C.BOTTLE_BODY_HEIGHT_M / 2])
PRE_GRASP = BOTTLE_XYZ + [-0.12, 0.0, 0.0]  # 12 cm in front of the bottle, over the table
UNDER_TABLE = np.array([0.58, 0.10, 0.62])  # gripper 3 cm under the table top's front edge
FORWARD = np.array([1.0, 0.0, 0.0])
DENSE_STEP_RAD = 0.002


@pytest.fixture(scope="module")
def scene():
    m = scenes.load("full_task")
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    return m, d.qpos.copy()


@pytest.fixture(scope="module")
def left(scene):
    """Checkers (planning clearance and bare penetration) and IK goals for the left arm."""
    m, qpos = scene
    plan_checker = collision.ArmCollisionChecker(m, "left", qpos, clearance_m=planning.PlanRequest.clearance_m)
    bare = collision.ArmCollisionChecker(m, "left", qpos)
    home = qpos[plan_checker.qpos_adr].copy()
    pre_grasp = ik.solve("left", PRE_GRASP, approach=FORWARD, accept=plan_checker.is_valid).q_arm
    under = ik.solve("left", UNDER_TABLE, approach=FORWARD, accept=plan_checker.is_valid).q_arm
    return dict(checker=plan_checker, bare=bare, home=home, pre_grasp=pre_grasp, under=under, qpos=qpos)


def _segment(a, b):
    return np.stack([a, b])


# ----------------------------------------------------------------------------- collision


def test_home_is_valid_and_raw_home_contacts_are_all_filtered(scene):
    m, qpos = scene
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    # Since assets convert the torso COLLADA meshes, home has no contacts at all; any that
    # appear must be between fixed parts or on disabled geoms.
    for side in C.SIDES:
        checker = collision.ArmCollisionChecker(m, side, qpos, clearance_m=0.01)
        q = qpos[checker.qpos_adr]
        assert checker.is_valid(q), collision.describe(checker.contacts(q))
        disabled = set(checker.disabled_geoms)
        for i in range(d.ncon):
            c = d.contact[i]
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            fixed_pair = not (checker.moving_bodies[b1] or checker.moving_bodies[b2])
            assert fixed_pair or {c.geom1, c.geom2} & disabled, (m.body(b1).name, m.body(b2).name)


def test_arm_in_table_or_torso_is_invalid(scene, left):
    m, qpos = scene
    into_table = ik.solve("left", [0.75, 0.0, C.TABLE_HEIGHT_M - 0.01], approach=FORWARD).q_arm
    contacts = left["bare"].contacts(into_table)
    assert contacts and any(C.TABLE in (c.body1, c.body2) for c in contacts)
    assert not left["bare"].is_valid(into_table)
    # Gripper pushed into the torso's chest.
    into_torso = ik.solve("left", [0.05, 0.05, 1.0], approach=[-1.0, 0.0, 0.0]).q_arm
    contacts = left["bare"].contacts(into_torso)
    assert any("torso" in c.body1 + c.body2 for c in contacts), collision.describe(contacts)
    # Out of the joint limits is invalid without a collision query.
    assert not left["bare"].is_valid(left["home"] + [0, 0, 0, 0, 0, 5.0, 0])


def test_allowed_bodies_let_the_gripper_close_on_the_bottle(scene):
    m, qpos = scene
    grasp = ik.solve("left", BOTTLE_XYZ, approach=FORWARD)
    closed = qpos.copy()
    for j in C.FINGER_JOINTS["left"]:
        closed[m.joint(j).qposadr[0]] = C.FINGER_TRAVEL_M  # fingers shut through the bottle
    strict = collision.ArmCollisionChecker(m, "left", closed)
    contacts = strict.contacts(grasp.q_arm)
    assert contacts and all(C.BOTTLE in (c.body1, c.body2) for c in contacts), collision.describe(contacts)
    allowed = collision.ArmCollisionChecker(m, "left", closed, allowed_bodies=(C.BOTTLE,))
    assert allowed.is_valid(grasp.q_arm)
    # Only the gripper may touch it: the same allowance does not excuse the forearm.
    assert allowed.ignores("gripper_left_left_finger_link", C.BOTTLE)
    assert not allowed.ignores("arm_left_5_link", C.BOTTLE)


def test_attached_bottle_follows_the_gripper_and_collides_with_the_table(scene):
    m, qpos = scene
    grasp = ik.solve("left", BOTTLE_XYZ, approach=FORWARD)
    base = qpos.copy()
    base[collision.ArmCollisionChecker(m, "left", qpos).qpos_adr] = grasp.q_arm
    carry = collision.ArmCollisionChecker(m, "left", base, attached_body=C.BOTTLE)
    assert carry.is_valid(grasp.q_arm)  # the bottle stands 1 mm above the table
    lifted = ik.solve("left", BOTTLE_XYZ + [0, 0, 0.10], approach=FORWARD, q_seed=grasp.q).q_arm
    assert carry.is_valid(lifted)
    assert abs(carry.data.body(C.BOTTLE).xpos[2] - (BOTTLE_XYZ[2] + 0.10)) < 2e-3
    pushed = ik.solve("left", BOTTLE_XYZ + [0, 0, -0.02], approach=FORWARD, q_seed=grasp.q).q_arm
    contacts = carry.contacts(pushed)
    assert {(c.body1, c.body2) for c in contacts} & {(C.BOTTLE, C.TABLE), (C.TABLE, C.BOTTLE)}


# ----------------------------------------------------------------------------- planning


def test_sbl_goes_around_the_table_edge(left):
    a, b = left["under"], left["pre_grasp"]
    blocked = left["bare"].first_invalid(_segment(a, b), DENSE_STEP_RAD)
    assert blocked is not None, "the straight joint-space segment should cross the table"
    res = planning.plan_request(planning.PlanRequest("left", a, b, left["qpos"], timeout_s=20.0, seed=1))
    assert res.planner == "SBL" and res.worker_exitcode == 0
    assert np.allclose(res.path[0], a) and np.allclose(res.path[-1], b)
    assert len(res.vertices) >= 3  # it had to turn a corner
    assert np.abs(np.diff(res.path, axis=0)).max() <= planning.PlanRequest.resolution_rad + 1e-9
    # Dense MuJoCo checks along the interpolated path: no penetration, and the clearance holds.
    assert left["bare"].first_invalid(res.path, DENSE_STEP_RAD) is None
    assert left["checker"].first_invalid(res.path, DENSE_STEP_RAD) is None
    print(f"SBL around the table: plan {res.plan_time_s:.3f} s, simplify {res.simplify_time_s:.3f} s, "
          f"worker wall {res.worker_wall_s:.2f} s, {res.raw_states} -> {len(res.vertices)} vertices")
    assert "ompl" not in sys.modules


def test_home_to_pre_grasp_and_its_trajectory_respect_limits(left):
    res = planning.plan_request(
        planning.PlanRequest("left", left["home"], left["pre_grasp"], left["qpos"], timeout_s=20.0, try_direct=False)
    )
    assert res.planner == "SBL" and res.worker_exitcode == 0
    assert left["bare"].first_invalid(res.path, DENSE_STEP_RAD) is None
    cfg = trajectory.TimingConfig(accel_limit_rad_s2=2.0, dt_s=0.01)
    traj = trajectory.arm_trajectory("left", res.path, cfg)
    _assert_within_limits(traj, trajectory.arm_velocity_limits("left"), cfg.accel_limit_rad_s2, cfg.dt_s)
    assert np.allclose(traj.q[0], left["home"]) and np.allclose(traj.q[-1], left["pre_grasp"])
    # The timed motion stays on the checked polyline.
    assert left["bare"].first_invalid(traj.q, DENSE_STEP_RAD) is None


def test_timeout_raises_planning_timeout(left):
    # 1 ms cannot validate a path: its ~60 motion checks take >= 10 ms.
    with pytest.raises(planning.PlanningTimeout, match="no collision-free path .* in 0.001 s"):
        planning.plan("left", left["under"], left["pre_grasp"], left["qpos"], timeout_s=0.001)


def test_start_in_collision_is_refused_before_spawning(scene, left):
    m, qpos = scene
    into_table = ik.solve("left", [0.75, 0.0, C.TABLE_HEIGHT_M - 0.01], approach=FORWARD).q_arm
    with pytest.raises(planning.PlanningError, match="start configuration .* in collision.*table"):
        planning.plan("left", into_table, left["pre_grasp"], qpos, timeout_s=1.0)
    with pytest.raises(planning.PlanningError, match="outside the URDF joint limits"):
        planning.plan("left", left["home"], left["home"] + [0, 0, 0, 0, 0, 5.0, 0], qpos, timeout_s=1.0)


@pytest.mark.parametrize("field, value", [
    ("timeout_s", 0.0), ("resolution_rad", float("nan")), ("clearance_m", -0.01), ("sbl_range_rad", -1.0),
    ("simplify_rounds", 1.5), ("simplify_min_gain", 1.0),
])
def test_bad_request_parameters_are_named(left, field, value):
    req = planning.PlanRequest("left", left["home"], left["pre_grasp"], left["qpos"], timeout_s=1.0)
    with pytest.raises(planning.PlanningError, match=f"^{field} must be .*, got {value!r}$"):
        planning.plan_request(dataclasses.replace(req, **{field: value}))


def _group_alive(pgid: int) -> bool:
    """Whether a process of group `pgid` still runs (zombies, dead but not yet reaped, do not count)."""
    for stat in pathlib.Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            return True
    return False


def test_worker_crash_is_a_clear_error_and_the_server_plans_on(left):
    req = planning.PlanRequest("left", left["under"], left["pre_grasp"], left["qpos"], timeout_s=5.0, debug="crash")
    with pytest.raises(planning.PlanningError, match="died with exit code -6 before sending a path.*while planning"):
        planning.plan_request(req)
    pid = planning.start_server().proc.pid
    res = planning.plan_request(dataclasses.replace(req, debug="", timeout_s=20.0))
    assert res.worker_exitcode == 0 and planning.start_server().proc.pid == pid  # the same server


def test_a_hung_plan_or_an_interrupt_ends_the_server_and_its_plan(left, monkeypatch):
    req = planning.PlanRequest("left", left["under"], left["pre_grasp"], left["qpos"], timeout_s=0.5, debug="hang")
    planning.plan_request(dataclasses.replace(req, debug="", timeout_s=20.0))  # the server is up
    monkeypatch.setattr(planning, "STARTUP_GRACE_S", 1.0)
    pid = planning.start_server().proc.pid
    with pytest.raises(planning.PlanningError, match="sent nothing within 2 s .* while planning the left arm"):
        planning.plan_request(req)
    assert not _group_alive(pid)  # the server and the sleeping plan are gone
    planning.plan_request(dataclasses.replace(req, debug="", timeout_s=20.0))  # a fresh server
    pid = planning.start_server().proc.pid

    def interrupt(*_):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGALRM, interrupt)
    try:
        signal.setitimer(signal.ITIMER_REAL, 1.0)
        with pytest.raises(KeyboardInterrupt):
            planning.plan_request(dataclasses.replace(req, timeout_s=60.0))
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert not _group_alive(pid)


def test_shutdown_ends_the_server(left):
    planning.plan_request(planning.PlanRequest("left", left["home"], left["pre_grasp"], left["qpos"], timeout_s=20.0))
    server = planning.start_server()
    planning.shutdown_server()
    assert server.proc.exitcode == 0 and not _group_alive(server.proc.pid)


def test_a_process_that_plans_exits_cleanly():
    script = textwrap.dedent(
        """
        import mujoco, numpy as np
        from bottlefarm.assets import scenes
        from bottlefarm.pipeline import collision, ik, planning
        if __name__ == "__main__":
            m = scenes.load("full_task"); d = mujoco.MjData(m)
            mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
            home = d.qpos[collision.ArmCollisionChecker(m, "left", d.qpos).qpos_adr]
            goal = ik.solve("left", [0.53, 0.10, 0.806], approach=[1, 0, 0]).q_arm
            path = planning.plan("left", home, goal, d.qpos, 20.0, try_direct=False)
            print("planned", path.shape)
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "planned" in out.stdout


# ----------------------------------------------------------------------------- straight lines

def _grasp_xyz(side, q_nq, q_arms) -> np.ndarray:
    """[N, 3] grasp frame positions (Pinocchio FK) with the arm at each row of `q_arms` [N, 7]."""
    kin = kinematics.load()
    q = q_nq.copy()
    out = []
    for q_arm in q_arms:
        q[ik.arm_q_index(side, kin)] = q_arm
        out.append(kin.frame_pose(q, C.GRASP_FRAME[side]).translation.copy())
    return np.asarray(out)


def _off_line_m(xyz, a, b) -> float:
    u = (b - a) / np.linalg.norm(b - a)
    d = xyz - a
    return float(np.linalg.norm(d - np.outer(d @ u, u), axis=1).max())


def _dense(path, n=20):
    s = np.linspace(0, 1, n)[:, None]
    return np.concatenate([path[i] + s * (path[i + 1] - path[i]) for i in range(len(path) - 1)])


def test_linear_path_keeps_the_pick_approach_on_its_line(left):
    """The pick approach (fingers horizontal, open): a straight joint segment bows the grasp
    frame off the line by more than the 8 mm between an open finger and the bottle; the
    waypoint path stays on it within 1 mm and clear of the bottle."""
    kin = kinematics.load()
    R = pick.pick_rotation()
    q = kin.q_from_named(scenes.HOME_POSE)
    pre = ik.solve("left", PRE_GRASP, R, q_seed=q, accept=left["checker"].is_valid).q_arm
    q[ik.arm_q_index("left", kin)] = pre
    at = ik.solve("left", BOTTLE_XYZ, R, q_seed=q, config=ik.IKConfig(restarts=0)).q_arm
    path = motion.linear_path("left", q, at, R, step_m=0.02, max_joint_step_rad=0.3, checker=left["bare"])
    a, b = _grasp_xyz("left", q, [pre, at])
    assert len(path) == 7 and np.allclose(path[0], pre) and np.allclose(path[-1], at)
    assert left["bare"].first_invalid(path, DENSE_STEP_RAD) is None
    assert _off_line_m(_grasp_xyz("left", q, _dense(path)), a, b) < 1e-3
    assert _off_line_m(_grasp_xyz("left", q, _dense(_segment(pre, at))), a, b) > 5e-3


def test_linear_path_refuses_a_branch_change(left):
    kin = kinematics.load()
    q = kin.q_from_named(scenes.HOME_POSE)
    q[ik.arm_q_index("left", kin)] = left["pre_grasp"]
    R = kin.frame_pose(q, C.GRASP_FRAME["left"]).rotation.copy()
    with pytest.raises(ik.IKError, match="joint jump .* changed branch"):
        motion.linear_path("left", q, left["home"], R, step_m=0.02, max_joint_step_rad=0.05)


# ----------------------------------------------------------------------------- trajectory


def _assert_within_limits(traj, v_max, a_max, dt):
    qd = np.diff(traj.q, axis=0) / dt
    qdd = np.diff(traj.q, 2, axis=0) / dt**2
    assert np.all(np.abs(qd) <= v_max * (1 + 1e-6) + 1e-9), np.abs(qd).max(axis=0) / v_max
    assert np.all(np.abs(qdd) <= a_max * (1 + 1e-6) + 1e-9), np.abs(qdd).max()
    assert np.all(np.abs(traj.qd) <= v_max * (1 + 1e-9))
    assert np.allclose(np.diff(traj.t_s), dt)


@pytest.mark.parametrize("scale", [0.3, 1.0, 3.0])
def test_trajectory_limits_on_random_polylines(scale):
    rng = np.random.default_rng(int(scale * 10))
    corners = rng.uniform(-1, 1, (5, 7)) * scale
    # Dense collinear waypoints, as the planner's interpolated path has.
    edges = [np.linspace(corners[i], corners[i + 1], 37, endpoint=False) for i in range(4)]
    path = np.concatenate(edges + [corners[-1:]])
    cfg = trajectory.TimingConfig(accel_limit_rad_s2=2.0, velocity_scale=0.8, dt_s=0.008)
    traj = trajectory.arm_trajectory("left", path, cfg)
    v = trajectory.arm_velocity_limits("left") * 0.8
    _assert_within_limits(traj, v, 2.0, cfg.dt_s)
    assert np.allclose(traj.vertices, corners)  # stops only at the true corners
    assert np.allclose(traj.q[0], corners[0]) and np.allclose(traj.q[-1], corners[-1])
    # Time-optimal per segment: some joint cruises at its velocity limit, or (a triangular
    # profile) accelerates at the acceleration limit.
    qdd = np.diff(traj.q, 2, axis=0) / cfg.dt_s**2
    for i in range(4):
        seg = (traj.t_s >= traj.vertex_t_s[i]) & (traj.t_s < traj.vertex_t_s[i + 1])
        v_ratio = (np.abs(traj.qd[seg]).max(axis=0) / v).max()
        a_ratio = np.abs(qdd[seg[1:-1]]).max() / 2.0
        assert v_ratio > 0.999 or a_ratio > 0.999, (v_ratio, a_ratio)
    # Rest at each corner.
    for tv, qv in zip(traj.vertex_t_s, traj.vertices, strict=True):
        k = int(round(tv / cfg.dt_s))
        if abs(k * cfg.dt_s - tv) < 1e-9:
            assert np.allclose(traj.q[k], qv)


def test_trajectory_of_a_point_is_a_single_sample():
    traj = trajectory.arm_trajectory("left", np.zeros((3, 7)))
    assert traj.q.shape == (1, 7) and traj.duration_s == 0.0
