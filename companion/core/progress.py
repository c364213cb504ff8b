"""Progress bars for the long commands (reproduce, evaluate in SITL or with the GNN, train), from tqdm.

A bar is drawn only on a terminal (stderr a TTY) and never with --quiet, so piped output and logs stay
clean. A flight's bar counts simulated seconds against its time limit; it ends early at the goal.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:        # imported when a bar is made: a service's start-up never pays for tqdm
    from tqdm import tqdm

Progress = Callable[[float], None]      # told the simulated seconds flown so far


def wanted(quiet: bool, stream: TextIO | None = None) -> bool:
    """Draw bars: not --quiet and the stream (default stderr) is a terminal."""
    s = stream or sys.stderr
    return not quiet and bool(getattr(s, "isatty", lambda: False)())


def bar(total: float, desc: str, unit: str, quiet: bool = False, stream: TextIO | None = None) -> tqdm:
    """A tqdm bar on stderr, disabled when not `wanted`; it disappears when closed."""
    from tqdm import tqdm

    s = stream or sys.stderr
    return tqdm(total=total, desc=desc, unit=unit, file=s, disable=not wanted(quiet, s), leave=False,
                dynamic_ncols=True, bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} {unit} "
                                               "[{elapsed}<{remaining}]" if unit == "sim s" else None)


@contextmanager
def flight_bar(limit_s: float, desc: str, quiet: bool = False,
               stream: TextIO | None = None) -> Iterator[Progress | None]:
    """A callback for a flight of at most `limit_s` simulated seconds (None when no bar is drawn)."""
    if not wanted(quiet, stream):
        yield None
        return
    b = bar(limit_s, desc, "sim s", stream=stream)

    def seen(t_s: float) -> None:
        t = min(max(t_s, 0.0), limit_s)
        if t > b.n:
            b.update(t - b.n)

    try:
        yield seen
    finally:
        b.close()
