"""bench/tick_cost.py: a recorded lockstep flight replayed into the service answers as the live service did."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

from bridge_helpers import free_port

ROOT = Path(__file__).resolve().parents[1]


def _tick_cost():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("tick_cost", ROOT / "bench" / "tick_cost.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["tick_cost"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_the_replay_sends_the_live_services_setpoints_and_its_fingerprint_is_stable(tmp_path: Path) -> None:
    tc = _tick_cost()
    path = tmp_path / "flight.stream"
    ports = (free_port(), free_port(), free_port())
    n, heard = tc.record(path, "line-of-obstacles", "apf-cc", 6.0, ports)   # takeoff, engagement, 2 s of flight
    stream = tc.load(path)
    assert len(stream) == n and stream[-1][0] > 5.9
    runs = [tc.replay(stream, len(stream), "line-of-obstacles", "apf-cc") for _ in range(2)]
    live = tc.setpoints(heard)
    assert len(live) > 250 and tc.setpoints(runs[0]["sent"])[:len(live)] == live
    assert runs[0]["fingerprint"] == runs[1]["fingerprint"] and runs[0]["ticks"] == runs[1]["ticks"] >= len(live)
    # one datagram of the flight lost: the answers differ
    i = next(k for k, (t, _) in enumerate(stream) if t > 5.0)
    lost = tc.replay(stream[:i] + stream[i + 1:], len(stream) - 1, "line-of-obstacles", "apf-cc")
    assert lost["fingerprint"] != runs[0]["fingerprint"]
