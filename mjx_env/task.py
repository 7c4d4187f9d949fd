"""The unscrew task's definition, shared by the MJX env, the CPU twin and the CPU pipeline.

Array-library agnostic: every function takes `xp` (numpy by default, `jax.numpy` from the
MJX side), so one definition serves both and this module never imports JAX.

- Eq. 3 observation: `[R_left | p_left ; R_right | p_right]`, 24 floats, row-major per
  gripper (`obs.reshape(2, 3, 4)`), in the robot base frame.
- theta of a gripper: its rotation about the base Z axis since reset, accumulated from
  step-to-step yaw increments of its rotation matrix (so it does not wrap at +-pi).
- Eq. 5 reward: r = -|dtheta_goal - dtheta|, dtheta = theta_left - theta_right, goal pi.
- Eq. 2 control vector: c_theta = theta_t + Dtheta for both grippers, and for the right
  gripper c_z = z_t + K_f * (F_z - K_b); other coordinates are held at their reset values.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from bottlefarm.assets import constants as C
from bottlefarm.common import kinds

ENV_NAMES = ("unscrew", "unscrew_thread")
"""The task's envs, one per scene (`mjx_env.make`, `mjx_env.make_gym`, sweep configs' `env`)."""
OBS_SIZE = 24
ACTION_SIZE = 2
# Observation bounds of the Gymnasium spaces: rotation entries lie in [-1, 1] and grasp
# positions within 2 m of the base.
OBS_LOW, OBS_HIGH = -2.0, 2.0
GOAL_RELATIVE_ANGLE_RAD = math.pi
MAX_LATENCY_STEPS = 2
"""Largest actuation latency the env models (control steps): its action queue holds this many
past actions besides the current one."""
SERVO_KP_SCALE_MAX = 10.0
"""Largest factor on the arm servos' kp a config may draw."""
PITCH_MAX_M_PER_RAD = 0.01
"""Largest thread pitch a config may draw (63 mm per turn): above any bottle thread, and far
below a pitch typed in mm per turn instead of m per rad."""


def observation(R_left, p_left, R_right, p_right, xp=np):
    """Eq. 3: `[24]` = left `[R | p]` (3x4 row-major) then right; inputs `[..., 3, 3]`, `[..., 3]`."""
    left = xp.concatenate([R_left, p_left[..., :, None]], axis=-1)
    right = xp.concatenate([R_right, p_right[..., :, None]], axis=-1)
    return xp.concatenate([left.reshape(left.shape[:-2] + (12,)), right.reshape(right.shape[:-2] + (12,))], axis=-1)


def split_observation(obs, xp=np):
    """Inverse of `observation`: returns (R_left, p_left, R_right, p_right)."""
    blocks = obs.reshape(obs.shape[:-1] + (2, 3, 4))
    return blocks[..., 0, :, :3], blocks[..., 0, :, 3], blocks[..., 1, :, :3], blocks[..., 1, :, 3]


def yaw_increment(R_prev, R_new, xp=np):
    """Rotation about the base Z axis from `R_prev` to `R_new` (rad, in (-pi, pi])."""
    M = R_new @ xp.swapaxes(R_prev, -1, -2)
    return xp.arctan2(M[..., 1, 0], M[..., 0, 0])


def rot_z(angle, xp=np):
    """`[..., 3, 3]` rotation about Z."""
    c, s = xp.cos(angle), xp.sin(angle)
    z, o = xp.zeros_like(angle), xp.ones_like(angle)
    return xp.stack([xp.stack([c, -s, z], -1), xp.stack([s, c, z], -1), xp.stack([z, z, o], -1)], -2)


def relative_angle(theta_left, theta_right):
    """dtheta = theta_left - theta_right (Eq. 5)."""
    return theta_left - theta_right


def reward(rel_angle_rad, goal_rad=GOAL_RELATIVE_ANGLE_RAD, xp=np):
    """Eq. 5: r = -|dtheta_goal - dtheta|."""
    return -xp.abs(goal_rad - rel_angle_rad)


def success(rel_angle_rad, tol_rad, goal_rad=GOAL_RELATIVE_ANGLE_RAD, xp=np):
    return xp.abs(goal_rad - rel_angle_rad) < tol_rad


def desired_pose(R0, p0, theta_rad, delta_rad, z_target_m=None, xp=np):
    """Eq. 2 target of one gripper: R* = Rz(theta + Dtheta) R0, p* = (x0, y0, z*).

    `z_target_m` (the force-controlled height) replaces z0 when given.
    """
    R = rot_z(theta_rad + delta_rad, xp=xp) @ R0
    if z_target_m is None:
        return R, p0
    return R, xp.concatenate([p0[..., :2], xp.asarray(z_target_m)[..., None]], axis=-1)


def force_z_target(z_now_m, force_z_n, k_f_m_per_n, k_b_n):
    """Eq. 2's linear term: c_z = z_t + K_f * (F_z - K_b)."""
    return z_now_m + k_f_m_per_n * (force_z_n - k_b_n)


def orientation_error(R_target, R, xp=np):
    """Rotation vector (world frame) taking R to R_target, via the skew part (small angles)."""
    E = R_target @ xp.swapaxes(R, -1, -2)
    v = 0.5 * xp.stack([E[..., 2, 1] - E[..., 1, 2], E[..., 0, 2] - E[..., 2, 0], E[..., 1, 0] - E[..., 0, 1]], -1)
    # sin(angle) * axis -> angle * axis, stable near zero.
    s = xp.linalg.norm(v, axis=-1, keepdims=True)
    c = 0.5 * (E[..., 0, 0] + E[..., 1, 1] + E[..., 2, 2] - 1.0)[..., None]
    angle = xp.arctan2(s, c)
    return v * xp.where(s > 1e-9, angle / xp.maximum(s, 1e-9), 1.0)


def ramp(start, target, k, n):
    """The servo target of substep `k` (0-based) of `n` ramping from `start` to `target`: (k + 1) / n
    of the way, so the last substep holds `target` (`TaskConfig.ctrl_ramp`; the full task's unscrew
    stage ramps the same way). numpy and jax arrays alike."""
    return start + (k + 1) / n * (target - start)


def dls_step(J, err, damping, xp=np):
    """Damped least squares: dq = J^T (J J^T + lambda^2 I)^-1 err; J `[6, n]`, err `[6]`.

    With numpy, `np.linalg.solve`. Otherwise (jax) J J^T + lambda^2 I, which is symmetric
    positive definite for lambda > 0, is solved by `_cholesky` unrolled into elementwise ops: a
    vmapped batch of small `jnp.linalg.solve`s is a batched LU call (cuBLAS/cuSOLVER on a GPU,
    LAPACK on a CPU) that costs far more than its 6 x 6 arithmetic."""
    JJt = J @ J.T + (damping**2) * xp.eye(J.shape[0], dtype=J.dtype)
    if xp is np:
        return J.T @ np.linalg.solve(JJt, err)
    L, _ = _cholesky(JJt, xp)
    n = len(L)
    y = []
    for i in range(n):  # L y = err
        y.append((err[..., i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i])
    x = [None] * n
    for i in reversed(range(n)):  # L^T x = y
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return J.T @ xp.stack(x, -1)


def _cholesky(A, xp):
    """The Cholesky factor of a small symmetric `A` [..., n, n] as nested lists of its entries
    (`L[i][j]`, j <= i, each [...]), unrolled over n, and whether `A` is positive definite [...]
    (every pivot > 0; where one is not, it is replaced by 1 so that the rest stays finite)."""
    n = A.shape[-1]
    L = [[None] * n for _ in range(n)]
    pd = True
    for i in range(n):
        for j in range(i + 1):
            s = A[..., i, j] - sum(L[i][k] * L[j][k] for k in range(j))
            if i == j:
                pd = pd & (s > 0)
                L[i][i] = xp.sqrt(xp.where(s > 0, s, 1.0))
            else:
                L[i][j] = s / L[j][j]
    return L, pd


def singular(J, threshold, xp=np):
    """Whether J [..., m, n] (m <= n) has a singular value below `threshold`. With numpy, by its
    smallest singular value (SVD); otherwise (jax) by whether J J^T - threshold^2 I fails to be
    positive definite (an unrolled `_cholesky`: a vmapped batch of small SVDs is an iterative
    batched solver call on a GPU, a LAPACK call on a CPU)."""
    if xp is np:
        return np.linalg.svd(J, compute_uv=False)[..., -1] < threshold
    A = J @ xp.swapaxes(J, -1, -2) - (threshold**2) * xp.eye(J.shape[-2], dtype=J.dtype)
    return ~_cholesky(A, xp)[1]


# TaskConfig.integrator -> MuJoCo's mjtIntegrator value (mjINT_EULER, mjINT_IMPLICITFAST; this
# module does not import mujoco).
_INTEGRATORS = {"euler": 0, "implicitfast": 3}

_POSITIVE = (lambda v: v > 0, "> 0")
_NON_NEGATIVE = (lambda v: v >= 0, ">= 0")
_AT_LEAST_ONE = (lambda v: v >= 1, ">= 1")
# TaskConfig's scalar fields and where each must lie (checked in __post_init__).
_SCALAR_BOUNDS = {
    "max_delta_rad": _POSITIVE,
    "n_substeps": _AT_LEAST_ONE,
    "timestep_s": _POSITIVE,
    "solver_iterations": _AT_LEAST_ONE,
    "solver_ls_iterations": _AT_LEAST_ONE,
    "mjx_solver_iterations": _AT_LEAST_ONE,
    "mjx_ls_iterations": _AT_LEAST_ONE,
    "mjx_solver_tolerance": (lambda v: 0 <= v < 1, "in [0, 1)"),
    "max_episode_steps": _AT_LEAST_ONE,
    "success_tol_rad": _POSITIVE,
    "ik_iters": _AT_LEAST_ONE,
    "ik_damping": _POSITIVE,
    "singular_threshold": _NON_NEGATIVE,
    "init_jitter_rad": _NON_NEGATIVE,
    "obs_noise": _NON_NEGATIVE,
    "ft_noise_n": _NON_NEGATIVE,
    "action_noise_std": _NON_NEGATIVE,
    "release_angle_rad": (lambda v: 0 < v <= 2 * math.pi, "in (0, 2 pi]"),
}

# The kind of each TaskConfig annotation: (test, what a user should write).
_FIELD_KINDS = {
    "float": (lambda v: kinds.is_number(v) and math.isfinite(v), "a finite number"),
    "int": (kinds.is_whole, "a whole number"),
    "bool": (lambda v: isinstance(v, (bool, np.bool_)), "true or false"),
    "str": (lambda v: isinstance(v, str), "a string"),
    "tuple[float, float]": (lambda v: kinds.is_pair(v) and all(map(math.isfinite, v)),
                            "a [low, high] pair of finite numbers"),
    # whole steps are checked with the range (a 1.0 from YAML is a whole step)
    "tuple[int, int]": (kinds.is_pair, "a [low, high] pair of whole numbers"),
}


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """Shared task parameters (the env's overrides are these fields)."""

    max_delta_rad: float = 0.1
    """Largest angle increment per control step and gripper (action 1.0 maps to this)."""
    n_substeps: int = 25
    """Physics steps per control step (dynamic mode)."""
    timestep_s: float = 0.004
    """Physics timestep."""
    integrator: str = "euler"
    """MuJoCo integrator of the task's physics, 'euler' or 'implicitfast'. Euler (joint damping
    implicit, the servos' velocity gain explicit) holds the thread within 0.02 % of Eq. 1 at
    4 ms, and MJX and CPU MuJoCo agree to about 1e-6 with it; at 1/120 s the arms ring under it
    (joints switch between their effort limits every substep, and the grippers end an opening
    19 mm low; at 1/80 s too, with ramped targets). implicitfast applies the servos' velocity
    gain implicitly: with `ctrl_ramp` at 1/80 s the arms track within 0.004 rad and 0.19 mm of
    4 ms and the thread holds within 0.13 %, so the studies (configs/paper*.yaml) run it
    (tests/test_study_physics.py)."""
    ctrl_ramp: bool = False
    """Ramp the arms' servo targets from the previous command to the new one over the control
    step's substeps (substep k of n gets (k + 1) / n of the change), as a joint trajectory
    controller interpolates and as the full task's unscrew stage moves them
    (`pipeline.unscrew.UnscrewConfig.ramp_fraction` 1), instead of stepping them at its start.
    A stepped target can drive a servo to its joint's effort limit in the first substep, where
    MJX and CPU MuJoCo treat the clamped force differently under implicitfast (their joint
    velocities part by half in that substep, from the same state); ramped targets keep the
    servos off their limits, and then the two agree to about 1e-4 rad/s per substep at 1/100 s
    (tests/test_study_physics.py)."""
    solver_iterations: int = 100
    """Constraint solver iterations (MuJoCo's `opt.iterations`; MJX runs faster with fewer)."""
    solver_ls_iterations: int = 50
    """Solver line-search iterations (`opt.ls_iterations`)."""
    mjx_solver_iterations: int = 3
    """Newton solver iterations in the MJX env (the CPU twin keeps `solver_iterations`): few, as a
    vmapped batch pays for every world's iterations. At the 4 ms default step they hold the thread
    within 1 % of Eq. 1 over 1.5-4.5 mm/turn and 0.05-2 N*m in any batch (tests/test_thread.py;
    at the studies' ramped 1/80 s with implicitfast, 0.13 %: tests/test_study_physics.py), and the twin's relative
    angle within 1e-2 rad over 50 control steps (tests/test_twin.py)."""
    mjx_ls_iterations: int = 8
    """Line-search iterations in the MJX env (see `mjx_solver_iterations`). Each costs its full
    time in a vmapped batch: MJX's line search is a scan whose `cond` becomes a select. The
    cap's and the grip's stiff friction rows bend the solver's cost along a Newton direction by
    about d / (1 - d) = 99 where a row enters its stick zone, so a step taken from outside that
    narrow zone overshoots it and the search must bracket back to it. With 2 iterations MJX's
    cap angle and slip part from the twin's by up to 2.6 rad over grip/friction ratios 0.5-1.5
    (near the grip's bound, 1.2-1.5, MJX's grip slips and its cap overshoots where the twin's
    holds); with 8 they stay within 0.1 rad of the twin over ratios 0.5-3 at 0.3 and 0.6 N*m
    of cap friction (tests/test_grip_twin.py)."""
    mjx_solver_tolerance: float = 1e-6
    """Solver tolerance in the MJX env (MuJoCo's `opt.tolerance`). A vmapped batch iterates
    until every world is below it; at MuJoCo's 1e-8, which float32 rarely reaches, it always
    spends all `mjx_solver_iterations`."""
    lean_scene: bool = True
    """Task scene with the idle joints (torso, head, fingers) welded at the Fig. 9 pose and no
    robot joint friction or limits (`assets.scenes.unscrew_spec(lean=True)`): 16 instead of 23
    dofs, same kinematics, about half the physics cost. False keeps the full robot."""
    fuse_static: bool = True
    """In the lean scene, merge jointless bodies into their parents (MuJoCo `fusestatic`:
    49 -> 20 bodies, same dynamics and sensor readings; `assets.scenes.unscrew_spec`)."""
    max_episode_steps: int = 100
    """Truncation limit in control steps."""
    success_tol_rad: float = 0.05
    """Episode succeeds when |pi - dtheta| is below this."""
    mode: str = "dynamic"
    """'dynamic' steps the physics; 'kinematic' applies the IK result and reads FK (unscrew only)."""
    ik_iters: int = 2
    """Damped-least-squares iterations per control step."""
    ik_damping: float = 0.02
    """DLS damping lambda."""
    singular_threshold: float = 0.02
    """Refuse IK targets where the arm Jacobian's smallest singular value is below this."""
    k_f_m_per_n: float = -2e-4
    """Eq. 2 force gain K_f (m/N). F_z is the wrist's support force (+z up), so a cap pushing
    the gripper up lowers F_z below K_b and a negative K_f raises the gripper. -2e-4 m/N, the
    full task's gain (`pipeline.unscrew`): in the CPU twin at 4 ms with the opening action the
    right gripper follows the cap's rise within 0.5 mm and F_z stays within 1 N of K_b until
    the left wrist reaches its joint limit; at -5e-4 F_z - K_b alternates in sign and grows to
    +-5 N within 10 steps."""
    force_control: bool = True
    """Eq. 2 Z force control of the right gripper (unscrew_thread only)."""
    release_angle_rad: float = math.pi
    """The thread lets the cap go past this hinge angle (ISBT stabilized angle)."""
    pitch_range_m_per_rad: tuple[float, float] = (0.0027 / (2 * math.pi), 0.0027 / (2 * math.pi))
    """Thread pitch drawn per episode (Eq. 1's p); PCO 1881 is 2.7 mm/turn."""
    friction_range_nm: tuple[float, float] = (0.3, 0.3)
    """Cap hinge friction torque drawn per episode (N*m). For scale: 28 mm closures are applied
    at 12-21 in-lb (1.4-2.4 N*m) by hand and their immediate removal torque is about 40-80 % of
    that, 0.6-1.9 N*m (TricorBraun, "Torque Guidelines",
    https://www.tricorbraun.com/who-we-are/tricorbraun-university/torque-guidelines/; Burch
    Bottle's torque guide, https://www.burchbottle.com/torque-guide, gives 40-60 %). The default
    0.3 N*m is the paper's "not excessively tightened" cap, below those removal torques."""
    grip_torque_range_nm: tuple[float, float] = (C.NOMINAL_GRIP_TORQUE_NM, C.NOMINAL_GRIP_TORQUE_NM)
    """Torque the right gripper's hold on the cap transmits before the cap slips in it, drawn
    per episode (N*m; the grip hinge's frictionloss, `assets.scenes`). The default holds at any
    tested cap friction."""
    servo_kp_scale_range: tuple[float, float] = (1.0, 1.0)
    """Factor on the arm servos' kp drawn per episode (kv by its square root, so the damping
    ratio stays); 1 keeps the model's gains."""
    latency_steps_range: tuple[int, int] = (0, 0)
    """Actuation latency drawn per episode, whole control steps in [low, high] (at most
    `MAX_LATENCY_STEPS`): the arms get the action chosen that many steps earlier (zeros, i.e.
    hold, before the episode's first)."""
    action_noise_std: float = 0.0
    """Gaussian noise std on the (clipped) action the arms get, in action units (off by default)."""
    init_jitter_rad: float = 0.0
    """Uniform jitter on arm joints at reset (off by default)."""
    obs_noise: float = 0.0
    """Gaussian noise std on the observation (off by default)."""
    ft_noise_n: float = 0.0
    """Gaussian noise std on the wrist force reading (off by default)."""

    def __post_init__(self):
        self._check_types()
        for key in RANGE_FIELDS:  # (low, high) tuples of floats; whole latency steps as ints
            lo, hi = getattr(self, key)
            cast = int if key == "latency_steps_range" and float(lo).is_integer() and float(hi).is_integer() else float
            object.__setattr__(self, key, (cast(lo), cast(hi)))
        for key, (holds, where) in _SCALAR_BOUNDS.items():
            if not holds(getattr(self, key)):
                raise ValueError(f"task config {key}={getattr(self, key)!r}: must be {where}")
        if self.mode not in ("dynamic", "kinematic"):
            raise ValueError(f"task config mode={self.mode!r}; expected 'dynamic' or 'kinematic'")
        if self.integrator not in _INTEGRATORS:
            raise ValueError(f"task config integrator={self.integrator!r}; expected one of {', '.join(_INTEGRATORS)}")
        for key in ("pitch_range_m_per_rad", "friction_range_nm", "grip_torque_range_nm"):
            lo, hi = getattr(self, key)
            zero_ok = key == "friction_range_nm"  # a zero pitch or grip bound holds nothing
            if not ((0 <= lo) if zero_ok else (0 < lo)) or lo > hi:
                raise ValueError(f"task config {key}={(lo, hi)!r}: need 0 {'<=' if zero_ok else '<'} low <= high")
        if self.k_f_m_per_n >= 0:  # a positive gain pushes the gripper into the cap: the loop runs away
            raise ValueError(f"task config k_f_m_per_n={self.k_f_m_per_n!r}: need a negative gain (m/N); "
                             f"set force_control: false to turn the Eq. 2 force loop off")
        if self.pitch_range_m_per_rad[1] > PITCH_MAX_M_PER_RAD:
            raise ValueError(f"task config pitch_range_m_per_rad={self.pitch_range_m_per_rad!r}: the pitch is "
                             f"in m per rad, at most {PITCH_MAX_M_PER_RAD}; 2.7 mm per turn is "
                             f"0.0027 / (2 pi) = {0.0027 / (2 * math.pi):.4g}")
        lo, hi = self.servo_kp_scale_range
        if not 0 < lo <= hi <= SERVO_KP_SCALE_MAX:
            raise ValueError(f"task config servo_kp_scale_range={(lo, hi)!r}: need "
                             f"0 < low <= high <= {SERVO_KP_SCALE_MAX}")
        lo, hi = self.latency_steps_range
        if not (float(lo).is_integer() and float(hi).is_integer() and 0 <= lo <= hi <= MAX_LATENCY_STEPS):
            raise ValueError(f"task config latency_steps_range={(lo, hi)!r}: need whole control "
                             f"steps 0 <= low <= high <= {MAX_LATENCY_STEPS}")

    def _check_types(self) -> None:
        """Each field of its annotated kind, so that a wrong type is refused here by name, not
        later inside a step as a Python TypeError."""
        for field in dataclasses.fields(self):
            ok, want = _FIELD_KINDS[field.type]
            value = getattr(self, field.name)
            if not ok(value):
                raise ValueError(f"task config {field.name}: {kinds.mismatch(want, value)}")

    @property
    def control_dt_s(self) -> float:
        return self.n_substeps * self.timestep_s

    def task_model(self, scene: str):
        """A copy of `scene`'s task model as this config builds it (lean, fused), options set."""
        from bottlefarm.assets import scenes

        model = scenes.load(scene, lean=self.lean_scene,
                            fuse_static=self.lean_scene and self.fuse_static).__copy__()
        self.apply_to_model(model)
        return model

    def apply_to_model(self, model) -> None:
        """Write the physics options into a (copied) `mujoco.MjModel`."""
        model.opt.timestep = self.timestep_s
        model.opt.integrator = _INTEGRATORS[self.integrator]
        model.opt.iterations = self.solver_iterations
        model.opt.ls_iterations = self.solver_ls_iterations


def check_scene(scene: str, cfg: TaskConfig) -> TaskConfig:
    """`cfg` if it can run on `scene`, else a ValueError saying why."""
    if scene not in ENV_NAMES:
        raise ValueError(f"scene must be one of {ENV_NAMES}, got {scene!r}")
    if cfg.mode == "kinematic" and scene != "unscrew":
        raise ValueError("kinematic mode has no dynamics, so no thread: use scene 'unscrew'")
    return cfg


def make_task_config(**overrides) -> TaskConfig:
    """TaskConfig with overrides; unknown keys fail naming the allowed ones."""
    allowed = {f.name for f in dataclasses.fields(TaskConfig)}
    unknown = set(overrides) - allowed
    if unknown:
        raise ValueError(f"unknown task option(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    return TaskConfig(**overrides)


RANGE_FIELDS = ("pitch_range_m_per_rad", "friction_range_nm", "grip_torque_range_nm", "servo_kp_scale_range",
                "latency_steps_range")
"""The TaskConfig fields that are per-episode (low, high) DR ranges."""
DR_FIELDS = (*RANGE_FIELDS, "action_noise_std", "obs_noise")
"""The TaskConfig fields a run may set for itself through `UnscrewEnv.dr_params` (the ranges and
the two noise stds): they reach the env's reset as data."""
