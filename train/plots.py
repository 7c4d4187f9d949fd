"""Figures and tables from `results/<sweep>/metrics.csv`: the paper's Fig. 10 and a run comparison.

Fig. 10: (a) episode length and (b) episode reward (SB3's `rollout/ep_len_mean`,
`rollout/ep_rew_mean`: means over the run's last W = `ppo.stats_window` (100) finished episodes)
over env steps, mean +- std across the runs of a sweep; several sweeps overlaid. Early updates
average the few episodes that already ended (the short ones), so a sweep's curve starts at the
first update where every healthy run's window holds W episodes (`window_full`). Runs marked
failed (diverged) are left out of the curves and counted in the legend.

Compare: per run, the final ep_rew_mean, the env steps to converge, the final success rate
and the best checkpoint. "Converged" is the first update whose ep_rew_mean lies within
`tol` (5%) of |plateau| of the plateau, the mean over the last 10% of updates (at least one),
both over the updates whose window holds W episodes (those Fig. 10 draws).
Failed and unconverged runs are drawn with their own markers and counted in the legend.
"""

from __future__ import annotations

import csv
import json
import pathlib
import warnings
from collections.abc import Sequence

import numpy as np
import yaml

from bottlefarm.train.keyvalue import load_yaml
from bottlefarm.train.results import BRAX_STATUS, read_metrics

REWARD, LENGTH, SUCCESS = "rollout/ep_rew_mean", "rollout/ep_len_mean", "rollout/success_rate"
EPISODES = "time/episodes"
"""Column of the episodes a run has finished so far (SB3's key for that count), where logged."""
DEFAULT_WINDOW = 100
"""SB3's `stats_window_size`, for a results folder without config.yaml."""


def _matplotlib():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def load_sweep_metrics(folder: str | pathlib.Path) -> tuple[str, dict[str, np.ndarray]]:
    """(sweep name, metrics [n_runs, n_updates] per column) of one results folder."""
    folder = pathlib.Path(folder)
    path = folder / "metrics.csv"
    if not path.exists():
        if (folder / BRAX_STATUS).is_file():
            raise FileNotFoundError(f"{folder} holds a `--trainer brax` run, which keeps no metrics.csv "
                                    f"(its progress is in {BRAX_STATUS}); plot a farm sweep")
        raise FileNotFoundError(f"{path} not found: is {folder} a results/<sweep> folder of "
                                f"`bottlefarm train`?")
    name = folder.name
    status = folder / "status.json"
    if status.exists():
        try:
            saved = json.loads(status.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ValueError(f"{status} is damaged (not JSON: {e}); delete it to plot {folder} "
                             f"under its folder's name") from None
        name = saved.get("sweep", name) if isinstance(saved, dict) else name
    return name, read_metrics(path)


def stats_window(folder: str | pathlib.Path) -> int:
    """W, the finished episodes behind each ep_*_mean: config.yaml's `ppo.stats_window`."""
    path = pathlib.Path(folder) / "config.yaml"
    if not path.exists():
        return DEFAULT_WINDOW
    try:
        saved = load_yaml(path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{path} is damaged (not valid YAML: {str(e).splitlines()[0]}); put back the "
                         f"sweep's config or delete the file (the window is then SB3's {DEFAULT_WINDOW})") from None
    try:
        window = (saved.get("ppo") or {}).get("stats_window", DEFAULT_WINDOW)
    except AttributeError:  # the file or its ppo entry is not a mapping
        window = None
    if isinstance(window, bool) or not isinstance(window, int) or window < 1:
        raise ValueError(f"{path} is damaged: expected a sweep config mapping with ppo.stats_window a "
                         f"positive integer, got {saved!r:.80}; put back the sweep's config or delete the file")
    return window


def _load_all(folders) -> list[tuple[str, dict[str, np.ndarray]]]:
    """load_sweep_metrics of each folder; a sweep name seen twice is labelled by its folder."""
    loaded = [load_sweep_metrics(f) for f in folders]
    names = [n for n, _ in loaded]
    return [(n if names.count(n) == 1 else f"{n} [{f}]", m)
            for (n, m), f in zip(loaded, folders, strict=True)]


def _healthy(m: dict[str, np.ndarray]) -> np.ndarray:
    return ~(m["failed"] > 0).any(axis=1)


def window_full(m: dict[str, np.ndarray], window: int) -> tuple[np.ndarray, bool]:
    """([n_runs, n_updates] bool: the update's episode window holds `window` episodes, exact).

    Exact (True) where metrics.csv has the `time/episodes` column. A metrics.csv without it
    (written before the count was logged) gets the one bound its columns prove: `window`
    episodes of mean length ep_len_mean took `window * ep_len_mean` of the run's env steps, so
    an update with fewer env steps has a partial window; others count as full (exact: False).
    """
    if EPISODES in m:
        return np.nan_to_num(m[EPISODES], nan=-1.0) >= window, True
    with np.errstate(invalid="ignore"):
        return m["env_steps"] >= window * np.nan_to_num(m[LENGTH], nan=np.inf), False


def curves(m: dict[str, np.ndarray], window: int = DEFAULT_WINDOW) -> dict[str, np.ndarray]:
    """Per update: env_steps, `full` (every healthy run's window holds `window` episodes) and
    {len,rew}_{mean,std} across the healthy runs, NaN where not `full`."""
    ok = _healthy(m)
    full = window_full(m, window)[0][ok].all(axis=0) & ok.any()
    out = {"env_steps": np.nanmax(m["env_steps"], axis=0), "full": full}
    for key, short in ((LENGTH, "len"), (REWARD, "rew")):
        x = np.where(full, m[key][ok], np.nan)
        with warnings.catch_warnings():  # the updates before `full` are all-NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            out[f"{short}_mean"] = np.nanmean(x, axis=0)
            out[f"{short}_std"] = np.nanstd(x, axis=0)
    return out


class EmptyCurveWarning(UserWarning):
    """A sweep of `fig10` has no point to draw (`bottlefarm plot` prints it as a warning line)."""


def _png_path(out: str | pathlib.Path) -> pathlib.Path:
    """`out` as given, with `.png` added when it has no suffix (matplotlib would add it silently)."""
    out = pathlib.Path(out)
    return out if out.suffix else out.with_name(out.name + ".png")


def fig10(folders: Sequence[str | pathlib.Path], out: str | pathlib.Path = "fig10.png"):
    """Fig. 10 PNG at `out` and the curves as CSV beside it (one row per sweep and update,
    `window_full` 0 and NaN values before the curve starts); returns both paths."""
    plt = _matplotlib()
    out = _png_path(out)
    loaded = [(name, m, stats_window(folder)) for folder, (name, m) in
              zip(folders, _load_all(folders), strict=True)]  # every folder read before anything is written
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax_len, ax_rew) = plt.subplots(1, 2, figsize=(11, 4.6))
    rows, windows, bounded = [], set(), []
    for name, m, window in loaded:
        windows.add(window)
        if not window_full(m, window)[1]:
            bounded.append(name)
        c = curves(m, window)
        n_ok, n_all = int(_healthy(m).sum()), m["run"].shape[0]
        label = f"{name} ({n_ok} runs" + (f", {n_all - n_ok} failed" if n_ok < n_all else "")
        label += ")" if c["full"].any() else f"; no update with {window} episodes)"
        if not c["full"].any():
            warnings.warn(f"{name}: no update's window holds {window} finished episodes in every run, so its "
                          f"curves are empty; train longer, or set a smaller ppo.stats_window", EmptyCurveWarning,
                          stacklevel=2)
        for ax, short in ((ax_len, "len"), (ax_rew, "rew")):
            mean, std = c[f"{short}_mean"], c[f"{short}_std"]
            (line,) = ax.plot(c["env_steps"], mean, label=label)
            ax.fill_between(c["env_steps"], mean - std, mean + std, alpha=0.25, color=line.get_color())
        for j, steps in enumerate(c["env_steps"]):
            rows.append({"sweep": name, "env_steps": int(steps), "n_runs": n_ok,
                         "window_full": int(c["full"][j]),
                         **{k: float(c[k][j]) for k in ("len_mean", "len_std", "rew_mean",
                                                         "rew_std")}})
    w = "/".join(str(x) for x in sorted(windows))
    ax_len.set(title="(a) episode length", xlabel="env steps",
               ylabel=f"ep_len_mean (steps, last {w} episodes)")
    ax_rew.set(title="(b) episode reward", xlabel="env steps",
               ylabel=f"ep_rew_mean (last {w} episodes)")
    caption = (f"mean +- std over healthy runs; a curve starts where every run's window holds "
               f"{w} finished episodes")
    if bounded:
        caption += (f"\n{', '.join(bounded)}: no episode count in metrics.csv, so only updates "
                    f"provably short of it (env steps < {w} x ep_len_mean) are left out")
    fig.suptitle(caption, fontsize=9)
    for ax in (ax_len, ax_rew):
        ax.set_xlim(left=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    csv_path = out.with_suffix(".csv")
    _write_csv(csv_path, rows)
    return [out, csv_path]


def steps_to_converge(reward: np.ndarray, env_steps: np.ndarray, tol: float = 0.05) -> float:
    """Env steps at the first update within tol * |plateau| of the plateau (module docstring)."""
    valid = np.isfinite(reward)
    if not valid.any():
        return float("nan")
    r, s = reward[valid], env_steps[valid]
    plateau = float(np.mean(r[-max(1, len(r) // 10):]))
    hit = np.flatnonzero(np.abs(r - plateau) <= tol * abs(plateau))
    return float(s[hit[0]]) if hit.size else float("nan")


def run_table(folder: str | pathlib.Path, tol: float = 0.05, name: str | None = None,
              m: dict[str, np.ndarray] | None = None) -> tuple[str, list[dict]]:
    """(sweep name, one row per run: final reward, steps to converge, success, best ckpt).

    Steps to converge are judged on the updates with a full episode window (module docstring);
    `last_reward` is the run's last finite ep_rew_mean (for a failed run: before it failed) and
    `env_steps` the steps it trained; a failed run's final values are NaN."""
    folder = pathlib.Path(folder)
    if m is None:
        name, m = load_sweep_metrics(folder)
    judged = np.where(window_full(m, stats_window(folder))[0], m[REWARD], np.nan)
    rows = []
    for i, run in enumerate(m["run"][:, 0].astype(int)):
        failed = bool((m["failed"][i] > 0).any())
        finite = m[REWARD][i][np.isfinite(m[REWARD][i])]
        best_json = folder / "checkpoints" / f"run_{run:03d}" / "best.json"
        best = json.loads(best_json.read_text()) if best_json.exists() else None
        rows.append({
            "sweep": name, "run": int(run), "failed": failed,
            "final_reward": float("nan") if failed else float(m[REWARD][i, -1]),
            "steps_to_converge": float("nan") if failed else
            steps_to_converge(judged[i], m["env_steps"][i], tol),
            "success_rate": float("nan") if failed else float(m[SUCCESS][i, -1]),
            "last_reward": float(finite[-1]) if finite.size else float("nan"),
            "env_steps": int(np.nanmax(m["env_steps"][i])),
            "best_reward": best["ep_rew_mean"] if best else float("nan"),
            "best_checkpoint": str(best_json.with_suffix(".npz")) if best else "",
        })
    return name, rows


def _fmt(v) -> str:
    if isinstance(v, float):
        if not np.isfinite(v):
            return "-"
        # counts such as steps to converge print whole (19456, not 1.946e+04)
        return f"{v:.0f}" if abs(v) >= 1e4 else f"{v:.4g}"
    return str(v)


TEXT_COLUMNS = ("sweep", "best_checkpoint")
"""Left-aligned table columns; the others (numbers, flags) are right-aligned."""


def format_table(rows: Sequence[dict], cols: Sequence[str]) -> list[str]:
    """A header line and one line per row, each column as wide as its widest cell."""
    cells = [[_fmt(r[c]) for c in cols] for r in rows]
    widths = [max([len(c)] + [len(line[i]) for line in cells]) for i, c in enumerate(cols)]

    def line(values):
        return "  ".join(v.ljust(w) if c in TEXT_COLUMNS else v.rjust(w)
                         for c, v, w in zip(cols, values, widths, strict=True)).rstrip()

    return [line(list(cols))] + [line(values) for values in cells]


RUN_COLUMNS = ("sweep", "run", "failed", "final_reward", "steps_to_converge", "success_rate",
               "best_reward", "best_checkpoint")
"""Columns of compare's per-run table."""


def _summary(name: str, rows: list[dict]) -> dict:
    """One sweep's line of compare's "across sweeps" table (means over the runs with a final
    reward; `unconverged` counts the healthy runs without steps to converge)."""
    healthy = [r for r in rows if not r["failed"]]
    ok = [r for r in healthy if np.isfinite(r["final_reward"])]
    best = max(ok, key=lambda r: r["final_reward"]) if ok else None
    finals = np.array([r["final_reward"] for r in ok])
    conv = np.array([r["steps_to_converge"] for r in ok])
    succ = np.array([r["success_rate"] for r in ok])
    return {
        "sweep": name, "runs": len(rows), "failed": len(rows) - len(healthy),
        "unconverged": sum(not np.isfinite(r["steps_to_converge"]) for r in healthy),
        "final_reward_mean": float(finals.mean()) if ok else float("nan"),
        "final_reward_std": float(finals.std()) if ok else float("nan"),
        "steps_to_converge_mean": float(np.nanmean(conv)) if np.isfinite(conv).any()
        else float("nan"),
        "success_rate_mean": float(np.nanmean(succ)) if np.isfinite(succ).any()
        else float("nan"),
        "best_run": best["run"] if best else -1,
        "best_final_reward": best["final_reward"] if best else float("nan"),
    }


def compare(folders: Sequence[str | pathlib.Path], out: str | pathlib.Path = "compare.png",
            converge_tol: float = 0.05) -> tuple[str, list[pathlib.Path]]:
    """Text table (per run, best run, across sweeps), a PNG at `out` and a CSV beside it."""
    if not 0 < converge_tol < 1:  # `bottlefarm compare --converge-tol`
        raise ValueError(f"converge tolerance {converge_tol} (--converge-tol): need a fraction of the plateau "
                         f"in (0, 1), e.g. 0.05")
    plt = _matplotlib()
    out = _png_path(out)
    tables = [run_table(f, converge_tol, name, m) for f, (name, m) in zip(folders, _load_all(folders), strict=True)]
    out.parent.mkdir(parents=True, exist_ok=True)
    summary = [_summary(name, rows) for name, rows in tables]
    lines = format_table([r for _, rows in tables for r in rows], RUN_COLUMNS)
    lines += ["", "across sweeps:", *format_table(summary, list(summary[0]))]
    fig = compare_figure(tables, summary, converge_tol)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    csv_path = out.with_suffix(".csv")
    _write_csv(csv_path, [r for _, rows in tables for r in rows])
    summary_path = out.with_name(out.stem + "_summary.json")
    # Strict JSON: a mean over no run (NaN) is null.
    summary_path.write_text(json.dumps([{k: None if isinstance(v, float) and not np.isfinite(v) else v
                                         for k, v in row.items()} for row in summary], indent=2))
    return "\n".join(lines), [out, csv_path, summary_path]


def panel_points(tables: Sequence[tuple[str, list[dict]]]) -> dict[str, dict[str, list]]:
    """What compare's panels draw: panel -> kind -> [(x, y)], x = sweep index + jitter.

    reward: `ok` final ep_rew_mean of healthy runs; `failed` their last ep_rew_mean before
    failing. converge: `converged` env steps to converge; `unconverged` healthy runs at the env
    steps they trained (a lower bound); `failed` with y NaN. A NaN y (no value) is drawn on the
    panel's bottom edge."""
    points = {"reward": {"ok": [], "failed": []},
              "converge": {"converged": [], "unconverged": [], "failed": []}}
    for k, (_, rows) in enumerate(tables):
        xs = k + np.linspace(-0.15, 0.15, max(len(rows), 1))[: len(rows)]
        for x, r in zip(xs, rows, strict=True):
            x = float(x)
            if r["failed"]:
                points["reward"]["failed"].append((x, r["last_reward"]))
                points["converge"]["failed"].append((x, float("nan")))
                continue
            points["reward"]["ok"].append((x, r["final_reward"]))
            if np.isfinite(r["steps_to_converge"]):
                points["converge"]["converged"].append((x, r["steps_to_converge"]))
            else:
                points["converge"]["unconverged"].append((x, float(r["env_steps"])))
    return points


_FAILED = dict(s=30, marker="x", color="C3")
_STYLE = {  # (panel, kind) -> (scatter style, legend text)
    ("reward", "ok"): (dict(s=14, marker="o", color="C0"), "healthy runs"),
    ("reward", "failed"): (_FAILED, "failed: last ep_rew_mean before failing"),
    ("converge", "converged"): (dict(s=14, marker="o", color="C0"), "converged"),
    ("converge", "unconverged"): (dict(s=30, marker="^", facecolors="none", edgecolors="C1"),
                                  "not converged: at env steps trained"),
    ("converge", "failed"): (_FAILED, "failed (bottom edge)"),
}


def compare_figure(tables, summary, converge_tol: float):
    """The comparison figure (matplotlib Figure): final reward and steps to converge per run,
    every run drawn, the kinds of `panel_points` with their own markers and counts."""
    plt = _matplotlib()
    fig, (ax_r, ax_c) = plt.subplots(1, 2, figsize=(11, 4.4))
    points = panel_points(tables)
    for ax, panel in ((ax_r, "reward"), (ax_c, "converge")):
        for kind, pts in points[panel].items():
            style, text = _STYLE[panel, kind]
            xy = np.array(pts, float).reshape(-1, 2)
            edge = ~np.isfinite(xy[:, 1])
            ax.scatter(xy[~edge, 0], xy[~edge, 1], label=f"{text} ({len(pts)})", **style)
            if edge.any():  # no value: on the bottom edge, x in data units
                ax.scatter(xy[edge, 0], np.full(edge.sum(), 0.02), transform=ax.get_xaxis_transform(),
                           clip_on=False, **style)
    for k, s in enumerate(summary):
        ax_r.errorbar(k + 0.3, s["final_reward_mean"], s["final_reward_std"], fmt="o", color="k",
                      capsize=4)
    ticks = [f"{name}\n{s['runs'] - s['failed']}/{s['runs']} healthy"
             for (name, _), s in zip(tables, summary, strict=True)]
    for ax, title in ((ax_r, "final ep_rew_mean per run (black: mean +- std of healthy)"),
                      (ax_c, f"env steps to converge ({100 * converge_tol:g}% of plateau)")):
        ax.set_xticks(range(len(tables)), ticks)
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _write_csv(path: pathlib.Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        if rows:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
