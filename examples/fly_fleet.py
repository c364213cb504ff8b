"""Fly a fleet scenario in the fast harness, sharing state and intent, and write a plot, headless.

    python examples/fly_fleet.py [--scenario circle-swap-4] [--no-share] [--out out/fleet.png]
"""

from __future__ import annotations

import argparse

from companion.eval.fleet import FleetConfig, fly_fleet
from companion.eval.fleet_plot import plot_fleet
from companion.planning import make_planner
from companion.world.scenario import load_fleet


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenario", default="circle-swap-4")
    ap.add_argument("--planner", default="apf-cc")
    ap.add_argument("--no-share", action="store_true")
    ap.add_argument("--out", default="out/fleet.png")
    args = ap.parse_args()
    scenario = load_fleet(args.scenario)
    planners = [make_planner(args.planner) for _ in scenario.vehicles]     # one planner instance per vehicle
    res = fly_fleet(scenario, planners, FleetConfig(share=not args.no_share))
    n = len(res.names)
    print(f"{args.planner} fleet on {scenario.name}: {sum(res.reached)}/{n} reached, {res.collisions} collisions, "
          f"min separation {res.min_separation_m:.3f} m, makespan {res.makespan_s} s, "
          f"real-time factor {res.real_time_factor:.1f}x")
    print("plot:", plot_fleet(res, f"{args.planner} on {scenario.name}", args.out))


if __name__ == "__main__":
    main()
