"""Resume on the dynamic MJX env: `state.npz` keeps only what the next step reads.

`UnscrewEnv.checkpoint_state` zeroes every `mjx.Data` field outside `STEP_INPUTS` before the
farm writes the state (else a study's whole Data, thousands of worlds, is rewritten every
chunk); a kill after one chunk and a resume must still give bit-identical metrics, TensorBoard
events and state to an uninterrupted run.
"""

from __future__ import annotations

import pathlib

import jax
import numpy as np
import pytest

from bottlefarm.train import farm as F
from bottlefarm.train import loop, results, sweep, tb_log
from tests.sweep_checks import assert_same_state, read_scalars

pytestmark = pytest.mark.slow  # a minute or so of compiles; CI runs the slow tier

ROOT = pathlib.Path(__file__).resolve().parents[1]
SETS = ["n_runs=1", "ppo.n_envs=2", "ppo.n_steps=8", "ppo.n_epochs=1", "ppo.batch_size=16",
        "env_overrides.max_episode_steps=6", "env_overrides.n_substeps=5",
        "total_timesteps=32", "chunk_updates=1"]


def config(out: pathlib.Path) -> sweep.SweepConfig:
    return sweep.load_sweep(ROOT / "configs/paper.yaml", SETS + [f"out={out}"])


def test_dynamic_resume_from_the_compact_state_is_bit_identical(tmp_path):
    killed, straight = tmp_path / "killed", tmp_path / "straight"
    loop.run_sweep(config(killed), max_chunks=1, show_progress=False)
    with np.load(killed / "state.npz") as z:  # the derived Data fields were not stored
        n_zero = sum(k.startswith("zero_") for k in z.files)
        assert n_zero > 20, z.files
    loop.run_sweep(config(killed), resume=True, show_progress=False)
    loop.run_sweep(config(straight), show_progress=False)
    assert (killed / "metrics.csv").read_text() == (straight / "metrics.csv").read_text()
    assert_same_state(killed, straight)
    events = [read_scalars(tb_log.run_folder(f / "tb", 0)) for f in (killed, straight)]
    assert events[0] == events[1] and len(events[0]["train/loss"]) == 2


def test_checkpoint_state_keeps_the_step_inputs(tmp_path):
    farm = F.build_farm(config(tmp_path / "unused"))
    state, _ = farm.init_state()
    host, compact = F.to_host(state), farm.host_state(state)
    d, c = host.env_state.pipeline_state, compact.env_state.pipeline_state
    for field in farm.env.STEP_INPUTS:
        if hasattr(d, field):
            jax.tree_util.tree_map(np.testing.assert_array_equal, getattr(c, field), getattr(d, field))
    assert not np.asarray(c.xpos).any() and np.asarray(d.xpos).any()
    np.testing.assert_array_equal(compact.env_state.obs, host.env_state.obs)
    results.save_state(tmp_path / "state.npz", compact, {"updates_done": np.int64(0)})
    loaded, _ = results.load_state(tmp_path / "state.npz", farm.state_shapes())
    np.testing.assert_array_equal(loaded.env_state.pipeline_state.qpos, d.qpos)
    assert not np.asarray(loaded.env_state.pipeline_state.xpos).any()
