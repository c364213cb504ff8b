"""The flight log: every record, in order, one JSON line each, formatted as written and written on its own thread;
rotated by size; drained on close."""

from __future__ import annotations

import json
import math
import struct
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.service.flightlog import BATCH_RECORDS, WRITE_EVERY_S, FlightLog, _floats, encode


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_every_record_is_written_in_order_and_close_drains_the_queue(tmp_path: Path) -> None:
    log = FlightLog(tmp_path / "f.jsonl", 10**9, 1)
    n = 5 * BATCH_RECORDS + 7                       # more than a batch queues up before the thread gets to them
    for k in range(n):
        log.write({"k": k, "t_s": k * 0.02})
    log.close()
    assert [r["k"] for r in _lines(tmp_path / "f.jsonl")] == list(range(n))


def test_a_record_is_formatted_when_written(tmp_path: Path) -> None:
    """The line is the record as it was at write(): a record the tick changes afterwards is not what is logged."""
    log = FlightLog(tmp_path / "f.jsonl", 10**9, 1)
    rec = {"k": 0, "pos_m": [1.0, 2.0]}
    for k in range(200):
        rec["k"] = k
        log.write(rec)
    rec["pos_m"].append(3.0)
    log.close()
    out = _lines(tmp_path / "f.jsonl")
    assert [r["k"] for r in out] == list(range(200)) and all(r["pos_m"] == [1.0, 2.0] for r in out)


def test_a_lone_record_reaches_the_disk_before_close(tmp_path: Path) -> None:
    """Nothing waits for a batch to fill: a single record is written and flushed within about WRITE_EVERY_S."""
    path = tmp_path / "f.jsonl"
    log = FlightLog(path, 10**9, 1)
    log.write({"k": 1})
    deadline = time.monotonic() + 5.0
    while not path.read_text() and time.monotonic() < deadline:
        time.sleep(WRITE_EVERY_S / 10)          # poll the file: the condition, not the sleep, ends the wait
    assert [r["k"] for r in _lines(path)] == [1]
    log.write({"k": 2})
    log.close()
    assert [r["k"] for r in _lines(path)] == [1, 2]


def test_the_log_rotates_by_size_between_batches_and_loses_nothing_it_keeps(tmp_path: Path) -> None:
    path = tmp_path / "f.jsonl"
    log = FlightLog(path, 4000, 50)
    for k in range(2000):
        log.write({"k": k, "pad": "x" * 20})
    log.close()
    files = sorted(tmp_path.glob("f.jsonl*"), key=lambda p: -int(p.suffix[1:]) if p.suffix[1:].isdigit() else 0)
    assert len(files) > 5
    ks = [r["k"] for f in files for r in _lines(f)]
    assert ks == list(range(2000))                  # every record once, in order across the rotated files
    # a file can overshoot the cap by at most one batch of records
    assert max(f.stat().st_size for f in files) <= 4000 + BATCH_RECORDS * 40


@settings(max_examples=300, deadline=None)
@given(xs=st.lists(st.floats(allow_nan=False, allow_infinity=False), max_size=20),
       x32=st.floats(width=32, allow_nan=False, allow_infinity=False))
def test_every_finite_float_reads_back_to_the_bit(xs: list[float], x32: float) -> None:
    """The log's encoder writes each float's shortest round-trip decimal: the standard parser gets the same double
    back, a float32 reading widened to a double included (what the replay's bit-exact check relies on)."""
    rec = {"xs": xs, "nested": [xs[:3], [float(np.float32(x32))]], "scalar": np.float64(x32)}
    back = json.loads(encode(rec))
    assert [struct.pack("<d", x) for x in back["xs"]] == [struct.pack("<d", x) for x in xs]
    assert struct.pack("<d", back["nested"][1][0]) == struct.pack("<d", float(np.float32(x32)))
    assert struct.pack("<d", back["scalar"]) == struct.pack("<d", x32)


def test_non_finite_numbers_are_null_and_replay_reads_them_as_nan() -> None:
    """Standard JSON has no NaN: such a number is written as null, and the replay's reader takes it as NaN."""
    line = encode({"a": [1.5, math.nan, math.inf], "b": -math.inf})
    assert json.loads(line) == {"a": [1.5, None, None], "b": None}
    assert np.isnan(_floats(json.loads(line)["a"])[1:]).all()


def test_the_encoder_refuses_what_is_not_plain_data() -> None:
    with pytest.raises(TypeError):
        encode({"x": object()})
