"""`bottlefarm quickstart`: the whole chain on the machine it finds.

train a sweep (configs/quick.yaml on a CPU, configs/paper.yaml where a GPU is seen) -> Fig. 10
-> seed comparison -> deploy the best run to an SB3 zip -> full-task pipeline (Table 1, .rrd)
and, beside it, the sim-to-real gap (Fig. 11). Everything goes under one folder (default
results/quickstart), which is never overwritten without --force. `--sweep DIR` starts from a
sweep trained before (e.g. `configs/paper.yaml` trained on a GPU elsewhere and copied here)
instead of training one.

On a CPU the kinematic quick sweep trains on one JAX device per core (`mjx_env.xla.split_host_cpu`).
The later steps' start-up runs beside the training: the pipeline's planning server starts in
its own process before it (on the core that the imports and the env build leave idle), and once
the sweep's programs are compiled (the compiles keep both cores of a small machine busy; the
training itself leaves one mostly free) a daemon thread imports torch, SB3 and the steps'
modules (about 6 s on a 2-core CPU). The gap runs in a thread beside the pipeline: both
mostly wait on compiled code (XLA, MuJoCo) that releases the GIL.
"""

from __future__ import annotations

import concurrent.futures as cf
import importlib
import importlib.util
import json
import pathlib
import shutil
import threading
import time

from bottlefarm.common.errors import UserError
from bottlefarm.mjx_env.xla import prepare_jax, split_host_cpu

# What the steps after training import, found before any compile (so a missing one fails
# at once) but not imported: OMPL 1.7.0's wheel segfaults at interpreter exit after any
# `import ompl`, so only pipeline/planning.py's worker process imports it.
STEP_MODULES = {"stable_baselines3": "deploy", "torch": "deploy", "pinocchio": "pipeline (pin)",
                "ompl": "pipeline (ompl==1.7.0)", "cv2": "pipeline (opencv-python-headless)",
                "rerun": "pipeline (rerun-sdk)", "matplotlib": "figures"}


# Imported in the background while the sweep trains. torch.optim loads torch._dynamo with the
# first optimizer (SB3's PPO builds one), about half of torch's import time. The pipeline's
# rerun logger (rerun-sdk, about 1 s) and matplotlib are otherwise imported by their steps.
WARM_MODULES = ("torch", "torch._dynamo", "stable_baselines3", "bottlefarm.deploy.export",
                "bottlefarm.pipeline.run", "bottlefarm.pipeline.rrlog", "bottlefarm.evaluation.gap",
                "bottlefarm.train.plots", "matplotlib.pyplot")


class MissingDependencyError(UserError, RuntimeError):
    """A package a quickstart step needs is not installed."""


class SweepFolderError(UserError, ValueError):
    """`--sweep` names no finished sweep, or comes with options that only training takes."""


def check_sweep_folder(folder: pathlib.Path) -> dict:
    """The status of the finished sweep in `folder`; a SweepFolderError names what is wrong."""
    status_path = folder / "status.json"
    if not status_path.is_file() or not (folder / "config.yaml").is_file():
        if (folder / "sweep" / "status.json").is_file():  # a quickstart's folder: its sweep is inside
            raise SweepFolderError(f"--sweep {folder}: a quickstart's folder; its sweep is --sweep {folder / 'sweep'}")
        raise SweepFolderError(f"--sweep {folder}: no status.json and config.yaml there, so no "
                               f"sweep (`bottlefarm train --config CFG --out {folder}` writes one)")
    try:
        status = json.loads(status_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SweepFolderError(f"--sweep {folder}: {status_path} is not JSON ({e}); resume the sweep "
                               f"(`bottlefarm train --out {folder} --resume`) to rewrite it") from None
    if not isinstance(status, dict):
        raise SweepFolderError(f"--sweep {folder}: {status_path} holds no status object; resume the sweep "
                               f"(`bottlefarm train --out {folder} --resume`) to rewrite it")
    if not status.get("done"):
        raise SweepFolderError(
            f"--sweep {folder}: the sweep is not finished ({status.get('updates_done')} of "
            f"{status.get('n_updates')} updates); `bottlefarm train --out {folder} --resume` finishes it")
    return status


def check_dependencies() -> None:
    missing = [f"{mod} (for {use})" for mod, use in STEP_MODULES.items()
               if importlib.util.find_spec(mod) is None]
    if missing:
        raise MissingDependencyError(
            "missing packages, needed after training: " + ", ".join(missing)
            + "; install the project with `pip install -e .` (see the README's first command)")


def import_later_steps() -> threading.Thread:
    """Import `WARM_MODULES` in a daemon thread (see the module doc); returns the thread. A
    failure here is left for the step that needs the module to report."""
    def load():
        try:
            for name in WARM_MODULES:
                importlib.import_module(name)
        except Exception:  # noqa: BLE001 - the step itself raises it again, with its context
            pass

    thread = threading.Thread(target=load, name="quickstart-imports", daemon=True)
    thread.start()
    return thread


def _gpu_present() -> bool:
    import jax

    return any(d.platform == "gpu" for d in jax.devices())


def main(out: str = "results/quickstart", config: str | None = None, sets: list[str] | None = None,
         pipeline_runs: int | None = None, gap_runs: int | None = None, force: bool = False,
         sweep: str | None = None) -> dict:
    """Run the chain (see module docstring) into `out`; `sweep` skips training and starts from
    that finished sweep. Returns summary.json's content (also written under `out`)."""
    prepare_jax()
    check_dependencies()
    if sweep is not None:
        if config is not None or sets:
            raise SweepFolderError("--sweep takes a trained sweep: --config and --set only "
                                   "apply to the training it skips")
        trained = check_sweep_folder(pathlib.Path(sweep))
    from bottlefarm.train.sweep import cpu_device_limit, load_sweep

    root = pathlib.Path(out)
    if sweep is None:  # before JAX's first device query; the CPU's sweep sets the count
        split_host_cpu(cpu_device_limit(load_sweep(config or "configs/quick.yaml", sets or [])))
    gpu = _gpu_present()
    if sweep is None:
        config = config or ("configs/paper.yaml" if gpu else "configs/quick.yaml")
        folder = root / "sweep"
        cfg = load_sweep(config, [*(sets or []), f"out={folder}"])  # a bad config fails before any file changes
    else:
        config = str(pathlib.Path(sweep) / "config.yaml")
        folder = pathlib.Path(sweep)
        cfg = load_sweep(config)
    if root.exists() and any(root.iterdir()):
        if not force:
            raise FileExistsError(f"{root} already holds results; pass --force to replace them or --out another folder")
        shutil.rmtree(root)
    root.mkdir(parents=True, exist_ok=True)
    pipeline_runs = pipeline_runs or (10 if gpu else 2)
    gap_runs = gap_runs or (10 if gpu else 3)
    t0 = time.perf_counter()
    times: dict[str, float] = {}

    def step(name, fn):
        print(f"\n== {name} ==", flush=True)
        s = time.perf_counter()
        result = fn()
        times[name] = time.perf_counter() - s
        return result

    from bottlefarm.pipeline import planning
    from bottlefarm.train.loop import run_sweep

    planning.start_server()  # its own process: on the core that the imports and env build leave idle
    if sweep is None:
        status = step(f"train {cfg.n_runs} runs x {cfg.total_timesteps} steps ({config})",
                      lambda: run_sweep(cfg, on_compiled=import_later_steps))
    else:
        status = trained
        print(f"\n== trained before: {cfg.n_runs} runs x {cfg.total_timesteps} steps ({folder}) ==")
        import_later_steps()

    from bottlefarm.train import plots

    fig10 = step("Fig. 10", lambda: plots.fig10([folder], out=root / "fig10.png"))
    text, compare_paths = step("compare seeds", lambda: plots.compare([folder], out=root / "compare.png"))
    print(text)

    from bottlefarm.deploy import export

    zip_path = root / "policy.zip"
    deployed = step("deploy the best run to SB3", lambda: export.deploy_run(folder, zip_path))

    from bottlefarm.evaluation import gap
    from bottlefarm.pipeline import run as pipeline_run

    def timed_gap():
        s = time.perf_counter()
        result = gap.run_gap(zip_path, runs=gap_runs, out_dir=root / "gap")
        return result, time.perf_counter() - s

    with cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="quickstart-gap") as pool:
        pending_gap = pool.submit(timed_gap)  # prints nothing: the pipeline's lines stay whole
        table = step(f"full-task pipeline x {pipeline_runs} (the sim-to-real gap x {gap_runs} beside it)",
                     lambda: pipeline_run.run_pipeline(
                         str(zip_path), pipeline_run.PipelineConfig(runs=pipeline_runs,
                                                                    out_dir=str(root / "pipeline"))))
        gap_name = f"sim-to-real gap x {gap_runs}"
        gap_result, gap_s = step(gap_name, pending_gap.result)
        times[gap_name] = gap_s  # its own run time, not the wait after the pipeline

    summary = {
        "device": "gpu" if gpu else "cpu", "config": config, "trained_here": sweep is None,
        "wall_s": time.perf_counter() - t0, "step_s": times,
        "train": {"runs": cfg.n_runs, "failed_runs": status.get("failed_runs", []),
                  "ep_rew_mean_last": status.get("ep_rew_mean_last")},
        "deployed_run": deployed["run"], "pipeline_successes": f"{table['successes']}/{table['runs']}",
        "gap_rmse_rad": gap_result.get("rmse_rad"),
        "artifacts": {
            "sweep": str(folder), "fig10": [str(p) for p in fig10], "compare": [str(p) for p in compare_paths],
            "policy": str(zip_path), "table1": str(root / "pipeline" / "table1.md"),
            "table1_json": str(root / "pipeline" / "table1.json"),
            "rrd": [str(p) for p in sorted((root / "pipeline").glob("run_*.rrd"))],
            "fig11": str(root / "gap" / "fig11.png"), "gap": str(root / "gap" / "gap.json"),
            "summary": str(root / "summary.json"),
        },
    }
    (root / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    print("\n== summary ==")
    print(f"device {summary['device']}, {config}, {summary['wall_s'] / 60:.1f} min")
    verb = "trained" if sweep is None else "took the trained sweep of"
    failed = summary["train"]["failed_runs"] or "none"
    print(f"{verb} {cfg.n_runs} runs (failed: {failed}); deployed run {deployed['run']}")
    print(f"full task: {summary['pipeline_successes']} successes (Table 1 in {summary['artifacts']['table1']})")
    steps = {side: gap_result[side]["steps_to_goal_mean"] for side in ("sim", "real")}
    steps = {side: "never" if v is None else f"{v:.1f}" for side, v in steps.items()}  # None: no run got there
    print(f"sim-to-real gap: RMSE of the relative-angle curves {gap_result['rmse_rad']:.2f} rad; steps to goal "
          f"sim {steps['sim']}, real {steps['real']} (Fig. 11 in {summary['artifacts']['fig11']})")
    for k, v in summary["artifacts"].items():
        if isinstance(v, list):
            v = f"{v[0]} ... {v[-1]} ({len(v)} files)" if len(v) > 3 else ", ".join(v)
        print(f"  {k:11s} {v}")
    return summary
