"""The same env trained by Brax's own PPO (`brax.training.agents.ppo.train`), one run, many envs.

`bottlefarm train --trainer brax --config configs/quick.yaml` maps the sweep's PPO fields to
Brax's arguments (same samples per update, epochs, minibatches, lr, gamma, GAE lambda, clip,
entropy and value coefficients, grad clip; normalization and networks stay Brax's defaults:
policy (32,)x4, value (256,)x5, swish, tanh-normal). Brax's `train` is a Python loop over
pmapped epochs and cannot be vmapped over seeds, so it trains run 0 (`cfg.seed`) only.

brax 0.14.2's `ppo.train` calls `jax.device_put_replicated`, which jax 0.10 removed from the
public API: `ensure_device_put_replicated` restores the name (from `jax._src.api`, where it
still lives) before Brax's trainer is imported. It is the only such shim in the project.
"""

from __future__ import annotations

import json
import math
import time
from typing import Any

import jax
import numpy as np

from bottlefarm.train.results import BRAX_STATUS, atomic_write_json
from bottlefarm.train.sweep import SweepConfig, dr_ranges, save_resolved, task_overrides


def ensure_device_put_replicated() -> None:
    """Give `jax` back `device_put_replicated(x, devices)` (stack a copy per device) if missing."""
    if hasattr(jax, "device_put_replicated"):
        return
    from jax._src import api

    if hasattr(api, "device_put_replicated"):
        jax.device_put_replicated = api.device_put_replicated
        return

    def device_put_replicated(x: Any, devices: list) -> Any:  # jax's own semantics
        from jax.sharding import PmapSharding

        def put(a):
            a = np.asarray(a)
            stacked = np.stack([a] * len(devices))
            return jax.device_put(stacked, PmapSharding.default(stacked.shape, 0, devices))

        return jax.tree_util.tree_map(put, x)

    jax.device_put_replicated = device_put_replicated


def keep_metrics(env: Any) -> Any:
    """`env` whose step keeps metric keys that a wrapper added at reset.

    Brax's EpisodeWrapper writes `metrics["reward"]` at reset and scans over `env.step`, whose
    carry must keep that key; the unscrew env's step returns its own metrics dict only.
    """
    from brax.envs.base import Wrapper

    class KeepMetrics(Wrapper):
        def step(self, state, action):
            new = self.env.step(state, action)
            return new.replace(metrics={**state.metrics, **new.metrics})

    return KeepMetrics(env)


def brax_kwargs(cfg: SweepConfig) -> dict[str, Any]:
    """Brax `ppo.train` arguments equivalent to the sweep's PPO config (see module docstring), with
    run 0's learning rate and entropy coefficient (Brax trains run 0 alone)."""
    p, hp = cfg.ppo, cfg.run_hparams()
    # Brax: one update = batch_size * num_minibatches unrolls of unroll_length steps; a
    # minibatch is batch_size unrolls. SB3's minibatch of `p.batch_size` samples is then
    # p.batch_size / unroll_length unrolls, with unroll_length = gcd(n_steps, p.batch_size).
    unroll = math.gcd(p.n_steps, p.batch_size)
    unrolls_per_minibatch = p.batch_size // unroll
    if (unrolls_per_minibatch * p.n_minibatches) % p.n_envs:
        raise ValueError(
            f"Brax needs n_envs={p.n_envs} to divide the {unrolls_per_minibatch * p.n_minibatches}"
            f" unrolls of {unroll} steps per update; pick ppo.n_envs dividing it")
    return dict(
        num_timesteps=cfg.total_timesteps, num_envs=p.n_envs, unroll_length=unroll,
        batch_size=unrolls_per_minibatch,
        num_minibatches=p.n_minibatches, num_updates_per_batch=p.n_epochs,
        learning_rate=hp["learning_rate"][0], discounting=p.gamma, gae_lambda=p.gae_lambda,
        clipping_epsilon=p.clip_range, entropy_cost=hp["ent_coef"][0], vf_loss_coefficient=p.vf_coef,
        max_grad_norm=p.max_grad_norm, normalize_advantage=p.normalize_advantage,
        episode_length=int(dict(task_overrides(cfg)).get("max_episode_steps", 100)),
        seed=cfg.seed, num_evals=2, normalize_observations=True,
    )


def train_sweep(cfg: SweepConfig) -> dict[str, Any]:
    """Train run 0 of `cfg` with Brax's PPO; writes config.yaml and `BRAX_STATUS` to out."""
    ensure_device_put_replicated()
    from brax.training.agents.ppo import train as brax_train

    from bottlefarm import mjx_env

    out = cfg.out_dir
    out.mkdir(parents=True, exist_ok=True)
    save_resolved(cfg, out / "config.yaml")
    # Run 0's DR ranges (its own where the sweep sets per-run ranges); Brax trains that run only.
    env = keep_metrics(mjx_env.make(cfg.env, **{**task_overrides(cfg), **dr_ranges(cfg, 0)}))
    kwargs = brax_kwargs(cfg)
    progress: list[dict[str, float]] = []

    def progress_fn(steps, metrics):
        progress.append({"env_steps": int(steps),
                         **{k: float(v) for k, v in metrics.items() if np.ndim(v) == 0}})

    t0 = time.perf_counter()
    # The env truncates its own episodes; Brax's wrapper adds auto-reset and batching.
    _, params, _ = brax_train.train(environment=env, progress_fn=progress_fn, **kwargs)
    wall_s = time.perf_counter() - t0
    status = {"trainer": "brax", "sweep": cfg.name, "brax_kwargs": kwargs, "wall_s": wall_s,
              "progress": progress,
              "eval_episode_reward": progress[-1].get("eval/episode_reward") if progress else None}
    atomic_write_json(out / BRAX_STATUS, json.loads(json.dumps(status, default=float)))
    return status
