"""Draw the farm benchmark table as a figure: `python3 scripts/plot_bench.py` (from the repo root)
reads the `results/bench/` JSONs named below and writes `docs/figures/bench_farm.png`.

Wall-clock of each 100-run x 100k-step study, log scale: the farm (its start-up, init and
compile, in the label) against SB3 on all 16 cores and in one process (extrapolated in the same
JSON), with the issue's targets dashed. The card and the JSON of every bar are in its label."""

from __future__ import annotations

import json
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

BENCH = pathlib.Path("results/bench")
PANELS = [  # title, target s, [(label, farm JSON)], JSON with the SB3 baseline
    ("DR study, unscrew_thread (configs/paper.yaml)", 90.0,
     [("farm, H100, session 8, cold", "farm.json"),
      ("farm, H100, session 8, cold, the call's 4th process", "farm_h100_s8_cold_2.json"),
      ("farm, H100, session-6 code in the same call, cold", "farm_h100_s8_cold_base.json"),
      ("farm, H100, session 6, cold", "farm_h100_s6_cold.json"),
      ("farm, H100, session 6, compile cache warm", "farm_h100_s6_warm.json")], "farm.json"),
    ("no-DR study, unscrew (paper_kinematic / paper_no_dr)", 30.0,
     [("farm, H100, session 8, kinematic, cold", "farm_h100_s8_kinematic_cold.json"),
      ("farm, H100, session-6 code on the same machine, kinematic, cold",
       "farm_h100_s8_kinematic_cold_base.json"),
      ("farm, H100, session 8, arm dynamics, cold", "farm_h100_s8_no_dr_cold.json")],
     "farm_h100_s8_kinematic_cold.json"),
]


def main() -> None:
    bars = [len(farms) + 2 for _, _, farms, _ in PANELS]  # + the two SB3 bars
    fig, axes = plt.subplots(len(PANELS), 1, figsize=(9, 0.2 + 0.55 * sum(bars) + 0.6 * len(PANELS)),
                             squeeze=False, gridspec_kw={"height_ratios": bars})
    for ax, (title, target, farms, sb3_json) in zip(axes[:, 0], PANELS):
        labels, total, notes, colors = [], [], [], []
        for label, name in farms:
            f = json.loads((BENCH / name).read_text())["farm"]
            labels.append(f"{label}\n({name})")
            total.append(f["wall_s"])
            notes.append(f"{f['wall_s']:,.0f} s (start-up {f['init_s'] + f['compile_s']:.0f} s)")
            colors.append("#3572a5")
        sb3 = json.loads((BENCH / sb3_json).read_text())["sb3"]
        for label, t in (("SB3, 16 processes", sb3["study_s_extrapolated"]),
                         ("SB3, 1 process (the paper's way)", sb3["one_process_ten_million_steps_s"])):
            labels.append(f"{label}\n(extrapolated, {sb3_json})")
            total.append(t)
            notes.append(f"{t:,.0f} s" if t < 3600 else f"{t / 3600:.1f} h")
            colors.append("#999999")
        y = list(range(len(labels)))[::-1]
        ax.barh(y, total, color=colors)
        for yi, t, note in zip(y, total, notes):
            ax.text(t * 1.1, yi, note, va="center", fontsize=8)
        ax.axvline(target, color="k", ls="--", lw=1)
        ax.text(target * 1.05, -0.45, f"target {target:.0f} s", va="bottom", fontsize=8)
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
