import mujoco
import numpy as np
import pinocchio as pin
import pytest

from bottlefarm.assets import constants as C
from bottlefarm.assets import robot, scenes
from bottlefarm.pipeline import ik, kinematics

POS_TOL_M = 1e-3
ROT_TOL_RAD = 1e-3


def _angle(R_a, R_b):
    return float(np.linalg.norm(pin.log3(R_a.T @ R_b)))


def _reachable_targets(side, n, rng):
    """FK of random, well-conditioned configurations (so every target is reachable)."""
    kin = kinematics.load()
    idx = ik.arm_q_index(side)
    lo, hi = kin.model.lowerPositionLimit[idx], kin.model.upperPositionLimit[idx]
    out = []
    while len(out) < n:
        q = ik.home_q()
        q[idx] = rng.uniform(lo, hi)
        if ik.min_singular_value(side, q) < 2.5 * ik.IKConfig().min_singular_value:
            continue
        out.append(kin.frame_pose(q, C.GRASP_FRAME[side]))
    return out


def _mujoco_grasp_pose(q):
    """Grasp-frame poses of both arms in the full-task MuJoCo model for Pinocchio config q."""
    kin = kinematics.load()
    m = scenes.load("full_task")
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    robot.set_qpos_by_name(m, d.qpos, {name: q[i] for name, i in kin.q_index.items()})
    mujoco.mj_kinematics(m, d)
    return {s: (d.body(C.GRASP_FRAME[s]).xpos.copy(), d.body(C.GRASP_FRAME[s]).xmat.reshape(3, 3).copy())
            for s in C.SIDES}


@pytest.mark.parametrize("side", C.SIDES)
def test_ik_converges_on_random_reachable_targets_and_matches_mujoco_fk(side):
    kin = kinematics.load()
    rng = np.random.default_rng(7 if side == "left" else 8)
    targets = _reachable_targets(side, 12, rng)  # 24 over both arms
    idx = ik.arm_q_index(side)
    lo, hi = kin.model.lowerPositionLimit[idx], kin.model.upperPositionLimit[idx]
    seed = ik.home_q()
    solved = 0
    for X in targets:
        sol = ik.solve(side, X.translation, X.rotation, q_seed=seed)
        # Residual re-measured independently of the solver's own bookkeeping.
        X_sol = kin.frame_pose(sol.q, C.GRASP_FRAME[side])
        assert np.linalg.norm(X_sol.translation - X.translation) < POS_TOL_M
        assert _angle(X_sol.rotation, X.rotation) < ROT_TOL_RAD
        assert np.all(sol.q_arm >= lo - 1e-12) and np.all(sol.q_arm <= hi + 1e-12)
        assert sol.sigma_min >= ik.IKConfig().min_singular_value
        # Only this arm moved.
        others = np.setdiff1d(np.arange(kin.model.nq), idx)
        assert np.array_equal(sol.q[others], seed[others])
        # Same grasp-frame pose in MuJoCo's full-task model.
        p_mj, R_mj = _mujoco_grasp_pose(sol.q)[side]
        assert np.linalg.norm(p_mj - X.translation) < POS_TOL_M
        assert _angle(R_mj, X.rotation) < ROT_TOL_RAD
        solved += 1
    assert solved == len(targets)


def test_ik_approach_axis_only_leaves_roll_free():
    side = "left"
    target = np.array([0.53, 0.10, 0.81])  # in front of the full task's bottle
    approach = np.array([1.0, 0.0, 0.0])
    sol = ik.solve(side, target, approach=approach)
    X = kinematics.load().frame_pose(sol.q, C.GRASP_FRAME[side])
    assert np.linalg.norm(X.translation - target) < POS_TOL_M
    a = X.rotation[:, ik.APPROACH_AXIS]
    assert np.arccos(np.clip(a @ approach, -1, 1)) < ROT_TOL_RAD
    p_mj, R_mj = _mujoco_grasp_pose(sol.q)[side]
    assert np.linalg.norm(p_mj - target) < POS_TOL_M


def test_ik_with_torso_moves_the_torso_within_limits():
    side = "right"
    target = np.array([0.45, -0.05, 1.10])
    sol = ik.solve(side, target, approach=[1.0, 0.0, 0.0], use_torso=True)
    X = kinematics.load().frame_pose(sol.q, C.GRASP_FRAME[side])
    assert np.linalg.norm(X.translation - target) < POS_TOL_M
    assert 0.0 <= sol.torso_m <= 0.35


def test_unreachable_target_raises_naming_target_and_residual():
    with pytest.raises(ik.IKError, match=r"position \[2\.0, 0\.0, 1\.0\].*residual"):
        ik.solve("left", [2.0, 0.0, 1.0], np.eye(3), config=ik.IKConfig(restarts=2, max_iters=100))


def test_near_singular_solutions_are_refused():
    kin = kinematics.load()
    idx = ik.arm_q_index("left")
    q = ik.home_q()
    q[idx] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # arm stretched, wrist aligned
    assert ik.min_singular_value("left", q) < 1e-6
    q[idx] = [0.5, 0.3, 0.2, 1.0, 0.3, 0.8, 0.1]
    X = kin.frame_pose(q, C.GRASP_FRAME["left"])
    assert ik.min_singular_value("left", q) > 0.02
    # Same reachable target, but a threshold no configuration meets: every start is refused.
    cfg = ik.IKConfig(min_singular_value=10.0, restarts=2)
    with pytest.raises(ik.IKSingularError, match="singular"):
        ik.solve("left", X.translation, X.rotation, config=cfg)


def test_accept_filter_rejections_are_reported():
    X = kinematics.load().frame_pose(ik.home_q(), C.GRASP_FRAME["left"])
    with pytest.raises(ik.IKError, match="rejected by `accept`"):
        ik.solve("left", X.translation, X.rotation, accept=lambda q: False, config=ik.IKConfig(restarts=1))
