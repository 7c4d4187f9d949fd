"""Closed-loop check: the SB3 policy on the CPU twin vs the JAX policy in MJX, same world draws."""

from __future__ import annotations

import numpy as np


def mjx_episodes(params, scene: str, overrides: dict, n_episodes: int, seed: int = 0, batched=None):
    """Deterministic JAX policy in the MJX env: (successes [n], pitch [n], friction [n], steps [n]).

    `batched` may pass `(env, reset, step, width)`: jitted, vmapped over `width` worlds, to reuse
    a compile; episodes then run `width` at a time.
    """
    import jax
    import jax.numpy as jnp

    from bottlefarm import mjx_env
    from bottlefarm.mjx_env import episodes
    from bottlefarm.train import networks

    if batched is None:
        batched = mjx_env.jit_batched(mjx_env.make(scene, **overrides), n_episodes)
    env, reset, step, width = batched
    params = jax.tree_util.tree_map(jnp.asarray, params)

    def act(obs):
        return networks.jit_deterministic_action(params, obs)
    n_total = -(-n_episodes // width) * width
    keys = jax.random.split(jax.random.PRNGKey(seed), n_total)
    succ, pitch, fric, steps = [], [], [], []
    for start in range(0, n_episodes, width):
        k = keys[start:start + width]
        # The env itself ends every episode by max_episode_steps, so each world gets its steps.
        s, ok, n = episodes.run_until_done(reset(k), step, act, env.cfg.max_episode_steps)
        succ.append(ok)
        pitch.append(np.asarray(s.info["pitch"]))
        fric.append(np.asarray(s.info["friction"]))
        steps.append(n)
    return (np.concatenate(succ)[:n_episodes], np.concatenate(pitch)[:n_episodes],
            np.concatenate(fric)[:n_episodes], np.concatenate(steps)[:n_episodes])


def cpu_episodes(model, scene: str, overrides: dict, pitch, friction):
    """SB3 `predict(deterministic=True)` on the Gymnasium twin for the given world draws."""
    from bottlefarm import mjx_env

    env = mjx_env.make_gym(scene, **overrides)
    succ = []
    for p, f in zip(pitch, friction, strict=True):
        obs, _ = env.reset(options={"pitch_m_per_rad": float(p), "friction_nm": float(f)})
        ok = False
        for _ in range(env.cfg.max_episode_steps):
            obs, _, term, trunc, info = env.step(model.predict(obs, deterministic=True)[0])
            if term or trunc:
                ok = bool(info["is_success"])
                break
        succ.append(ok)
    return np.asarray(succ)


def compare(model, params, scene: str, overrides: dict, n_episodes: int = 20, seed: int = 0, batched=None) -> dict:
    """Successes of the JAX policy in MJX and of the SB3 `model` on the CPU twin over the same
    `n_episodes` world draws (pitch, friction), and whether the CPU twin did at least as well."""
    mjx_ok, pitch, fric, _ = mjx_episodes(params, scene, overrides, n_episodes, seed, batched)
    cpu_ok = cpu_episodes(model, scene, overrides, pitch, fric)
    return {"episodes": n_episodes, "mjx_successes": int(mjx_ok.sum()), "cpu_successes": int(cpu_ok.sum()),
            "cpu_at_least_mjx": bool(cpu_ok.sum() >= mjx_ok.sum())}
