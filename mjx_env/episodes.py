"""One episode of every world in a batch, on the host: the loop the evaluations share.

NumPy only (no JAX import): `step` and `act` are the caller's jitted functions.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def run_until_done(state: Any, step: Callable, act: Callable, max_steps: int,
                   on_step: Callable[[Any], None] | None = None) -> tuple[Any, np.ndarray, np.ndarray]:
    """Step the batch (`state.done` `[B]`) with `step(state, act(state.obs))` until every world
    has been done once, at most `max_steps` times; `on_step(state)` sees each new state.

    Returns (last state, success at the first done `[B]` bool, control steps to that done `[B]`,
    `max_steps` where never). Worlds already done keep stepping (the batch has one shape);
    their later steps are not counted.
    """
    width = np.asarray(state.done).shape[0]
    done = np.zeros(width, bool)
    ok = np.zeros(width, bool)
    steps = np.full(width, max_steps)
    for t in range(max_steps):
        state = step(state, act(state.obs))
        if on_step is not None:
            on_step(state)
        new = ~done & (np.asarray(state.done) > 0)
        ok |= new & (np.asarray(state.info["success"]) > 0)
        steps[new] = t + 1
        done |= new
        if done.all():
            break
    return state, ok, steps
