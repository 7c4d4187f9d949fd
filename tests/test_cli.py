import os
import pathlib

import pytest

from bottlefarm import cli


def test_compile_cache_default_override_and_off(monkeypatch, tmp_path):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.delenv("BOTTLEFARM_JAX_CACHE", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert cli.enable_compile_cache() == str(tmp_path / ".cache/bottlefarm/jax")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", "/elsewhere")  # an explicit JAX setting wins
    monkeypatch.setenv("BOTTLEFARM_JAX_CACHE", str(tmp_path / "mine"))
    assert cli.enable_compile_cache() == "/elsewhere"
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    assert cli.enable_compile_cache() == str(tmp_path / "mine")
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    monkeypatch.setenv("BOTTLEFARM_JAX_CACHE", "off")
    assert cli.enable_compile_cache() is None
    assert "JAX_COMPILATION_CACHE_DIR" not in os.environ


def _fresh_python(code: str, env_extra: dict) -> str:
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"} | env_extra
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120, check=True)
    return out.stdout.strip().splitlines()[-1]


def test_program_exits_with_the_commands_status_and_runs_exit_handlers():
    # `bottlefarm` is `cli.entry`: main(), then gc.freeze() (the exit skips the final collection)
    # and sys.exit; handlers registered with atexit (rerun, the planning server) must still run.
    import subprocess
    import sys
    from importlib.metadata import entry_points

    assert [e.value for e in entry_points(group="console_scripts", name="bottlefarm")] == ["bottlefarm.cli:entry"]
    code = ("import atexit, sys\nfrom bottlefarm import cli\natexit.register(lambda: print('handler ran'))\n"
            "sys.argv = ['bottlefarm', 'compare', '/no/such/sweep']\ncli.entry()")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert out.stdout.strip().endswith("handler ran")
    assert "bottlefarm compare: error" in out.stderr


@pytest.mark.slow
def test_entry_points_set_the_cpu_scheduler_flag_before_jax():
    # Without it jax 0.10's CPU runtime can deadlock (`bottlefarm train --config configs/quick.yaml`).
    from bottlefarm.mjx_env.xla import CPU_SCHEDULER_FLAG

    code = ("import os\nfrom bottlefarm import cli\n"
            "cli.main(['plot', 'fig10', '/no/such/sweep'])\nprint(os.environ['XLA_FLAGS'])")
    assert _fresh_python(code, {}) == CPU_SCHEDULER_FLAG
    # Flags a user set (e.g. GPU ones) are kept, the CPU flag added.
    assert _fresh_python(code, {"XLA_FLAGS": "--xla_gpu_autotune_level=0"}) == (
        "--xla_gpu_autotune_level=0 " + CPU_SCHEDULER_FLAG)
    code = ("import os\nfrom bottlefarm import mjx_env\nmjx_env.make('unscrew', mode='kinematic')\n"
            "print(os.environ['XLA_FLAGS'])")
    assert _fresh_python(code, {}) == CPU_SCHEDULER_FLAG


def test_split_host_cpu_gives_one_device_per_core_unless_the_count_is_chosen():
    code = ("from bottlefarm.mjx_env.xla import prepare_jax, split_host_cpu\nprepare_jax()\n"
            "n = split_host_cpu({limit})\nimport jax\nprint(n, jax.device_count())")
    cores = min(len(os.sched_getaffinity(0)), 64)
    assert _fresh_python(code.format(limit=64), {}) == f"{cores} {cores}"
    assert _fresh_python(code.format(limit=1), {}) == "1 1"
    assert _fresh_python(code.format(limit=64), {"JAX_NUM_CPU_DEVICES": "3"}) == "None 3"
    forced = {"XLA_FLAGS": "--xla_force_host_platform_device_count=3"}
    assert _fresh_python(code.format(limit=64), forced) == "None 3"
    late = code.replace("n = split_host_cpu", "import jax\njax.devices()\nn = split_host_cpu")
    assert _fresh_python(late.format(limit=64), {}) == "None 1"  # JAX already started: left alone


def test_cpu_device_limit_splits_only_sweeps_without_physics():
    from bottlefarm.train import sweep

    root = pathlib.Path(__file__).resolve().parents[1]
    assert sweep.cpu_device_limit(sweep.load_sweep(root / "configs/quick.yaml", ["n_runs=5"])) == 5
    for name in ("paper.yaml", "paper_no_dr.yaml", "paper_full_dr.yaml"):
        assert sweep.cpu_device_limit(sweep.load_sweep(root / "configs" / name, [])) == 1


def test_prepare_jax_after_jax_warns_when_the_flag_is_missing(monkeypatch):
    import warnings

    import pytest

    from bottlefarm.mjx_env import xla

    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setattr(xla, "_warned", False)
    with pytest.warns(UserWarning, match="imported before"):
        assert xla.prepare_jax() is False  # jax is already imported in the test process
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert xla.prepare_jax() is False  # said once per process


def test_prepare_jax_picks_egl_only_where_libegl_is_found(monkeypatch):
    import ctypes.util

    from bottlefarm.mjx_env.xla import prepare_jax

    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)
    prepare_jax()  # a GPU server without libEGL: mujoco's import must not be pointed at EGL
    assert "MUJOCO_GL" not in os.environ
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: "libEGL.so.1" if name == "EGL" else None)
    prepare_jax()
    assert os.environ["MUJOCO_GL"] == "egl"
    monkeypatch.setenv("MUJOCO_GL", "glfw")
    prepare_jax()  # a user's choice stays
    assert os.environ["MUJOCO_GL"] == "glfw"


# Refused paths of plot, compare and deploy are rows of tests/test_refusals.py's table.


def test_quickstart_names_a_missing_package_before_training(tmp_path, capsys, monkeypatch):
    import importlib.util

    from bottlefarm import quickstart

    quickstart.check_dependencies()  # this environment has them all
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda m, *a: None if m == "rerun" else real(m, *a))
    out = tmp_path / "qs"
    assert cli.main(["quickstart", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "rerun (for pipeline (rerun-sdk))" in err and "pinocchio" not in err
    assert not out.exists()  # failed before the sweep folder or any compile


def test_quickstart_refuses_a_folder_that_holds_no_finished_sweep(tmp_path, capsys):
    out = tmp_path / "qs"
    assert cli.main(["quickstart", "--sweep", str(tmp_path / "nothing"), "--out", str(out)]) == 2
    assert "no status.json and config.yaml there" in capsys.readouterr().err
    half = tmp_path / "half"
    half.mkdir()
    (half / "config.yaml").write_text("name: half\n")
    (half / "status.json").write_text('{"done": false, "updates_done": 4, "n_updates": 12}')
    assert cli.main(["quickstart", "--sweep", str(half), "--out", str(out)]) == 2
    assert "not finished (4 of 12 updates)" in capsys.readouterr().err
    assert cli.main(["quickstart", "--sweep", str(half), "--set", "n_runs=2", "--out", str(out)]) == 2
    assert "--config and --set only apply to the training it skips" in capsys.readouterr().err
    (tmp_path / "earlier" / "sweep").mkdir(parents=True)  # a quickstart's folder, given for its sweep
    (tmp_path / "earlier" / "sweep" / "status.json").write_text("{}")
    assert cli.main(["quickstart", "--sweep", str(tmp_path / "earlier"), "--out", str(out)]) == 2
    assert f"its sweep is --sweep {tmp_path / 'earlier' / 'sweep'}" in capsys.readouterr().err
    assert not out.exists()


def test_version(capsys):
    import pathlib

    import bottlefarm

    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"bottlefarm {bottlefarm.__version__}"
    pyproject = (pathlib.Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
    assert f'\nversion = "{bottlefarm.__version__}"\n' in pyproject  # the package says what pip installed


def test_parse_sets_reads_yaml_values_and_names_the_option():
    import pytest

    from bottlefarm.train.keyvalue import parse_sets

    assert parse_sets(["latency_steps=2", "friction_range_nm=[0.6, 8e-1]", "k_f=-5e-4"], "realism") == {
        "latency_steps": 2, "friction_range_nm": [0.6, 0.8], "k_f": -5e-4}
    with pytest.raises(ValueError, match="--realism expects KEY=VALUE, got 'latency_steps'"):
        parse_sets(["latency_steps"], "realism")
