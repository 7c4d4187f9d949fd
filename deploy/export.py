"""`bottlefarm deploy`: a farm run -> SB3 PPO zip (or ONNX), verified; and SB3 zip -> farm checkpoint."""

from __future__ import annotations

import datetime as dt
import json
import pathlib
from typing import Any

import numpy as np

from bottlefarm.deploy import convert, verify

N_VERIFY = 10_000


def select_run(sweep_dir: pathlib.Path, run: int | None) -> tuple[int, pathlib.Path]:
    """The run folder to deploy: `run`, or the non-failed run with the best final reward."""
    sweep_dir = pathlib.Path(sweep_dir)
    ck = sweep_dir / "checkpoints"
    if not sweep_dir.exists():
        raise convert.CheckpointError(f"{sweep_dir} does not exist: give the results/<sweep> folder of "
                                      f"`bottlefarm train`")
    if not ck.is_dir():
        from bottlefarm.train.results import BRAX_STATUS

        if (sweep_dir / BRAX_STATUS).is_file():
            raise convert.CheckpointError(f"{sweep_dir} holds a `--trainer brax` run, which saves no checkpoints; "
                                          f"deploy a run of the farm (`bottlefarm train` without --trainer)")
        raise convert.CheckpointError(f"{sweep_dir} has no checkpoints/ folder: is it a sweep results folder?")
    runs = sorted(p for p in ck.iterdir() if p.name.startswith("run_"))
    if not runs:
        raise convert.CheckpointError(f"{ck} holds no run_* checkpoints")
    if run is not None:
        folder = ck / f"run_{run:03d}"
        if not folder.is_dir():
            raise convert.CheckpointError(f"run {run} not found in {ck} (runs: 0..{len(runs) - 1})")
        return run, folder
    scored = []
    for folder in runs:
        try:
            meta = json.loads((folder / "params.json").read_text())
            r = meta.get("ep_rew_mean")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError) as e:
            # a damaged run would silently leave the ranking: the best run could be the one skipped
            why = "missing" if isinstance(e, FileNotFoundError) else "damaged"
            raise convert.CheckpointError(
                f"{folder / 'params.json'} is {why}, so the best run cannot be picked; put back a good copy, "
                f"or name the run to deploy with --run N") from None
        if meta.get("failed"):
            continue
        if r is None:  # an imported policy has no training reward: usable, ranked last
            scored.append((-np.inf, int(meta["run"]), folder))
        elif np.isfinite(r):
            scored.append((r, int(meta["run"]), folder))
    if not scored:
        raise convert.CheckpointError(f"no usable (finished, finite-reward) run in {ck}")
    r, best, folder = max(scored)
    return best, folder


def observation_box(scene: str, overrides: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Range of the task's observations: rotations in [-1, 1], positions +-0.2 m of the reset pose."""
    from bottlefarm import mjx_env
    from bottlefarm.mjx_env import task

    obs0, _ = mjx_env.make_gym(scene, **overrides).reset(seed=0)
    R_l, p_l, R_r, p_r = task.split_observation(obs0)
    low = task.observation(-np.ones((3, 3)), p_l - 0.2, -np.ones((3, 3)), p_r - 0.2)
    high = task.observation(np.ones((3, 3)), p_l + 0.2, np.ones((3, 3)), p_r + 0.2)
    return low.astype(np.float32), high.astype(np.float32)


def verify_sb3(model, state_dict, meta, n: int = N_VERIFY, with_rollouts: bool = True) -> dict[str, float]:
    """Max |JAX - torch| of action, value and log_std on random and rollout observations."""
    from bottlefarm.train import networks

    net = meta["network"]
    params = networks.from_sb3_state_dict(state_dict)
    low_a, high_a = net.get("action_low", -1.0), net.get("action_high", 1.0)
    lo, hi = observation_box(meta["env"], meta.get("env_overrides", {}))
    obs = verify.sample_observations(n, lo, hi)
    if with_rollouts:
        rec = verify.rollout_observations(lambda o: model.predict(o, deterministic=True)[0],
                                          meta["env"], meta.get("env_overrides", {}))
        obs = np.concatenate([obs, rec])
    diffs = verify.max_differences(verify.jax_outputs(params, obs, low_a, high_a), verify.sb3_outputs(model, obs))
    verify.assert_equivalent(diffs, "SB3 conversion")
    return {**diffs, "n_observations": int(obs.shape[0])}


def _sweep_config(sweep_dir: pathlib.Path) -> dict[str, Any] | None:
    """The sweep's resolved config (config.yaml), when the folder has one."""
    path = sweep_dir / "config.yaml"
    if not path.is_file():
        return None
    import yaml

    return yaml.safe_load(path.read_text())


def _failure(sweep_dir: pathlib.Path, run: int, meta: dict[str, Any]) -> dict[str, Any]:
    """What the farm knows of a failed run: the update where its loss went non-finite (status.json)
    and the env steps its frozen parameters were trained for (the updates before it)."""
    failed_at = None
    try:
        failed_at = json.loads((sweep_dir / "status.json").read_text())["failed_at_update"][str(run)]
    except (OSError, KeyError, TypeError, json.JSONDecodeError):
        pass
    out: dict[str, Any] = {"failed": True, "failed_at_update": failed_at}
    n_updates, steps = meta.get("n_updates"), meta.get("env_steps")
    if isinstance(failed_at, int) and n_updates and steps is not None:
        out["env_steps"] = (failed_at - 1) * (steps // n_updates)
    return out


def deploy_run(sweep_dir: str | pathlib.Path, out: str | pathlib.Path, run: int | None = None,
               stem: str = "params", fmt: str = "sb3", n_verify: int = N_VERIFY,
               allow_failed: bool = False) -> dict[str, Any]:
    """Convert one run of a sweep; verification runs before anything is written.

    A run the farm marked failed (a non-finite loss: its parameters froze at their last finite
    values) is refused unless `allow_failed`; then the metadata says so (`failed`,
    `failed_at_update`, and `env_steps` of the updates before the failure)."""
    sweep_dir = pathlib.Path(sweep_dir)
    run, folder = select_run(sweep_dir, run)
    state_dict, meta, npz = convert.load_farm_checkpoint(folder, stem)
    failure = _failure(sweep_dir, run, meta) if meta.get("failed") else {"failed": False}
    if failure["failed"] and not allow_failed:
        at = failure["failed_at_update"]
        raise convert.CheckpointError(
            f"run {run} of {sweep_dir} was marked failed by the farm"
            + (f" (non-finite loss at update {at})" if at is not None else "")
            + "; deploy a healthy run (--best picks the best one), or pass --allow-failed to deploy its "
              "last finite parameters anyway")
    model = convert.build_sb3(state_dict, meta["network"], meta.get("hparams"))
    diffs = verify_sb3(model, state_dict, meta, n=n_verify)
    metadata = {
        "source_sweep": str(sweep_dir), "sweep": meta.get("sweep"), "run": run, "checkpoint": stem,
        "checkpoint_sha256": convert.file_sha256(npz), "env": meta["env"],
        "env_overrides": meta.get("env_overrides", {}), "dr_ranges": meta.get("dr_ranges"),
        "env_steps": meta.get("env_steps"), "hparams": meta.get("hparams"), "network": meta["network"],
        **failure, "sweep_config": _sweep_config(sweep_dir),
        "verification_max_abs_diff": diffs, "created": dt.datetime.now(dt.UTC).isoformat(),
    }
    out = pathlib.Path(out)
    if fmt == "sb3":
        convert.write_zip(model, out, metadata)
    elif fmt == "onnx":
        from bottlefarm.deploy import onnx_export

        onnx_export.export(model, out, metadata)
    else:
        raise ValueError(f"format {fmt!r}; expected 'sb3' or 'onnx'")
    return {"out": str(out), **metadata}


def import_zip(zip_path: str | pathlib.Path, out_dir: str | pathlib.Path, env: str | None = None,
               env_overrides: dict[str, Any] | None = None) -> pathlib.Path:
    """SB3 PPO zip (same architecture) -> farm checkpoint folder `out_dir/checkpoints/run_000`.
    An `out_dir` that already holds a sweep or an import (checkpoints, metrics) is refused: its
    run 0 would be replaced under the other runs' metrics and best checkpoints."""
    from bottlefarm.train import networks, results

    zip_path, out_dir = pathlib.Path(zip_path), pathlib.Path(out_dir)
    held = [name for name in ("checkpoints", "metrics.csv", "status.json") if (out_dir / name).exists()]
    if held:
        raise convert.CheckpointError(f"{out_dir} already holds {', '.join(held)} (a sweep or an earlier import); "
                                      f"importing would replace its run 0: pass another --out")
    model, net, sd, source = convert.load_sb3_zip(zip_path)
    meta = {
        "network": net,
        "env": env or source.get("env", "unscrew"),
        "env_overrides": env_overrides if env_overrides is not None else source.get("env_overrides", {}),
        "dr_ranges": source.get("dr_ranges"),
        "sweep": f"import:{zip_path.name}", "run": 0, "seed": None,
        "hparams": convert.sb3_hparams(model),
        "env_steps": int(model.num_timesteps), "ep_rew_mean": None, "failed": False,
        "imported_from": str(zip_path), "source_sha256": convert.file_sha256(zip_path),
    }
    folder = pathlib.Path(out_dir) / "checkpoints" / "run_000"
    folder.mkdir(parents=True, exist_ok=True)
    results.write_run_checkpoint(folder, "params", networks.from_sb3_state_dict(sd), meta)
    return folder
