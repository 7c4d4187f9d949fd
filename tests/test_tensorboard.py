"""`train.tb_log`: metrics.csv rows as TensorBoard scalars under SB3's tags, one folder per run."""

from __future__ import annotations

import csv

import numpy as np

from bottlefarm.train import results, tb_log
from tests.sweep_checks import read_scalars


def chunk_rows(first_update: int, n: int, failed_at=(-1, 2)):
    """`results.metric_rows` of a 2-run chunk of n updates (run 1 fails at update 2)."""
    updates = first_update + 1 + np.arange(n)
    metrics = {
        "time/total_timesteps": np.stack([512 * updates] * 2),
        "rollout/ep_rew_mean": np.stack([np.where(updates > 1, -300.0 + 10 * updates, np.nan),
                                         -250.0 - updates]),
        "rollout/success_rate": np.full((2, n), np.nan),  # an env without info["success"]
        "train/approx_kl": np.stack([0.01 * updates, 0.02 * updates]),
        "train/n_updates": np.stack([10 * updates] * 2),
    }
    return list(results.metric_rows(metrics, first_update, np.asarray(failed_at)))


def test_rows_become_sb3_tags_at_env_steps(tmp_path):
    tb = tmp_path / "tb"
    rows = chunk_rows(0, 3) + chunk_rows(3, 3)
    tb_log.write_rows(tb, chunk_rows(0, 3))
    tb_log.write_rows(tb, chunk_rows(3, 3))
    assert sorted(p.name for p in tb.iterdir()) == ["run_000", "run_001"]
    run0 = read_scalars(tb / "run_000")
    # SB3 keeps time/total_timesteps and train/n_updates out of TensorBoard; NaN is no value
    assert sorted(run0) == ["rollout/ep_rew_mean", "train/approx_kl"]
    want = [(int(r["env_steps"]), float(np.float32(r["rollout/ep_rew_mean"])))
            for r in rows if r["run"] == 0 and r["update"] > 1]
    assert run0["rollout/ep_rew_mean"] == want
    assert [s for s, _ in run0["train/approx_kl"]] == [512 * u for u in range(1, 7)]
    run1 = read_scalars(tb / "run_001")  # failed from update 2: only update 1 is logged
    assert run1["train/approx_kl"] == [(512, float(np.float32(0.02)))]


def test_resume_drops_the_lost_chunk_and_backfills_old_sweeps(tmp_path):
    tb = tmp_path / "tb"
    for first in (0, 3, 6):
        tb_log.write_rows(tb, chunk_rows(first, 3))
    tb_log.rebuild(tmp_path, 6)  # state.npz says 6 updates: the third chunk never landed
    tb_log.write_rows(tb, chunk_rows(6, 3))  # the resumed run writes it again
    steps = [s for s, _ in read_scalars(tb / "run_000")["train/approx_kl"]]
    assert steps == [512 * u for u in range(1, 10)]  # each update once
    # a sweep folder from before TensorBoard logging: tb/ comes from metrics.csv
    old = tmp_path / "old"
    old.mkdir()
    results.append_metrics(old / "metrics.csv", chunk_rows(0, 3) + chunk_rows(3, 3))
    tb_log.rebuild(old, 3)
    with open(old / "metrics.csv", newline="") as f:
        kl = [(int(r["env_steps"]), float(np.float32(r["train/approx_kl"])))
              for r in csv.DictReader(f) if r["run"] == "0" and int(r["update"]) <= 3]
    assert read_scalars(old / "tb" / "run_000")["train/approx_kl"] == kl


def test_tensorboardx_import_leaves_unused_modules_out():
    """tb_log.tensorboardx() imports tensorboardX without torch, boto3 or google-cloud-storage."""
    import subprocess
    import sys

    code = ("import sys; from bottlefarm.train import tb_log; tb_log.tensorboardx(); "
            "print(sorted(m for m in tb_log.UNUSED_BY_TENSORBOARDX if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stderr
