"""`companion run`: the service on its link, or `--check` its config and planner without one."""

from __future__ import annotations

import argparse
from typing import Any

from companion import __version__
from companion.planning import planner_choices


def _cmd_run(args: argparse.Namespace) -> int:
    import asyncio
    import logging
    import signal

    from companion.config import load_service_config
    from companion.core.compat import run_on
    from companion.service import Service
    from companion.service.journal import setup_logging

    overrides: dict[str, Any] = {"goal_m": tuple(args.goal) if args.goal else None, "lockstep": args.lockstep}
    if args.url:
        overrides["mavlink.url"] = args.url
    if args.planner:
        overrides["planner.name"] = args.planner
    if args.auto_engage:
        overrides["engage.auto"] = True
    if args.foxglove is not None:
        overrides["log.foxglove_port"] = args.foxglove
    cfg = load_service_config(args.config, **overrides)
    if args.check:                       # every check the run makes and its planner (a gnn model), without a link
        from companion.config import check_for_run
        from companion.planning import make_planner, resolve_planner

        setup_logging(logging.WARNING)   # what the run would warn about (a key file others can read)
        check_for_run(cfg)
        p = cfg.planner
        make_planner(resolve_planner(p.name, 2), p.preset or None, dict(p.params) or None, p.model or None,
                     p.grid or None)
        print(f"config OK: {cfg.vehicle} on {cfg.mavlink.url}, planner {_planner_said(p.name)}, log {cfg.log.path}")
        return 0
    setup_logging(logging.INFO)          # journald's format under systemd, timestamps on a terminal

    async def main() -> None:
        svc = await Service.create(cfg)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        logging.getLogger("companion").info("%s on %s, planner %s%s (version %s)", cfg.vehicle, cfg.mavlink.url,
                                            _planner_said(cfg.planner.name), ", lockstep" if cfg.lockstep else "",
                                            __version__)
        await svc.run(stop)

    run_on(main(), Service.loop_factory(cfg))
    return 0


def _planner_said(name: str) -> str:
    """The planner as the service will fly it: `auto` named with what it starts as and may become."""
    from companion.planning import AUTO, BY_DATA

    return f"{BY_DATA[2]} (auto: {BY_DATA[3]} once 3-D range data is heard)" if name == AUTO else name


def add_run(sub: Any) -> None:
    from companion.config import PlannerConfig

    ru = sub.add_parser("run", help="the companion service (MAVLink, planner, failsafes)")
    ru.add_argument("--config", help="service TOML (example: deploy/companion.toml)")
    ru.add_argument("--url", help="MAVLink URL, e.g. udpin:127.0.0.1:14540, tcp:127.0.0.1:5760, /dev/ttyAMA0:921600")
    ru.add_argument("--goal", type=float, nargs=3, metavar=("X", "Y", "Z"),
                    help="goal: x east and y north of the autopilot's local origin (m), z above home (goal_frame)")
    ru.add_argument("--planner", choices=planner_choices(), help="override the config's planner.name (default "
                    f"{PlannerConfig().name}: apf-cc on planar range data, apf-cc-3d once 3-D data is heard)")
    ru.add_argument("--lockstep", action="store_true", default=None, help="SITL: tick on each state message")
    ru.add_argument("--auto-engage", action="store_true", help="SITL: arm, take off and switch mode ourselves")
    ru.add_argument("--check", action="store_true", help="validate the config and load its planner, then exit")
    ru.add_argument("--foxglove", type=int, metavar="PORT", help="serve the flight live to Foxglove on this port "
                    "(log.foxglove_port; on log.foxglove_host, 127.0.0.1 by default; the review extra)")
    ru.set_defaults(func=_cmd_run)
