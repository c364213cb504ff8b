"""Fly a seed scenario in the fast harness with APF-CC and write a plot, headless.

    python examples/fly_scenario.py [--scenario line-of-obstacles] [--out out/example.png]
"""

from __future__ import annotations

import argparse

from companion.eval.harness import fly
from companion.eval.plot import plot_flight
from companion.planning import make_planner
from companion.world.scenario import load_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenario", default="line-of-obstacles")
    ap.add_argument("--planner", default="apf-cc")
    ap.add_argument("--preset", default="thesis-apf-cc")
    ap.add_argument("--out", default="out/example.png")
    args = ap.parse_args()
    scenario = load_scenario(args.scenario)
    planner = make_planner(args.planner, args.preset)
    result = fly(scenario, planner)
    m = result.metrics
    print(f"{args.planner} on {scenario.name}: reached={m.reached_goal} collided={m.collided} "
          f"time={result.sim_s:.2f}s closest={m.closest_approach_m:.3f}m "
          f"real-time factor={result.real_time_factor:.0f}x")
    print("plot:", plot_flight(scenario, result, args.planner, args.out))


if __name__ == "__main__":
    main()
