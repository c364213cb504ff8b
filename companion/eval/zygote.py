"""The SITL fork server: a process that imports the bridge's and the service's modules once
(companion.eval.preload), then forks a child for each command it is sent. Started and spoken to by
companion.eval.launch; run as `python -m companion.eval.zygote`, with the protocol on stdin and stdout.

Each line in is a JSON request, each line out a JSON reply:
- `{"argv": [MODULE, ARG...], "log": PATH, "cwd": DIR, "env": {...}}` forks a child that runs
  `python -m MODULE ARG...` as that would (`runpy.run_module` as `__main__`, `sys.argv` set), in `cwd`
  with `env`, its stdout and stderr appended to PATH; the reply is `{"pid": N}` (or `{"error": TEXT}`).
- `{"exit": PID, "status": CODE}` is sent when a child exits: its exit code, or minus the signal that
  ended it (subprocess.Popen's convention).

The child leaves the server's loop and exits as any interpreter does once its module has run (atexit,
threads joined, streams flushed), with the module's SystemExit status, or 1 and the traceback in its log.
The server ignores SIGINT (a Ctrl-C reaches the children, which stop as they do when run directly) and
exits at the end of its input, which comes when the process that started it closes the pipe or dies.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import runpy
import select
import signal
import sys
import traceback
from typing import Any, BinaryIO


def _reply(out: BinaryIO, msg: dict[str, Any]) -> None:
    out.write(json.dumps(msg).encode() + b"\n")
    out.flush()


def _reap(out: BinaryIO) -> None:
    """Report every child that has exited."""
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        _reply(out, {"exit": pid, "status": os.waitstatus_to_exitcode(status)})


def _child(req: dict[str, Any], fds: tuple[int, ...]) -> int:
    """In the forked child: detach from the server's pipes and signals, then run the module."""
    signal.set_wakeup_fd(-1)
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    for fd in fds:
        os.close(fd)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    log = os.open(req["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    os.dup2(log, 1)
    os.dup2(log, 2)
    os.close(log)
    os.chdir(req["cwd"])
    os.environ.clear()
    os.environ.update(req["env"])
    argv = [str(a) for a in req["argv"]]
    sys.argv = list(argv)
    try:
        runpy.run_module(argv[0], run_name="__main__", alter_sys=True)
    except SystemExit as e:
        if e.code is None:
            return 0
        if isinstance(e.code, int):
            return e.code
        print(e.code, file=sys.stderr)
        return 1
    except BaseException:
        traceback.print_exc()
        return 1
    return 0


def serve(inp: BinaryIO, out: BinaryIO) -> int | None:
    """Fork a child per request until the input ends. Returns None in the server (done) and the child's
    exit status in a child, which its caller exits with."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)      # the wakeup fd, not the handler, does the work
    pending = b""
    while True:
        ready, _, _ = select.select([inp.fileno(), wake_r], [], [])
        if wake_r in ready:
            with contextlib.suppress(BlockingIOError):
                os.read(wake_r, 512)
            _reap(out)
        if inp.fileno() not in ready:
            continue
        chunk = os.read(inp.fileno(), 65536)
        if not chunk:
            return None
        pending += chunk
        *lines, pending = pending.split(b"\n")
        for line in lines:
            if not line.strip():
                continue
            try:
                req = json.loads(line)
                pid = os.fork()
            except (ValueError, OSError) as e:
                _reply(out, {"error": str(e)})
                continue
            if pid == 0:
                return _child(req, (inp.fileno(), out.fileno(), wake_r, wake_w))
            _reply(out, {"pid": pid})


def _preload() -> None:
    """The modules the children need; a missing extra is the child's to report (it imports it again).
    companion.cli is loaded by name: it is the program the service's children run (`python -m companion`),
    above this package's layer, not code this module calls."""
    for name in ("companion.eval.preload", "companion.cli"):
        with contextlib.suppress(ImportError):
            importlib.import_module(name)


def main() -> int:
    _preload()
    code = serve(sys.stdin.buffer, sys.stdout.buffer)
    return 0 if code is None else code


if __name__ == "__main__":
    sys.exit(main())
