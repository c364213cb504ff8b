"""A flight as Foxglove sees it: flight-log records turned into Foxglove's well-known messages (foxglove-sdk),
written to an MCAP file (`companion replay LOG --mcap OUT`, or while flying with `[log] mcap = true`) or served
live to Foxglove over its WebSocket protocol (`companion run --foxglove PORT`, `[log] foxglove_port`).

Channels, all in the `world` frame (ENU about the autopilot's local origin, as the flight log):
- /vehicle/pose (PoseInFrame) and /tf (FrameTransform world -> base_link): where the vehicle was, its yaw;
- /vehicle/path (SceneUpdate): the path flown so far, a line strip redrawn every PATH_EVERY records;
- /obstacles (SceneUpdate): each tracked obstacle as a cylinder (its radius and half-height; a planar
  track, with no height, as a column) and an arrow for its velocity;
- /setpoint (SceneUpdate): what was sent: the position target as a sphere, the velocity as an arrow;
- /planner/direction (SceneUpdate): the planner's chosen direction from the vehicle;
- /goal (SceneUpdate): the goal as a sphere;
- /events (Log): each change of the tick's reason (ok, a failsafe, arrived, not engaged).
Message times are the records' t_s (the service's clock: seconds since it started, or the vehicle's time in
lockstep), so a flight opens at the start of the timeline.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, TypeGuard

from companion.core.extras import require
from companion.core.jsonl import records

WORLD, BODY = "world", "base_link"
PATH_EVERY = 10           # the path's line is redrawn every this many records (a long flight stays light)
COLUMN_HALF_M = 5.0       # a track with no height (a planar scan's) is drawn this tall either side of the vehicle


def _ns(t_s: float) -> int:
    return max(0, round(t_s * 1e9))


def _yaw_quat(fm: Any, yaw_rad: float) -> Any:
    """The orientation of a body yawed yaw_rad about world z (ENU: counter-clockwise from east)."""
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(yaw_rad / 2.0), w=math.cos(yaw_rad / 2.0))


def turn_onto(d: list[float]) -> tuple[float, float, float, float] | None:
    """The unit quaternion (x, y, z, w) that turns +x onto the direction d (None for a zero or non-finite d):
    q = (e_x x d, 1 + e_x . d), normalised; half a turn about z for d = -x."""
    n = math.sqrt(sum(x * x for x in d))
    if not math.isfinite(n) or n < 1e-9:
        return None
    x, y, z = (v / n for v in d)
    if x >= 0:
        w, qy, qz = 1.0 + x, -z, y
    else:
        # 1 + x without cancellation where d is nearly -x: (1 - x^2) / (1 - x) = (y^2 + z^2) / (1 - x), with
        # the whole quaternion divided by s = max(|y|, |z|) first: a near -x direction's parts can be so small
        # (subnormal) that their squares underflow and their quotients lose digits
        s = max(abs(y), abs(z))
        if s == 0.0:
            return 0.0, 0.0, 1.0, 0.0
        ys, zs = y / s, z / s
        w, qy, qz = s * (ys * ys + zs * zs) / (1.0 - x), -zs, ys
    m = math.hypot(w, qy, qz)
    return 0.0, qy / m, qz / m, w / m


def _along(fm: Any, d: list[float]) -> Any | None:
    """turn_onto(d) as a Foxglove Quaternion."""
    q = turn_onto(d)
    return None if q is None else fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])


def _finite(v: Any) -> TypeGuard[list[float]]:
    """Three finite numbers (a logged position or velocity)."""
    return isinstance(v, list) and len(v) == 3 and all(isinstance(x, int | float) and math.isfinite(x) for x in v)


class FlightScene:
    """The channels of one flight and what each record adds to them (foxglove-sdk; the `review` extra).

    `context`: the foxglove Context the channels log to (an MCAP writer opened on it receives them)."""

    def __init__(self, context: Any) -> None:
        require("the Foxglove view of a flight", "review")
        import foxglove.channels as fc
        import foxglove.messages as fm

        self.fm = fm
        self.pose = fc.PoseInFrameChannel("/vehicle/pose", context=context)
        self.tf = fc.FrameTransformChannel("/tf", context=context)
        self.path_ch = fc.SceneUpdateChannel("/vehicle/path", context=context)
        self.obstacles = fc.SceneUpdateChannel("/obstacles", context=context)
        self.setpoint = fc.SceneUpdateChannel("/setpoint", context=context)
        self.plan = fc.SceneUpdateChannel("/planner/direction", context=context)
        self.goal = fc.SceneUpdateChannel("/goal", context=context)
        self.events = fc.LogChannel("/events", context=context)
        self._path: list[Any] = []
        self._reason: str | None = None
        self._goal: list[float] | None = None
        self.records = 0

    def add(self, rec: dict[str, Any]) -> None:
        """One flight-log record's messages (a record without a state, or with non-finite numbers where a
        message needs them, adds what it can)."""
        t = rec.get("t_s")
        state = rec.get("state")
        if not isinstance(t, int | float) or not math.isfinite(t) or not isinstance(state, dict):
            return
        fm, ns = self.fm, _ns(float(t))
        stamp = fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)
        self.records += 1
        pos, yaw = state.get("pos_m"), state.get("yaw_rad")
        if _finite(pos):
            yaw = float(yaw) if isinstance(yaw, int | float) and math.isfinite(yaw) else 0.0
            here = fm.Vector3(x=pos[0], y=pos[1], z=pos[2])
            q = _yaw_quat(fm, yaw)
            self.pose.log(fm.PoseInFrame(timestamp=stamp, frame_id=WORLD, pose=fm.Pose(position=here, orientation=q)),
                          log_time=ns)
            self.tf.log(fm.FrameTransform(timestamp=stamp, parent_frame_id=WORLD, child_frame_id=BODY,
                                          translation=here, rotation=q), log_time=ns)
            self._path.append(fm.Point3(x=pos[0], y=pos[1], z=pos[2]))
            if self.records % PATH_EVERY == 1:
                line = fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=0.03, points=self._path,
                                        color=fm.Color(r=0.1, g=0.7, b=0.2, a=1.0))
                self.path_ch.log(fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id="path",
                                                                         lines=[line])]), log_time=ns)
            self._direction(rec, pos, stamp, ns)
        self._obstacles(rec.get("obstacles"), pos if _finite(pos) else None, stamp, ns)
        self._sent(rec.get("sent"), stamp, ns)
        goal = rec.get("goal_m")
        if _finite(goal) and goal != self._goal:
            self._goal = goal
            ball = fm.SpherePrimitive(pose=fm.Pose(position=fm.Vector3(x=goal[0], y=goal[1], z=goal[2]),
                                                   orientation=fm.Quaternion(w=1.0)),
                                      size=fm.Vector3(x=0.3, y=0.3, z=0.3), color=fm.Color(r=0.9, g=0.1, b=0.1, a=0.9))
            self.goal.log(fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id="goal",
                                                                  spheres=[ball])]), log_time=ns)
        reason = rec.get("reason")
        if isinstance(reason, str) and reason != self._reason:
            level = fm.LogLevel.Info if reason in ("ok", "arrived", "not_engaged") else fm.LogLevel.Warning
            self.events.log(fm.Log(timestamp=stamp, level=level, message=f"{self._reason or 'start'} -> {reason}",
                                   name="companion"), log_time=ns)
            self._reason = reason

    def _direction(self, rec: dict[str, Any], pos: list[float], stamp: Any, ns: int) -> None:
        sp = rec.get("setpoint")
        d = sp.get("dir") if isinstance(sp, dict) else None
        q = _along(self.fm, d) if _finite(d) else None
        if q is None:
            return
        fm = self.fm
        arrow = fm.ArrowPrimitive(pose=fm.Pose(position=fm.Vector3(x=pos[0], y=pos[1], z=pos[2]), orientation=q),
                                  shaft_length=0.6, shaft_diameter=0.04, head_length=0.15, head_diameter=0.1,
                                  color=fm.Color(r=1.0, g=0.6, b=0.0, a=1.0))
        self.plan.log(fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id="direction",
                                                              arrows=[arrow])]), log_time=ns)

    def _obstacles(self, ob: Any, here: list[float] | None, stamp: Any, ns: int) -> None:
        if not isinstance(ob, dict):
            return
        fm = self.fm
        cyl, arrows = [], []
        rows = zip(ob.get("pos_m") or [], ob.get("vel_mps") or [], ob.get("radius_m") or [],
                   ob.get("half_height_m") or [], strict=False)
        for p, v, r, h in rows:
            if not (_finite(p) and isinstance(r, int | float) and math.isfinite(r)):
                continue
            tall = not (isinstance(h, int | float) and math.isfinite(h) and h > 0)
            half = COLUMN_HALF_M if tall else float(h)
            z = (here[2] if here is not None else p[2]) if tall else p[2]
            cyl.append(fm.CylinderPrimitive(pose=fm.Pose(position=fm.Vector3(x=p[0], y=p[1], z=z),
                                                         orientation=fm.Quaternion(w=1.0)),
                                            size=fm.Vector3(x=2 * r, y=2 * r, z=2 * half), bottom_scale=1.0,
                                            top_scale=1.0, color=fm.Color(r=0.4, g=0.4, b=0.45, a=0.7)))
            q = _along(fm, v) if _finite(v) else None
            if q is not None:
                speed = math.sqrt(sum(x * x for x in v))
                arrows.append(fm.ArrowPrimitive(pose=fm.Pose(position=fm.Vector3(x=p[0], y=p[1], z=z), orientation=q),
                                                shaft_length=min(speed, 5.0), shaft_diameter=0.03, head_length=0.1,
                                                head_diameter=0.08, color=fm.Color(r=0.9, g=0.2, b=0.9, a=1.0)))
        entity = fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id="tracks", cylinders=cyl, arrows=arrows)
        self.obstacles.log(fm.SceneUpdate(entities=[entity]), log_time=ns)

    def _sent(self, sent: Any, stamp: Any, ns: int) -> None:
        if not isinstance(sent, dict):
            return
        fm = self.fm
        pos, vel = sent.get("pos_m"), sent.get("vel_mps")
        spheres, arrows = [], []
        if _finite(pos):
            spheres.append(fm.SpherePrimitive(pose=fm.Pose(position=fm.Vector3(x=pos[0], y=pos[1], z=pos[2]),
                                                           orientation=fm.Quaternion(w=1.0)),
                                              size=fm.Vector3(x=0.15, y=0.15, z=0.15),
                                              color=fm.Color(r=0.2, g=0.4, b=1.0, a=0.9)))
            q = _along(fm, vel) if _finite(vel) else None
            if q is not None and _finite(vel):
                arrows.append(fm.ArrowPrimitive(pose=fm.Pose(position=fm.Vector3(x=pos[0], y=pos[1], z=pos[2]),
                                                             orientation=q),
                                                shaft_length=min(math.sqrt(sum(x * x for x in vel)), 5.0),
                                                shaft_diameter=0.03, head_length=0.1, head_diameter=0.08,
                                                color=fm.Color(r=0.2, g=0.4, b=1.0, a=1.0)))
        entity = fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id="sent", spheres=spheres, arrows=arrows)
        self.setpoint.log(fm.SceneUpdate(entities=[entity]), log_time=ns)


class FoxgloveSink:
    """A FlightScene on its own foxglove Context, whose messages go to an MCAP file (`mcap_path`), a live
    Foxglove WebSocket server (`port`, on `host`: loopback unless the config says otherwise), or both."""

    def __init__(self, mcap_path: str | Path | None = None, port: int | None = None,
                 host: str = "127.0.0.1") -> None:
        require("the Foxglove view of a flight", "review")
        import foxglove

        self._ctx = foxglove.Context()
        self._writer: Any = None
        self._server: Any = None
        if mcap_path is not None:
            Path(mcap_path).parent.mkdir(parents=True, exist_ok=True)
            self._writer = foxglove.open_mcap(str(mcap_path), allow_overwrite=True, context=self._ctx)
        if port is not None:
            self._server = foxglove.start_server(name="companion", host=host, port=port, context=self._ctx)
        self.scene = FlightScene(self._ctx)

    @property
    def port(self) -> int | None:
        """The live server's port (the one asked for, or the one given for 0), None without a server."""
        return None if self._server is None else int(self._server.port)

    def add(self, rec: dict[str, Any]) -> None:
        self.scene.add(rec)

    def close(self) -> None:
        try:
            if self._writer is not None:
                self._writer.close()
        finally:
            if self._server is not None:
                self._server.stop()


def export(log_path: str | Path, mcap_path: str | Path) -> int:
    """A flight log (JSONL) as an MCAP file; returns the records drawn. A last line cut short by a kill is
    skipped; a damaged line elsewhere raises ValueError naming the line."""
    out = FoxgloveSink(mcap_path)
    try:
        for rec in records(log_path):
            out.add(rec)
    finally:
        out.close()
    return out.scene.records
