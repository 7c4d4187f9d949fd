"""The farm on the kinematic env, end to end through `bottlefarm train` and `run_sweep`.

Every sweep here has the same shapes (configs/quick.yaml with 4 runs, chunks of 2 updates), so
the whole module compiles one chunk program; the sweeps differ only in per-run inputs.
"""

from __future__ import annotations

import csv
import json
import pathlib

import numpy as np
import pytest

from bottlefarm import cli
from bottlefarm.train import loop, results, sweep, tb_log
from tests.sweep_checks import assert_same_state, read_scalars

ROOT = pathlib.Path(__file__).resolve().parents[1]
SETS = ["n_runs=4", "total_timesteps=6144", "chunk_updates=2"]  # 12 updates = 6 chunks of 2


def config(out: pathlib.Path, *extra: str) -> sweep.SweepConfig:
    return sweep.load_sweep(ROOT / "configs/quick.yaml", [*SETS, f"out={out}", *extra])


def rows(folder: pathlib.Path) -> list[dict]:
    with open(folder / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    """A: 4 healthy runs via the CLI. B: the same, but run 3 diverges (lr 1e30)."""
    base = tmp_path_factory.mktemp("farm")
    a, b = base / "a", base / "b"
    common = ["train", "--config", str(ROOT / "configs/quick.yaml"), "--no-progress"]
    common += [x for s in SETS for x in ("--set", s)]
    assert cli.main([*common, "--out", str(a)]) == 0
    assert cli.main([*common, "--out", str(b),
                     "--set", "learning_rates=[1.0e-3, 1.0e-3, 1.0e-3, 1.0e+30]"]) == 0
    return {"base": base, "a": a, "b": b}


def test_vmapped_training_improves_reward(sweeps):
    a = sweeps["a"]
    m = results.read_metrics(a / "metrics.csv")
    assert m["update"].shape == (4, 12)
    np.testing.assert_array_equal(m["env_steps"][0], 512 * np.arange(1, 13))
    reward = m["rollout/ep_rew_mean"]
    first = reward[:, 1]  # update 1 has no finished episode yet (100-step episodes)
    last = reward[:, -1]
    print("ep_rew_mean update 2 / 12:", first, last)
    assert np.all(first < -250.0), "a random policy stays far from the goal angle"
    assert np.all(last > first + 100.0)
    assert np.all(m["rollout/ep_len_mean"][:, -1] < 90.0)  # episodes end early by success
    assert np.all(m["rollout/success_rate"][:, -1] > 0.3)
    status = json.loads((a / "status.json").read_text())
    assert status["done"] and status["failed_runs"] == [] and status["updates_done"] == 12
    # the resolved config reloads to the same sweep; checkpoints carry the network config
    assert sweep.load_sweep(a / "config.yaml") == config(a)
    params, meta = results.load_run_checkpoint(a / "checkpoints/run_002", "params")
    assert meta["network"]["obs_size"] == 24 and meta["network"]["activation"] == "tanh"
    assert meta["env"] == "unscrew" and meta["env_overrides"] == {"mode": "kinematic"}
    assert meta["env_steps"] == 6144 and meta["sweep"] == "quick" and "dr_ranges" in meta
    assert meta["hparams"] == {k: pytest.approx(v[2]) for k, v in config(a).run_hparams().items()}
    assert set(meta["hparams"]) >= {"gamma", "gae_lambda", "clip_range", "vf_coef", "max_grad_norm"}
    assert params["mlp_extractor"]["policy_net"]["0"]["kernel"].shape == (24, 64)
    _, best = results.load_run_checkpoint(a / "checkpoints/run_002", "best")
    assert best["ep_rew_mean"] >= reward[2, 1::2].max() - 1e-4  # best over chunk ends


def _assert_quickstart_artifacts(summary: dict) -> None:
    """Every artifact of a quickstart run with one full-task run is there and not empty."""
    assert [pathlib.Path(p).name for p in summary["artifacts"]["rrd"]] == ["run_00.rrd"]
    for artifact in ("fig10", "compare", "policy", "table1", "table1_json", "rrd", "fig11", "gap",
                     "summary"):
        paths = summary["artifacts"][artifact]
        assert all(pathlib.Path(p).stat().st_size > 0 for p in (paths if isinstance(paths, list) else [paths]))


@pytest.mark.slow
def test_quickstart_runs_the_whole_chain(sweeps, tmp_path):
    """`bottlefarm quickstart` (the README's main job) trains configs/quick.yaml, here at this
    module's shapes (no new compile) and a small budget, then runs every later step."""
    del sweeps  # asked for only so that this module's programs are compiled before
    out = tmp_path / "qs"
    argv = ["quickstart", "--out", str(out), "--set", "n_runs=4", "--set", "total_timesteps=2048",
            "--set", "chunk_updates=2", "--pipeline-runs", "1", "--gap-runs", "1"]
    assert cli.main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["device"] == "cpu" and summary["config"] == "configs/quick.yaml" and summary["trained_here"]
    assert summary["train"]["runs"] == 4 and summary["train"]["failed_runs"] == []
    assert json.loads((out / "sweep/status.json").read_text())["done"]
    assert summary["artifacts"]["sweep"] == str(out / "sweep") and summary["deployed_run"] in range(4)
    _assert_quickstart_artifacts(summary)
    assert cli.main(argv) == 2  # the folder holds results: refused without --force


@pytest.mark.slow
def test_quickstart_takes_a_trained_sweep(sweeps, tmp_path):
    """`quickstart --sweep` skips training and runs the rest of the chain on that sweep."""
    out = tmp_path / "qs"
    argv = ["quickstart", "--sweep", str(sweeps["a"]), "--out", str(out),
            "--pipeline-runs", "1", "--gap-runs", "1"]
    assert cli.main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["trained_here"] is False and summary["artifacts"]["sweep"] == str(sweeps["a"])
    assert summary["train"]["runs"] == 4 and summary["deployed_run"] in range(4)
    assert not (out / "sweep").exists()
    _assert_quickstart_artifacts(summary)


def test_on_compiled_is_called_once_before_the_first_chunk_lands(tmp_path):
    out = tmp_path / "s"
    landed = []
    loop.run_sweep(config(out), max_chunks=2, show_progress=False,
                   on_compiled=lambda: landed.append((out / "metrics.csv").exists()))
    assert landed == [False]
    assert len(rows(out)) == 4 * 4  # both chunks ran: 4 runs x 2 chunks of 2 updates


def test_diverged_run_is_isolated(sweeps):
    """Run 3 goes non-finite in update 1: marked failed and frozen; runs 0-2 are untouched."""
    rows_a, rows_b = rows(sweeps["a"]), rows(sweeps["b"])
    assert [r for r in rows_b if r["run"] != "3"] == [r for r in rows_a if r["run"] != "3"]
    assert all(r["failed"] == "1" for r in rows_b if r["run"] == "3")
    status = json.loads((sweeps["b"] / "status.json").read_text())
    assert status["failed_runs"] == [3] and status["failed_at_update"] == {"3": 1}
    params, meta = results.load_run_checkpoint(sweeps["b"] / "checkpoints/run_003", "params")
    assert meta["failed"] and all(np.isfinite(v).all() for v in results.flat_params(params).values())
    assert not (sweeps["b"] / "checkpoints/run_003/best.npz").exists()


def test_tensorboard_events_are_the_metrics_under_sb3_tags(sweeps):
    """Each run's tb/run_NNN holds metrics.csv's values (float32) at its env steps, once each."""
    sb3_tags = {"rollout/ep_rew_mean", "rollout/ep_len_mean", "rollout/success_rate",
                "train/approx_kl", "train/loss", "train/policy_gradient_loss", "train/value_loss",
                "train/entropy_loss", "train/clip_fraction", "train/explained_variance",
                "train/learning_rate", "train/std"}
    for folder in (sweeps["a"], sweeps["b"]):
        assert sorted(p.name for p in (folder / "tb").iterdir()) == [f"run_{r:03d}" for r in range(4)]
        for run in range(4):
            want: dict[str, list] = {}
            for r in rows(folder):
                for tag, v in r.items():
                    if r["run"] == str(run) and tag not in tb_log.NOT_IN_TENSORBOARD and np.isfinite(float(v)):
                        want.setdefault(tag, []).append((int(r["env_steps"]), float(np.float32(v))))
            got = read_scalars(tb_log.run_folder(folder / "tb", run))
            assert got == want
            if folder == sweeps["a"]:
                assert set(got) >= sb3_tags and "train/n_updates" not in got
                assert [s for s, _ in got["train/loss"]] == [512 * u for u in range(1, 13)]
    assert read_scalars(tb_log.run_folder(sweeps["b"] / "tb", 3)) == {}  # failed in update 1


def test_resume_is_bit_identical_and_deterministic(sweeps):
    """2 chunks, a kill that leaves a lost chunk's rows, resume 1 chunk == 3 chunks straight."""
    base = sweeps["base"]
    killed, straight = base / "killed", base / "straight"
    loop.run_sweep(config(killed), max_chunks=2, show_progress=False)
    # rows and TensorBoard events of a chunk whose state never landed
    header = rows(killed)[0]
    lost = {**{k: "0.0" for k in header}, "run": "0", "update": "5", "env_steps": "2560", "failed": "0"}
    with open(killed / "metrics.csv", "a", newline="") as f:
        csv.DictWriter(f, fieldnames=list(header)).writerow(lost)
    tb_log.write_rows(killed / "tb", [lost])
    with pytest.raises(loop.ResumeError, match="--resume"):
        loop.run_sweep(config(killed), show_progress=False)
    with pytest.raises(loop.ResumeError, match="config differs"):
        loop.run_sweep(config(killed, "seed=1"), resume=True, show_progress=False)
    loop.run_sweep(config(killed), resume=True, max_chunks=1, show_progress=False)
    loop.run_sweep(config(straight), max_chunks=3, show_progress=False)
    assert rows(killed) == rows(straight)
    assert_same_state(killed, straight)
    for run in range(4):  # the lost chunk's events were dropped, none written twice
        assert read_scalars(tb_log.run_folder(killed / "tb", run)) == \
            read_scalars(tb_log.run_folder(straight / "tb", run))
    # determinism: a separate sweep of the same config gives the same first 6 updates
    assert rows(straight) == [r for r in rows(sweeps["a"]) if int(r["update"]) <= 6]
    other = base / "seed1"
    loop.run_sweep(config(other, "seed=1"), max_chunks=1, show_progress=False)
    loss = [r["train/value_loss"] for r in rows(other)]
    assert loss != [r["train/value_loss"] for r in rows(straight) if int(r["update"]) <= 2]
    # --resume of a finished sweep trains nothing and says so in this call's numbers
    before = rows(sweeps["a"])
    status = loop.run_sweep(config(sweeps["a"]), resume=True, show_progress=False)
    assert status["done"] and status["this_call"]["env_steps"] == 0
    assert rows(sweeps["a"]) == before


def test_plot_and_compare_write_files(sweeps, tmp_path, capsys):
    out = tmp_path / "fig10.png"
    assert cli.main(["plot", "fig10", str(sweeps["a"]), str(sweeps["b"]), "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000
    with open(out.with_suffix(".csv"), newline="") as f:
        curve = list(csv.DictReader(f))
    assert len(curve) == 24 and {r["sweep"] for r in curve} == {"quick [" + str(sweeps["a"]) + "]",
                                                                 "quick [" + str(sweeps["b"]) + "]"}
    b_rows = [r for r in curve if str(sweeps["b"]) in r["sweep"]]
    assert all(r["n_runs"] == "3" for r in b_rows)  # the failed run is left out
    capsys.readouterr()
    cmp_png = tmp_path / "compare.png"
    assert cli.main(["compare", str(sweeps["a"]), str(sweeps["b"]), "--out", str(cmp_png)]) == 0
    text = capsys.readouterr().out
    assert "across sweeps" in text and "best_checkpoint" in text
    assert cmp_png.stat().st_size > 10_000
    def no_nan(constant):
        raise AssertionError(f"compare_summary.json holds {constant}: not strict JSON")
    summary = json.loads((tmp_path / "compare_summary.json").read_text(), parse_constant=no_nan)
    assert [s["failed"] for s in summary] == [0, 1]
    assert summary[0]["best_run"] in range(4) and summary[0]["final_reward_mean"] > -200


@pytest.mark.slow
def test_bench_farm_tiny(sweeps, tmp_path, monkeypatch):
    """`bottlefarm bench farm` at tiny sizes (same farm shapes as above: no new compile). The SB3
    processes leave no log folders behind (SB3's default logger makes one per `learn()` call)."""
    out = tmp_path / "farm.json"
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setenv("TMPDIR", str(tmp))  # the spawned SB3 processes' tempfile.gettempdir()
    assert cli.main(["bench", "farm", "--config", str(ROOT / "configs/quick.yaml"),
                     "--set", "chunk_updates=2", "--runs", "4", "--timesteps", "2048",
                     "--sb3-steps", "64", "--sb3-procs", "2", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    farm, sb3 = result["farm"], result["sb3"]
    assert farm["env_steps"] == 4 * 2048 and farm["n_updates"] == 4 and len(farm["chunk_s"]) == 2
    assert farm["env_steps_per_s"] > 0 and farm["compile_s"] >= 0
    assert 0 < farm["build_s"] < farm["init_s"]
    assert farm["init_program_s"] == pytest.approx(farm["init_s"] - farm["build_s"])
    # The kinematic study steps no physics, so it has no physics floor (tests/test_bench_floor.py
    # checks a dynamic study's), 4 runs x 8 envs wide.
    assert farm["physics_steps"] == 0 and farm["n_substeps"] == 0 and farm["bare_worlds"] == 4 * 8
    assert farm["floor_s"] is None and farm["ratio"] is None and farm["bare_rate_steps_per_s"] is None
    assert [r["env_steps"] for r in sb3["parallel"]["runs"]] == [64, 64]
    assert sb3["alone"]["env_steps_per_s"] > 0
    assert sb3["study_env_steps"] == 4 * 2048 and sb3["ten_million_steps_s_extrapolated"] > 0
    assert not list(tmp.glob("SB3-*"))
