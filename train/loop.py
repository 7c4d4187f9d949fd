"""The thin Python loop over jitted chunks: `run_sweep(cfg)` trains a sweep to `results/<sweep>/`.

After every chunk of `cfg.chunk_updates` updates it appends the chunk's metrics to metrics.csv
and to each run's TensorBoard events (`train.tb_log`), rewrites each run's checkpoint (and its
best one), then the whole state and status.json (layout in `train.results`). A kill loses at
most the chunk in flight;
`run_sweep(cfg, resume=True)` continues from `state.npz` and gives bit-identical results to an
uninterrupted run (the state holds params, Adam moments, env states and keys).
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import pathlib
import sys
import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from bottlefarm.train import results as R
from bottlefarm.train import tb_log
from bottlefarm.train.resume_check import ResumeError, check_resume_folder
from bottlefarm.train.sweep import SweepConfig, SweepConfigError, dr_ranges, load_sweep, save_resolved

REWARD_KEY = "rollout/ep_rew_mean"


def _check_out_dir(cfg: SweepConfig, resume: bool) -> pathlib.Path:
    """The output folder, checked before any env or compile: a resume needs a landed chunk
    (state.npz, checked by `resume_check.check_resume_folder`) and the saved config; a fresh
    sweep needs a folder where no chunk has landed (no state.npz, no status.json; metrics rows
    only of this same config's first chunk, which a kill cut short and the new start drops)."""
    out = cfg.out_dir
    state_path = out / "state.npz"
    if resume:
        if not state_path.exists():
            landed = (out / "status.json").exists()
            raise ResumeError(f"--resume: no {state_path}; "
                              + ("it was removed, so the sweep cannot continue: train into a new folder (--out)"
                                 if landed else "no chunk landed yet: start the sweep again without --resume"))
        saved = load_sweep(out / "config.yaml")
        if saved.to_dict() | {"out": ""} != cfg.to_dict() | {"out": ""}:
            diff = {k: (v, cfg.to_dict()[k]) for k, v in saved.to_dict().items()
                    if k != "out" and cfg.to_dict()[k] != v}
            raise ResumeError(f"--resume: config differs from {out / 'config.yaml'} "
                              f"(saved, requested): {diff}")
        check_resume_folder(out)
    elif state_path.exists() or (out / "status.json").exists() or (
            (out / "metrics.csv").exists() and not _same_config(cfg, out / "config.yaml")):
        raise ResumeError(f"{out} already holds a sweep; pass --resume to continue it or "
                          f"--out to write elsewhere")
    out.mkdir(parents=True, exist_ok=True)
    return out


def _same_config(cfg: SweepConfig, path: pathlib.Path) -> bool:
    """`path` (a saved config.yaml) holds `cfg`, but for its output folder."""
    try:
        return path.is_file() and load_sweep(path).to_dict() | {"out": ""} == cfg.to_dict() | {"out": ""}
    except SweepConfigError:
        return False


def _network_meta(cfg: SweepConfig, farm, params_run: dict) -> dict[str, Any]:
    kernel = params_run["mlp_extractor"]["policy_net"]["0"]["kernel"]
    return {
        "obs_size": int(kernel.shape[0]),
        "action_size": int(farm.env.action_size),
        "hidden_sizes": list(cfg.ppo.hidden_sizes),
        "activation": "tanh",
        "log_std": np.asarray(params_run["log_std"]).tolist(),
        "action_low": cfg.ppo.action_low,
        "action_high": cfg.ppo.action_high,
        "params_layout": "SB3 MlpPolicy state-dict names, flax kernels [in, out]",
    }


def _write_checkpoints(cfg, farm, params, progress, chunk_reward, hparams) -> None:
    """Every run's `params` (and, when its reward improved, `best`) checkpoint; the runs are
    written by a few threads at once, as each file is fsynced (100 runs: 200-400 files)."""
    def write(run: int) -> None:
        run_params = jax.tree_util.tree_map(lambda x: x[run], params)
        reward = float(chunk_reward[run])
        meta = {
            "network": _network_meta(cfg, farm, run_params),
            "env": cfg.env, "env_overrides": dict(cfg.env_overrides),
            "dr_ranges": dr_ranges(cfg, run),  # this run's own ranges where the sweep sets them
            "sweep": cfg.name, "run": run, "seed": cfg.seed,
            "hparams": {k: float(v[run]) for k, v in hparams.items()},
            "n_updates": int(progress["updates_done"]),
            "env_steps": int(progress["updates_done"]) * cfg.ppo.samples_per_update,
            "ep_rew_mean": reward, "failed": bool(progress["failed"][run]),
        }
        folder = cfg.out_dir / "checkpoints" / f"run_{run:03d}"
        R.write_run_checkpoint(folder, "params", run_params, meta)
        if np.isfinite(reward) and not meta["failed"] and reward > progress["best_reward"][run]:
            progress["best_reward"][run] = reward  # one element per run: no two threads share one
            R.write_run_checkpoint(folder, "best", run_params, meta)

    with cf.ThreadPoolExecutor(max_workers=min(8, cfg.n_runs)) as pool:
        list(pool.map(write, range(cfg.n_runs)))  # list(): re-raise a failed write


def _failed_at(failed_before, failed_now, losses, first_update):
    """Update (1-based) where each run failed: first non-finite loss, else the chunk's last."""
    at = np.asarray(failed_before, np.int64).copy()
    for run in np.flatnonzero(failed_now & (failed_before < 0)):
        bad = np.flatnonzero(~np.isfinite(losses[run]))
        at[run] = first_update + 1 + (bad[0] if bad.size else losses.shape[1] - 1)
    return at


def _decide(cfg: SweepConfig, resume: bool) -> tuple[str, dict[str, Any] | None]:
    """Process 0's verdict on the output folder, shared with every process: ('train', None),
    or ('finished', status) for a resume of a finished sweep; raises ResumeError on every process
    when process 0 refuses the folder. Only process 0 reads or creates it."""
    verdict, status, error = "train", None, None
    if jax.process_count() > 1:
        from bottlefarm.train import distributed

        distributed.check_same_sweep(cfg.to_dict(), resume)
    if jax.process_index() == 0:
        try:
            out = _check_out_dir(cfg, resume)
            status_path = out / "status.json"
            if resume and status_path.exists():
                status = json.loads(status_path.read_text())
                _check_process_count(status, status_path)
                if status.get("updates_done", 0) >= cfg.n_updates:
                    verdict = "finished"
        except ResumeError as e:
            error = e
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        code = {"train": 0, "finished": 1, "error": 2}["error" if error else verdict]
        code = int(multihost_utils.broadcast_one_to_all(np.int32(code)))
        if code == 2 and error is None:
            error = ResumeError(f"process 0 refused {cfg.out_dir} (its message says why)")
        verdict = "finished" if code == 1 else verdict
    if error is not None:
        raise error
    return verdict, status


def _check_process_count(status: dict[str, Any], path: pathlib.Path) -> None:
    """A resume needs the processes and devices the sweep was trained on (the runs' slots and
    their shards follow from them)."""
    want = (status.get("processes", 1), status.get("devices"))
    have = (jax.process_count(), jax.device_count())
    if want[0] != have[0] or want[1] not in (None, have[1]):
        def count(n, what):
            if n is None:  # a status.json written before devices were recorded
                return f"an unrecorded number of {what}s"
            return f"{n} {what}" + ("" if n == 1 else "es" if what == "process" else "s")

        raise ResumeError(
            f"--resume: {path} was trained by {count(want[0], 'process')} with {count(want[1], 'device')}, "
            f"this is {count(have[0], 'process')} with {count(have[1], 'device')}; resume with the same: start "
            f"{count(want[0], 'process')} with JAX_NUM_PROCESSES={want[0]} (see train/distributed.py) on as "
            f"many devices")


def _fresh_progress(n_runs: int) -> dict[str, np.ndarray]:
    """The progress a new sweep starts from (state.npz keeps it beside the state)."""
    return {"updates_done": np.int64(0), "failed": np.zeros(n_runs, bool),
            "failed_at": np.full(n_runs, -1, np.int64), "best_reward": np.full(n_runs, -np.inf)}


def _load_state(farm, path: pathlib.Path, n_runs: int):
    """state.npz read by process 0 and sent to every process (no shared folder needed)."""
    shapes = farm.state_shapes()
    if jax.process_count() == 1:
        return R.load_state(path, shapes)
    from jax.experimental import multihost_utils

    if jax.process_index() == 0:
        host_state, saved = R.load_state(path, shapes)
    else:
        host_state = jax.tree_util.tree_map(lambda x: np.zeros(x.shape, x.dtype), shapes)
        saved = _fresh_progress(n_runs)  # a placeholder of the same structure, overwritten
    saved = {k: np.asarray(v) for k, v in saved.items()}
    return jax.tree_util.tree_map(np.asarray, multihost_utils.broadcast_one_to_all((host_state, saved)))


def run_sweep(cfg: SweepConfig, *, resume: bool = False, env: Any = None, show_progress: bool = True,
              max_chunks: int | None = None, on_compiled: Callable[[], None] | None = None) -> dict[str, Any]:
    """Train (or continue) the sweep; returns the final status dict (also in status.json).

    `env` replaces `mjx_env.make(cfg.env, ...)` (tests pass a toy env); `max_chunks` stops after
    that many chunks of this call, as a kill between chunks would. `on_compiled()` is called
    once, when the programs are compiled and the first chunk is about to train (`quickstart`
    loads its later steps' modules from there on, beside the training). With several processes
    (`train.distributed`) every process calls it alike; only process 0 reads and writes the
    folder.
    """
    out = cfg.out_dir
    t_start = time.perf_counter()
    verdict, status = _decide(cfg, resume)
    if verdict == "finished":
        if status is None:
            return {}
        print(f"{out}: the sweep is already finished ({status['updates_done']} of "
              f"{cfg.n_updates} updates); nothing to train", file=sys.stderr)
        return {**status, "this_call": {"compile_s": 0.0, "train_s": 0.0, "wall_s": 0.0,
                                        "env_steps": 0, "env_steps_per_s": None}}
    from bottlefarm.train import distributed
    from bottlefarm.train import farm as F  # JAX and the env only after the config and folder checks

    farm = F.build_farm(cfg, env=env)
    writer = F.is_writer()
    if resume:
        try:
            host_state, saved = _load_state(farm, out / "state.npz", cfg.n_runs)
        except ValueError as e:  # arrays of another env or PPO shape
            raise ResumeError(f"--resume: {e}; train this config into a new folder (--out)") from None
        state = farm.shard(host_state)
        failed = farm.shard(np.pad(saved["failed"], (0, farm.n_slots - cfg.n_runs), mode="edge"))
        progress = {k: np.array(v) for k, v in saved.items()}
        if writer:
            R.truncate_metrics(out / "metrics.csv", int(progress["updates_done"]))
            tb_log.rebuild(out, int(progress["updates_done"]))
    else:
        if writer:
            save_resolved(cfg, out / "config.yaml")
            (out / "metrics.csv").unlink(missing_ok=True)  # rows of a first chunk that never landed
            tb_log.drop_after(out / "tb", 0)  # files of an earlier sweep whose first chunk never landed
        farm.start_compile()  # in worker threads, overlapping the init
        state, failed = farm.init_state()
        progress = _fresh_progress(cfg.n_runs)
    hparams = cfg.run_hparams()
    spu = cfg.ppo.samples_per_update
    total_steps = cfg.n_updates * spu * cfg.n_runs
    done_updates = int(progress["updates_done"])
    bar = None
    if show_progress and writer:
        from tqdm.auto import tqdm

        bar = tqdm(total=total_steps, initial=done_updates * spu * cfg.n_runs, unit="step",
                   unit_scale=True, desc=cfg.name, dynamic_ncols=True)
    compile_s, train_s, steps_this_call, chunks = 0.0, 0.0, 0, 0
    status = {}
    try:
        while done_updates < cfg.n_updates and (max_chunks is None or chunks < max_chunks):
            n = cfg.chunk_sizes(done_updates)[0]
            compile_s += farm.compile()
            if on_compiled is not None and chunks == 0:
                on_compiled()
            t0 = time.perf_counter()
            failed_before = progress["failed_at"]
            state, failed, metrics = farm.chunk(state, failed, n)
            # Gathers from every process (collectives: every process takes part, writer or not).
            metrics, failed_host, params = F.to_host((metrics, failed, state.params), cfg.n_runs)
            host_state = farm.host_state(state)
            train_s += time.perf_counter() - t0
            progress["failed_at"] = _failed_at(failed_before, failed_host,
                                               metrics["train/loss"], done_updates)
            progress["failed"] = failed_host
            first_update, done_updates = done_updates, done_updates + n
            progress["updates_done"] = np.int64(done_updates)
            steps_this_call += n * spu * cfg.n_runs
            chunks += 1
            status = _status(cfg, progress, metrics, compile_s, train_s, steps_this_call,
                             time.perf_counter() - t_start)
            if writer:
                rows = list(R.metric_rows(metrics, first_update, progress["failed_at"]))
                R.append_metrics(out / "metrics.csv", rows)
                tb_log.write_rows(out / "tb", rows)
                _write_checkpoints(cfg, farm, params, progress, metrics[REWARD_KEY][:, -1],
                                   hparams)
                R.save_state(out / "state.npz", host_state, progress)
                R.atomic_write_json(out / "status.json", status)
            if bar is not None:
                reward = metrics[REWARD_KEY][~failed_host, -1]
                reward = reward[np.isfinite(reward)]  # NaN until a run's first episode ends
                bar.set_postfix(ep_rew_mean=f"{reward.mean():.1f}" if reward.size else "-",
                                failed=int(failed_host.sum()))
                bar.update(n * spu * cfg.n_runs)
    except Exception as e:
        lost = distributed.lost_peer(e)
        if lost is not None:
            raise lost from e
        raise
    finally:
        if bar is not None:
            bar.close()
    if writer and not status and (out / "status.json").exists():
        status = json.loads((out / "status.json").read_text())  # max_chunks=0
    return status


def _status(cfg, progress, metrics, compile_s, train_s, steps, wall_s) -> dict[str, Any]:
    failed_runs = [int(r) for r in np.flatnonzero(progress["failed"])]
    final = metrics[REWARD_KEY][:, -1]
    return {
        "sweep": cfg.name,
        "updates_done": int(progress["updates_done"]),
        "n_updates": cfg.n_updates,
        "env_steps_per_run": int(progress["updates_done"]) * cfg.ppo.samples_per_update,
        "done": int(progress["updates_done"]) >= cfg.n_updates,
        "failed_runs": failed_runs,
        "failed_at_update": {str(r): int(progress["failed_at"][r]) for r in failed_runs},
        "ep_rew_mean_last": [None if not np.isfinite(v) or r in failed_runs else float(v)
                             for r, v in enumerate(final)],
        "processes": jax.process_count(),
        "devices": jax.device_count(),
        "this_call": {"compile_s": compile_s, "train_s": train_s, "wall_s": wall_s,
                      "env_steps": steps,
                      "env_steps_per_s": steps / train_s if train_s > 0 else None},
    }
