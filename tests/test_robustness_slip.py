"""The sim-side robustness grid counts an episode as a success only where the cap itself turned:
a grip that slips lets the grippers meet Eq. 5 while the cap stays on."""

import numpy as np
import pytest

from bottlefarm.evaluation import robustness
from bottlefarm.evaluation.realism import MM_PER_TURN_TO_M_PER_RAD
from bottlefarm.train import networks

pytestmark = pytest.mark.slow  # a minute or so of compiles; CI runs the slow tier


def _opening_params():
    """A policy whose mean action is (0.4, -0.4) whatever it observes: it opens the cap."""
    import jax

    p = networks.init_params(jax.random.PRNGKey(0), 24, 2)
    p["action_net"] = {"kernel": np.zeros((64, 2), np.float32), "bias": np.array([0.4, -0.4], np.float32)}
    return p


def test_slipping_grip_is_no_success():
    # grip 0.15 N*m: it turns a cap of 0.05 N*m friction, and slips on one of 1.0 N*m (margins 3x and 6x)
    batched = robustness.make_batched({"grip_torque_range_nm": (0.15, 0.15)}, 2)
    pitch = np.full(2, 2.7 * MM_PER_TURN_TO_M_PER_RAD)
    ok, steps = robustness.grid_episodes(_opening_params(), pitch, np.array([0.05, 1.0]), batched)
    assert ok.tolist() == [True, False]
    assert steps[0] < batched[0].cfg.max_episode_steps
