"""bench/benchmarks/why_slower.py: the harness's tick observer changes nothing, and its figures add up."""

from __future__ import annotations

import math
from typing import Any

import pytest
from bridge_helpers import bench_module

from companion.eval.evaluate import trajectory_digest
from companion.eval.harness import fly
from companion.planning import make_planner
from companion.world.scenario import load_scenario


@pytest.fixture(scope="module")
def why() -> Any:
    return bench_module("benchmarks/why_slower")


def test_a_tick_observer_leaves_the_flight_unchanged() -> None:
    sc = load_scenario("line-of-obstacles")
    seen: list[float] = []
    plain = fly(sc, make_planner("apf-cc"))
    observed = fly(sc, make_planner("apf-cc"), observe=lambda t, *_: seen.append(t))
    assert trajectory_digest(plain) == trajectory_digest(observed)
    assert len(seen) == len(plain.compute_us) > 0


def test_the_figures_are_finite_and_add_up(why: Any) -> None:
    data = why.run(["single-static"], seeds=1)
    rows = data["scenarios"]["single-static"]
    assert set(rows) == {"auto", "apf-cc-3d", why.PEER}
    flights = {f["asked"]: f for f in data["flights"]}
    for asked, r in rows.items():
        f = flights[asked]
        assert f["success"], f
        assert all(0.0 <= v <= 1.0 for v in f["share"].values()), f["share"]
        assert 0.0 <= f["escape_share"] <= 1.0
        # the lost time split tick by tick adds up to T - L / V
        assert sum(f["lost_by"].values()) == pytest.approx(f["lost_s"], abs=0.05 * f["time_s"])
        for key in ("time_s", "path_m", "lost_s", "deviation_deg", "turn_deg_per_m", "climb_per_m"):
            assert math.isfinite(f[key]), (key, f)
        theirs = rows[why.PEER]
        assert r["time_s_ratio"] == pytest.approx(r["time_s"] / theirs["time_s"])
        assert r["path_m_ratio"] == pytest.approx(r["path_m"] / theirs["path_m"])
        vs = r["vs_peer"]
        assert vs["time_s"] == pytest.approx(r["time_s"] - theirs["time_s"])
    # the cones' part is read from the APF scores only; the peer has none
    assert 0.0 <= rows["auto"]["cone_changed_share"] <= 1.0
    assert rows[why.PEER]["cone_changed_share"] is None
    assert "## single-static" in why.markdown(data, "why_slower.py")
