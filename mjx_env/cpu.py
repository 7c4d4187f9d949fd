"""CPU MuJoCo implementation of the unscrew task (NumPy, no JAX).

The same model, observation, reward and Fig. 8 control law as the MJX env (`mjx_env.unscrew`),
written against `mujoco.MjData`. The Gymnasium twin (`mjx_env.gym_env`) and the CPU pipeline's
unscrew stage build on `UnscrewSim`.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from bottlefarm.assets import constants as C
from bottlefarm.assets import ids as I
from bottlefarm.mjx_env import task as T


@dataclasses.dataclass
class Gripper:
    """Per-gripper episode bookkeeping."""

    R0: np.ndarray  # [3, 3] rotation at reset
    p0: np.ndarray  # [3] position at reset
    R: np.ndarray  # [3, 3] current rotation
    p: np.ndarray  # [3]
    theta_rad: float = 0.0  # accumulated rotation about base Z since reset


def grasp_pose(data: mujoco.MjData, arm: I.ArmIds) -> tuple[np.ndarray, np.ndarray]:
    return data.site_xmat[arm.grasp_site].reshape(3, 3).copy(), data.site_xpos[arm.grasp_site].copy()


def wrist_force_world(data: mujoco.MjData, arm: I.ArmIds) -> np.ndarray:
    """Wrist F/T force in the base frame, `[3]` N (support force: +z holds the hand up)."""
    f = data.sensordata[arm.force_adr : arm.force_adr + 3]
    return data.site_xmat[arm.ft_site].reshape(3, 3) @ f


def hold_force_z(model: mujoco.MjModel, data: mujoco.MjData, settle_s: float, average_s: float) -> float:
    """Eq. 2's K_b measurement: step `data` with its current commands for `settle_s`, then average
    the right wrist's base-frame F_z (N) over the next `average_s` (durations rounded to whole
    physics steps). The caller sets up what the gripper holds: K_b is the reading with the
    end effector exposed only to gravity."""
    arm = I.scene_ids(model).right
    for _ in range(int(round(settle_s / model.opt.timestep))):
        mujoco.mj_step(model, data)
    readings = []
    for _ in range(max(1, int(round(average_s / model.opt.timestep)))):
        mujoco.mj_step(model, data)
        readings.append(wrist_force_world(data, arm)[2])
    return float(np.mean(readings))


def calibrate_k_b(model: mujoco.MjModel, settle_s: float = 0.8, average_s: float = 0.4) -> float:
    """K_b of a task scene (`hold_force_z`): the pre-unscrew pose held, the cap grip released
    (weld off) so the right gripper carries only itself."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("pre_unscrew").id)
    data.ctrl[:] = data.qpos[I.scene_ids(model).actuated_qpos]
    try:
        data.eq_active[model.equality(C.CAP_GRASP_WELD).id] = 0
    except KeyError:
        pass
    return hold_force_z(model, data, settle_s, average_s)


class UnscrewSim:
    """One world of the unscrew task on CPU MuJoCo."""

    def __init__(self, scene: str = "unscrew", cfg: T.TaskConfig | None = None):
        self.cfg = T.check_scene(scene, cfg or T.TaskConfig())
        self.scene = scene
        self.model = self.cfg.task_model(scene)
        self.data = mujoco.MjData(self.model)
        self._ik_data = mujoco.MjData(self.model)
        self.ids = I.scene_ids(self.model)
        self.has_thread = self.ids.thread_eq is not None
        self.k_b_n = calibrate_k_b(self.model) if self.has_thread else 0.0
        self._key = self.model.key("pre_unscrew").id
        self.pitch_m_per_rad = C.NOMINAL_PITCH_M_PER_RAD
        self.friction_nm = C.NOMINAL_CAP_FRICTION_NM
        self.grip_torque_nm = C.NOMINAL_GRIP_TORQUE_NM
        self.servo_kp_scale = 1.0
        self.latency_steps = 0
        self.action_noise_std = self.cfg.action_noise_std
        self.obs_noise_std = self.cfg.obs_noise
        self.action_queue = np.zeros((1 + T.MAX_LATENCY_STEPS, T.ACTION_SIZE))
        self._arm_ctrl = np.concatenate([self.ids.left.ctrl, self.ids.right.ctrl])
        self._gain0 = self.model.actuator_gainprm.copy()
        self._bias0 = self.model.actuator_biasprm.copy()
        self.grippers: dict[str, Gripper] = {}
        self.steps = 0
        self.last_singular = np.zeros(2, bool)
        self._force_z = self.k_b_n
        self.rng = np.random.default_rng(0)  # action, F/T and observation noise (the gym env reseeds it)

    # --- world parameters (domain randomization writes these) ---------------------------
    def set_world_params(self, pitch_m_per_rad: float, friction_nm: float,
                         grip_torque_nm: float = C.NOMINAL_GRIP_TORQUE_NM, servo_kp_scale: float = 1.0,
                         latency_steps: int = 0, action_noise_std: float | None = None,
                         obs_noise_std: float | None = None) -> None:
        """One episode's world: thread pitch (m/rad), cap friction and grip torque bound (N*m),
        and the arm servos' kp factor (kv by its square root, so the damping ratio stays), as
        the MJX env's `world_model` writes them; and its actuation, as the MJX env's `_actuate`:
        latency (whole control steps, 0 to `T.MAX_LATENCY_STEPS`) and the Gaussian stds of the
        action noise (action units) and of the observation noise (None: the config's
        `action_noise_std` and `obs_noise`)."""
        if not (float(latency_steps).is_integer() and 0 <= latency_steps <= T.MAX_LATENCY_STEPS):
            raise ValueError(f"latency_steps={latency_steps!r}: need whole control steps in "
                             f"[0, {T.MAX_LATENCY_STEPS}] (the action queue holds that many past actions)")
        self.latency_steps = int(latency_steps)
        self.action_noise_std = float(self.cfg.action_noise_std if action_noise_std is None else action_noise_std)
        self.obs_noise_std = float(self.cfg.obs_noise if obs_noise_std is None else obs_noise_std)
        for key in ("action_noise_std", "obs_noise_std"):
            if getattr(self, key) < 0:
                raise ValueError(f"{key}={getattr(self, key)!r}: a noise std must be >= 0")
        self.pitch_m_per_rad = float(pitch_m_per_rad)
        self.friction_nm = float(friction_nm)
        self.grip_torque_nm = float(grip_torque_nm)
        self.servo_kp_scale = float(servo_kp_scale)
        if self.has_thread:
            self.model.eq_data[self.ids.thread_eq, 1] = 1.0 / self.pitch_m_per_rad
            self.model.dof_frictionloss[self.ids.cap_hinge_dof] = self.friction_nm
            self.model.dof_frictionloss[self.ids.grip_hinge_dof] = self.grip_torque_nm
        a = self._arm_ctrl
        self.model.actuator_gainprm[a, 0] = self._gain0[a, 0] * self.servo_kp_scale
        self.model.actuator_biasprm[a, 1] = self._bias0[a, 1] * self.servo_kp_scale
        self.model.actuator_biasprm[a, 2] = self._bias0[a, 2] * np.sqrt(self.servo_kp_scale)

    def reset(self, arm_qpos_offset: np.ndarray | None = None) -> np.ndarray:
        """Reset to the Fig. 9 pose; `arm_qpos_offset` `[14]` (left then right) jitters it."""
        mujoco.mj_resetDataKeyframe(self.model, self.data, self._key)
        if arm_qpos_offset is not None:
            for k, side in enumerate(C.SIDES):
                a = self.ids.arm(side)
                q = self.data.qpos[a.qpos] + arm_qpos_offset[7 * k : 7 * k + 7]
                self.data.qpos[a.qpos] = np.clip(q, a.q_low, a.q_high)
        self.data.ctrl[:] = self.data.qpos[self.ids.actuated_qpos]
        if self.has_thread:
            self.data.eq_active[self.ids.thread_eq] = 1
        mujoco.mj_forward(self.model, self.data)
        self.grippers = {}
        for side in C.SIDES:
            R, p = grasp_pose(self.data, self.ids.arm(side))
            self.grippers[side] = Gripper(R0=R.copy(), p0=p.copy(), R=R, p=p)
        self.steps = 0
        self.action_queue = np.zeros((1 + T.MAX_LATENCY_STEPS, T.ACTION_SIZE))  # hold before the first
        self._force_z = self.k_b_n  # at rest the wrist reads K_b (as the MJX env assumes)
        return self.observation()

    def observation(self) -> np.ndarray:
        g = self.grippers
        obs = T.observation(g["left"].R, g["left"].p, g["right"].R, g["right"].p)
        if self.obs_noise_std > 0:
            obs = obs + self.obs_noise_std * self.rng.normal(size=obs.shape)
        return obs.astype(np.float32)

    @property
    def relative_angle_rad(self) -> float:
        return T.relative_angle(self.grippers["left"].theta_rad, self.grippers["right"].theta_rad)

    def force_z_n(self) -> float:
        return float(wrist_force_world(self.data, self.ids.right)[2])

    # --- Fig. 8 control step ------------------------------------------------------------
    def _ik(self, side: str, R_target: np.ndarray, p_target: np.ndarray) -> tuple[np.ndarray, bool]:
        a = self.ids.arm(side)
        d = self._ik_data
        d.qpos[:] = self.data.qpos
        q = d.qpos[a.qpos].copy()
        jacp = np.zeros((3, self.model.nv))
        jacr = np.zeros((3, self.model.nv))
        for _ in range(self.cfg.ik_iters):
            d.qpos[a.qpos] = q
            mujoco.mj_kinematics(self.model, d)
            mujoco.mj_comPos(self.model, d)
            R, p = grasp_pose(d, a)
            err = np.concatenate([p_target - p, T.orientation_error(R_target, R)])
            mujoco.mj_jacSite(self.model, d, jacp, jacr, a.grasp_site)
            J = np.concatenate([jacp, jacr])[:, a.dof]
            q = np.clip(q + T.dls_step(J, err, self.cfg.ik_damping), a.q_low, a.q_high)
        singular = T.singular(J, self.cfg.singular_threshold)
        return q, bool(singular)

    def actuate(self, action: np.ndarray) -> np.ndarray:
        """The action `[2]` that reaches Eq. 2 this step, as the MJX env's `_actuate`: `action`
        clipped to [-1, 1], plus Gaussian noise of `action_noise_std`, pushed onto
        `action_queue` (`[1 + MAX_LATENCY_STEPS, 2]`, newest first, zeros before the episode's
        first) and read `latency_steps` back (exactly the clipped action when both are off)."""
        action = np.clip(np.asarray(action, np.float64).reshape(T.ACTION_SIZE), -1.0, 1.0)
        if self.action_noise_std > 0:
            action = action + self.action_noise_std * self.rng.normal(size=T.ACTION_SIZE)
        self.action_queue = np.concatenate([action[None], self.action_queue[:-1]])
        return self.action_queue[self.latency_steps]

    def step(self, action: np.ndarray) -> dict:
        """One control step (actuation -> Eq. 2 -> IK -> physics -> FK). Returns a dict of step results."""
        delta = self.actuate(action) * self.cfg.max_delta_rad
        thread_force = self.has_thread and self.cfg.force_control
        ctrl_prev = self.data.ctrl.copy()
        f_z = self._force_z + (self.cfg.ft_noise_n * self.rng.normal() if self.cfg.ft_noise_n > 0 else 0.0)
        for k, side in enumerate(C.SIDES):
            g = self.grippers[side]
            z_t = None
            if side == "right" and thread_force:
                z_t = T.force_z_target(g.p[2], f_z, self.cfg.k_f_m_per_n, self.k_b_n)
            R_t, p_t = T.desired_pose(g.R0, g.p0, g.theta_rad, delta[k], z_t)
            q, singular = self._ik(side, R_t, p_t)
            self.last_singular[k] = singular
            a = self.ids.arm(side)
            if not singular:
                if self.cfg.mode == "kinematic":
                    self.data.qpos[a.qpos] = q
                self.data.ctrl[a.ctrl] = q
        if self.cfg.mode == "kinematic":
            mujoco.mj_kinematics(self.model, self.data)
        else:
            n, ctrl_cmd = self.cfg.n_substeps, self.data.ctrl.copy()
            for k in range(n):
                if self.cfg.ctrl_ramp:  # TaskConfig.ctrl_ramp
                    self.data.ctrl[:] = T.ramp(ctrl_prev, ctrl_cmd, k, n)
                mujoco.mj_step(self.model, self.data)
            if self.has_thread and self.data.qpos[self.ids.cap_hinge_qpos] >= self.cfg.release_angle_rad:
                self.data.eq_active[self.ids.thread_eq] = 0
            if self.has_thread:
                self._force_z = self.force_z_n()
        for side in C.SIDES:
            g = self.grippers[side]
            R, p = grasp_pose(self.data, self.ids.arm(side))
            g.theta_rad += float(T.yaw_increment(g.R, R))
            g.R, g.p = R, p
        self.steps += 1
        rel = self.relative_angle_rad
        return {
            "obs": self.observation(),
            "reward": float(T.reward(rel)),
            "success": bool(T.success(rel, self.cfg.success_tol_rad)),
            "truncated": self.steps >= self.cfg.max_episode_steps,
            "relative_angle": rel,
            "force_z": f_z,
        }

    def thread_state(self) -> dict:
        """Cap slide (m) and hinge (rad, the cap's turn on the bottle), whether the thread still
        holds the cap, and the grip's slip (rad): the grippers' relative angle less the cap's turn."""
        if not self.has_thread:
            return {}
        cap = float(self.data.qpos[self.ids.cap_hinge_qpos])
        return {
            "cap_z_m": float(self.data.qpos[self.ids.cap_slide_qpos]),
            "cap_angle_rad": cap,
            "slip_rad": self.relative_angle_rad - cap,
            "thread_engaged": bool(self.data.eq_active[self.ids.thread_eq]),
        }
