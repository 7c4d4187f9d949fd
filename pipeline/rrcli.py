"""The `rerun` command line of this environment: running it, and `rerun rrd optimize` in place.

Analytics: rerun 0.41 has no `RERUN_ANALYTICS` variable. Its viewer and CLI record usage events
(sent later to rerun's PostHog) unless `rerun analytics disable` was run once on the machine (it
writes `~/.config/rerun/analytics.json`) or the variable `CI` is set (any value); every call here
sets `CI=1`.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import warnings


def rerun_cli(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    """Run the `rerun` CLI of this environment (next to the interpreter, else `python -m rerun`)
    with `CI=1`, which keeps this background use out of rerun's usage analytics. stdout and
    stderr come back as bytes."""
    exe = pathlib.Path(sys.executable).with_name("rerun")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "rerun"]
    return subprocess.run([*cmd, *args], capture_output=True, env={**os.environ, "CI": "1"}, timeout=timeout_s)


def optimize_rrd(path: pathlib.Path) -> bool:
    """Rewrite `path` in place with `rerun rrd optimize` (chunks compacted, data unchanged).

    rerun 0.41's viewer loads a full run's file as the SDK wrote it only partly ("lazy load
    failed"; its 3D view then shows no robot) and the optimized file whole. On failure this warns
    and keeps the file as written. Returns whether it was rewritten.
    """
    path = pathlib.Path(path)
    tmp = path.with_name(path.name + ".opt")
    try:
        out = rerun_cli("rrd", "optimize", str(path))
        if out.returncode != 0 or not out.stdout:
            raise RuntimeError(out.stderr.decode(errors="replace").strip().splitlines()[-1:])
        tmp.write_bytes(out.stdout)
        os.replace(tmp, path)
        return True
    except (OSError, RuntimeError, subprocess.TimeoutExpired) as err:
        tmp.unlink(missing_ok=True)
        warnings.warn(f"rerun rrd optimize {path} failed ({err}); kept the file as written "
                      f"(rerun 0.41's viewer may then show no robot)", stacklevel=2)
        return False
