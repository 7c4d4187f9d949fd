"""The right gripper's hold on the cap slips past its torque bound, in MJX and in the CPU twin:
with the cap friction above the grip's bound the grippers turn and the cap stays; below it the
cap turns with the grippers."""

import jax
import jax.numpy as jnp
import numpy as np

from bottlefarm import mjx_env
from tests.conftest import BATCH

# (cap friction, grip torque bound) N*m per world: holds, slips, holds, slips.
CELLS = np.array([[0.3, 5.0], [1.0, 0.3], [0.2, 1.0], [0.8, 0.2]], np.float32)
HOLDS = CELLS[:, 0] < CELLS[:, 1]
STEPS = 12
ACTION = (0.4, -0.4)


def _mjx_final(benv):
    s = benv.reset(jax.random.split(jax.random.PRNGKey(0), BATCH))
    s = s.replace(info={**s.info, "friction": jnp.asarray(CELLS[:, 0]), "grip_torque": jnp.asarray(CELLS[:, 1])})
    act = jnp.tile(jnp.asarray(ACTION), (BATCH, 1))
    for _ in range(STEPS):
        s = benv.step(s, act)
    return s


def _check(rel, cap, slip):
    assert np.all(rel > 0.9), rel  # the grippers turned in every world
    np.testing.assert_allclose(slip, rel - cap, atol=1e-5)
    # Holding: the cap turns with the grippers (within 5 % of their turn).
    assert np.all(np.abs(slip[HOLDS]) < 0.05 * rel[HOLDS]), (slip, rel)
    # Slipping: the cap turns less than a fifth of the grippers' turn (the friction rows' creep).
    assert np.all(np.abs(cap[~HOLDS]) < 0.2 * rel[~HOLDS]), (cap, rel)


def test_mjx_grip_slips_past_its_bound(thread_env):
    s = _mjx_final(thread_env)
    rel = np.asarray(s.info["relative_angle"])
    cap, slip = np.asarray(s.metrics["cap_angle_rad"]), np.asarray(s.metrics["slip_rad"])
    np.testing.assert_array_equal(cap, np.asarray(s.info["cap_angle_rad"]))
    np.testing.assert_allclose(cap, np.asarray(s.pipeline_state.qpos[:, thread_env.env.ids.cap_hinge_qpos]))
    _check(rel, cap, slip)
    # The reward stays Eq. 5 on the grippers' angle, slip or not.
    np.testing.assert_allclose(np.asarray(s.reward), -np.abs(np.pi - rel), atol=1e-6)


def test_cpu_twin_grip_slips_past_its_bound():
    env = mjx_env.make_gym("unscrew_thread")
    out = []
    for fric, grip in CELLS:
        env.reset(options={"friction_nm": float(fric), "grip_torque_nm": float(grip)})
        for _ in range(STEPS):
            _, _, _, _, info = env.step(np.asarray(ACTION))
        assert info["grip_torque"] == float(grip)
        out.append((info["relative_angle"], info["cap_angle_rad"], info["slip_rad"]))
    _check(*np.asarray(out).T)
