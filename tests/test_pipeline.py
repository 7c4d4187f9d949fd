"""One full-task run end to end (perception -> pick -> grasp -> unscrew), with its .rrd and Table 1."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow  # the full task end to end (test_pipeline_unscrew covers the unscrew loop)


def _opening_policy_zip(path: pathlib.Path) -> None:
    """An SB3 MlpPolicy whose deterministic action is about (0.4, -0.4): it opens the cap."""
    import torch
    from stable_baselines3 import PPO

    from bottlefarm.deploy.convert import _SpacesOnlyEnv

    model = PPO("MlpPolicy", _SpacesOnlyEnv(24, 2, -1.0, 1.0), device="cpu", seed=0)
    with torch.no_grad():
        model.policy.action_net.weight.mul_(0.01)
        model.policy.action_net.bias.copy_(torch.tensor([0.4, -0.4]))
    model.save(path)


@pytest.fixture(scope="module")
def pipeline_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("pipeline")
    _opening_policy_zip(tmp / "policy.zip")
    cfg = f"run.PipelineConfig(runs=1, seed=3, out_dir={str(tmp / 'out')!r})"
    code = (
        "import sys; from bottlefarm.pipeline import run; "
        f"run.run_pipeline({str(tmp / 'policy.zip')!r}, {cfg}); "
        "bad = [m for m in ('jax', 'flax', 'brax') if m in sys.modules]; assert not bad, bad"
    )
    (tmp / "out").mkdir()
    (tmp / "out" / "run_05.rrd").write_bytes(b"an earlier pipeline run's recording")
    env = {**os.environ, "PYTHONPATH": str(REPO), "MUJOCO_GL": "egl"}
    subprocess.run([sys.executable, "-c", code], check=True, cwd=tmp, env=env, timeout=600)
    return tmp / "out"


def test_full_task_succeeds_within_paper_times(pipeline_run):
    t = json.loads((pipeline_run / "table1.json").read_text())
    rec = t["records"][0]
    assert t["successes"] == 1, rec
    assert rec["perception_error_m"]["body"] < 0.01 and rec["perception_error_m"]["cap"] < 0.01
    assert rec["cap_prediction_error_m"] < 0.005
    assert rec["sim_s"]["total"] <= 60.4 and rec["sim_s"]["unscrew"] <= 16.3
    # Wall time depends on the machine's load, so only its bookkeeping is checked.
    stages = ("obtain_positions", "pick_bottle", "grasp_cap", "unscrew")
    assert all(rec["wall_s"][s] > 0 for s in stages)
    assert rec["wall_s"]["total"] == pytest.approx(sum(rec["wall_s"][s] for s in stages))
    md = (pipeline_run / "table1.md").read_text()
    assert "obtain positions" in md and "60.4" in md


def test_rrd_holds_the_run(pipeline_run):
    assert sorted(p.name for p in pipeline_run.glob("*.rrd")) == ["run_00.rrd"]  # the earlier run_05 removed
    rrd = pipeline_run / "run_00.rrd"
    exe = pathlib.Path(sys.executable).parent / "rerun"
    env = {**os.environ, "CI": "1"}  # no usage analytics from the CLI
    subprocess.run([str(exe), "rrd", "verify", str(rrd)], check=True, env=env, capture_output=True)
    out = subprocess.run([str(exe), "rrd", "print", str(rrd)], check=True, env=env, capture_output=True, text=True)
    text = out.stdout + out.stderr
    for entity in ("/camera/rgb", "/camera/depth", "/camera/rgb/roi", "/camera/rgb/mask", "/camera/rgb/centroids",
                   "/perception/body", "/perception/cap", "/robot/links", "/paths/executed", "/ft/right/force",
                   "/action/dtheta_left", "/relative_angle", "/gripper_z", "/pipeline/stages"):
        assert entity in text, entity
