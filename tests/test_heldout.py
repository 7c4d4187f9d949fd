"""The held-out evaluation on the "real" side (`evaluation.heldout`): per-episode metrics, the
cells' conditions, the files, resume and refusals."""

import json
import math
import types

import numpy as np
import pytest

from bottlefarm.evaluation import heldout
from tests.test_pipeline import _opening_policy_zip


def _result(dtheta, cap, success=True):
    n = len(dtheta)
    return types.SimpleNamespace(relative_angle_rad=np.array(dtheta + [9.0]), cap_angle_rad=np.array(cap + [9.0]),
                                 lifting=np.array([False] * n + [True]), success=success, failure_kind=None)


def test_episode_metrics_by_hand():
    # The lift row (9 rad) is not part of the unscrew; dtheta passes pi + 0.05 at step 3.
    m = heldout.episode_metrics(_result([0.0, 1.5, 3.12, 3.25, 3.13], [0.0, 1.4, 3.0, 3.1, 3.03]))
    assert m["steps_to_goal"] == 2 and m["overshoot"] is True and m["success"] is True
    assert m["final_error_rad"] == pytest.approx(abs(math.pi - 3.13)) and m["slip_rad"] == pytest.approx(0.10)
    m = heldout.episode_metrics(_result([0.0, 1.0, 2.0], [0.0, 0.2, 0.3], success=False))
    assert m["steps_to_goal"] is None and m["overshoot"] is False and m["slip_rad"] == pytest.approx(1.7)


def test_cells_vary_two_axes_each_and_reach_outside_training():
    cells = heldout.make_cells()
    assert len(cells) == 2 * 16
    pf = [c for c in cells if c.map == "pitch_friction"]
    assert {c.conditions["latency_steps"] for c in pf} == {0} and {c.conditions["servo_gain_scale"] for c in pf} == {1}
    r = cells[-1].realism()
    assert r.latency_steps == 3 and r.servo_gain_scale == 1.4 and r.friction_range_nm == (0.3, 0.3)
    dr = {"pitch_mm_per_turn": (2.0, 3.5), "friction_nm": (0.1, 0.6), "latency_steps": (0, 1),
          "servo_gain_scale": (0.6, 1.2)}
    held = [c for c in cells if heldout._outside_every_range(c, {"dr": dr})]
    # every map row or column at an outer value is held out; the inner ones are not
    assert len(held) == 12 + 12
    assert not heldout._outside_every_range(heldout.Cell("x", (0, 0), dict(heldout.NOMINAL)), {"dr": dr})


def test_training_ranges_are_the_runs_own():
    """A run trained with per-run ranges (its checkpoint's `dr_ranges`) is judged against those,
    not the sweep's `env_overrides`; keys that are no TaskConfig DR field are left out."""
    from bottlefarm.evaluation import policies, robustness

    own = {"pitch_range_m_per_rad": [5.0e-4, 5.5e-4], "friction_range_nm": [0.5, 0.6],
           "servo_kp_scale_range": [0.6, 1.2], "latency_steps_range": [1, 2], "pitch_m_per_rad": [1.0, 1.0]}
    pol = policies.LoadedPolicy(params=None, sb3=None, env="unscrew_thread",
                                env_overrides={"friction_range_nm": [0.1, 0.2], "max_episode_steps": 50},
                                source={"dr_ranges": own})
    fields = {k: v for k, v in own.items() if k != "pitch_m_per_rad"}
    assert pol.training_overrides() == {"max_episode_steps": 50, **fields}
    ranges = heldout._training_ranges(pol)
    mm = [p / heldout.MM_PER_TURN_TO_M_PER_RAD for p in own["pitch_range_m_per_rad"]]
    assert ranges["pitch_mm_per_turn"] == pytest.approx(mm) and ranges["friction_nm"] == (0.5, 0.6)
    assert ranges["latency_steps"] == (1.0, 2.0) and ranges["servo_gain_scale"] == (0.6, 1.2)
    box = robustness._training_box(pol)
    assert box["pitch_mm_per_turn"] == pytest.approx(mm) and box["friction_nm"] == [0.5, 0.6]


@pytest.fixture(scope="module")
def opening_zip(tmp_path_factory):
    path = tmp_path_factory.mktemp("heldout") / "policy.zip"
    _opening_policy_zip(path)
    return path


@pytest.mark.slow
def test_run_writes_files_resumes_and_refuses(opening_zip, tmp_path):
    axes = {"pitch_mm_per_turn": (2.7,), "friction_nm": (0.3,), "latency_steps": (0,), "servo_gain_scale": (1.0, 0.5)}
    res = heldout.run_heldout({"open": opening_zip}, tmp_path, episodes=1, axes=axes, jobs=1, progress=False)
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 1 * 1 + 1 * 2  # pitch x friction: 1 cell; latency x servo: 2 cells
    from bottlefarm.deploy.convert import file_sha256

    e = max((json.loads(x) for x in lines), key=lambda e: e["seed"])  # what a resume checks, as the worker ran it
    assert e["policy_sha256"] == file_sha256(opening_zip) and e["conditions"]["servo_gain_scale"] == 0.5
    # the nominal cell opens (the softer-servo cell may not: the point of the map)
    assert res["maps"]["latency_servo"]["policies"]["open"]["success_rate"][0][0] == 1.0
    assert res["maps"]["pitch_friction"]["policies"]["open"]["success_rate"] == [[1.0]]
    s = res["summary"]["open"]["all_cells"]
    assert s["episodes"] == 3 and s["success_rate"] >= 2 / 3 and s["overshoot_rate"] == 0.0
    assert abs(s["slip_rad"]) < 0.1
    for name in heldout.MAPS:
        assert (tmp_path / f"heldout_{name}.png").stat().st_size > 10_000
    assert "| open | all | 3 |" in (tmp_path / "heldout.md").read_text()
    assert json.loads((tmp_path / "heldout.json").read_text())["episodes_per_cell"] == 1

    with pytest.raises(heldout.HeldoutError, match="exists: pass --resume"):
        heldout.run_heldout({"open": opening_zip}, tmp_path, episodes=1, axes=axes, jobs=1, progress=False)
    # a torn last line (a kill mid-write) is dropped and its episode run again
    (tmp_path / "episodes.jsonl").write_text("\n".join(lines[:2]) + '\n{"policy": "op')
    again = heldout.run_heldout({"open": opening_zip}, tmp_path, episodes=1, axes=axes, jobs=1, resume=True,
                                progress=False)
    assert again["summary"]["open"]["all_cells"]["episodes"] == 3


_ONE = {"pitch_mm_per_turn": (2.7,), "friction_nm": (0.3,), "latency_steps": (0,), "servo_gain_scale": (1.0,)}


def _write_log(path, sha256, episodes=1, axes=_ONE, seed=0, record=True):
    """episodes.jsonl as `run_heldout` writes it for policy "open" (episode k of cell n: seed + n * episodes + k)."""
    lines = []
    for n, c in enumerate(heldout.make_cells(axes)):
        for k in range(episodes):
            e = {"policy": "open", "map": c.map, "index": list(c.index), "episode": k, "seed": seed + n * episodes + k,
                 "success": True, "steps_to_goal": 20, "final_error_rad": 0.01, "slip_rad": 0.0, "overshoot": False,
                 "failure_kind": None, "wall_s": 1.0}
            lines.append(e | ({"policy_sha256": sha256, "conditions": c.conditions} if record else {}))
    path.mkdir(parents=True, exist_ok=True)
    (path / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in lines))


def test_resume_reuses_only_episodes_of_this_run(opening_zip, tmp_path):
    """A log of this run's options is reused as it stands (nothing runs); its episodes beyond
    --episodes and those of a policy this run does not evaluate are not counted."""
    from bottlefarm.deploy.convert import file_sha256

    _write_log(tmp_path, file_sha256(opening_zip))
    log = tmp_path / "episodes.jsonl"
    first = json.loads(log.read_text().splitlines()[0])
    with log.open("a") as f:
        f.write(json.dumps(first | {"episode": 1, "seed": 1, "success": False}) + "\n")
        f.write(json.dumps(first | {"policy": "gone", "success": False}) + "\n")
    before = log.read_text()
    res = heldout.run_heldout({"open": opening_zip}, tmp_path, episodes=1, axes=_ONE, jobs=1, resume=True,
                              progress=False)
    assert log.read_text() == before
    s = res["summary"]["open"]["all_cells"]
    assert s["episodes"] == 2 and s["success_rate"] == 1.0 and list(res["summary"]) == ["open"]
    assert json.loads((tmp_path / "heldout.json").read_text())["episodes_per_cell"] == 1


@pytest.mark.parametrize("change, words", [
    ({"axes": {**_ONE, "pitch_mm_per_turn": (4.5,)}}, r"--pitch-mm-per-turn: 2\.7 in the log, 4\.5 now"),
    ({"axes": {**_ONE, "latency_steps": (3,)}}, r"--latency-steps: 0\.0 in the log, 3\.0 now"),
    ({"seed": 7}, r"episode seeds \(--seed, --episodes\): 0 in the log, 7 now"),
    ({"episodes": 2}, r"episode seeds \(--seed, --episodes\): 1 in the log, 2 now"),
    ({"sha256": "0" * 64}, r"policy open: sha256 000000000000… in the log"),
    ({"record": False}, "predates the record of each episode's policy sha256 and conditions"),
])
def test_resume_refuses_a_log_of_other_options(opening_zip, tmp_path, change, words):
    from bottlefarm.deploy.convert import file_sha256

    logged = {"sha256": change.pop("sha256", file_sha256(opening_zip)), "record": change.pop("record", True)}
    _write_log(tmp_path, **logged)
    before = (tmp_path / "episodes.jsonl").read_text()
    run = {"episodes": 1, "axes": _ONE, "seed": 0} | change
    with pytest.raises(heldout.HeldoutError, match=words) as e:
        heldout.run_heldout({"open": opening_zip}, tmp_path, jobs=1, resume=True, progress=False, **run)
    assert "drop --resume" in str(e.value) and "another --out" in str(e.value)
    assert (tmp_path / "episodes.jsonl").read_text() == before and not (tmp_path / "heldout.json").exists()


@pytest.mark.parametrize("kwargs, words", [
    ({"episodes": 0}, "--episodes 0"),
    ({"axes": {**heldout.DEFAULT_AXES, "latency_steps": (0, 1.5)}}, "whole control steps"),
    ({"axes": {**heldout.DEFAULT_AXES, "gravity": (1.0,)}}, "gravity"),
])
def test_refusals_name_the_option(opening_zip, tmp_path, kwargs, words):
    with pytest.raises(heldout.HeldoutError, match=words):
        heldout.run_heldout({"open": opening_zip}, tmp_path, **kwargs)
    assert not (tmp_path / "episodes.jsonl").exists()
