"""One policy, two forms: JAX params for MJX and an SB3 model for the CPU loop, from either a farm
checkpoint folder (`results/<sweep>/checkpoints/run_XXX`, or a sweep folder: its best run) or an
SB3 `policy.zip` (as `bottlefarm deploy` writes, or any same-architecture `MlpPolicy` zip)."""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Any

from bottlefarm.mjx_env.xla import prepare_jax

DEFAULT_ENV = "unscrew"


@dataclasses.dataclass
class LoadedPolicy:
    """A policy in both forms, with the env it was trained in."""

    params: dict  # train.networks params (nested dict of arrays), for `policy_mean`
    sb3: Any  # stable_baselines3 PPO with the same weights, for `predict(obs, deterministic=True)`
    env: str  # training env name (mjx_env.ENV_NAMES)
    env_overrides: dict  # TaskConfig overrides of the training env
    source: dict  # where it came from (path, kind, run, sha256), JSON-ready

    def training_overrides(self) -> dict:
        """The TaskConfig overrides of the env this policy's run trained in: the sweep's
        `env_overrides` with the run's own DR ranges and noise stds over them (`source`'s
        `dr_ranges`, where the sweep set per-run ones)."""
        from bottlefarm.mjx_env import task  # pure Python: no JAX import

        own = {k: v for k, v in (self.source.get("dr_ranges") or {}).items() if k in task.DR_FIELDS}
        return {**self.env_overrides, **own}


def load_policy(path: str | pathlib.Path) -> LoadedPolicy:
    """Load a farm checkpoint folder, a sweep folder (best run) or an SB3 zip into both forms."""
    prepare_jax()  # loading imports jax (train.networks)
    from bottlefarm.deploy import convert

    path = pathlib.Path(path)
    if path.is_file() and path.suffix == ".zip":
        return _from_zip(path)
    if path.is_dir():
        folder, run = path, None
        if (path / "checkpoints").is_dir():
            from bottlefarm.deploy import export

            run, folder = export.select_run(path, None)
        if (folder / "params.npz").is_file():
            return _from_checkpoint(folder, run)
    if not path.exists():
        hint = ("; LABEL=PATH names a policy only for `gap --grid` and `gap --heldout`"
                if "=" in str(path) and pathlib.Path(str(path).partition("=")[2]).exists() else
                "; `bottlefarm deploy results/<sweep>` writes a policy.zip")
        raise convert.CheckpointError(f"policy {path} does not exist{hint}")
    raise convert.CheckpointError(
        f"policy {path}: expected an SB3 policy.zip, a farm checkpoint folder holding params.npz/params.json "
        "(results/<sweep>/checkpoints/run_XXX) or a sweep folder with checkpoints/")


def _from_zip(path: pathlib.Path) -> LoadedPolicy:
    from bottlefarm.deploy import convert
    from bottlefarm.train import networks

    model, _, sd, meta = convert.load_sb3_zip(path)
    return LoadedPolicy(
        params=networks.from_sb3_state_dict(sd), sb3=model, env=meta.get("env", DEFAULT_ENV),
        env_overrides=dict(meta.get("env_overrides") or {}),
        source={"path": str(path), "kind": "sb3_zip", "sha256": convert.file_sha256(path),
                "run": meta.get("run"), "sweep": meta.get("sweep"), "dr_ranges": meta.get("dr_ranges")},
    )


def _from_checkpoint(folder: pathlib.Path, run: int | None) -> LoadedPolicy:
    from bottlefarm.deploy import convert
    from bottlefarm.train import results

    state_dict, meta, npz = convert.load_farm_checkpoint(folder)
    if meta.get("failed"):  # its parameters froze at their last finite values
        n = meta.get("run", run)
        raise convert.CheckpointError(
            f"policy {folder}: run {n} was marked failed by the farm (a non-finite loss); evaluate a healthy "
            f"run (a sweep folder picks the best one), or deploy this one on purpose with `bottlefarm deploy "
            f"<sweep> --run {n} --allow-failed` and pass the zip, whose metadata records the failure")
    params, _ = results.load_run_checkpoint(folder)
    model = convert.build_sb3(state_dict, meta["network"], meta.get("hparams"))
    return LoadedPolicy(
        params=params, sb3=model, env=meta.get("env", DEFAULT_ENV), env_overrides=dict(meta.get("env_overrides") or {}),
        source={"path": str(folder), "kind": "farm_checkpoint", "sha256": convert.file_sha256(npz),
                "run": meta.get("run", run), "sweep": meta.get("sweep"), "dr_ranges": meta.get("dr_ranges")},
    )
