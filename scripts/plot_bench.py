"""Draw the farm benchmark as a figure: `python3 scripts/plot_bench.py` (from the repo root) reads
the `results/bench/` JSONs named in PANELS and writes `docs/figures/bench_farm.png`.

Wall-clock of each 100-run x 100k-step study, log scale: the farm from a cold start (its
start-up, init and compile wait, in the label) against SB3 on all the machine's cores and in
one process, both extrapolated from the SB3 timings in the same JSON. Each bar's label names its
card and its JSON."""

from __future__ import annotations

import json
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

BENCH = pathlib.Path("results/bench")
PANELS = [  # title, [(label, farm JSON)], JSON with the SB3 baseline
    ("DR study, unscrew_thread (configs/paper.yaml)",
     [("farm, cold", "farm_paper_h100.json"),
      ("farm, cold, stepped servo targets at 12 x 1/120 s", "farm_paper_stepped_h100.json"),
      ("farm, warm (rerun on the filled caches)", "farm_paper_warm_h100.json")],
     "farm_paper_h100.json"),
    ("no-DR study, unscrew: kinematic, arm dynamics",
     [("farm, kinematic, cold", "farm_kinematic_h100.json"),
      ("farm, arm dynamics, cold", "farm_no_dr_h100.json"),
      ("farm, arm dynamics, cold, stepped targets at 25 x 4 ms", "farm_no_dr_stepped_h100.json")],
     "farm_kinematic_h100.json"),
]


def main() -> None:
    bars = [len(farms) + 2 for _, farms, _ in PANELS]  # + the two SB3 bars
    fig, axes = plt.subplots(len(PANELS), 1, figsize=(9, 0.2 + 0.55 * sum(bars) + 0.6 * len(PANELS)),
                             squeeze=False, gridspec_kw={"height_ratios": bars})
    for ax, (title, farms, sb3_json) in zip(axes[:, 0], PANELS, strict=True):
        labels, total, notes, colors = [], [], [], []
        for label, name in farms:
            f = json.loads((BENCH / name).read_text())["farm"]
            labels.append(f"{label}, {f['device']}\n({name})")
            total.append(f["wall_s"])
            notes.append(f"{f['wall_s']:,.0f} s (start-up {f['init_s'] + f['compile_s']:.0f} s)")
            colors.append("#3572a5")
        base = json.loads((BENCH / sb3_json).read_text())
        sb3, task = base["sb3"], pathlib.Path(base["config"]).name
        for label, t in ((f"SB3 on {task}, {sb3['procs']} processes", sb3["study_s_extrapolated"]),
                         (f"SB3 on {task}, 1 process (the paper's way)", sb3["one_process_ten_million_steps_s"])):
            labels.append(f"{label}\n(extrapolated, {sb3_json})")
            total.append(t)
            notes.append(f"{t:,.0f} s" if t < 3600 else f"{t / 3600:.1f} h")
            colors.append("#999999")
        y = list(range(len(labels)))[::-1]
        ax.barh(y, total, color=colors)
        for yi, t, note in zip(y, total, notes, strict=True):
            ax.text(t * 1.1, yi, note, va="center", fontsize=8)
        ax.set_yticks(y, labels, fontsize=8)
        ax.set_xscale("log")
        ax.set_xlim(10, max(total) * 8)
        ax.set_title(title, fontsize=10)
    axes[-1, 0].set_xlabel("wall-clock of the 100-run study (s, log scale)")
    fig.tight_layout()
    out = pathlib.Path("docs/figures/bench_farm.png")
    fig.savefig(out, dpi=120)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
