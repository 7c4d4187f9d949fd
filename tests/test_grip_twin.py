"""MJX and the CPU twin agree on the cap's turn and the grip's slip over grip/friction ratios
from a slipping grip to a holding one, near its bound (1.2 to 1.5) included.

Both friction rows are stiff, so the solver's cost along a Newton direction bends by a factor
of about d / (1 - d) = 99 where a row enters its stick zone; the MJX env's line search
(`TaskConfig.mjx_ls_iterations`) must be long enough to find the minimum there, else near the
bound the grip slips and the cap overshoots in MJX while the twin holds."""

import jax
import jax.numpy as jnp
import numpy as np

from bottlefarm import mjx_env
from tests.conftest import BATCH

# Ratios clear of 1, where the dry-friction limit switches the slipping joint (the stiff rows'
# creep makes the outcome there steep in the ratio, so any small difference would show).
RATIOS = (0.5, 0.8, 1.2, 1.3, 1.4, 1.5, 2.0, 3.0)
FRICTIONS_NM = (0.3, 0.6)
ACTIONS = ((0.4, -0.4), (1.0, -1.0))
STEPS = 12
TOL_RAD = 0.1
"""Bound on |MJX - twin| for the cap's angle and the slip over every step (with 2 line-search
iterations the near-bound worlds miss by 0.3 to 2.6 rad)."""


def _cells():
    return [(f, r * f, a) for f in FRICTIONS_NM for r in RATIOS for a in ACTIONS]


def test_mjx_matches_twin_across_grip_friction_ratios(thread_env):
    cfg = thread_env.env.cfg
    gym_env = mjx_env.make_gym("unscrew_thread", **{f: getattr(cfg, f) for f in cfg.__dataclass_fields__})
    cells = _cells()
    assert len(cells) % BATCH == 0
    worst_cap, worst_slip, moved = 0.0, 0.0, []
    for start in range(0, len(cells), BATCH):
        chunk = cells[start : start + BATCH]
        fric, grip, act = (np.asarray(x, np.float32) for x in zip(*chunk, strict=True))
        s = thread_env.reset(jax.random.split(jax.random.PRNGKey(start), BATCH))
        s = s.replace(info={**s.info, "friction": jnp.asarray(fric), "grip_torque": jnp.asarray(grip)})
        mjx_traj = []
        for _ in range(STEPS):
            s = thread_env.step(s, jnp.asarray(act))
            mjx_traj.append(np.stack([np.asarray(s.info["cap_angle_rad"]), np.asarray(s.info["slip_rad"])], -1))
        mjx_traj = np.asarray(mjx_traj)  # [STEPS, BATCH, 2]
        for w in range(BATCH):
            gym_env.reset(options={"pitch_m_per_rad": float(s.info["pitch"][w]), "friction_nm": float(fric[w]),
                                   "grip_torque_nm": float(grip[w])})
            for t in range(STEPS):
                _, _, _, _, info = gym_env.step(act[w])
                worst_cap = max(worst_cap, abs(info["cap_angle_rad"] - mjx_traj[t, w, 0]))
                worst_slip = max(worst_slip, abs(info["slip_rad"] - mjx_traj[t, w, 1]))
            moved.append(info["relative_angle"])
    assert min(moved) > 0.5  # the grippers turned in every world
    assert worst_cap < TOL_RAD and worst_slip < TOL_RAD, (worst_cap, worst_slip)
