"""Checks shared by the resume and sharding tests."""

from __future__ import annotations

import pathlib

import numpy as np


def metric_atol(key: str) -> float:
    """Absolute tolerance for one metric of two farms that agree to float32 rounding only (other
    per-device batch sizes): 1e-5, but a clip fraction is a count over the update's samples, and
    one sample whose ratio lies within rounding of 1 +- clip_range moves it by 1/samples (1/2048
    in the tests' sweeps), so it gets 2e-3."""
    return 2e-3 if key.endswith("clip_fraction") else 1e-5


def assert_same_state(a: pathlib.Path, b: pathlib.Path) -> None:
    """`state.npz` of two sweep folders: the same arrays under the same names, bit for bit."""
    with np.load(a / "state.npz") as za, np.load(b / "state.npz") as zb:
        assert za.files == zb.files
        for k in za.files:
            np.testing.assert_array_equal(za[k], zb[k], err_msg=k)


def read_scalars(run_dir: pathlib.Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar of a TensorBoard run folder's event files: {tag: [(step, value), ...]} in file
    order, read as TensorBoard reads TFRecords (length, masked CRC-32C of it, Event proto, CRC)."""
    import struct

    from bottlefarm.train import tb_log

    tb_log.tensorboardx()  # tensorboardX's import, without torch
    from tensorboardX.proto.event_pb2 import Event
    from tensorboardX.record_writer import masked_crc32c

    scalars: dict[str, list[tuple[int, float]]] = {}
    for path in sorted(pathlib.Path(run_dir).glob("events.out.tfevents.*")):
        data, at = path.read_bytes(), 0
        while at < len(data):
            header = data[at:at + 8]
            (length,) = struct.unpack("<Q", header)
            assert struct.unpack("<I", data[at + 8:at + 12])[0] == masked_crc32c(header), path
            body = data[at + 12:at + 12 + length]
            assert struct.unpack("<I", data[at + 12 + length:at + 16 + length])[0] == masked_crc32c(body)
            at += 16 + length
            event = Event.FromString(body)
            for value in event.summary.value:
                scalars.setdefault(value.tag, []).append((int(event.step), float(value.simple_value)))
    return scalars
