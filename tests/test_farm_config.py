"""Sweep configs: defaults, YAML + --set overrides, and errors that name the key, before JAX."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import pytest

from bottlefarm.train import loop, sweep
from bottlefarm.train.sweep import SweepConfigError

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["paper", "paper_no_dr", "quick"])
def test_shipped_configs_load_and_round_trip(name, tmp_path):
    cfg = sweep.load_sweep(ROOT / f"configs/{name}.yaml")
    assert cfg.name == name
    sweep.save_resolved(cfg, tmp_path / "config.yaml")
    assert sweep.load_sweep(tmp_path / "config.yaml") == cfg
    if name.startswith("paper"):
        assert (cfg.n_runs, cfg.total_timesteps, cfg.ppo.learning_rate, cfg.ppo.gamma) == (
            100, 100_000, 1e-3, 0.99)
        assert cfg.ppo.samples_per_update == 2048 and cfg.n_updates == 49 and cfg.n_chunks == 7


def test_shipped_configs_resolve_from_any_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    quick = sweep.load_sweep(ROOT / "configs/quick.yaml")
    for given in ("configs/quick.yaml", "quick.yaml", "quick"):
        assert sweep.resolve_config(given) == ROOT / "configs/quick.yaml"
        assert sweep.load_sweep(given) == quick
    (tmp_path / "quick.yaml").write_text("name: mine\nn_runs: 3\n")  # a file of the name wins
    assert sweep.load_sweep("quick.yaml").name == "mine"
    assert sweep.load_sweep("quick").name == "quick"
    assert set(sweep.shipped_configs()) >= {"quick", "paper", "paper_nominal", "paper_full_dr"}
    for bad in ("quik", "other/quick.yaml", tmp_path / "none.yaml"):
        with pytest.raises(SweepConfigError, match=r"does not exist; name a YAML file or a shipped config \(paper,"):
            sweep.resolve_config(bad)


def test_paper_dr_ranges():
    cfg = sweep.load_sweep(ROOT / "configs/paper.yaml")
    pitch = sweep.dr_ranges(cfg)["pitch_range_m_per_rad"]
    assert cfg.env == "unscrew_thread"
    assert pitch == pytest.approx([0.002 / (2 * 3.14159265), 0.0035 / (2 * 3.14159265)], rel=1e-4)
    assert sweep.dr_ranges(cfg)["friction_range_nm"] == [0.1, 0.6]


def test_set_overrides_nested_keys_and_lists():
    cfg = sweep.load_sweep(ROOT / "configs/quick.yaml",
                           ["n_runs=2", "ppo.n_envs=4", "learning_rates=[1.0e-3, 3.0e-4]",
                            "env_overrides.max_episode_steps=50"])
    assert cfg.n_runs == 2 and cfg.ppo.n_envs == 4 and cfg.ppo.n_steps == 64
    assert cfg.learning_rates == (1e-3, 3e-4)
    assert cfg.env_overrides == {"mode": "kinematic", "max_episode_steps": 50}
    hp = cfg.run_hparams()  # every traced field, the per-run ones from their lists
    assert hp["learning_rate"] == [1e-3, 3e-4] and hp["ent_coef"] == [0.0, 0.0]
    assert hp["gamma"] == [0.99, 0.99] and hp["gae_lambda"] == [0.95, 0.95] and len(hp) == 7
    assert cfg.out_dir == pathlib.Path("results/quick")


def test_per_run_dr_ranges_resolve_per_run(tmp_path):
    pitch = "pitch_ranges_m_per_rad=[[3.0e-4, 4.0e-4], [5.0e-4, 6.0e-4]]"
    cfg = sweep.load_sweep(ROOT / "configs/paper.yaml", ["n_runs=2", pitch])
    assert cfg.pitch_ranges_m_per_rad == ((3e-4, 4e-4), (5e-4, 6e-4))
    # Run 1's own pitch range; friction, not set per run, stays the env's [0.1, 0.6].
    assert sweep.dr_ranges(cfg, 1) == {"pitch_range_m_per_rad": [5e-4, 6e-4],
                                       "friction_range_nm": [0.1, 0.6]}
    assert sweep.dr_ranges(cfg)["pitch_range_m_per_rad"] == pytest.approx([3.1831e-4, 5.5704e-4])
    assert sweep.run_dr_ranges(cfg) == [
        {"pitch_range_m_per_rad": (3e-4, 4e-4), "friction_range_nm": (0.1, 0.6)},
        {"pitch_range_m_per_rad": (5e-4, 6e-4), "friction_range_nm": (0.1, 0.6)}]
    assert sweep.run_dr_ranges(sweep.load_sweep(ROOT / "configs/paper.yaml")) is None
    sweep.save_resolved(cfg, tmp_path / "config.yaml")
    assert sweep.load_sweep(tmp_path / "config.yaml") == cfg


def test_exponent_floats_without_a_dot_read_as_floats(tmp_path):
    # PyYAML (YAML 1.1) reads 3e-4 as the string '3e-4'; configs and --set read it as a float.
    path = tmp_path / "s.yaml"
    path.write_text("name: s\nppo:\n  learning_rate: 1e-3\n")
    cfg = sweep.load_sweep(path, ["ppo.ent_coef=5E-3", "learning_rates=[3e-4]", "n_runs=1"])
    assert cfg.ppo.learning_rate == 1e-3 and cfg.ppo.ent_coef == 5e-3
    assert cfg.learning_rates == (3e-4,)
    assert sweep.load_sweep(path, ["name=1e3x"]).name == "1e3x"  # not a number: stays a string


# The config errors by key (unknown keys, types, ranges, per-run lists, YAML syntax, missing files)
# are rows of tests/test_refusals.py's table, run through `bottlefarm train` there.


def test_config_errors_are_user_errors_and_value_errors():
    from bottlefarm.common.errors import UserError

    with pytest.raises(SweepConfigError, match="'n_runs': must be >= 1") as e:
        sweep.load_sweep(ROOT / "configs/quick.yaml", ["n_runs=0"])
    assert isinstance(e.value, UserError) and isinstance(e.value, ValueError)


def test_cli_rejects_bad_config_before_any_env_or_compile():
    code = (
        "import sys; from bottlefarm import cli\n"
        "rc = cli.main(['train', '--config', 'configs/quick.yaml', '--set', 'n_runs=-2'])\n"
        "print(rc, 'bottlefarm.mjx_env.unscrew' in sys.modules, 'bottlefarm.train.farm' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert out.stdout.split() == ["2", "False", "False"], out.stdout + out.stderr
    assert "'n_runs': must be >= 1" in out.stderr


def test_train_package_and_keyvalue_import_without_jax():
    code = ("import sys; import bottlefarm.train, bottlefarm.train.keyvalue\n"
            "print('jax' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert out.stdout.split() == ["False"], out.stdout + out.stderr


def test_resume_and_overwrite_guards(tmp_path):
    cfg = sweep.load_sweep(ROOT / "configs/quick.yaml", [f"out={tmp_path / 'x'}"])
    with pytest.raises(loop.ResumeError, match="no .*state.npz"):
        loop.run_sweep(cfg, resume=True)
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "metrics.csv").write_text("run\n")
    with pytest.raises(loop.ResumeError, match="already holds a sweep"):
        loop.run_sweep(cfg)


def test_to_dict_is_plain_yaml():
    d = sweep.load_sweep(ROOT / "configs/paper.yaml").to_dict()
    json.dumps(d)  # only plain types
    assert d["ppo"]["hidden_sizes"] == [64, 64]
    assert d["env_overrides"]["friction_range_nm"] == [0.1, 0.6]


def test_per_run_actuation_dr_resolves_per_run_and_is_checked():
    sets = ["n_runs=2", "grip_torque_ranges_nm=[[0.3, 1.0], [1.0, 2.0]]",
            "servo_kp_scale_ranges=[[0.5, 1.0], [1.0, 1.5]]", "latency_steps_ranges=[[0, 1], [2, 2]]",
            "action_noise_stds=[0.0, 0.05]", "obs_noise_stds=[0.002, 0.0]"]
    cfg = sweep.load_sweep(ROOT / "configs/paper.yaml", sets)
    assert cfg.latency_steps_ranges == ((0, 1), (2, 2)) and cfg.action_noise_stds == (0.0, 0.05)
    run1 = sweep.run_dr_ranges(cfg)[1]
    assert run1 == {"pitch_range_m_per_rad": run1["pitch_range_m_per_rad"], "friction_range_nm": (0.1, 0.6),
                    "grip_torque_range_nm": (1.0, 2.0), "servo_kp_scale_range": (1.0, 1.5),
                    "latency_steps_range": (2, 2), "action_noise_std": 0.05, "obs_noise": 0.0}
    # Per-run noise stds alone (no per-run range) reach the runs too.
    noise_only = sweep.load_sweep(ROOT / "configs/paper.yaml", ["n_runs=2", "obs_noise_stds=[0.0, 0.01]"])
    assert [r["obs_noise"] for r in sweep.run_dr_ranges(noise_only)] == [0.0, 0.01]
    assert "action_noise_std" not in sweep.run_dr_ranges(noise_only)[0]  # the env's own
    # The env randomizes the servos over the runs' union, so every run's own range reaches it.
    assert sweep.task_overrides(cfg)["servo_kp_scale_range"] == (0.5, 1.5)
    assert "servo_kp_scale_range" not in sweep.task_overrides(sweep.load_sweep(ROOT / "configs/paper.yaml"))
    for bad, match in ((["n_runs=1", "latency_steps_ranges=[[0, 3]]"], "'latency_steps_ranges': run 0: .*<= 2"),
                       (["n_runs=1", "servo_kp_scale_ranges=[[0.5, 20.0]]"], "'servo_kp_scale_ranges': run 0"),
                       (["n_runs=1", "grip_torque_ranges_nm=[[0.0, 1.0]]"], "'grip_torque_ranges_nm': run 0: low"),
                       (["n_runs=2", "action_noise_stds=[0.1]"], "'action_noise_stds': needs one value per run"),
                       (["n_runs=1", "obs_noise_stds=[-0.1]"], "'obs_noise_stds': run 0: expected a finite")):
        with pytest.raises(sweep.SweepConfigError, match=match):
            sweep.load_sweep(ROOT / "configs/paper.yaml", bad)
