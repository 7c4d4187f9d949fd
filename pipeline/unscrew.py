"""Stage 4 of the CPU full task: the Fig. 8 unscrew loop (Eq. 2) on `full_task`, then lift-off.

Each control step (`TaskConfig.control_dt_s`: 25 physics steps of 4 ms, as in training):

1. state: Pinocchio FK of both grasp frames from the robot's joint values in `data.qpos`, as
   the Eq. 3 observation `[R_l | p_l ; R_r | p_r]` (the layout the policy was trained on);
   theta of each gripper accumulated from step-to-step yaw increments (`task.yaw_increment`);
2. Delta theta from the policy: `policy.predict(obs, deterministic=True)` (an SB3 model or any
   object with that method), clipped to [-1, 1] and scaled by `max_delta_rad` (Eq. 4);
3. the right gripper's height from the force term: c_z = z_t + K_f (F_z - K_b), F_z the right
   wrist F/T sensor's world-z support force, K_b measured with the gripper under gravity only
   (`pipeline.grasp.calibrate_k_b`), K_f = `TaskConfig.k_f_m_per_n`; F_z low-passed (first
   order, `UnscrewConfig.force_lowpass_tau_s`), which with K_f makes the discrete loop deadbeat;
4. new poses `task.desired_pose`: R* = Rz(theta + Delta theta) R0, positions held at the start
   pose but the right z; Pinocchio IK (`pipeline.ik.solve`, seeded at the current joints, no
   random restarts) gives joint targets for the position actuators, ramped over the step. A
   target reached only near a singularity is refused (the arm keeps its last target), as in
   the training env;
5. physics; past the ISBT angle (cap hinge >= pi) the thread equality is switched off, as in
   `mjx_env.cpu`, and the loop ends.

Then the right gripper rises `lift_m` (3 cm: after half a turn the right arm meets its joint
limits at about 3.5 cm) and the cap must come off with it, clear of the neck.

Realism (optional, `realism=`): an object with the `Realism` hooks stands between the controller
and the simulated robot, as the real robot's imperfections would: the joint readings (FK, the
observation, theta and the IK seed all see them), the observation the policy reads, the action
that reaches the arms (e.g. delayed), the wrist force reading and the joint targets sent to the
servos. `evaluation.realism.RealWorld` implements them (Fig. 11's "real" stand-in); without it
the loop is exactly the plain one.

Failures are results, not exceptions (`UnscrewResult.failure_kind`): no IK solution, targets
refused near a singularity too long, the cap or the bottle slipping in its gripper (simulator
ground truth, for reporting only: the controller never reads it, as the paper's robot had no
slip sensing), the policy not opening the cap within `time_limit_s`, the cap not coming off.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Protocol

import mujoco
import numpy as np
import pinocchio as pin

from bottlefarm.assets import constants as C
from bottlefarm.assets import ids as I
from bottlefarm.assets import robot
from bottlefarm.mjx_env import task as T
from bottlefarm.mjx_env.cpu import wrist_force_world
from bottlefarm.pipeline import grasp, ik, kinematics

FAILURES = {
    "no_ik": "no IK solution",
    "singular": "near-singular targets refused",
    "cap_slip": "the cap slipped in the right gripper",
    "bottle_slip": "the bottle slipped in the left gripper",
    "timeout": "policy did not converge",
    "lift": "the cap did not come off",
}


class Policy(Protocol):
    def predict(self, observation: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, Any]: ...


class Realism(Protocol):
    """Hooks of a stand-in for the real robot's imperfections (see the module doc)."""

    def start(self, ctl: UnscrewController) -> None:
        """Called once, before the controller reads its first state (look up indices here)."""

    def measured_q(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio configuration `[nq]` as the robot's encoders report the true `q`."""

    def observe(self, obs: np.ndarray) -> np.ndarray:
        """The Eq. 3 observation `[24]` the policy reads."""

    def act(self, action: np.ndarray) -> np.ndarray:
        """The clipped action `[2]` that reaches the arms this step (e.g. an older one)."""

    def force(self, force_z_n: float) -> float:
        """The right wrist's world-z force as the F/T sensor reports it."""

    def command(self, side: str, q_arm: np.ndarray) -> np.ndarray:
        """Servo targets `[7]` for the IK solution `q_arm` (in the encoders' coordinates)."""


@dataclasses.dataclass(frozen=True)
class UnscrewConfig:
    """The unscrew stage's options (the control law's own numbers are in `task`)."""

    task: T.TaskConfig = T.TaskConfig(release_angle_rad=math.pi - 0.05)
    """Shared task definition: max_delta_rad, n_substeps, timestep_s, release_angle_rad,
    singular_threshold, and K_f. The thread lets go within the training success tolerance
    (0.05 rad) of pi: a trained policy holds the grippers at dtheta ~ pi and the cap lags them
    by about a degree. K_f is -2e-4 m/N (TaskConfig's default, also training's), chosen with
    `force_lowpass_tau_s` from the contact grasps' stiffness: the right arm's servo, cap,
    thread, bottle and left arm make a closed chain of about k = 5 kN/m from the commanded
    height to the wrist force within one control step, and z_t is the measured height, which
    that stiff chain holds still. So one control step maps the low-passed force error f to a
    new error k K_f f, and with the low-pass (factor a = exp(-dt / tau)) the loop's pole is
    a + (1 - a) k K_f: about 0 (deadbeat) at -2e-4 m/N and tau = 0.15 s (a = 0.51). Without the
    low-pass the pole is k K_f itself, negative: F_z alternates about K_b (at -1e-4, pole -0.5,
    it rang between about -2 and 14 N with a trained policy) and grows for |K_f| > 2 / k."""
    force_lowpass_tau_s: float = 0.15
    """Time constant (s) of the first-order low-pass on the F/T reading F_z that Eq. 2 reads;
    0: none (the raw reading). See `task` for how it and K_f set the loop's pole."""
    ramp_fraction: float = 1.0
    """The joint targets move linearly from the last targets to the IK solution over this
    fraction of the control step, then hold (a joint trajectory, as a robot's controller runs).
    0 steps them at the step's start, as the training env does; that jerk makes the pads creep."""
    head_tilt_rad: float | None = 0.0
    """Head tilt target during the stage (None: leave it): looking down (-0.6, the Fig. 9
    pose), the head is in the right elbow's way at the end of the turn and in the lift."""
    time_limit_s: float = 20.0
    """Sim time allowed for the cap to leave the thread."""
    max_refused_steps: int = 10
    """Consecutive control steps with a refused (near-singular) target before failing."""
    slip_limit_rad: float = math.radians(10.0)
    """Largest rotation of the cap (bottle) relative to its gripper before it counts as slipped."""
    slip_limit_m: float = 0.005
    """Largest displacement of the cap (bottle) in its grasp frame before it counts as slipped."""
    lift_m: float = 0.03
    """Right gripper rise after the release (the cap's slide joint allows up to 5 cm)."""
    lift_time_s: float = 1.0
    """Duration of the rise."""
    lift_hold_s: float = 0.3
    """Hold after the rise before checking the cap."""
    ik_config: ik.IKConfig = ik.IKConfig(pos_tol_m=2e-4, rot_tol_rad=1e-3, restarts=0, max_iters=50)
    """IK per control step: seeded at the current joints, no random restarts (a restart could
    jump the arm); `min_singular_value` is taken from `task.singular_threshold`."""

    def __post_init__(self):
        for key in ("time_limit_s", "slip_limit_rad", "slip_limit_m", "lift_time_s"):
            if getattr(self, key) <= 0:
                raise ValueError(f"unscrew config {key}={getattr(self, key)!r} must be > 0")
        if not self.force_lowpass_tau_s >= 0:
            raise ValueError(f"unscrew config force_lowpass_tau_s={self.force_lowpass_tau_s!r}: "
                             "must be >= 0 s (0: no low-pass)")
        if not 0 <= self.ramp_fraction <= 1:
            raise ValueError(f"unscrew config ramp_fraction={self.ramp_fraction!r} must be in [0, 1]")
        if self.max_refused_steps < 1:
            raise ValueError(f"unscrew config max_refused_steps={self.max_refused_steps!r} must be >= 1")
        if not 0 <= self.lift_m <= 0.05:
            raise ValueError(f"unscrew config lift_m={self.lift_m!r}: expected 0..0.05 m (the cap's slide range)")


@dataclasses.dataclass
class UnscrewResult:
    """Per control step arrays `[n]` and the stage's summary. Row 0 is the start state (no
    action); then one row per unscrew step, then the lift's rows (`lifting`)."""

    time_s: np.ndarray  # sim time since the stage began, at the end of each step
    relative_angle_rad: np.ndarray  # theta_left - theta_right (FK)
    action: np.ndarray  # [n, 2] policy output, clipped to [-1, 1] (zeros while lifting)
    delta_rad: np.ndarray  # [n, 2] Delta theta (left, right) commanded (with `realism`: of the action that arrived)
    force_z_n: np.ndarray  # right wrist world F_z read this step (Eq. 2 reads it low-passed)
    right_z_m: np.ndarray  # right grasp frame z (FK) after the step
    bottle_z_m: np.ndarray  # bottle centre z (simulator) after the step
    cap_angle_rad: np.ndarray  # cap hinge angle on the thread (= relative turn of cap on bottle)
    cap_z_m: np.ndarray  # cap slide along the bottle axis (thread rise, then lift)
    cap_slip_rad: np.ndarray  # rotation of the cap relative to the right gripper since the start
    bottle_slip_rad: np.ndarray  # rotation of the bottle relative to the left gripper since the start
    tracking_err_m: np.ndarray  # [n, 2] |p - p*| of each grasp frame (FK) after the step
    refused: np.ndarray  # [n, 2] bool: near-singular target refused (left, right)
    lifting: np.ndarray  # bool: step of the lift phase
    success: bool
    failure_kind: str | None  # a key of FAILURES
    failure: str | None  # readable reason, starting with FAILURES[failure_kind]
    unscrew_time_s: float | None  # sim time until the thread released the cap
    sim_time_s: float  # total sim time of the stage (unscrew and lift)
    wall_time_s: float
    k_b_n: float
    k_f_m_per_n: float
    cap_rise_m: float | None  # cap rise on the bottle during the lift
    cap_clear_of_neck: bool

    @property
    def steps(self) -> int:
        return int(self.time_s.shape[0])

    def summary(self) -> dict[str, Any]:
        """Scalars, JSON-ready (for Table 1 and reports)."""
        return {
            "success": self.success, "failure_kind": self.failure_kind, "failure": self.failure,
            "unscrew_time_s": self.unscrew_time_s, "sim_time_s": self.sim_time_s,
            "wall_time_s": self.wall_time_s, "steps": self.steps, "k_b_n": self.k_b_n,
            "k_f_m_per_n": self.k_f_m_per_n, "cap_rise_m": self.cap_rise_m,
            "cap_clear_of_neck": self.cap_clear_of_neck,
            "final_cap_angle_rad": float(self.cap_angle_rad[-1]) if self.steps else None,
            "max_cap_slip_rad": float(self.cap_slip_rad.max()) if self.steps else None,
            "max_bottle_slip_rad": float(self.bottle_slip_rad.max()) if self.steps else None,
            "max_tracking_err_m": self.tracking_err_m.max(axis=0).tolist() if self.steps else None,
        }


class _Failure(Exception):
    def __init__(self, kind: str, detail: str):
        super().__init__(f"{FAILURES[kind]}: {detail}")
        self.kind = kind


class UnscrewController:
    """The Fig. 8 loop over one `full_task` MuJoCo world (see the module doc).

    Starts from the current state (`pipeline.grasp.set_up_unscrew`'s, or the cap-grasp
    stage's): its grasp frame poses are R0, p0 of Eq. 2 and theta starts at 0.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, policy: Policy,
                 cfg: UnscrewConfig = UnscrewConfig(), *, k_b_n: float, realism: Realism | None = None):
        self.model, self.data, self.policy, self.cfg = model, data, policy, cfg
        self.realism = realism
        self.k_b_n = float(k_b_n)
        self.ids = I.scene_ids(model)
        if self.ids.thread_eq is None:
            raise ValueError("the unscrew stage needs a scene with the cap's thread (full_task)")
        if abs(model.opt.timestep - cfg.task.timestep_s) > 1e-12:
            raise ValueError(f"model timestep {model.opt.timestep} s != task timestep_s {cfg.task.timestep_s} s")
        self.kin = kinematics.load()
        self._fid = {s: self.kin.model.getFrameId(C.GRASP_FRAME[s]) for s in C.SIDES}
        self._pin_data = self.kin.model.createData()
        self._ik_cfg = dataclasses.replace(cfg.ik_config, min_singular_value=cfg.task.singular_threshold)
        self._bottle = model.body(C.BOTTLE).id
        self._cap = model.body(C.CAP).id
        self._actuated = robot.actuated_joints()
        if realism is not None:
            realism.start(self)
        self.t0 = float(data.time)
        q = self.q()
        self.R0, self.p0 = self.fk(q)
        self.R, self.p = dict(self.R0), dict(self.p0)
        self.target_p = dict(self.p0)  # last commanded grasp frame positions
        self.theta = {s: 0.0 for s in C.SIDES}
        self._cap_rel0 = grasp.frame_in(data, self.ids.right.grasp_body, self._cap)
        self._bottle_rel0 = grasp.frame_in(data, self.ids.left.grasp_body, self._bottle)
        self.refused_run = 0
        self.force_filtered_n: float | None = None  # Eq. 2's low-passed F_z (None before the first reading)
        if cfg.head_tilt_rad is not None:
            data.ctrl[model.actuator(f"{C.HEAD_JOINTS[1]}_pos").id] = cfg.head_tilt_rad

    # --- state ----------------------------------------------------------------------------
    def q(self) -> np.ndarray:
        """Joint values as the controller sees them (through `realism.measured_q` if any)."""
        q = grasp.pin_q(self.model, self.data, self.kin)
        return q if self.realism is None else self.realism.measured_q(q)

    def fk(self, q: np.ndarray) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Grasp frame rotations and positions (Pinocchio) at `q`."""
        pin.framesForwardKinematics(self.kin.model, self._pin_data, q)
        R = {s: self._pin_data.oMf[self._fid[s]].rotation.copy() for s in C.SIDES}
        p = {s: self._pin_data.oMf[self._fid[s]].translation.copy() for s in C.SIDES}
        return R, p

    def observation(self) -> np.ndarray:
        """Eq. 3, `[24]` float32."""
        return T.observation(self.R["left"], self.p["left"], self.R["right"], self.p["right"]).astype(np.float32)

    @property
    def relative_angle_rad(self) -> float:
        return T.relative_angle(self.theta["left"], self.theta["right"])

    def force_z_n(self) -> float:
        return float(wrist_force_world(self.data, self.ids.right)[2])

    def filter_force(self, force_z_n: float) -> float:
        """One step of the first-order low-pass (`cfg.force_lowpass_tau_s`) on the F_z reading;
        the first reading passes through."""
        tau = self.cfg.force_lowpass_tau_s
        if self.force_filtered_n is None or tau <= 0:
            self.force_filtered_n = float(force_z_n)
        else:
            a = math.exp(-self.cfg.task.control_dt_s / tau)
            self.force_filtered_n = a * self.force_filtered_n + (1.0 - a) * float(force_z_n)
        return self.force_filtered_n

    def slips(self) -> tuple[float, float, float, float]:
        """(cap rotation rad, cap displacement m, bottle rotation, bottle displacement) relative
        to their grippers since the start (simulator ground truth)."""
        pc, Rc = grasp.frame_in(self.data, self.ids.right.grasp_body, self._cap)
        pb, Rb = grasp.frame_in(self.data, self.ids.left.grasp_body, self._bottle)
        return (grasp.rotation_angle(self._cap_rel0[1], Rc), float(np.linalg.norm(pc - self._cap_rel0[0])),
                grasp.rotation_angle(self._bottle_rel0[1], Rb), float(np.linalg.norm(pb - self._bottle_rel0[0])))

    # --- one control step -----------------------------------------------------------------
    def _command(self, side: str, R_t: np.ndarray | None, p_t: np.ndarray, q: np.ndarray,
                 approach: np.ndarray | None = None) -> bool:
        """IK to the target (a rotation, or only an approach axis) and set the arm's position
        targets; False when the target is refused as near-singular."""
        try:
            sol = ik.solve(side, p_t, R_t, approach=approach, q_seed=q, config=self._ik_cfg)
        except ik.IKSingularError:
            return False
        except ik.IKError as e:
            raise _Failure("no_ik", str(e)) from None
        q_arm = sol.q_arm if self.realism is None else self.realism.command(side, sol.q_arm)
        self.data.ctrl[self.ids.arm(side).ctrl] = q_arm
        self.target_p[side] = np.asarray(p_t, float).copy()
        return True

    def _physics(self, ctrl_from: np.ndarray | None = None) -> None:
        n = self.cfg.task.n_substeps
        n_ramp = int(round(self.cfg.ramp_fraction * n))
        target = self.data.ctrl.copy()
        for k in range(n):
            if ctrl_from is not None and k < n_ramp:
                self.data.ctrl[:] = T.ramp(ctrl_from, target, k, n_ramp)
            mujoco.mj_step(self.model, self.data)
        if self.data.eq_active[self.ids.thread_eq] and self.cap_angle_rad() >= self.cfg.task.release_angle_rad:
            self.data.eq_active[self.ids.thread_eq] = 0  # the cap has left the thread
        q = self.q()
        R, p = self.fk(q)
        for s in C.SIDES:
            self.theta[s] += float(T.yaw_increment(self.R[s], R[s]))
        self.R, self.p = R, p

    def cap_angle_rad(self) -> float:
        return float(self.data.qpos[self.ids.cap_hinge_qpos])

    def cap_z_m(self) -> float:
        return float(self.data.qpos[self.ids.cap_slide_qpos])

    @property
    def released(self) -> bool:
        return not bool(self.data.eq_active[self.ids.thread_eq])

    def step(self) -> dict[str, Any]:
        """One Fig. 8 step: observation -> policy -> Eq. 2 -> IK -> physics -> FK."""
        tc = self.cfg.task
        rz = self.realism
        obs = self.observation() if rz is None else rz.observe(self.observation())
        action, _ = self.policy.predict(obs, deterministic=True)
        action = np.clip(np.asarray(action, np.float64).reshape(2), -1.0, 1.0)
        applied = action if rz is None else np.asarray(rz.act(action), np.float64).reshape(2)
        delta = applied * tc.max_delta_rad
        f_z = self.force_z_n() if rz is None else float(rz.force(self.force_z_n()))
        f_eq2 = self.filter_force(f_z)
        q = self.q()
        refused = np.zeros(2, bool)
        ctrl_from = self.data.ctrl.copy()
        for k, side in enumerate(C.SIDES):
            z_t = None
            if side == "right" and tc.force_control:
                z_t = T.force_z_target(self.p["right"][2], f_eq2, tc.k_f_m_per_n, self.k_b_n)
            R_t, p_t = T.desired_pose(self.R0[side], self.p0[side], self.theta[side], delta[k], z_t)
            refused[k] = not self._command(side, R_t, p_t, q)
        self.refused_run = self.refused_run + 1 if refused.any() else 0
        self._physics(ctrl_from)
        return {"obs": obs, "action": action, "delta": delta, "force_z": f_z, "refused": refused}

    def lift_step(self, p_right: np.ndarray) -> bool:
        """Command the right grasp frame to `p_right`, pointing down (its roll about the vertical
        is free: the released cap turns freely, and the arm is near its limits after the
        unscrew); the left holds its targets. Then physics. False when refused."""
        ctrl_from = self.data.ctrl.copy()
        ok = self._command("right", None, p_right, self.q(), approach=self.R0["right"][:, ik.APPROACH_AXIS])
        self._physics(ctrl_from)
        return ok


def _record(rec: dict[str, list], ctl: UnscrewController, info: dict, lifting: bool) -> None:
    cap_rot, _, bottle_rot, _ = ctl.slips()
    rec["time_s"].append(float(ctl.data.time) - ctl.t0)
    rec["relative_angle_rad"].append(ctl.relative_angle_rad)
    rec["action"].append(info["action"])
    rec["delta_rad"].append(info["delta"])
    rec["force_z_n"].append(info["force_z"])
    rec["right_z_m"].append(float(ctl.p["right"][2]))
    rec["bottle_z_m"].append(float(ctl.data.xpos[ctl._bottle][2]))
    rec["cap_angle_rad"].append(ctl.cap_angle_rad())
    rec["cap_z_m"].append(ctl.cap_z_m())
    rec["cap_slip_rad"].append(cap_rot)
    rec["bottle_slip_rad"].append(bottle_rot)
    rec["tracking_err_m"].append([float(np.linalg.norm(ctl.p[s] - ctl.target_p[s])) for s in C.SIDES])
    rec["refused"].append(info["refused"])
    rec["lifting"].append(lifting)


def _log_step(log, ctl: UnscrewController, info: dict, step: int) -> None:
    t = float(ctl.data.time)
    d = ctl.data
    for side in C.SIDES:
        a = ctl.ids.arm(side)
        f = d.site_xmat[a.ft_site].reshape(3, 3) @ d.sensordata[a.force_adr : a.force_adr + 3]
        tq = d.site_xmat[a.ft_site].reshape(3, 3) @ d.sensordata[a.torque_adr : a.torque_adr + 3]
        log.ft(t, side, f, tq, step=step)
    log.action(t, float(info["delta"][0]), float(info["delta"][1]), step=step)
    log.relative_angle(t, ctl.relative_angle_rad, step=step)
    log.gripper_z(t, float(ctl.p["right"][2]), step=step)
    log.joints(t, {j: float(d.qpos[ctl.model.joint(j).qposadr[0]]) for j in ctl._actuated}, step=step)


def run_unscrew(model: mujoco.MjModel, data: mujoco.MjData, policy: Policy, cfg: UnscrewConfig | None = None,
                log=None, *, k_b_n: float, realism: Realism | None = None) -> UnscrewResult:
    """Run the unscrew stage from the current state until the cap is off (or a failure).

    `k_b_n`: Eq. 2's bias, measured before the right fingers closed on the cap
    (`pipeline.grasp.set_up_unscrew(...).k_b_n`). `log`: optional logger with the
    `pipeline.rrlog.RunLogger` methods `ft`, `action`, `relative_angle`, `gripper_z`, `joints`.
    `realism`: optional `Realism` hooks (see the module doc); None runs the plain loop.
    """
    cfg = cfg or UnscrewConfig()
    wall0 = time.perf_counter()
    ctl = UnscrewController(model, data, policy, cfg, k_b_n=k_b_n, realism=realism)
    rec: dict[str, list] = {k: [] for k in (
        "time_s", "relative_angle_rad", "action", "delta_rad", "force_z_n", "right_z_m", "bottle_z_m",
        "cap_angle_rad", "cap_z_m", "cap_slip_rad", "bottle_slip_rad", "tracking_err_m", "refused", "lifting")}
    kind = failure = None
    unscrew_time = cap_rise = None
    clear = False
    _record(rec, ctl, {"action": np.zeros(2), "delta": np.zeros(2), "force_z": ctl.force_z_n(),
                       "refused": np.zeros(2, bool)}, False)  # row 0: the start state
    step = 0
    try:
        while not ctl.released:
            if float(data.time) - ctl.t0 >= cfg.time_limit_s:
                raise _Failure("timeout", (
                    f"the cap turned {ctl.cap_angle_rad():.3f} rad of the {cfg.task.release_angle_rad:.3f} rad "
                    f"it needs in {cfg.time_limit_s} s of sim time (relative angle {ctl.relative_angle_rad:.3f} rad)"))
            info = ctl.step()
            _record(rec, ctl, info, False)
            if log is not None:
                _log_step(log, ctl, info, step)
            step += 1
            _check_slip(ctl, cfg)
            if ctl.refused_run >= cfg.max_refused_steps:
                raise _Failure("singular", (
                    f"{ctl.refused_run} steps in a row the IK target of an arm was near a singularity "
                    f"(smallest singular value < {cfg.task.singular_threshold}); relative angle "
                    f"{ctl.relative_angle_rad:.3f} rad"))
        unscrew_time = float(data.time) - ctl.t0

        # Lift-off: the right gripper rises, holding its orientation; the left holds the bottle.
        p_start = ctl.p["right"].copy()
        cap_z0 = ctl.cap_z_m()
        n = max(1, int(round(cfg.lift_time_s / cfg.task.control_dt_s)))
        n_hold = int(round(cfg.lift_hold_s / cfg.task.control_dt_s))
        for k in range(n + n_hold):
            s = min(1.0, (k + 1) / n)
            f_z = ctl.force_z_n()
            ok = ctl.lift_step(p_start + [0.0, 0.0, cfg.lift_m * s * s * (3 - 2 * s)])
            info = {"action": np.zeros(2), "delta": np.zeros(2), "force_z": f_z, "refused": np.array([False, not ok])}
            _record(rec, ctl, info, True)
            if log is not None:
                _log_step(log, ctl, info, step)
            step += 1
            _check_slip(ctl, cfg)
        cap_rise = ctl.cap_z_m() - cap_z0
        p_cap, _ = grasp.frame_in(data, ctl._bottle, ctl._cap)
        neck_top = C.BOTTLE_BODY_HEIGHT_M / 2 + C.NECK_HEIGHT_M
        clear = bool(p_cap[2] - C.CAP_HEIGHT_M / 2 > neck_top)
        if cap_rise < 0.5 * cfg.lift_m or not clear:
            raise _Failure("lift", (
                f"the right gripper rose {cfg.lift_m * 1e3:.0f} mm but the cap only {cap_rise * 1e3:.1f} mm; "
                f"its lower rim is {(p_cap[2] - C.CAP_HEIGHT_M / 2 - neck_top) * 1e3:.1f} mm above the neck's top"))
    except _Failure as e:
        kind, failure = e.kind, str(e)
    arrays = {k: np.asarray(v, bool if k in ("refused", "lifting") else float) for k, v in rec.items()}
    for k in ("action", "delta_rad", "tracking_err_m"):
        arrays[k] = arrays[k].reshape(-1, 2)
    arrays["refused"] = arrays["refused"].reshape(-1, 2)
    return UnscrewResult(
        **arrays, success=kind is None, failure_kind=kind, failure=failure, unscrew_time_s=unscrew_time,
        sim_time_s=float(data.time) - ctl.t0, wall_time_s=time.perf_counter() - wall0, k_b_n=ctl.k_b_n,
        k_f_m_per_n=cfg.task.k_f_m_per_n, cap_rise_m=cap_rise, cap_clear_of_neck=clear,
    )


def _check_slip(ctl: UnscrewController, cfg: UnscrewConfig) -> None:
    cap_rot, cap_dp, bottle_rot, bottle_dp = ctl.slips()
    for kind, rot, dp in (("cap_slip", cap_rot, cap_dp), ("bottle_slip", bottle_rot, bottle_dp)):
        if rot > cfg.slip_limit_rad or dp > cfg.slip_limit_m:
            raise _Failure(kind, (
                f"{np.degrees(rot):.1f} deg and {dp * 1e3:.1f} mm relative to its gripper (limits "
                f"{np.degrees(cfg.slip_limit_rad):.1f} deg, {cfg.slip_limit_m * 1e3:.1f} mm) at cap angle "
                f"{ctl.cap_angle_rad():.3f} rad"))
