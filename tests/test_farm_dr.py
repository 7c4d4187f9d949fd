"""Per-run domain-randomization ranges in one farm program, on the kinematic env.

Two runs with disjoint pitch and friction ranges: every world of a run draws from that run's
own ranges, at init and at each auto-reset, and the checkpoints and `--resume` carry them.
Every sweep here has the same tiny shapes (2 runs x 4 envs x 16 steps, 5-step episodes, so a
16-step rollout resets every world three times): the module compiles one chunk program.
"""

from __future__ import annotations

import pathlib

import jax
import numpy as np
import pytest

from bottlefarm.train import farm as F
from bottlefarm.train import loop, results, sweep
from tests.sweep_checks import assert_same_state
from tests.toy_env import ReachEnv

ROOT = pathlib.Path(__file__).resolve().parents[1]
PITCH = [[3.0e-4, 4.0e-4], [5.0e-4, 6.0e-4]]  # m/rad, run 0 and run 1
FRICTION = [[0.1, 0.2], [0.4, 0.5]]  # N m
SETS = ["n_runs=2", "ppo.n_envs=4", "ppo.n_steps=16", "ppo.n_epochs=1", "ppo.batch_size=64",
        "env_overrides.max_episode_steps=5", "total_timesteps=128", "chunk_updates=1",
        f"pitch_ranges_m_per_rad={PITCH}", f"friction_ranges_nm={FRICTION}"]


def config(out: pathlib.Path | None = None) -> sweep.SweepConfig:
    return sweep.load_sweep(ROOT / "configs/quick.yaml", SETS + [f"out={out}"] * bool(out))


def assert_in_own_range(info: dict, n_runs: int = 2) -> None:
    """info["pitch"] / ["friction"] [S, E]: run r's worlds inside range r, outside the other."""
    for key, ranges in (("pitch", PITCH), ("friction", FRICTION)):
        values = np.asarray(info[key])
        for run in range(n_runs):
            lo, hi = np.float32(ranges[run][0]), np.float32(ranges[run][1])
            assert np.all((values[run] >= lo) & (values[run] <= hi)), (key, run, values[run])
            o_lo, o_hi = ranges[1 - run]
            assert not np.any((values[run] >= o_lo) & (values[run] <= o_hi)), (key, run)


@pytest.fixture(scope="module")
def dr_farm():
    """The farm, its fresh state and the state after one chunk of one update (on host)."""
    farm = F.build_farm(config())
    state0, failed = farm.init_state()
    state1, failed1, metrics = farm.chunk(state0, failed, 1)
    return dict(farm=farm, state0=F.to_host(state0), state1=F.to_host(state1),
                failed=F.to_host(failed1), metrics=F.to_host(metrics))


def test_each_run_draws_from_its_own_ranges_and_redraws_at_reset(dr_farm):
    s0, s1 = dr_farm["state0"], dr_farm["state1"]
    np.testing.assert_allclose(s0.env_params.pitch_m_per_rad, PITCH, rtol=1e-6)
    np.testing.assert_allclose(s0.env_params.friction_nm, FRICTION, rtol=1e-6)
    assert s0.env_state.info["pitch"].shape == (2, 4)
    assert_in_own_range(s0.env_state.info)
    assert_in_own_range(s1.env_state.info)
    # Every world ended its 5-step episodes within the 16-step rollout: fresh draws.
    for key in ("pitch", "friction"):
        assert not np.any(s1.env_state.info[key] == s0.env_state.info[key]), key
        assert np.unique(s1.env_state.info[key]).size == 8, key  # one draw per world
    assert not dr_farm["failed"].any()
    assert np.isfinite(dr_farm["metrics"]["train/loss"]).all()


def test_reset_with_the_config_ranges_equals_reset_without(dr_farm):
    """The `dr` path draws exactly what the config path draws for the same ranges and keys."""
    env = dr_farm["farm"].env
    keys = jax.random.split(jax.random.PRNGKey(5), 4)
    plain = jax.jit(jax.vmap(env.reset))(keys)
    dr = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, env.dr_params())
    for a, b in zip(jax.tree_util.tree_leaves(plain), jax.tree_util.tree_leaves(dr), strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="pitch_range_m_per_rad"):
        env.dr_params(pitch_range_m_per_rad=(6e-4, 5e-4))


def test_checkpoints_and_resume_carry_per_run_ranges(dr_farm, tmp_path):
    killed, straight = tmp_path / "killed", tmp_path / "straight"
    loop.run_sweep(config(killed), max_chunks=1, show_progress=False)
    loop.run_sweep(config(killed), resume=True, show_progress=False)
    loop.run_sweep(config(straight), show_progress=False)
    assert (killed / "metrics.csv").read_text() == (straight / "metrics.csv").read_text()
    assert_same_state(killed, straight)
    # The loop's first chunk is the fixture's chunk: same program, same inputs.
    m = results.read_metrics(straight / "metrics.csv")
    np.testing.assert_array_equal(m["train/value_loss"][:, 0],
                                  dr_farm["metrics"]["train/value_loss"][:, 0])
    for run in range(2):
        _, meta = results.load_run_checkpoint(straight / f"checkpoints/run_{run:03d}", "params")
        assert meta["dr_ranges"] == {"pitch_range_m_per_rad": PITCH[run],
                                     "friction_range_nm": FRICTION[run]}


def test_per_run_noise_stds_alone_reach_the_runs():
    """A sweep whose runs differ only in their noise stds gives each run its own (the env's
    ranges for the rest)."""
    cfg = sweep.load_sweep(ROOT / "configs/quick.yaml", ["n_runs=2", "action_noise_stds=[0.0, 0.1]",
                                                         "obs_noise_stds=[0.02, 0.0]"])
    _, _, params = F.build_farm(cfg).run_inputs()
    np.testing.assert_allclose(params.action_noise_std, [0.0, 0.1])
    np.testing.assert_allclose(params.obs_noise_std, [0.02, 0.0])
    np.testing.assert_allclose(params.pitch_m_per_rad[0], params.pitch_m_per_rad[1])


def test_per_run_ranges_need_an_env_with_dr_params():
    cfg = sweep.from_dict(dict(n_runs=2, friction_ranges_nm=FRICTION,
                               ppo=dict(n_envs=4, n_steps=16, n_epochs=1, batch_size=64)))
    farm = F.build_farm(cfg, env=ReachEnv())
    with pytest.raises(TypeError, match="ReachEnv has no dr_params.*friction_ranges_nm"):
        farm.init_state()
