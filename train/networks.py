"""Actor-critic networks identical to stable-baselines3's `MlpPolicy` for a Box action space.

Two separate MLPs (policy and value), tanh activations, orthogonal init (gain sqrt(2) on hidden
layers, 0.01 on `action_net`, 1 on `value_net`), zero biases, a state-independent `log_std`,
and a diagonal Gaussian over the unsquashed action (the env receives the clipped sample).

Params are a plain nested dict whose paths are SB3's `state_dict` keys, so conversion is a
rename plus a transpose (flax-style `kernel` is [in, out]; torch's `weight` is [out, in]):

    mlp_extractor/policy_net/{0,2}/{kernel,bias}  <->  mlp_extractor.policy_net.{0,2}.{weight,bias}
    mlp_extractor/value_net/{0,2}/{kernel,bias}   <->  mlp_extractor.value_net.{0,2}.{weight,bias}
    action_net/{kernel,bias}                      <->  action_net.{weight,bias}
    value_net/{kernel,bias}                       <->  value_net.{weight,bias}
    log_std                                       <->  log_std
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

Params = dict[str, Any]

HIDDEN_GAIN = math.sqrt(2.0)
ACTION_NET_GAIN = 0.01
VALUE_NET_GAIN = 1.0
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def orthogonal(key: jax.Array, shape: tuple[int, int], scale: float = 1.0) -> jax.Array:
    """`jax.nn.initializers.orthogonal(scale)(key, shape)` (same draw, same Q), without LAPACK.

    The Q of a normal matrix's QR with R's diagonal made positive, as jax's initializer makes
    it, is the Gram-Schmidt basis of its columns; it is built here by classical Gram-Schmidt
    applied twice (orthogonal to float32 rounding). Batched (vmapped) QR on jax's CPU runs
    LAPACK on XLA's intra-op pool and fans out into that same pool; with two workers (a 2-core
    machine) two such QRs at once left every worker waiting and the farm's init hung.
    """
    n_rows, n_cols = shape
    tall = n_rows >= n_cols
    a = jax.random.normal(key, (n_rows, n_cols) if tall else (n_cols, n_rows), jnp.float32)
    m = a.shape[1]

    def column(j, q):
        earlier = q * (jnp.arange(m) < j)
        v = a[:, j]
        for _ in range(2):
            v = v - earlier @ (earlier.T @ v)
        return q.at[:, j].set(v / jnp.linalg.norm(v))

    q = jax.lax.fori_loop(0, m, column, jnp.zeros_like(a))
    return scale * (q if tall else q.T)


def _dense_init(key: jax.Array, n_in: int, n_out: int, gain: float) -> dict[str, jax.Array]:
    kernel = orthogonal(key, (n_in, n_out), scale=gain)
    return {"kernel": kernel, "bias": jnp.zeros((n_out,), jnp.float32)}


def _mlp_init(key: jax.Array, n_in: int, hidden_sizes: Sequence[int]) -> dict[str, Any]:
    """Layers keyed "0", "2", ... as in SB3's `nn.Sequential(Linear, Tanh, Linear, Tanh)`."""
    keys = jax.random.split(key, len(hidden_sizes))
    sizes = [n_in, *hidden_sizes]
    return {
        str(2 * i): _dense_init(keys[i], sizes[i], sizes[i + 1], HIDDEN_GAIN)
        for i in range(len(hidden_sizes))
    }


def init_params(
    key: jax.Array,
    obs_size: int,
    action_size: int,
    hidden_sizes: Sequence[int] = (64, 64),
    log_std_init: float = 0.0,
) -> Params:
    """Fresh params as SB3's `ActorCriticPolicy(ortho_init=True)` draws them (same law)."""
    k_pi, k_vf, k_action, k_value = jax.random.split(key, 4)
    del key
    latent = hidden_sizes[-1]
    return {
        "mlp_extractor": {
            "policy_net": _mlp_init(k_pi, obs_size, hidden_sizes),
            "value_net": _mlp_init(k_vf, obs_size, hidden_sizes),
        },
        "action_net": _dense_init(k_action, latent, action_size, ACTION_NET_GAIN),
        "value_net": _dense_init(k_value, latent, 1, VALUE_NET_GAIN),
        "log_std": jnp.full((action_size,), log_std_init, jnp.float32),
    }


def _dense(layer: Mapping[str, jax.Array], x: jax.Array) -> jax.Array:
    return x @ layer["kernel"] + layer["bias"]


def _mlp(layers: Mapping[str, Any], x: jax.Array) -> jax.Array:
    for name in sorted(layers, key=int):
        x = jnp.tanh(_dense(layers[name], x))
    return x


def policy_mean(params: Params, obs: jax.Array) -> jax.Array:
    """Gaussian mean, [..., obs_size] -> [..., action_size] (SB3 `action_net(latent_pi)`)."""
    return _dense(params["action_net"], _mlp(params["mlp_extractor"]["policy_net"], obs))


def value(params: Params, obs: jax.Array) -> jax.Array:
    """State value V(s), [..., obs_size] -> [...] (SB3 `predict_values(obs).flatten()`)."""
    latent_vf = _mlp(params["mlp_extractor"]["value_net"], obs)
    return _dense(params["value_net"], latent_vf)[..., 0]


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, actions: jax.Array) -> jax.Array:
    """Diagonal-Gaussian log density summed over the last axis, [..., A] -> [...].

    Same expression as torch's `Normal.log_prob`, with std = exp(log_std).
    """
    std = jnp.exp(log_std)
    per_dim = -((actions - mean) ** 2) / (2.0 * std**2) - jnp.log(std) - _HALF_LOG_2PI
    return jnp.sum(per_dim, axis=-1)


def gaussian_entropy(log_std: jax.Array, batch_shape: tuple[int, ...]) -> jax.Array:
    """Diagonal-Gaussian entropy (torch `Normal.entropy` summed over actions), shape batch_shape."""
    per_dim = 0.5 + _HALF_LOG_2PI + jnp.log(jnp.exp(log_std))
    return jnp.broadcast_to(jnp.sum(per_dim), batch_shape)


def evaluate_actions(
    params: Params, obs: jax.Array, actions: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """SB3 `evaluate_actions`: obs [B, O], actions [B, A] -> values, log_prob, entropy [B]."""
    mean = policy_mean(params, obs)
    log_std = params["log_std"]
    log_prob = gaussian_log_prob(mean, log_std, actions)
    return value(params, obs), log_prob, gaussian_entropy(log_std, log_prob.shape)


def sample_actions(
    params: Params, obs: jax.Array, key: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """SB3 `policy.forward`: (unclipped actions [B, A], values [B], log_prob [B]) for obs [B, O]."""
    mean = policy_mean(params, obs)
    log_std = params["log_std"]
    actions = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
    return actions, value(params, obs), gaussian_log_prob(mean, log_std, actions)


# --- conversion to and from SB3's `model.policy.state_dict()` ------------------------------------


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for name, sub in tree.items():
        path = f"{prefix}{name}"
        if isinstance(sub, Mapping):
            flat.update(_flatten(sub, path + "."))
        else:
            flat[path] = sub
    return flat


def to_sb3_state_dict(params: Params) -> dict[str, np.ndarray]:
    """Params -> SB3 `MlpPolicy` state-dict arrays (float32, kernels as torch's [out, in])."""
    out: dict[str, np.ndarray] = {}
    for path, leaf in _flatten(params).items():
        array = np.array(leaf, dtype=np.float32)  # a writable copy (torch warns on views)
        if path.endswith(".kernel"):
            out[path[: -len("kernel")] + "weight"] = np.ascontiguousarray(array.T)
        else:
            out[path] = array
    return out


def from_sb3_state_dict(state_dict: Mapping[str, Any]) -> Params:
    """Inverse of `to_sb3_state_dict`; values may be numpy arrays or CPU torch tensors.

    Raises KeyError naming the keys if the dict is not an `MlpPolicy` (Box actions) state dict.
    """
    expected_stems = ("mlp_extractor.policy_net.", "mlp_extractor.value_net.", "action_net.",
                      "value_net.", "log_std")
    unknown = [k for k in state_dict if not k.startswith(expected_stems)]
    if unknown or "log_std" not in state_dict:
        raise KeyError(
            f"not an SB3 MlpPolicy state dict for a Box action space: unexpected keys {unknown}, "
            f"'log_std' present: {'log_std' in state_dict}; expected keys starting with "
            f"{expected_stems} (use model.policy.state_dict())"
        )
    params: Params = {}
    for path, leaf in state_dict.items():
        array = jnp.asarray(np.asarray(leaf, dtype=np.float32))
        parts = path.split(".")
        if parts[-1] == "weight":
            parts[-1], array = "kernel", array.T
        node = params
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = array
    return params
