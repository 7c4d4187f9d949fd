"""The thread holds Eq. 1 (z = p * theta) within 1 % over the task's pitch x friction x action grid:
in MJX for any batch composition, pitch rounding and XLA CPU optimization level, and in the CPU twin."""

import json
import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bottlefarm import mjx_env
from tests.conftest import BATCH

TOL = 0.01  # |z / (p * theta) - 1|
STEPS = 10
MM_PER_TURN = 1e-3 / (2 * np.pi)  # m/rad per mm/turn
PITCHES_MM_PER_TURN = (1.5, 2.5, 3.5, 4.5)
FRICTIONS_NM = (0.05, 0.3, 2.0)
ACTIONS = (0.4, 1.0)  # opening action (a, -a)


def _grid():
    """Every (pitch m/rad float32, friction N*m, action) cell, `[24]` each."""
    p, f, a = (x.ravel() for x in np.meshgrid(PITCHES_MM_PER_TURN, FRICTIONS_NM, ACTIONS, indexing="ij"))
    return (p * MM_PER_TURN).astype(np.float32), f.astype(np.float32), a.astype(np.float32)


def thread_ratios(env, reset, step, pitch, friction, action):
    """z / (p * theta) of each world `[n]` after `STEPS` control steps of the opening action."""
    s = reset(jax.random.split(jax.random.PRNGKey(0), len(pitch)))
    s = s.replace(info={**s.info, "pitch": jnp.asarray(pitch), "friction": jnp.asarray(friction)})
    act = jnp.asarray(np.stack([action, -action], 1))
    for _ in range(STEPS):
        s = step(s, act)
    q = np.asarray(s.pipeline_state.qpos, np.float64)
    return q[:, env.ids.cap_slide_qpos] / (np.asarray(pitch, np.float64) * q[:, env.ids.cap_hinge_qpos])


def _in_batches(benv, pitch, friction, action):
    """`thread_ratios` of the cells in consecutive batches of `BATCH` worlds (the session's compiled
    reset and step)."""
    parts = [thread_ratios(benv.env, benv.reset, benv.step, pitch[k:k + BATCH], friction[k:k + BATCH],
                           action[k:k + BATCH]) for k in range(0, len(pitch), BATCH)]
    return np.concatenate(parts)


def test_mjx_holds_the_thread_in_any_batch(thread_env):
    pitch, fric, act = _grid()
    # Batches mixing the four pitches (one friction and action each).
    by_cell = np.lexsort((pitch, act, fric))
    mixed = _in_batches(thread_env, pitch[by_cell], fric[by_cell], act[by_cell])
    assert np.abs(mixed - 1).max() < TOL, mixed
    # Other batches of the same cells, each pitch one float32 ulp up.
    order = np.random.default_rng(0).permutation(len(pitch))
    pitch_up = np.nextafter(pitch[order], np.float32(1))
    assert (pitch_up != pitch[order]).all()
    again = _in_batches(thread_env, pitch_up, fric[order], act[order])
    assert np.abs(again - 1).max() < TOL, again
    # The lowest pitch in every world of the batch.
    low = np.full(BATCH, pitch.min())
    alone = _in_batches(thread_env, low, np.full(BATCH, 0.3, np.float32), np.full(BATCH, 0.4, np.float32))
    assert np.abs(alone - 1).max() < TOL, alone


def cpu_twin_worst_error(**overrides) -> float:
    """Largest |z / (p * theta) - 1| of the CPU twin over the grid, after `STEPS` control steps."""
    env = mjx_env.make_gym("unscrew_thread", **overrides)
    worst = 0.0
    for p, f, a in zip(*_grid(), strict=True):
        env.reset(options={"pitch_m_per_rad": float(p), "friction_nm": float(f)})
        for _ in range(STEPS):
            _, _, _, _, info = env.step(np.array([a, -a]))
        worst = max(worst, abs(info["cap_z_m"] / (float(p) * info["cap_angle_rad"]) - 1))
    return worst


def test_cpu_twin_holds_the_thread():
    worst = cpu_twin_worst_error()
    assert worst < TOL, worst


_SUBPROCESS = """
import json, sys
import jax, numpy as np
from bottlefarm import mjx_env
from tests.conftest import BATCH
from tests.test_thread import _grid, thread_ratios
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)
env = mjx_env.make("unscrew_thread")
pitch, fric, act = _grid()
cells = [0, 5, 15, 20]  # (mm/turn, N*m, action): (1.5, 0.05, 0.4) (1.5, 2, 1) (3.5, 0.3, 1) (4.5, 0.3, 0.4)
r = thread_ratios(env, jax.jit(jax.vmap(env.reset)), jax.jit(env.step_batch), pitch[cells], fric[cells], act[cells])
print(json.dumps(r.tolist()))
"""


@pytest.mark.slow
def test_mjx_holds_the_thread_at_xla_cpu_optimization_level_3():
    """One process at LLVM -O3 (the suite runs at -O1): 4 worlds, the low pitch among them."""
    repo = pathlib.Path(__file__).resolve().parents[1]
    flags = ("--xla_cpu_enable_concurrency_optimized_scheduler=false "
             "--xla_backend_optimization_level=3")
    out = subprocess.run([sys.executable, "-c", _SUBPROCESS, str(repo / ".cache" / "jax")], cwd=repo,
                         env={**os.environ, "XLA_FLAGS": flags}, check=True, capture_output=True, text=True)
    ratios = np.array(json.loads(out.stdout.strip().splitlines()[-1]))
    assert ratios.shape == (4,) and np.abs(ratios - 1).max() < TOL, ratios
