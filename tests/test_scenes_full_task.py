"""`assets.scenes.full_task_at`: the cached full-task compile, with the bottle placed, is the model
that compiling the scene with that placement gives."""

import mujoco
import numpy as np
import pytest

from bottlefarm.assets import constants as C
from bottlefarm.assets import scenes


def _bytes(model: mujoco.MjModel) -> bytes:
    buf = np.zeros(mujoco.mj_sizeModel(model), np.uint8)
    mujoco.mj_saveModel(model, None, buf)
    return buf.tobytes()


@pytest.mark.parametrize("xy", [(0.62, 0.0), (0.70, 0.15), (0.6612345, 0.0876543)])
def test_full_task_at_is_the_compiled_placement(xy):
    placed = scenes.full_task_at(xy)
    assert _bytes(placed) == _bytes(scenes.full_task_spec(bottle_xy=xy).compile())
    d = mujoco.MjData(placed)
    mujoco.mj_resetDataKeyframe(placed, d, placed.key("home").id)
    mujoco.mj_forward(placed, d)
    np.testing.assert_allclose(d.body(C.BOTTLE).xpos[:2], xy, atol=1e-12)
    assert scenes.load("full_task").body(C.BOTTLE).pos[0] == C.FULL_TASK_BOTTLE_XY_M[0]  # the cache is untouched
