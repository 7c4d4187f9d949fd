"""Fig. 10 and compare on synthetic metrics.csv files (no training)."""

from __future__ import annotations

import csv
import pathlib

import numpy as np
import pytest

from bottlefarm.train import plots, results

UPDATES = 6


def write_sweep(folder: pathlib.Path, rewards, lengths, episodes=None, failed_at=(), window=None):
    """A results folder: metrics.csv of len(rewards) runs x UPDATES updates at 512 steps each
    (`episodes`: the time/episodes column, absent when None), config.yaml when `window`."""
    folder.mkdir(parents=True)
    rows = []
    for run, (rew, length) in enumerate(zip(rewards, lengths, strict=True)):
        for j in range(UPDATES):
            failed = run in failed_at and j >= 2
            row = {"run": run, "update": j + 1, "env_steps": 512 * (j + 1), "failed": int(failed),
                   plots.LENGTH: "nan" if failed else repr(float(length[j])),
                   plots.REWARD: "nan" if failed else repr(float(rew[j])),
                   plots.SUCCESS: "nan"}
            if episodes is not None:
                row[plots.EPISODES] = "nan" if failed else repr(float(episodes[run][j]))
            rows.append(row)
    results.append_metrics(folder / "metrics.csv", rows)
    if window is not None:
        (folder / "config.yaml").write_text(f"name: {folder.name}\nppo:\n  stats_window: {window}\n")
    return folder


def curve_rows(path: pathlib.Path) -> list[dict]:
    with open(path.with_suffix(".csv"), newline="") as f:
        return list(csv.DictReader(f))


def test_fig10_starts_where_every_window_holds_its_episodes(tmp_path):
    """Early updates average the few short episodes that ended: their values (47, 98) are not
    the 100-episode means the curve shows from update 4 on, where both runs have 100 episodes."""
    rewards = [[-50, -10, -200, -150, -120, -100], [-60, -20, -220, -170, -130, -90]]
    lengths = [[47, 98, 90, 80, 70, 60], [47, 98, 92, 82, 72, 62]]
    episodes = [[3, 40, 100, 150, 200, 260], [2, 35, 99, 140, 190, 250]]
    a = write_sweep(tmp_path / "a", rewards, lengths, episodes)
    out = tmp_path / "fig10.png"
    plots.fig10([a], out)
    rows = curve_rows(out)
    assert [int(r["window_full"]) for r in rows] == [0, 0, 0, 1, 1, 1]
    assert all(np.isnan(float(r["rew_mean"])) for r in rows[:3])
    np.testing.assert_allclose([float(r["rew_mean"]) for r in rows[3:]], [-160.0, -125.0, -95.0])
    np.testing.assert_allclose([float(r["len_std"]) for r in rows[3:]], [1.0, 1.0, 1.0])
    # a window of 50 (config.yaml's ppo.stats_window) is full one update earlier
    b = write_sweep(tmp_path / "b", rewards, lengths, episodes, window=50)
    plots.fig10([b], tmp_path / "fig10b.png")
    assert [int(r["window_full"]) for r in curve_rows(tmp_path / "fig10b.png")] == [0, 0, 1, 1, 1, 1]


def test_fig10_without_an_episode_count_leaves_out_provably_partial_windows(tmp_path):
    """Without time/episodes: 100 episodes of mean length L take 100 L env steps, so an update
    with fewer steps cannot have a full window (512 u < 100 L until update 5 at L = 90, 80)."""
    lengths = [[47, 98, 95, 90, 8, 7], [47, 98, 95, 80, 6, 5]]
    a = write_sweep(tmp_path / "a", [[1.0] * UPDATES] * 2, lengths)
    plots.fig10([a], tmp_path / "fig10.png")
    assert [int(r["window_full"]) for r in curve_rows(tmp_path / "fig10.png")] == [0, 0, 0, 0, 1, 1]


def test_fig10_leaves_failed_runs_out_of_the_curves(tmp_path):
    episodes = [[100] * UPDATES] * 2
    a = write_sweep(tmp_path / "a", [[1.0] * UPDATES, [5.0] * UPDATES], [[10] * UPDATES] * 2,
                    episodes, failed_at=(1,))
    plots.fig10([a], tmp_path / "fig10.png")
    rows = curve_rows(tmp_path / "fig10.png")
    assert {r["n_runs"] for r in rows} == {"1"} and {r["rew_mean"] for r in rows} == {"1.0"}


def test_compare_shows_failed_and_unconverged_runs(tmp_path):
    """Run 1 never finishes an episode (no reward to converge to), run 2 fails at update 3."""
    flat = [-100.0] * UPDATES
    a = write_sweep(tmp_path / "a", [flat, [np.nan] * UPDATES, flat], [[10] * UPDATES] * 3,
                    failed_at=(2,))
    name, table = plots.run_table(a)
    points = plots.panel_points([(name, table)])
    assert [y for _, y in points["reward"]["failed"]] == [-100.0]  # its last value before failing
    assert [y for _, y in points["reward"]["ok"]][0] == -100.0 and len(points["reward"]["ok"]) == 2
    assert [y for _, y in points["converge"]["unconverged"]] == [512.0 * UPDATES]
    assert len(points["converge"]["converged"]) == 1 and len(points["converge"]["failed"]) == 1
    summary = plots._summary(name, table)
    assert (summary["failed"], summary["unconverged"], summary["final_reward_mean"]) == (1, 1, -100.0)
    fig = plots.compare_figure([(name, table)], [summary], 0.05)
    legends = [[t.get_text() for t in ax.get_legend().get_texts()] for ax in fig.axes]
    assert legends[0] == ["healthy runs (2)", "failed: last ep_rew_mean before failing (1)"]
    assert legends[1] == ["converged (1)", "not converged: at env steps trained (1)",
                          "failed (bottom edge) (1)"]
    text, paths = plots.compare([a], tmp_path / "compare.png")
    assert all(p.stat().st_size > 0 for p in paths)


def test_compare_table_stays_aligned_with_long_labels(tmp_path):
    folders = []
    for label in ("s", "a_sweep_label_of_forty_characters_long_x"):
        assert label == "s" or len(label) == 40
        folders.append(write_sweep(tmp_path / label, [[-100.0] * UPDATES] * 2, [[10] * UPDATES] * 2))
    text, _ = plots.compare(folders, tmp_path / "compare.png")
    blocks = text.split("\n\nacross sweeps:\n")
    for block in blocks:
        header, *lines = block.splitlines()
        columns = header.split()
        for col in columns:
            start = header.index(col)
            for line in lines:
                cell = line[start:start + len(col)]
                if col in plots.TEXT_COLUMNS:  # left-aligned: starts where its header starts
                    assert line[start - 2:start] in ("  ", "") and cell[:1] != " ", (col, line)
                else:  # right-aligned: ends where its header ends
                    end = start + len(col)
                    assert line[end:end + 2] in ("  ", "") and line[end - 1] != " ", (col, line)


def test_steps_to_converge_ignore_partial_windows(tmp_path):
    """Update 1's mean of 10 episodes happens to equal the plateau; convergence is judged from
    update 2 on, the first with 100 episodes, and comes at update 5."""
    rewards = [[-100.0, -400.0, -300.0, -200.0, -100.0, -100.0]]
    a = write_sweep(tmp_path / "a", rewards, [[10] * UPDATES], [[10, 100, 200, 300, 400, 500]])
    _, table = plots.run_table(a)
    assert table[0]["steps_to_converge"] == 512.0 * 5
    assert plots.steps_to_converge(np.array(rewards[0]), 512.0 * np.arange(1, 7)) == 512.0


def test_outputs_are_named_as_written_and_counts_print_whole(tmp_path):
    """`--out fig` writes fig.png (matplotlib's default suffix) and reports that name; a step count
    prints as 19456, not 1.946e+04, while small values keep four significant digits."""
    a = write_sweep(tmp_path / "a", [[1.0] * UPDATES] * 2, [[10] * UPDATES] * 2, [[100] * UPDATES] * 2)
    paths = plots.fig10([a], tmp_path / "fig")
    assert paths[0] == tmp_path / "fig.png" and paths[0].is_file() and not (tmp_path / "fig").exists()
    assert plots._fmt(19456.0) == "19456" and plots._fmt(-26.04321) == "-26.04" and plots._fmt(float("nan")) == "-"


def test_plot_warns_of_a_sweep_with_no_full_window(tmp_path, capsys):
    """Too short a sweep draws empty curves: `bottlefarm plot` says so on one line (exit 0)."""
    from bottlefarm import cli

    a = write_sweep(tmp_path / "a", [[1.0] * UPDATES] * 2, [[10] * UPDATES] * 2, [[5] * UPDATES] * 2)
    with pytest.warns(plots.EmptyCurveWarning, match="no update's window holds 100"):
        plots.fig10([a], tmp_path / "lib.png")
    assert cli.main(["plot", "fig10", str(a), "--out", str(tmp_path / "cli.png")]) == 0
    err = capsys.readouterr().err
    assert err.startswith("warning: ") and "curves are empty" in err and "Traceback" not in err
