"""Installs and operates like a package: its name, the wheel's contents, a slim base, missing extras,
--version, progress only on a terminal, Ctrl-C."""

from __future__ import annotations

import fcntl
import io
import os
import pty
import re
import select
import signal
import struct
import subprocess
import sys
import termios
import time
import zipfile
from pathlib import Path

import pytest
from bridge_helpers import free_port
from pkg_helpers import build_wheel

from companion.cli import main
from companion.core.compat import tomllib
from companion.core.extras import DIST, EXTRA_MODULES, MissingExtra, install_hint, require
from companion.core.progress import flight_bar
from companion.planning.gnn_planner import DEFAULT_MODEL

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
HEAVY = ("torch", "pybullet", "matplotlib", "ray")


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def test_version_on_both_commands(capsys: pytest.CaptureFixture[str]) -> None:
    from companion import __version__
    from hil_bridge.cli import main as bridge_main

    for entry, name in ((main, "companion"), (bridge_main, "hil-bridge")):
        with pytest.raises(SystemExit) as e:
            entry(["--version"])
        assert e.value.code == 0
        assert capsys.readouterr().out == f"{name} {__version__} ({DIST})\n"
    assert PYPROJECT["project"]["name"] == DIST and "version" in PYPROJECT["project"]["dynamic"]


def test_base_dependencies_are_what_run_needs_and_extras_bring_the_rest() -> None:
    deps = {re.split(r"[<>=\[ ]", d)[0] for d in PYPROJECT["project"]["dependencies"] if ";" not in d}
    assert deps == {"numpy", "pymavlink", "pyserial", "eclipse-zenoh", "tqdm", "orjson", "tomli-w"}
    backports = {re.split(r"[<>=\[ ]", d)[0] for d in PYPROJECT["project"]["dependencies"] if ";" in d}
    assert backports == {"tomli", "taskgroup"}             # on Python 3.10 only
    extras = PYPROJECT["project"]["optional-dependencies"]
    for extra, module in EXTRA_MODULES.items():
        assert any(d.startswith(module) for d in extras[extra]), extra
        assert any(d.startswith(module) for d in extras["dev"]), f"dev lacks {module}"


def test_run_imports_nothing_heavy() -> None:
    code = ("import sys, companion.cli, companion.service, companion.config, companion.service.journal; "
            "companion.cli.build_parser(); "
            f"print([m for m in {HEAVY!r} if m in sys.modules])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=_env(), timeout=120,
                       check=True)
    assert r.stdout.strip() == "[]"


BLOCK = """
import importlib.abc, sys
class _Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {heavy!r}:
            raise ImportError(f"{{name}} is blocked: a slim install")
sys.meta_path.insert(0, _Block())
from companion.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_service_starts_without_torch_pybullet_matplotlib_or_ray(tmp_path: Path) -> None:
    """`companion run` with those modules unimportable starts, logs its start line, stops on SIGTERM."""
    port = free_port()
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[mavlink]\nurl = "udpin:127.0.0.1:{port}"\n[log]\npath = "{tmp_path / "f.jsonl"}"\n')
    p = subprocess.Popen([sys.executable, "-c", BLOCK.format(heavy=HEAVY), "run", "--config", str(cfg)],
                         stderr=subprocess.PIPE, text=True, env=_env())
    try:
        assert p.stderr is not None
        line = p.stderr.readline()                   # blocks until the service says it runs (or dies)
        assert f"on udpin:127.0.0.1:{port}, planner apf-cc" in line, line + p.stderr.read()
        p.send_signal(signal.SIGTERM)
        assert p.wait(30) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


@pytest.mark.parametrize("argv,hidden,extra", [
    (["train", "--generations", "1"], "torch", "gnn"),
    (["train", "--generations", "1"], "matplotlib", "plot"),
    (["train", "--ray-address", "127.0.0.1:1"], "ray", "ray"),
    (["bench", "gnn"], "pybullet", "sim"),
    (["evaluate", "--scenario", "single-static", "--plot", "x.png"], "matplotlib", "plot"),
    (["evaluate", "--scenario", "single-static", "--planner", "gnn"], "torch", "gnn"),
    (["evaluate", "--scenario", "single-static", "--sim", "sitl"], "pybullet", "sim"),
])
def test_a_missing_extra_is_one_line_naming_it(argv: list[str], hidden: str, extra: str,
                                               monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, hidden, None)           # as if not installed
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("companion: error: ")
    assert f"pip install '{DIST}[{extra}]'" in err and hidden in err
    assert not list(tmp_path.iterdir())                      # refused before doing anything


def test_hil_bridge_without_pybullet(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from hil_bridge.cli import main as bridge_main

    monkeypatch.setitem(sys.modules, "pybullet", None)
    assert bridge_main(["--scenario", "single-static"]) == 2
    err = capsys.readouterr().err
    assert err == f"hil-bridge: error: hil-bridge needs pybullet, not installed here: pip install '{DIST}[sim]'\n"


def test_require_names_every_missing_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    require("x", "plot", "gnn")                               # all present here: no error
    monkeypatch.setitem(sys.modules, "torch", None)
    with pytest.raises(MissingExtra, match=re.escape(f"'{DIST}[gnn]'")):
        require("x", "plot", "gnn")
    with pytest.raises(ValueError, match="unknown extra"):
        require("x", "gpu")
    assert install_hint("gnn", "plot") == f"pip install '{DIST}[gnn,plot]'"


def test_install_hints_name_the_distribution() -> None:
    """`pip install companion` fetches an unrelated project: no hint, doc or unit may say it."""
    stale = re.compile(r"(?<![-\w/.])companion\[|pip install (?:-\S+ )*'?companion(?![-\w])")
    files = [ROOT / "README.md", *(ROOT / "deploy").iterdir(), *ROOT.glob("companion/**/*.py"),
             *ROOT.glob("hil_bridge/**/*.py"), *ROOT.glob("docs/*.md")]
    bad = [f"{f.relative_to(ROOT)}: {m.group(0)}" for f in files if f.is_file()
           for m in stale.finditer(f.read_text(errors="replace"))]
    assert not bad


def test_progress_only_on_a_terminal_and_never_quiet() -> None:
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    piped, tty, quiet = io.StringIO(), Tty(), Tty()
    with flight_bar(10.0, "piped", stream=piped) as a, flight_bar(10.0, "q", True, stream=quiet) as b:
        assert a is None and b is None
    with flight_bar(10.0, "apf on head-on", stream=tty) as seen:
        assert seen is not None
        for t in (0.5, 3.0, 2.0, 50.0):                       # out of order and past the limit: no error
            seen(t)
    assert piped.getvalue() == quiet.getvalue() == ""
    assert "apf on head-on:" in tty.getvalue() and "/10.0 sim s" in tty.getvalue()


def _interrupt_reproduce() -> tuple[int, str]:
    """`companion reproduce` on a (pseudo) terminal, SIGINT once its progress bar is drawn: its exit status and
    what it wrote."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    # SIGINT at its default: a disposition of "ignore" left in this process by anything before (a library, a test)
    # would be inherited across exec, and the child would never see the signal
    p = subprocess.Popen([sys.executable, "-m", "companion", "reproduce"], stdout=subprocess.DEVNULL,
                         stderr=slave, env=_env(), preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    os.close(slave)
    seen = b""
    deadline = time.monotonic() + 120
    try:
        while b"reproduce:" not in seen and time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 1.0)
            if ready:
                seen += os.read(master, 4096)
        assert b"reproduce:" in seen, seen
        p.send_signal(signal.SIGINT)
        code = p.wait(60)
        while select.select([master], [], [], 0.5)[0]:
            try:
                chunk = os.read(master, 4096)
            except OSError:                                  # the child closed its end
                break
            if not chunk:
                break
            seen += chunk
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        os.close(master)
    return code, seen.decode(errors="replace")


def test_ctrl_c_is_one_line_and_status_130() -> None:
    """SIGINT once the progress bar is drawn: no traceback, exit status 130. reproduce takes 3 s in all, so on a
    busy machine it could finish (status 0) before the signal lands: such a run is flown again, up to 3 times."""
    for _ in range(3):
        code, text = _interrupt_reproduce()
        if code != 0:
            break
    assert code == 130, text
    assert "Traceback" not in text and "KeyboardInterrupt" not in text
    assert text.rstrip().endswith("companion: interrupted")


def test_wheel_ships_the_model_data_and_a_slim_base(tmp_path: Path) -> None:
    wheel = build_wheel(tmp_path)
    assert wheel.name.startswith("companion_avoid-")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        assert z.read("companion/data/models/gnn-72x36.pt") == DEFAULT_MODEL.read_bytes()
        assert z.read("companion/data/models/gnn-72x36.md") == (ROOT / "models" / "gnn-72x36.md").read_bytes()
        for need in ("companion/eval/thesis_cases.toml", "companion/planning/presets.toml",
                     "companion/data/deploy/companion.service", "companion/data/deploy/README.md",
                     "companion/data/deploy/zenoh-acl.json5", "companion/data/models/train-72x36.toml",
                     "companion/data/deploy/mavlink-router-wifi.conf",
                     "companion/vehicle/airframes/ardrone2-indoor.toml",
                     "companion/world/scenarios/single-static.toml",
                     "companion/world/scenarios/fleet/circle-swap-4.toml"):
            assert need in names, need
        meta = next(z.read(n).decode() for n in names if n.endswith(".dist-info/METADATA"))
        entry = next(z.read(n).decode() for n in names if n.endswith(".dist-info/entry_points.txt"))
    assert "Name: companion-avoid" in meta
    base = [ln for ln in meta.splitlines() if ln.startswith("Requires-Dist:") and "extra ==" not in ln]
    assert base and not [ln for ln in base if any(h in ln for h in HEAVY)]
    assert "companion = companion.cli:main" in entry and "hil-bridge = hil_bridge.cli:main" in entry


def test_default_model_is_the_shipped_one() -> None:
    assert DEFAULT_MODEL.parent == ROOT / "companion" / "data" / "models"
    assert DEFAULT_MODEL.read_bytes() == (ROOT / "models" / "gnn-72x36.pt").read_bytes()
    from companion.planning.gnn import load_model

    assert load_model(DEFAULT_MODEL, (72, 36)).arch.n_params > 1000
