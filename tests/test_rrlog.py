"""`pipeline.rrlog` (with `rrrobot`, `rrcli`): a tiny synthetic run, read back offline with rerun's own CLI.

conftest.py sets `RERUN=off`, which switches rerun's recordings off altogether (not only its
analytics); these tests turn it back on. `CI=1` keeps the `rerun` CLI from recording analytics.
"""

from __future__ import annotations

import dataclasses
import pathlib
import re
import subprocess
import tempfile
import warnings

import mujoco
import numpy as np
import pytest

from bottlefarm.assets import constants as C

rr = pytest.importorskip("rerun")

LINKS = ("arm_right_1_link", "arm_right_2_link", C.GRASP_FRAME["right"])


@dataclasses.dataclass(frozen=True)
class _Intrinsics:
    width: int = 32
    height: int = 24
    fx: float = 30.0
    fy: float = 30.0
    cx: float = 16.0
    cy: float = 12.0


@pytest.fixture
def rerun_on(monkeypatch):
    monkeypatch.setenv("RERUN", "on")
    monkeypatch.setenv("CI", "1")


def _rerun_cli(*args: str) -> subprocess.CompletedProcess:
    from bottlefarm.pipeline import rrcli

    out = rrcli.rerun_cli(*args, timeout_s=60)
    return subprocess.CompletedProcess(out.args, out.returncode, out.stdout.decode(errors="replace"),
                                       out.stderr.decode(errors="replace"))


def _quat_matrix(x, y, z, w) -> np.ndarray:
    """[3, 3] rotation of a unit quaternion (x, y, z, w), by MuJoCo (independent of Pinocchio's Eigen)."""
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.array([w, x, y, z], dtype=np.float64))
    return mat.reshape(3, 3)


@pytest.fixture(scope="module")
def kin():
    from bottlefarm.pipeline import kinematics

    return kinematics.load()


def _synthetic_run(path: pathlib.Path, kin, **logger_kw) -> None:
    from bottlefarm.pipeline import rrlog

    rng = np.random.default_rng(0)
    intr = _Intrinsics()
    q0 = kin.q_from_named(C.PRE_UNSCREW_POSE)
    with rrlog.RunLogger(path, **logger_kw) as log:
        assert log.enabled
        log.stage("obtain positions", 0.0, 1.4)
        T_base_cam = kin.frame_pose(q0, C.CAMERA_LINK).homogeneous
        rgb = rng.integers(0, 256, (intr.height, intr.width, 3), dtype=np.uint8)
        depth = rng.uniform(0.5, 2.0, (intr.height, intr.width)).astype(np.float32)
        log.images(0.1, rgb, depth, intr, T_base_cam)
        mask = np.zeros((intr.height, intr.width), bool)
        mask[6:18, 12:20] = True
        log.perception(0.2, (12, 6, 8, 12), mask, (15.5, 11.5), (15.5, 4.0), [0.45, 0.0, 0.85], [0.45, 0.0, 0.95])
        log.stage("unscrew", 1.4, 2.0)
        for k in range(3):
            t = 1.4 + 0.1 * k
            q = q0.copy()
            q[kin.q_index["arm_right_2_joint"]] += 0.1 * k
            log.robot(t, {link: kin.frame_pose(q, link).homogeneous for link in LINKS}, step=k)
            log.ft(t, "left", rng.normal(size=3), rng.normal(size=3), step=k)
            log.ft(t, "right", rng.normal(size=3), rng.normal(size=3), step=k)
            log.action(t, 0.01, -0.01, step=k)
            log.relative_angle(t, 0.2 * k, step=k)
            log.gripper_z(t, 0.95 + 0.001 * k, step=k)
        log.robot_q(1.9, q0)  # the left arm and head, through rerun's URDF joints
        log.path("planned/right", 1.4, rng.normal(size=(6, 3)))
        log.joint_path("executed/right", 1.9, np.stack([q0, q]), C.GRASP_FRAME["right"])


def test_run_rrd_verifies_and_lists_entities(tmp_path, rerun_on, kin):
    path = tmp_path / "run.rrd"
    _synthetic_run(path, kin)
    assert path.stat().st_size > 0
    assert not [p for p in tmp_path.iterdir() if p != path], "the temporary URDF directory should be gone"

    verify = _rerun_cli("rrd", "verify", str(path))
    assert verify.returncode == 0, verify.stdout + verify.stderr

    printed = _rerun_cli("rrd", "print", str(path))
    assert printed.returncode == 0, printed.stderr
    entities = set(re.findall(r" - (/\S*) - ", printed.stdout))
    expected = {
        "/pipeline/stages",
        "/pipeline/stage_index",
        "/camera",
        "/camera/rgb",
        "/camera/depth",
        "/camera/rgb/roi",
        "/camera/rgb/mask",
        "/camera/rgb/centroids",
        "/perception/body",
        "/perception/cap",
        "/robot/tiago_dual",
        "/robot/tf_static",
        "/robot/root",
        *(f"/robot/links/{link}" for link in LINKS),
        "/robot/links/arm_left_1_link",
        "/paths/planned/right",
        "/paths/executed/right",
        "/ft/left/force",
        "/ft/left/torque",
        "/ft/right/force",
        "/ft/right/torque",
        "/action/dtheta_left",
        "/action/dtheta_right",
        "/relative_angle",
        "/gripper_z",
    }
    assert expected <= entities, f"missing: {sorted(expected - entities)}"
    assert any(e.startswith("/robot/tiago_dual/visual_geometries/") for e in entities)
    assert not any("collision_geometries" in e for e in entities)

    # What kind of data each entity carries.
    for entity, column in [
        ("/camera/rgb", "Image:buffer"),
        ("/camera/rgb", "Pinhole:image_from_camera"),
        ("/camera/depth", "DepthImage:meter"),
        ("/camera/rgb/mask", "SegmentationImage:buffer"),
        ("/camera/rgb/roi", "Boxes2D:half_sizes"),
        ("/camera/rgb/centroids", "Points2D:positions"),
        ("/perception/body", "Points3D:positions"),
        ("/paths/planned/right", "LineStrips3D:strips"),
        ("/pipeline/stages", "TextLog:text"),
        ("/gripper_z", "Scalars:scalars"),
        ("/robot/links/arm_right_2_link", "Transform3D:parent_frame"),
    ]:
        assert re.search(rf" - {re.escape(entity)} - data columns: \[[^\]]*{re.escape(column)}", printed.stdout), (
            entity,
            column,
        )

    # The temporal data sits on the sim and step timelines.
    verbose = _rerun_cli("rrd", "print", "-vv", "--entity", "/robot/links/arm_right_2_link", str(path))
    assert verbose.returncode == 0, verbose.stderr
    assert "index_name: sim" in verbose.stdout and "index_name: step" in verbose.stdout


def test_close_optimizes_the_file_keeping_its_entities(tmp_path, rerun_on, kin):
    # The rewrite that lets rerun 0.41's viewer load the whole scene must keep every entity and
    # leave no temporary file; a file it cannot read stays as it was, with a warning.
    from bottlefarm.pipeline import rrcli

    raw, opt = tmp_path / "raw.rrd", tmp_path / "opt.rrd"
    _synthetic_run(raw, kin, optimize=False)
    _synthetic_run(opt, kin)

    def entities(path):
        printed = _rerun_cli("rrd", "print", str(path))
        assert printed.returncode == 0, printed.stderr
        return set(re.findall(r" - (/\S*) - ", printed.stdout))

    assert entities(opt) == entities(raw)
    assert _rerun_cli("rrd", "verify", str(opt)).returncode == 0
    assert not list(tmp_path.glob("*.opt"))
    bad = tmp_path / "not_an.rrd"
    bad.write_bytes(b"not a recording")
    with pytest.warns(UserWarning, match="kept the file as written"):
        assert rrcli.optimize_rrd(bad) is False
    assert bad.read_bytes() == b"not a recording"


def test_link_poses_match_rerun_urdf_joints(kin):
    """Pinocchio FK, made parent-relative as `robot()` logs it, equals rerun's own URDF joint model
    (what `joints()` logs), so both ways of moving the robot show the same pose."""
    from bottlefarm.pipeline import rrrobot

    q = kin.q_from_named(C.PRE_UNSCREW_POSE)
    with tempfile.TemporaryDirectory() as tmp:
        tree = rr.urdf.UrdfTree.from_file_path(rrrobot.write_urdf(pathlib.Path(tmp)))
    for name, i in kin.q_index.items():
        joint = tree.get_joint_by_name(name)
        ref = joint.compute_transform(q[i], clamp=False)
        t_ref = np.array(ref.translation.as_arrow_array().to_pylist()[0])
        R_ref = _quat_matrix(*ref.quaternion.as_arrow_array().to_pylist()[0])
        rel = rrrobot.relative_pose(
            kin.frame_pose(q, joint.parent_link).homogeneous, kin.frame_pose(q, joint.child_link).homogeneous
        )
        np.testing.assert_allclose(rel[:3, 3], t_ref, atol=1e-5, err_msg=name)
        np.testing.assert_allclose(rel[:3, :3], R_ref, atol=1e-5, err_msg=name)


def test_rerun_off_is_a_no_op(tmp_path, monkeypatch):
    from bottlefarm.pipeline import rrlog

    monkeypatch.setenv("RERUN", "off")
    path = tmp_path / "off.rrd"
    with rrlog.RunLogger(path) as log:
        assert not log.enabled
        log.stage("x", 0.0, 1.0)
        log.gripper_z(0.0, 1.0)
        log.robot(0.0, {"arm_right_1_link": np.eye(4)})
    assert not path.exists()


def test_bad_inputs_say_what_was_expected(tmp_path, rerun_on):
    from bottlefarm.pipeline import rrlog

    with rrlog.RunLogger(tmp_path / "bad.rrd", robot_model=False) as log:
        with pytest.raises(ValueError, match=r"uint8 \[24, 32, 3\]"):
            log.images(0.0, np.zeros((24, 32), np.uint8), np.zeros((24, 32), np.float32), _Intrinsics(), np.eye(4))
        with pytest.raises(ValueError, match=r"points \[N, 3\]"):
            log.path("p", 0.0, np.zeros((4, 2)))
        with pytest.raises(RuntimeError, match="robot_model=False"):
            log.robot(0.0, {"arm_right_1_link": np.eye(4)})


def test_joints_past_their_limits_are_logged_unclamped_and_unknown_ones_refused(tmp_path, rerun_on, kin):
    from bottlefarm.pipeline import rrlog

    with rrlog.RunLogger(tmp_path / "limits.rrd", transform_batch=1, optimize=False) as log:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # rerun warns when it clamps a value
            log.joints(0.0, {"arm_right_2_joint": 10.0, "torso_lift_joint": 1.0}, step=0)
        with pytest.raises(KeyError, match="'no_such_joint' is not a joint"):
            log.joints(0.1, {"no_such_joint": 0.0})
        with pytest.raises(KeyError, match="not links of the URDF"):
            log.robot(0.1, {"no_such_link": np.eye(4)})


def test_relative_pose_inverts_the_parent():
    from bottlefarm.pipeline import rrrobot

    rng = np.random.default_rng(3)

    def random_pose():
        q = rng.normal(size=4)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = _quat_matrix(*q / np.linalg.norm(q)), rng.normal(size=3)
        return T

    A, B = random_pose(), random_pose()
    np.testing.assert_allclose(A @ rrrobot.relative_pose(A, B), B, atol=1e-12)


def test_quat_xyzw_round_trips_including_half_turns():
    from bottlefarm.pipeline import rrrobot

    rng = np.random.default_rng(2)
    axes = rng.normal(size=(200, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(-np.pi, np.pi, 150), np.full(50, np.pi)])  # half turns: w = 0
    R = np.stack([_quat_matrix(*(np.sin(th / 2) * a), np.cos(th / 2)) for a, th in zip(axes, angles, strict=True)])
    q = rrrobot.quat_xyzw(R)
    assert q.shape == (200, 4)
    back = np.stack([_quat_matrix(*qi) for qi in q])
    np.testing.assert_allclose(back, R, atol=1e-12)
