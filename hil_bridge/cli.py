"""`hil-bridge`: the simulated PX4-style vehicle over MAVLink (UDP 14540 offboard, 14550 ground station)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from dataclasses import replace

from companion import __version__
from companion.core.extras import DIST, MissingExtra, require
from companion.world.scenario import ScenarioError, fleet_names, scenario_names
from hil_bridge.config import BridgeConfig, ConfigError, load_config
from hil_bridge.ports import PORT_OPTIONS, add_port_options, check_free, with_ports


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hil-bridge", description=__doc__)
    ap.add_argument("--version", action="version", version=f"hil-bridge {__version__} ({DIST})")
    ap.add_argument("--scenario", help=f"one of {', '.join(scenario_names())}, or a fleet scenario (several "
                    f"vehicles, each on PX4 SITL instance i's ports: {', '.join(fleet_names())}, circle-swap-N), "
                    "or a .toml path")
    ap.add_argument("--seed", type=int, help="seed for generated scenarios")
    ap.add_argument("--lockstep", action="store_true", default=None,
                    help="advance simulated time only as fast as the offboard client keeps up")
    ap.add_argument("--gui", action="store_true", default=None, help="PyBullet GUI (needs a display)")
    ap.add_argument("--config", help="bridge TOML config")
    ap.add_argument("--realtime-factor", "--speed", dest="speed", type=float, metavar="X",
                    help="outside lockstep: simulated seconds per wall-clock second (default 1; config field "
                         "speed); --speed is the older name")
    ap.add_argument("--airframe", help="airframe preset (default ardrone2-indoor)")
    ap.add_argument("--autopilot-profile", metavar="NAME", help="the emulated autopilot's position loops and "
                    "parameters: px4 (the default), ardupilot, ardrone, or a profile .toml ([autopilot] profile)")
    ap.add_argument("--ground-truth", help="per-step ground-truth CSV (default out/ground_truth.csv)")
    ap.add_argument("--duration", type=float, dest="duration_s", help="stop after this much simulated time (s)")
    ap.add_argument("--ground-truth-max-mb", type=float, help="the ground-truth CSV's size cap (MB, default 50): "
                    "at the cap it is renamed FILE.1 (replacing the previous one) and a new FILE begins")
    ap.add_argument("--depth-camera", action="store_true", default=None,
                    help="fly the forward depth camera ([depth] enabled): ROS 2 Image and CameraInfo on Zenoh as "
                         "rmw_zenoh carries them (the ros2 extra); turns Zenoh on ([zenoh] enabled)")
    ap.add_argument("--depth-hz", type=float, metavar="HZ", help="the depth camera's frame rate (default 30; "
                    "[depth] rate_hz)")
    add_port_options(ap)
    return ap


def config_from_args(args: argparse.Namespace) -> BridgeConfig:
    """The config file (or defaults), the flags over it, and the links moved to the ports asked for."""
    overrides = {k: v for k, v in vars(args).items() if k != "config" and k not in PORT_OPTIONS}
    cfg = load_config(args.config, **overrides)
    return replace(cfg, links=with_ports(cfg.links, args.instance, args.offboard_port, args.gcs_port)).validate()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:                                        # --help and --version work without the [sim] extra
        require("hil-bridge", "sim")
        if args.depth_camera:
            require("hil-bridge --depth-camera", "ros2")
    except MissingExtra as e:
        print(f"hil-bridge: error: {e}", file=sys.stderr)
        return 2
    try:
        cfg = config_from_args(args)
        check_free(cfg.links)
        from hil_bridge.bridge import Bridge

        bridge = Bridge.create(cfg)
    except (ConfigError, ScenarioError, ValueError, MissingExtra) as e:
        print(f"hil-bridge: error: {e}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def _stop(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    links = ", ".join(f"{lk.name} {lk.host}:{lk.local_port}->{lk.remote_port}" for lk in cfg.links)
    print(f"hil-bridge: {cfg.scenario} on {cfg.airframe} ({cfg.autopilot.profile} autopilot), "
          f"{'lockstep' if cfg.lockstep else 'real time'}; "
          f"MAVLink {links}", flush=True)
    wall0 = time.monotonic()
    try:
        bridge.run(stop)
    finally:
        wall = time.monotonic() - wall0
        sim = bridge.clock.t_s
        bridge.close()
        print(f"hil-bridge: stopped at t={sim:.2f} s after {wall:.2f} s wall "
              f"({sim / wall if wall > 0 else 0:.1f}x real time)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
