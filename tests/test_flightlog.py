"""The flight log's writer thread: every record, in order, one JSON line each; rotated by size; drained on close."""

from __future__ import annotations

import json
import threading
from pathlib import Path

from companion.service.flightlog import BATCH_RECORDS, FlightLog


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_every_record_is_written_in_order_and_close_drains_the_queue(tmp_path: Path) -> None:
    log = FlightLog(tmp_path / "f.jsonl", 10**9, 1)
    n = 5 * BATCH_RECORDS + 7                       # more than a batch queues up before the thread gets to them
    for k in range(n):
        log.write({"k": k, "t_s": k * 0.02})
    log.close()
    assert [r["k"] for r in _lines(tmp_path / "f.jsonl")] == list(range(n))


def test_records_built_on_the_log_thread_come_out_in_order(tmp_path: Path) -> None:
    log = FlightLog(tmp_path / "f.jsonl", 10**9, 1)
    built_on: set[str] = set()

    def make(k: int):
        def build() -> dict:
            built_on.add(threading.current_thread().name)
            return {"k": k}
        return build

    for k in range(200):
        log.write(make(k))
    log.close()
    assert [r["k"] for r in _lines(tmp_path / "f.jsonl")] == list(range(200))
    assert built_on == {"flightlog"}


def test_a_flushed_record_is_on_disk_before_close(tmp_path: Path) -> None:
    """Nothing waits for a batch to fill: a lone record is written and flushed once the thread takes it."""
    log = FlightLog(tmp_path / "f.jsonl", 10**9, 1)
    seen = threading.Event()
    log.write({"k": 1})
    log.write(lambda: (seen.set(), {"k": 2})[1])
    assert seen.wait(5)
    log.write({"k": 3})
    log.close()
    assert [r["k"] for r in _lines(tmp_path / "f.jsonl")] == [1, 2, 3]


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
