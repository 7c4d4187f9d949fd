"""Every bad input ends in one named error: exit status 2, one line `bottlefarm <cmd>: error: ...`
that says what was wrong and what to do, no traceback, nothing written or changed on disk.

One table (`CASES`) drives the CLI rows: each builds its inputs in a fresh folder (the working
directory of the call, so default output paths land there too), runs `cli.main` in-process, and
compares a snapshot of the folder's files (paths, sizes and SHA-256) before and after. A few rows
also run in a fresh interpreter (`python -m bottlefarm.cli`), where the top level would print a
traceback. The sweep the resume and deploy rows use is trained once for the module, with the
shapes of tests/test_farm.py (so its compiled chunk program is shared through the cache).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import pathlib
import re
import shutil
import subprocess
import sys
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import pytest

from bottlefarm import cli
from bottlefarm.train import loop, sweep

ROOT = pathlib.Path(__file__).resolve().parents[1]
QUICK = str(ROOT / "configs/quick.yaml")
# tests/test_farm.py's shapes (4 runs, chunks of 2 updates of 512 steps); 4 updates = 2 chunks.
SETS = ["n_runs=4", "total_timesteps=2048", "chunk_updates=2"]
DIVERGING = "learning_rates=[1.0e-3, 1.0e-3, 1.0e-3, 1.0e+30]"  # run 3 fails at update 1


# --- fixtures ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> pathlib.Path:
    """A sweep stopped after its first chunk (updates 1-2 of 4), run 3 marked failed at update 1."""
    out = tmp_path_factory.mktemp("refusals") / "sweep"
    cfg = sweep.load_sweep(QUICK, [*SETS, DIVERGING, f"out={out}"])
    loop.run_sweep(cfg, max_chunks=1, show_progress=False)
    assert json.loads((out / "status.json").read_text())["failed_runs"] == [3]
    return out


class _Env(gym.Env):
    """Spaces only: SB3 builds and saves a PPO on it without stepping."""

    def __init__(self, obs_size: int, action_size: int):
        self.observation_space = gym.spaces.Box(-2.0, 2.0, (obs_size,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (action_size,), np.float32)

    def reset(self, *, seed=None, options=None):
        return np.zeros(self.observation_space.shape, np.float32), {}

    def step(self, action):
        raise RuntimeError("never stepped")


def sb3_zip(path: pathlib.Path, obs_size: int = 24, action_size: int = 2) -> pathlib.Path:
    from stable_baselines3 import PPO

    PPO("MlpPolicy", _Env(obs_size, action_size), device="cpu").save(path)
    return path


# --- the table -----------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Case:
    id: str
    setup: Callable[[pathlib.Path, pathlib.Path], list[str]]
    """(folder, trained sweep) -> argv; writes the row's bad input into folder."""
    words: tuple[str, ...]
    """Key words of the message (regular expressions)."""
    command: str
    """The subcommand named in the message."""
    needs_sweep: bool = False


def _write(folder: pathlib.Path, name: str, text: str | bytes) -> str:
    path = folder / name
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return str(path)


def _copy(trained: pathlib.Path, folder: pathlib.Path) -> pathlib.Path:
    out = folder / "sweep"
    shutil.copytree(trained, out)
    return out


def _brax_folder(folder: pathlib.Path) -> str:
    """What `train --trainer brax` leaves: its status, no metrics.csv, no checkpoints."""
    _write(folder, "brax_status.json", '{"trainer": "brax"}')
    return str(folder)


def _damaged(trained: pathlib.Path, folder: pathlib.Path, name: str, text: str) -> pathlib.Path:
    """A copy of the trained sweep with `name` (relative to it) overwritten by `text`."""
    out = _copy(trained, folder)
    (out / name).write_text(text)
    return out


def _damaged_resume(name: str, damage: Callable[[pathlib.Path], None]):
    def setup(folder, trained):
        out = _copy(trained, folder)
        damage(out / name)
        return ["train", "--resume", "--out", str(out), "--no-progress"]
    return setup


def _truncate(path: pathlib.Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _pickled(path: pathlib.Path) -> None:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["leaf_00000"] = np.array([{"a": 1}], dtype=object)  # np.load refuses pickles
    np.savez(path, **arrays)


def _bad_metrics_line(path: pathlib.Path) -> None:
    lines = path.read_text().splitlines(keepends=True)
    lines.insert(2, "0,oops,512,0\n")
    path.write_text("".join(lines))


def _checkpoint_of_obs_size(folder: pathlib.Path, obs_size: int) -> str:
    """A sweep folder whose one run's checkpoint is a network of `obs_size` inputs (another task's)."""
    import jax

    from bottlefarm.train import networks, results

    params = jax.tree_util.tree_map(np.asarray, networks.init_params(jax.random.PRNGKey(0), obs_size, 2))
    meta = {"network": {"obs_size": obs_size, "action_size": 2, "hidden_sizes": [64, 64], "activation": "tanh",
                        "log_std": [0.0, 0.0], "action_low": -1.0, "action_high": 1.0},
            "env": "unscrew", "env_overrides": {"mode": "kinematic"}, "sweep": "other", "run": 0,
            "env_steps": 512, "n_updates": 1, "ep_rew_mean": -1.0, "failed": False}
    results.write_run_checkpoint(folder / "other" / "checkpoints" / "run_000", "params", params, meta)
    return str(folder / "other")


def _train(*sets: str) -> Callable:
    return lambda folder, trained: ["train", "--config", QUICK, "--no-progress",
                                    *[x for s in sets for x in ("--set", s)]]


# Config errors that load_sweep names by key (train --set ...): what the farm refuses before any env.
CONFIG_ROWS = [
    (["n_run=3"], r"unknown sweep config key.*n_run.*allowed keys.*n_runs"),
    (["ppo.lr=0.1"], r"'ppo'.*unknown PPOConfig key.*lr.*learning_rate"),
    (["n_runs=four"], r"'n_runs': expected a whole number, got str 'four'$"),
    (["total_timesteps=1e5"],
     r"'total_timesteps': expected a whole number, got float 100000\.0 \(write 100000\)"),
    (["n_runs=0"], r"'n_runs': must be >= 1"),
    (["ppo.batch_size=100"], r"'ppo'.*batch_size.*must divide"),
    (["ppo.gamma=1.5"], r"'ppo'.*gamma must be in \[0, 1\]"),
    (["ppo.learning_rate=.inf"], r"'ppo'.*learning_rate must be a finite number, got inf"),
    (["ppo.ent_coef=.nan"], r"'ppo'.*ent_coef must be a finite number"),
    (["ppo.ent_coef=nan"],
     r"'ppo': PPOConfig\.ent_coef: expected a number, got str 'nan' \(YAML read 'nan' as text.*\.nan"),
    (["learning_rates=[1.0e-3, .inf]", "n_runs=2"], r"'learning_rates': values must be finite"),
    (["total_timesteps=100"], r"'total_timesteps': 100 is less than one PPO update.*= 512.*total_timesteps >= 512"),
    (["env=bottle"], r"'env': got 'bottle'; allowed: \['unscrew', 'unscrew_thread'\]"),
    (["env=unscrew_thread"], r"'env_overrides.mode'.*kinematic"),
    (["env_overrides.pitch=0.1"], r"'env_overrides'.*unknown task option.*pitch_range_m_per_rad"),
    (["env_overrides.friction_range_nm=[0.5, 0.1]"], r"friction_range_nm.*low <= high"),
    (["env_overrides.n_substeps=2.5"], r"task config n_substeps: expected a whole number, got float 2\.5"),
    (["env_overrides.friction_range_nm=0.3"],
     r"friction_range_nm: expected a \[low, high\] pair of finite numbers, got float 0\.3"),
    (["env_overrides.max_delta_rad=abc"], r"max_delta_rad: expected a finite number, got str 'abc'$"),
    (["env_overrides.grip_torque_range_nm=[0, 1]"], r"grip_torque_range_nm=\(0\.0, 1\.0\): need 0 < low"),
    (["env_overrides.friction_range_nm=[0.1, .inf]"],
     r"friction_range_nm: expected a \[low, high\] pair of finite numbers, got list \[0\.1, inf\]"),
    (["env_overrides.action_noise_std=.inf"], r"action_noise_std: expected a finite number, got float inf"),
    (["env_overrides.k_f_m_per_n=5.0e-4"], r"k_f_m_per_n=0\.0005: need a negative gain.*force_control: false"),
    (["env_overrides.release_angle_rad=-1"], r"release_angle_rad=-1: must be in \(0, 2 pi\]"),
    (["env_overrides.max_delta_rad=0"], r"max_delta_rad=0: must be > 0"),
    (["env_overrides.integrator=rk4"], r"integrator='rk4'; expected one of euler, implicitfast"),
    (["env_overrides.pitch_range_m_per_rad=[2.0, 3.5]"],
     r"pitch_range_m_per_rad=\(2\.0, 3\.5\): the pitch is in m per rad, at most 0\.01; 2\.7 mm per turn is"),
    (["learning_rates=[1.0e-3]"], r"'learning_rates': needs one value per run \(n_runs=8\)"),
    (["ent_coefs=[0, 0, 0, 0, 0, 0, 0, -1]"], r"'ent_coefs': values must be >= 0"),
    (["pitch_ranges_m_per_rad=[[3.0e-4, 4.0e-4]]"],
     r"'pitch_ranges_m_per_rad': needs one \[low, high\] range per run \(n_runs=8\), got 1"),
    (["n_runs=2", "friction_ranges_nm=[[0.1, 0.2], [0.5, 0.4]]"], r"'friction_ranges_nm': run 1: low 0.5 > high 0.4"),
    (["n_runs=1", "pitch_ranges_m_per_rad=[[0.0, 3.0e-4]]"], r"'pitch_ranges_m_per_rad': run 0: low must be > 0"),
    (["n_runs=1", "friction_ranges_nm=[[-0.1, 0.2]]"], r"'friction_ranges_nm': run 0: low must be >= 0"),
    (["n_runs=1", "friction_ranges_nm=[0.1, 0.2]"],
     r"'friction_ranges_nm': run 0: expected a \[low, high\] pair, got 0.1"),
    (["n_runs=1", "pitch_ranges_m_per_rad=[[3e-4, four]]"],
     r"'pitch_ranges_m_per_rad': run 0: expected finite numbers, got \[0.0003, 'four'\]"),
    (["friction_ranges_nm=0.3"],
     r"'friction_ranges_nm': expected a list of \[low, high\] pairs, one per run, or null, got float 0\.3"),
    (["ppo.hidden_sizes=64"], r"PPOConfig\.hidden_sizes: expected a list of whole numbers, got int 64"),
    (["n_runs=true"], r"'n_runs': expected a whole number, got bool True"),
    (["name=a/b"], r"'name'"),
    (["chunk_updates"], r"--set expects key=value"),
    (["n_runs=[1"], r"--set n_runs=\[1: not valid YAML at line 1"),
]

CASES = [
    *[Case(f"set:{' '.join(sets)}", _train(*sets), (match,), "train") for sets, match in CONFIG_ROWS],
    Case("yaml-syntax", lambda f, t: ["train", "--config", _write(f, "bad.yaml", "name: [quick\nn_runs: 2\n")],
         (r"sweep config .*bad\.yaml: not valid YAML at line \d+", "fix it"), "train"),
    Case("yaml-tab", lambda f, t: ["train", "--config", _write(f, "tab.yaml", "name: x\nppo:\n\tn_envs: 4\n")],
         (r"tab\.yaml: not valid YAML at line 3, column 1", "never tabs"), "train"),
    Case("config-missing", lambda f, t: ["train", "--config", str(f / "none.yaml")],
         (r"none\.yaml does not exist", r"shipped config \(.*paper_full_dr.*quick"), "train"),
    Case("config-folder", lambda f, t: ["train", "--config", str(f)], ("is a folder, not a YAML file",), "train"),
    Case("resume-no-saved-config", lambda f, t: ["train", "--resume", "--out", str(f / "nothing")],
         (r"nothing/config\.yaml does not exist", "--out <the sweep's folder>"), "train"),
    Case("resume-state-truncated", _damaged_resume("state.npz", _truncate),
         (r"state\.npz is damaged", "put back a good copy", "--out"), "train", needs_sweep=True),
    Case("resume-state-empty", _damaged_resume("state.npz", lambda p: p.write_bytes(b"")),
         (r"state\.npz is damaged",), "train", needs_sweep=True),
    Case("resume-state-garbage", _damaged_resume("state.npz", lambda p: p.write_bytes(os.urandom(4096))),
         (r"state\.npz is damaged",), "train", needs_sweep=True),
    Case("resume-state-pickled", _damaged_resume("state.npz", _pickled),
         (r"state\.npz is damaged", "pickle"), "train", needs_sweep=True),
    Case("resume-status-json", _damaged_resume("status.json", lambda p: p.write_text('{"updates_done": 2,')),
         (r"status\.json is damaged", "not JSON", "delete status.json and resume again"), "train", needs_sweep=True),
    Case("resume-metrics-csv", _damaged_resume("metrics.csv", _bad_metrics_line),
         (r"metrics\.csv is damaged", "line 3"), "train", needs_sweep=True),
    Case("resume-metrics-header", _damaged_resume("metrics.csv", lambda p: p.write_text("a,b\n1,2\n")),
         (r"metrics\.csv is damaged", "header"), "train", needs_sweep=True),
    Case("import-obs-10", lambda f, t: ["deploy", "--import", str(sb3_zip(f / "p10.zip", 10)), "--out", str(f / "imp")],
         ("10 observations", "needs 24 observations"), "deploy"),
    Case("import-action-3", lambda f, t: ["deploy", "--import", str(sb3_zip(f / "a3.zip", 24, 3)),
                                          "--out", str(f / "imp")],
         ("3 actions", "2 actions"), "deploy"),
    Case("pipeline-obs-10", lambda f, t: ["pipeline", "--policy", str(sb3_zip(f / "p10.zip", 10)),
                                          "--out", str(f / "pipe"), "--runs", "1"],
         ("10 observations", "needs 24 observations"), "pipeline"),
    Case("pipeline-truncated-zip", lambda f, t: ["pipeline", "--policy", _write(
        f, "cut.zip", (sb3_zip(f / "good.zip")).read_bytes()[:3000]), "--out", str(f / "pipe"), "--runs", "1"],
         ("not a loadable SB3 PPO zip", "bottlefarm deploy"), "pipeline"),
    Case("pipeline-missing-zip", lambda f, t: ["pipeline", "--policy", str(f / "none.zip"), "--out", str(f / "pipe")],
         ("not found", "bottlefarm deploy"), "pipeline"),
    Case("pipeline-spawn-no-rrd", lambda f, t: ["pipeline", "--policy", str(f / "none.zip"), "--no-rrd",
                                                "--spawn", "--out", str(f / "pipe")],
         ("--spawn", "--no-rrd"), "pipeline"),
    Case("pipeline-seed", lambda f, t: ["pipeline", "--policy", str(f / "none.zip"), "--seed", "-1",
                                        "--out", str(f / "pipe")],
         ("--seed", ">= 0"), "pipeline"),
    Case("pipeline-runs", lambda f, t: ["pipeline", "--policy", str(f / "none.zip"), "--runs", "0",
                                        "--out", str(f / "pipe")],
         ("--runs", ">= 1"), "pipeline"),
    Case("deploy-failed-run", lambda f, t: ["deploy", str(_copy(t, f)), "--run", "3", "--out", str(f / "p.zip")],
         ("run 3 .* marked failed", "update 1", "--best", "--allow-failed"), "deploy", needs_sweep=True),
    Case("deploy-obs-10-checkpoint", lambda f, t: ["deploy", _checkpoint_of_obs_size(f, 10), "--out", str(f / "p.zip")],
         ("10 observations", "needs 24 observations"), "deploy"),
    Case("deploy-no-sweep", lambda f, t: ["deploy", str(f / "none"), "--out", str(f / "p.zip")],
         ("none does not exist", "results/<sweep> folder"), "deploy"),
    Case("deploy-not-a-sweep", lambda f, t: ["deploy", str(f), "--out", str(f / "p.zip")],
         ("no checkpoints/ folder",), "deploy"),
    Case("deploy-damaged-params-json", lambda f, t: ["deploy", str(_damaged(t, f, "checkpoints/run_001/params.json",
                                                                            "garbage")), "--out", str(f / "p.zip")],
         (r"run_001/params\.json is damaged", "--run N"), "deploy", needs_sweep=True),
    Case("deploy-import-with-sweep", lambda f, t: ["deploy", "results/x", "--import", "p.zip", "--format", "onnx"],
         ("--import .* takes only --out", "drop a sweep folder, --format onnx"), "deploy"),
    Case("deploy-format", lambda f, t: ["deploy", str(f), "--format", "onnx", "--out", "x.zip"],
         ("writes a .onnx file",), "deploy"),
    Case("gap-obs-10", lambda f, t: ["gap", "--policy", str(sb3_zip(f / "p10.zip", 10)), "--out", str(f / "gap")],
         ("10 observations", "needs 24 observations"), "gap"),
    Case("gap-runs", lambda f, t: ["gap", "--policy", str(f / "none.zip"), "--runs", "0"], ("--runs 0",), "gap"),
    Case("gap-time-limit", lambda f, t: ["gap", "--policy", str(f / "none.zip"), "--real-time-limit-s", "0"],
         ("--real-time-limit-s 0.0", "> 0 s"), "gap"),
    Case("gap-flat-pitch", lambda f, t: ["gap", "--policy", str(f / "none.zip"), "--out", str(f / "gap"),
                                         "--realism", "pitch_ranges_mm_per_turn=[1.8, 2.0]"],
         (r"pitch_ranges_mm_per_turn=\[1.8, 2.0\]", r"\[\[1.8, 2.0\], \[3.5, 4.0\]\]"), "gap"),
    Case("gap-scalar-friction", lambda f, t: ["gap", "--policy", str(f / "none.zip"), "--out", str(f / "gap"),
                                              "--realism", "friction_range_nm=0.7"],
         (r"friction_range_nm=0.7", r"\[low, high\] pair"), "gap"),
    Case("gap-bad-yaml", lambda f, t: ["gap", "--policy", str(f / "none.zip"), "--realism", "latency_steps=[1"],
         (r"--realism latency_steps=\[1: not valid YAML at line 1",), "gap"),
    *[Case(f"bench-{what}{opt}",
           lambda f, t, what=what, opt=opt, v=v: ["bench", what, opt, v, "--out", str(f / "b.json")],
           (f"{opt} {v}: must be at least",), f"bench {what}") for what, opt, v in (
        ("env", "--steps", "0"), ("env", "--batch-sizes", "0"), ("farm", "--sb3-steps", "1"),
        ("farm", "--sb3-procs", "0"), ("farm", "--runs", "0"), ("farm", "--timesteps", "0"),
        ("quickstart", "--max-other", "-0.5"), ("quickstart", "--runs", "0"))],
    Case("bench-env--tests", lambda f, t: ["bench", "env", "--tests"],
         ("--tests is an option of `bench quickstart`, not of `bench env`",), "bench env"),
    Case("bench-quickstart--sb3-procs", lambda f, t: ["bench", "quickstart", "--sb3-procs", "2"],
         (r"--sb3-procs is an option of `bench farm`",), "bench quickstart"),
    *[Case(f"{argv[0]}{[a for a in argv if a.startswith('--')][-1]}", lambda f, t, argv=argv: argv, (words,),
           argv[0]) for argv, words in (  # relative paths: the test runs in its own folder
        (["quickstart", "--pipeline-runs", "0"], r"--pipeline-runs 0: must be at least 1 \(full-task runs\)"),
        (["quickstart", "--gap-runs", "-1"], "--gap-runs -1: must be at least 1"),
        (["compare", "none", "--converge-tol", "1.5"],
         r"converge tolerance 1.5 \(--converge-tol\): need a fraction .* in \(0, 1\)"),
        (["gap", "--heldout", "--policy", "a=none.zip", "--jobs", "0"], "--jobs 0: must be at least 1"),
        (["gap", "--heldout", "--policy", "a=none.zip", "--resume"], r"--resume: .*episodes\.jsonl does not exist"),
        (["gap", "--heldout", "--policy", "a=none.zip", "--servo-gain-scale", "0"], r"servo_gain_scale.: 0\.0.*\(0, 1"),
        (["gap", "--grid", "--policy", "none.zip", "--pitches", "0"], "--pitches 0: must be at least 1"),
        (["gap", "--grid", "--policy", "none.zip", "--episodes", "0"], "--episodes 0: must be at least 1"),
        (["gap", "--grid", "--policy", "none.zip", "--batch-size", "0"], "--batch-size 0: must be at least 1"),
        (["gap", "--grid", "--policy", "none.zip", "--side", "real", "--batch-size", "8"],
         r"side='real' .*\(--batch-size\) apply to the MJX sim side only"),
        (["gap", "--grid", "--policy", "none.zip", "--pitch-range", "3", "2"], "--pitch-range 3 2: need 0 < LOW"),
        (["gap", "--grid", "--policy", "none.zip", "--friction-range", "0", "1"], "--friction-range 0 1"),
    )],
    Case("plot-missing", lambda f, t: ["plot", "fig10", str(f / "none")], ("metrics.csv not found",), "plot"),
    *[Case(f"{argv[0]}-brax-folder", lambda f, t, argv=argv: [*argv, _brax_folder(f)], (words,), argv[0])
      for argv, words in ((["plot", "fig10"], "holds a `--trainer brax` run, which keeps no metrics.csv"),
                          (["compare"], "holds a `--trainer brax` run"),
                          (["deploy"], "holds a `--trainer brax` run, which saves no checkpoints"))],
    *[Case(f"{cmd}-config-{kind}", lambda f, t, cmd=cmd, text=text: [
        *cmd.split(), str(_damaged(t, f, "config.yaml", text)), "--out", str(f / "new" / "x.png")],
        (r"config\.yaml is damaged", words), cmd.split()[0], needs_sweep=True)
      for cmd in ("plot fig10", "compare") for kind, text, words in (
          ("not-a-mapping", "garbage\n", "expected a sweep config mapping"),
          ("not-yaml", "a: [\n", "not valid YAML"))],
    Case("plot-status-json", lambda f, t: ["plot", "fig10", str(_damaged(t, f, "status.json", "{")),
                                           "--out", str(f / "new" / "x.png")],
         (r"status\.json is damaged",), "plot", needs_sweep=True),
    Case("train-no-config", lambda f, t: ["train", "--no-progress"],
         ("give a sweep with --config", "quick"), "train"),
    Case("train-brax-resume", lambda f, t: ["train", "--config", QUICK, "--trainer", "brax", "--resume"],
         ("--resume is the farm's",), "train"),
    Case("pipeline-sweep-folder", lambda f, t: ["pipeline", "--policy", str(_copy(t, f)), "--out", str(f / "pipe")],
         ("is a folder", r"bottlefarm deploy .*sweep --out policy\.zip"), "pipeline", needs_sweep=True),
    *[Case(f"gap{'-' + mode if mode else ''}-seed", lambda f, t, mode=mode: [
        "gap", *([f"--{mode}"] if mode else []), "--policy", "none.zip", "--seed", "-1"],
        ("--seed -1: must be at least 0",), "gap") for mode in ("", "grid", "heldout")],
    Case("gap-sim-env", lambda f, t: ["gap", "--policy", "none.zip", "--sim-env", "foo"],
         ("--sim-env 'foo': unknown env", "unscrew_thread"), "gap"),
    Case("gap-missing-policy", lambda f, t: ["gap", "--policy", "none.zip", "--out", "g"],
         ("policy none.zip does not exist", "bottlefarm deploy"), "gap"),
    Case("gap-label-without-grid", lambda f, t: ["gap", "--policy", "a=" + str(sb3_zip(f / "p.zip")), "--out", "g"],
         ("does not exist", "LABEL=PATH names a policy only for `gap --grid` and `gap --heldout`"), "gap"),
    Case("gap-failed-run", lambda f, t: ["gap", "--policy", str(_copy(t, f) / "checkpoints" / "run_003"),
                                         "--out", "g"],
         ("run 3 was marked failed", "--allow-failed"), "gap", needs_sweep=True),
    Case("compare-missing", lambda f, t: ["compare", str(f / "none")], ("not found",), "compare"),
]


def snapshot(folder: pathlib.Path) -> dict[str, tuple[int, str]]:
    """{relative path: (size, sha256)} of every file and folder under `folder`."""
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        out[rel] = (-1, "dir") if p.is_dir() else (p.stat().st_size, hashlib.sha256(p.read_bytes()).hexdigest())
    return out


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_refused_with_one_message_and_nothing_written(case, request, tmp_path, monkeypatch, capsys):
    trained = request.getfixturevalue("trained") if case.needs_sweep else None
    monkeypatch.chdir(tmp_path)
    argv = case.setup(tmp_path, trained)
    before = snapshot(tmp_path)
    capsys.readouterr()
    assert cli.main(argv) == 2
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"bottlefarm {case.command}: error: "), err
    for word in case.words:
        assert re.search(word, err), (word, err)
    assert snapshot(tmp_path) == before


# --- a fresh interpreter: the top level prints no traceback (and shows one with --debug) -------------

def _run(args: list[str], cwd: pathlib.Path, **env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bottlefarm.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300, env={**os.environ, "BOTTLEFARM_JAX_CACHE": "off", **env})


@pytest.mark.slow
def test_top_level_has_no_traceback_unless_debug(tmp_path, trained):
    bad = _write(tmp_path, "bad.yaml", "name: x\nppo:\n\tn_envs: 4\n")
    cut = _write(tmp_path, "cut.zip", sb3_zip(tmp_path / "good.zip").read_bytes()[:3000])
    out = _copy(trained, tmp_path)
    _truncate(out / "state.npz")
    before = snapshot(tmp_path)
    for args, word in ((["train", "--config", bad], "never tabs"),
                       (["pipeline", "--policy", cut, "--out", str(tmp_path / "pipe")], "not a loadable"),
                       (["train", "--resume", "--out", str(out)], "state.npz is damaged")):
        r = _run(args, tmp_path)
        assert r.returncode == 2 and "Traceback" not in r.stderr and word in r.stderr, r.stderr[-3000:]
    r = _run(["train", "--config", bad], tmp_path, BOTTLEFARM_DEBUG="1")
    assert r.returncode != 0 and "Traceback" in r.stderr and "SweepConfigError" in r.stderr
    r = _run(["--debug", "train", "--config", bad], tmp_path)
    assert r.returncode != 0 and "Traceback" in r.stderr
    assert snapshot(tmp_path) == before


# --- what is accepted instead ------------------------------------------------------------------

def test_resume_without_config_reads_the_saved_one(tmp_path, trained, capsys):
    """`train --resume --out DIR` finishes the sweep from DIR/config.yaml; metrics.csv keeps LF."""
    out = _copy(trained, tmp_path)
    assert cli.main(["train", "--resume", "--out", str(out), "--no-progress"]) == 0
    status = json.loads((out / "status.json").read_text())
    assert status["done"] and status["updates_done"] == 4 and status["failed_runs"] == [3]
    data = (out / "metrics.csv").read_bytes()
    assert b"\r" not in data and data.count(b"\n") == 1 + 4 * 4
    # --set that differs from the saved config is refused, naming the key
    capsys.readouterr()
    assert cli.main(["train", "--resume", "--out", str(out), "--set", "seed=3"]) == 2
    assert "config differs" in capsys.readouterr().err


def test_deploy_allow_failed_records_the_failure(tmp_path, trained):
    from bottlefarm.deploy import convert

    out = tmp_path / "failed.zip"
    assert cli.main(["deploy", str(trained), "--run", "3", "--allow-failed", "--out", str(out)]) == 0
    meta = convert.read_metadata(out)
    assert meta["failed"] is True and meta["failed_at_update"] == 1 and meta["env_steps"] == 0
    assert cli.main(["deploy", str(trained), "--run", "0", "--out", str(tmp_path / "ok.zip")]) == 0
    meta = convert.read_metadata(tmp_path / "ok.zip")
    assert meta["failed"] is False and meta["env_steps"] == 2 * 512


@pytest.mark.parametrize("field, value, words", [
    ("x_range_m", (math.nan, 0.7), "finite"),
    ("y_range_m", (0.0, math.inf), "finite"),
    ("x_range_m", (0.2, 0.4), "table top, x in [0.55, 1.15]"),
    ("y_range_m", (0.3, 0.8), "table top, y in [-0.50, 0.50]"),
    ("x_range_m", (0.7, 0.62), "low > high"),
    ("seed", -1, "--seed"),
])
def test_pipeline_config_refuses_placements_off_the_table(field, value, words):
    """No command-line option sets the placement ranges; the config refuses them for API callers."""
    from bottlefarm.common.errors import UserError
    from bottlefarm.pipeline import run

    with pytest.raises(UserError, match=re.escape(words)):
        run.PipelineConfig(**{field: value})


def test_debug_after_the_subcommand_shows_the_traceback(tmp_path):
    """`--debug` works before or after the subcommand: the refused input's error propagates."""
    from bottlefarm.train.sweep import SweepConfigError

    bad = _write(tmp_path, "bad.yaml", "name: x\nppo:\n\tn_envs: 4\n")
    for argv in (["--debug", "train", "--config", bad], ["train", "--config", bad, "--debug"]):
        with pytest.raises(SweepConfigError, match="never tabs"):
            cli.main(argv)


def test_python_api_refusals_name_the_argument():
    """Library callers get the same named errors: a task option of the wrong type, an action of the
    wrong shape (twin and MJX env), `load_sweep`'s sets as one string."""
    import jax
    import jax.numpy as jnp

    from bottlefarm import mjx_env
    from bottlefarm.train.sweep import SweepConfigError

    with pytest.raises(ValueError, match=r"n_substeps: expected a whole number, got float 2\.5"):
        mjx_env.make_gym("unscrew", n_substeps=2.5)
    with pytest.raises(ValueError, match=r"friction_range_nm: expected a \[low, high\] pair"):
        mjx_env.make("unscrew", friction_range_nm=0.3)
    env = mjx_env.make_gym("unscrew")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action of shape \(3,\): the task takes 2 values"):
        env.step(np.zeros(3))
    mjx = mjx_env.make("unscrew")
    state = mjx.reset(jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"action of shape \(3,\): the task takes 2 values per world"):
        mjx.step(state, jnp.zeros(3))
    with pytest.raises(SweepConfigError, match=r"expected a list of 'key=value' strings"):
        sweep.load_sweep(QUICK, "n_runs=2")
