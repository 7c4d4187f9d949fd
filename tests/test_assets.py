import mujoco
import numpy as np
import pytest

from bottlefarm.assets import constants as C
from bottlefarm.assets import robot, scenes, urdf
from bottlefarm.pipeline import kinematics


def test_urdf_mends():
    s = urdf.tiago_urdf_string()
    assert ".dae" not in s and "package://" not in s
    assert "hand_left_thumb" not in s and "wheel_right" not in s and "caster" not in s
    for side in C.SIDES:
        assert C.GRASP_FRAME[side] in s and C.FINGER_JOINTS[side][0] in s


@pytest.mark.parametrize("name", scenes.SCENES)
def test_scenes_compile(name):
    m = scenes.load(name)
    names = {m.joint(i).name for i in range(m.njnt)}
    for side in C.SIDES:
        assert set(C.ARM_JOINTS[side]) <= names and set(C.FINGER_JOINTS[side]) <= names
        assert m.sensor(C.FORCE_SENSOR[side]).dim[0] == 3 and m.sensor(C.TORQUE_SENSOR[side]).dim[0] == 3
    assert C.TORSO_JOINT in names and set(C.HEAD_JOINTS) <= names
    assert m.nu == len(robot.actuated_joints())
    assert not any("wheel" in n or "caster" in n for n in names)
    # Arm limits come from the URDF.
    j = m.joint("arm_left_7_joint")
    assert np.allclose(j.range, [-2.0943951, 2.0943951], atol=1e-6)
    cam = m.camera(C.HEAD_CAMERA)
    fy = 0.5 * C.CAMERA_HEIGHT / np.tan(np.deg2rad(cam.fovy[0]) / 2)
    assert abs(fy - C.CAMERA_FY) < 1e-6


def test_mjx_scenes_have_no_meshes_or_contacts():
    for name in ("unscrew", "unscrew_thread"):
        m = scenes.load(name)
        assert m.nmesh == 0
        assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)


def test_full_task_bottle_on_table_and_home_pose_collision_free():
    m = scenes.load("full_task")
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    d.ctrl[:] = d.qpos[[m.joint(j).qposadr[0] for j in robot.actuated_joints()]]
    for _ in range(250):
        mujoco.mj_step(m, d)
    z = d.body(C.BOTTLE).xpos[2]
    assert abs(z - (C.TABLE_HEIGHT_M + C.BOTTLE_BODY_HEIGHT_M / 2)) < 3e-3  # resting on the table
    robot_bodies = {m.body(n).id for n in [C.GRASP_FRAME["left"], C.GRASP_FRAME["right"]]}
    for i in range(d.ncon):
        c = d.contact[i]
        b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
        assert not ({b1, b2} & robot_bodies), "a gripper touches something at home"


def test_pinocchio_fk_matches_mujoco():
    kin = kinematics.load()
    m = scenes.load("unscrew")
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    for _ in range(50):
        named = {}
        for j in kinematics.KINEMATIC_JOINTS:
            lo, hi = m.joint(j).range
            named[j] = rng.uniform(lo, hi)
        mujoco.mj_resetData(m, d)
        robot.set_qpos_by_name(m, d.qpos, named)
        mujoco.mj_kinematics(m, d)
        q = kin.q_from_named(named)
        for side in C.SIDES:
            for frame in (C.GRASP_FRAME[side], C.TOOL_LINK[side], C.WRIST_FT_LINK[side]):
                X = kin.frame_pose(q, frame)
                b = d.body(frame)
                assert np.linalg.norm(X.translation - b.xpos) < 1e-3
                R_err = X.rotation.T @ b.xmat.reshape(3, 3)
                ang = np.arccos(np.clip((np.trace(R_err) - 1) / 2, -1, 1))
                assert ang < 1e-3


def test_pre_unscrew_pose_places_grasp_frames():
    m = scenes.load("unscrew_thread")
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("pre_unscrew").id)
    mujoco.mj_forward(m, d)
    x, y = C.BOTTLE_XY_M
    pl = d.body(C.GRASP_FRAME["left"]).xpos
    pr = d.body(C.GRASP_FRAME["right"]).xpos
    assert np.linalg.norm(pl - [x, y, C.LEFT_GRASP_Z_M]) < 2e-3
    assert np.linalg.norm(pr - [x, y, C.LEFT_GRASP_Z_M + C.CAP_ABOVE_GRASP_M]) < 2e-3
    # The bottle stands upright in the left gripper; the right gripper points down.
    assert np.allclose(d.body(C.BOTTLE).xmat.reshape(3, 3), np.eye(3), atol=1e-3)
    assert d.body(C.GRASP_FRAME["right"]).xmat.reshape(3, 3)[2, 0] < -0.999
    # Weld and thread hold at the keyframe.
    assert np.all(np.abs(d.efc_pos[: d.ne]) < 1e-6)


@pytest.mark.parametrize("name", ["unscrew", "unscrew_thread"])
def test_lean_task_scene_keeps_the_fig9_kinematics(name):
    full, lean = scenes.load(name), scenes.load(name, lean=True)
    poses = []
    for m in (full, lean):
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, m.key("pre_unscrew").id)
        mujoco.mj_forward(m, d)
        poses.append([(d.body(C.GRASP_FRAME[s]).xpos.copy(), d.body(C.GRASP_FRAME[s]).xmat.copy()) for s in C.SIDES])
    for (p_f, R_f), (p_l, R_l) in zip(*poses, strict=True):
        assert np.allclose(p_f, p_l, atol=1e-9) and np.allclose(R_f, R_l, atol=1e-9)
    names = {lean.joint(i).name for i in range(lean.njnt)}
    assert not names & set(C.IDLE_TASK_JOINTS) and set(C.ARM_JOINTS["left"]) <= names
    assert lean.nv == full.nv - len(C.IDLE_TASK_JOINTS) and lean.nu == 14
    robot_dofs = [lean.jnt_dofadr[i] for i in range(lean.njnt) if lean.joint(i).name in set(C.ARM_JOINTS["left"])]
    assert np.all(lean.dof_frictionloss[robot_dofs] == 0)
    assert not lean.jnt_limited[lean.joint(C.ARM_JOINTS["left"][0]).id]
    with pytest.raises(ValueError, match="lean"):
        scenes.load("full_task", lean=True)


def test_fused_lean_scene_runs_the_same_dynamics():
    """`fuse_static` merges jointless bodies (fewer bodies for MJX) without changing the
    motion, the grasp-site poses or the wrist F/T readings under moving arm targets."""
    plain = scenes.load("unscrew_thread", lean=True)
    fused = scenes.load("unscrew_thread", lean=True, fuse_static=True)
    assert fused.nbody < plain.nbody / 2 and fused.nv == plain.nv and fused.nu == plain.nu
    runs = []
    for m in (plain, fused):
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, m.key("pre_unscrew").id)
        ctrl0 = d.ctrl.copy()
        trace = []
        for k in range(40):
            d.ctrl[:] = ctrl0 + 0.1 * np.sin(0.2 * k + np.arange(m.nu))
            for _ in range(5):
                mujoco.mj_step(m, d)
            sites = [np.concatenate([d.site(C.GRASP_SITE[s]).xpos, d.site(C.GRASP_SITE[s]).xmat]) for s in C.SIDES]
            trace.append(np.concatenate([d.qpos, *sites, d.sensordata]))
        runs.append(np.array(trace))
    assert np.abs(runs[0][:, : plain.nq] - runs[0][0, : plain.nq]).max() > 0.05  # it moved
    np.testing.assert_allclose(runs[1], runs[0], atol=1e-6, rtol=1e-6)
    with pytest.raises(ValueError, match="lean"):
        scenes.unscrew_spec(with_bottle=True, fuse_static=True)
