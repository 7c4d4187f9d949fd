"""Stage 1 "obtain positions" (Fig. 5): rendering, camera model, accuracy and its errors."""

import os
import subprocess
import sys
import textwrap

import cv2
import mujoco
import numpy as np
import pytest

from bottlefarm.assets import constants as C
from bottlefarm.assets import robot, scenes
from bottlefarm.pipeline import camera as cam
from bottlefarm.pipeline import kinematics
from bottlefarm.pipeline import perception as P

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOL_M = 0.01  # the stage's accuracy spec
BLUE, RED = (0.55, 0.8, 0.95, 1.0), (0.9, 0.15, 0.1, 1.0)
COLOUR_PAIRS = {  # body, cap
    "blue-red": (BLUE, RED),
    "green-yellow": ((0.2, 0.7, 0.3, 1.0), (0.95, 0.85, 0.1, 1.0)),
    "white-blue": ((0.92, 0.92, 0.92, 1.0), (0.1, 0.2, 0.8, 1.0)),
    "orange-black": ((0.95, 0.5, 0.1, 1.0), (0.05, 0.05, 0.05, 1.0)),
}
# Reachable bottle placements on the table (front edge x = 0.55 m).
PLACEMENTS = [tuple(p) for p in np.random.default_rng(7).uniform([0.6, -0.1], [0.75, 0.25], size=(5, 2))]


@pytest.fixture(scope="module")
def rig():
    model = scenes.full_task_spec().compile()  # a fresh model: these tests recolour it
    data = mujoco.MjData(model)
    with cam.HeadCamera(model) as camera:
        yield model, data, camera, kinematics.load()


def _set_scene(model, data, xy, body_rgba=BLUE, cap_rgba=RED, z=None):
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    adr = model.joint(C.BOTTLE_FREE_JOINT).qposadr[0]
    data.qpos[adr:adr + 2] = xy
    if z is not None:
        data.qpos[adr + 2] = z
    for geom in (C.BOTTLE_BODY_GEOM, "bottle_neck"):
        model.geom_rgba[model.geom(geom).id] = body_rgba
    model.geom_rgba[model.geom(C.CAP_GEOM).id] = cap_rgba
    mujoco.mj_forward(model, data)


def _in_base(model, data, p_world):
    base = data.body(C.BASE_LINK)
    return base.xmat.reshape(3, 3).T @ (p_world - base.xpos)


def test_intrinsics_follow_the_model_camera():
    model = scenes.load("full_task")
    intr = cam.CameraIntrinsics.from_model(model)
    assert (intr.width, intr.height) == (C.CAMERA_WIDTH, C.CAMERA_HEIGHT)
    assert intr.fx == pytest.approx(C.CAMERA_FX) and intr.fy == pytest.approx(C.CAMERA_FY)
    assert (intr.cx, intr.cy) == (C.CAMERA_CX - 0.5, C.CAMERA_CY - 0.5)  # pixel-centre convention
    p = np.array([[0.1, -0.05, 0.8], [0.0, 0.0, 1.0]])
    uv = intr.project(p)
    assert np.allclose(intr.deproject(uv[:, 0], uv[:, 1], p[:, 2]), p)


def test_camera_pose_pinocchio_matches_mujoco_and_depth_is_metric(rig):
    model, data, camera, kin = rig
    _set_scene(model, data, C.FULL_TASK_BOTTLE_XY_M)
    T_pin = cam.camera_pose_in_base(kin, cam.joint_reading(kin, data))
    assert np.allclose(T_pin, camera.optical_pose_world(data), atol=1e-9)  # base = world here
    frame = camera.capture(data)
    assert frame.rgb.shape == (480, 640, 3) and frame.rgb.dtype == np.uint8
    # Table-top pixels back-projected with these intrinsics and this pose land on the table.
    points = cam.depth_to_points(frame.depth_m, camera.intrinsics, T_pin)
    scene = P.fit_table(frame.depth_m, camera.intrinsics, T_pin)
    on_top = (points[..., 0] > C.TABLE_X_M - C.TABLE_SIZE_M[0] / 2 + 0.005)  # off the table's front face
    near_bottle = cv2.dilate(scene.objects.astype(np.uint8), np.ones((31, 31), np.uint8)).astype(bool)
    table = scene.valid & ~near_bottle & (np.abs(scene.height_m) < 0.004) & on_top
    assert table.sum() > 50_000
    assert np.abs(points[table][:, 2] - C.TABLE_HEIGHT_M).max() < 2e-4
    assert scene.plane[2] > 0.9999
    assert scene.table_z_at(np.array(C.FULL_TASK_BOTTLE_XY_M)) == pytest.approx(C.TABLE_HEIGHT_M, abs=1e-4)


@pytest.mark.parametrize("pair", ["blue-red", "green-yellow", *(pytest.param(p, marks=pytest.mark.slow)
                                                       for p in ("white-blue", "orange-black"))])
def test_positions_within_1cm_over_placements(rig, pair):
    model, data, camera, kin = rig
    body_rgba, cap_rgba = COLOUR_PAIRS[pair]
    errors = []
    for xy in PLACEMENTS:
        _set_scene(model, data, xy, body_rgba, cap_rgba)
        out = P.obtain_positions(model, data, camera, kin)
        e_body = np.linalg.norm(out.bottle_body_xyz - _in_base(model, data, data.body(C.BOTTLE).xpos))
        e_cap = np.linalg.norm(out.cap_xyz - _in_base(model, data, data.body(C.CAP).xpos))
        errors.append((e_body, e_cap))
    errors = np.array(errors)
    print(f"{pair}: body max {1e3 * errors[:, 0].max():.2f} mm, cap max {1e3 * errors[:, 1].max():.2f} mm")
    assert errors.max() < TOL_M, errors


def test_positions_carry_consistent_masks_and_boxes(rig):
    model, data, camera, kin = rig
    _set_scene(model, data, C.FULL_TASK_BOTTLE_XY_M)
    out = P.obtain_positions(model, data, camera, kin)
    assert out.body_mask.shape == out.cap_mask.shape == out.depth_m.shape == (480, 640)
    assert not (out.body_mask & out.cap_mask).any()
    assert out.body_mask.sum() > 5 * out.cap_mask.sum() > 0
    roi = out.roi.grown(2, out.body_mask.shape)
    for box in (out.body_box, out.cap_box):
        assert roi.x0 <= box.x0 < box.x1 <= roi.x1 and roi.y0 <= box.y0 < box.y1 <= roi.y1
    assert out.cap_box.y0 < out.body_box.y0 + 5  # the cap is at the top of the ROI
    assert out.cap_centroid_px[1] < out.body_centroid_px[1]
    # The cap's image centroid is near the projection of its true centre.
    p = np.linalg.inv(out.T_base_cam) @ np.r_[_in_base(model, data, data.body(C.CAP).xpos), 1.0]
    assert np.linalg.norm(camera.intrinsics.project(p[:3])[0] - out.cap_centroid_px) < 6.0
    assert out.contrast > 50.0


def test_circle_fit_with_known_radius_from_a_front_arc():
    rng = np.random.default_rng(0)
    centre, r = np.array([0.65, 0.1]), C.BOTTLE_RADIUS_M
    a = rng.uniform(np.pi / 2, 3 * np.pi / 2, 200)  # the half facing a camera at -x
    xy = centre + r * np.c_[np.cos(a), np.sin(a)] + rng.normal(0, 2e-4, (200, 2))
    fit = P.fit_circle_fixed_radius(xy, r, init=xy.mean(axis=0) + [0.5 * r, 0.0])
    assert np.linalg.norm(fit - centre) < 5e-4


def test_no_bottle_in_view_raises(rig):
    model, data, camera, kin = rig
    _set_scene(model, data, (-1.0, 0.0), z=0.1)  # behind the robot
    with pytest.raises(P.NoBottleError, match="no bottle found in the camera view"):
        P.obtain_positions(model, data, camera, kin)


def test_bottle_cut_off_by_the_image_edge_raises(rig):
    model, data, camera, kin = rig
    _set_scene(model, data, (0.6, 0.32))
    with pytest.raises(P.NoBottleError, match="cut off by the image edge"):
        P.obtain_positions(model, data, camera, kin)


@pytest.mark.parametrize("colour", [RED, BLUE])
def test_body_and_cap_of_one_colour_raise(rig, colour):
    model, data, camera, kin = rig
    _set_scene(model, data, C.FULL_TASK_BOTTLE_XY_M, colour, colour)
    with pytest.raises(P.NoContrastError, match="body and cap colours cannot be told apart"):
        P.obtain_positions(model, data, camera, kin)
    assert issubclass(P.NoContrastError, P.PerceptionError) and issubclass(P.NoBottleError, P.PerceptionError)


def test_yolo_detector_needs_ultralytics():
    try:
        import ultralytics  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="pip install ultralytics"):
            P.YoloDetector("weights.pt")
    else:
        pytest.skip("ultralytics is installed")


def test_stage_never_imports_jax():
    code = textwrap.dedent("""
        import sys, mujoco
        from bottlefarm.assets import scenes
        from bottlefarm.pipeline import camera, kinematics, perception
        m = scenes.full_task_spec().compile()
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
        mujoco.mj_forward(m, d)
        with camera.HeadCamera(m) as cam:
            out = perception.obtain_positions(m, d, cam, kinematics.load())
        assert abs(out.cap_xyz - d.body("cap").xpos).max() < 0.01
        bad = [k for k in ("jax", "flax", "brax") if k in sys.modules]
        assert not bad, bad
        print("ok")
    """)
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONPATH": ROOT}
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr[-2000:]


def test_any_detector_box_works_and_a_settled_bottle_is_located(rig):
    """A detector that only offers `detect` (as YOLO does) and gives a looser box."""
    model, data, camera, kin = rig
    _set_scene(model, data, (0.7, 0.15))
    data.ctrl[:] = data.qpos[[model.joint(j).qposadr[0] for j in robot.actuated_joints()]]
    for _ in range(100):  # let the bottle settle onto the table
        mujoco.mj_step(model, data)

    class LooseBox:
        def detect(self, rgb, depth_m, intrinsics, T_base_cam):
            return P.DepthDetector().detect(rgb, depth_m, intrinsics, T_base_cam).grown(12, depth_m.shape)

    out = P.obtain_positions(model, data, camera, kin, detector=LooseBox())
    assert np.linalg.norm(out.bottle_body_xyz - _in_base(model, data, data.body(C.BOTTLE).xpos)) < 2e-3
    assert np.linalg.norm(out.cap_xyz - _in_base(model, data, data.body(C.CAP).xpos)) < 2e-3
