"""The PPO farm: a sweep's runs vmapped in two jitted programs, the runs axis sharded over devices.

    farm = build_farm(sweep_cfg)                 # env, jitted programs (cached per shape)
    state, failed = farm.init_state()            # TrainState with leading axis [n_slots]
    state, failed, metrics = farm.chunk(state, failed, 7)   # metrics[k]: [n_slots, 7]

An update of every run is two compiled programs, the halves of `train.ppo.make_train`'s
update vmapped over the runs: `collect` (rollout and GAE) and `learn` (the epochs of minibatch
Adam steps) plus a divergence guard: a run whose params or loss turn non-finite is flagged in
`failed` [n_slots] and its params and Adam moments frozen at their last finite values by a
`jnp.where` mask, so the other runs keep training in the same program. `chunk` calls the two
`n` times. Two programs rather than one scan over the chunk's updates: XLA compiles the two
halves in less time than one program holding both, the two compile at once in two threads
(`start_compile`), and one compile serves every chunk length.

Runs differ in seed (run i starts from `fold_in(PRNGKey(seed), i)`, so run i gets the same
key whatever `n_runs` or the device count), in the traced hyperparameters of `PPOHParams`
(per-run learning rate and entropy coefficient), and optionally in an opaque per-run
`env_params` pytree (`TrainState.env_params`, given to every `env.reset(key, env_params)` of
the run): the env builds it from the run's keyword arguments in `sweep.run_dr_ranges` with
`env.dr_params(**kwargs)`, so this module knows no DR range by name. Without per-run ranges
`env_params` is None and `env.reset(key)` is called. Runs share the env and every
shape (n_envs, n_steps, network sizes): a different shape is a different sweep.

Devices: the runs axis is sharded with a `NamedSharding` over a 1-D mesh named 'runs' of all
visible devices (`jax.devices()`). Runs are padded to a multiple of the device count with
copies of the last run (`n_slots >= n_runs`); the copies are trained and never written.
Each run's maths stays on one device, so the device count changes no run's inputs; its
results agree to float32 rounding (rtol 1e-4 in tests/test_farm_sharding.py: per-device
batches of another size may vectorize float32 sums differently), counters, keys and failure
flags exactly.

Several processes (`train.distributed`): `jax.devices()` is every process's devices, so the
'runs' mesh spans them all and each process steps the runs on its own devices. Every process
builds the same inputs and runs the init on its own CPU, `shard` keeps each process's slots,
`to_host` gathers the runs from all processes (a collective: every process calls it), and only
process 0 writes results (`is_writer`).
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from bottlefarm.mjx_env.xla import HOST_COMPILER_OPTIONS, SHORT_RUN_COMPILER_OPTIONS
from bottlefarm.train import cache, ppo, rollout
from bottlefarm.train.cache import ProgramCache
from bottlefarm.train.config import PPOHParams
from bottlefarm.train.sweep import RUN_RANGE_KEYS, SweepConfig, run_dr_ranges, task_overrides

MESH_AXIS = "runs"
_INIT_TRACE_LOCK = threading.Lock()
# One program for every slot's key (op by op, a fold_in per slot costs a dispatch each).
_slot_keys = jax.jit(jax.vmap(jax.random.fold_in, in_axes=(None, 0)))


@dataclasses.dataclass(frozen=True)
class Farm:
    """A sweep's env and its compiled programs; build with `build_farm`."""

    cfg: SweepConfig
    """The sweep this farm trains."""
    env: Any
    """The single (unbatched) brax-style env every run steps."""
    sharding: NamedSharding
    """Sharding of every state / metrics leaf: leading runs axis over the 'runs' mesh axis."""
    n_slots: int
    """Runs in the program: n_runs padded up to a multiple of the device count."""
    init_fn: Callable
    """Jitted (keys [S, 2], hparams [S], env_params [S] or None) -> TrainState [S], on one
    device (then sharded)."""
    collect_fn: Callable
    """Jitted state [S] -> (state, rollout [S], metrics [S]): every run's rollout and GAE."""
    learn_fn: Callable
    """Jitted (state [S], rollout [S], failed [S] bool) -> (state, failed, metrics [S]): every
    run's learning on its rollout, with the divergence guard."""
    stack_fn: Callable
    """Jitted list of per-update metrics dicts -> one dict of [S, n] arrays."""
    compiled: dict = dataclasses.field(default_factory=dict)
    """The compiled `collect` and `learn` executables by name, or futures of them while
    `start_compile`'s workers build them (shared by the cached copies of this farm)."""
    compiled_init: dict = dataclasses.field(default_factory=dict)
    """The compiled init program, once `init_state` has built it (shared likewise)."""
    programs: ProgramCache | None = None
    """The program cache (`train.cache`) the three programs are traced through, or None (off,
    a given env, or several processes): then each is traced and lowered from its jit."""
    donate: bool = False
    """`collect` and `learn` donate their state's buffers (not on a CPU, which cannot)."""

    def slot_runs(self) -> np.ndarray:
        """The run each slot trains [S]: 0..n_runs-1, then copies of the last run."""
        n_runs, pad = self.cfg.n_runs, self.n_slots - self.cfg.n_runs
        return np.concatenate([np.arange(n_runs), np.full(pad, n_runs - 1)])

    def run_inputs(self) -> tuple[jax.Array, PPOHParams, Any]:
        """Per-slot keys [S, 2], hparams [S] and env_params ([S] pytree, or None when the sweep
        has no per-run env ranges); padding slots copy the last run; on host."""
        index = self.slot_runs()
        keys = _slot_keys(jax.random.PRNGKey(self.cfg.seed), index)  # fold_in(seed key, run)
        columns = {name: np.asarray(v, np.float32)[index] for name, v in self.cfg.run_hparams().items()}
        return keys, PPOHParams(**columns), self.run_env_params(index)

    def run_env_params(self, index: np.ndarray) -> Any:
        """`env.dr_params(**run_dr_ranges(cfg)[run])` stacked over the slots' runs `index` [S]
        (None when the sweep has no per-run env ranges)."""
        per_run = run_dr_ranges(self.cfg)
        if per_run is None:
            return None
        if not hasattr(self.env, "dr_params"):
            raise TypeError(f"{type(self.env).__name__} has no dr_params(**ranges), so the "
                            f"sweep's per-run DR ranges cannot reach its reset; drop the sweep "
                            f"keys {list(RUN_RANGE_KEYS)} or use an mjx_env env")
        params = [self.env.dr_params(**per_run[int(i)]) for i in index]
        return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *params)

    def init_state(self) -> tuple[ppo.TrainState, jax.Array]:
        """Fresh TrainState [S] and failed flags [S] (all False), sharded over 'runs'.

        The init program runs on the host's CPU whatever the accelerator (its inputs are put
        there): it is small and runs once, so its compile stays off the accelerator's compiler,
        which is busy with the chunk (`start_compile`), the initial values do not depend on the
        accelerator, and LLVM compiles it at -O0 (`SHORT_RUN_COMPILER_OPTIONS`): 2.3-2.5 s
        instead of 3.6-3.7 s at -O1 on a 2-core CPU, for a run 0.07 s (8 runs) to 0.8 s
        (100 runs x 128 envs) longer."""
        inputs = self.host_inputs()
        if "init" not in self.compiled_init:
            self.compiled_init["init"] = self.traced_init().lower().compile(SHORT_RUN_COMPILER_OPTIONS)
        state = self.compiled_init["init"](*inputs)  # on this process's own CPU: not a global array
        state = jax.tree_util.tree_map(np.asarray, jax.device_get(state))
        return self.shard(state), self.shard(np.zeros((self.n_slots,), bool))

    def host_state(self, state: ppo.TrainState) -> ppo.TrainState:
        """The state on the host, as `state.npz` keeps it: if the env has
        `checkpoint_state(env_state)`, the env state passes through it (the MJX env zeroes the
        fields its next step recomputes, which `results.save_state` then stores as shapes)."""
        host = to_host(state)
        compact = getattr(self.env, "checkpoint_state", None)
        return host if compact is None else host.replace(env_state=compact(host.env_state))

    def host_inputs(self) -> tuple[jax.Array, PPOHParams, Any]:
        """`run_inputs()` on the host CPU (`host_device`), where the init program runs."""
        return jax.device_put(self.run_inputs(), host_device())

    def traced_init(self) -> Any:
        """The init program (or its exported copy) traced for `host_inputs()`, once per farm
        and its copies: the compile workers' `state_shapes` and `init_state`'s lowering run at
        the same time and share this trace (a lock keeps the second from tracing again)."""
        with _INIT_TRACE_LOCK:
            if "traced" not in self.compiled_init:
                inputs = self.host_inputs()
                init = self.init_fn if self.programs is None else self.programs.jitted(
                    "init", self.init_fn, inputs, "cpu")
                self.compiled_init["traced"] = init.trace(*inputs)
            return self.compiled_init["traced"]

    def state_shapes(self) -> ppo.TrainState:
        """The TrainState [S] as ShapeDtypeStructs (no compile), e.g. to restore a checkpoint;
        from the program cache's init entry where there is one (no trace on a hit)."""
        if self.programs is not None:
            return self.programs.out_shapes("init", self.init_fn, self.host_inputs(), "cpu")
        return jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype),
                                      self.traced_init().out_info)

    def shard(self, tree: Any) -> Any:
        """Host arrays with a leading [S] axis -> global arrays sharded over 'runs'."""
        def put(x):
            x = np.asarray(x)
            return jax.make_array_from_callback(x.shape, self.sharding, lambda idx: x[idx])
        return jax.tree_util.tree_map(put, tree)

    def input_shapes(self) -> tuple[ppo.TrainState, jax.ShapeDtypeStruct]:
        """The chunk's inputs (state [S], failed [S]) as sharded ShapeDtypeStructs."""
        def spec(x):
            return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=self.sharding)
        return (jax.tree_util.tree_map(spec, self.state_shapes()),
                spec(jax.ShapeDtypeStruct((self.n_slots,), jnp.bool_)))

    def start_compile(self) -> None:
        """Compile `collect` and `learn` in worker threads from the state's shapes, so the
        compiles (and the traces behind them) overlap `init_state` (XLA compiles without the
        GIL), the two compiles overlapping each other; `chunk` and `compile` wait for them.
        Nothing happens if they are compiled or started already."""
        if self.compiled:
            return
        options = self.chunk_options()
        pool = cf.ThreadPoolExecutor(max_workers=2, thread_name_prefix="farm-compile")
        collect = pool.submit(self.lower_collect)
        self.compiled["collect"] = pool.submit(lambda: collect.result().compile(options))
        # Queued behind the collect trace on the first worker (Python traces hold the GIL).
        learn = pool.submit(lambda: self.lower_learn(collect.result()))
        self.compiled["learn"] = pool.submit(lambda: learn.result().compile(options))
        pool.shutdown(wait=False)

    def chunk_options(self) -> dict | None:
        """XLA options of `collect` and `learn`: `HOST_COMPILER_OPTIONS` where their devices
        are CPUs, else XLA's defaults."""
        cpu = self.sharding.mesh.devices.flat[0].platform == "cpu"
        return HOST_COMPILER_OPTIONS if cpu else None

    def chunk_program(self, name: str, fn: Callable, args: Sequence[Any]) -> Callable:
        """`fn` (`collect_fn` or `learn_fn`), or its exported copy from the program cache,
        jitted with the farm's output sharding and donation."""
        if self.programs is None:
            return fn
        cpu = self.sharding.mesh.devices.flat[0].platform == "cpu"
        platform = "cpu" if cpu else jax.export.default_export_platform()
        return self.programs.jitted(name, fn, args, platform, out_shardings=self.sharding,
                                    donate_argnums=(0,) if self.donate else ())

    def lower_collect(self) -> Any:
        """`collect` lowered for the state's shapes ('runs' sharded)."""
        state = self.input_shapes()[0]
        return self.chunk_program("collect", self.collect_fn, (state,)).lower(state)

    def lower_learn(self, collect: Any) -> Any:
        """`learn` lowered for what the lowered `collect` returns (its shapes, 'runs' sharded)."""
        state, batch, _ = jax.tree_util.tree_map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=self.sharding),
            collect.out_info)
        args = (state, batch, self.input_shapes()[1])
        return self.chunk_program("learn", self.learn_fn, args).lower(*args)

    def compile(self) -> float:
        """Compile `collect` and `learn` (once per farm, from its shapes: they serve every
        chunk length) through `start_compile` if nothing started them, and wait for them; the
        seconds this call took."""
        t0 = time.perf_counter()
        self.start_compile()
        for name, pending in list(self.compiled.items()):
            if isinstance(pending, cf.Future):
                self.compiled[name] = pending.result()
        return time.perf_counter() - t0

    def chunk(self, state: ppo.TrainState, failed: jax.Array, n_updates: int):
        """`n_updates` PPO updates of every run (see module docstring)."""
        self.compile()
        collect, learn = self.compiled["collect"], self.compiled["learn"]
        metrics = []
        for _ in range(n_updates):
            state, batch, rollout_metrics = collect(state)
            state, failed, learn_metrics = learn(state, batch, failed)
            metrics.append({**rollout_metrics, **learn_metrics})
        return state, failed, self.stack_fn(metrics)


def host_device() -> jax.Device:
    """This process's first CPU device, or its first device where jax has no CPU backend
    (`JAX_PLATFORMS=cuda`)."""
    try:
        return jax.local_devices(backend="cpu")[0]
    except RuntimeError:
        return jax.local_devices()[0]


def make_sharding(devices: Sequence[jax.Device] | None = None) -> NamedSharding:
    """NamedSharding of a leading runs axis over a 1-D mesh 'runs' of `devices` (default all)."""
    devices = list(devices) if devices is not None else jax.devices()
    return NamedSharding(Mesh(np.array(devices), (MESH_AXIS,)), PartitionSpec(MESH_AXIS))


def all_finite(tree: Any) -> jax.Array:
    """Per-run flag [S]: every leaf of `tree` (leading axis [S]) is finite."""
    flags = [jnp.all(jnp.isfinite(x.reshape(x.shape[0], -1)), axis=1)
             for x in jax.tree_util.tree_leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.stack(flags).all(axis=0)


def make_learn(learn_update: Callable) -> Callable:
    """`learn_update` vmapped over the runs, with the divergence guard:
    (state, rollout, failed) -> (state, failed, metrics)."""

    def learn(state, batch, failed):
        new_state, metrics = jax.vmap(learn_update)(state, batch)
        failed = failed | ~(jnp.isfinite(metrics["train/loss"]) & all_finite(new_state.params))

        def keep(new, old):
            mask = failed.reshape(failed.shape + (1,) * (new.ndim - 1))
            return jnp.where(mask, old, new)

        return jax.tree_util.tree_map(keep, new_state, state), failed, metrics

    return learn


def stack_updates(metrics: list[dict[str, jax.Array]]) -> dict[str, jax.Array]:
    """Per-update metrics dicts ([S] each) -> one dict of [S, n_updates]."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs, axis=1), *metrics)


_CACHE: dict[Any, Farm] = {}


def build_farm(cfg: SweepConfig, env: Any = None,
               devices: Sequence[jax.Device] | None = None) -> Farm:
    """The farm for `cfg` (env from `mjx_env.make(cfg.env, **cfg.env_overrides)` unless given).

    Farms are cached per (env, PPO config, slots, devices, per-run env ranges or not, program
    cache folder), so
    sweeps of the same shapes in one process (tests, resume) reuse the compiled programs; only
    the per-run inputs differ.
    """
    devices = tuple(devices) if devices is not None else tuple(jax.devices())
    n_slots = math.ceil(cfg.n_runs / len(devices)) * len(devices)
    env_key = id(env) if env is not None else (cfg.env, repr(sorted(task_overrides(cfg).items())))
    key = (env_key, cfg.ppo, n_slots, devices, run_dr_ranges(cfg) is not None, cache.cache_folder())
    if key in _CACHE:
        return dataclasses.replace(_CACHE[key], cfg=cfg)
    if env is None:
        from bottlefarm import mjx_env

        env = mjx_env.make(cfg.env, **task_overrides(cfg))
    sharding = make_sharding(devices)
    train = ppo.make_train(cfg.ppo, env, step_envs=rollout.flat_runs_step(env))
    donate = devices[0].platform != "cpu"  # CPU buffers cannot be donated
    farm = Farm(
        cfg=cfg, env=env, sharding=sharding, n_slots=n_slots, donate=donate,
        programs=None if env_key == id(env) else program_cache(cfg, env, n_slots, devices),
        # Init runs once on the host CPU and is then sharded (see `Farm.init_state`).
        init_fn=jax.jit(jax.vmap(train.init)),
        collect_fn=jax.jit(jax.vmap(train.collect), out_shardings=sharding,
                           donate_argnums=(0,) if donate else ()),
        # Only the state is donated: no output has the rollout's shapes, so XLA cannot reuse
        # its buffers (donating them too only makes jax warn "Some donated buffers were not
        # usable").
        learn_fn=jax.jit(make_learn(train.learn_update), out_shardings=sharding,
                         donate_argnums=(0,) if donate else ()),
        stack_fn=jax.jit(stack_updates, out_shardings=sharding),
    )
    _CACHE[key] = farm
    return farm


def program_cache(cfg: SweepConfig, env: Any, n_slots: int, devices: Sequence[jax.Device]) -> ProgramCache | None:
    """The program cache of this sweep's programs (`train.cache`), keyed by the project's code,
    the scene, the sweep fields that shape the programs, the versions and the devices; None
    when the cache is off or several processes share the sweep (each would write its own
    copy of the exported programs into one folder)."""
    folder = cache.cache_folder()
    if folder is None or jax.process_count() > 1:
        return None
    return cache.ProgramCache(folder, cache.program_key(program_key_parts(cfg, env, n_slots, devices)))


def program_key_parts(cfg: SweepConfig, env: Any, n_slots: int, devices: Sequence[jax.Device]) -> dict[str, Any]:
    """What the farm's programs are traced from (`train.cache` hashes it into the key)."""
    return {"source": cache.source_digest(), "scene": hashlib.sha256(_model_bytes(env.mj_model)).hexdigest(),
            "env": cfg.env, "overrides": sorted(task_overrides(cfg).items()), "ppo": cfg.ppo,
            "n_slots": n_slots, "env_params": run_dr_ranges(cfg) is not None,
            "versions": cache.versions(), "devices": cache.devices_key(devices)}


def _model_bytes(mj_model: Any) -> bytes:
    """The compiled MjModel as `mujoco.mj_saveModel` writes it (the scene the env steps)."""
    import mujoco

    buffer = np.empty(mujoco.mj_sizeModel(mj_model), np.uint8)
    mujoco.mj_saveModel(mj_model, None, buffer)
    return buffer.tobytes()


def is_writer() -> bool:
    """Only process 0 writes results (all processes compute)."""
    return jax.process_index() == 0


def to_host(tree: Any, n_runs: int | None = None) -> Any:
    """Device arrays [S, ...] -> NumPy [n_runs, ...] (gathered from all hosts if multi-host)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        tree = multihost_utils.process_allgather(tree, tiled=True)
    tree = jax.device_get(tree)
    if n_runs is None:
        return jax.tree_util.tree_map(np.asarray, tree)
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[:n_runs], tree)
