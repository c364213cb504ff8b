"""Plot of one fleet flight (top view): every vehicle's path with a dot every second labelled with t,
its start and goal, the static obstacles at their true size, and where two vehicles came closest.
Rendered headless (Agg)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from companion.eval.fleet import FleetResult
from companion.eval.plot import _patch


def plot_fleet(result: FleetResult, title: str, path: str | Path, marker_s: float = 1.0) -> Path:
    """Write the top view of `result` to `path` (PNG); dots every `marker_s` seconds along each path."""
    sc = result.scenario
    fig, ax = plt.subplots(figsize=(7.5, 7.5))
    world = sc.world()
    for j, ob in enumerate(sc.obstacles):
        ax.add_patch(_patch(ob, world.start_m[j], (0, 1), facecolor="0.35", edgecolor="k", alpha=0.8))
    dt = float(result.t_s[1] - result.t_s[0]) if len(result.t_s) > 1 else 1.0
    every = max(1, round(marker_s / dt))
    colours = plt.get_cmap("tab10" if len(sc.vehicles) <= 10 else "tab20")
    for k, (name, end) in enumerate(zip(result.names, result.end_index, strict=True)):
        c = colours(k % colours.N)
        p = result.pos_m[:end + 1, k]
        ax.plot(p[:, 0], p[:, 1], "-", color=c, lw=1.5, label=name + ("" if result.reached[k] else
                                                                      " (hit)" if result.collided[k] else " (no)"))
        marks = np.arange(0, len(p), every)
        ax.plot(p[marks, 0], p[marks, 1], "o", color=c, ms=3.5)
        for i in marks[1:]:
            ax.annotate(f"{result.t_s[i]:.0f}", (p[i, 0], p[i, 1]), textcoords="offset points", xytext=(3, 3),
                        fontsize=6, color=c)
        ax.plot(*sc.vehicles[k].start_m[:2], "s", color=c, ms=6, mfc="none")
        ax.plot(*sc.vehicles[k].goal_m[:2], "*", color=c, ms=10)
        if result.collided[k]:
            ax.plot(p[-1, 0], p[-1, 1], "x", color="red", ms=12, mew=2.5)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=7, ncol=2 if len(sc.vehicles) > 8 else 1)
    sep = "-" if result.min_separation_m is None else f"{result.min_separation_m:.2f} m"
    mk = "-" if result.makespan_s is None else f"{result.makespan_s:.2f} s"
    ax.set_title(f"{title}\nall reached: {'yes' if result.all_reached else 'NO'} | collisions {result.collisions} | "
                 f"min separation {sep} | makespan {mk}\n(squares: starts, stars: goals, dots every "
                 f"{marker_s:g} s labelled with t)", fontsize=9)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
