"""The `bottlefarm` command line. Subcommands import their heavy modules lazily."""

from __future__ import annotations

import argparse
import gc
import json
import os
import pathlib
import sys
import warnings

import bottlefarm
from bottlefarm.common.errors import UserError, check_at_least, debug_enabled, format_error


def _sweep_config(args: argparse.Namespace):
    """The sweep of `train`/`bench`: --config and --set; `train --resume` without --config
    starts from the folder's saved config.yaml (so --set may only repeat what it holds)."""
    from bottlefarm.train.sweep import load_sweep

    sets = list(args.set or [])
    if getattr(args, "out", None):
        sets.append(f"out={args.out}")
    config = args.config
    if config is None and not getattr(args, "resume", False):
        from bottlefarm.train.sweep import SweepConfigError, shipped_configs

        raise SweepConfigError(f"give a sweep with --config: a YAML file or a shipped name "
                               f"({', '.join(shipped_configs())}), e.g. `bottlefarm train --config quick`")
    if config is None:
        from bottlefarm.train.resume_check import ResumeError

        out = pathlib.Path(args.out) if args.out else load_sweep(None, sets).out_dir
        config = out / "config.yaml"
        if not config.is_file():
            raise ResumeError(f"--resume without --config reads the sweep's saved config, but {config} "
                              f"does not exist; pass --out <the sweep's folder> (or --config)")
    return load_sweep(config, sets)


def _train(args: argparse.Namespace) -> int:
    if args.trainer == "brax" and args.resume:
        raise UserError("--trainer brax trains in one call and saves no state to resume; --resume is the farm's")
    cfg = _sweep_config(args)
    from bottlefarm.train import distributed

    processes = distributed.initialize()
    if processes > 1 and args.trainer == "brax":
        raise UserError(f"--trainer brax trains on one process, this is one of {processes}; start it alone "
                        f"(without JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID, outside "
                        f"srun or mpirun), or use the farm")
    if processes == 1 and args.trainer == "farm":
        from bottlefarm.mjx_env.xla import split_host_cpu
        from bottlefarm.train.sweep import cpu_device_limit

        split_host_cpu(cpu_device_limit(cfg))
    if args.trainer == "brax":
        from bottlefarm.train import brax_ppo

        if cfg.n_runs > 1:
            print(f"note: --trainer brax trains run 0 of the {cfg.n_runs} (seed {cfg.seed}); the farm trains "
                  f"them all", file=sys.stderr)
        result = brax_ppo.train_sweep(cfg)
        print(json.dumps(result, indent=2))
        return 0
    from bottlefarm.train.loop import run_sweep  # its ResumeError is a UserError

    try:
        status = run_sweep(cfg, resume=args.resume, show_progress=not args.no_progress)
    except distributed.PeerLostError as e:
        # End now: JAX's shutdown would wait for the lost process at its barrier, then abort.
        print(format_error("train", e), file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(2)
    from bottlefarm.train.farm import is_writer

    if status and is_writer():  # every process trains; process 0 reports
        print(json.dumps(status, indent=2))
    return 1 if len(status.get("failed_runs", [])) == cfg.n_runs else 0


def _plot(args: argparse.Namespace) -> int:
    from bottlefarm.train import plots

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", plots.EmptyCurveWarning)
            paths = plots.fig10(args.sweeps, out=args.out)
    except (FileNotFoundError, ValueError) as e:  # plots names the folder or file
        raise UserError(str(e)) from e
    for w in caught:
        if issubclass(w.category, plots.EmptyCurveWarning):
            print(f"warning: {w.message}", file=sys.stderr)
        else:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def _compare(args: argparse.Namespace) -> int:
    from bottlefarm.train import plots

    try:
        text, paths = plots.compare(args.sweeps, out=args.out, converge_tol=args.converge_tol)
    except (FileNotFoundError, ValueError) as e:  # plots names the folder or file
        raise UserError(str(e)) from e
    print(text)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def _deploy(args: argparse.Namespace) -> int:
    from bottlefarm.deploy import export

    if args.import_zip:
        ignored = [name for name, given in (("a sweep folder", args.sweep), ("--run", args.run is not None),
                                            ("--best", args.best), ("--best-checkpoint", args.best_checkpoint),
                                            ("--allow-failed", args.allow_failed),
                                            ("--format onnx", args.format == "onnx")) if given]
        if ignored:
            raise UserError(f"--import turns an SB3 zip into a farm checkpoint and takes only --out; drop "
                            f"{', '.join(ignored)}")
        folder = export.import_zip(args.import_zip, args.out or "results/imported")
        print(f"wrote farm checkpoint {folder}")
        return 0
    if not args.sweep:
        raise UserError("give a results/<sweep> folder (or --import policy.zip)")
    suffix = ".onnx" if args.format == "onnx" else ".zip"
    out = args.out or f"policy{suffix}"
    if not out.endswith(suffix):
        raise UserError(f"--format {args.format} writes a {suffix} file, but --out is {out!r}; name it *{suffix}")
    info = export.deploy_run(args.sweep, out, run=None if args.best else args.run,
                             stem="best" if args.best_checkpoint else "params", fmt=args.format,
                             allow_failed=args.allow_failed)
    d = info["verification_max_abs_diff"]
    if info.get("failed"):
        print(f"warning: run {info['run']} was marked failed by the farm at update {info.get('failed_at_update')}; "
              f"deployed its last finite parameters as asked (--allow-failed)", file=sys.stderr)
    which = "best-reward checkpoint" if args.best_checkpoint else "last checkpoint"
    print(f"run {info['run']} of {info['sweep']} ({which}) -> {info['out']} ({args.format}); max |JAX - torch| on "
          f"{d['n_observations']} observations: action {d['action']:.2e}, value {d['value']:.2e}, "
          f"log_std {d['log_std']:.2e}")
    if "onnx_max_abs_diff" in info:
        o = info["onnx_max_abs_diff"]
        print(f"{info['out']} checked with onnxruntime: max |ONNX - torch| action "
              f"{o['action']:.2e}, value {o['value']:.2e}")
    return 0


def _pipeline(args: argparse.Namespace) -> int:
    from bottlefarm.pipeline import run

    if args.spawn and args.no_rrd:
        raise UserError("--spawn opens a rerun viewer on the runs' recordings, which --no-rrd turns off; drop one")
    cfg = run.PipelineConfig(runs=args.runs, seed=args.seed, out_dir=args.out, rrd=not args.no_rrd,
                             spawn=args.spawn)
    try:
        t = run.run_pipeline(args.policy, cfg)
    except run.PipelineInterrupted as e:  # the finished runs' table is on disk
        print(f"bottlefarm pipeline: {e}", file=sys.stderr)
        return 130  # 128 + SIGINT, as a shell reports a command Ctrl-C ended
    print(f"wrote {args.out}/table1.md, {args.out}/table1.json" + ("" if args.no_rrd else f", {args.out}/run_*.rrd"))
    return 0 if t["successes"] == t["runs"] else 1


def _gap(args: argparse.Namespace) -> int:
    rest = list(args.rest)
    if "--heldout" in rest:
        rest.remove("--heldout")
        from bottlefarm.evaluation import heldout

        return heldout.main(rest)
    if "--grid" in rest:
        rest.remove("--grid")
        from bottlefarm.evaluation import robustness

        return robustness.main(rest)
    from bottlefarm.evaluation import gap

    return gap.main(rest)


def _quickstart(args: argparse.Namespace) -> int:
    from bottlefarm import quickstart

    check_at_least({"--pipeline-runs": (args.pipeline_runs, 1, "full-task runs"),
                    "--gap-runs": (args.gap_runs, 1, "gap runs per side")})
    try:
        quickstart.main(out=args.out, config=args.config, sets=args.set or [], pipeline_runs=args.pipeline_runs,
                        gap_runs=args.gap_runs, force=args.force, sweep=args.sweep)
    except FileExistsError as e:  # the message says --force or --out
        raise UserError(str(e)) from e
    return 0


BENCH_OPTIONS = {  # option: the benchmarks that read it (the others would ignore it silently)
    "--env": ("env",), "--batch-sizes": ("env",), "--steps": ("env",), "--config": ("farm",),
    "--set": ("env", "farm", "quickstart"), "--runs": ("farm", "quickstart"), "--timesteps": ("farm",),
    "--results-out": ("farm",), "--no-sb3": ("farm",), "--sb3-steps": ("farm",), "--sb3-procs": ("farm",),
    "--max-other": ("quickstart",), "--tests": ("quickstart",),
}


def _bench(args: argparse.Namespace) -> int:
    defaults = build_parser().parse_args(["bench", args.what])
    for option, modes in BENCH_OPTIONS.items():
        dest = option.lstrip("-").replace("-", "_")
        if args.what not in modes and getattr(args, dest) != getattr(defaults, dest):
            raise UserError(f"{option} is an option of `bench {' | '.join(modes)}`, not of `bench {args.what}`")
    checks = {  # option: (value, least allowed, what it counts), for the benchmark named
        "env": {"--steps": (args.steps, 1, "timed control steps"),
                "--batch-sizes": (min(args.batch_sizes), 1, "worlds in every batch")},
        "farm": {"--sb3-steps": (args.sb3_steps, 2, "env steps per SB3 process (its minibatch needs 2)"),
                 "--sb3-procs": (args.sb3_procs, 1, "SB3 processes"), "--runs": (args.runs, 1, "PPO runs"),
                 "--timesteps": (args.timesteps, 1, "env steps per run")},
        "quickstart": {"--max-other": (args.max_other, 0, "CPU seconds per second"),
                       "--runs": (args.runs, 1, "cold quickstarts")},
    }[args.what]
    check_at_least(checks)
    if args.what == "farm":
        from bottlefarm.bench import farm as bench_farm

        bench_farm.main(config=args.config, sets=args.set or [], runs=args.runs,
                        timesteps=args.timesteps, sb3_steps=args.sb3_steps,
                        sb3_procs=args.sb3_procs, out=args.out or "results/bench/farm.json",
                        results_out=args.results_out, sb3=not args.no_sb3)
        return 0
    if args.what == "env":
        from bottlefarm.bench import env as bench_env

        try:
            overrides = _task_sets(args.set or [])
            bench_env.main(
                env_name=args.env, batch_sizes=args.batch_sizes, n_steps=args.steps,
                out=args.out or "results/bench/env.json", overrides=overrides,
            )
        except ValueError as e:  # a task override the env refuses, named
            raise UserError(str(e)) from e
        return 0
    if args.what == "quickstart":
        from bottlefarm.bench import quickstart as bench_quickstart

        sets = [a for kv in (args.set or []) for a in ("--set", kv)]
        try:
            bench_quickstart.main(runs=3 if args.runs is None else args.runs, args=sets,
                                  max_other=args.max_other, tests=args.tests,
                                  out=args.out or "results/bench/quickstart_cpu.json")
        except ValueError as e:
            raise UserError(str(e)) from e
        return 0
    raise SystemExit(f"unknown benchmark {args.what!r}")


def _task_sets(sets: list[str]) -> dict:
    """`KEY=VALUE` strings -> task-config overrides (values parsed as YAML)."""
    from bottlefarm.train.keyvalue import parse_sets

    return parse_sets(sets, "set")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="bottlefarm",
        description="Train and deploy a TIAGo++ bottle-opening skill (MJX + PPO farm + SB3 pipeline).",
        epilog="The chain: train -> plot, compare -> deploy -> pipeline, gap; quickstart runs all of it. "
               "A bad input ends in one line `bottlefarm <command>: error: ...` and exit status 2; "
               "`bottlefarm --debug <command> ...` (or BOTTLEFARM_DEBUG=1) shows its traceback.",
    )
    p.add_argument("--debug", action="store_true", help="show the traceback of a refused input")
    p.add_argument("--version", action="version", version=f"%(prog)s {bottlefarm.__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    q = sub.add_parser("quickstart", help="the whole chain: train, Fig. 10, compare, deploy, pipeline, Fig. 11")
    q.add_argument("--out", default="results/quickstart", help="folder for every artifact (default results/quickstart)")
    q.add_argument("--config", default=None,
                   help="sweep YAML or shipped config name (default quick on CPU, paper on GPU)")
    q.add_argument("--set", action="append", metavar="KEY=VALUE", help="sweep config override")
    q.add_argument("--pipeline-runs", type=int, default=None, help="full-task runs (default 2 CPU, 10 GPU)")
    q.add_argument("--gap-runs", type=int, default=None, help="gap runs per side (default 3 CPU, 10 GPU)")
    q.add_argument("--force", action="store_true", help="replace an earlier quickstart folder")
    q.add_argument("--sweep", default=None, metavar="DIR",
                   help="start from this trained sweep (e.g. a GPU study copied here) instead of training")
    q.set_defaults(func=_quickstart)

    t = sub.add_parser("train", help="train a sweep of PPO runs (results/<sweep>/)")
    t.add_argument("--config", default=None,
                   help="sweep YAML, or a shipped config by name from any folder (quick, paper, ...)")
    t.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config key, dotted for nested (ppo.n_envs=8); repeatable")
    t.add_argument("--resume", action="store_true", help="continue from the last saved chunk")
    t.add_argument("--out", default=None, help="output folder (default results/<sweep name>)")
    t.add_argument("--trainer", choices=["farm", "brax"], default="farm",
                   help="farm (default): every run, vmapped, SB3's PPO maths, checkpoints for deploy; brax: "
                        "brax.training's ppo.train of run 0 as a reference (brax_status.json, no checkpoints)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.set_defaults(func=_train)

    pl = sub.add_parser("plot", help="figures from results/<sweep> folders")
    pl.add_argument("figure", choices=["fig10"],
                    help="fig10: episode length and reward over env steps, mean +- std of runs")
    pl.add_argument("sweeps", nargs="+", help="results/<sweep> folders, overlaid")
    pl.add_argument("--out", default="fig10.png", help="PNG path, a CSV of the curves beside it (default fig10.png)")
    pl.set_defaults(func=_plot)

    c = sub.add_parser("compare", help="per-run table, best run and across-sweep stats")
    c.add_argument("sweeps", nargs="+", help="results/<sweep> folders")
    c.add_argument("--out", default="compare.png",
                   help="PNG path, the table's CSV and compare_summary.json beside it (default compare.png)")
    c.add_argument("--converge-tol", type=float, default=0.05,
                   help="converged: ep_rew_mean within this fraction of the final plateau (default 0.05)")
    c.set_defaults(func=_compare)

    d = sub.add_parser("deploy", help="farm run -> stable-baselines3 PPO zip (or ONNX), verified")
    d.add_argument("sweep", nargs="?", help="results/<sweep> folder")
    g = d.add_mutually_exclusive_group()
    g.add_argument("--run", type=int, default=None, help="run index (default: the best run)")
    g.add_argument("--best", action="store_true", help="the non-failed run with the best final reward (default)")
    d.add_argument("--best-checkpoint", action="store_true",
                   help="that run's best-reward checkpoint instead of its last one")
    d.add_argument("--allow-failed", action="store_true",
                   help="deploy a run the farm marked failed (its last finite parameters); the zip's "
                        "metadata records the failure")
    d.add_argument("--format", choices=["sb3", "onnx"], default="sb3", help="output format")
    d.add_argument("--out", default=None, help="output path (default policy.zip / policy.onnx)")
    d.add_argument("--import", dest="import_zip", default=None, metavar="ZIP",
                   help="the reverse: an SB3 PPO zip -> a farm checkpoint under --out (default results/imported)")
    d.set_defaults(func=_deploy)

    pp = sub.add_parser("pipeline", help="the CPU full task with an SB3 policy: Table 1 and .rrd files")
    pp.add_argument("--policy", required=True, help="SB3 PPO zip (from `bottlefarm deploy`)")
    pp.add_argument("--runs", type=int, default=10, help="full-task executions (default 10)")
    pp.add_argument("--seed", type=int, default=0, help="seed of the bottle placements (default 0)")
    pp.add_argument("--out", default="results/pipeline", help="output folder (default results/pipeline)")
    pp.add_argument("--no-rrd", action="store_true", help="skip the rerun recordings")
    pp.add_argument("--spawn", action="store_true", help="also open a rerun viewer")
    pp.set_defaults(func=_pipeline)

    gp = sub.add_parser("gap", add_help=False,
                        help="sim-to-real gap (Fig. 11); with --grid the pitch x friction robustness map, with "
                             "--heldout several policies on the real side over held-out conditions "
                             "(`bottlefarm gap --help`, `gap --grid --help`, `gap --heldout --help`)")
    gp.add_argument("rest", nargs=argparse.REMAINDER)
    gp.set_defaults(func=_gap)

    b = sub.add_parser("bench", help="benchmarks that write JSON under results/bench/")
    b.add_argument("what", choices=["env", "farm", "quickstart"],
                   help="env: MJX env steps/s vs bare mjx.step; farm: the 100-run study vs SB3; "
                        "quickstart: `bottlefarm quickstart` from empty caches, several runs")
    b.add_argument("--env", default="unscrew_thread", help="env name (default: unscrew_thread)")
    b.add_argument("--batch-sizes", type=int, nargs="+", default=[1024, 4096, 16384, 32768],
                   help="numbers of parallel worlds to time")
    b.add_argument("--steps", type=int, default=20, help="timed control steps per batch size")
    b.add_argument("--out", default=None,
                   help="output JSON path (default results/bench/env.json, farm.json or quickstart_cpu.json)")
    b.add_argument("--config", default="configs/paper.yaml",
                   help="farm: sweep config to time (a YAML or a shipped name)")
    b.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="farm and quickstart: sweep config override; env: task config override "
                        "(e.g. mjx_solver_iterations=4)")
    b.add_argument("--runs", type=int, default=None,
                   help="farm: runs (default: the config's); quickstart: cold runs to time (default 3)")
    b.add_argument("--timesteps", type=int, default=None,
                   help="farm: env steps per run (default: the config's)")
    b.add_argument("--results-out", default=None, metavar="DIR",
                   help="farm: train for real into DIR (metrics, checkpoints) while timing")
    b.add_argument("--no-sb3", action="store_true", help="farm: skip the SB3 baseline")
    b.add_argument("--sb3-steps", type=int, default=4096,
                   help="farm: env steps each SB3 process trains for its timing")
    b.add_argument("--sb3-procs", type=int, default=None,
                   help="farm: parallel SB3 processes (default: one per CPU core)")
    b.add_argument("--max-other", type=float, default=0.1,
                   help="quickstart: a run during which other processes and the hypervisor took more than "
                        "this many CPU seconds per second is marked busy and left out of the summary "
                        "(default 0.1)")
    b.add_argument("--tests", action="store_true",
                   help="quickstart: also time the default test suite (bash scripts/test.sh) once")
    b.set_defaults(func=_bench)
    return p


def enable_compile_cache() -> str | None:
    """JAX's persistent compilation cache for every subcommand (set before JAX is imported), so
    a rerun of the same sweep, benchmark or evaluation skips its compiles. Folder:
    `$BOTTLEFARM_JAX_CACHE`, default `~/.cache/bottlefarm/jax`; `BOTTLEFARM_JAX_CACHE=off` disables it, and an explicit
    `JAX_COMPILATION_CACHE_DIR` wins. The farm's program cache (`train.cache`: its traced and
    lowered programs) sits beside it, `<folder>_programs`, unless `BOTTLEFARM_PROGRAM_CACHE`
    names another folder or `off`. Returns the folder in use (None: off)."""
    if "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return os.environ["JAX_COMPILATION_CACHE_DIR"] or None
    folder = os.environ.get("BOTTLEFARM_JAX_CACHE", os.path.expanduser("~/.cache/bottlefarm/jax"))
    if folder.lower() in ("", "off", "0", "false"):
        return None
    os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
    return folder


def _command_name(argv: list[str]) -> str:
    """'train', 'bench farm', ...: the words `bottlefarm` prefixes its error messages with."""
    if argv[:1] == ["bench"] and argv[1:2] and not argv[1].startswith("-"):
        return " ".join(argv[:2])
    return argv[0] if argv and not argv[0].startswith("-") else ""


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; returns its exit status. A `UserError` (a bad input) prints
    `bottlefarm <command>: error: <message>` and returns 2, unless `--debug` (anywhere on the line) or
    `BOTTLEFARM_DEBUG=1` asks for its traceback; other exceptions propagate."""
    argv = sys.argv[1:] if argv is None else list(argv)
    debug = debug_enabled()
    if "--debug" in argv:  # before or after the subcommand
        argv, debug = [a for a in argv if a != "--debug"], True
    from bottlefarm.mjx_env.xla import prepare_jax

    prepare_jax()  # MUJOCO_GL=egl where libEGL is found; XLA flags only if JAX is not imported yet
    if "jax" not in sys.modules:  # in-process callers (tests) keep their own JAX config
        enable_compile_cache()
    try:
        if argv[:1] == ["gap"]:  # its own parsers (evaluation.gap / evaluation.robustness) take the rest
            return _gap(argparse.Namespace(rest=argv[1:]))
        args = build_parser().parse_args(argv)
        return args.func(args)
    except UserError as e:
        if debug:
            raise
        print(format_error(_command_name(argv), e), file=sys.stderr)
        return 2


def entry() -> None:
    """The `bottlefarm` program: `main()`, then exit with its status. Before the interpreter's
    exit the collector freezes what is alive, so the exit skips the final collection over
    torch's, JAX's and MuJoCo's objects (about 1.6 s of a 2-core CPU after a quickstart);
    atexit handlers, file closes and the planning server's shutdown still run."""
    rc = main()
    gc.freeze()
    sys.exit(rc)


if __name__ == "__main__":
    entry()
