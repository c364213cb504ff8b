"""SITL's temporary folder: removed once a flight is measured, kept (and named) when a run fails."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest

from companion.eval.sitl import fly_sitl

pytestmark = pytest.mark.slow     # SITL and client tests: `pytest -m "not slow"` is the quick loop


def test_temporary_folder_is_removed_after_a_flight(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))       # mkdtemp's folders land here
    seen: list[float] = []
    r = fly_sitl("single-static", "apf-cc", max_time_s=1.0, progress=seen.append)
    assert r.engaged_at_s is not None and len(r.t_s) > 100
    assert seen and seen == sorted(seen) and 1.0 <= seen[-1] <= 1.0 + 1.5 / 240   # simulated s since OFFBOARD
    assert list(tmp_path.iterdir()) == []


def test_temporary_folder_is_kept_and_named_when_a_process_fails(tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    bad = tmp_path / "not-a-model.pt"                               # the service refuses it and exits with 2
    with pytest.raises(RuntimeError, match=r"the SITL service exited early \(status 2\): .*planner.model") as e:
        fly_sitl("single-static", "gnn", model=str(bad), max_time_s=1.0, wall_timeout_s=120)
    kept = [p for p in tmp_path.iterdir() if p.name.startswith("companion-sitl-")]
    assert len(kept) == 1 and str(kept[0]) in str(e.value)
    assert (kept[0] / "service.log").is_file() and (kept[0] / "bridge.toml").is_file()
