"""Checks shared by the resume tests."""

from __future__ import annotations

import pathlib

import numpy as np


def assert_same_state(a: pathlib.Path, b: pathlib.Path) -> None:
    """`state.npz` of two sweep folders: the same arrays under the same names, bit for bit."""
    with np.load(a / "state.npz") as za, np.load(b / "state.npz") as zb:
        assert za.files == zb.files
        for k in za.files:
            np.testing.assert_array_equal(za[k], zb[k], err_msg=k)
