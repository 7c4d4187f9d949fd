"""Deploy: farm checkpoint -> SB3 zip / ONNX (outputs within 1e-5), refusals, SB3 zip -> farm
(weights bit for bit), and the closed loop on the CPU twin."""

import json
import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest

from bottlefarm.deploy import convert, export
from bottlefarm.train import networks, results

ENV = "unscrew"
OVERRIDES = {"mode": "kinematic"}
# Every PPOHParams field, none at its default: the zip's PPO must carry the run's maths.
HPARAMS = {"learning_rate": 3e-4, "gamma": 0.9, "gae_lambda": 0.8, "clip_range": 0.1, "ent_coef": 0.01,
           "vf_coef": 0.4, "max_grad_norm": 0.7}


def _constant_opening_params(seed=0):
    """A small random net whose action is ~(0.4, -0.4): 0.08 rad of relative turn per control step
    (0.4 x 0.1 rad per arm), so it opens the cap in about 40 steps."""
    p = networks.init_params(jax.random.PRNGKey(seed), 24, 2)
    p = jax.tree_util.tree_map(np.asarray, p)
    p["action_net"]["kernel"] = p["action_net"]["kernel"] * 0.01
    p["action_net"]["bias"] = np.array([0.4, -0.4], np.float32)
    p["log_std"] = np.array([-0.5, -0.7], np.float32)
    return p


def _fake_sweep(tmp: pathlib.Path, params, run=0, reward=-10.0, failed=False):
    meta = {
        "network": {"obs_size": 24, "action_size": 2, "hidden_sizes": [64, 64], "activation": "tanh",
                    "log_std": np.asarray(params["log_std"]).tolist(), "action_low": -1.0, "action_high": 1.0},
        "env": ENV, "env_overrides": OVERRIDES, "dr_ranges": {"pitch_m_per_rad": [4e-4, 4e-4]},
        "sweep": "fake", "run": run, "seed": 0, "hparams": HPARAMS,
        "n_updates": 3, "env_steps": 6144, "ep_rew_mean": reward, "failed": failed,
    }
    folder = tmp / "checkpoints" / f"run_{run:03d}"
    results.write_run_checkpoint(folder, "params", params, meta)
    return folder


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    _fake_sweep(tmp, _constant_opening_params(0), run=0, reward=-30.0)
    _fake_sweep(tmp, _constant_opening_params(1), run=1, reward=-5.0)
    bad = _constant_opening_params(2)
    bad["log_std"] = np.array([np.nan, 0.0], np.float32)
    _fake_sweep(tmp, bad, run=2, reward=0.0, failed=True)
    return tmp


@pytest.fixture(scope="module")
def deployed(sweep, tmp_path_factory):
    out = tmp_path_factory.mktemp("zip") / "policy.zip"
    info = export.deploy_run(sweep, out)
    return out, info


def test_best_run_selected_and_verified(deployed):
    out, info = deployed
    assert info["run"] == 1  # best finite, non-failed reward
    d = info["verification_max_abs_diff"]
    assert d["n_observations"] > 10_000
    assert d["action"] < 1e-5 and d["value"] < 1e-5 and d["log_std"] < 1e-5
    from stable_baselines3 import PPO

    model = PPO.load(out)
    assert model.gamma == 0.9 and model.gae_lambda == 0.8 and model.ent_coef == 0.01
    assert model.vf_coef == 0.4 and model.max_grad_norm == 0.7 and model.clip_range(1.0) == 0.1
    assert model.learning_rate == 3e-4


def test_sb3_fallbacks_are_the_farms_defaults():
    """A checkpoint without `hparams` deploys with the farm's PPO defaults, for every traced field."""
    import dataclasses

    from bottlefarm.train.config import PPOConfig, PPOHParams

    assert set(convert._FARM_DEFAULTS) == {f.name for f in dataclasses.fields(PPOHParams)} == set(HPARAMS)
    assert convert._FARM_DEFAULTS == {k: getattr(PPOConfig(), k) for k in convert._FARM_DEFAULTS}


@pytest.mark.slow
def test_zip_loads_without_the_project(deployed, sweep):
    out, info = deployed
    obs = np.random.default_rng(0).uniform(-1, 1, (50, 24)).astype(np.float32)
    code = (
        "import sys, json, numpy as np; from stable_baselines3 import PPO; "
        f"m = PPO.load({str(out)!r}); "
        "assert m.observation_space.shape == (24,) and m.action_space.shape == (2,); "
        "assert float(m.action_space.low.min()) == -1.0 and float(m.action_space.high.max()) == 1.0; "
        f"obs = np.load({str(sweep / 'obs.npy')!r}); a, _ = m.predict(obs, deterministic=True); "
        f"np.save({str(sweep / 'act.npy')!r}, a); "
        "bad = [k for k in sys.modules if k.split('.')[0] == 'jax' or k.startswith(("
        "'bottlefarm.train', 'bottlefarm.deploy', 'bottlefarm.mjx_env', 'bottlefarm.assets'))]; "
        "assert not bad, bad"
    )
    np.save(sweep / "obs.npy", obs)
    subprocess.run([sys.executable, "-c", code], check=True, cwd="/")
    params, _ = results.load_run_checkpoint(sweep / "checkpoints" / "run_001")
    want = np.clip(np.asarray(networks.policy_mean(params, obs)), -1, 1)
    np.testing.assert_allclose(np.load(sweep / "act.npy"), want, atol=1e-5)
    meta = convert.read_metadata(out)
    assert meta["sweep"] == "fake" and meta["run"] == 1 and meta["env_steps"] == 6144
    assert meta["checkpoint_sha256"] == convert.file_sha256(sweep / "checkpoints" / "run_001" / "params.npz")
    assert meta["dr_ranges"] and meta["network"]["hidden_sizes"] == [64, 64]
    assert "sweep_config" in meta  # None for this hand-made sweep without config.yaml


def test_refusals_write_nothing(sweep, tmp_path):
    out = tmp_path / "p.zip"
    with pytest.raises(convert.CheckpointError, match="non-finite"):
        export.deploy_run(sweep, out, run=2)
    with pytest.raises(convert.CheckpointError, match="run 7 not found"):
        export.deploy_run(sweep, out, run=7)
    # Network config that does not match the params.
    bad = tmp_path / "bad"
    folder = _fake_sweep(bad, _constant_opening_params(0))
    meta = json.loads((folder / "params.json").read_text())
    meta["network"]["hidden_sizes"] = [32, 32]
    (folder / "params.json").write_text(json.dumps(meta))
    with pytest.raises(convert.CheckpointError, match="shape"):
        export.deploy_run(bad, out)
    # Corrupt and missing files.
    (folder / "params.npz").write_bytes(b"not a zip")
    with pytest.raises(convert.CheckpointError, match="corrupt"):
        export.deploy_run(bad, out)
    (folder / "params.npz").unlink()
    with pytest.raises(convert.CheckpointError, match="missing"):
        export.deploy_run(bad, out)
    with pytest.raises(convert.CheckpointError, match="nothing does not exist"):
        export.deploy_run(tmp_path / "nothing", out)
    (tmp_path / "empty").mkdir()
    with pytest.raises(convert.CheckpointError, match="no checkpoints"):
        export.deploy_run(tmp_path / "empty", out)
    assert not out.exists() and not list(tmp_path.glob("**/*.zip"))


def test_import_roundtrip(deployed, tmp_path):
    out, _ = deployed
    folder = export.import_zip(out, tmp_path / "imported")
    params, meta = results.load_run_checkpoint(folder)
    assert meta["env"] == ENV and meta["imported_from"].endswith("policy.zip")
    assert meta["hparams"] == pytest.approx(HPARAMS)  # the zip's PPO maths, back in the checkpoint
    with pytest.raises(convert.CheckpointError, match="already holds checkpoints"):
        export.import_zip(out, tmp_path / "imported")  # an import never replaces a sweep's run 0
    again = export.deploy_run(tmp_path / "imported", tmp_path / "again.zip")
    assert again["verification_max_abs_diff"]["action"] < 1e-5
    sd_a = convert.sb3_state_dict(__import__("stable_baselines3").PPO.load(out))
    sd_b = convert.sb3_state_dict(__import__("stable_baselines3").PPO.load(tmp_path / "again.zip"))
    for k in sd_a:
        np.testing.assert_array_equal(sd_a[k], sd_b[k])


def test_import_refuses_other_architectures(tmp_path):
    import torch
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", convert._SpacesOnlyEnv(24, 2, -1, 1), policy_kwargs={"activation_fn": torch.nn.ReLU})
    model.save(tmp_path / "relu.zip")
    with pytest.raises(convert.CheckpointError, match="activation"):
        export.import_zip(tmp_path / "relu.zip", tmp_path / "out")
    with pytest.raises(convert.CheckpointError, match="not found"):
        export.import_zip(tmp_path / "missing.zip", tmp_path / "out")


def test_onnx_export_matches(sweep, tmp_path):
    from bottlefarm.deploy import onnx_export

    info = export.deploy_run(sweep, tmp_path / "policy.onnx", fmt="onnx", n_verify=2000)
    assert info["onnx_max_abs_diff"]["action"] < 1e-5 and info["onnx_max_abs_diff"]["value"] < 1e-5
    meta = onnx_export.load_metadata(tmp_path / "policy.onnx")
    assert meta["run"] == 1 and meta["onnx_max_abs_diff"] == info["onnx_max_abs_diff"]  # the file records its check


def test_deploy_cli_reports_the_onnx_check(sweep, tmp_path, capsys):
    """`bottlefarm deploy --format onnx` says the file itself was checked, not only torch."""
    from bottlefarm import cli

    assert cli.main(["deploy", str(sweep), "--run", "1", "--format", "onnx",
                     "--out", str(tmp_path / "p.onnx")]) == 0
    printed = capsys.readouterr().out
    assert "max |JAX - torch|" in printed and "checked with onnxruntime: max |ONNX - torch|" in printed


def test_closed_loop_cpu_twin_at_least_mjx(deployed, sweep, kin_env):
    from stable_baselines3 import PPO

    from bottlefarm.deploy import closed_loop
    from tests.conftest import BATCH

    out, _ = deployed
    params, _ = results.load_run_checkpoint(sweep / "checkpoints" / "run_001")
    batched = (kin_env.env, kin_env.reset, kin_env.step, BATCH)
    r = closed_loop.compare(PPO.load(out), params, ENV, OVERRIDES, n_episodes=20, batched=batched)
    assert r["mjx_successes"] >= 15  # the policy really opens the cap
    assert r["cpu_at_least_mjx"], r


def test_equivalence_is_relative_for_large_values_and_absolute_near_zero():
    from bottlefarm.deploy import verify

    ok = verify.max_differences({"value": np.array([-40.0]), "action": np.array([0.5])},
                                {"value": np.array([-40.0 + 1.5e-5]), "action": np.array([0.5 + 5e-6])})
    verify.assert_equivalent(ok, "float32 rounding")
    bad = verify.max_differences({"value": np.array([-40.0]), "action": np.array([0.5])},
                                 {"value": np.array([-40.01]), "action": np.array([0.5])})
    with pytest.raises(AssertionError, match="value"):
        verify.assert_equivalent(bad, "a wrong conversion")
