"""Why the APF-CC planners are slower than BendyRuler, measured from inside each flight.

    python bench/benchmarks/why_slower.py [--scenarios ...] [--seeds 5] [--json PATH] [--md PATH]

Every scenario is flown in the fast harness with the product defaults (planner `auto`, and apf-cc-3d everywhere)
beside bendyruler:indoor (as `companion compare` flies it); random-dense and forest-fast once per seed. A flight's
time is T = L / V + lost: its path length L at the cruise speed V, plus the time lost flying slower than V. A
harness observer splits the lost time, tick by tick, between the stages of the command that took the speed
below V: the planner's own cap, the goal approach (v_goal), the stopping-speed limit (cruise.limit_velocity),
the acceleration limit (the velocity changes at most at the tilt-limited rate: speeding up, or turning where
the wanted velocity points more than a few degrees off the last command's; getting back to speed after the
stopping limit, the cap or the guard cut it is theirs),
the clearance guard, and tracking (the vehicle behind its command). Beside it: the time the escape's virtual
obstacles stood, how far the chosen direction was from the goal's (and the nearest candidate's: what the
candidate set alone forces), how often the collision cones changed the choice (the chosen candidate against the
one of least potential without the cone term, from the planner's own scores), and heading change per metre.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.core.state import FloatArray, Obstacles, Setpoint, VehicleState
from companion.eval.compare import SEEDED
from companion.eval.harness import HarnessConfig, fly
from companion.guidance.guidance import Command, Failed, Guidance
from companion.planning import AUTO, MultipointAPF, Planner, make_planner, resolve_planner
from companion.planning.cruise import limit_velocity
from companion.world.scenario import load_scenario, scenario_names

OURS = (AUTO, "apf-cc-3d")
PEER = "bendyruler:indoor"           # compare's preset for it
CAUSES = ("cap", "goal", "stop", "speedup", "turn", "guard", "track")
CAUSE_NAMES = {"cap": "planner's cap", "goal": "goal approach", "stop": "stopping-speed limit",
               "speedup": "speeding up", "turn": "turns", "guard": "clearance guard", "track": "tracking"}
CUT = 0.01                            # a stage limited the speed where it cut more than this share of V
TURN_DEG = 3.0                        # the acceleration limit's cut is a turn's where the way turns more than this
MOVING_MPS = 0.2                      # slower than this a velocity has no heading worth counting


def _angle_deg(a: FloatArray, b: FloatArray) -> float:
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na < 1e-9 or nb < 1e-9:
        return math.nan
    return math.degrees(math.acos(max(-1.0, min(1.0, float(a @ b) / (na * nb)))))


@dataclass
class Probe:
    """The harness's tick observer: accumulates one flight's figures, reading guidance and never changing it."""

    planner: Planner
    goal: FloatArray
    tick_s: float
    nocone: MultipointAPF | None = None
    lost: dict[str, float] = field(default_factory=lambda: dict.fromkeys(CAUSES, 0.0))
    limited: dict[str, int] = field(default_factory=lambda: dict.fromkeys(CAUSES, 0))
    ticks: int = 0
    failed: int = 0
    escape_ticks: int = 0
    escape_lost_s: float = 0.0
    virtual_placed: int = 0
    deviation: list[float] = field(default_factory=list)
    floor: list[float] = field(default_factory=list)
    cone_ticks: int = 0
    cone_changed: int = 0
    cone_push: list[float] = field(default_factory=list)
    turn_deg: float = 0.0
    dir_turn_deg: float = 0.0
    switches: int = 0
    speed_v: float = 0.0
    vz_sent: list[float] = field(default_factory=list)
    _prev_sp: Setpoint | None = None
    _prev_vel: FloatArray | None = None
    _prev_t: float | None = None
    _last_v: FloatArray | None = None
    _last_dir: FloatArray | None = None
    _n_virtual: int = 0
    _owner: str | None = None        # what cut the speed last, while the acceleration limit brings it back

    def __post_init__(self) -> None:
        pl = self.planner
        if isinstance(pl, MultipointAPF) and pl.spec.cone and pl.params.C > 0:
            self.nocone = MultipointAPF(replace(pl.spec, cone=False))

    def __call__(self, t: float, state: VehicleState, obstacles: Obstacles, out: Command | Failed,
                 g: Guidance) -> None:
        if isinstance(out, Failed):
            self.failed += 1
            self._prev_sp = self._prev_vel = self._prev_t = self._owner = None
            return
        cruise = g.cruise
        assert cruise is not None, "cruise setpoint mode only"
        speed, dt = cruise.speed, self.tick_s
        self.speed_v = speed
        v = float(np.linalg.norm(state.vel_mps))
        sp = out.sp
        self.ticks += 1
        cut = dict.fromkeys(CAUSES, 0.0)
        if sp.arrived:                              # holding the goal: the rest of the way is the approach
            cut["goal"] = speed - v
            self._owner = None
        else:
            cut.update(self._stages(t, state, obstacles, out, g))
            self.vz_sent.append(abs(float(out.vel_mps[2])))
            self._direction(state, obstacles, out, cruise.planar)
        for c in CAUSES:
            self.lost[c] += dt * cut[c] / speed
            self.limited[c] += cut[c] > CUT * speed
        esc = g.escape
        n_virtual = 0 if esc is None else len(esc.centres)
        if n_virtual:
            self.escape_ticks += 1
            self.escape_lost_s += dt * (speed - v) / speed
        self.virtual_placed += max(n_virtual - self._n_virtual, 0)
        self._n_virtual = n_virtual
        if v > MOVING_MPS and self._last_v is not None:
            self.turn_deg += _angle_deg(self._last_v, state.vel_mps)
        self._last_v = state.vel_mps.copy() if v > MOVING_MPS else None
        self._prev_sp = sp
        self._prev_vel = None if cruise.vel is None else cruise.vel.copy()
        self._prev_t = None if sp.arrived else t

    def _stages(self, t: float, state: VehicleState, obstacles: Obstacles, out: Command,
                g: Guidance) -> dict[str, float]:
        """Speed cut by each stage of the cruise command and the guard (m/s), as cruise.Cruise.command forms it."""
        cruise = g.cruise
        assert cruise is not None
        sp, speed, planar = out.sp, cruise.speed, cruise.planar
        to_goal = self.goal - state.pos_m
        if planar:
            to_goal[2] = 0.0
        s1 = min(speed, sp.speed_cap_mps)
        s2 = max(min(s1, math.sqrt(2.0 * cruise.decel * float(np.linalg.norm(to_goal)))), 0.0)
        want = limit_velocity(state, obstacles, np.asarray(sp.dir, dtype=np.float64) * s2, cruise.radius,
                              cruise.cfg, cruise.decel, not planar)
        s3 = float(np.linalg.norm(want))
        sent = float(np.linalg.norm(out.vel_mps))
        base = state.vel_mps if self._prev_vel is None else self._prev_vel
        lim = cruise.accel * (g.cfg.tick_s if self._prev_t is None else t - self._prev_t)
        turning = _angle_deg(base, want) > TURN_DEG     # nan (not turning) from rest or to a stop
        if out.guarded:                      # the cruise's own velocity, before the guard replaced it
            step = want - base
            n = float(np.linalg.norm(step))
            vel = want if n <= lim else base + step * (lim / n)
            if planar:
                vel = np.array([vel[0], vel[1], 0.0])
            flown = float(np.linalg.norm(vel))
        else:
            flown = sent
        v = float(np.linalg.norm(state.vel_mps))
        cuts = {"cap": speed - s1, "goal": s1 - s2, "stop": s2 - s3, "speedup": 0.0, "turn": 0.0,
                "guard": flown - sent, "track": sent - v}
        owner = "guard" if out.guarded else next((c for c in ("cap", "stop") if cuts[c] > CUT * speed), self._owner)
        # getting back to speed after a cut is that cut's loss (the guard's velocity becomes the cruise's own)
        cuts[owner or ("turn" if turning else "speedup")] += s3 - flown
        self._owner = owner if s3 - flown > CUT * speed or out.guarded else None
        return cuts

    def _direction(self, state: VehicleState, obstacles: Obstacles, out: Command, planar: bool) -> None:
        """The chosen direction against the goal's, the candidate set's floor and the cones' part in the choice."""
        d = np.asarray(out.sp.dir, dtype=np.float64)
        to_goal = self.goal - state.pos_m
        if planar:
            to_goal[2] = 0.0
        dev = _angle_deg(d, to_goal)
        if math.isfinite(dev):
            self.deviation.append(dev)
        if self._last_dir is not None:
            turned = _angle_deg(self._last_dir, d)
            self.dir_turn_deg += turned if math.isfinite(turned) else 0.0
            self.switches += turned > 0.1
        self._last_dir = d
        nc = self.nocone
        scores = out.sp.scores
        if nc is None or scores is None:
            return
        dirs = nc.directions(self._prev_sp)
        if len(dirs) != len(scores):
            return
        cosines = dirs @ to_goal / max(float(np.linalg.norm(to_goal)), 1e-9)
        self.floor.append(math.degrees(math.acos(min(1.0, float(cosines.max())))))
        free = int(nc.scores(state, out.planned_obstacles, self.goal, dirs).argmin())
        self.cone_ticks += 1
        if free != int(scores.argmin()):
            self.cone_changed += 1
            self.cone_push.append(_angle_deg(dirs[free], d))


def _mean(xs: list[float]) -> float | None:
    return float(np.mean(xs)) if xs else None


def measure(planner: str, scenario: str, seed: int | None = None) -> dict[str, Any]:
    """Fly one flight with the probe; its figures (times in s, shares of the flight's ticks in [0, 1])."""
    sc = load_scenario(scenario, seed)
    name, _, preset = planner.partition(":")
    pl = make_planner(resolve_planner(name, sc.dims), preset or None)
    cfg = HarnessConfig()
    probe = Probe(pl, np.asarray(sc.goal, dtype=np.float64), 1.0 / cfg.planner_hz)
    res = fly(sc, pl, cfg, observe=probe)
    m = res.metrics
    n = max(probe.ticks, 1)
    speed = probe.speed_v
    t_end = float(res.t_s[-1])
    length = m.path_length_m
    return {
        "planner": pl.name, "asked": planner, "scenario": scenario, "seed": seed,
        "success": m.reached_goal and not m.collided, "collided": m.collided, "cruise_mps": speed,
        "time_s": m.path_time_s, "path_m": length, "lost_s": t_end - length / speed if speed else None,
        "lost_by": {c: probe.lost[c] for c in CAUSES},
        "share": {c: probe.limited[c] / n for c in CAUSES},
        "escape_share": probe.escape_ticks / n, "escape_lost_s": probe.escape_lost_s,
        "virtual_placed": probe.virtual_placed, "failed_ticks": probe.failed,
        "deviation_deg": _mean(probe.deviation), "floor_deg": _mean(probe.floor),
        "cone_changed_share": probe.cone_changed / probe.cone_ticks if probe.cone_ticks else None,
        "cone_push_deg": _mean(probe.cone_push),
        "vz_mps": _mean(probe.vz_sent), "climb_per_m": float(np.abs(np.diff(res.pos_m[:, 2])).sum()) / length
        if length > 0 else None,
        "turn_deg_per_m": probe.turn_deg / length if length > 0 else None,
        "dir_turn_deg_per_m": probe.dir_turn_deg / length if length > 0 else None,
        "switch_share": probe.switches / n,
    }


def _avg(fs: list[dict[str, Any]], key: str, sub: str | None = None) -> float | None:
    vals = [f[key][sub] if sub else f[key] for f in fs]
    return _mean([float(v) for v in vals if v is not None])


def _delta(ours: list[dict[str, Any]], theirs: list[dict[str, Any]], key: str, sub: str | None = None) -> float:
    return float(_avg(ours, key, sub) or 0.0) - float(_avg(theirs, key, sub) or 0.0)


def summarise(flights: list[dict[str, Any]]) -> dict[str, Any]:
    """Per planner: means over its successful flights of one scenario; and over the flights both it and the peer
    finished, the ratios (mean of ours / mean of the peer's) and the difference in time split into path length
    (at the cruise speed) and each cause of lost time."""
    by: dict[str, list[dict[str, Any]]] = {}
    for f in flights:
        by.setdefault(f["asked"], []).append(f)
    peer_ok = {f["seed"]: f for f in by.get(PEER, []) if f["success"]}
    rows: dict[str, Any] = {}
    for asked, fs in by.items():
        ok = [f for f in fs if f["success"]]
        row: dict[str, Any] = {"planner": fs[0]["planner"], "flights": len(fs), "success": len(ok),
                               "cruise_mps": fs[0]["cruise_mps"]}
        for k in ("time_s", "path_m", "lost_s", "escape_share", "escape_lost_s", "deviation_deg", "floor_deg",
                  "cone_changed_share", "cone_push_deg", "vz_mps", "climb_per_m", "turn_deg_per_m",
                  "dir_turn_deg_per_m", "switch_share"):
            row[k] = _avg(ok, k)
        row["lost_by"] = {c: _avg(ok, "lost_by", c) for c in CAUSES}
        row["share"] = {c: _avg(ok, "share", c) for c in CAUSES}
        both = [f for f in ok if f["seed"] in peer_ok]
        theirs = [peer_ok[f["seed"]] for f in both]
        for k in ("time_s", "path_m"):
            a, b = _avg(both, k), _avg(theirs, k)
            row[f"{k}_ratio"] = a / b if a is not None and b else None
        row["both"] = len(both)
        if both:
            row["vs_peer"] = {"time_s": _delta(both, theirs, "time_s"),
                              "path_s": _delta(both, theirs, "path_m") / row["cruise_mps"],
                              "lost_s": _delta(both, theirs, "lost_s"),
                              "lost_by": {c: _delta(both, theirs, "lost_by", c) for c in CAUSES}}
        rows[asked] = row
    return rows


def run(scenarios: list[str], seeds: int, log: Any = None) -> dict[str, Any]:
    """Every scenario x planner (seeded scenarios per seed): the flights and their per-scenario summaries."""
    flights: list[dict[str, Any]] = []
    out: dict[str, Any] = {"seeds": seeds, "planners": [*OURS, PEER], "scenarios": {}}
    for sc in scenarios:
        seed_list: list[int | None] = list(range(seeds)) if sc in SEEDED else [None]
        auto = resolve_planner(AUTO, load_scenario(sc).dims)
        mine: list[dict[str, Any]] = []
        for seed in seed_list:
            for asked in (*OURS, PEER):
                if asked == auto:                    # auto flies it already: the same flight
                    continue
                f = measure(asked, sc, seed)
                mine.append(f)
                if log is not None:
                    print(f"{sc} seed {seed} {asked}: {f['time_s']} s, {f['path_m']:.1f} m", file=log, flush=True)
        flights += mine
        out["scenarios"][sc] = summarise(mine)
    out["flights"] = flights
    out["findings"] = findings(out["scenarios"])
    return out


def findings(scenarios: dict[str, Any]) -> list[str]:
    """Per scenario and planner of ours, over the flights both it and the peer finished: its time against the
    peer's split into path length and speed, its largest loss and the cause grown most against the peer's (the one
    a planner improvement should target); then the same summed over the scenarios."""
    lines: list[str] = []
    total: dict[str, dict[str, float]] = {}
    for sc, rows in scenarios.items():
        for asked in OURS:
            r = rows.get(asked, rows.get(AUTO))           # auto's flight where auto flies apf-cc-3d
            if r is None or "vs_peer" not in r or (asked != AUTO and r["planner"] != asked):
                continue
            vs = r["vs_peer"]
            tot = total.setdefault(asked, dict.fromkeys(("time_s", "path_s"), 0.0))
            tot["time_s"] += vs["time_s"]
            tot["path_s"] += vs["path_s"]
            for c in CAUSES:
                tot[c] = tot.get(c, 0.0) + vs["lost_by"][c]
            if asked not in rows:
                continue
            own = max(CAUSES, key=lambda c: r["lost_by"][c] or 0.0)
            worst = max(CAUSES, key=lambda c: vs["lost_by"][c])
            lines.append(
                f"{sc}, {r['planner']}: time x{_fmt(r['time_s_ratio'], '.2f')}, path x{_fmt(r['path_m_ratio'], '.2f')} "
                f"({r['both']} flights both finished); of its {vs['time_s']:+.1f} s, {vs['path_s']:+.1f} s is path "
                f"length and {vs['lost_s']:+.1f} s speed; its largest loss the {CAUSE_NAMES[own]} "
                f"({r['lost_by'][own]:.1f} s), grown most against bendyruler the {CAUSE_NAMES[worst]} "
                f"({vs['lost_by'][worst]:+.1f} s)")
    for name, tot in total.items():
        parts = ", ".join(f"{CAUSE_NAMES[c]} {tot[c]:+.1f}" for c in sorted(CAUSES, key=lambda c: -tot[c]))
        lines.append(f"All scenarios, {name} (one mean flight each): {tot['time_s']:+.1f} s against bendyruler, "
                     f"{tot['path_s']:+.1f} s of it path length; lost time by cause (s): {parts}")
    return lines


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def markdown(data: dict[str, Any], command: str) -> str:
    """One table per scenario, then the computed findings."""
    out = ["# Why the APF-CC planners are slower than BendyRuler", "",
           f"Generated by `{command}` (kinematic harness, product defaults, {data['seeds']} seeds of "
           f"{', '.join(SEEDED)}). Do not edit by hand: rerun the command.", "",
           "T = L / V + lost: the time lost below the cruise speed V is split tick by tick between the stages of "
           "the command that cut the speed (seconds; in brackets the share of the flight's time that stage cut it "
           f"by more than {CUT:.0%} of V). Speeding up and turns are the acceleration limit's cut (negative: braking "
           f"it delayed), turns where the wanted velocity points more than {TURN_DEG:g} deg off the last command's "
           "(a planner flipping between candidates); getting back to speed after the stopping limit or the guard "
           "is theirs. Tracking is the vehicle behind its command (negative where it had not yet slowed for a "
           "brief cut). escape: share of time virtual obstacles stood (time lost meanwhile, all causes). dev: the "
           "chosen direction's mean angle to the goal's; floor: the nearest candidate's (what the candidate set "
           "forces); cone: share of ticks the cone term changed the choice (mean angle it moved it). vz: the mean "
           "vertical speed commanded; climb: the path's climbs and descents per metre of it. turn: the "
           "velocity's heading change per metre; dir: the chosen direction's; switches: "
           "share of ticks the chosen direction changed. Means over the successful flights; "
           "ratios are ours / bendyruler's over the flights both finished.", ""]
    head = ("| planner | ok | T (s) | L (m) | T ratio | L ratio | lost (s) | "
            + " | ".join(CAUSE_NAMES[c] for c in CAUSES)
            + " | escape | dev (deg) | floor (deg) | cone | vz (m/s) | climb (m/m) | turn (deg/m) | dir (deg/m) "
            "| switches |")
    for sc, rows in data["scenarios"].items():
        out += [f"## {sc}", "", head, "|" + "---|" * (head.count("|") - 1)]
        for asked, r in rows.items():
            label = f"{r['planner']} (auto)" if asked == AUTO else r["planner"] + (":indoor" if asked == PEER else "")
            causes = " | ".join(f"{_fmt(r['lost_by'][c], '.2f')} ({_fmt(r['share'][c], '.0%')})" for c in CAUSES)
            cone = ("-" if r["cone_changed_share"] is None
                    else f"{r['cone_changed_share']:.0%} ({_fmt(r['cone_push_deg'], '.0f')})")
            out.append(
                f"| {label} | {r['success']}/{r['flights']} | {_fmt(r['time_s'], '.2f')} | {_fmt(r['path_m'], '.2f')} "
                f"| {_fmt(r['time_s_ratio'], '.2f')} | {_fmt(r['path_m_ratio'], '.2f')} | {_fmt(r['lost_s'], '.2f')} "
                f"| {causes} | {_fmt(r['escape_share'], '.0%')} ({_fmt(r['escape_lost_s'], '.2f')}) "
                f"| {_fmt(r['deviation_deg'], '.1f')} | {_fmt(r['floor_deg'], '.1f')} | {cone} "
                f"| {_fmt(r['vz_mps'], '.2f')} | {_fmt(r['climb_per_m'], '.2f')} "
                f"| {_fmt(r['turn_deg_per_m'], '.0f')} | {_fmt(r['dir_turn_deg_per_m'], '.0f')} "
                f"| {_fmt(r['switch_share'], '.0%')} |")
        out.append("")
    out += ["## Findings", "", *(f"- {line}" for line in data["findings"]), ""]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", nargs="+", default=None, choices=scenario_names(), metavar="SCENARIO")
    ap.add_argument("--seeds", type=int, default=5, help="flights of each seeded scenario (default 5)")
    ap.add_argument("--json", default=None, help="write the figures and every flight here")
    ap.add_argument("--md", default=None, help="write the tables here")
    args = ap.parse_args(argv)
    data = run(args.scenarios or scenario_names(), args.seeds, sys.stderr)
    command = "python bench/benchmarks/why_slower.py " + " ".join(argv if argv is not None else sys.argv[1:])
    text = markdown(data, command.strip())
    if args.json:
        Path(args.json).write_text(json.dumps(data, indent=1) + "\n")
    if args.md:
        Path(args.md).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
