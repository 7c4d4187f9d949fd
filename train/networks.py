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
from flax import traverse_util

Params = dict[str, Any]

HIDDEN_GAIN = math.sqrt(2.0)
ACTION_NET_GAIN = 0.01
VALUE_NET_GAIN = 1.0
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def orthogonal(key: jax.Array, shape: tuple[int, int], scale: float = 1.0) -> jax.Array:
    """`jax.nn.initializers.orthogonal(scale)(key, shape)` (same draw, same Q), without LAPACK."""
    return orthogonal_kernels([key], [shape], [scale])[0]


def orthogonal_kernels(keys: Sequence[jax.Array], shapes: Sequence[tuple[int, int]],
                       scales: Sequence[float]) -> list[jax.Array]:
    """Kernels [n_in, n_out] as `jax.nn.initializers.orthogonal` draws them, all in one batched
    Gram-Schmidt (one small loop to compile for the whole network).

    jax's initializer takes the Q of a normal matrix's QR with R's diagonal made positive: the
    Gram-Schmidt basis of its columns, built here by classical Gram-Schmidt applied twice
    (orthogonal to float32 rounding). Zero rows and columns pad the draws to one shape and
    change no real column. Not `jnp.linalg.qr`: a vmapped QR on jax's CPU runs LAPACK on XLA's
    intra-op pool and fans out into that same pool; with two workers (a 2-core machine) two such
    QRs at once can leave every worker waiting on the other, and the farm's init never ends.
    """
    draws = [jax.random.normal(key, (n_in, n_out) if n_in >= n_out else (n_out, n_in), jnp.float32)
             for key, (n_in, n_out) in zip(keys, shapes, strict=True)]
    rows, cols = max(d.shape[0] for d in draws), max(d.shape[1] for d in draws)
    a = jnp.stack([jnp.pad(d, ((0, rows - d.shape[0]), (0, cols - d.shape[1]))) for d in draws])

    def column(j, q):
        earlier = q * (jnp.arange(cols) < j)
        v = a[:, :, j]
        for _ in range(2):
            v = v - jnp.einsum("lrc,lc->lr", earlier, jnp.einsum("lrc,lr->lc", earlier, v))
        norm = jnp.linalg.norm(v, axis=-1, keepdims=True)
        return q.at[:, :, j].set(jnp.where(norm > 0, v / jnp.where(norm > 0, norm, 1.0), 0.0))

    q = jax.lax.fori_loop(0, cols, column, jnp.zeros_like(a))
    kernels = []
    for i, ((n_in, n_out), scale) in enumerate(zip(shapes, scales, strict=True)):
        qi = q[i, :max(n_in, n_out), :min(n_in, n_out)]
        kernels.append(scale * (qi if n_in >= n_out else qi.T))
    return kernels


def _layer(kernel: jax.Array) -> dict[str, jax.Array]:
    return {"kernel": kernel, "bias": jnp.zeros((kernel.shape[1],), jnp.float32)}


def init_params(
    key: jax.Array,
    obs_size: int,
    action_size: int,
    hidden_sizes: Sequence[int] = (64, 64),
    log_std_init: float = 0.0,
) -> Params:
    """Fresh params as SB3's `ActorCriticPolicy(ortho_init=True)` draws them (same law); MLP
    layers keyed "0", "2", ... as in SB3's `nn.Sequential(Linear, Tanh, Linear, Tanh)`."""
    k_pi, k_vf, k_action, k_value = jax.random.split(key, 4)
    del key
    sizes = [obs_size, *hidden_sizes]
    hidden = [(sizes[i], sizes[i + 1]) for i in range(len(hidden_sizes))]
    n, latent = len(hidden), hidden_sizes[-1]
    kernels = orthogonal_kernels(
        [*jax.random.split(k_pi, n), *jax.random.split(k_vf, n), k_action, k_value],
        [*hidden, *hidden, (latent, action_size), (latent, 1)],
        [HIDDEN_GAIN] * (2 * n) + [ACTION_NET_GAIN, VALUE_NET_GAIN])
    layers = [_layer(k) for k in kernels]
    return {
        "mlp_extractor": {
            "policy_net": {str(2 * i): layers[i] for i in range(n)},
            "value_net": {str(2 * i): layers[n + i] for i in range(n)},
        },
        "action_net": layers[2 * n],
        "value_net": layers[2 * n + 1],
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


def deterministic_action(params: Params, obs: jax.Array) -> jax.Array:
    """The action the env receives from the deterministic policy: the mean clipped to the
    action box [-1, 1] (SB3 `predict(obs, deterministic=True)`)."""
    return jnp.clip(policy_mean(params, obs), -1.0, 1.0)


jit_deterministic_action = jax.jit(deterministic_action)
"""`deterministic_action` jitted: one compile per observation shape, whatever the params."""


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


def to_sb3_state_dict(params: Params) -> dict[str, np.ndarray]:
    """Params -> SB3 `MlpPolicy` state-dict arrays (float32, kernels as torch's [out, in])."""
    out: dict[str, np.ndarray] = {}
    for path, leaf in traverse_util.flatten_dict(params, sep=".").items():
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
    flat: dict[str, jax.Array] = {}
    for path, leaf in state_dict.items():
        array = np.asarray(leaf, dtype=np.float32)
        if path.endswith(".weight"):  # transposed in NumPy: jnp would compile a program per shape
            path, array = path[: -len("weight")] + "kernel", np.ascontiguousarray(array.T)
        flat[path] = jax.device_put(array)  # jnp.asarray would compile a copy program per shape
    return traverse_util.unflatten_dict(flat, sep=".")
