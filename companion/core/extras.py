"""Optional dependencies: the package's name on the index and one clear error for a missing extra.

The base install is what `companion run` needs on a companion board; plots, the simulator, the GNN
and Ray come as extras. A command that needs one checks for it first, so the user reads which
extra to install (one line, exit status 2) instead of a ModuleNotFoundError traceback.
"""

from __future__ import annotations

import importlib.util

DIST = "companion-avoid"        # `pip install companion-avoid`: "companion" on the index is another project

# the module that each extra brings, as it is imported
EXTRA_MODULES = {"plot": "matplotlib", "sim": "pybullet", "gnn": "torch", "ray": "ray", "review": "foxglove",
                 "ros2": "rosbags"}


class MissingExtra(RuntimeError):
    """A command needs an optional dependency that is not installed; the message names the extra."""


def install_hint(*extras: str) -> str:
    """The pip line that brings `extras`, e.g. pip install 'companion-avoid[gnn,plot]'."""
    return f"pip install '{DIST}[{','.join(extras)}]'"


def require(what: str, *extras: str) -> None:
    """Raise MissingExtra naming every extra of `extras` whose module does not import."""
    unknown = [e for e in extras if e not in EXTRA_MODULES]
    if unknown:
        raise ValueError(f"unknown extra(s) {unknown}; known: {sorted(EXTRA_MODULES)}")
    # found, not imported: importing pybullet prints to stdout, which must stay JSON for `--json -`
    missing = [e for e in extras if importlib.util.find_spec(EXTRA_MODULES[e]) is None]
    if missing:
        mods = ", ".join(EXTRA_MODULES[e] for e in missing)
        raise MissingExtra(f"{what} needs {mods}, not installed here: {install_hint(*missing)}")
