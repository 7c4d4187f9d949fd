"""Where a farm's start-up goes, step by step and without the compile thread (run from the repo
root: `python3 scripts/gpu/profile_init.py configs/paper_kinematic.yaml`): jax backend, env build,
per-run inputs, the init program's trace, compile and run, the host round trip, then the
traces and compiles of the update's two programs (`collect`, `learn`), one after the other. On
this 2-core CPU (paper_kinematic, session 5, then one chunk program): init trace 0.7 s,
compile 6.0 s; chunk trace 7.7 s, compile 24.2 s."""
import sys
import time
from bottlefarm.mjx_env import xla
xla.prepare_jax()
import jax
def lap(msg, t=[time.perf_counter()]):
    now = time.perf_counter(); print(f"{msg:28s} {now - t[0]:6.2f} s", flush=True); t[0] = now
jax.numpy.ones(1).block_until_ready(); lap("jax backend")
from bottlefarm.train import farm as F
from bottlefarm.train.sweep import load_sweep
lap("imports")
cfg = load_sweep(sys.argv[1], ["out=/tmp/x"])
farm = F.build_farm(cfg); lap("build_farm (env make)")
inputs = jax.device_put(farm.run_inputs(), F.host_device()); lap("run_inputs (to the host CPU, as init_state)")
lo = farm.init_fn.lower(*inputs); lap("init trace+lower")
ex = lo.compile(F.HOST_COMPILER_OPTIONS); lap("init compile")
st = ex(*inputs); jax.block_until_ready(st); lap("init execute")
h = F.to_host(st); lap("to_host")
s = farm.shard(h); jax.block_until_ready(s); lap("shard")
shapes = farm.input_shapes(); lap("input_shapes (eval_shape)")
print("state MB", sum(x.nbytes for x in jax.tree_util.tree_leaves(h)) / 1e6, flush=True)
lo = farm.lower_collect(); lap("collect trace+lower")
ll = farm.lower_learn(lo); lap("learn trace+lower")
lo.compile(farm.chunk_options()); lap("collect compile")
ll.compile(farm.chunk_options()); lap("learn compile")
