"""The service's Zenoh side, bounded and non-blocking.

Publishes `companion/<vehicle>/state` at `rate_hz` whatever the service does (planning, holding at the goal,
in a failsafe, not engaged), `{obstacles,setpoint,scores}` at that rate while it plans (JSON), and
`companion/<vehicle>/status` on events (arrival, failsafes). In a fleet (`on_peer` given) the state goes out every
tick with the vehicle's intent (companion.core.wire.PeerState's fields added), and every other vehicle's
`companion/*/state` is read and handed to `on_peer`. Subscribes to `companion/<vehicle>/goal` (JSON
`{"goal_m": [x, y, z]}`, ENU, three numbers (true/false are not), finite, refused beyond `goal_max_dist_m`
from home or outside the optional `goal_box_m`; the service then holds it to min_altitude_m too) and
`companion/<vehicle>/range_image` (companion.core.wire.RangeImage), and with `[perception.depth]` enabled a depth
camera's ROS 2 Image and CameraInfo topics on rmw_zenoh's keys (companion.core.ros2). A liveliness token
`companion/<vehicle>/alive`, declared after the subscribers, says the session is up and hears them: a peer
that sees it knows its own messages reach this service (`wait_for_peers`).
Zenoh's callbacks run on its own threads; they only hand data to the event loop. Sessions get an
explicit loopback config with scouting off (companion.core.wire.zenoh_config).
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.core import ros2
from companion.core.fields import Checked, bounded, checked
from companion.core.state import Obstacles, Setpoint, VehicleState
from companion.core.wire import (
    STATE_KEYS,
    PeerState,
    RangeImage,
    encode_json,
    range_image_key,
    vehicle_of_key,
    zenoh_config,
)

if TYPE_CHECKING:
    from companion.core.camera import Intrinsics
    from companion.core.ros2 import DepthFrame
    from companion.perception.depth import DepthInputConfig
    from companion.service.inbox import ImageInbox
    from companion.service.peers import PeerInbox

ALIVE_KEYS = "companion/*/alive"


def alive_key(vehicle: str) -> str:
    return f"companion/{vehicle}/alive"


def _alive_name(sample: Any) -> str | None:
    """The <vehicle> of a companion/<vehicle>/alive liveliness sample."""
    parts = str(sample.key_expr).split("/")
    return parts[1] if len(parts) == 3 and parts[1] else None


BOX_KEYS = ("x_min", "x_max", "y_min", "y_max", "z_min", "z_max")
LIST_BOX_KEYS = ("x_min", "y_min", "z_min", "x_max", "y_max", "z_max")     # the list form's order
SECURITY_KEYS = ("access_control", "transport/auth/usrpwd")
ENDPOINT_KINDS = ("tcp/", "udp/", "unixsock-stream/")
ENDPOINTS = "must be endpoints like tcp/127.0.0.1:PORT"


def _box_problem(box: tuple[tuple[str, float], ...]) -> str | None:
    """Why goal_box_m is no box (None: it is one): (key, number) pairs of BOX_KEYS, finite, each min below its max."""
    if not all(isinstance(kv, tuple) and len(kv) == 2 and isinstance(kv[0], str) and is_number(kv[1]) for kv in box):
        return (f"must be [x_min, y_min, z_min, x_max, y_max, z_max] (ENU m) or a table of {', '.join(BOX_KEYS)} "
                "= number")
    for k, v in box:
        if k not in BOX_KEYS or not math.isfinite(v):
            return f"has {k}={v!r}: keys are {', '.join(BOX_KEYS)}, values finite m"
    bounds = dict(box)
    for axis in "xyz":
        lo, hi = bounds.get(f"{axis}_min", -math.inf), bounds.get(f"{axis}_max", math.inf)
        if not lo < hi:
            return f"has {axis}_min={lo} not below {axis}_max={hi}"
    return None


def _endpoints(eps: tuple[str, ...]) -> bool:
    return all(isinstance(ep, str) and ep.startswith(ENDPOINT_KINDS) for ep in eps)


@dataclass(frozen=True, slots=True)
class TelemetryConfig(Checked):
    WHERE = "telemetry"

    enabled: bool = False
    rate_hz: float = bounded(10.0, 0, 240, unit="Hz", lo_open=True)
    listen: tuple[str, ...] = checked((), _endpoints, ENDPOINTS)
    connect: tuple[str, ...] = checked(("tcp/127.0.0.1:7447",), _endpoints, ENDPOINTS)
    # a Zenoh goal farther from home (the ENU origin) is refused
    goal_max_dist_m: float = bounded(200.0, 0, 100_000, unit="m", lo_open=True)
    # optional bounds, e.g. { x_min = -20, x_max = 20, z_max = 5 }
    goal_box_m: tuple[tuple[str, float], ...] = checked((), problem=_box_problem)
    # access control and user/password auth from a Zenoh JSON5 file (deploy/)
    zenoh_config_file: str = checked("", lambda f: not f or Path(f).is_file(), "is not a file")


def session_config(cfg: TelemetryConfig) -> Any:
    """The service's Zenoh config: loopback endpoints with scouting off (companion.core.wire.zenoh_config), plus
    the access control and user/password sections of `cfg.zenoh_config_file` when one is given (nothing
    else of that file: endpoints and scouting stay as configured here)."""
    conf = zenoh_config(list(cfg.listen), list(cfg.connect))
    if cfg.zenoh_config_file:
        import zenoh

        try:
            extra = zenoh.Config.from_file(cfg.zenoh_config_file)
            for key in SECURITY_KEYS:
                conf.insert_json5(key, extra.get_json(key))
        except Exception as e:  # zenoh raises its own error type for unreadable or invalid files
            raise ValueError(f"telemetry.zenoh_config_file={cfg.zenoh_config_file!r}: {_short(str(e), 200)}") \
                from None
    return conf


def parse_goal(payload: bytes, cfg: TelemetryConfig | None = None) -> np.ndarray:
    """A goal message: {"goal_m": [x, y, z]} in ENU metres, within cfg's bounds (default ones when None);
    raises ValueError with a one-line message naming what is wrong."""
    cfg = cfg or TelemetryConfig()
    try:
        data = json.loads(payload)
        raw = data["goal_m"]
    except (ValueError, KeyError, TypeError, OverflowError, RecursionError) as e:
        raise ValueError(f"goal payload must be JSON {{\"goal_m\": [x, y, z]}}: {_short(e)}") from None
    if not (isinstance(raw, list) and len(raw) == 3 and all(is_number(v) for v in raw)):
        raise ValueError(f"goal_m must be 3 finite numbers, got {_short(raw)}")    # true/false are no numbers
    try:
        g = np.array([float(v) for v in raw], dtype=np.float64)
    except OverflowError as e:                    # an integer too big for a float
        raise ValueError(f"goal payload must be JSON {{\"goal_m\": [x, y, z]}}: {_short(e)}") from None
    if not np.all(np.isfinite(g)):
        raise ValueError(f"goal_m must be 3 finite numbers, got {_short(raw)}")
    x, y, z = (float(v) for v in g)
    why = bounds_problem(cfg, x, y, z)
    if why is not None:
        raise ValueError(f"goal_m={_short([x, y, z])} {why}")
    return g


def is_number(v: object) -> bool:
    """An int or a float, a bool not (JSON's and TOML's true is no coordinate)."""
    return isinstance(v, int | float) and not isinstance(v, bool)


def bounds_problem(cfg: TelemetryConfig, x: float, y: float, z: float) -> str | None:
    """Why a goal lies outside goal_max_dist_m from the local origin or outside goal_box_m (None: inside);
    every goal, from the config, the command line or Zenoh, is held to these."""
    dist = math.hypot(x, y, z)                    # no overflow (and no RuntimeWarning) even at 1e308
    if dist > cfg.goal_max_dist_m:
        return f"is {dist:.4g} m from home, beyond telemetry.goal_max_dist_m={cfg.goal_max_dist_m:g}"
    for k, bound in cfg.goal_box_m:
        v = {"x": x, "y": y, "z": z}[k[0]]
        if (v < bound) if k.endswith("_min") else (v > bound):
            return f"is outside telemetry.goal_box_m ({k}={bound:g})"
    return None


def box_from_toml(raw: object, where: str) -> tuple[tuple[str, float], ...]:
    """telemetry.goal_box_m from TOML: a table { x_min = -20, z_max = 5 } (any of BOX_KEYS) or the list of all
    six, [x_min, y_min, z_min, x_max, y_max, z_max]; [] for none. Anything else raises ValueError naming it."""
    if isinstance(raw, dict) and all(k in BOX_KEYS and is_number(v) for k, v in raw.items()):
        return tuple((str(k), float(v)) for k, v in raw.items())
    if isinstance(raw, list) and (not raw or (len(raw) == 6 and all(is_number(v) for v in raw))):
        return tuple((k, float(v)) for k, v in zip(LIST_BOX_KEYS, raw, strict=False))
    raise ValueError(f"{where}: telemetry.goal_box_m={_short(raw)} must be [x_min, y_min, z_min, x_max, y_max, "
                     f"z_max] (ENU m) or a table of {', '.join(BOX_KEYS)} = number")


def _short(value: object, limit: int = 80) -> str:
    """A value's repr on one line, cut to `limit` characters (a hostile payload must not flood the log)."""
    text = " ".join(repr(value).split())
    return text if len(text) <= limit else text[:limit] + "..."


class ZenohTelemetry:
    def __init__(self, cfg: TelemetryConfig, vehicle: str, loop: asyncio.AbstractEventLoop,
                 on_goal: Callable[[np.ndarray], None], on_range_image: Callable[[RangeImage], None],
                 on_bad: Callable[[str], None], on_peer: Callable[[str, PeerState], None] | None = None,
                 images: ImageInbox | None = None, peers: PeerInbox | None = None,
                 depth: DepthInputConfig | None = None, on_depth: Callable[[DepthFrame], None] | None = None,
                 on_camera_info: Callable[[Intrinsics], None] | None = None) -> None:
        """`images` given (lockstep), a range image goes there from Zenoh's thread, not to `on_range_image`:
        the MAVLink stream says when it is folded in (companion.service.inbox.ImageInbox); `peers` given
        (lockstep), so do the peers' states (companion.service.peers.PeerInbox), not to `on_peer`. `depth`
        given (enabled), its ROS 2 topics are subscribed to on rmw_zenoh's keys (any type hash): each image,
        decoded on Zenoh's thread, goes to `on_depth` on the loop, each CameraInfo to `on_camera_info` at once
        (it only replaces the intrinsics)."""
        import zenoh

        self.cfg = cfg.validate()
        self.session: Any = zenoh.open(session_config(self.cfg))
        base = f"companion/{vehicle}"
        self._pub = {k: self.session.declare_publisher(f"{base}/{k}")
                     for k in ("obstacles", "setpoint", "scores", "status")}
        # lockstep: a fleet's tick waits for every state, so none may be dropped (the put waits on a full queue)
        self._pub["state"] = self.session.declare_publisher(
            f"{base}/state", congestion_control=zenoh.CongestionControl.BLOCK if peers is not None else None)
        self._last = -math.inf            # the last tick published, and when the next is due
        self._next = -math.inf
        self.skipped = 0                  # samples with a non-finite value
        self.failed = 0                   # puts Zenoh refused (a closed session)

        def goal_cb(sample: Any) -> None:
            try:
                g = parse_goal(bytes(sample.payload.to_bytes()), self.cfg)
            except ValueError as e:
                loop.call_soon_threadsafe(on_bad, str(e))
                return
            loop.call_soon_threadsafe(on_goal, g)

        def image_cb(sample: Any) -> None:
            try:
                img = RangeImage.decode(bytes(sample.payload.to_bytes()))
            except ValueError as e:
                loop.call_soon_threadsafe(on_bad, str(e))
                return
            if images is not None:
                images.put(img)
            else:
                loop.call_soon_threadsafe(on_range_image, img)

        def peer_cb(sample: Any) -> None:
            name = vehicle_of_key(str(sample.key_expr))
            if name is None or name == vehicle or on_peer is None:
                return
            try:
                st = PeerState.decode(bytes(sample.payload.to_bytes()))
            except ValueError as e:
                loop.call_soon_threadsafe(on_bad, f"{name}: {e}")
                return
            if peers is not None:
                peers.put(name, st)
            else:
                loop.call_soon_threadsafe(on_peer, name, st)

        def decoded(decode: Callable[[bytes], Any], what: str, deliver: Callable[[Any], object] | None) -> Any:
            """A subscriber callback: the sample decoded and delivered, or one line for on_bad."""
            def cb(sample: Any) -> None:
                try:
                    value = decode(bytes(sample.payload.to_bytes()))
                except ValueError as e:
                    loop.call_soon_threadsafe(on_bad, f"{what}: {e}")
                    return
                if deliver is not None:
                    deliver(value)
            return cb

        # frames go to the loop; a CameraInfo replaces the intrinsics at once (one reference, replaced whole)
        depth_cb = decoded(ros2.decode_depth_image, "depth image",
                           None if on_depth is None else lambda f: loop.call_soon_threadsafe(on_depth, f))
        info_cb = decoded(ros2.decode_camera_info, "camera info", on_camera_info)

        self.sharing = on_peer is not None
        self._subs = [self.session.declare_subscriber(f"{base}/goal", goal_cb),
                      self.session.declare_subscriber(range_image_key(vehicle), image_cb)]
        if self.sharing:
            self._subs.append(self.session.declare_subscriber(STATE_KEYS, peer_cb))
        if depth is not None and depth.enabled:
            ros2.typestore()              # the ros2 extra, named now if it is missing
            self.depth_keys = (ros2.topic_key(depth.domain_id, depth.image_topic, ros2.IMAGE, "*"),
                               ros2.topic_key(depth.domain_id, depth.info_topic, ros2.CAMERA_INFO, "*"))
            self._subs += [self.session.declare_subscriber(self.depth_keys[0], depth_cb),
                           self.session.declare_subscriber(self.depth_keys[1], info_cb)]
        if peers is not None:         # a peer whose session closes is not waited for (PeerInbox.gone)
            def alive_cb(sample: Any) -> None:
                name = _alive_name(sample)
                if name is not None and name != vehicle:
                    if str(sample.kind).endswith("PUT"):
                        peers.back(name)
                    else:
                        peers.gone(name)
            self._subs.append(self.session.liveliness().declare_subscriber(ALIVE_KEYS, alive_cb))
        self._token = self.session.liveliness().declare_token(alive_key(vehicle))

    def wait_for_peers(self, names: tuple[str, ...], timeout_s: float) -> list[str]:
        """Block (at most timeout_s) until every named vehicle's session is up and hears this one (its
        liveliness token is seen: it was declared after its subscribers, and this session's after its own);
        the names not seen in time, sorted."""
        seen: set[str] = set()
        cond = threading.Condition()

        def alive_cb(sample: Any) -> None:
            name = _alive_name(sample)
            if name is not None and str(sample.kind).endswith("PUT"):
                with cond:
                    seen.add(name)
                    cond.notify_all()

        sub = self.session.liveliness().declare_subscriber(ALIVE_KEYS, alive_cb, history=True)
        try:
            with cond:
                cond.wait_for(lambda: seen.issuperset(names), timeout_s)
                return sorted(set(names) - seen)
        finally:
            sub.undeclare()

    def tick(self, t_s: float, state: VehicleState, obstacles: Obstacles | None, sp: Setpoint | None,
             reason: str) -> None:
        """Publish at most rate_hz, every tick whatever it did: the state always, the obstacles and setpoint
        where it planned (obstacles None: a tick that did not plan). put() hands off to Zenoh's own threads
        and returns at once."""
        period = 1.0 / self.cfg.rate_hz
        if t_s < self._next - 1e-9 and t_s >= self._last:     # on a grid of periods (a clock gone back: now)
            return
        self._next = self._next + period if 0 <= t_s - self._next < period else t_s + period
        self._last = t_s
        if not self.sharing:              # a fleet's state goes out every tick, from share()
            self._put("state", {"t_s": t_s, "pos_m": state.pos_m.tolist(), "vel_mps": state.vel_mps.tolist(),
                                "yaw_rad": state.yaw_rad})
        if obstacles is None:
            return
        self._put("obstacles", {"t_s": t_s, "pos_m": obstacles.pos_m.tolist(), "vel_mps": obstacles.vel_mps.tolist(),
                                "radius_m": obstacles.radius_m.tolist()})
        if sp is not None:
            self._put("setpoint", {"t_s": t_s, "pos_m": sp.pos_m.tolist(), "vel_mps": sp.vel_mps.tolist(),
                                   "reason": reason})
            if sp.scores is not None:
                self._put("scores", {"t_s": t_s, "scores": sp.scores.tolist(), "chosen": sp.index})

    def share(self, state: VehicleState, peer: PeerState) -> None:
        """A fleet's state message, every tick: the usual state fields and the intent others plan around."""
        self._put("state", {**peer.as_dict(), "vel_mps": state.vel_mps.tolist(), "yaw_rad": state.yaw_rad})

    def status(self, text: str) -> None:
        self._put("status", {"status": text})

    def _put(self, key: str, obj: dict[str, Any]) -> None:
        """One sample out; telemetry never stops the tick: a value JSON cannot carry (inf) skips the sample,
        and a session Zenoh has closed (it does on SIGINT, before the service's own shutdown) is counted."""
        try:
            payload = encode_json(obj)
        except ValueError:
            self.skipped += 1
            return
        try:
            self._pub[key].put(payload)
        except Exception:  # zenoh.ZError ("session closed"); zenoh is imported lazily, so its type is not named
            self.failed += 1

    def reached(self) -> int:
        """How many Zenoh routers and peers this session is connected to now (0: what it publishes goes
        nowhere, and no goal or range image can arrive)."""
        info = self.session.info
        return len(list(info.routers_zid())) + len(list(info.peers_zid()))

    def close(self) -> None:
        self.session.close()
