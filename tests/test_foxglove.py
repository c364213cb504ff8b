"""A flight as Foxglove sees it: a flight log's records become Foxglove's well-known messages in an MCAP file
(`companion replay LOG --mcap OUT`, or live with `[log] mcap = true`), read back here with the reference
MCAP reader."""

from __future__ import annotations

import itertools
import json
import math
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import example, given
from hypothesis import strategies as st
from mcap.reader import make_reader

from companion.cli import main
from companion.telemetry.foxglove_scene import export, turn_onto
from tests.autopilot_helpers import Autopilot, config, short_flight

TOPICS = {"/vehicle/pose": "foxglove.PoseInFrame", "/tf": "foxglove.FrameTransform",
          "/vehicle/path": "foxglove.SceneUpdate", "/obstacles": "foxglove.SceneUpdate",
          "/setpoint": "foxglove.SceneUpdate", "/planner/direction": "foxglove.SceneUpdate",
          "/goal": "foxglove.SceneUpdate", "/events": "foxglove.Log"}


def _flight(tmp_path: Path, **kw: object) -> tuple[Autopilot, Path]:
    return short_flight(tmp_path, **kw), tmp_path / "f.jsonl"


def _read(path: Path) -> tuple[dict[str, str], Counter[str], list[int]]:
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        counts: Counter[str] = Counter()
        times = []
        for _, channel, message in reader.iter_messages():
            counts[channel.topic] += 1
            times.append(message.log_time)
    return channels, counts, times


def test_a_flight_log_exports_every_channel_with_the_records_times(tmp_path: Path) -> None:
    ap, log = _flight(tmp_path)
    ap.svc.recorder.flightlog.close()
    records = [json.loads(ln) for ln in log.read_text().splitlines()]
    out = tmp_path / "flight.mcap"
    assert export(log, out) == len(records)
    channels, counts, times = _read(out)
    assert channels == TOPICS
    assert counts["/vehicle/pose"] == counts["/tf"] == len(records)
    planned = sum(1 for r in records if r.get("reason") == "ok")
    assert planned > 0 and counts["/planner/direction"] == planned
    reasons = [r["reason"] for r in records]
    changes = 1 + sum(a != b for a, b in itertools.pairwise(reasons))
    assert counts["/events"] == changes >= 2             # not engaged, then flying
    assert min(times) == round(records[0]["t_s"] * 1e9) and max(times) == round(records[-1]["t_s"] * 1e9)


def test_replay_writes_the_mcap_too(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ap, log = _flight(tmp_path)
    ap.svc.recorder.flightlog.close()
    out = tmp_path / "r.mcap"
    assert main(["replay", str(log), "--mcap", str(out)]) == 0
    said = capsys.readouterr().out
    assert f"wrote {out}" in said and "0 different" in said
    assert _read(out)[0] == TOPICS


def test_the_service_writes_it_live_beside_the_flight_log(tmp_path: Path) -> None:
    ap, log = _flight(tmp_path, **{"log.mcap": True})
    ap.svc.recorder.flightlog.close()
    live = log.with_suffix(".mcap")
    assert live.is_file() and ap.svc.recorder.flightlog.mcap_error is None
    channels, counts, _ = _read(live)
    assert channels == TOPICS
    assert counts["/vehicle/pose"] == len(log.read_text().splitlines())


def test_a_damaged_line_is_named_and_a_cut_last_line_skipped(tmp_path: Path) -> None:
    log = tmp_path / "f.jsonl"
    good = json.dumps({"t_s": 0.1, "reason": "ok", "state": {"pos_m": [0, 0, 1], "yaw_rad": 0.0}})
    log.write_text(f"{good}\n{good}\n{{\"t_s\": 0.")
    assert export(log, tmp_path / "a.mcap") == 2
    log.write_text(f"{good}\nnot json\n{good}\n")
    with pytest.raises(ValueError, match=r"f\.jsonl:2"):
        export(log, tmp_path / "b.mcap")


@given(st.lists(st.floats(-100, 100), min_size=3, max_size=3).filter(lambda v: math.hypot(*v) > 1e-3))
@example([-1.0, 0.0, 9.790940803206855e-157])       # nearly -x: the parts' squares are subnormal
@example([-1.0, 2.2250738585e-313, 2.2250738585e-313])   # ... and the parts themselves
def test_arrows_point_where_the_vectors_do(v: list[float]) -> None:
    for d in ([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 1e-5], [-1.0, 1e-9, 0.0], v):
        q = turn_onto(d)
        assert q is not None
        x, y, z, w = q
        assert abs(x * x + y * y + z * z + w * w - 1.0) < 1e-12
        ex = (1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))    # e_x rotated by q
        n = math.sqrt(sum(v * v for v in d))
        assert all(abs(a - b / n) < 1e-9 for a, b in zip(ex, d, strict=True)), d
    assert turn_onto([0.0, 0.0, 0.0]) is None and turn_onto([math.nan, 0.0, 0.0]) is None


def _tcp_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_service_serves_the_flight_live_on_loopback(tmp_path: Path) -> None:
    from bridge_helpers import bench_module

    port = _tcp_port()
    ap, _ = _flight(tmp_path, **{"log.foxglove_port": port})
    client = bench_module("benchmarks/ws_client").FoxgloveClient(port)
    try:
        assert ap.svc.recorder.flightlog.mcap is not None and ap.svc.recorder.flightlog.mcap.port == port
        assert set(client.channels.values()) == set(TOPICS)
        client.subscribe_all()
        client.count_messages(0.3)                             # the subscription is in before the ticks below
        for _ in range(50):
            ap.step()
        got = client.count_messages(1.0)                      # the writer draws within 0.05 s of a tick
        assert got >= 50 * 2                                  # at least pose and tf for each of the 50 ticks
        assert not (tmp_path / "f.mcap").exists()            # live only: no file unless log.mcap asks
    finally:
        client.close()
        ap.svc.recorder.flightlog.close()


def test_the_live_view_binds_where_configured_only(tmp_path: Path) -> None:
    from companion.config import ConfigError

    with pytest.raises(ConfigError, match=r"log\.foxglove_host"):
        config(tmp_path, **{"log.foxglove_port": 8765, "log.foxglove_host": "everywhere"}).validate()


@pytest.mark.slow
def test_an_mcap_of_a_sitl_flight_matches_its_flight_log(tmp_path: Path) -> None:
    from companion.eval.sitl import fly_sitl

    res = fly_sitl("single-static", "apf-cc", workdir=tmp_path)
    assert res.metrics.reached_goal
    log = tmp_path / "flight.jsonl"
    records = [json.loads(ln) for ln in log.read_text().splitlines()]
    drawn = [r for r in records if isinstance(r.get("state"), dict) and isinstance(r.get("t_s"), int | float)]
    out = tmp_path / "sitl.mcap"
    assert export(log, out) == len(drawn) > 100
    channels, counts, times = _read(out)
    assert channels == TOPICS
    assert counts["/vehicle/pose"] == counts["/tf"] == len(drawn)
    assert counts["/planner/direction"] == sum(1 for r in drawn if r.get("reason") == "ok" and r.get("setpoint"))
    assert counts["/obstacles"] == sum(1 for r in drawn if isinstance(r.get("obstacles"), dict))
    assert (min(times), max(times)) == (round(drawn[0]["t_s"] * 1e9), round(drawn[-1]["t_s"] * 1e9))
