"""The studies' table of docs/benchmarks.md, from the `bench farm` JSONs under results/bench/:

    python3 scripts/bench_table.py [results/bench]

One row per study and host (the cold row's JSON; the warm column from the `_warm` JSON of the
same study on the same card and host where there is one; `farm_paper_h100b.json` is a second H100
host's): physics steps, bare `mjx.step` rate at the study's width, the floor (physics steps /
bare rate), the measured cold and warm wall-clock, cold / floor, the card, the date and the
JSONs. A JSON from before the floor was measured shows '-' there; its
physics steps are its env steps times the config's physics steps per control step.
"""

from __future__ import annotations

import json
import pathlib
import sys

# (label, cold JSON stem, warm JSON stem or None): the stems without the card suffix.
STUDIES = [
    ("DR, `unscrew_thread` (`paper.yaml`)", "farm_paper", "farm_paper_warm"),
    ("DR, a second fresh process", "farm_paper_repeat", None),
    ("DR, stepped servo targets at 12 × 1/120 s, same call", "farm_paper_stepped", None),
    ("DR, trained with every result written", "study_paper", None),
    ("no DR, `unscrew_thread` (`paper_nominal.yaml`)", "study_nominal", None),
    ("full DR, `unscrew_thread` (`paper_full_dr.yaml`)", "study_full_dr", None),
    ("kinematic `unscrew` (`paper_kinematic.yaml`)", "farm_kinematic", None),
    ("`unscrew` with arm dynamics (`paper_no_dr.yaml`)", "farm_no_dr", None),
    ("`unscrew`, stepped targets at 25 × 4 ms under Euler, same call", "farm_no_dr_stepped", None),
]
HEADER = ("| study (config) | physics steps | bare `mjx.step` rate | floor | cold | warm | cold / floor "
          "| card | date | JSON |\n|---|---|---|---|---|---|---|---|---|---|")


def _card(device: str) -> str:
    """'NVIDIA H100 80GB HBM3' -> 'H100'."""
    words = [w for w in device.replace("NVIDIA", "").split() if any(c.isdigit() for c in w)]
    return words[0] if words else device


def _host(card_suffix: str) -> str:
    """'h100b' -> ', host b': a letter after the card's name marks a second host of that card
    (its host CPU compiles the programs, so cold compiles differ between hosts)."""
    marked = len(card_suffix) > 1 and card_suffix[-1].isalpha() and card_suffix[-2].isdigit()
    return f", host {card_suffix[-1]}" if marked else ""


def _num(v, fmt: str, unit: str = "") -> str:
    return "-" if v is None else format(v, fmt) + unit


def _physics_steps(doc: dict) -> int:
    """The study's physics steps: env steps x physics steps per control step (none when kinematic)."""
    f = doc["farm"]
    over = doc["sweep"].get("env_overrides") or {}
    if over.get("mode") == "kinematic":
        return 0
    if "physics_steps" in f:
        return f["physics_steps"]
    from bottlefarm.mjx_env.task import TaskConfig

    return f["env_steps"] * over.get("n_substeps", TaskConfig.n_substeps)


def rows(bench: pathlib.Path) -> list[str]:
    out = []
    for label, cold, warm in STUDIES:
        for path in sorted(bench.glob(f"{cold}_*.json")):
            card_suffix = path.stem[len(cold) + 1:]
            if not card_suffix.isalnum():  # e.g. farm_paper_repeat_h100 under farm_paper
                continue
            doc = json.loads(path.read_text())
            f = doc["farm"]
            warm_path = bench / f"{warm}_{card_suffix}.json" if warm else None
            warm_s = None
            if warm_path is not None and warm_path.is_file():
                warm_s = json.loads(warm_path.read_text())["farm"]["wall_s"]
            physics = _physics_steps(doc)
            # No physics, no floor: a kinematic study (a JSON that `bench farm` wrote before it
            # knew this holds a floor timed as if the study stepped the dynamic mode's physics).
            rate, floor_s, ratio = (f.get(k) if physics else None
                                    for k in ("bare_rate_steps_per_s", "floor_s", "ratio"))
            worlds = f" at {f['bare_worlds']:,} worlds" if physics and "bare_worlds" in f else ""
            jsons = f"`{path.name}`" + (f", `{warm_path.name}`" if warm_s is not None else "")
            out.append(
                f"| {label} | {physics / 1e6:.1f} M "
                f"| {_num(rate and rate / 1e6, '.2f', ' M/s')}{worlds} "
                f"| {_num(floor_s, '.1f', ' s')} | **{f['wall_s']:.1f} s** | {_num(warm_s, '.1f', ' s')} "
                f"| {_num(ratio, '.2f', 'x')} | {_card(f['device'])}{_host(card_suffix)} | {doc.get('date', '-')} "
                f"| {jsons} |")
    return out


def main(argv: list[str]) -> int:
    bench = pathlib.Path(argv[0] if argv else "results/bench")
    if not bench.is_dir():
        print(f"bench_table: no folder {bench}", file=sys.stderr)
        return 2
    print(HEADER)
    print("\n".join(rows(bench)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
