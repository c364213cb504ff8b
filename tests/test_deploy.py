"""Deployment: the unit verifies and admits the serial ports, the example config lists every field, the
board install guide's commands work (in a temporary root), READY and WATCHDOG reach systemd."""

from __future__ import annotations

import asyncio
import os
import re
import shutil
import socket
import subprocess
import sys
from dataclasses import fields, is_dataclass
from pathlib import Path

import pytest
from pkg_helpers import build_wheel

from companion import __version__
from companion.config import ServiceConfig, load_service_config
from companion.core.compat import tomllib
from companion.mavlink.fake import FakeLink
from companion.service import Service
from companion.service.sdnotify import Notifier

ROOT = Path(__file__).resolve().parents[1]
DOC = "/usr/share/doc/companion-avoid/README.md"


def test_systemd_unit_verifies_and_is_sandboxed() -> None:
    unit = (ROOT / "deploy" / "companion.service").read_text()
    for line in ("Type=notify", "Restart=on-failure", "User=companion", "ProtectSystem=strict", "NoNewPrivileges=yes",
                 "WatchdogSec="):
        assert line in unit
    exe = shutil.which("systemd-analyze")
    assert exe, "systemd-analyze is needed to verify the unit (Debian package systemd)"
    r = subprocess.run([exe, "verify", str(ROOT / "deploy" / "companion.service")], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_unit_admits_the_serial_ports_and_documents_an_installed_file() -> None:
    unit = (ROOT / "deploy" / "companion.service").read_text()
    allow = {ln.split("=", 1)[1] for ln in unit.splitlines() if ln.startswith("DeviceAllow=")}
    assert {"char-ttyUSB rw", "char-ttyACM rw", "/dev/ttyS0 rw", "/dev/ttyAMA0 rw"} <= allow
    assert "DevicePolicy=closed" in unit
    doc = next(ln.split("=", 1)[1] for ln in unit.splitlines() if ln.startswith("Documentation="))
    assert doc == "file://" + DOC           # the guide installs it there (checked in the walkthrough below)
    assert "pip install dist/companion_avoid-*.whl" in unit


def test_example_config_lists_every_field_with_its_default() -> None:
    data = tomllib.loads((ROOT / "deploy" / "companion.toml").read_text())
    text = (ROOT / "deploy" / "companion.toml").read_text()
    base = ServiceConfig()
    board = {"vehicle": "quad1", "log.path": "/var/log/companion/flight.jsonl"}    # set for a board on purpose
    for f in fields(ServiceConfig):
        value = getattr(base, f.name)
        if is_dataclass(value):
            for g in fields(value):
                key = f"{f.name}.{g.name}"
                if key == "planner.preset":       # no preset: the default parameters are the best setting
                    assert g.name not in data[f.name]
                    continue
                assert g.name in data[f.name], f"deploy/companion.toml lacks {key}"
                got, want = data[f.name][g.name], getattr(value, g.name)
                if key == "mavlink.sensor_sources":   # None in code: the companion's system with 158 and 196
                    assert {tuple(p) for p in got} == set(base.mavlink.range_sources())
                    continue
                if is_dataclass(want):                # a table within the table: [perception.depth]
                    for h in fields(want):
                        w = getattr(want, h.name)
                        assert h.name in got, f"deploy/companion.toml lacks {key}.{h.name}"
                        assert (tuple(got[h.name]) if isinstance(w, tuple) else got[h.name]) == w, f"{key}.{h.name}"
                    continue
                if isinstance(want, tuple):
                    got = tuple(tuple(x) if isinstance(x, list) else x for x in got) if isinstance(got, list) \
                        else tuple(got.items())
                assert got == board.get(key, want), key
        elif f.name == "goal_m":                  # no goal by default: shown commented out
            assert "goal_m" not in data and "# goal_m = [" in text
        else:
            assert data[f.name] == board.get(f.name, value), f.name
    cfg = load_service_config(ROOT / "deploy" / "companion.toml")
    assert cfg.planner.name == "auto" and cfg.planner.preset == "" and cfg.mavlink.url.startswith("udpin:127.0.0.1")


# the guide's commands that need a real system; the walkthrough checks they are there but does not run them
SYSTEM_ONLY = ("apt-get", "useradd", "systemctl", "journalctl")
# where the guide installs things -> the same paths under a temporary root
PLACES = ("/opt/companion", "/etc/", "/usr/share/doc/", "/var/log/companion")


def _guide_commands() -> list[str]:
    text = (ROOT / "deploy" / "README.md").read_text()
    section = text.split("## Install on the board", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)```", section, re.S)
    return [ln.strip() for b in blocks for ln in b.splitlines() if ln.strip() and not ln.strip().startswith("#")]


@pytest.mark.slow
def test_board_install_guide_works_in_a_temporary_root(tmp_path: Path) -> None:
    """deploy/README.md's install steps, run with their paths under a temporary root: the venv, a
    non-editable install of this checkout's wheel, the files from the installed package, the config check,
    the unit (verified), the Documentation= file."""
    root = tmp_path / "root"
    wheel = build_wheel(tmp_path / "build")
    # the venv's dependencies come from this interpreter's environment (no index here); the package itself
    # is installed into the venv, not found in the checkout
    deps = next(p for p in sys.path if p.endswith("site-packages"))
    script, skipped = ["set -euo pipefail"], []
    for cmd in _guide_commands():
        cmd = cmd.removeprefix("sudo ")
        if cmd.split()[0] in SYSTEM_ONLY:
            skipped.append(cmd.split()[0])
            continue
        for place in PLACES:
            cmd = cmd.replace(place, f"{root}{place}")
        if cmd.startswith("python3 -m venv "):
            venv = cmd.split()[-1]
            pth = f"{venv}/lib/python3.{sys.version_info[1]}/site-packages/_deps.pth"
            cmd = f"{sys.executable} -m venv {venv} && echo {deps} > {pth}"
        elif " install dist/companion_avoid-" in cmd:      # the wheel the guide builds: this checkout's
            assert cmd.endswith("/bin/pip install dist/companion_avoid-*.whl"), cmd
            cmd = cmd.replace(" install dist/companion_avoid-*.whl", f" install --no-deps --no-index -q {wheel}")
        script.append(cmd)
    assert sorted(set(skipped)) == sorted(SYSTEM_ONLY)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    r = subprocess.run(["bash", "-c", "\n".join(script)], capture_output=True, text=True, env=env, cwd=tmp_path,
                       timeout=300)
    assert r.returncode == 0, "\n".join(script) + "\n" + r.stdout + r.stderr
    assert f"companion {__version__} (companion-avoid)" in r.stdout
    assert "config OK: quad1 on udpin:127.0.0.1:14540, planner apf-cc" in r.stdout
    site = root / "opt" / "companion" / "lib" / f"python3.{sys.version_info[1]}" / "site-packages"
    assert (site / "companion" / "data" / "models" / "gnn-72x36.pt").is_file()     # a real install, not a link
    assert not (site / "companion" / "data" / "models" / "gnn-72x36.pt").is_symlink()
    for installed, shipped in (("etc/companion/companion.toml", "companion.toml"),
                               ("etc/systemd/system/companion.service", "companion.service"),
                               ("etc/mavlink-router/main.conf", "mavlink-router.conf"),
                               (DOC.lstrip("/"), "README.md")):
        assert (root / installed).read_bytes() == (ROOT / "deploy" / shipped).read_bytes(), installed
    exe = shutil.which("systemd-analyze")
    assert exe
    v = subprocess.run([exe, "verify", str(root / "etc/systemd/system/companion.service")], capture_output=True,
                       text=True)
    assert v.returncode == 0, v.stdout + v.stderr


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
