"""The unscrew task as a pure, jittable MJX env following `brax.envs.Env`.

Each `step` is Fig. 8: Eq. 2 targets from the current FK poses, the policy's angle
increments and (with the thread) the right wrist's force; damped-least-squares IK on the arm
chains' FK and Jacobians (`chain`; joint limits, near-singular targets refused); `n_substeps`
physics steps (or, in kinematic mode, the IK result applied and the chains' FK read); then the
Eq. 3 observation and Eq. 5 reward. Everything that varies per world (pitch, friction, noise
keys) travels in the state, so thousands of worlds `vmap`; `reset(rng, dr)` takes the DR
ranges as data too (`randomize.DRRanges`, from `dr_params`), so vmapped runs may randomize over
different ranges.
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
        """The MJX model with this world's pitch and friction (batched under vmap)."""
        m = self.mjx_model
        if not self.has_thread:
            return m
        eq_data = m.eq_data.at[self.ids.thread_eq, 1].set(1.0 / params.pitch_m_per_rad)
        fric = m.dof_frictionloss.at[self.ids.cap_hinge_dof].set(params.friction_nm)
        return m.replace(eq_data=eq_data, dof_frictionloss=fric)

    def _poses(self, d: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """Grasp-frame rotations `[2, 3, 3]` and positions `[2, 3]` (left, right)."""
        s = jnp.array(self._grasp_site)
        return d.site_xmat[s], d.site_xpos[s]

    def _force_z(self, d: mjx.Data) -> jax.Array:
        a = self.ids.right
        f = d.sensordata[a.force_adr : a.force_adr + 3]
        return (d.site_xmat[a.ft_site] @ f)[2]

    def _obs(self, R, p, key):
        obs = T.observation(R[0], p[0], R[1], p[1], xp=jnp)
        if self.cfg.obs_noise > 0:
            obs = obs + self.cfg.obs_noise * jax.random.normal(key, obs.shape)
        return obs

    def dr_params(self, pitch_range_m_per_rad: tuple[float, float] | None = None,
                  friction_range_nm: tuple[float, float] | None = None) -> randomize.DRRanges:
        """The `dr` argument of `reset` for these ranges (None keeps the config's range).

        Checked as the `TaskConfig` fields of the same names (a ValueError names the field).
        Without the thread (`unscrew`) the draws land in `info` but do not change the physics.
        """
        overrides = {k: tuple(float(x) for x in v) for k, v in (
            ("pitch_range_m_per_rad", pitch_range_m_per_rad),
            ("friction_range_nm", friction_range_nm)) if v is not None}
        return randomize.config_ranges(dataclasses.replace(self.cfg, **overrides))

    def reset(self, rng: jax.Array, dr: randomize.DRRanges | None = None) -> State:
        """A fresh episode; pitch and friction drawn from `dr` ([2] ranges, e.g. one run's,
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
            "rng": k_next,
        }
        metrics = {"reward_angle": zero, "relative_angle": zero, "success": zero}
        return State(pipeline_state=d, obs=self._obs(R, p, k_obs), reward=zero, done=zero,
                     metrics=metrics, info=info)

    def _ik(self, q0: jax.Array, R_t: jax.Array, p_t: jax.Array):
        """DLS IK for both arms from `q0` [2, 7]; returns joint targets `[2, 7]` and singular
        flags `[2]`."""
        cfg = self.cfg

        def one_iter(q, _):
            R, p, jac = self._chains.fk(q)  # [2, 3, 3], [2, 3], [2, 6, 7]
            err = jnp.stack([jnp.concatenate([p_t[k] - p[k], T.orientation_error(R_t[k], R[k], xp=jnp)])
                             for k in range(2)])
            # Both arms in one batched solve (and below one batched SVD): on jax's CPU each is a
            # LAPACK call that fans out into XLA's intra-op pool, and two at once can leave a
            # 2-core machine's two workers waiting on each other (see networks.orthogonal_kernels).
            dq = jax.vmap(lambda J, e: T.dls_step(J, e, cfg.ik_damping, xp=jnp))(jac, err)
            return jnp.clip(q + dq, self._q_low, self._q_high), jac

        q, jac = jax.lax.scan(one_iter, q0, None, length=cfg.ik_iters)
        # Singularity from the last iteration's Jacobians only (as the CPU twin): one SVD per arm.
        return q, T.min_singular_value(jac[-1], xp=jnp) < cfg.singular_threshold

    def _substeps(self, params: randomize.WorldParams, d: mjx.Data, batched: bool) -> mjx.Data:
        """`n_substeps` of `mjx.step` with the sensors off: the task reads one sensor, the right
        wrist's force (with the thread), after the last substep only. That reading is computed
        once, from the last substep's forward pass with the velocity it started from, which is
        what `mj_step` writes (it reads sensors before integrating; equal within 1e-5, tested).
        Without the thread `sensordata` is not kept up to date. `batched`: `params` and `d` have
        a leading world axis, and the loop runs around `jax.vmap(mjx.step)` (see `step_batch`)."""

        def physics(p, dd):
            m = self.world_model(p)
            return mjx.step(m.replace(opt=m.opt.replace(
                disableflags=m.opt.disableflags | mjx.DisableBit.SENSOR)), dd)

        def wrist(p, dd, qvel):
            return mjx.sensor_acc(self.world_model(p), dd.replace(qvel=qvel)).sensordata

        if batched:
            physics, wrist = jax.vmap(physics), jax.vmap(wrist)

        def substep(_, carry):
            dd, _ = carry
            return physics(params, dd), dd.qvel

        d, qvel = jax.lax.fori_loop(0, self.cfg.n_substeps, substep, (d, d.qvel))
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
        each = jax.vmap if batched else (lambda f: f)
        d, singular, keys = each(self._command)(state, action)
        if self.cfg.mode == "kinematic":
            d, R, p = each(self._kinematic_move)(d)
        else:
            params = randomize.WorldParams(state.info["pitch"], state.info["friction"])
            d = self._substeps(params, d, batched)
            d, R, p = each(self._after_physics)(d)
        return each(self._finish)(state, d, R, p, singular, keys)

    def _command(self, state: State, action: jax.Array):
        """Eq. 2's targets, the IK and the arms' new joint commands in `ctrl`: (Data, singular
        flags [2], the keys of the observation noise and of the next step)."""
        cfg, info = self.cfg, state.info
        d = state.pipeline_state
        k_ft, k_obs, k_next = jax.random.split(info["rng"], 3)

        delta = jnp.clip(action, -1.0, 1.0) * cfg.max_delta_rad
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
        return d.replace(ctrl=d.ctrl.at[self._arm_ctrl].set(q_cmd)), singular, (k_obs, k_next)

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
        k_obs, k_next = keys
        theta = info["theta"] + T.yaw_increment(info["R"], R, xp=jnp)
        rel = T.relative_angle(theta[0], theta[1])
        reward = T.reward(rel, xp=jnp)
        success = T.success(rel, cfg.success_tol_rad, xp=jnp).astype(jnp.float32)
        steps = info["episode_step"] + 1
        truncation = jnp.where(success > 0, 0.0, (steps >= cfg.max_episode_steps).astype(jnp.float32))
        done = jnp.maximum(success, truncation)
        info = {
            **info, "R": R, "p": p, "theta": theta, "relative_angle": rel, "success": success,
            "truncation": truncation, "singular": singular.astype(jnp.float32),
            "force_z": self._force_z(d) if self.has_thread else info["force_z"],
            "episode_step": steps, "rng": k_next,
        }
        # Keep keys that wrappers add (Brax's EpisodeWrapper sums its own into metrics).
        metrics = {**state.metrics, "reward_angle": reward, "relative_angle": rel, "success": success}
        return state.replace(pipeline_state=d, obs=self._obs(R, p, k_obs), reward=reward, done=done,
                             metrics=metrics, info=info)
