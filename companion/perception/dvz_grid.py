"""The DVZ grid's text form ("72x36": n_theta azimuth by n_phi elevation bins), parsed without torch.

The service's config check and the CLI read a grid before (or without) the GNN extra is installed, so
this is the one parser; `companion.perception.dvz.DvzGrid.parse` builds the grid from it.
"""

from __future__ import annotations

MIN_N_THETA = 4
MIN_N_PHI = 2


def parse_grid(text: str) -> tuple[int, int]:
    """A DVZ grid "N_THETAxN_PHI" ("72x36", "360x180") -> (n_theta, n_phi); a clear ValueError otherwise."""
    try:
        a, b = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ValueError(f"DVZ grid {text!r} must be N_THETAxN_PHI, e.g. 72x36 or 360x180") from None
    if a < MIN_N_THETA or b < MIN_N_PHI:
        raise ValueError(f"DVZ grid {text!r} needs n_theta >= {MIN_N_THETA} and n_phi >= {MIN_N_PHI}")
    return a, b
