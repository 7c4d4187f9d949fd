"""MJX env: jit/vmap, shapes, determinism, randomization, the thread, a scripted success."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bottlefarm import mjx_env
from bottlefarm.mjx_env import randomize, task
from tests.conftest import BATCH

KEYS = jax.random.split(jax.random.PRNGKey(0), BATCH)


def _rollout(benv, keys, actions):
    s = benv.reset(keys)
    out = [s]
    for a in actions:
        s = benv.step(s, a)
        out.append(s)
    return out


@pytest.mark.parametrize("fixture", ["kin_env", "thread_env"])
def test_shapes_no_nan_and_determinism(fixture, request):
    benv = request.getfixturevalue(fixture)
    assert benv.env.observation_size == task.OBS_SIZE == 24
    assert benv.env.action_size == task.ACTION_SIZE == 2
    acts = jax.random.uniform(jax.random.PRNGKey(1), (15, BATCH, 2), minval=-1, maxval=1)
    traj = _rollout(benv, KEYS, acts)
    for s in traj:
        assert s.obs.shape == (BATCH, 24) and s.reward.shape == (BATCH,) and s.done.shape == (BATCH,)
        assert np.all(np.isfinite(s.obs)) and np.all(np.isfinite(s.reward))
    R_l, p_l, R_r, p_r = task.split_observation(np.asarray(traj[-1].obs))
    assert np.allclose(R_l @ np.swapaxes(R_l, -1, -2), np.eye(3), atol=1e-4)  # Eq. 3 layout holds rotations
    assert np.allclose(traj[-1].reward, -np.abs(np.pi - traj[-1].info["relative_angle"]), atol=1e-6)
    again = _rollout(benv, KEYS, acts)
    np.testing.assert_array_equal(np.asarray(again[-1].obs), np.asarray(traj[-1].obs))


def test_domain_randomization_ranges_and_resampling(thread_env):
    keys = jax.random.split(jax.random.PRNGKey(3), 64)
    cfg = thread_env.env.cfg
    draws = jax.vmap(lambda k: randomize.sample_world(k, cfg))(keys)
    p, f = np.asarray(draws.pitch_m_per_rad), np.asarray(draws.friction_nm)
    assert np.all((p >= 2e-4) & (p <= 8e-4)) and np.all((f >= 0.05) & (f <= 0.5))
    assert np.unique(p).size == 64 and np.unique(f).size == 64
    s = thread_env.reset(KEYS)
    assert np.unique(np.asarray(s.info["pitch"])).size == BATCH  # different across worlds
    s2 = thread_env.reset(jax.random.split(jax.random.PRNGKey(99), BATCH))
    assert not np.any(np.asarray(s2.info["pitch"]) == np.asarray(s.info["pitch"]))  # redrawn at reset
    # The draw reaches the physics: per-world thread coefficient and hinge friction.
    m = jax.vmap(thread_env.env.world_model)(randomize.WorldParams(s.info["pitch"], s.info["friction"]))
    ids = thread_env.env.ids
    np.testing.assert_allclose(m.eq_data[:, ids.thread_eq, 1], 1.0 / np.asarray(s.info["pitch"]), rtol=1e-5)
    np.testing.assert_allclose(m.dof_frictionloss[:, ids.cap_hinge_dof], np.asarray(s.info["friction"]), rtol=1e-6)


def test_bad_overrides_fail_with_names():
    with pytest.raises(ValueError, match="max_delta"):
        mjx_env.make("unscrew", max_delta_rad=-1.0)
    with pytest.raises(ValueError, match="unknown task option"):
        mjx_env.make("unscrew", pitchh=1.0)
    with pytest.raises(ValueError, match="unknown env"):
        mjx_env.make("unscrewed")
    with pytest.raises(ValueError, match="kinematic"):
        mjx_env.make("unscrew_thread", mode="kinematic")
    with pytest.raises(ValueError, match="ctrl_ramp: expected true or false"):
        mjx_env.make("unscrew_thread", ctrl_ramp="yes")


def test_thread_cap_height_tracks_pitch(thread_env):
    """With the bottle, cap z follows p * theta (Eq. 1) for different pitches."""
    env = thread_env.env
    s = thread_env.reset(KEYS)
    assert np.unique(np.asarray(s.info["pitch"])).size == BATCH
    ids = env.ids
    act = jnp.tile(jnp.array([0.4, -0.4]), (BATCH, 1))
    worst = 0.0
    for _ in range(25):
        s = thread_env.step(s, act)
        qpos = np.asarray(s.pipeline_state.qpos)
        z, th = qpos[:, ids.cap_slide_qpos], qpos[:, ids.cap_hinge_qpos]
        engaged = th < np.pi - 0.05
        worst = max(worst, float(np.max(np.abs(z - np.asarray(s.info["pitch"]) * th)[engaged])))
    assert np.all(qpos[:, ids.cap_hinge_qpos] > 1.5)  # the cap really turned
    assert worst < 5e-4


@pytest.mark.parametrize("fixture", ["kin_env", "thread_env"])
def test_scripted_opposite_increments_succeed(fixture, request):
    benv = request.getfixturevalue(fixture)
    s = benv.reset(KEYS)
    act = jnp.tile(jnp.array([0.4, -0.4]), (BATCH, 1))
    first_success = np.full(BATCH, -1)
    for t in range(benv.env.cfg.max_episode_steps):
        s = benv.step(s, act)
        hit = (np.asarray(s.info["success"]) > 0) & (first_success < 0)
        first_success[hit] = t + 1
        if np.all(first_success > 0):
            break
    assert np.all(first_success > 0)
    assert np.all(first_success <= 0.6 * benv.env.cfg.max_episode_steps)


@pytest.mark.slow
def test_brax_training_wrappers_autoreset(kin_env):
    from bottlefarm.mjx_env.wrappers import wrap_for_training

    env = wrap_for_training(mjx_env.make("unscrew", mode="kinematic", max_episode_steps=5))
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    s = reset(jax.random.split(jax.random.PRNGKey(0), 3))
    obs0 = np.asarray(s.obs)
    for _ in range(5):
        s = step(s, jnp.full((3, 2), 0.5))
    assert np.all(np.asarray(s.done) == 1) and np.all(np.asarray(s.info["truncation"]) == 1)
    np.testing.assert_allclose(np.asarray(s.obs), obs0, atol=1e-5)  # auto-reset to the start pose


def test_reset_kinematics_match_mjx(thread_env):
    """Without jitter a reset takes the pose's kinematics computed once on the CPU; they are
    MJX's kinematics of that pose (pitch and friction do not enter them), in every world."""
    from mujoco import mjx

    env = thread_env.env
    d = thread_env.reset(KEYS).pipeline_state
    ref = jax.jit(lambda: mjx.kinematics(env.mjx_model, env._data0.replace(
        qpos=env._qpos0, ctrl=env._qpos0[env._actuated_qpos])))()
    for field in ("qpos", "ctrl", "xpos", "xmat", "xquat", "site_xpos", "site_xmat", "geom_xpos"):
        want = np.broadcast_to(getattr(ref, field), getattr(d, field).shape)
        np.testing.assert_allclose(getattr(d, field), want, atol=1e-5, err_msg=field)


@pytest.mark.slow
def test_reset_with_jitter_moves_the_poses(thread_env):
    """With jitter the reset computes the kinematics in MJX, and its poses move with the drawn
    offsets."""
    d = thread_env.reset(KEYS).pipeline_state
    jitter = mjx_env.make("unscrew_thread", init_jitter_rad=0.05)
    dj = jax.jit(jax.vmap(jitter.reset))(KEYS).pipeline_state
    moved = np.abs(np.asarray(dj.site_xpos) - np.asarray(d.site_xpos)).max()
    assert 1e-4 < moved < 0.2


@pytest.mark.parametrize("fixture", [pytest.param("kin_env", marks=pytest.mark.slow), "thread_env"])
def test_arm_chains_match_mjx_kinematics_and_jac(fixture, request):
    """The IK's arm-chain FK (`mjx_env.chain`) gives MJX's grasp-site poses (`mjx.kinematics`)
    and `mjx.jac`'s columns of the arm dofs, over random arm configurations of both scenes."""
    from mujoco import mjx

    env = request.getfixturevalue(fixture).env
    m = env.mjx_model
    bodies = (env.ids.left.grasp_body, env.ids.right.grasp_body)

    @jax.jit
    def both(q):
        d = env._data0.replace(qpos=env._qpos0.at[env._arm_qpos].set(q))
        d = mjx.com_pos(m, mjx.kinematics(m, d))
        R, p = env._poses(d)
        jac = []
        for k in range(2):
            jacp, jacr = mjx.jac(m, d, p[k], bodies[k])
            jac.append(jnp.concatenate([jacp.T, jacr.T])[:, env._arm_dof[k]])
        return (R, p, jnp.stack(jac)), env._chains.fk(q)

    rng = np.random.default_rng(0)
    low, high = np.asarray(env._q_low), np.asarray(env._q_high)
    for _ in range(5):
        ref, ours = both(jnp.asarray(rng.uniform(low, high), jnp.float32))
        assert np.abs(np.asarray(ref[2])).max() > 0.1
        for name, a, b in zip(("rotation", "position", "jacobian"), ours, ref, strict=True):
            np.testing.assert_allclose(a, b, atol=2e-6, err_msg=name)


@pytest.mark.slow
def test_substeps_read_the_sensor_as_mj_step(thread_env):
    """The substeps run without sensors and compute the wrist F/T once at the end: a control
    step's physics gives the same state and `sensordata` as `n_substeps` plain `mjx.step` calls
    from the step's commands, after a few control steps of random actions with the thread
    loaded. (The reference is the one program compiled here: the step is the session's.)"""
    from mujoco import mjx

    env = thread_env.env
    s = thread_env.step(thread_env.reset(KEYS), jnp.ones((BATCH, 2)))
    actions = jax.random.uniform(jax.random.PRNGKey(2), (4, BATCH, 2), minval=-1, maxval=1)
    for a in actions[:-1]:
        s = thread_env.step(s, a)
    ours = thread_env.step(s, actions[-1]).pipeline_state
    # The step's commands are its `ctrl`; the physics starts from the previous state with them.
    start = s.pipeline_state.replace(ctrl=ours.ctrl)

    def reference(d, info):
        m = env.world_model(env.state_world(info))
        return jax.lax.fori_loop(0, env.cfg.n_substeps, lambda _, dd: mjx.step(m, dd), d)

    ref = jax.jit(jax.vmap(reference))(start, s.info)
    assert np.abs(np.asarray(ref.sensordata)).max() > 1.0  # the wrists carry load
    assert np.abs(np.asarray(ours.qpos) - np.asarray(s.pipeline_state.qpos)).max() > 1e-4  # it moved
    for field in ("qpos", "qvel", "sensordata", "site_xpos"):
        np.testing.assert_allclose(getattr(ours, field), getattr(ref, field), atol=1e-5, rtol=1e-5,
                                   err_msg=field)


@pytest.mark.parametrize("name", [pytest.param("thread_env", marks=pytest.mark.slow), "kin_env"])
def test_step_batch_is_the_vmapped_step(name, request):
    """`step_batch` (the substeps' loop around the vmap) gives `jax.vmap(step)`'s states bit
    for bit, over a few steps of random actions (dynamics with the thread, and kinematic)."""
    batched = request.getfixturevalue(name)
    step_batch = jax.jit(batched.env.step_batch)
    s = ref = batched.reset(KEYS)
    for a in jax.random.uniform(jax.random.PRNGKey(5), (3, BATCH, 2), minval=-1, maxval=1):
        s, ref = step_batch(s, a), batched.step(ref, a)
    assert np.abs(np.asarray(s.obs) - np.asarray(batched.reset(KEYS).obs)).max() > 1e-3  # it moved
    jax.tree_util.tree_map(np.testing.assert_array_equal, s, ref)


@pytest.mark.slow
def test_kinematic_step_state_brings_poses_up_to_date(kin_env):
    """A kinematic step reads its poses from the arm chains and leaves the Data's derived
    fields alone; `mjx.kinematics` on its Data gives the same grasp poses as the step's."""
    from mujoco import mjx

    env = kin_env.env
    s = kin_env.reset(KEYS)
    for a in jax.random.uniform(jax.random.PRNGKey(4), (3, BATCH, 2), minval=-1, maxval=1):
        s = kin_env.step(s, a)
    d = jax.jit(jax.vmap(lambda d: mjx.kinematics(env.mjx_model, d)))(s.pipeline_state)
    R, p = jax.vmap(env._poses)(d)
    assert np.abs(np.asarray(p) - np.asarray(s.pipeline_state.site_xpos[:, list(env._grasp_site)])).max() > 1e-3
    np.testing.assert_allclose(R, s.info["R"], atol=2e-6)
    np.testing.assert_allclose(p, s.info["p"], atol=2e-6)


def test_arm_chains_refuse_a_moving_base():
    """A chain whose base body has a joint of its own is refused, naming the body."""
    import mujoco

    from bottlefarm.mjx_env.chain import ArmChains

    model = mujoco.MjModel.from_xml_string("""<mujoco><worldbody>
      <body name="cart"><joint name="slide" type="slide"/><geom size=".1"/>
        <body name="link"><joint name="hinge"/><geom size=".1"/><site name="tip"/></body>
      </body></worldbody></mujoco>""")
    with pytest.raises(ValueError, match="'cart'"):
        ArmChains.from_model(model, [[1], [1]], [0, 0])


def _jacobians(rng, n, s_min):
    """`n` random [6, 7] Jacobians with smallest singular values `s_min` [n] (others 0.05-1.5)."""
    U = np.linalg.qr(rng.normal(size=(n, 6, 6)))[0]
    V = np.linalg.qr(rng.normal(size=(n, 7, 7)))[0]
    sv = np.sort(np.concatenate([s_min[:, None], rng.uniform(0.05, 1.5, (n, 5))], 1), 1)[:, ::-1]
    S = np.zeros((n, 6, 7))
    S[:, np.arange(6), np.arange(6)] = sv
    return U @ S @ V


def test_ik_arithmetic_in_jax_matches_numpy():
    """The MJX env's DLS step (an unrolled Cholesky solve) and singularity test (J J^T - t^2 I
    not positive definite) against numpy's solve and SVD, which the CPU twin uses: within float32
    rounding for the step, the same verdict wherever the smallest singular value is not within
    1e-4 of the threshold (one ulp of float32 there can go either way)."""
    rng = np.random.default_rng(0)
    s_min = np.concatenate([rng.uniform(0.0, 0.04, 300), rng.uniform(0.04, 1.0, 100)])
    J = _jacobians(rng, len(s_min), s_min)
    err = rng.normal(size=(len(J), 6)) * 0.05
    ref = np.stack([task.dls_step(j, e, 0.02) for j, e in zip(J, err, strict=True)])
    step = jax.jit(jax.vmap(lambda j, e: task.dls_step(j, e, 0.02, xp=jnp)))
    ours = step(J.astype(np.float32), err.astype(np.float32))
    np.testing.assert_allclose(np.asarray(ours), ref, atol=1e-3 * np.abs(ref).max())
    verdict = np.asarray(jax.jit(lambda j: task.singular(j, 0.02, xp=jnp))(J.astype(np.float32)))
    away = np.abs(s_min - 0.02) > 1e-4
    np.testing.assert_array_equal(verdict[away], task.singular(J, 0.02)[away])
    assert verdict.sum() > 100 and (~verdict).sum() > 100  # both verdicts drawn
