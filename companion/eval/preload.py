"""What the SITL fork server (companion.eval.launch) imports once, so that its children start at once: the
bridge with PyBullet and the service with its planners and links (numpy and pymavlink come with them).

PyBullet prints its build time from C (to stderr) when it is imported. The fork server's stderr is the
terminal of whoever ran `companion evaluate`, so that import runs with file descriptors 1 and 2 on
/dev/null (a child's output goes to its own log).
"""

from __future__ import annotations

import ctypes
import importlib
import os
import sys


def quietly(module: str) -> None:
    """Import `module` with fds 1 and 2 on /dev/null, the C library's buffered output flushed there before
    they come back (a line printed to a pipe would otherwise wait in that buffer and leave later)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        try:
            importlib.import_module(module)
        finally:
            ctypes.CDLL(None).fflush(None)
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
    finally:
        for fd in (null, *saved):
            os.close(fd)


quietly("pybullet")

from companion.service import service  # noqa: E402
from hil_bridge import bridge, cli  # noqa: E402

LOADED = (service, bridge, cli)       # the fork server's imports, for its children
