import pathlib

from bottlefarm.mjx_env.xla import prepare_jax

prepare_jax()  # before JAX: the CPU scheduler flag (vmapped MJX can hang without it), EGL

import jax  # noqa: E402
import pytest  # noqa: E402

_CACHE = pathlib.Path(__file__).resolve().parents[1] / ".cache" / "jax"
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)

BATCH = 4


class Batched:
    """An env with jitted, vmapped reset/step shared by the whole test session."""

    def __init__(self, name, **overrides):
        from bottlefarm import mjx_env

        self.env = mjx_env.make(name, **overrides)
        self.reset = jax.jit(jax.vmap(self.env.reset))
        self.step = jax.jit(jax.vmap(self.env.step))


_ENVS = {}


def batched(name, **overrides):
    key = (name, tuple(sorted(overrides.items())))
    if key not in _ENVS:
        _ENVS[key] = Batched(name, **overrides)
    return _ENVS[key]


@pytest.fixture(scope="session")
def thread_env():
    """`unscrew_thread` with pitch and friction randomized over wide ranges."""
    return batched("unscrew_thread", pitch_range_m_per_rad=(2e-4, 8e-4), friction_range_nm=(0.05, 0.5))


@pytest.fixture(scope="session")
def kin_env():
    return batched("unscrew", mode="kinematic")
