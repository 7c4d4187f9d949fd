"""The project adds one top-level import name, `bottlefarm`; its folders install beneath it."""

import subprocess
import sys

FOLDERS = ("common", "assets", "mjx_env", "train", "deploy", "pipeline", "evaluation", "bench")


def test_only_bottlefarm_is_importable_from_another_folder(tmp_path):
    code = (
        "import importlib, sys\n"
        f"for name in {FOLDERS!r}:\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except ModuleNotFoundError:\n"
        "        pass\n"
        "    else:\n"
        "        sys.exit(f'top-level {name!r} is importable: ' + sys.modules[name].__file__)\n"
        "    importlib.import_module('bottlefarm.' + name)\n"
        "print('ok')\n"
    )
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}  # no PYTHONPATH: the install alone
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stdout + out.stderr
