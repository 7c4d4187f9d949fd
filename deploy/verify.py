"""Equivalence of the converted policy: JAX farm policy vs torch (SB3 / ONNX) on the same inputs."""

from __future__ import annotations

import numpy as np

TOLERANCE = 1e-5


def sample_observations(n: int, low: np.ndarray, high: np.ndarray, seed: int = 0) -> np.ndarray:
    """`[n, obs]` uniform within [low, high] per dimension (the observed range, widened a little)."""
    span = np.maximum(high - low, 1e-3)
    rng = np.random.default_rng(seed)
    return rng.uniform(low - 0.1 * span, high + 0.1 * span, (n, low.size)).astype(np.float32)


def rollout_observations(policy_fn, scene: str, overrides: dict, episodes: int = 3, seed: int = 0) -> np.ndarray:
    """Observations recorded on the CPU twin while `policy_fn(obs[B, O]) -> actions` drives it."""
    from bottlefarm import mjx_env

    env = mjx_env.make_gym(scene, **overrides)
    out = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        for _ in range(env.cfg.max_episode_steps):
            out.append(obs)
            obs, _, term, trunc, _ = env.step(policy_fn(obs[None])[0])
            if term or trunc:
                break
    return np.asarray(out, np.float32)


def jax_outputs(params, obs: np.ndarray, low: float, high: float) -> dict[str, np.ndarray]:
    """The farm policy's clipped mean action, value and log-std on `obs` [n, obs_size], as one
    jitted program (op by op, each dense layer's matmul, add and tanh would compile its own)."""
    import jax

    from bottlefarm.train import networks

    mean, value = jax.jit(lambda p, o: (networks.policy_mean(p, o), networks.value(p, o)))(params, obs)
    return {
        "action": np.clip(np.asarray(mean), low, high),
        "value": np.asarray(value).reshape(-1),
        "log_std": np.asarray(params["log_std"]),
    }


def sb3_outputs(model, obs: np.ndarray) -> dict[str, np.ndarray]:
    import torch

    action, _ = model.predict(obs, deterministic=True)
    with torch.no_grad():
        value = model.policy.predict_values(torch.as_tensor(obs)).numpy().reshape(-1)
    return {"action": action, "value": value, "log_std": model.policy.log_std.detach().numpy()}


def max_differences(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, float]:
    """Per output, max |a - b| / max(1, |a|): absolute for actions and log-std (within [-1, 1]
    and near 0), relative for values, whose magnitude grows with the returns (float32 keeps
    ~1e-7 relative: a value of -40 differs by 1.5e-5 between two correct float32 programs)."""
    out = {}
    for k in a:
        x, y = np.asarray(a[k], np.float64), np.asarray(b[k], np.float64)
        out[k] = float(np.max(np.abs(x - y) / np.maximum(1.0, np.abs(x))))
    return out


def assert_equivalent(diffs: dict[str, float], what: str) -> None:
    bad = {k: v for k, v in diffs.items() if not v < TOLERANCE}
    if bad:
        raise AssertionError(f"{what}: max |JAX - torch| / max(1, |JAX|) exceeds {TOLERANCE}: {bad}")
