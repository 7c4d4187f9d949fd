"""The runs axis sharded over 4 CPU devices gives the 1-device results: floats to float32
rounding (rtol 1e-4, atol 1e-5), counters, keys and failure flags exactly.

XLA's host device count must be set before JAX starts, so this runs in a subprocess. It uses the
toy reaching env (tests/toy_env.py): what is under test is the farm's sharding and padding,
not the env, and the toy env compiles in seconds.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow  # a minute or so of compiles; CI runs the slow tier

SCRIPT = r"""
import faulthandler, sys; faulthandler.dump_traceback_later(240, exit=True)
import jax, numpy as np
jax.config.update("jax_compilation_cache_dir", str(ROOT / ".cache" / "jax"))
from tests.sweep_checks import metric_atol
from tests.toy_env import ReachEnv
from bottlefarm.train import farm as F, sweep

assert len(jax.devices()) == 4, jax.devices()
cfg = sweep.from_dict(dict(n_runs=6, total_timesteps=2048, chunk_updates=2,
                           learning_rates=[1e-3, 3e-3, 1e-3, 1e-3, 1e30, 1e-3],
                           ppo=dict(n_envs=4, n_steps=32, n_epochs=2, batch_size=64)))
env = ReachEnv()
out = {}
for name, devices in (("four", jax.devices()), ("one", jax.devices()[:1])):
    farm = F.build_farm(cfg, env=env, devices=devices)
    state, failed = farm.init_state()
    history = []
    for _ in range(2):
        state, failed, metrics = farm.chunk(state, failed, 2)
        history.append(F.to_host(metrics, cfg.n_runs))
    leaf = jax.tree_util.tree_leaves(state.params)[0]
    out[name] = dict(n_slots=farm.n_slots, n_devices=len(leaf.sharding.device_set),
                     shard_rows=leaf.addressable_shards[0].data.shape[0],
                     failed=F.to_host(failed, cfg.n_runs), metrics=history,
                     state=F.to_host(state, cfg.n_runs))
four, one = out["four"], out["one"]
assert (four["n_slots"], four["n_devices"], four["shard_rows"]) == (8, 4, 2), four["n_slots"]
assert (one["n_slots"], one["n_devices"], one["shard_rows"]) == (6, 1, 6)
assert four["failed"].tolist() == one["failed"].tolist() == [False] * 4 + [True, False]
# Per-device batches differ (2 vs 6 runs), so XLA may vectorize float32 sums differently:
# equal to float32 rounding, not bit for bit. Counters, keys and flags are exact.
for a, b in zip(four["metrics"], one["metrics"]):
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-4, atol=metric_atol(k), err_msg=k)
for a, b in zip(jax.tree_util.tree_leaves(four["state"]), jax.tree_util.tree_leaves(one["state"])):
    if np.issubdtype(a.dtype, np.floating):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    else:
        np.testing.assert_array_equal(a, b)
print("SHARDING-OK")
"""


def test_four_devices_equal_one_device():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4 "
                        "--xla_cpu_enable_concurrency_optimized_scheduler=false").strip()
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(ROOT / "tests"), env.get("PYTHONPATH", "")])
    code = f"import pathlib; ROOT = pathlib.Path({str(ROOT)!r})\n" + SCRIPT
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                         text=True, timeout=300)
    assert "SHARDING-OK" in out.stdout, out.stdout[-3000:] + out.stderr[-6000:]
