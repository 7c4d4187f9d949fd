"""The farm's program cache (`train.cache`): keyed by code, scene, config, versions and devices;
a sweep trains to the same bits with it off, on a miss and on a hit."""

from __future__ import annotations

import dataclasses
import pathlib
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bottlefarm import mjx_env
from bottlefarm.train import cache, loop, results, sweep
from bottlefarm.train import farm as F
from tests.sweep_checks import assert_same_state

ROOT = pathlib.Path(__file__).resolve().parents[1]
SETS = ["n_runs=4", "total_timesteps=1024", "chunk_updates=2"]  # the farm tests' shapes: 2 updates


def config(out: pathlib.Path, *extra: str) -> sweep.SweepConfig:
    return sweep.load_sweep(ROOT / "configs/quick.yaml", [*SETS, f"out={out}", *extra])


def probe(folder: pathlib.Path, parts: dict) -> str:
    """'hit' or 'miss': a small program looked up under the key of `parts`."""
    programs = cache.ProgramCache(folder, cache.program_key(parts))
    fn = programs.jitted("probe", lambda x: {"y": x * 2.0}, (jnp.ones(3),), "cpu")
    np.testing.assert_array_equal(fn(jnp.arange(3.0))["y"], [0.0, 2.0, 4.0])
    assert len(programs.hits + programs.misses) == 1
    return "hit" if programs.hits else "miss"


@dataclasses.dataclass
class FakeDevice:
    platform: str
    device_kind: str


def test_each_key_part_invalidates(tmp_path, monkeypatch):
    """The farm's key parts: unchanged is a hit; a source file's content, a config value that
    shapes the programs, a version, the device kind, the scene, the slot count, per-run env
    params and the env's overrides each give a miss."""
    env = mjx_env.make("unscrew", mode="kinematic")
    devices = jax.devices()
    cfg = config(tmp_path / "out")
    folder = tmp_path / "programs"
    monkeypatch.setattr(cache, "ROOT", tmp_path / "src")
    for name in cache.SOURCE_FOLDERS:
        shutil.copytree(ROOT / name, tmp_path / "src" / name, ignore=shutil.ignore_patterns("__pycache__"))

    def parts(c=cfg, devs=devices):
        return F.program_key_parts(c, env, 4, devs)

    assert probe(folder, parts()) == "miss"
    assert probe(folder, parts()) == "hit"
    ppo_file = tmp_path / "src" / "train" / "ppo.py"
    original = ppo_file.read_text()
    ppo_file.write_text(original + "\n# another line\n")
    assert probe(folder, parts()) == "miss"
    ppo_file.write_text(original)
    assert probe(folder, parts()) == "hit"
    assert probe(folder, parts(config(tmp_path / "out", "ppo.n_steps=32"))) == "miss"
    assert probe(folder, parts(config(tmp_path / "out", "out=elsewhere"))) == "hit"  # not a program's shape
    real = cache.versions()
    monkeypatch.setattr(cache, "versions", lambda: {**real, "jax": real["jax"] + ".post1"})
    assert probe(folder, parts()) == "miss"
    monkeypatch.setattr(cache, "versions", lambda: real)
    fake = [FakeDevice(d.platform, d.device_kind + " (another)") for d in devices]
    assert probe(folder, parts(devs=fake)) == "miss"
    assert probe(folder, parts()) == "hit"
    # The scene itself (another model under the same sweep fields), the slot count, per-run env
    # params and the env's overrides.
    other_scene = mjx_env.make("unscrew", mode="kinematic", timestep_s=0.005)
    assert probe(folder, F.program_key_parts(cfg, other_scene, 4, devices)) == "miss"
    assert probe(folder, F.program_key_parts(cfg, env, 8, devices)) == "miss"
    assert probe(folder, parts(config(tmp_path / "out", "action_noise_stds=[0, 0, 0, 0.01]"))) == "miss"
    assert probe(folder, parts(config(tmp_path / "out", "env_overrides.k_f_m_per_n=-1.0e-4"))) == "miss"
    assert probe(folder, parts()) == "hit"


def test_cache_folder_switch(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.ENV_VAR, "off")
    assert cache.cache_folder() is None
    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path / "p"))
    assert cache.cache_folder() == tmp_path / "p"
    monkeypatch.delenv(cache.ENV_VAR)
    before = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", str(tmp_path / "jax"))
    try:
        assert cache.cache_folder() == tmp_path / "jax_programs"  # beside JAX's cache
        jax.config.update("jax_compilation_cache_dir", None)
        assert cache.cache_folder() is None  # JAX's cache off, the variable unset
    finally:
        jax.config.update("jax_compilation_cache_dir", before)


@pytest.mark.slow
def test_sweep_bit_identical_off_miss_hit(tmp_path, monkeypatch):
    """Metrics and state of a sweep trained with the cache off, on a miss (export) and on a
    hit (programs read back from the folder in a fresh farm) are equal bit for bit."""
    monkeypatch.setattr(F, "_CACHE", {})
    monkeypatch.setenv(cache.ENV_VAR, "off")
    loop.run_sweep(config(tmp_path / "off"), show_progress=False)
    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path / "programs"))
    used = []
    for label in ("miss", "hit"):
        monkeypatch.setattr(F, "_CACHE", {})  # a fresh farm: the hit reads the folder
        loop.run_sweep(config(tmp_path / label), show_progress=False)
        (farm,) = F._CACHE.values()
        used.append((sorted(farm.programs.hits), sorted(farm.programs.misses)))
    assert used == [([], ["collect", "init", "learn"]), (["collect", "init", "learn"], [])]
    off = results.read_metrics(tmp_path / "off" / "metrics.csv")
    for label in ("miss", "hit"):
        other = results.read_metrics(tmp_path / label / "metrics.csv")
        assert sorted(other) == sorted(off)
        for key, value in off.items():
            np.testing.assert_array_equal(other[key], value, err_msg=f"{label}: {key}")
        assert_same_state(tmp_path / "off", tmp_path / label)


SHARDED = r"""
import dataclasses, sys
import jax, numpy as np
from tests.toy_env import ReachEnv
from bottlefarm.train import cache, farm as F, sweep

assert len(jax.devices()) == 2, jax.devices()
cfg = sweep.from_dict(dict(n_runs=3, total_timesteps=1024, chunk_updates=2,
                           ppo=dict(n_envs=4, n_steps=32, n_epochs=2, batch_size=64)))
plain = F.build_farm(cfg, env=ReachEnv())
out = {}
for label in ("off", "miss", "hit"):
    programs = None if label == "off" else cache.ProgramCache(sys.argv[1], "key")
    farm = dataclasses.replace(plain, programs=programs, compiled={}, compiled_init={})
    state, failed = farm.init_state()
    state, failed, metrics = farm.chunk(state, failed, 2)
    assert len(jax.tree_util.tree_leaves(state.params)[0].sharding.device_set) == 2
    out[label] = F.to_host((state, metrics), cfg.n_runs)
    if programs is not None:
        assert sorted(programs.misses if label == "miss" else programs.hits) == ["collect", "init", "learn"]
for label in ("miss", "hit"):
    for a, b in zip(jax.tree_util.tree_leaves(out["off"]), jax.tree_util.tree_leaves(out[label]), strict=True):
        np.testing.assert_array_equal(a, b)
print("SHARDED-OK")
"""


@pytest.mark.slow
def test_exported_programs_serve_a_sharded_farm(tmp_path):
    """The runs axis over 2 CPU devices (toy env): exported programs keep the farm's sharding
    and train to the bits of the farm's own jits, on a miss and on a hit."""
    import os
    import subprocess
    import sys

    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2 "
                        "--xla_cpu_enable_concurrency_optimized_scheduler=false").strip()
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(ROOT / "tests"), env.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", SHARDED, str(tmp_path / "programs")], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=300)
    assert "SHARDED-OK" in out.stdout, out.stdout[-3000:] + out.stderr[-6000:]
