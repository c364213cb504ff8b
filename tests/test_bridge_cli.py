"""`hil-bridge` as a user runs it: help, clear errors, clean stop on SIGINT/SIGTERM, ground truth kept on SIGKILL."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil_bridge.groundtruth import read_ground_truth
from tests.bridge_helpers import free_port

pytestmark = pytest.mark.slow     # SITL and client tests: `pytest -m "not slow"` is the quick loop


def _bridge(tmp_path: Path, *extra: str) -> subprocess.Popen[str]:
    cfg = tmp_path / "bridge.toml"
    cfg.write_text(f'scenario = "single-static"\nground_truth = "{tmp_path}/gt.csv"\n'
                   f'[[link]]\nname = "offboard"\nlocal_port = {free_port()}\nremote_port = {free_port()}\n')
    return subprocess.Popen([sys.executable, "-m", "hil_bridge", "--config", str(cfg), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _rows_appear(path: Path, n: int, proc: subprocess.Popen[str], timeout_s: float = 60.0) -> int:
    """Wait (polling the file the bridge writes) until it holds n data rows; returns how many it has."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
        if path.exists():
            rows = path.read_text().count("\n") - 1
            if rows >= n:
                return rows
        time.sleep(0.05)              # the poll interval of a wait on the file's contents (another process)
    raise AssertionError(f"{path} did not reach {n} rows")


def test_help_and_clear_errors() -> None:
    r = subprocess.run([sys.executable, "-m", "hil_bridge", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "--lockstep" in r.stdout and "--scenario" in r.stdout
    r = subprocess.run([sys.executable, "-m", "hil_bridge", "--scenario", "no-such-place"], capture_output=True,
                       text=True)
    assert r.returncode == 2 and "no-such-place" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_stops_cleanly_on_a_signal(tmp_path: Path, sig: int) -> None:
    proc = _bridge(tmp_path)
    assert proc.stdout is not None
    for started in proc.stdout:                 # pybullet's banner first, then ours once the handlers are in place
        if started.startswith("hil-bridge: single-static"):
            break
    else:
        raise AssertionError("the bridge never said it had started")
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0 and "stopped at t=" in out and "Traceback" not in out


def test_a_killed_bridge_keeps_its_ground_truth(tmp_path: Path) -> None:
    proc = _bridge(tmp_path)
    seen = _rows_appear(tmp_path / "gt.csv", 100, proc)
    proc.kill()
    proc.communicate(timeout=20)
    gt = read_ground_truth(tmp_path / "gt.csv")
    assert len(gt["t_s"]) >= seen                      # every row it had written survived the kill
    assert gt["t_s"][1] - gt["t_s"][0] == pytest.approx(1 / 240, abs=1e-5)
