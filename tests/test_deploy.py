"""Deployment: the systemd unit verifies, READY and WATCHDOG reach systemd's notify socket."""

from __future__ import annotations

import asyncio
import shutil
import socket
import subprocess
from pathlib import Path

import pytest

from companion.config import load_service_config
from companion.mavlink.link import FakeLink
from companion.sdnotify import Notifier
from companion.service import Service

ROOT = Path(__file__).resolve().parents[1]


def test_systemd_unit_verifies_and_is_sandboxed() -> None:
    unit = (ROOT / "deploy" / "companion.service").read_text()
    for line in ("Type=notify", "Restart=on-failure", "User=companion", "ProtectSystem=strict", "NoNewPrivileges=yes",
                 "WatchdogSec="):
        assert line in unit
    exe = shutil.which("systemd-analyze")
    assert exe, "systemd-analyze is needed to verify the unit (Debian package systemd)"
    r = subprocess.run([exe, "verify", str(ROOT / "deploy" / "companion.service")], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_example_config_loads() -> None:
    cfg = load_service_config(ROOT / "deploy" / "companion.toml")
    assert cfg.planner.preset == "sensed-apf-cc" and cfg.mavlink.url.startswith("udpin:127.0.0.1")


def test_ready_and_watchdog_reach_the_notify_socket(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(2)
    monkeypatch.setenv("NOTIFY_SOCKET", str(path))
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    cfg = load_service_config(None, lockstep=True, **{"log.path": str(tmp_path / "f.jsonl")})
    svc = asyncio.run(Service.create(cfg, FakeLink()))
    assert sock.recv(100) == b"READY=1"
    svc.tick()
    assert sock.recv(100) == b"WATCHDOG=1"
    svc.close()
    sock.close()
    assert Notifier().watchdog_s == 2.0
