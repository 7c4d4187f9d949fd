"""Sim-to-real gap (Fig. 11) and the pitch x friction robustness grid (`evaluation/`)."""

import dataclasses
import json
import math
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bottlefarm.evaluation import gap, policies, robustness
from bottlefarm.evaluation.realism import MM_PER_TURN_TO_M_PER_RAD, RealismConfig, RealWorld
from tests.test_pipeline import REPO, _opening_policy_zip

OPENING = np.array([0.4, -0.4])


@pytest.fixture(scope="module")
def opening(tmp_path_factory):
    """The opening policy as an SB3 zip (no metadata) and as a farm checkpoint folder."""
    from tests.test_deploy import _constant_opening_params, _fake_sweep

    tmp = tmp_path_factory.mktemp("gap_policy")
    _opening_policy_zip(tmp / "policy.zip")
    folder = _fake_sweep(tmp / "sweep", _constant_opening_params(0))
    return policies.load_policy(tmp / "policy.zip"), folder


def _batched(b, width=4):
    return (b.env, b.reset, b.step, width)


def test_policy_loads_in_both_forms(opening):
    pol_zip, folder = opening
    pol_ck = policies.load_policy(folder)
    obs = np.random.default_rng(0).normal(0, 0.3, (16, 24)).astype(np.float32)
    from bottlefarm.train import networks

    for pol in (pol_zip, pol_ck):
        jax_act = np.asarray(networks.policy_mean(jax.tree_util.tree_map(jnp.asarray, pol.params), obs))
        np.testing.assert_allclose(jax_act, pol.sb3.predict(obs, deterministic=True)[0], atol=1e-5)
        np.testing.assert_allclose(jax_act.mean(0), OPENING, atol=0.02)
    assert pol_zip.env == "unscrew" and pol_zip.source["kind"] == "sb3_zip"
    assert pol_ck.env == "unscrew" and pol_ck.env_overrides == {"mode": "kinematic"}
    assert pol_ck.source["kind"] == "farm_checkpoint"


def test_realism_draws_and_hooks():
    cfg = RealismConfig(latency_steps=2)
    pitches = [RealWorld(cfg, s).pitch_m_per_rad / MM_PER_TURN_TO_M_PER_RAD for s in range(200)]
    assert all(1.8 <= p <= 2.0 or 3.5 <= p <= 4.0 for p in pitches)
    assert min(pitches) < 2.0 and max(pitches) > 3.5  # both held-out intervals are drawn
    assert RealismConfig().friction_range_nm == (0.6, 0.8)  # the held-out cap friction, by default
    assert all(0.6 <= RealWorld(cfg, s).friction_nm <= 0.8 for s in range(20))
    w = RealWorld(cfg, 0)
    w._queue.extend([np.zeros(2)] * cfg.latency_steps)  # what `start` does
    out = [w.act(np.full(2, k)) for k in range(1, 5)]
    np.testing.assert_array_equal(np.array(out)[:, 0], [0, 0, 1, 2])  # 2 steps late
    assert RealWorld(cfg, 3).draws() == RealWorld(cfg, 3).draws()
    off = RealWorld(RealismConfig.off(), 0)
    assert off.pitch_m_per_rad is None and off.ft_bias_n == 0 and off.force(7.5) == 7.5
    with pytest.raises(ValueError, match="unknown realism option.*allowed"):
        RealismConfig.from_dict({"latency": 2})
    with pytest.raises(ValueError, match="servo_gain_scale"):
        RealismConfig(servo_gain_scale=0.0)
    assert RealismConfig.from_dict({"friction_range_nm": [0.7, 0.9]}).friction_range_nm == (0.7, 0.9)


def test_realism_and_pipeline_import_no_jax():
    code = ("import sys, bottlefarm.evaluation.realism, bottlefarm.pipeline.unscrew; "
            "bad = [m for m in ('jax', 'flax', 'brax') if m in sys.modules]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True)


def test_sim_curves_against_themselves_have_no_gap(opening, kin_env):
    pol, _ = opening
    sim = gap.sim_curves(pol.params, "unscrew", {"mode": "kinematic"}, 4, seed=1, batched=_batched(kin_env))
    assert sim.runs == 4 and sim.success.all()
    steps = sim.steps_to_goal(kin_env.env.cfg.success_tol_rad)
    assert 30 <= steps.min() and steps.max() <= 50  # ~0.08 rad per step to pi - 0.05
    for a in sim.angles:
        assert a[0] == 0.0 and abs(math.pi - a[-1]) < 0.05 and a.shape[0] == steps[0] + 1
    m = gap.gap_metrics(sim, sim, 0.05)
    assert m["rmse_rad"] == 0.0 and m["steps_to_goal_diff"] == 0.0 and m["final_angle_gap_rad"] == 0.0
    assert m["sim"]["success_rate"] == m["real"]["success_rate"] == 1.0


def test_padding_and_metrics_by_hand():
    a = gap.Curves([np.array([0.0, 1.0, 3.12])], np.array([True]))
    b = gap.Curves([np.array([0.0, 0.5, 1.0, 2.0, 3.13])], np.array([True]))
    np.testing.assert_array_equal(a.padded(5), [[0.0, 1.0, 3.12, 3.12, 3.12]])
    m = gap.gap_metrics(a, b, 0.05)
    diff = np.array([0.0, 0.5, 2.12, 1.12, -0.01])
    assert m["steps"] == 5 and m["rmse_rad"] == pytest.approx(np.sqrt(np.mean(diff**2)))
    assert m["steps_to_goal_diff"] == 2.0 and m["final_angle_gap_rad"] == pytest.approx(0.01)


def test_real_loop_gap_is_zero_for_same_seed_and_large_when_mismatched(opening):
    pol, _ = opening
    off = RealismConfig.off()
    a, rec_a = gap.real_curves(pol.sb3, 2, off, seed=5, time_limit_s=10.0)
    b, _ = gap.real_curves(pol.sb3, 2, off, seed=5, time_limit_s=10.0)
    same = gap.gap_metrics(a, b, 0.05)
    assert same["rmse_rad"] < 1e-9 and same["steps_to_goal_diff"] == 0.0
    assert a.success.all(), [r["failure"] for r in rec_a]
    bad = dataclasses.replace(off, latency_steps=8, servo_gain_scale=0.3, obs_noise_std=0.02, ft_noise_std_n=2.0)
    c, rec_c = gap.real_curves(pol.sb3, 2, bad, seed=5, time_limit_s=10.0)
    worse = gap.gap_metrics(a, c, 0.05)
    assert worse["rmse_rad"] > 0.2, worse
    assert worse["real"]["goal_reached_rate"] < 1.0 or worse["steps_to_goal_diff"] >= 8
    # Latency: nothing reaches the arms for the first 8 steps.
    assert all(abs(x[8]) < 0.02 for x in c.angles)


def test_sim_set_goes_over_the_training_env_and_bad_scenes_are_refused(opening, monkeypatch):
    pol = dataclasses.replace(opening[0], env="unscrew", env_overrides={"mode": "kinematic"}, source={})
    seen = []

    def stop(params, env_name, overrides, *args, **kwargs):
        seen.append((env_name, overrides))
        raise KeyboardInterrupt  # the sim side is not run here

    monkeypatch.setattr(gap, "sim_curves", stop)
    with pytest.raises(KeyboardInterrupt):
        gap.run_gap(pol, runs=1, out_dir=None, sim_overrides={"obs_noise": 0.0})
    assert seen == [("unscrew", {"mode": "kinematic", "obs_noise": 0.0})]
    with pytest.raises(gap.UserError, match="'unscrew_thread'.*kinematic mode has no dynamics"):
        gap.run_gap(pol, runs=1, out_dir=None, sim_env="unscrew_thread", sim_overrides={"mode": "kinematic"})
    assert len(seen) == 1  # refused before the sim side


def test_run_gap_writes_fig11_and_json(opening, kin_env, tmp_path):
    """Fig. 11 under every imperfection but the held-out cap friction: at the nominal friction the
    opening policy must reach pi in the "real" stand-in. (Under the held-out 0.6-0.8 N*m a dry cap
    lags the grippers and the arms can run out of reach just short of the goal, a real effect the
    default realism keeps; `test_realism_draws_and_hooks` checks those draws.)"""
    pol, _ = opening
    realism = dataclasses.replace(RealismConfig(), friction_range_nm=None)
    assert realism.latency_steps > 0 and realism.pitch_ranges_mm_per_turn is not None  # the rest stays on
    res = gap.run_gap(pol, runs=2, out_dir=tmp_path, realism=realism, seed=0, sim_batched=_batched(kin_env))
    assert (tmp_path / "fig11.png").stat().st_size > 10_000
    saved = json.loads((tmp_path / "gap.json").read_text())
    assert saved["rmse_rad"] == pytest.approx(res["rmse_rad"])
    for key in ("rmse_rad", "steps_to_goal_diff", "final_angle_gap_rad", "realism", "policy", "sim_env"):
        assert key in saved, key
    assert saved["sim"]["success_rate"] == 1.0 and saved["sim_env"]["config"]["mode"] == "kinematic"
    assert saved["realism"] == json.loads(json.dumps(realism.to_dict())) and saved["policy"]["kind"] == "sb3_zip"
    assert len(saved["real"]["records"]) == 2 and len(saved["curve_sim"]["mean"]) == saved["steps"]
    for r in saved["real"]["records"]:
        assert r["realism_draws"]["friction_nm"] is None  # the scene's nominal cap friction
        assert r["realism_draws"]["pitch_mm_per_turn"] is not None
    # The opening policy does reach pi in the "real" stand-in, more slowly than in the kinematic sim.
    assert saved["real"]["goal_reached_rate"] == 1.0 and saved["steps_to_goal_diff"] > 0
    assert 0.05 < saved["rmse_rad"] < 1.5


@pytest.mark.slow
def test_grid_writes_pitch_and_friction_per_world(thread_env):
    env, reset, step, _ = _batched(thread_env)
    pitch = jnp.array([1.5, 2.5, 3.5, 4.5]) * MM_PER_TURN_TO_M_PER_RAD
    s = reset(jax.random.split(jax.random.PRNGKey(0), 4))
    s = s.replace(info={**s.info, "pitch": pitch.astype(jnp.float32), "friction": jnp.full(4, 0.3, jnp.float32)})
    a = jnp.tile(jnp.asarray(OPENING, jnp.float32), (4, 1))
    for _ in range(10):
        s = step(s, a)
    q = np.asarray(s.pipeline_state.qpos)
    ratio = np.abs(q[:, env.ids.cap_slide_qpos] / q[:, env.ids.cap_hinge_qpos])
    np.testing.assert_allclose(ratio, np.asarray(pitch), rtol=0.05)


@pytest.mark.slow
def test_grid_covers_every_cell_and_writes_heatmaps(opening, thread_env, tmp_path):
    pol, folder = opening
    P, F = [1.5, 4.5], [0.05, 1.0]
    res = robustness.run_grid({"zip": pol, "checkpoint": folder}, P, F, tmp_path, episodes=1,
                              batched=_batched(thread_env))
    assert (tmp_path / "robustness.png").stat().st_size > 10_000
    saved = json.loads((tmp_path / "robustness.json").read_text())
    assert saved["pitches_mm_per_turn"] == P and saved["frictions_nm"] == F
    assert set(saved["policies"]) == {"zip", "checkpoint"}
    for r in saved["policies"].values():
        rate = np.array(r["success_rate"])
        assert rate.shape == (2, 2) and np.isfinite(rate).all()
        assert rate.min() == 1.0  # a steady opening action opens the cap in every cell
        steps = np.array(r["steps_to_goal_mean"], float)
        assert steps.shape == (2, 2) and (steps > 20).all() and (steps < 100).all()
    _, _, cell = robustness.world_table(np.array(P), np.array(F), 3)
    np.testing.assert_array_equal(np.bincount(cell), [3, 3, 3, 3])
    assert res["policies"]["zip"]["overall_success_rate"] == 1.0


def test_real_side_grid_applies_each_cell_and_writes_its_own_files(opening, tmp_path):
    pol, _ = opening
    P, F = np.array([1.5, 4.5]), np.array([0.5])  # a cap friction well inside the pads' 1.2 N*m grip
    pitch, fric, _ = robustness.world_table(P, F, 1)
    ok, steps, draws = robustness.real_grid_episodes(pol.sb3, pitch, fric)
    assert [d["pitch_mm_per_turn"] for d in draws] == pytest.approx(P.tolist())
    assert [d["friction_nm"] for d in draws] == pytest.approx([0.5, 0.5])
    # A steady opening action opens the gentle thread; steps count to the goal (or the limit).
    limit = robustness.real_step_limit()
    assert limit == 200  # the stage's 20 s at 0.1 s a control step
    assert ok[0] and 20 < steps[0] < limit and (steps <= limit).all()
    res = robustness.run_grid({"zip": pol}, P, F, tmp_path, episodes=1, side="real")
    assert (tmp_path / "robustness_real.png").stat().st_size > 10_000 and not (tmp_path / "robustness.png").exists()
    assert np.array(res["policies"]["zip"]["success_rate"]).shape == (2, 1) and res["side"] == "real"
    saved = json.loads((tmp_path / "robustness_real.json").read_text())
    assert saved["realism"]["pitch_ranges_mm_per_turn"] == saved["realism"]["friction_range_nm"] == "per cell"
    with pytest.raises(ValueError, match="sim side only"):
        robustness.run_grid({"zip": pol}, P, F, None, side="real", batch_size=4)
    with pytest.raises(ValueError, match="side"):
        robustness.run_grid({"zip": pol}, P, F, None, side="both")


def test_grid_steps_the_policies_training_physics():
    """The MJX grid steps the physics its policies trained with (step, integrator, servo ramp),
    not the env's default, and leaves out their DR ranges and noise (each cell is one world);
    policies of different physics are refused by name, and one of another env adds nothing."""
    def pol(env, **overrides):
        return robustness.policies.LoadedPolicy(params={}, sb3=None, env=env, env_overrides=overrides,
                                                source={})

    study = {"timestep_s": 0.0125, "n_substeps": 8, "integrator": "implicitfast", "ctrl_ramp": True}
    dr = pol("unscrew_thread", **study, pitch_range_m_per_rad=[3e-4, 5e-4], obs_noise=0.01)
    nominal = pol("unscrew_thread", **study)
    kinematic = pol("unscrew", mode="kinematic")
    assert robustness.training_physics({"dr": dr, "no_dr": nominal, "kin": kinematic}) == study
    coarse = pol("unscrew_thread", **{**study, "n_substeps": 12})
    with pytest.raises(robustness.GridPhysicsError, match="'dr' and 'coarse'.*n_substeps"):
        robustness.training_physics({"dr": dr, "coarse": coarse})
