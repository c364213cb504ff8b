"""A campaign of real-SITL flights, one at a time: course x autopilot x mode x repeats.

    .venv/bin/python bench/real_sitl/run_all.py                       # the full campaign, 3 repeats
    .venv/bin/python bench/real_sitl/run_all.py --repeats 1 --flights px4:companion:slalom ardupilot:sectors:slalom

A flight is AUTOPILOT:MODE:COURSE; modes: px4 companion, goto (PX4's own Go-to, no service); ardupilot
companion, sectors, bendyruler-m2, bendyruler-m5 (OA_MARGIN_MAX). Each flight runs as its own process
(px4_flight.py / ardupilot_flight.py) with its files in OUT_ROOT/<flight>-<repeat>/. Writes --json
(bench/real-sitl-latest.json) and --md (bench/real-sitl-latest.md): a row per flight, a summary per group,
and the exact commands.

    --repeats-of bendyruler-m5=1          # a mode (or AP:MODE:COURSE) flown fewer/more times than --repeats
    --flights ardupilot:sectors:slalom --first-repeat 2 --repeats 1 --merge   # rerun one flight into the files

A flight that outlives --timeout-s gets SIGINT (its own clean-up stops the SITL and the service), then SIGKILL
to its process group; before each flight the SITL ports must be free (waited for, up to 60 s).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
PY = str(ROOT / ".venv" / "bin" / "python")
sys.path.insert(0, str(HERE))
import flightkit as fk  # noqa: E402

COURSES = ("slalom", "wall-gap", "free")
CAMPAIGN = [f"{ap}:{mode}:{c}" for c in COURSES for ap, mode in
            (("px4", "companion"), ("ardupilot", "companion"), ("ardupilot", "sectors"),
             ("ardupilot", "bendyruler-m2"), ("ardupilot", "bendyruler-m5"))]


def flight_cmd(spec: str, out: Path) -> list[str]:
    ap, mode, course = spec.split(":")
    if ap == "px4":
        if mode not in ("companion", "goto"):
            raise SystemExit(f"{spec}: PX4 flies the companion and goto (its own Go-to) modes only")
        return [PY, str(HERE / "px4_flight.py"), "--course", course, "--out", str(out), "--mode", mode]
    cmd = [PY, str(HERE / "ardupilot_flight.py"), "--course", course, "--out", str(out)]
    if mode.startswith("bendyruler"):
        return [*cmd, "--mode", "bendyruler", "--margin", mode.removeprefix("bendyruler-m") or "2"]
    return [*cmd, "--mode", mode]


def row(spec: str, rep: int, r: dict[str, Any] | None, wall_s: float, out: Path) -> dict[str, Any]:
    if r is None:
        return {"flight": spec, "repeat": rep, "failed": True, "out": str(out), "wall_s": round(wall_s, 1)}
    m, g = r.get("metrics", {}), r.get("goal_approach") or {}
    fl = r.get("flight_log", {})
    t = r.get("t_offboard_to_arrival_s", r.get("t_start_to_arrival_s"))
    height = r.get("true_height_m") or r.get("est_height_above_home_m") or {}
    host = (r.get("host") or {}).get("start") or {}
    return {"flight": spec, "repeat": rep, "reached": r["reached"], "time_s": t, "t_truth_s": m.get("t_truth_s"),
            "contacts": m.get("contacts"), "min_hull_clearance_m": m.get("min_hull_clearance_m"),
            "max_lateral_dev_m": m.get("max_lateral_dev_m"),
            **{k: (r.get("lateral") or {}).get(k) for k in ("est_lateral_dev_m", "truth_lateral_from_start_m",
                                                            "est_cross_err_max_m")},
            "circled": g.get("circled") if g else None,
            "arrived_without_circling": bool(r["reached"]) and not g.get("circled", False),
            "truth_to_goal_at_arrival_m": m.get("truth_to_goal_at_arrival_m"),
            "height_median_m": height.get("median"), "height_min_m": height.get("min"),
            "ground_touches": height.get("ground_touches"),
            "height_is": "true" if r.get("true_height_m") else "estimate" if height else None,
            "px4_est_height_median_m": (r.get("est_height_local_m") or {}).get("median"),
            "goal_z_range_m": g.get("goal_z_range_m"),
            "guard_cut_share": fl.get("guard_cut_share"), "failsafe_lines": sum(
                "failsafe" in s for s in r.get("service", {}).get("lines", [])),
            "est_err_max_m": r.get("estimator", {}).get("est_err_max_m"),
            "sitl_realtime_worst_5s": ((r.get("realtime") or {}).get("worst_5s")),
            "load1_start": (host.get("loadavg") or [None])[0], "commit": (r.get("git") or {}).get("commit", "")[:8],
            "out": r["out"], "wall_s": round(wall_s, 1)}


def summarise(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(r["flight"], []).append(r)

    def nums(rs: list[dict[str, Any]], k: str) -> list[float]:
        return [float(r[k]) for r in rs if r.get(k) is not None]

    out = {}
    for spec, rs in groups.items():
        ok = [r for r in rs if not r.get("failed")]
        clr, t, lat = nums(ok, "min_hull_clearance_m"), nums(ok, "time_s"), nums(ok, "max_lateral_dev_m")
        est_lat, cross = nums(ok, "est_lateral_dev_m"), nums(ok, "est_cross_err_max_m")
        tt = nums(ok, "t_truth_s")
        cut = nums(ok, "guard_cut_share")
        out[spec] = {
            "flights": len(rs), "failed_runs": len(rs) - len(ok), "reached": sum(bool(r["reached"]) for r in ok),
            "arrived_without_circling": sum(bool(r["arrived_without_circling"]) for r in ok),
            "circled": sum(bool(r.get("circled")) for r in ok),
            "contacts": sum(int(r["contacts"] or 0) for r in ok),
            "flights_with_contact": sum(bool(r["contacts"]) for r in ok),
            "min_hull_clearance_m": min(clr) if clr else None,
            "median_min_hull_clearance_m": statistics.median(clr) if clr else None,
            "max_lateral_dev_m": max(lat) if lat else None,
            "mean_lateral_dev_m": round(statistics.mean(lat), 3) if lat else None,
            "max_est_lateral_dev_m": max(est_lat) if est_lat else None,
            "max_est_cross_err_m": max(cross) if cross else None,
            "mean_time_s": round(statistics.mean(t), 2) if t else None,
            "median_time_s": statistics.median(t) if t else None, "time_range_s": [min(t), max(t)] if t else None,
            "mean_t_truth_s": round(statistics.mean(tt), 2) if tt else None, "t_truth_n": len(tt),
            "mean_guard_cut_share": round(statistics.mean(cut), 4) if cut else None,
            "failsafe_lines": sum(int(r.get("failsafe_lines") or 0) for r in ok)}
    return out


def fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.2f}"
    if isinstance(v, list):
        return "..".join(fmt(x) for x in v)
    return str(v)


def markdown(data: dict[str, Any]) -> str:
    cols = ["flight", "repeat", "reached", "time_s", "t_truth_s", "contacts", "min_hull_clearance_m",
            "max_lateral_dev_m", "est_lateral_dev_m", "truth_lateral_from_start_m", "est_cross_err_max_m",
            "circled", "truth_to_goal_at_arrival_m", "height_median_m", "height_min_m",
            "ground_touches", "px4_est_height_median_m", "goal_z_range_m", "guard_cut_share", "failsafe_lines",
            "est_err_max_m", "sitl_realtime_worst_5s", "load1_start", "commit"]
    lines = [f"# Real-SITL flights ({data['started']})", "",
             "PX4 SIH and ArduCopter SITL with the service's default config; clearance and contacts from the true "
             "track (hull radius 0.2 m: contact when the centre comes within 0.2 m of a pole's surface); time from "
             "OFFBOARD (PX4) / the service's engagement after its GUIDED takeoff (ArduPilot) / BendyRuler's position "
             "target, to the arrival; lateral deviation (free course only) of the truth from the line home->goal up "
             "to the arrival, beside it the estimate's from its own line (where it was at the start to the goal: "
             "what the service steers) and the estimator's error across the course (truth less estimate: what "
             "nothing flying the estimate can see) (each mode's own arrival: the service's 'arrived at goal' line; "
             "BendyRuler's and PX4 Go-to's pilots: within 0.3 m and below 0.3 m/s); truth time: one definition for"
             " all, from the true track alone, leaving the start (0.2 m) to the first true horizontal distance to "
             "the goal under 0.3 m; circled: within 0.3 m of the goal then beyond 0.5 m again (or said arrived "
             "twice, pushed off, near but never arrived). "
             "Service commit per flight in the last column (with --pin-service the copy every flight ran); the "
             "campaign's: " + data.get("git", {}).get("commit", "?") + ".", "",
             "## Per group", "",
             "| flight | n | failed | reached | circled | contacts (flights) | min clearance m (median) "
             "| max lateral dev m (estimate's own; estimator's cross error) | time s mean (range) "
             "| truth time s mean (n) | guard cut share | failsafe lines |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for spec, s in data["summary"].items():
        lines.append(f"| {spec} | {s['flights']} | {s['failed_runs']} | {s['reached']} | {s['circled']} | "
                     f"{s['contacts']} ({s['flights_with_contact']}) | "
                     f"{fmt(s['min_hull_clearance_m'])} ({fmt(s['median_min_hull_clearance_m'])}) | "
                     f"{fmt(s['max_lateral_dev_m'])} ({fmt(s.get('max_est_lateral_dev_m'))}; "
                     f"{fmt(s.get('max_est_cross_err_m'))}) | {fmt(s['mean_time_s'])} ({fmt(s['time_range_s'])}) | "
                     f"{fmt(s['mean_t_truth_s'])} ({s['t_truth_n']}) | "
                     f"{fmt(s['mean_guard_cut_share'])} | {s['failsafe_lines']} |")
    lines += ["", "## Per flight", "", "height: PX4 SIH's true height above its start; ArduPilot the estimate above "
              "home (SIMSTATE has no altitude); ground_touches: below 0.05 m after having been above 0.3 m; "
              "px4_est_height: PX4's own local up, the frame of the service's goal z (goal_z, from the flight log); "
              "sitl_realtime_worst_5s: the autopilot's boot seconds per wall second in the worst 5 s (ArduPilot SITL "
              "falls behind when starved; PX4's clock is the host's, so ~1 there regardless); load1: the host's "
              "1-min load at the start (2 cores, shared with others' work).", "",
              "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(c)) for c in cols) + " |" for r in data["rows"]]
    gone = [f"- {r['flight']} #{r['repeat']}: {d}" for r in data["rows"] for d in r.get("discarded", [])]
    if gone:
        lines += ["", "## Attempts discarded for rig/SITL reasons (flown again)", "", *gone]
    lines += ["", "## Commands", "", "```", *data["commands"], *data["flight_commands"], "```", ""]
    return "\n".join(lines)


def ports_free(spec: str, wait_s: float = 60.0) -> list[str]:
    """Wait until the flight's SITL ports are free; what is still busy after wait_s."""
    ports = ([("udp", 14540), ("udp", 14550), ("udp", 19410), ("udp", 18570), ("udp", 14580)]
             if spec.startswith("px4") else [("tcp", 5760), ("tcp", 5762), ("tcp", 5763), ("udp", 5501)])
    end = time.time() + wait_s
    while True:
        busy = [f"{p}/{n}" for p, n in ports if fk.port_busy(p, n)]
        if not busy or time.time() > end:
            return busy
        time.sleep(2.0)


def run_flight(cmd: list[str], timeout_s: float) -> None:
    """The flight in its own process group: on timeout SIGINT (its finally stops what it started), then SIGKILL."""
    p = subprocess.Popen(cmd, cwd=ROOT, start_new_session=True)
    try:
        p.wait(timeout_s)
    except subprocess.TimeoutExpired:
        print(f"timed out after {timeout_s:g} s: SIGINT", flush=True)
        p.send_signal(signal.SIGINT)
        try:
            p.wait(40)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)


def enrich_px4(r: dict[str, Any]) -> None:
    """A PX4 result flown before the height and real-time fields: them from its truth.csv and poslog.csv
    (the window OFFBOARD .. the last truth sample, a second or two past the flight's end)."""
    import csv

    import px4_flight
    out = Path(r["out"])
    up: list[tuple[float, float]] = []
    boot: list[tuple[float, float]] = []
    _, modes = px4_flight.read_poslog(out / "poslog.csv", up, boot)
    t0 = next((t for t, m, _ in modes if m == "OFFBOARD"), None)
    with open(out / "truth.csv") as f:
        rows = [(float(x["wall"]), float(x["alt_m"])) for x in csv.DictReader(f)]
    if not rows:
        return
    t1 = rows[-1][0]
    r["true_height_m"] = fk.height_stats([(t, a - rows[0][1]) for t, a in rows], t0, t1)
    r["est_height_local_m"] = fk.height_stats(up, t0, t1)
    r["realtime"] = fk.realtime_factor(boot, t0, t1)
    r["enriched_by_from_json"] = "true/est height, realtime: window OFFBOARD .. last truth sample"


def enrich_truth_times(r: dict[str, Any]) -> None:
    """truth_times (again) from the flight's truth.csv, measured from OFFBOARD (PX4's
    poslog.csv) / the engagement (the service's log) / the first sample (BendyRuler, hovering still until its
    target)."""
    import csv

    import px4_flight
    out = Path(r["out"])
    if not (out / "truth.csv").exists():
        return
    with open(out / "truth.csv") as f:
        track = [(float(x["wall"]), float(x["east"]), float(x["north"])) for x in csv.DictReader(f)]
    t_from = None
    if r["autopilot"] == "px4":
        _, modes = px4_flight.read_poslog(out / "poslog.csv")
        t_from = next((t for t, m, _ in modes if m == "OFFBOARD"), None)
    elif (out / "service.log").exists():
        with open(out / "service.log") as f:
            t_from = next((float(ln.split()[0]) for ln in f if "-> engaged" in ln), None)
    r.setdefault("metrics", {}).update(fk.truth_times(track, tuple(r["goal"]), t_from),
                                       t_truth_from="OFFBOARD" if r["autopilot"] == "px4" else
                                       "engaged" if t_from is not None else "the first sample")
    tag = (r.get("enriched_by_from_json") or "").replace("; t_truth_s", "").replace("t_truth_s", "")
    r["enriched_by_from_json"] = tag or None


def repeats_for(spec: str, default: int, overrides: dict[str, int]) -> int:
    ap, mode, _ = spec.split(":")
    return overrides.get(spec, overrides.get(f"{ap}:{mode}", overrides.get(mode, default)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--flights", nargs="+", default=CAMPAIGN, metavar="AP:MODE:COURSE")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--repeats-of", nargs="+", default=[], metavar="MODE=N",
                    help="per mode, AP:MODE or AP:MODE:COURSE: that many repeats instead of --repeats")
    ap.add_argument("--first-repeat", type=int, default=1, help="the first repeat's number (reruns)")
    ap.add_argument("--merge", action="store_true",
                    help="keep --json's other rows: a (flight, repeat) flown now replaces its old row")
    ap.add_argument("--out-root", type=Path, default=None, help="default out/real_sitl/<time>")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "real-sitl-latest.json")
    ap.add_argument("--md", type=Path, default=ROOT / "bench" / "real-sitl-latest.md")
    ap.add_argument("--timeout-s", type=float, default=480.0, help="per flight, then the flight is stopped")
    ap.add_argument("--retries", type=int, default=1,
                    help="a flight with no result or a SITL fault (result.json's sitl_fault) is flown again, up to "
                         "this many times; the discarded attempts are listed in its row")
    ap.add_argument("--from-json", action="store_true",
                    help="fly nothing: rebuild --json's rows, summary and --md from the results it holds")
    ap.add_argument("--pin-service", nargs="?", const="", default=None, metavar="SRC",
                    help="fly one commit throughout: `git archive HEAD companion` into OUT_ROOT/service-src, run by "
                         "every flight (COMPANION_SRC), so commits others make meanwhile do not change the service; "
                         "SRC: an earlier run's service-src to fly again (reruns)")
    a = ap.parse_args()
    overrides = {k: int(v) for k, v in (x.split("=", 1) for x in a.repeats_of)}
    if a.from_json:
        data = json.loads(a.json.read_text())
        for r in data["results"]:
            if r and r["autopilot"] == "px4" and "ground_touches" not in (r.get("true_height_m") or {}):
                enrich_px4(r)
            if r:
                enrich_truth_times(r)          # always: one definition, whichever rig version flew it
            if r and r["autopilot"] == "px4" and "sitl_fault" not in r:
                r["sitl_fault"] = sorted({t.split(": ", 1)[-1].strip() for t in r.get("px4_statustext", [])
                                          if "No valid data from" in t or "Battery unhealthy" in t}) or None
        data["rows"] = [{**row(o["flight"], o["repeat"], r, o["wall_s"], Path(o.get("out", ""))),
                         "discarded": o.get("discarded", [])}
                        for o, r in zip(data["rows"], data["results"], strict=True)]
        data["summary"] = summarise(data["rows"])
        a.json.write_text(json.dumps(data, indent=2) + "\n")
        a.md.write_text(markdown(data))
        print(f"rebuilt {a.json} and {a.md}")
        return
    started = time.strftime("%Y-%m-%d %H:%M:%S")
    root = (a.out_root or ROOT / "out" / "real_sitl" / time.strftime("%Y%m%d-%H%M%S")).resolve()
    old: dict[str, Any] = json.loads(a.json.read_text()) if a.merge and a.json.exists() else {}
    if a.pin_service:
        src = Path(a.pin_service).resolve()
        if not (src / "COMMIT").exists():
            raise SystemExit(f"{src}: no COMMIT (not a --pin-service copy)")
        os.environ["COMPANION_SRC"] = str(src)
        print(f"service pinned at {(src / 'COMMIT').read_text().strip()} in {src}", flush=True)
    elif a.pin_service is not None:
        src = root / "service-src"
        src.mkdir(parents=True, exist_ok=True)
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
        arch = subprocess.run(["git", "archive", head, "companion"], cwd=ROOT, capture_output=True, check=True)
        subprocess.run(["tar", "-x", "-C", str(src)], input=arch.stdout, check=True)
        (src / "COMMIT").write_text(head + "\n")
        os.environ["COMPANION_SRC"] = str(src)
        print(f"service pinned at {head} in {src}", flush=True)
    rows, cmds, results = [], [], []
    plan = [(rep, spec) for rep in range(a.first_repeat, a.first_repeat + max(
        [a.repeats, *(repeats_for(s, a.repeats, overrides) for s in a.flights)]))
            for spec in a.flights if rep < a.first_repeat + repeats_for(spec, a.repeats, overrides)]
    print(f"{len(plan)} flights into {root}", flush=True)
    for rep, spec in plan:
        out = root / f"{spec.replace(':', '-')}-{rep}"
        cmd = flight_cmd(spec, out)
        cmds.append(shlex.join(cmd))
        busy = ports_free(spec)
        if busy:
            print(f"{spec} #{rep}: ports still busy after 60 s: {busy}", flush=True)
        print(f"[{time.strftime('%H:%M:%S')}] {spec} #{rep}: {shlex.join(cmd)}", flush=True)
        discarded: list[str] = []
        while True:
            t0 = time.time()
            run_flight(cmd, a.timeout_s)
            res_path = out / "result.json"
            r = json.loads(res_path.read_text()) if res_path.exists() else None
            why = "no result.json" if r is None else f"sitl fault: {r['sitl_fault']}" if r.get("sitl_fault") else ""
            if not why or len(discarded) >= a.retries:
                break
            discarded.append(f"{out}: {why}")
            print(f"{spec} #{rep}: {why}; flying it again", flush=True)
            out = root / f"{spec.replace(':', '-')}-{rep}-retry{len(discarded)}"
            cmd = flight_cmd(spec, out)
            cmds.append(shlex.join(cmd))
            ports_free(spec)
        results.append(r)
        rows.append({**row(spec, rep, r, time.time() - t0, out), "discarded": discarded})
        print(json.dumps(rows[-1]), flush=True)
    command = shlex.join([PY, *sys.argv])
    if old:
        now = {(r["flight"], r["repeat"]) for r in rows}
        for o, res in zip(old["rows"], old["results"], strict=True):
            if (o["flight"], o["repeat"]) in now:
                why = ("no result.json" if res is None else f"sitl fault: {res['sitl_fault']}"
                       if res.get("sitl_fault") else "flown again")
                new = next(r for r in rows if (r["flight"], r["repeat"]) == (o["flight"], o["repeat"]))
                new["discarded"] = [*o.get("discarded", []), f"{o.get('out')}: {why} (replaced by a rerun)",
                                    *new.get("discarded", [])]
        keep = [i for i, r in enumerate(old["rows"]) if (r["flight"], r["repeat"]) not in now]
        order = {s: i for i, s in enumerate(CAMPAIGN)}
        merged = sorted([(old["rows"][i], old["results"][i]) for i in keep] + list(zip(rows, results, strict=True)),
                        key=lambda x: (x[0]["repeat"], order.get(x[0]["flight"], 99)))
        rows, results = [m[0] for m in merged], [m[1] for m in merged]
        cmds = old["flight_commands"] + cmds
        commands = [*old.get("commands", [old.get("command", "")]), command]
        started = old["started"]
    else:
        commands = [command]
    data = {"started": started, "finished": time.strftime("%Y-%m-%d %H:%M:%S"), "commands": commands,
            "flight_commands": cmds, "git": fk.git_state(), "rows": rows, "summary": summarise(rows),
            "results": results}
    a.json.write_text(json.dumps(data, indent=2) + "\n")
    a.md.write_text(markdown(data))
    print(f"wrote {a.json} and {a.md}")


if __name__ == "__main__":
    main()
