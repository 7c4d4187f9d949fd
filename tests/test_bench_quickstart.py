"""`bottlefarm bench quickstart` around a stand-in program: each run gets its own empty caches and
output folder, the JSON records its timings and the machine's other load, and a failed run stops
the benchmark with its status and output. (The real quickstart runs in the slow tier.)"""

import json
import sys

import pytest

from bottlefarm import cli
from bottlefarm.bench import quickstart as bq

# Stands in for `bottlefarm`: records the caches it was given, burns a little CPU and writes the
# quickstart's summary.json; `FAKE_FAIL=N` in its environment makes it fail with exit status N.
FAKE = r"""
import json, os, pathlib, sys
if os.environ.get("FAKE_FAIL"):
    print("Traceback: boom", file=sys.stderr)
    print("bottlefarm quickstart: error: the stand-in failed", file=sys.stderr)
    sys.exit(int(os.environ["FAKE_FAIL"]))
out = pathlib.Path(sys.argv[sys.argv.index("--out") + 1])
assert not out.exists(), "the output folder must be new"
caches = [os.environ["BOTTLEFARM_JAX_CACHE"], os.environ["BOTTLEFARM_PROGRAM_CACHE"]]
assert not any(os.path.exists(c) for c in caches), "the caches must be empty"
for c in caches:
    os.makedirs(c)
log = pathlib.Path(os.environ["FAKE_LOG"])
log.write_text(log.read_text() + json.dumps({"argv": sys.argv[1:], "caches": caches}) + "\n")
sum(i * i for i in range(300_000))
out.mkdir(parents=True)
(out / "summary.json").write_text(json.dumps({"device": "cpu", "wall_s": 0.1, "step_s": {"train": 0.05},
                                              "pipeline_successes": "2/2"}))
"""


@pytest.fixture
def fake(tmp_path, monkeypatch):
    script = tmp_path / "fake_bottlefarm.py"
    script.write_text(FAKE)
    log = tmp_path / "calls.jsonl"
    log.write_text("")
    monkeypatch.setenv("FAKE_LOG", str(log))
    monkeypatch.setattr(bq, "_command", lambda: [sys.executable, str(script)])
    monkeypatch.setattr(bq, "probe_s", lambda n=0: 0.2)
    return log


def test_each_run_is_cold_and_its_timings_are_recorded(fake, tmp_path):
    out = tmp_path / "bench" / "quickstart_cpu.json"
    assert cli.main(["bench", "quickstart", "--runs", "3", "--set", "n_runs=2", "--out", str(out)]) == 0
    calls = [json.loads(line) for line in fake.read_text().splitlines()]
    assert len(calls) == 3
    assert all(c["argv"][0] == "quickstart" and c["argv"][-2:] == ["--set", "n_runs=2"] for c in calls)
    assert len({c["caches"][0] for c in calls}) == 3  # a fresh JAX cache each run
    doc = json.loads(out.read_text())
    assert doc["benchmark"] == "quickstart" and doc["command"] == "bottlefarm quickstart --set n_runs=2"
    assert doc["cpu_count"] >= 1 and doc["cpu"]
    assert len(doc["runs"]) == 3
    for run in doc["runs"]:
        assert run["returncode"] == 0 and run["wall_s"] > 0 and run["cpu_s"] > 0
        assert run["step_s"] == {"train": 0.05} and run["pipeline_successes"] == "2/2"
        assert run["device"] == "cpu"
        if sys.platform == "linux":
            assert run["other_cpu_s"] >= 0 and run["steal_s"] >= 0
    walls = [r["wall_s"] for r in doc["runs"] if not r["busy"]] or [r["wall_s"] for r in doc["runs"]]
    assert doc["min_wall_s"] == min(walls) and doc["max_wall_s"] == max(walls)


def test_a_failed_run_stops_the_benchmark_with_its_status(fake, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("FAKE_FAIL", "3")
    with pytest.raises(RuntimeError, match="run 0 exited with status 3"):
        bq.main(runs=2, out=str(tmp_path / "q.json"))
    assert "Traceback: boom" in capsys.readouterr().err  # a crash shows its output
    assert not (tmp_path / "q.json").exists()


def test_a_refused_input_of_the_quickstart_is_one_line(fake, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("FAKE_FAIL", "2")
    assert cli.main(["bench", "quickstart", "--set", "nope=1", "--out", str(tmp_path / "q.json")]) == 2
    err = capsys.readouterr().err
    assert err.strip() == ("bottlefarm bench quickstart: error: the quickstart refused its input: "
                           "bottlefarm quickstart: error: the stand-in failed")
    assert not (tmp_path / "q.json").exists()


def test_refused_inputs_are_named(fake, tmp_path, monkeypatch, capsys):
    assert cli.main(["bench", "quickstart", "--runs", "0", "--out", str(tmp_path / "q.json")]) == 2
    assert "--runs 0: must be at least 1 (cold quickstarts)" in capsys.readouterr().err
    monkeypatch.setattr(bq, "REPO", tmp_path)  # an installed copy: no tests folder beside it
    assert cli.main(["bench", "quickstart", "--tests", "--out", str(tmp_path / "q.json")]) == 2
    assert "no test suite at" in capsys.readouterr().err
