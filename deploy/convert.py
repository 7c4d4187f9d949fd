"""Farm checkpoint <-> stable-baselines3 PPO zip, the same weights (the one bridge from JAX to torch).

The farm's networks are SB3's `MlpPolicy` (see `train/networks.py`), so the conversion is a
rename plus a transpose; there is no observation normalization to fold in. The zip is a plain
`PPO.save` archive plus a `bottlefarm_metadata.json` member (SB3's loader reads only its own
members), so `PPO.load("policy.zip")` needs nothing from this project.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import tempfile
import zipfile
from typing import Any

import gymnasium as gym
import numpy as np

from bottlefarm.common.errors import UserError
from bottlefarm.mjx_env import task

METADATA_MEMBER = "bottlefarm_metadata.json"


class CheckpointError(UserError, ValueError):
    """A checkpoint or policy zip that is missing, corrupt, does not match its network config, or
    does not fit the task's spaces (task.OBS_SIZE observations, task.ACTION_SIZE actions)."""


def check_task_sizes(obs_size: int, action_size: int, source: str) -> None:
    """Refuse a policy whose observation or action size is not the task's (the Eq. 3 observation
    of task.OBS_SIZE floats, task.ACTION_SIZE gripper turns): no env here could run it."""
    if (obs_size, action_size) != (task.OBS_SIZE, task.ACTION_SIZE):
        raise CheckpointError(
            f"{source}: a policy of {obs_size} observations and {action_size} actions; the unscrew task "
            f"needs {task.OBS_SIZE} observations (both grasp frames, Eq. 3) and {task.ACTION_SIZE} actions "
            f"(the two gripper turns): train one with `bottlefarm train` and `bottlefarm deploy` it")


class _SpacesOnlyEnv(gym.Env):
    """Carries the spaces SB3 needs to build a policy; never stepped."""

    def __init__(self, obs_size: int, action_size: int, low: float, high: float):
        # The task's observation box (the CPU twin's space), whatever the obs size.
        self.observation_space = gym.spaces.Box(task.OBS_LOW, task.OBS_HIGH, (obs_size,), np.float32)
        self.action_space = gym.spaces.Box(low, high, (action_size,), np.float32)

    def reset(self, *, seed=None, options=None):
        raise RuntimeError("spaces-only env")

    def step(self, action):
        raise RuntimeError("spaces-only env")


def file_sha256(path: pathlib.Path) -> str:
    return hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()


def expected_shapes(net: dict[str, Any]) -> dict[str, tuple[int, ...]]:
    """SB3 state-dict key -> torch shape for a network config."""
    obs, act, hidden = int(net["obs_size"]), int(net["action_size"]), [int(h) for h in net["hidden_sizes"]]
    out: dict[str, tuple[int, ...]] = {}
    for branch in ("policy_net", "value_net"):
        n_in = obs
        for i, h in enumerate(hidden):
            out[f"mlp_extractor.{branch}.{2 * i}.weight"] = (h, n_in)
            out[f"mlp_extractor.{branch}.{2 * i}.bias"] = (h,)
            n_in = h
    out["action_net.weight"] = (act, hidden[-1])
    out["action_net.bias"] = (act,)
    out["value_net.weight"] = (1, hidden[-1])
    out["value_net.bias"] = (1,)
    out["log_std"] = (act,)
    return out


def check_state_dict(state_dict: dict[str, np.ndarray], net: dict[str, Any], source: str) -> None:
    """Refuse a state dict whose keys or shapes differ from the network config, naming them."""
    if net.get("activation", "tanh") != "tanh":
        raise CheckpointError(f"{source}: activation {net.get('activation')!r}; SB3's MlpPolicy here uses tanh")
    want = expected_shapes(net)
    missing = sorted(set(want) - set(state_dict))
    extra = sorted(set(state_dict) - set(want))
    if missing or extra:
        raise CheckpointError(f"{source}: keys do not match the network config {net['hidden_sizes']}: "
                              f"missing {missing}, unexpected {extra}")
    for k, shape in want.items():
        got = tuple(np.shape(state_dict[k]))
        if got != shape:
            raise CheckpointError(f"{source}: {k} has shape {got}, network config says {shape}")
        if not np.all(np.isfinite(state_dict[k])):
            raise CheckpointError(f"{source}: {k} holds non-finite values (a diverged run?)")


def load_farm_checkpoint(folder: pathlib.Path, stem: str = "params") -> tuple[dict, dict, pathlib.Path]:
    """(SB3 state dict as NumPy, metadata, npz path) of one farm run checkpoint."""
    from flax import traverse_util  # JAX comes with networks anyway

    from bottlefarm.train import networks

    folder = pathlib.Path(folder)
    npz, meta_path = folder / f"{stem}.npz", folder / f"{stem}.json"
    for p in (npz, meta_path):
        if not p.is_file():
            raise CheckpointError(f"checkpoint file {p} is missing")
    try:
        meta = json.loads(meta_path.read_text())
        with np.load(npz) as z:
            flat = {k: z[k] for k in z.files}
    except Exception as exc:  # zip/json errors of a corrupt file
        raise CheckpointError(f"checkpoint {npz} or {meta_path} is corrupt: {exc}") from exc
    if "network" not in meta:
        raise CheckpointError(f"{meta_path} has no 'network' section (not a farm checkpoint)")
    try:
        check_task_sizes(int(meta["network"]["obs_size"]), int(meta["network"]["action_size"]), str(meta_path))
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, CheckpointError):
            raise
        raise CheckpointError(f"{meta_path}: its 'network' section has no integer obs_size and action_size") from None
    params = traverse_util.unflatten_dict(flat, sep=".")
    try:
        state_dict = networks.to_sb3_state_dict(params)
    except (KeyError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{npz}: unexpected parameter layout ({exc})") from exc
    check_state_dict(state_dict, meta["network"], str(npz))
    return state_dict, meta, npz


_FARM_DEFAULTS = {"learning_rate": 1e-3, "gamma": 0.99, "gae_lambda": 0.95, "clip_range": 0.2,
                  "ent_coef": 0.0, "vf_coef": 0.5, "max_grad_norm": 0.5}
"""SB3 `PPO` arguments a checkpoint's `hparams` may set, at `train.config.PPOConfig`'s defaults."""


def sb3_hparams(model) -> dict[str, float]:
    """The `_FARM_DEFAULTS` fields of an SB3 `PPO` (a schedule, such as a loaded zip's clip
    range, at its start)."""
    def value(v):
        return float(v(1.0) if callable(v) else v)
    return {k: value(getattr(model, k)) for k in _FARM_DEFAULTS}


def build_sb3(state_dict: dict[str, np.ndarray], net: dict[str, Any], hparams: dict[str, float] | None = None):
    """An SB3 `PPO` whose policy holds exactly `state_dict`."""
    import torch
    from stable_baselines3 import PPO

    env = _SpacesOnlyEnv(net["obs_size"], net["action_size"], net.get("action_low", -1.0), net.get("action_high", 1.0))
    # The run's PPO maths where its checkpoint records them (`PPOHParams`' fields), else the
    # farm's defaults (SB3's, with the paper's learning rate).
    hp = {**_FARM_DEFAULTS, **{k: v for k, v in (hparams or {}).items() if k in _FARM_DEFAULTS and v is not None}}
    model = PPO(
        "MlpPolicy", env, **hp,
        policy_kwargs={"net_arch": {"pi": list(net["hidden_sizes"]), "vf": list(net["hidden_sizes"])},
                       "activation_fn": torch.nn.Tanh},
        device="cpu", verbose=0,
    )
    sd = {k: torch.as_tensor(np.asarray(v, np.float32)) for k, v in state_dict.items()}
    model.policy.load_state_dict(sd, strict=True)
    return model


def write_zip(model, out: pathlib.Path, metadata: dict[str, Any]) -> None:
    """`PPO.save` plus the metadata member, written atomically (nothing left on failure)."""
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        tmp_zip = pathlib.Path(tmp) / "policy.zip"
        model.save(tmp_zip)
        with zipfile.ZipFile(tmp_zip, "a") as zf:
            zf.writestr(METADATA_MEMBER, json.dumps(metadata, indent=2))
        tmp_zip.replace(out)


def read_metadata(zip_path: pathlib.Path) -> dict[str, Any]:
    with zipfile.ZipFile(zip_path) as zf:
        if METADATA_MEMBER not in zf.namelist():
            return {}
        return json.loads(zf.read(METADATA_MEMBER))


def sb3_state_dict(model) -> dict[str, np.ndarray]:
    return {k: v.detach().cpu().numpy() for k, v in model.policy.state_dict().items()}


def load_sb3_policy(path: str | pathlib.Path, hint: str = ""):
    """The SB3 PPO model of a zip whose spaces are the task's (Box observations of task.OBS_SIZE,
    Box actions of task.ACTION_SIZE); a missing, unloadable (e.g. truncated) or other-task zip is
    a `CheckpointError`. `hint` ends the not-found message (how to make one)."""
    from stable_baselines3 import PPO

    path = pathlib.Path(path)
    if not path.is_file():
        what = "is a folder, not a zip" if path.is_dir() else "not found"
        raise CheckpointError(f"SB3 zip {path} {what}{hint}")
    try:
        model = PPO.load(path, device="cpu")
    except Exception as exc:  # SB3 raises what its zip, pickle and torch readers raise
        why = f"{type(exc).__name__}: {exc}".rstrip(": ")
        raise CheckpointError(f"{path} is not a loadable SB3 PPO zip ({why}); make one with "
                              f"`bottlefarm deploy results/<sweep> --out {path}`") from None
    obs, act = model.observation_space, model.action_space
    if not isinstance(obs, gym.spaces.Box) or not isinstance(act, gym.spaces.Box) or len(obs.shape) != 1 \
            or len(act.shape) != 1:
        raise CheckpointError(f"{path}: observation space {obs} and action space {act}; the task needs "
                              f"flat Box spaces ({task.OBS_SIZE} and {task.ACTION_SIZE} floats)")
    check_task_sizes(int(obs.shape[0]), int(act.shape[0]), str(path))
    return model


def load_sb3_zip(path: str | pathlib.Path):
    """(SB3 PPO model, network config, state dict, bottlefarm metadata) of a zip, checked to be
    convertible to the farm's networks; a missing or unloadable file, or one whose spaces are not
    the task's, is a `CheckpointError`."""
    path = pathlib.Path(path)
    model = load_sb3_policy(path)
    net = net_config_from_sb3(model)
    sd = sb3_state_dict(model)
    check_state_dict(sd, net, str(path))
    return model, net, sd, read_metadata(path)


def net_config_from_sb3(model) -> dict[str, Any]:
    """Network config of an SB3 PPO, refusing what the farm cannot represent."""
    import torch

    pol = model.policy
    if not isinstance(model.action_space, gym.spaces.Box) or not isinstance(model.observation_space, gym.spaces.Box):
        raise CheckpointError("only Box observation and action spaces convert to the farm")
    if pol.activation_fn is not torch.nn.Tanh:
        raise CheckpointError(f"policy activation {pol.activation_fn.__name__}; the farm uses Tanh")
    if getattr(pol, "squash_output", False) or pol.use_sde:
        raise CheckpointError("squashed or gSDE policies do not convert to the farm's Gaussian policy")
    sd = pol.state_dict()
    hidden = [int(sd[f"mlp_extractor.policy_net.{i}.weight"].shape[0])
              for i in range(0, 64, 2) if f"mlp_extractor.policy_net.{i}.weight" in sd]
    hidden_vf = [int(sd[f"mlp_extractor.value_net.{i}.weight"].shape[0])
                 for i in range(0, 64, 2) if f"mlp_extractor.value_net.{i}.weight" in sd]
    if hidden != hidden_vf:
        raise CheckpointError(f"policy layers {hidden} differ from value layers {hidden_vf}; the farm needs equal ones")
    low, high = np.unique(model.action_space.low), np.unique(model.action_space.high)
    if low.size != 1 or high.size != 1:
        raise CheckpointError("the farm needs one scalar action bound for every action dimension")
    return {
        "obs_size": int(model.observation_space.shape[0]),
        "action_size": int(model.action_space.shape[0]),
        "hidden_sizes": hidden,
        "activation": "tanh",
        "log_std": sd["log_std"].detach().cpu().numpy().tolist(),
        "action_low": float(low[0]),
        "action_high": float(high[0]),
        "params_layout": "SB3 MlpPolicy state-dict names, flax kernels [in, out]",
    }
