"""Benchmark the service: state message in -> setpoint out over UDP loopback, and tick jitter.

    python bench/benchmarks/service_latency.py [--seconds 20] [--planner apf-cc-3d] [--json FILE]
                                               [--foxglove off|on|both] [--camera off|on|both]
                                               [--camera-hz 30] [--camera-px 106 60] [--rounds 1]

A scripted autopilot (this process) streams HEARTBEAT (PX4, OFFBOARD, armed), a full 72-bin
OBSTACLE_DISTANCE and LOCAL_POSITION_NED at 50 Hz to a real `companion run` in another process;
each setpoint echoes the time_boot_ms of the state it answers, so its latency is measured from the
state's send time to the setpoint's arrival. Jitter: the spread of setpoint inter-arrival times.
`--foxglove on` runs the service with its live view (`--foxglove PORT`) and a client subscribed to every
channel (bench/benchmarks/ws_client.py), counting the messages it receives; `both` alternates off and on,
`--rounds` times, so the two are measured side by side.
`--camera on` also publishes a depth camera as a ROS 2 node on rmw_zenoh does (sensor_msgs/msg/Image 16UC1 and
CameraInfo on realsense-ros's topics, from a Zenoh session listening on loopback that the service connects to,
`[perception.depth]` enabled): `--camera-hz` frames a second of `--camera-px` pixels (the bridge's working size
by default; 848 480 is a D435's full image), a wall 4 m ahead with a doorway and stereo's missing pixels. The
service's own count of frames folded in (its closing log line) says they reached the planner.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import select
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M


def _free(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _watch(port: int, stop: threading.Event, got: list[int]) -> None:
    """A Foxglove client subscribed to every channel until stop, counting the messages (got[0])."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))       # ws_client.py beside this file
    from ws_client import FoxgloveClient

    try:
        client = FoxgloveClient.when_up(port)
    except OSError:
        return                                                     # the service never served: 0 messages
    client.subscribe_all()
    while not stop.is_set():
        got[0] += client.count_messages(0.5)
    client.close()


def _depth_scene(width_px: int, height_px: int) -> np.ndarray:
    """A 16UC1 depth image (mm): a wall 4 m ahead with a doorway 1 m wide, a tenth of the pixels missing."""
    rng = np.random.default_rng(1)
    depth = np.full((height_px, width_px), 4000, dtype=np.uint16)
    u0, u1 = int(width_px * 0.42), int(width_px * 0.58)
    depth[:, u0:u1] = 0                                        # the doorway: nothing within range
    depth[rng.uniform(size=depth.shape) < 0.1] = 0             # stereo's holes
    return depth


def _camera(port: int, hz: float, size: tuple[int, int], stop: threading.Event, sent: list[int]) -> None:
    """Publish depth frames at hz on a Zenoh session listening on 127.0.0.1:port until stop (sent[0] frames)."""
    import zenoh

    from companion.core import ros2
    from companion.core.camera import Intrinsics
    from companion.core.wire import zenoh_config
    from companion.perception.depth import DepthInputConfig

    cfg = DepthInputConfig()
    intr = Intrinsics.from_fov(size[0], size[1], 87.0, 58.0)
    depth = _depth_scene(*size)
    session = zenoh.open(zenoh_config([f"tcp/127.0.0.1:{port}"], []))
    pubs = {k: session.declare_publisher(ros2.topic_key(0, topic, kind)) for k, topic, kind in
            (("image", cfg.image_topic, ros2.IMAGE), ("info", cfg.info_topic, ros2.CAMERA_INFO))}
    gid = {"image": bytes(range(16)), "info": bytes(range(16, 32))}
    next_t = time.monotonic()
    try:
        while not stop.is_set():
            now_ns = time.time_ns()
            sent[0] += 1
            for k, payload in (("info", ros2.encode_camera_info(now_ns, "camera_depth_optical_frame", intr)),
                               ("image", ros2.encode_depth_image(now_ns, "camera_depth_optical_frame", depth))):
                pubs[k].put(payload, attachment=ros2.attachment(sent[0], time.time_ns(), gid[k]))
            next_t += 1.0 / hz
            stop.wait(max(0.0, next_t - time.monotonic()))
    finally:
        session.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--planner", default="apf-cc-3d")
    ap.add_argument("--json")
    ap.add_argument("--foxglove", choices=("off", "on", "both"), default="off")
    ap.add_argument("--camera", choices=("off", "on", "both"), default="off")
    ap.add_argument("--camera-hz", type=float, default=30.0)
    ap.add_argument("--camera-px", type=int, nargs=2, default=[106, 60], metavar=("WIDTH", "HEIGHT"))
    ap.add_argument("--rounds", type=int, default=1)
    args = ap.parse_args()
    each = {"off": [False], "on": [True], "both": [False, True]}
    modes = [(live, cam) for live in each[args.foxglove] for cam in each[args.camera]] * args.rounds
    results = [measure(args.seconds, args.planner, live, args.camera_hz if cam else 0.0, tuple(args.camera_px))
               for live, cam in modes]
    for res in results:
        print(f"--- live view {'on' if res['foxglove'] else 'off'}, camera "
              f"{str(res['camera_hz']) + ' Hz' if res['camera_hz'] else 'off'}")
        for key, v in res.items():
            print(f"{key:>22}: {v:.1f}" if isinstance(v, float) and math.isfinite(v) else f"{key:>22}: {v}")
    if args.json:
        Path(args.json).write_text(json.dumps(results if len(results) > 1 else results[0], indent=1) + "\n")


def measure(seconds: float, planner: str, live: bool, camera_hz: float = 0.0,
            camera_px: tuple[int, ...] = (106, 60)) -> dict[str, object]:
    """One run of the service against the scripted autopilot (and camera_hz > 0: the depth camera on Zenoh);
    its latency and jitter figures."""
    port = _free(socket.SOCK_DGRAM)
    fox = _free(socket.SOCK_STREAM) if live else 0
    zport = _free(socket.SOCK_STREAM) if camera_hz else 0
    work = Path(tempfile.mkdtemp(prefix="companion-latency-"))
    camera_toml = (f'[telemetry]\nenabled = true\nconnect = ["tcp/127.0.0.1:{zport}"]\n'
                   '[perception.depth]\nenabled = true\n') if camera_hz else ""
    (work / "svc.toml").write_text(
        f'goal_m = [0.0, 30.0, 1.0]\n[mavlink]\nurl = "udpin:127.0.0.1:{port}"\n'
        f'[planner]\nname = "{planner}"\n[log]\npath = "{work}/flight.jsonl"\nfoxglove_port = {fox}\n'
        + camera_toml)
    stop, got, frames = threading.Event(), [0], [0]
    watcher = threading.Thread(target=_watch, args=(fox, stop, got), daemon=True) if live else None
    camera = threading.Thread(target=_camera, args=(zport, camera_hz, camera_px, stop, frames), daemon=True) \
        if camera_hz else None
    if camera is not None:
        camera.start()
    svc_log = (work / "service.log").open("w")
    svc = subprocess.Popen([sys.executable, "-m", "companion", "run", "--config", str(work / "svc.toml")],
                           stdout=subprocess.DEVNULL, stderr=svc_log)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.001)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    rng = np.random.default_rng(0)
    dist = np.where(rng.uniform(size=72) < 0.5, rng.integers(100, 3900, 72), 4001).astype(int).tolist()
    sent: dict[int, float] = {}
    lat: list[float] = []
    arrivals: list[float] = []
    t0 = time.monotonic()
    next_t = t0
    k = 0
    if watcher is not None:
        watcher.start()
    try:
        # the service answers once it has started; states sent before that simply go unanswered
        t0 = next_t = time.monotonic()
        while time.monotonic() - t0 < seconds:
            now = time.monotonic()
            if now >= next_t:
                k += 1
                ms = k * 20
                if k % 50 == 1:
                    hb = mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4)
                    sock.sendto(hb.pack(mav), ("127.0.0.1", port))
                sock.sendto(mav.obstacle_distance_encode(ms * 1000, 0, dist, 5, 10, 4000, 5.0, 0.0,
                                                         M.MAV_FRAME_BODY_FRD).pack(mav), ("127.0.0.1", port))
                y = 0.01 * k
                sent[ms] = time.monotonic()
                level = mav.attitude_quaternion_encode(ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                sock.sendto(level.pack(mav), ("127.0.0.1", port))
                state = mav.local_position_ned_encode(ms, y, 0.0, -1.0, 0.4, 0.0, 0.0)
                sock.sendto(state.pack(mav), ("127.0.0.1", port))
                next_t += 0.02
            ready, _, _ = select.select([sock], [], [], max(0.0, next_t - time.monotonic()))
            if not ready:
                continue
            try:
                data = sock.recv(2048)
            except (TimeoutError, BlockingIOError):
                continue
            t_rx = time.monotonic()
            for m in mav.parse_buffer(data) or []:
                if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and m.time_boot_ms in sent:
                    lat.append((t_rx - sent.pop(m.time_boot_ms)) * 1e6)
                    arrivals.append(t_rx)
    finally:
        stop.set()
        if watcher is not None:
            watcher.join(5)
        svc.terminate()
        svc.wait(10)
        if camera is not None:
            camera.join(5)
        svc_log.close()
    said = re.search(r"range input folded in: (.*); dropped: (.*)", (work / "service.log").read_text(errors="replace"))
    folded, dropped = (re.search(r"'depth_image': (\d+)", part) if said else None for part in
                       (said.group(1) if said else "", said.group(2) if said else ""))
    lat_a = np.array(lat[25:])                 # skip the first half second (engagement, warm-up)
    gaps = np.diff(np.array(arrivals[25:])) * 1e3
    return {"planner": planner, "foxglove": live, "foxglove_messages": got[0],
            "camera_hz": camera_hz, "camera_px": list(camera_px) if camera_hz else None,
            "camera_frames_sent": frames[0], "camera_frames_folded": int(folded.group(1)) if folded else 0,
            "camera_frames_dropped": int(dropped.group(1)) if dropped else 0, "states_sent": k,
            "setpoints_matched": len(lat),
            "latency_us_p50": float(np.percentile(lat_a, 50)), "latency_us_p99": float(np.percentile(lat_a, 99)),
            "tick_period_ms_p50": float(np.percentile(gaps, 50)),
            "tick_jitter_ms_p99": float(np.percentile(np.abs(gaps - 20.0), 99))}


if __name__ == "__main__":
    main()
