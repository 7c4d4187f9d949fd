"""The unscrew task as a pure, jittable MJX env following `brax.envs.Env`.

Each `step` is Fig. 8: Eq. 2 targets from the current FK poses, the policy's angle
increments and (with the thread) the right wrist's force; damped-least-squares IK on the arm
chains' FK and Jacobians (`chain`; joint limits, near-singular targets refused); `n_substeps`
physics steps (or, in kinematic mode, the IK result applied and the chains' FK read); then the
Eq. 3 observation and Eq. 5 reward. Everything that varies per world (pitch, cap friction,
grip torque bound, servo kp factor, latency and its action queue, noise stds and keys) travels
in the state, so thousands of worlds `vmap`; `reset(rng, dr)` takes the DR ranges as data too
(`randomize.DRRanges`, from `dr_params`), so vmapped runs may randomize over different ranges.

Actuation, in this order on the policy's action: clipped to [-1, 1], Gaussian noise of
`info["action_noise_std"]`, then delayed by `info["latency_steps"]` control steps through
`info["action_queue"]` ([1 + MAX_LATENCY_STEPS, 2], newest first); Eq. 2 turns the delayed
action into targets. The cap turns with the right gripper through a grip that slips past
`info["grip_torque"]` (`assets.scenes`); reward and observation stay on the grippers' angles,
and `info`/`metrics` carry the cap's own turn (`cap_angle_rad`) and the slip (`slip_rad`, the
grippers' relative angle less the cap's turn; zeros without the bottle).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from bottlefarm.assets import ids as I
from bottlefarm.mjx_env import chain, cpu, randomize
from bottlefarm.mjx_env import task as T


class UnscrewEnv(Env):
    """`unscrew` (no bottle, the paper's training sim) or `unscrew_thread` (bottle, cap, thread)."""

    def __init__(self, scene: str = "unscrew", cfg: T.TaskConfig | None = None):
        self.cfg = T.check_scene(scene, cfg or T.TaskConfig())
        self.scene = scene
        mj_model = self.cfg.task_model(scene)
        self.mj_model = mj_model
        self.ids = I.scene_ids(mj_model)
        self.has_thread = self.ids.thread_eq is not None
        self.k_b_n = cpu.calibrate_k_b(mj_model) if self.has_thread else 0.0
        mj_model.opt.iterations = self.cfg.mjx_solver_iterations
        mj_model.opt.ls_iterations = self.cfg.mjx_ls_iterations
        mj_model.opt.tolerance = self.cfg.mjx_solver_tolerance
        # This process's own device: MJX's default, `jax.devices()[0]`, is process 0's device
        # when several processes share a sweep (train.distributed).
        device = jax.local_devices()[0]
        self.mjx_model = mjx.put_model(mj_model, device=device)
        mj_data = mujoco.MjData(mj_model)
        mujoco.mj_resetDataKeyframe(mj_model, mj_data, mj_model.key("pre_unscrew").id)
        self._qpos0 = jnp.asarray(mj_data.qpos, jnp.float32)
        self._data0 = mjx.make_data(mj_model, device=device)
        # The reset pose's kinematics, once on the CPU (pitch and friction do not enter them):
        # without jitter a reset then traces no kinematics, which the init and every chunk's
        # auto-reset would otherwise compile (MJX's kinematics agree within 1e-6, checked).
        mj_data.ctrl[:] = mj_data.qpos[np.asarray(self.ids.actuated_qpos)]
        mujoco.mj_kinematics(mj_model, mj_data)
        self._reset_data = mjx.put_data(mj_model, mj_data, device=device)
        a_l, a_r = self.ids.left, self.ids.right
        self._arm_qpos = jnp.stack([jnp.asarray(a_l.qpos), jnp.asarray(a_r.qpos)])  # [2, 7]
        self._arm_dof = np.stack([a_l.dof, a_r.dof])
        self._arm_ctrl = jnp.stack([jnp.asarray(a_l.ctrl), jnp.asarray(a_r.ctrl)])
        self._q_low = jnp.asarray(np.stack([a_l.q_low, a_r.q_low]), jnp.float32)
        self._q_high = jnp.asarray(np.stack([a_l.q_high, a_r.q_high]), jnp.float32)
        self._grasp_site = (a_l.grasp_site, a_r.grasp_site)
        # The IK's forward kinematics and Jacobians: the two arm chains alone (`chain`), not
        # MJX's whole-tree kinematics (equal within 1e-6, tested).
        arm_jnt = np.asarray(mj_model.dof_jntid)[self._arm_dof]  # [2, 7]
        self._chains = chain.ArmChains.from_model(mj_model, arm_jnt, self._grasp_site)
        self._actuated_qpos = jnp.asarray(self.ids.actuated_qpos)
        self._arm_act = np.concatenate([a_l.ctrl, a_r.ctrl])  # [14] the arms' actuators
        # Servo kp scaling is compiled in only where the config randomizes it: a per-world
        # model's gains, even scaled by 1, change XLA's fusion of the actuator forces (by about
        # 1e-6 over a few steps), and with it off the env is bit for bit the one without it.
        self.servo_dr = tuple(self.cfg.servo_kp_scale_range) != (1.0, 1.0)

    # --- brax.envs.Env interface --------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs.shape[-1]

    @property
    def action_size(self) -> int:
        return T.ACTION_SIZE

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self.cfg.control_dt_s

    # --- checkpoints ---------------------------------------------------------------------
    STEP_INPUTS = ("time", "qpos", "qvel", "act", "history", "qacc_warmstart", "plugin_state", "ctrl",
                   "qfrc_applied", "xfrc_applied", "eq_active", "mocap_pos", "mocap_quat", "userdata")
    """`mjx.Data` fields that `step` reads from the state it is given: MuJoCo's integration
    state and inputs. Every other field is recomputed by the step's kinematics or forward pass."""

    def checkpoint_state(self, state: State) -> State:
        """`state` (on the host, any batch shape) with every `mjx.Data` field but `STEP_INPUTS`
        zeroed: what a checkpoint must keep to resume bit-identically (tested), about 1/20 of
        the Data. The farm applies it before writing `state.npz`."""
        d = state.pipeline_state
        zeroed = jax.tree_util.tree_map(  # zero-stride views: no memory for the zeros
            lambda x: np.broadcast_to(np.zeros((), np.asarray(x).dtype), np.shape(x)), d)
        return state.replace(pipeline_state=zeroed.replace(
            **{f: getattr(d, f) for f in self.STEP_INPUTS if hasattr(d, f)}))

    # --- per-world model ----------------------------------------------------------------
    def world_model(self, params: randomize.WorldParams) -> mjx.Model:
        """The MJX model with this world's pitch, cap friction and grip bound (with the thread)
        and arm servo kp factor (batched under vmap; None fields keep the model's values)."""
        m = self.mjx_model
        if params.servo_kp_scale is not None:
            a, kp = self._arm_act, params.servo_kp_scale
            gain = m.actuator_gainprm.at[a, 0].multiply(kp)
            bias = m.actuator_biasprm.at[a, 1].multiply(kp).at[a, 2].multiply(jnp.sqrt(kp))
            m = m.replace(actuator_gainprm=gain, actuator_biasprm=bias)
        if not self.has_thread:
            return m
        eq_data = m.eq_data.at[self.ids.thread_eq, 1].set(1.0 / params.pitch_m_per_rad)
        fric = m.dof_frictionloss.at[self.ids.cap_hinge_dof].set(params.friction_nm)
        if params.grip_torque_nm is not None:
            fric = fric.at[self.ids.grip_hinge_dof].set(params.grip_torque_nm)
        return m.replace(eq_data=eq_data, dof_frictionloss=fric)

    def state_world(self, info: dict) -> randomize.WorldParams:
        """The world draw a state carries (`info`, batched or not); the servo kp factor only
        where the config randomizes it (`servo_dr`)."""
        kp = info["servo_kp_scale"] if self.servo_dr else None
        return randomize.WorldParams(info["pitch"], info["friction"], info["grip_torque"], kp,
                                     info["latency_steps"], info["action_noise_std"], info["obs_noise_std"])

    def _poses(self, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """Grasp-frame rotations `[2, 3, 3]` and positions `[2, 3]` (left, right)."""
        s = jnp.array(self._grasp_site)
        return d.site_xmat[s], d.site_xpos[s]

    def _force_z(self, d: mjx.Data) -> jax.Array:
        a = self.ids.right
        f = d.sensordata[a.force_adr : a.force_adr + 3]
        return (d.site_xmat[a.ft_site] @ f)[2]

    def _obs(self, R, p, key, std):
        """Eq. 3 plus Gaussian noise of std `std` [] (exactly Eq. 3 at 0)."""
        obs = T.observation(R[0], p[0], R[1], p[1], xp=jnp)
        return obs + std * jax.random.normal(key, obs.shape)

    def dr_params(self, **ranges) -> randomize.DRRanges:
        """The `dr` argument of `reset` for these ranges and noise stds, keyed by their
        `TaskConfig` field names (`task.DR_FIELDS`; None or absent keeps the config's value).

        Checked as those fields (a ValueError names the field). Without the thread (`unscrew`)
        pitch, friction and grip land in `info` but do not change the physics; in kinematic mode
        neither does the servo kp factor. A kp range other than (1, 1) needs an env built with
        one (`servo_dr`), else a ValueError says so.
        """
        unknown = sorted(set(ranges) - set(T.DR_FIELDS))
        if unknown:
            raise ValueError(f"dr_params got unknown range(s) {unknown}; allowed: {list(T.DR_FIELDS)}")
        # TaskConfig checks each by name and makes the ranges (low, high) tuples of floats
        overrides = {k: v if k in T.RANGE_FIELDS else float(v) for k, v in ranges.items() if v is not None}
        kp = overrides.get("servo_kp_scale_range", (1.0, 1.0))
        if tuple(kp) != (1.0, 1.0) and not self.servo_dr:
            raise ValueError(f"dr_params servo_kp_scale_range={kp!r}: this env was built without servo "
                             f"randomization (its servo_kp_scale_range is (1, 1)), so its step never scales "
                             f"the servos; build it with servo_kp_scale_range set (e.g. the union of the runs' "
                             f"ranges)")
        return randomize.config_ranges(dataclasses.replace(self.cfg, **overrides))

    def reset(self, rng: jax.Array, dr: randomize.DRRanges | None = None) -> State:
        """A fresh episode; the world (`randomize.WorldParams`) drawn from `dr` (e.g. one run's,
        from `dr_params`) or, when None, from the config's ranges (Brax's trainers)."""
        k_world, k_jit, k_obs, k_next = jax.random.split(rng, 4)
        params = randomize.sample_world(k_world, self.cfg, dr)
        if self.cfg.init_jitter_rad > 0:
            qpos = self._qpos0
            off = randomize.arm_jitter(k_jit, self.cfg).reshape(2, 7)
            q_arm = jnp.clip(qpos[self._arm_qpos] + off, self._q_low, self._q_high)
            qpos = qpos.at[self._arm_qpos].set(q_arm)
            d = self._data0.replace(qpos=qpos, ctrl=qpos[self._actuated_qpos])
            # Poses need only kinematics (pitch and friction do not enter them); the first
            # physics step computes the rest.
            d = mjx.kinematics(self.mjx_model, d)
        else:
            d = self._reset_data
        R, p = self._poses(d)
        zero = jnp.zeros(())
        info = {
            "R0": R, "p0": p, "R": R, "p": p,
            "theta": jnp.zeros(2),
            "relative_angle": zero,
            "success": zero,
            "truncation": zero,
            "singular": jnp.zeros(2),
            "force_z": jnp.asarray(self.k_b_n, jnp.float32),  # at rest the wrist reads K_b
            "episode_step": zero,
            "pitch": params.pitch_m_per_rad,
            "friction": params.friction_nm,
            "grip_torque": params.grip_torque_nm,
            "servo_kp_scale": params.servo_kp_scale,
            "latency_steps": params.latency_steps,
            "action_noise_std": params.action_noise_std,
            "obs_noise_std": params.obs_noise_std,
            "action_queue": jnp.zeros((1 + T.MAX_LATENCY_STEPS, T.ACTION_SIZE)),
            "cap_angle_rad": zero,
            "slip_rad": zero,
            "rng": k_next,
        }
        metrics = {"reward_angle": zero, "relative_angle": zero, "success": zero, "cap_angle_rad": zero,
                   "slip_rad": zero}
        return State(pipeline_state=d, obs=self._obs(R, p, k_obs, params.obs_noise_std), reward=zero,
                     done=zero, metrics=metrics, info=info)

    def _ik(self, q0: jax.Array, R_t: jax.Array, p_t: jax.Array):
        """DLS IK for both arms from `q0` [2, 7]; returns joint targets `[2, 7]` and singular
        flags `[2]`."""
        cfg = self.cfg

        def one_iter(q, _):
            R, p, jac = self._chains.fk(q)  # [2, 3, 3], [2, 3], [2, 6, 7]
            err = jnp.stack([jnp.concatenate([p_t[k] - p[k], T.orientation_error(R_t[k], R[k], xp=jnp)])
                             for k in range(2)])
            # Both arms at once; the solve is elementwise arithmetic (`task.dls_step`).
            dq = jax.vmap(lambda J, e: T.dls_step(J, e, cfg.ik_damping, xp=jnp))(jac, err)
            return jnp.clip(q + dq, self._q_low, self._q_high), jac

        q, jac = jax.lax.scan(one_iter, q0, None, length=cfg.ik_iters)
        # Singularity from the last iteration's Jacobians only (as the CPU twin).
        return q, T.singular(jac[-1], cfg.singular_threshold, xp=jnp)

    def _substeps(self, params: randomize.WorldParams, d: mjx.Data, batched: bool,
                  ctrl_prev: jax.Array | None = None) -> mjx.Data:
        """`n_substeps` of `mjx.step` with the sensors off: the task reads one sensor, the right
        wrist's force (with the thread), after the last substep only. That reading is computed
        once, from the last substep's forward pass with the velocity it started from, which is
        what `mj_step` writes (it reads sensors before integrating; equal within 1e-5, tested).
        Without the thread `sensordata` is not kept up to date. `batched`: `params` and `d` have
        a leading world axis, and the loop runs around `jax.vmap(mjx.step)` (see `step_batch`).
        With `TaskConfig.ctrl_ramp`, substep k of n steps `task.ramp(ctrl_prev, d.ctrl, k, n)`
        (`ctrl_prev`: the previous command, required then)."""

        def physics(p, dd):
            m = self.world_model(p)
            return mjx.step(m.replace(opt=m.opt.replace(
                disableflags=m.opt.disableflags | mjx.DisableBit.SENSOR)), dd)

        def wrist(p, dd, qvel):
            return mjx.sensor_acc(self.world_model(p), dd.replace(qvel=qvel)).sensordata

        if batched:
            physics, wrist = jax.vmap(physics), jax.vmap(wrist)

        if self.cfg.ctrl_ramp and ctrl_prev is None:
            raise ValueError("ctrl_ramp: _substeps needs the previous command (ctrl_prev) to ramp from")
        n, ctrl_cmd = self.cfg.n_substeps, d.ctrl

        def substep(k, carry):
            dd, _ = carry
            if self.cfg.ctrl_ramp:
                dd = dd.replace(ctrl=T.ramp(ctrl_prev, ctrl_cmd, k, n))
            return physics(params, dd), dd.qvel

        d, qvel = jax.lax.fori_loop(0, n, substep, (d, d.qvel))
        if not self.has_thread:
            return d
        return d.replace(sensordata=wrist(params, d, qvel))

    def step(self, state: State, action: jax.Array) -> State:
        return self._step(state, action, batched=False)

    def step_batch(self, state: State, action: jax.Array) -> State:
        """`jax.vmap(self.step)(state, action)` for states and actions with a leading world
        axis, traced with the physics substeps' loop outside the vmap: a loop under a vmap is
        first traced for one world, then batched by replaying its body, so this traces MJX's
        step once instead of twice (the same program; bit-identical, tested)."""
        return self._step(state, action, batched=True)

    def _step(self, state: State, action: jax.Array, batched: bool) -> State:
        per_world = jnp.shape(action)[1:] if batched else jnp.shape(action)
        if per_world != (T.ACTION_SIZE,):  # a trace-time check: shapes are static
            raise ValueError(f"action of shape {jnp.shape(action)}: the task takes {T.ACTION_SIZE} values per "
                             f"world (the left and right grippers' angle increments, each in [-1, 1])")
        each = jax.vmap if batched else (lambda f: f)
        d, singular, keys = each(self._command)(state, action)
        if self.cfg.mode == "kinematic":
            d, R, p = each(self._kinematic_move)(d)
        else:
            d = self._substeps(self.state_world(state.info), d, batched, state.pipeline_state.ctrl)
            d, R, p = each(self._after_physics)(d)
        return each(self._finish)(state, d, R, p, singular, keys)

    def _actuate(self, info: dict, action: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The action that reaches Eq. 2 this step [2] and the new action queue: the clipped
        action plus this world's noise, delayed by its latency (exactly the clipped action when
        both are off)."""
        k_act = jax.random.fold_in(info["rng"], 1)  # beside the step's split: that stream stays
        noisy = jnp.clip(action, -1.0, 1.0) + info["action_noise_std"] * jax.random.normal(k_act, (T.ACTION_SIZE,))
        queue = jnp.concatenate([noisy[None], info["action_queue"][:-1]])
        return queue[info["latency_steps"]], queue

    def _command(self, state: State, action: jax.Array):
        """Eq. 2's targets, the IK and the arms' new joint commands in `ctrl`: (Data, singular
        flags [2], the keys of the observation noise and of the next step, the action queue)."""
        cfg, info = self.cfg, state.info
        d = state.pipeline_state
        k_ft, k_obs, k_next = jax.random.split(info["rng"], 3)

        applied, queue = self._actuate(info, action)
        delta = applied * cfg.max_delta_rad
        R_t, p_t = T.desired_pose(info["R0"], info["p0"], info["theta"], delta, xp=jnp)
        if self.has_thread and cfg.force_control:
            f_z = info["force_z"]
            if cfg.ft_noise_n > 0:
                f_z = f_z + cfg.ft_noise_n * jax.random.normal(k_ft)
            z_right = T.force_z_target(info["p"][1, 2], f_z, cfg.k_f_m_per_n, self.k_b_n)
            p_t = p_t.at[1, 2].set(z_right)
        q_t, singular = self._ik(d.qpos[self._arm_qpos], R_t, p_t)
        # Refused targets keep the previous command.
        q_prev = d.ctrl[self._arm_ctrl]
        q_cmd = jnp.where(singular[:, None], q_prev, q_t)
        return d.replace(ctrl=d.ctrl.at[self._arm_ctrl].set(q_cmd)), singular, (k_obs, k_next, queue)

    def _kinematic_move(self, d: mjx.Data):
        """The kinematic mode's move: the arms jump to their commands, the arm chains' FK gives
        the poses; the Data's derived fields (xpos, site_xpos, ...) stay those of the reset
        (`mjx.kinematics(env.mjx_model, d)` brings them up to date, e.g. to render), as nothing
        in the task reads them."""
        q_cmd = d.ctrl[self._arm_ctrl]
        R, p, _ = self._chains.fk(q_cmd)
        return d.replace(qpos=d.qpos.at[self._arm_qpos].set(q_cmd)), R, p

    def _after_physics(self, d: mjx.Data):
        """The thread's release past `release_angle_rad`, and the grasp poses."""
        if self.has_thread:
            hinge = d.qpos[self.ids.cap_hinge_qpos]
            engaged = d.eq_active[self.ids.thread_eq] & (hinge < self.cfg.release_angle_rad)
            d = d.replace(eq_active=d.eq_active.at[self.ids.thread_eq].set(engaged))
        R, p = self._poses(d)
        return d, R, p

    def _finish(self, state: State, d: mjx.Data, R: jax.Array, p: jax.Array,
                singular: jax.Array, keys) -> State:
        """Eq. 3 observation, Eq. 5 reward, success and step limit, the next state."""
        cfg, info = self.cfg, state.info
        k_obs, k_next, queue = keys
        theta = info["theta"] + T.yaw_increment(info["R"], R, xp=jnp)
        rel = T.relative_angle(theta[0], theta[1])
        # The cap's turn on the bottle (its hinge points down, as dtheta is signed).
        cap = d.qpos[self.ids.cap_hinge_qpos] if self.has_thread else jnp.zeros(())
        slip = rel - cap if self.has_thread else jnp.zeros(())
        reward = T.reward(rel, xp=jnp)
        success = T.success(rel, cfg.success_tol_rad, xp=jnp).astype(jnp.float32)
        steps = info["episode_step"] + 1
        truncation = jnp.where(success > 0, 0.0, (steps >= cfg.max_episode_steps).astype(jnp.float32))
        done = jnp.maximum(success, truncation)
        info = {
            **info, "R": R, "p": p, "theta": theta, "relative_angle": rel, "success": success,
            "truncation": truncation, "singular": singular.astype(jnp.float32),
            "force_z": self._force_z(d) if self.has_thread else info["force_z"],
            "episode_step": steps, "rng": k_next, "action_queue": queue, "cap_angle_rad": cap,
            "slip_rad": slip,
        }
        # Keep keys that wrappers add (Brax's EpisodeWrapper sums its own into metrics).
        metrics = {**state.metrics, "reward_angle": reward, "relative_angle": rel, "success": success,
                   "cap_angle_rad": cap, "slip_rad": slip}
        return state.replace(pipeline_state=d, obs=self._obs(R, p, k_obs, info["obs_noise_std"]), reward=reward,
                             done=done, metrics=metrics, info=info)
