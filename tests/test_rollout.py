"""`rollout.flat_runs_step`: the farm's env step over runs x envs as one flat batch."""

import jax
import numpy as np
import pytest

from bottlefarm.train import rollout


@pytest.mark.slow
def test_flat_runs_step_equals_the_nested_vmap(kin_env):
    """Under a vmap over runs it steps [R, E] worlds as `vmap(vmap(env.step))` does (the MJX
    Data has zero-size leaves, which the flattening keeps), and an unbatched action is shared."""
    env = kin_env.env
    keys = jax.random.split(jax.random.PRNGKey(0), 6).reshape(2, 3, 2)
    state = jax.jit(jax.vmap(jax.vmap(env.reset)))(keys)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (2, 3, 2), minval=-1, maxval=1)
    step = rollout.flat_runs_step(env)
    flat = jax.jit(jax.vmap(step))(state, actions)
    nested = jax.jit(jax.vmap(jax.vmap(env.step)))(state, actions)
    assert np.abs(np.asarray(flat.obs) - np.asarray(state.obs)).max() > 1e-3  # it stepped
    jax.tree_util.tree_map(np.testing.assert_array_equal, flat, nested)
    shared = jax.jit(jax.vmap(step, in_axes=(0, None)))(state, actions[0])
    run_1 = jax.tree_util.tree_map(lambda x: x[1], state)
    np.testing.assert_array_equal(shared.obs[1], jax.jit(jax.vmap(env.step))(run_1, actions[0]).obs)


def test_flat_runs_step_refuses_to_run_unbatched(kin_env):
    env = kin_env.env
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 3))
    with pytest.raises(Exception, match="outside the farm's runs vmap"):
        jax.block_until_ready(jax.jit(rollout.flat_runs_step(env))(state, np.zeros((3, 2), np.float32)))
