"""Table 1 is on disk after every full-task run: Ctrl-C keeps the finished runs' (the runs stubbed)."""

import json

import pytest

from bottlefarm import cli
from bottlefarm.pipeline import run


def _record(xy) -> dict:
    times = {stage: 1.0 for stage in run.STAGES} | {"total": float(len(run.STAGES))}
    return {"bottle_xy": [float(v) for v in xy], "sim_s": dict(times), "wall_s": dict(times), "success": True,
            "failed_stage": None, "failure": None}


@pytest.fixture
def stub_runs(monkeypatch):
    """`run_once` returns a record at once; `interrupt_at[0]` (a 0-based run) raises KeyboardInterrupt."""
    interrupt_at = [None]
    calls = []

    def run_once(policy, xy, rrd_path=None, spawn=False):
        if len(calls) == interrupt_at[0]:
            raise KeyboardInterrupt
        calls.append(xy)
        return _record(xy)

    monkeypatch.setattr(run, "run_once", run_once)
    monkeypatch.setattr(run, "load_policy", lambda path: object())
    monkeypatch.setattr(run.planning, "start_server", lambda: None)
    monkeypatch.setattr(run.planning, "shutdown_server", lambda: None)
    return interrupt_at


def test_an_interrupt_keeps_the_finished_runs_table(stub_runs, tmp_path, capsys):
    out = tmp_path / "out"
    stub_runs[0] = 2  # Ctrl-C during the third run
    try:
        rc = cli.main(["pipeline", "--policy", "policy.zip", "--runs", "6", "--no-rrd", "--out", str(out)])
    except KeyboardInterrupt:  # not passed on, which would end the test session
        pytest.fail("the pipeline command passed Ctrl-C on instead of reporting it")
    assert rc == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"bottlefarm pipeline: interrupted: 2 of 6 runs finished; their Table 1: {out / 'table1.md'}, "
                   f"{out / 'table1.json'}"]
    t = json.loads((out / "table1.json").read_text())
    assert (t["runs"], t["successes"], t["runs_requested"], t["complete"]) == (2, 2, 6, False)
    assert len(t["records"]) == 2
    assert (out / "table1.md").read_text().startswith("Table 1 (CPU MuJoCo full task): 2/2 successes "
                                                      "(2 of 6 runs finished)\n")
    assert sorted(p.name for p in out.iterdir()) == ["table1.json", "table1.md"]  # no temporary files left


def test_a_complete_run_writes_the_table_of_all_runs(stub_runs, tmp_path):
    out = tmp_path / "out"
    (out).mkdir()
    (out / "table1.md").write_text("an earlier pipeline run's table")
    t = run.run_pipeline("policy.zip", run.PipelineConfig(runs=3, out_dir=str(out), rrd=False), progress=lambda s: None)
    records = [_record(xy) | {"rrd": None} for xy in run.placements(run.PipelineConfig(runs=3))]
    expected = run.table1(records) | {"policy": "policy.zip", "runs_requested": 3, "complete": True}
    assert t == expected and json.loads((out / "table1.json").read_text()) == expected
    assert (out / "table1.md").read_text() == run.table1_markdown(run.table1(records))  # no "of N runs finished"


def test_an_interrupt_before_any_run_replaces_an_earlier_table(stub_runs, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "table1.json").write_text('{"runs": 10}')
    stub_runs[0] = 0
    with pytest.raises(run.PipelineInterrupted, match=r"^interrupted: 0 of 4 runs finished$"):
        run.run_pipeline("policy.zip", run.PipelineConfig(runs=4, out_dir=str(out), rrd=False), progress=lambda s: None)
    t = json.loads((out / "table1.json").read_text())
    assert (t["runs"], t["runs_requested"], t["complete"], t["records"]) == (0, 4, False, [])
