"""SIGKILL `bottlefarm train` at a moment of each kind (random, after a metrics append, during
an atomic write), resume, and compare with an uninterrupted sweep (scripts/kill_resume.py)."""

from __future__ import annotations

import importlib.util
import json
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_killed_and_resumed_sweeps_equal_an_uninterrupted_one(tmp_path):
    spec = importlib.util.spec_from_file_location("kill_resume", ROOT / "scripts/kill_resume.py")
    kill_resume = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(kill_resume)
    cache = ROOT / ".cache" / "jax"  # the test session's compilation cache (tests/conftest.py)
    assert kill_resume.main(["--kills", "3", "--work", str(tmp_path), "--seed", "1", "--cache", str(cache)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["kills"] == 3 and all(n == 1 for n in summary["kills_by_mode"].values())
    assert summary["sweeps"] and all(s["identical"] for s in summary["sweeps"])
