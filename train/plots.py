"""Figures and tables from `results/<sweep>/metrics.csv`: the paper's Fig. 10 and a run comparison.

Fig. 10: (a) episode length and (b) episode reward (SB3's `rollout/ep_len_mean`,
`rollout/ep_rew_mean`) over env steps, mean +- std across the runs of a sweep; several sweeps
overlaid. Runs marked failed (diverged) are left out of the curves and counted in the legend.

Compare: per run, the final ep_rew_mean, the env steps to converge, the final success rate
and the best checkpoint. "Converged" is the first update whose ep_rew_mean lies within
`tol` (5%) of |plateau| of the plateau, the mean over the last 10% of updates (at least one).
"""

from __future__ import annotations

import csv
import json
import pathlib
import warnings
from collections.abc import Sequence

import numpy as np

from bottlefarm.train.results import read_metrics

REWARD, LENGTH, SUCCESS = "rollout/ep_rew_mean", "rollout/ep_len_mean", "rollout/success_rate"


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
        raise FileNotFoundError(f"{path} not found: is {folder} a results/<sweep> folder of "
                                f"`bottlefarm train`?")
    name = folder.name
    status = folder / "status.json"
    if status.exists():
        name = json.loads(status.read_text()).get("sweep", name)
    return name, read_metrics(path)


def _load_all(folders) -> list[tuple[str, dict[str, np.ndarray]]]:
    """load_sweep_metrics of each folder; a sweep name seen twice is labelled by its folder."""
    loaded = [load_sweep_metrics(f) for f in folders]
    names = [n for n, _ in loaded]
    return [(n if names.count(n) == 1 else f"{n} [{f}]", m)
            for (n, m), f in zip(loaded, folders)]


def _healthy(m: dict[str, np.ndarray]) -> np.ndarray:
    return ~(m["failed"] > 0).any(axis=1)


def curves(m: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Mean and std across healthy runs, per update: env_steps, {len,rew}_{mean,std}."""
    ok = _healthy(m)
    out = {"env_steps": np.nanmax(m["env_steps"], axis=0)}
    for key, short in ((LENGTH, "len"), (REWARD, "rew")):
        x = m[key][ok]
        with warnings.catch_warnings():  # an update before any episode ended is all-NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            out[f"{short}_mean"] = np.nanmean(x, axis=0)
            out[f"{short}_std"] = np.nanstd(x, axis=0)
    return out


def fig10(folders: Sequence[str | pathlib.Path], out: str | pathlib.Path = "fig10.png"):
    """Fig. 10 PNG at `out` and the curves as CSV beside it; returns both paths."""
    plt = _matplotlib()
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax_len, ax_rew) = plt.subplots(1, 2, figsize=(11, 4))
    rows = []
    for name, m in _load_all(folders):
        c = curves(m)
        n_ok, n_all = int(_healthy(m).sum()), m["run"].shape[0]
        label = f"{name} ({n_ok} runs" + (f", {n_all - n_ok} failed)" if n_ok < n_all else ")")
        x = np.concatenate([[0], c["env_steps"]])
        for ax, short in ((ax_len, "len"), (ax_rew, "rew")):
            mean = np.concatenate([[np.nan], c[f"{short}_mean"]])
            std = np.concatenate([[np.nan], c[f"{short}_std"]])
            (line,) = ax.plot(x, mean, label=label)
            ax.fill_between(x, mean - std, mean + std, alpha=0.25, color=line.get_color())
        for j, steps in enumerate(c["env_steps"]):
            rows.append({"sweep": name, "env_steps": int(steps), "n_runs": n_ok,
                         **{k: float(c[k][j]) for k in ("len_mean", "len_std", "rew_mean",
                                                         "rew_std")}})
    ax_len.set(title="(a) episode length", xlabel="env steps", ylabel="ep_len_mean (steps)")
    ax_rew.set(title="(b) episode reward", xlabel="env steps", ylabel="ep_rew_mean")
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
    """(sweep name, one row per run: final reward, steps to converge, success, best ckpt)."""
    folder = pathlib.Path(folder)
    if m is None:
        name, m = load_sweep_metrics(folder)
    rows = []
    for i, run in enumerate(m["run"][:, 0].astype(int)):
        failed = bool((m["failed"][i] > 0).any())
        best_json = folder / "checkpoints" / f"run_{run:03d}" / "best.json"
        best = json.loads(best_json.read_text()) if best_json.exists() else None
        rows.append({
            "sweep": name, "run": int(run), "failed": failed,
            "final_reward": float("nan") if failed else float(m[REWARD][i, -1]),
            "steps_to_converge": float("nan") if failed else
            steps_to_converge(m[REWARD][i], m["env_steps"][i], tol),
            "success_rate": float("nan") if failed else float(m[SUCCESS][i, -1]),
            "best_reward": best["ep_rew_mean"] if best else float("nan"),
            "best_checkpoint": str(best_json.with_suffix(".npz")) if best else "",
        })
    return name, rows


def _fmt(v) -> str:
    if isinstance(v, float):
        return "-" if not np.isfinite(v) else f"{v:.4g}"
    return str(v)


def compare(folders: Sequence[str | pathlib.Path], out: str | pathlib.Path = "compare.png",
            converge_tol: float = 0.05) -> tuple[str, list[pathlib.Path]]:
    """Text table (per run, best run, across sweeps), a PNG at `out` and a CSV beside it."""
    plt = _matplotlib()
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tables = [run_table(f, converge_tol, name, m) for f, (name, m) in zip(folders, _load_all(folders))]
    cols = ["sweep", "run", "failed", "final_reward", "steps_to_converge", "success_rate",
            "best_reward", "best_checkpoint"]
    lines = ["  ".join(f"{c:>17}" if c != "best_checkpoint" else c for c in cols)]
    summary = []
    for name, rows in tables:
        for r in rows:
            lines.append("  ".join(f"{_fmt(r[c]):>17}" if c != "best_checkpoint" else r[c]
                                   for c in cols))
        ok = [r for r in rows if not r["failed"] and np.isfinite(r["final_reward"])]
        best = max(ok, key=lambda r: r["final_reward"]) if ok else None
        finals = np.array([r["final_reward"] for r in ok])
        conv = np.array([r["steps_to_converge"] for r in ok])
        succ = np.array([r["success_rate"] for r in ok])
        summary.append({
            "sweep": name, "runs": len(rows), "failed": len(rows) - len(ok),
            "final_reward_mean": float(finals.mean()) if ok else float("nan"),
            "final_reward_std": float(finals.std()) if ok else float("nan"),
            "steps_to_converge_mean": float(np.nanmean(conv)) if np.isfinite(conv).any()
            else float("nan"),
            "success_rate_mean": float(np.nanmean(succ)) if np.isfinite(succ).any()
            else float("nan"),
            "best_run": best["run"] if best else -1,
            "best_final_reward": best["final_reward"] if best else float("nan"),
        })
    lines.append("")
    lines.append("across sweeps:")
    keys = list(summary[0])
    lines.append("  ".join(f"{k:>22}" for k in keys))
    for s in summary:
        lines.append("  ".join(f"{_fmt(s[k]):>22}" for k in keys))
    text = "\n".join(lines)

    fig, (ax_r, ax_c) = plt.subplots(1, 2, figsize=(11, 4))
    for k, (name, rows) in enumerate(tables):
        ok = [r for r in rows if not r["failed"]]
        jitter = np.linspace(-0.15, 0.15, max(len(ok), 1))[: len(ok)]
        ax_r.scatter(k + jitter, [r["final_reward"] for r in ok], s=12)
        ax_c.scatter(k + jitter, [r["steps_to_converge"] for r in ok], s=12)
        ax_r.errorbar(k + 0.3, summary[k]["final_reward_mean"], summary[k]["final_reward_std"],
                      fmt="o", color="k", capsize=4)
    for ax, title in ((ax_r, "final ep_rew_mean per run"),
                      (ax_c, f"env steps to converge ({100 * converge_tol:g}% of plateau)")):
        ax.set_xticks(range(len(tables)), [n for n, _ in tables])
        ax.set_title(title)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    csv_path = out.with_suffix(".csv")
    _write_csv(csv_path, [r for _, rows in tables for r in rows])
    summary_path = out.with_name(out.stem + "_summary.json")
    summary_path.write_text(json.dumps(summary, indent=2))
    return text, [out, csv_path, summary_path]


def _write_csv(path: pathlib.Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        if rows:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
