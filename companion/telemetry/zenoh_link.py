"""The service's Zenoh side, bounded and non-blocking.

Publishes `companion/<vehicle>/{state,obstacles,setpoint,scores}` at most `rate_hz` (JSON) and
`companion/<vehicle>/status` on events (arrival); subscribes to `companion/<vehicle>/goal` (JSON
`{"goal_m": [x, y, z]}`, ENU) and `companion/<vehicle>/range_image` (companion.wire.RangeImage).
Zenoh's callbacks run on its own threads; they only hand data to the event loop. Sessions get an
explicit loopback config with scouting off (companion.wire.zenoh_config).
"""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.state import Obstacles, Setpoint, VehicleState
from companion.wire import RangeImage, encode_json, range_image_key, zenoh_config


@dataclass(frozen=True, slots=True)
class TelemetryConfig:
    enabled: bool = False
    rate_hz: float = 10.0
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)

    def validate(self) -> TelemetryConfig:
        if not (math.isfinite(self.rate_hz) and 0 < self.rate_hz <= 240):
            raise ValueError(f"telemetry.rate_hz={self.rate_hz!r} must be in (0, 240]")
        for ep in (*self.listen, *self.connect):
            if not ep.startswith(("tcp/", "udp/", "unixsock-stream/")):
                raise ValueError(f"telemetry endpoint {ep!r} must look like tcp/127.0.0.1:PORT")
        return self


def parse_goal(payload: bytes) -> np.ndarray:
    """A goal message: {"goal_m": [x, y, z]} in ENU metres; raises ValueError naming what is wrong."""
    try:
        data = json.loads(payload)
        g = np.array(data["goal_m"], dtype=np.float64)
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"goal payload must be JSON {{\"goal_m\": [x, y, z]}}: {e}") from None
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ValueError(f"goal_m must be 3 finite numbers, got {data.get('goal_m')!r}")
    return g


class ZenohTelemetry:
    def __init__(self, cfg: TelemetryConfig, vehicle: str, loop: asyncio.AbstractEventLoop,
                 on_goal: Callable[[np.ndarray], None], on_range_image: Callable[[RangeImage], None],
                 on_bad: Callable[[str], None]) -> None:
        import zenoh

        self.cfg = cfg.validate()
        self.session: Any = zenoh.open(zenoh_config(list(cfg.listen), list(cfg.connect)))
        base = f"companion/{vehicle}"
        self._pub = {k: self.session.declare_publisher(f"{base}/{k}")
                     for k in ("state", "obstacles", "setpoint", "scores", "status")}
        self._last = -math.inf

        def goal_cb(sample: Any) -> None:
            try:
                g = parse_goal(bytes(sample.payload.to_bytes()))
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
            loop.call_soon_threadsafe(on_range_image, img)

        self._subs = [self.session.declare_subscriber(f"{base}/goal", goal_cb),
                      self.session.declare_subscriber(range_image_key(vehicle), image_cb)]

    def tick(self, t_s: float, state: VehicleState, obstacles: Obstacles, sp: Setpoint | None, reason: str) -> None:
        """Publish at most rate_hz; put() hands off to Zenoh's own threads and returns at once."""
        if t_s - self._last < 1.0 / self.cfg.rate_hz:
            return
        self._last = t_s
        self._pub["state"].put(encode_json({"t_s": t_s, "pos_m": state.pos_m.tolist(),
                                            "vel_mps": state.vel_mps.tolist(), "yaw_rad": state.yaw_rad}))
        self._pub["obstacles"].put(encode_json({"t_s": t_s, "pos_m": obstacles.pos_m.tolist(),
                                                "vel_mps": obstacles.vel_mps.tolist(),
                                                "radius_m": obstacles.radius_m.tolist()}))
        if sp is not None:
            self._pub["setpoint"].put(encode_json({"t_s": t_s, "pos_m": sp.pos_m.tolist(),
                                                   "vel_mps": sp.vel_mps.tolist(), "reason": reason}))
            if sp.scores is not None:
                self._pub["scores"].put(encode_json({"t_s": t_s, "scores": sp.scores.tolist(), "chosen": sp.index}))

    def status(self, text: str) -> None:
        self._pub["status"].put(encode_json({"status": text}))

    def close(self) -> None:
        self.session.close()
