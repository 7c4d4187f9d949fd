"""scripts/bench_table.py, the studies' table of docs/benchmarks.md: one row per study and host,
the warm column from the same host's `_warm` JSON, no floor for a kinematic study."""

import importlib.util
import json
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("bench_table", ROOT / "scripts" / "bench_table.py")
bench_table = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench_table)


def _farm(path, wall_s, overrides, **farm):
    doc = {"date": "2026-12-25", "sweep": {"env_overrides": overrides},
           "farm": {"device": "NVIDIA H100 80GB HBM3", "wall_s": wall_s, "env_steps": 1000, **farm}}
    path.write_text(json.dumps(doc))


def test_rows_per_host_with_their_own_warm_rerun(tmp_path):
    physics = {"physics_steps": 8000, "bare_rate_steps_per_s": 4000.0, "floor_s": 2.0, "ratio": 3.0,
               "bare_worlds": 12800}
    _farm(tmp_path / "farm_paper_h100.json", 6.0, {"n_substeps": 8}, **physics)
    _farm(tmp_path / "farm_paper_h100b.json", 4.0, {"n_substeps": 8}, **{**physics, "ratio": 2.0})
    _farm(tmp_path / "farm_paper_warm_h100b.json", 3.0, {"n_substeps": 8}, **physics)
    _farm(tmp_path / "farm_kinematic_h100.json", 1.5, {"mode": "kinematic"}, floor_s=9.9, ratio=9.9)
    rows = bench_table.rows(tmp_path)
    paper = [r for r in rows if "(`paper.yaml`)" in r]
    assert len(paper) == 2
    first, host_b = paper  # sorted by file name: h100, then h100b
    assert "| **6.0 s** | - | 3.00x | H100 |" in first
    assert "| **4.0 s** | 3.0 s | 2.00x | H100, host b |" in host_b and "`farm_paper_warm_h100b.json`" in host_b
    assert not any("farm_paper_warm" in r.split("|")[1] for r in rows)  # the warm JSON is no study row
    kinematic = next(r for r in rows if "kinematic" in r)
    assert "| 0.0 M | - | - | **1.5 s** | - | - |" in kinematic  # no physics, no floor
