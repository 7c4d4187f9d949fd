"""metrics.csv appends and truncation (`train.results`), on hand-made rows."""

from __future__ import annotations

import numpy as np

from bottlefarm.common.errors import UserError
from bottlefarm.train import loop, results


def row(run: int, update: int, **metrics) -> dict:
    return {"run": run, "update": update, "env_steps": 512 * update, "failed": 0, **metrics}


def test_append_keeps_the_files_columns(tmp_path):
    """Rows with another column set go on under the file's header: a missing value is nan,
    a column the file lacks is left out."""
    path = tmp_path / "metrics.csv"
    results.append_metrics(path, [row(0, 1, a="1.0", b="2.0")])
    results.append_metrics(path, [row(0, 2, a="3.0", **{"time/episodes": "8.0"})])
    m = results.read_metrics(path)
    assert sorted(m) == ["a", "b", "env_steps", "failed", "run", "update"]
    np.testing.assert_array_equal(m["a"], [[1.0, 3.0]])
    assert m["b"][0, 0] == 2.0 and np.isnan(m["b"][0, 1])


def test_truncate_drops_later_updates_and_a_torn_last_line(tmp_path):
    path = tmp_path / "metrics.csv"
    results.append_metrics(path, [row(r, u, a=repr(float(u))) for u in (1, 2, 3) for r in (0, 1)])
    with open(path, "a") as f:
        f.write("0")  # a kill during the next append
    results.truncate_metrics(path, 2)
    m = results.read_metrics(path)
    np.testing.assert_array_equal(m["update"], [[1, 2], [1, 2]])
    assert path.read_text().endswith("\n")


def test_loop_refusals_are_user_errors():
    assert issubclass(loop.ResumeError, UserError) and issubclass(loop.ResumeError, RuntimeError)
