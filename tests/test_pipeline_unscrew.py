"""Stage 4 of the CPU full task: contact grasps (`pipeline.grasp`) and the Eq. 2 unscrew loop."""

import dataclasses
import json
import math
import pathlib
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from bottlefarm.assets import constants as C
from bottlefarm.assets import scenes
from bottlefarm.mjx_env.cpu import UnscrewSim
from bottlefarm.pipeline import grasp, unscrew

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAPER_UNSCREW_S = 16.3  # Table 1


class ConstantPolicy:
    """Stands in for an SB3 model: the same action for every observation."""

    def __init__(self, action):
        self.action = np.asarray(action, np.float32)
        self.calls = 0

    def predict(self, observation, deterministic=True):
        assert observation.shape == (24,) and observation.dtype == np.float32 and deterministic
        self.calls += 1
        return self.action.copy(), None


class RecordingLog:
    """The `pipeline.rrlog.RunLogger` methods the stage calls, recorded."""

    def __init__(self):
        self.calls = []

    def __getattr__(self, name):
        if name not in ("ft", "action", "relative_angle", "gripper_z", "joints"):
            raise AttributeError(name)
        return lambda t, *args, step=None: self.calls.append((name, t, step))


def _world():
    model = scenes.load("full_task").__copy__()
    data = mujoco.MjData(model)
    return model, data, grasp.set_up_unscrew(model, data)


def test_hand_over_grasps_hold_by_friction():
    model, data, h = _world()
    # Only the thread is an equality: the grasps are contacts.
    assert model.neq == 1 and model.equality(0).name == C.THREAD_EQUALITY
    # K_b: the right wrist carries the hand's weight in world z (gravity compensation acts on
    # the joints, not inside the sensor's subtree).
    hand_weight = model.body_subtreemass[model.body(C.WRIST_FT_LINK["right"]).id] * -model.opt.gravity[2]
    assert abs(h.k_b_n - hand_weight) < 0.05 * hand_weight
    for side in C.SIDES:
        assert np.all((h.pad_force_n[side] > 8.0) & (h.pad_force_n[side] < 30.0)), h.pad_force_n
    assert h.cap_torque_capacity_nm > 1.5 * h.thread_friction_nm == pytest.approx(1.5 * C.NOMINAL_CAP_FRICTION_NM)
    assert h.bottle_follow_err_m < 1e-3
    assert np.linalg.norm(h.bottle_in_left_m) < 1e-3 and np.linalg.norm(h.cap_in_right_m) < 2e-3
    assert data.body(C.BOTTLE).xmat.reshape(3, 3)[2, 2] > math.cos(math.radians(1.0))  # upright
    # The policy sees what it saw in training: the Fig. 9 pose.
    ctl = unscrew.UnscrewController(model, data, ConstantPolicy([0, 0]), k_b_n=h.k_b_n)
    np.testing.assert_allclose(ctl.observation(), UnscrewSim("unscrew").reset(), atol=1e-3)


def test_scripted_policy_opens_the_cap():
    model, data, h = _world()
    policy, log = ConstantPolicy([0.5, -0.5]), RecordingLog()
    r = unscrew.run_unscrew(model, data, policy, log=log, k_b_n=h.k_b_n)
    assert r.success, r.failure
    last = int(np.flatnonzero(~r.lifting)[-1])  # the step that released the cap
    release = unscrew.UnscrewConfig().task.release_angle_rad  # pi less the success tolerance
    assert r.cap_angle_rad[last] >= release and r.cap_angle_rad[last - 1] < release
    assert not data.eq_active[model.equality(C.THREAD_EQUALITY).id]
    assert r.cap_rise_m > 0.02 and r.cap_clear_of_neck
    assert r.cap_z_m[-1] - r.cap_z_m[last] > 0.02  # off the thread, lifted with the gripper
    # Eq. 2's force term made the right gripper follow the thread: z = p * theta over pi.
    rise = (r.right_z_m - r.bottle_z_m)[last] - (r.right_z_m - r.bottle_z_m)[0]
    assert abs(rise - C.NOMINAL_PITCH_M_PER_RAD * release) < 1e-3, rise
    assert np.abs(r.force_z_n[1 : last + 1] - r.k_b_n).mean() < 2.0
    # Friction grasps, no slip.
    assert r.cap_slip_rad.max() < math.radians(3.0) and r.bottle_slip_rad.max() < math.radians(3.0)
    # Bookkeeping.
    assert r.unscrew_time_s <= PAPER_UNSCREW_S and r.sim_time_s > r.unscrew_time_s
    assert policy.calls == last and r.steps == len(r.time_s) == r.action.shape[0]
    np.testing.assert_allclose(r.delta_rad[1 : last + 1], np.tile([0.05, -0.05], (last, 1)), atol=1e-7)
    assert r.relative_angle_rad[last] > math.pi - 0.1
    assert [c[0] for c in log.calls[:6]] == ["ft", "ft", "action", "relative_angle", "gripper_z", "joints"]
    assert len(log.calls) == 6 * (r.steps - 1)
    json.dumps(r.summary())


def test_idle_policy_is_reported_as_not_converging():
    model, data, h = _world()
    r = unscrew.run_unscrew(model, data, ConstantPolicy([0.0, 0.0]), k_b_n=h.k_b_n)
    assert not r.success and r.failure_kind == "timeout"
    assert r.failure.startswith("policy did not converge")
    assert r.sim_time_s == pytest.approx(unscrew.UnscrewConfig().time_limit_s)
    assert r.unscrew_time_s is None and abs(r.cap_angle_rad[-1]) < 0.05


def test_unreachable_rotation_is_reported_as_no_ik():
    model, data, h = _world()
    # Both grippers the same way: the cap never turns, the arms run into their joint limits.
    r = unscrew.run_unscrew(model, data, ConstantPolicy([1.0, 1.0]), k_b_n=h.k_b_n)
    assert not r.success and r.failure_kind == "no_ik" and r.failure.startswith("no IK solution")
    assert r.sim_time_s < 5.0


def test_near_singular_targets_are_refused_then_reported():
    model, data, h = _world()
    cfg = unscrew.UnscrewConfig(task=dataclasses.replace(unscrew.UnscrewConfig().task, singular_threshold=10.0))
    r = unscrew.run_unscrew(model, data, ConstantPolicy([0.5, -0.5]), cfg, k_b_n=h.k_b_n)
    assert not r.success and r.failure_kind == "singular"
    assert r.refused[1:].all() and r.steps == 1 + cfg.max_refused_steps
    assert abs(r.cap_angle_rad[-1]) < 0.02  # nothing was commanded


_STAGE = """
import json, sys, mujoco, numpy as np
from bottlefarm.assets import scenes
from bottlefarm.pipeline import grasp, unscrew
{policy}
model = scenes.load("full_task").__copy__()
data = mujoco.MjData(model)
h = grasp.set_up_unscrew(model, data)
r = unscrew.run_unscrew(model, data, policy, {cfg}k_b_n=h.k_b_n)
bad = [m for m in ("jax", "flax", "brax") if m in sys.modules]
print(json.dumps({{"summary": r.summary(), "bad": bad}}))
"""


def _run_stage(policy_code: str, cfg_code: str = "") -> dict:
    code = _STAGE.format(policy=policy_code, cfg=cfg_code)
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_stage_imports_no_jax():
    res = _run_stage(
        "class P:\n    def predict(self, o, deterministic=True): return np.array([0.5, -0.5], np.float32), None\n"
        "policy = P()",
        "unscrew.UnscrewConfig(time_limit_s=1.0), ",
    )
    assert res["bad"] == [] and res["summary"]["failure_kind"] == "timeout"


@pytest.fixture(scope="module")
def sb3_zip(tmp_path_factory):
    from bottlefarm.deploy import export
    from tests.test_deploy import _constant_opening_params, _fake_sweep

    tmp = tmp_path_factory.mktemp("unscrew_policy")
    _fake_sweep(tmp, _constant_opening_params(0), run=0, reward=-5.0)
    out = tmp / "policy.zip"
    export.deploy_run(tmp, out, n_verify=200)
    return out


def test_sb3_policy_zip_opens_the_cap_without_jax(sb3_zip):
    res = _run_stage(f"from stable_baselines3 import PPO\npolicy = PPO.load({str(sb3_zip)!r}, device='cpu')")
    s = res["summary"]
    assert res["bad"] == []
    assert s["success"], s["failure"]
    assert s["unscrew_time_s"] <= PAPER_UNSCREW_S and s["max_cap_slip_rad"] < math.radians(3.0)


def test_cap_friction_beyond_the_grasp_makes_the_cap_slip_and_lag():
    # The cap hinge's friction row is stiff, as in the training scenes: cap friction is dry
    # friction, so a cap that needs more torque than the pads transmit stays behind the grippers
    # (it still creeps under the slipping pads' torque, at about 0.6 of their turn here).
    model, data, h = _world()
    cap_dof = model.joint(C.CAP_HINGE_JOINT).dofadr[0]
    np.testing.assert_allclose(model.dof_solimp[cap_dof], scenes._FRICTION_SOLIMP)
    np.testing.assert_allclose(model.dof_solref[cap_dof], scenes._FRICTION_SOLREF)
    model.dof_frictionloss[cap_dof] = 2.5 * h.cap_torque_capacity_nm
    r = unscrew.run_unscrew(model, data, ConstantPolicy([0.5, -0.5]), k_b_n=h.k_b_n)
    assert not r.success and r.failure_kind == "cap_slip", r.failure
    assert r.relative_angle_rad[-1] > 0.2
    assert r.cap_angle_rad[-1] < 0.75 * r.relative_angle_rad[-1], (r.cap_angle_rad[-1], r.relative_angle_rad[-1])
    # At the nominal friction the cap turns with the grippers (and opens:
    # test_scripted_policy_opens_the_cap).
    model, data, h = _world()
    cfg = unscrew.UnscrewConfig(time_limit_s=1.0)
    r = unscrew.run_unscrew(model, data, ConstantPolicy([0.5, -0.5]), cfg, k_b_n=h.k_b_n)
    assert r.failure_kind == "timeout" and r.relative_angle_rad[-1] > 0.5
    assert r.cap_angle_rad[-1] > 0.95 * r.relative_angle_rad[-1]


def test_force_loop_holds_f_z_near_k_b():
    # Full-speed turn (the action a trained policy takes). After the first steps F_z stays in a
    # band about K_b: the low-passed loop is deadbeat instead of ringing (at K_f = -1e-4 without
    # the low-pass: std 0.97 N, rms 2.3 N here). Past 2.5 rad the left arm lags its turn and
    # lowers the bottle by a few mm, a disturbance from the other arm, not the loop's behaviour.
    model, data, h = _world()
    r = unscrew.run_unscrew(model, data, ConstantPolicy([1.0, -1.0]), k_b_n=h.k_b_n)
    assert r.success, r.failure
    rows = (np.arange(r.steps) >= 3) & (r.relative_angle_rad < 2.5) & ~r.lifting
    err = r.force_z_n[rows] - r.k_b_n
    assert rows.sum() >= 10
    assert err.std() < 0.85 and np.sqrt(np.mean(err**2)) < 1.8, err.round(2)
