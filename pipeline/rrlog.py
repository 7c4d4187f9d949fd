"""Rerun logging of one CPU full-task run (Fig. 2): one `.rrd` file per pipeline run.

Every call takes the simulation time `t` in seconds and logs on the `sim` timeline (a duration);
an optional `step` (the control step of the unscrew loop, say) also sets a `step` sequence.

Entity layout (world = the robot's base frame `base_footprint`; the base is fixed):

    /                         ViewCoordinates RIGHT_HAND_Z_UP (static)
    pipeline/stages           TextLog: "<stage>: start" at t_start, "<stage>: end (d s)" at t_end
    pipeline/stage_index      Scalars: the stage's index (order of `stage` calls), at start and end
    camera                    Transform3D: the optical frame's pose in the base frame (T_base_cam)
    camera/rgb                Pinhole + Image (or a JPEG EncodedImage with `jpeg_quality`)
    camera/depth              Pinhole + DepthImage(meter=1.0), planar depth in metres
    camera/rgb/roi            Boxes2D: the bottle ROI
    camera/rgb/mask           SegmentationImage: the bottle body mask (class 1)
    camera/rgb/centroids      Points2D: body and cap centroids
    perception/body, /cap     Points3D: the 3D positions, in the base frame
    robot/tiago_dual/...      the URDF (meshes, static), through rerun's own URDF loader
    robot/tf_static           the URDF's joint origins (static; all joints at 0)
    robot/links/<link>        Transform3D over time, named frames (`child_frame=<link>`)
    paths/<name>              LineStrips3D, e.g. planned and executed end-effector paths
    ft/<side>/force, /torque  Scalars [3] (N, N*m)
    action/dtheta_left, _right  Scalars (rad per step)
    relative_angle            Scalars (rad)
    gripper_z                 Scalars (m)

The robot entities are `pipeline.rrrobot`'s; the `rerun` CLI calls (`rrd optimize` at close)
are `pipeline.rrcli`'s.

Image coordinates: rerun puts pixel centres at +0.5 (pixel (0, 0) covers [0, 1) x [0, 1)),
OpenCV and `pipeline.camera` at integers. This module shifts the principal point and the
centroids by +0.5 px; an ROI (x, y, w, h) of whole pixels needs no shift.

Environment:

- `spawn=True` starts the native viewer (`rerun` in the venv; it needs a display and a GPU or
  GL driver) and tees the stream to it and to the file; if the viewer never comes up, `close()`
  warns after 10 s and the file is still complete.
- `RERUN=off` disables rerun globally (rerun's own switch, read when a recording is created):
  no file is written and every call here is a cheap no-op. It does *not* only turn off analytics
  (see `pipeline.rrcli` for those).
"""

from __future__ import annotations

import pathlib
import uuid
import warnings
from collections.abc import Mapping
from typing import Protocol

import numpy as np
import rerun as rr

from bottlefarm.assets import constants as C
from bottlefarm.pipeline.rrcli import optimize_rrd
from bottlefarm.pipeline.rrrobot import SIM_TIMELINE, STEP_TIMELINE, RobotView, as_pose

APP_ID = "bottlefarm_full_task"
MASK_CLASS_BODY = 1


class Intrinsics(Protocol):
    """Pinhole intrinsics in OpenCV's pixel-centre convention (`pipeline.camera.CameraIntrinsics`)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float


class RunLogger:
    """Logs one pipeline run to `path` (`.rrd`), optionally also to a spawned viewer.

    Use as a context manager or call `close()`; the file is complete (footer written) only then.
    """

    def __init__(
        self,
        path: str | pathlib.Path,
        *,
        spawn: bool = False,
        robot_model: bool = True,
        collision_geometry: bool = False,
        jpeg_quality: int | None = None,
        transform_batch: int = 64,
        app_id: str = APP_ID,
        optimize: bool = True,
    ) -> None:
        """
        Args:
            path: the `.rrd` file to write (its directory is created).
            spawn: also start a rerun viewer and stream to it (needs a display).
            robot_model: log the TIAGo++ URDF (its visual meshes, embedded in the file) once.
            collision_geometry: keep the URDF's collision meshes too (nearly twice the file).
            jpeg_quality: compress RGB images to JPEG at this quality (None: raw, lossless).
            transform_batch: robot poses are sent every this many `robot`/`joints` calls (and
                at `close`); 1 sends each at once (a live viewer lags less, logging is slower).
            optimize: at `close`, rewrite the file with `rerun rrd optimize` (compacted chunks,
                same data; `pipeline.rrcli.optimize_rrd` says why rerun 0.41's viewer needs it).
        """
        self.rrd_path = pathlib.Path(path)
        self.jpeg_quality = jpeg_quality
        self.rec = rr.RecordingStream(app_id, recording_id=uuid.uuid4())
        self.enabled = rr.is_enabled(self.rec)
        self._stage_names: list[str] = []
        self._robot: RobotView | None = None
        self._closed = False
        self._spawned = spawn
        self._optimize = optimize
        if not self.enabled:
            return  # RERUN=off: no file, every call a no-op.
        self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
        if spawn:
            self.rec.spawn(connect=False)
            self.rec.set_sinks(rr.FileSink(str(self.rrd_path)), rr.GrpcSink())
        else:
            self.rec.save(self.rrd_path)
        self._log_static()
        if robot_model:
            self._robot = RobotView(self.rec, self.rrd_path.parent, collision_geometry, transform_batch)

    # --- setup -------------------------------------------------------------------------------

    def _log_static(self) -> None:
        rec = self.rec
        rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(
            "camera",
            rr.AnnotationContext(
                [(0, "background", (0, 0, 0, 0)), (MASK_CLASS_BODY, "bottle body", (255, 64, 64))]
            ),
            static=True,
        )
        for side in C.SIDES:
            rec.log(f"ft/{side}/force", rr.SeriesLines(names=[f"F{a} (N)" for a in "xyz"]), static=True)
            rec.log(f"ft/{side}/torque", rr.SeriesLines(names=[f"T{a} (N*m)" for a in "xyz"]), static=True)
            rec.log(f"action/dtheta_{side}", rr.SeriesLines(names=f"dtheta {side} (rad)"), static=True)
        rec.log("relative_angle", rr.SeriesLines(names="relative angle (rad)"), static=True)
        rec.log("gripper_z", rr.SeriesLines(names="gripper z (m)"), static=True)

    def _at(self, t: float, step: int | None) -> None:
        self.rec.reset_time()
        self.rec.set_time(SIM_TIMELINE, duration=float(t))
        if step is not None:
            self.rec.set_time(STEP_TIMELINE, sequence=int(step))

    # --- stages ------------------------------------------------------------------------------

    def stage(self, name: str, t_start: float, t_end: float) -> None:
        """Mark one pipeline stage (Table 1: obtain positions, pick bottle, grasp cap, unscrew)."""
        if not self.enabled:
            return
        if name not in self._stage_names:
            self._stage_names.append(name)
        index = self._stage_names.index(name)
        self._at(t_start, None)
        self.rec.log("pipeline/stages", rr.TextLog(f"{name}: start", level=rr.TextLogLevel.INFO))
        self.rec.log("pipeline/stage_index", rr.Scalars(float(index)))
        self._at(t_end, None)
        self.rec.log(
            "pipeline/stages", rr.TextLog(f"{name}: end ({t_end - t_start:.2f} s)", level=rr.TextLogLevel.INFO)
        )
        self.rec.log("pipeline/stage_index", rr.Scalars(float(index)))

    # --- camera and perception ---------------------------------------------------------------

    def images(
        self,
        t: float,
        rgb: np.ndarray,
        depth: np.ndarray,
        intrinsics: Intrinsics,
        T_base_cam: np.ndarray,
        *,
        step: int | None = None,
    ) -> None:
        """Log an RGB-D frame.

        Args:
            rgb: [H, W, 3] uint8.
            depth: [H, W] float32, planar depth in metres.
            intrinsics: OpenCV convention (pixel centres at integers), e.g. `CameraIntrinsics`.
            T_base_cam: [4, 4] pose of the optical frame (x right, y down, z forward) in the base.
        """
        if not self.enabled:
            return
        rgb = np.asarray(rgb)
        depth = np.asarray(depth, dtype=np.float32)
        H, W = intrinsics.height, intrinsics.width
        if rgb.shape != (H, W, 3) or rgb.dtype != np.uint8:
            raise ValueError(f"rgb: expected uint8 [{H}, {W}, 3] (intrinsics), got {rgb.dtype} {rgb.shape}")
        if depth.shape != (H, W):
            raise ValueError(f"depth: expected [{H}, {W}] metres (intrinsics), got {depth.shape}")
        self._at(t, step)
        T = as_pose(T_base_cam, "T_base_cam")
        self.rec.log("camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        pinhole = rr.Pinhole(
            focal_length=[intrinsics.fx, intrinsics.fy],
            principal_point=[intrinsics.cx + 0.5, intrinsics.cy + 0.5],
            width=W,
            height=H,
            camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=0.3,
        )
        image = rr.Image(rgb)
        if self.jpeg_quality is not None:
            image = image.compress(jpeg_quality=self.jpeg_quality)
        self.rec.log("camera/rgb", pinhole, image)
        self.rec.log("camera/depth", pinhole, rr.DepthImage(depth, meter=1.0))

    def perception(
        self,
        t: float,
        roi: tuple[int, int, int, int] | None = None,
        body_mask: np.ndarray | None = None,
        body_centroid_px: tuple[float, float] | None = None,
        cap_centroid_px: tuple[float, float] | None = None,
        body_xyz: np.ndarray | None = None,
        cap_xyz: np.ndarray | None = None,
        *,
        step: int | None = None,
    ) -> None:
        """Log the perception results (paper Fig. 5); any of them may be None.

        Args:
            roi: (x, y, w, h) in whole pixels (the ROI covers columns x..x+w-1).
            body_mask: [H, W] bool, the bottle body.
            body_centroid_px, cap_centroid_px: (u, v), pixel centres at integers.
            body_xyz, cap_xyz: [3] positions in the base frame, metres.
        """
        if not self.enabled:
            return
        self._at(t, step)
        if roi is not None:
            x, y, w, h = roi
            self.rec.log("camera/rgb/roi", rr.Boxes2D(mins=[x, y], sizes=[w, h], labels="bottle ROI"))
        if body_mask is not None:
            mask = np.asarray(body_mask).astype(np.uint8) * MASK_CLASS_BODY
            self.rec.log("camera/rgb/mask", rr.SegmentationImage(mask, opacity=0.5))
        centroids = [(c, n) for c, n in ((body_centroid_px, "body"), (cap_centroid_px, "cap")) if c is not None]
        if centroids:
            self.rec.log(
                "camera/rgb/centroids",
                rr.Points2D(
                    [np.asarray(c, dtype=np.float64) + 0.5 for c, _ in centroids],
                    labels=[n for _, n in centroids],
                    colors=[(255, 64, 64) if n == "body" else (64, 160, 255) for _, n in centroids],
                    radii=rr.Radius.ui_points(5.0),
                ),
            )
        for name, xyz, color in (("body", body_xyz, (255, 64, 64)), ("cap", cap_xyz, (64, 160, 255))):
            if xyz is not None:
                point = np.asarray(xyz, dtype=np.float64).reshape(1, 3)
                self.rec.log(f"perception/{name}", rr.Points3D(point, colors=color, radii=0.01, labels=name))

    # --- robot -------------------------------------------------------------------------------

    def robot(self, t: float, link_transforms: Mapping[str, np.ndarray], *, step: int | None = None) -> None:
        """Log link poses in the base frame ({URDF link name: [4, 4]}, e.g. Pinocchio's `oMf`).

        A link whose URDF parent is in the dict is logged relative to it (the URDF's own
        parent/child relation, as rerun's loader sets it up); any other link relative to the
        base (a change of parent frame, which rerun allows). Links not in the dict follow their
        parents with their joints at 0. Pass every moving link (or use `robot_q`) for a full pose.
        """
        if not self.enabled:
            return
        self._need_urdf("robot").poses(t, step, link_transforms)

    def joints(self, t: float, joint_values: Mapping[str, float], *, step: int | None = None) -> None:
        """Log joint values ({URDF joint name: rad or m}): each child link relative to its parent.

        Same entities as `robot()` (one per child link). Values past a limit are shown as given.
        """
        if not self.enabled:
            return
        self._need_urdf("joints").joint_values(t, step, joint_values)

    def robot_q(self, t: float, q: np.ndarray, *, step: int | None = None) -> None:
        """Log a Pinocchio configuration q [nq] of `pipeline.kinematics` (torso, head, both arms)."""
        if not self.enabled:
            return
        from bottlefarm.pipeline import kinematics

        kin = kinematics.load()
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (kin.model.nq,):
            raise ValueError(f"robot_q(): expected q [{kin.model.nq}] (pipeline.kinematics), got {q.shape}")
        self.joints(t, {name: q[i] for name, i in kin.q_index.items()}, step=step)

    def _need_urdf(self, what: str) -> RobotView:
        if self._robot is None:
            raise RuntimeError(f"{what}(): this RunLogger was made with robot_model=False; there is no URDF to move")
        return self._robot

    # --- paths -------------------------------------------------------------------------------

    def path(self, name: str, t: float, points: np.ndarray, *, step: int | None = None) -> None:
        """Log a 3D path [N, 3] in the base frame (metres) as one line strip on `paths/<name>`."""
        if not self.enabled:
            return
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"path({name!r}): expected points [N, 3], got {points.shape}; see joint_path()")
        self._at(t, step)
        self.rec.log(f"paths/{name}", rr.LineStrips3D([points], radii=0.004, labels=name))

    def joint_path(self, name: str, t: float, q_path: np.ndarray, frame: str, *, step: int | None = None) -> None:
        """Log a joint-space path [N, nq] (Pinocchio q) as the path of `frame` (FK, base frame)."""
        if not self.enabled:
            return
        import pinocchio as pin

        from bottlefarm.pipeline import kinematics

        kin = kinematics.load()
        q_path = np.asarray(q_path, dtype=np.float64)
        if q_path.ndim != 2 or q_path.shape[1] != kin.model.nq:
            raise ValueError(f"joint_path({name!r}): expected q [N, {kin.model.nq}], got {q_path.shape}")
        data = kin.model.createData()
        fid = kin.model.getFrameId(frame)
        points = []
        for q in q_path:
            pin.framesForwardKinematics(kin.model, data, q)
            points.append(data.oMf[fid].translation.copy())
        self.path(name, t, np.array(points), step=step)

    # --- scalars -----------------------------------------------------------------------------

    def ft(self, t: float, side: str, force_n: np.ndarray, torque_nm: np.ndarray, *, step: int | None = None) -> None:
        """Wrist force-torque sensor of one arm: force [3] N, torque [3] N*m."""
        if not self.enabled:
            return
        if side not in C.SIDES:
            raise ValueError(f"ft(): side must be one of {C.SIDES}, got {side!r}")
        self._at(t, step)
        self.rec.log(f"ft/{side}/force", rr.Scalars(np.asarray(force_n, dtype=np.float64).reshape(3)))
        self.rec.log(f"ft/{side}/torque", rr.Scalars(np.asarray(torque_nm, dtype=np.float64).reshape(3)))

    def action(self, t: float, dtheta_left_rad: float, dtheta_right_rad: float, *, step: int | None = None) -> None:
        """The policy's action: wrist rotation increments of both arms, rad."""
        if not self.enabled:
            return
        self._at(t, step)
        self.rec.log("action/dtheta_left", rr.Scalars(float(dtheta_left_rad)))
        self.rec.log("action/dtheta_right", rr.Scalars(float(dtheta_right_rad)))

    def relative_angle(self, t: float, angle_rad: float, *, step: int | None = None) -> None:
        """Relative rotation of cap and bottle, rad."""
        if not self.enabled:
            return
        self._at(t, step)
        self.rec.log("relative_angle", rr.Scalars(float(angle_rad)))

    def gripper_z(self, t: float, z_m: float, *, step: int | None = None) -> None:
        """Height of the cap gripper, m."""
        if not self.enabled:
            return
        self._at(t, step)
        self.rec.log("gripper_z", rr.Scalars(float(z_m)))

    # --- end ---------------------------------------------------------------------------------

    def close(self) -> None:
        """Flush and finish the file (writes the footer). Idempotent."""
        if self._closed:
            return
        self._closed = True
        if not self.enabled:
            return
        if self._robot is not None:
            self._robot.flush()
        if self._spawned:
            # A viewer that never came up (no display) would make an unbounded flush hang.
            try:
                self.rec.flush(timeout_sec=10.0)
            except RuntimeError as err:
                warnings.warn(f"rerun viewer did not take the data ({err}); the .rrd is still written", stacklevel=2)
        else:
            self.rec.flush()
        self.rec.disconnect()
        if self._optimize:
            optimize_rrd(self.rrd_path)

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
