import pathlib

from bottlefarm.mjx_env.xla import prepare_jax

prepare_jax()  # before JAX: the CPU scheduler flag (vmapped MJX can hang without it), EGL

import jax  # noqa: E402
import pytest  # noqa: E402

_CACHE = pathlib.Path(__file__).resolve().parents[1] / ".cache" / "jax"
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
# Low enough that the two test workers (scripts/test.sh) share most compiled programs.
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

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


def pytest_collection_modifyitems(items):
    """Under pytest-xdist (`scripts/test.sh` runs two workers with `--dist loadgroup`) a group runs
    on one worker: every test of one session env (it compiles once per suite, not per worker),
    and every test of a file whose tests share a module fixture (it is built once)."""
    for item in items:
        fixtures = getattr(item, "fixturenames", ())
        group = next((name for name in ("thread_env", "kin_env") if name in fixtures), None)
        if group is None:
            defs = getattr(getattr(item, "_fixtureinfo", None), "name2fixturedefs", {})
            if any(d.scope == "module" for ds in defs.values() for d in ds):
                group = item.path.name
        if group is not None:
            item.add_marker(pytest.mark.xdist_group(group))
