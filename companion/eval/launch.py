"""Start the SITL processes (`hil_bridge`, `companion run`) as `python -m` would, without paying a fresh
interpreter's start for each.

A SITL flight is two processes or more, and each used to be a new interpreter importing numpy, pymavlink,
PyBullet and this package before it could do anything: 0.4-0.5 s of a line-of-obstacles flight that then
took 0.4 s to fly (10.6 simulated seconds). `compare --sim sitl`, `tune` and the tests fly one flight after
another, so by default each process is forked from a fork server (companion.eval.zygote) that imported all
of that once (companion.eval.preload), started with the first flight and kept for this process's life. The
child runs the command's module as `python -m MODULE ARGS...` does, in this process's working directory and
environment as they are when it starts, its output appended to its log: the same program, the same flight
to the bit, started in milliseconds. What the environment sets at import (BLAS threads, hash seed) is the
fork server's, from when it started.

`method="exec"` starts a fresh interpreter per process instead (`subprocess.Popen`), as before; it is also
what a platform without `os.fork` gets.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any, Literal, Protocol

Method = Literal["forkserver", "exec"]
SERVER_START_S = 60.0          # the fork server's imports, on a slow board
LOST_STATUS = 255              # a child that outlived its fork server and has gone: its status cannot be read


class Proc(Protocol):
    """What the harness asks of a started process: subprocess.Popen's names, which Child has too."""

    pid: int

    @property
    def returncode(self) -> int | Any: ...

    def poll(self) -> int | None: ...

    def wait(self, timeout: float | None = None) -> int: ...

    def send_signal(self, sig: int) -> None: ...

    def kill(self) -> None: ...


class ForkServer:
    """The client of one companion.eval.zygote process: sends it commands, collects its children's exits."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdin is not None and proc.stdout is not None
        self._proc = proc
        self._out = proc.stdout.fileno()
        self._pending = b""
        self._lock = threading.Lock()
        self.exits: dict[int, int] = {}
        self.gone = False              # the server has exited (its output ended): no exit is reported after

    @classmethod
    def start(cls) -> ForkServer:
        """A fork server that sees this process's sys.path (a tree a bench put first, say)."""
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p or os.getcwd() for p in sys.path)}
        proc = subprocess.Popen([sys.executable, "-m", "companion.eval.zygote"], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, env=env)
        return cls(proc)

    @property
    def alive(self) -> bool:
        return self._proc.poll() is None

    def spawn(self, argv: Sequence[str], log: str) -> int:
        """Fork a child running `python -m argv...`; its pid."""
        req = {"argv": list(argv), "log": log, "cwd": os.getcwd(), "env": dict(os.environ)}
        with self._lock:
            assert self._proc.stdin is not None
            try:
                self._proc.stdin.write(json.dumps(req).encode() + b"\n")
                self._proc.stdin.flush()
            except BrokenPipeError:            # it died since it was last seen alive
                self.gone = True
                raise RuntimeError(f"the SITL fork server exited (status {self._proc.wait()})") from None
            while True:
                for msg in self._read(SERVER_START_S):
                    if "pid" in msg:
                        return int(msg["pid"])
                    if "error" in msg:
                        raise RuntimeError(f"the SITL fork server could not start {argv[0]}: {msg['error']}")

    def collect(self, timeout_s: float = 0.0) -> None:
        """Note the exits reported within timeout_s."""
        with self._lock:
            self._read(timeout_s, once=True)

    def _read(self, timeout_s: float, once: bool = False) -> list[dict[str, Any]]:
        """The replies that arrive within timeout_s (exits are noted as they come); [] on a timeout, or when
        the server has gone and `once` (collect's), where spawn's read raises."""
        ready = [] if self.gone else select.select([self._out], [], [], timeout_s)[0]
        chunk = os.read(self._out, 65536) if ready else b""
        if ready and not chunk:
            self.gone = True
        if not chunk:
            if once:
                return []
            raise RuntimeError(f"the SITL fork server exited (status {self._proc.wait()})" if self.gone
                               else f"the SITL fork server did not answer in {timeout_s} s")
        self._pending += chunk
        *lines, self._pending = self._pending.split(b"\n")
        msgs = [json.loads(ln) for ln in lines if ln.strip()]
        for m in msgs:
            if "exit" in m:
                self.exits[int(m["exit"])] = int(m["status"])
        return msgs

    def close(self) -> None:
        """End the server (its children run on until they are stopped)."""
        assert self._proc.stdin is not None
        with contextlib.suppress(OSError):
            self._proc.stdin.close()
        try:
            self._proc.wait(10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()


class Child:
    """A process forked by the fork server, behind subprocess.Popen's names (its status: negative for a
    signal, as Popen's)."""

    def __init__(self, server: ForkServer, pid: int) -> None:
        self._server = server
        self.pid = pid

    @property
    def returncode(self) -> int | None:
        return self._server.exits.get(self.pid)

    def poll(self) -> int | None:
        server = self._server
        if self.pid not in server.exits:
            server.collect()
            if server.gone and self.pid not in server.exits and not _running(self.pid):
                server.exits[self.pid] = LOST_STATUS
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            left = 1.0 if deadline is None else deadline - time.monotonic()
            if left <= 0:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
            if self._server.gone:             # no report will come: look at the process itself now and then
                time.sleep(min(left, 0.01))
            else:
                self._server.collect(min(left, 1.0))
        return self._server.exits[self.pid]

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:                # not one known to have exited (its pid may be another's)
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _running(pid: int) -> bool:
    """Whether a process that is no longer the fork server's child still runs (a zombie does not: in a
    container whose init does not reap, one may stay)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rpartition(")")[2].split()[0] != "Z"
    except FileNotFoundError:
        return False
    except OSError:                            # no /proc: ask the kernel
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


class Launcher:
    """Starts SITL processes; holds this process's fork server, started on first use."""

    def __init__(self) -> None:
        self._server: ForkServer | None = None
        self._owner = os.getpid()
        self._lock = threading.Lock()

    def server(self) -> ForkServer:
        """The fork server, started if there is none, it has died, or this is a fork of the process that
        started it (whose pipes the copy must not share)."""
        with self._lock:
            if self._server is None or not self._server.alive or self._owner != os.getpid():
                self._server, self._owner = ForkServer.start(), os.getpid()
            return self._server

    def close(self) -> None:
        """End the fork server, if one is running (a later start begins another)."""
        with self._lock:
            if self._server is not None and self._owner == os.getpid():   # a fork's copy only lets go
                self._server.close()
            self._server = None

    def start(self, argv: Sequence[str], log: IO[Any], method: Method | None = None) -> Proc:
        """Run `python -m argv[0] argv[1:]`, its output (stdout and stderr) appended to the open file `log`.
        method: "forkserver" (the default where the platform forks) or "exec" (a new interpreter)."""
        if not argv:
            raise ValueError("launch.start: argv must name a module")
        if (method or default_method()) == "exec":
            return subprocess.Popen([sys.executable, "-m", *argv], stdout=log, stderr=subprocess.STDOUT)
        log.flush()
        server = self.server()
        return Child(server, server.spawn(argv, str(Path(log.name).resolve())))


def default_method() -> Method:
    return "forkserver" if hasattr(os, "fork") else "exec"


LAUNCHER = Launcher()          # one fork server per process, as multiprocessing keeps one
atexit.register(LAUNCHER.close)
start = LAUNCHER.start


def terminate(procs: Sequence[Proc]) -> None:
    """SIGTERM every process still running (the bridge and services stop cleanly on it)."""
    for p in procs:
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGTERM)


def stop_processes(procs: Sequence[Proc], logs: Sequence[IO[Any]]) -> None:
    """SIGTERM every process, at most 10 s each to exit, then kill; then close their log files."""
    terminate(procs)
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    for f in logs:
        f.close()
