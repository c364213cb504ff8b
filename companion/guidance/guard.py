"""The clearance guard: the last word on what is sent, whatever the planner asked for.

A command is let through only if, after it, the vehicle can still stop `margin_m` short of every tracked
obstacle's hull (and, for 3-D flight, of the ground), given how the vehicle responds (`Response`: its
latency and the deceleration it achieves, the most conservative of configured, read and measured).

For each obstacle o, with u_o the unit vector toward its nearest point and c_o the clearance from the hull
to that point less the margin:
- until the command takes effect (latency tau) the vehicle flies what it is already doing: at most
  w_o = max(its velocity, the commands in flight or being followed) . u_o toward o, so the room left then is
  R_o = c_o - max(w_o, 0) tau, less what an obstacle closing in at s_o gains meanwhile, over the tick the
  command stands and while the vehicle speeds up to give way (s_o (tau + tick) + s_o^2 / 2a);
- the command's own velocity toward o must then be one it can hold for a tick and still brake from at a:
  v . u_o <= v_stop(R_o) - s_o with v_stop tick + v_stop^2 / (2 a) = R_o (below 0 for an obstacle closing in:
  the vehicle gives way, at most GIVE_WAY_MPS); where the vehicle could not stop from w_o within R_o at all,
  the bound is at most 0 (brake as hard as it can, and give way).
The velocity checked is what the autopilot will fly: the feed-forward plus its position loop's pull toward
the position target (gain `Response.pos_gain_per_s`), or for an attitude-rate planner the vehicle's own
velocity. A command that breaks a bound is replaced by a velocity command (no position target, so the
autopilot's position loop adds nothing) that keeps every bound: the motion toward each obstacle cut, the
rest kept (project_below), then no more turning than braking, since both draw on one acceleration budget,
and never faster than the command asked or the vehicle flies (giving way aside). A rate planner's command
has no velocity of its own to keep: it is replaced by a brake to a hover (giving way where it must), not by
the vehicle's own velocity less its motion toward the obstacle, which held at the ground's margin would fly
on for good.

With a limited field of view (a depth camera: `view`, companion.perception.view) unknown space counts as an
obstacle at the edge of what was seen, as PX4's collision prevention treats a direction without data: the
command that would go out (or its replacement) is checked once more along its own direction d, with the room
the seen region leaves along d (less the radius and margin) as one more constraint under the same bound; a
command faster than that bound is cut to it along d (a velocity command; a rate planner's brakes to a hover).
A direction outside the view, as it was pointed at the last frame, leaves no room: the vehicle does not move
that way until it has looked.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from companion.core.state import FloatArray, Obstacles, VehicleState
from companion.guidance.response import Response
from companion.perception.view import Sight
from companion.planning.cruise import project_below, stop_speed, toward

_DOWN = np.array([[0.0, 0.0, -1.0]])
_DOWN.flags.writeable = False
GIVE_WAY_MPS = 0.5      # the fastest the guard has the vehicle back away from an obstacle closing in


def _norm(v: FloatArray) -> float:
    return float(np.sqrt(v @ v))


@dataclass(frozen=True, slots=True)
class Guarded:
    """What the guard lets out. cut: the guard replaced the command with a velocity command vel_mps (ENU;
    pos_m None: no position target, so the autopilot's position loop adds nothing); otherwise they are the
    command as given (None where it had none). room_m: the
    least predicted room beyond the margin over what it checked (inf with nothing near); demanded_mps: the
    velocity the autopilot is expected to fly."""

    pos_m: FloatArray | None
    vel_mps: FloatArray | None
    cut: bool
    room_m: float
    demanded_mps: FloatArray


class ClearanceGuard:
    """Keeps each command stoppable short of every tracked obstacle; remembers the commands in flight."""

    __slots__ = ("_sent", "ground", "margin_m", "radius_m")

    def __init__(self, radius_m: float, margin_m: float, ground: bool) -> None:
        if not (math.isfinite(radius_m) and radius_m >= 0 and math.isfinite(margin_m) and margin_m >= 0):
            raise ValueError(f"guard: radius {radius_m!r} m and margin {margin_m!r} m must be finite and >= 0")
        self.radius_m = float(radius_m)
        self.margin_m = float(margin_m)
        self.ground = ground                                 # 3-D flight: the ground is an obstacle too
        self._sent: deque[tuple[float, FloatArray]] = deque(maxlen=64)   # (t, demanded velocity) recently sent

    def reset(self) -> None:
        """Nothing of ours is in flight any more (a hold, the autopilot's own mode)."""
        self._sent.clear()

    def check(self, t_s: float, state: VehicleState, obstacles: Obstacles, pos_m: FloatArray | None,
              vel_mps: FloatArray | None, response: Response, tick_s: float, view: Sight | None = None) -> Guarded:
        """The command to send at t_s for the wanted position target and velocity (either None where the
        command has none; both None: a rate planner's command, judged by the vehicle's own velocity). view: what
        a limited field of view has seen (None: a sensor that sees all around, no bound on unseen space)."""
        demanded = _demanded(state, pos_m, vel_mps, response.pos_gain_per_s)
        u, room, closing = self._constraints(state, obstacles)
        if not len(u):
            if view is not None:
                capped = self._unseen(t_s, state, demanded, view, response, tick_s, pos_m is None and vel_mps is None)
                if capped is not None:
                    self._remember(t_s, capped, response.latency_s + tick_s)
                    return Guarded(None, capped, True, math.inf, capped)
            self._remember(t_s, demanded, response.latency_s + tick_s)
            return Guarded(pos_m, vel_mps, False, math.inf, demanded)
        tau, a = response.latency_s, response.decel_mps2
        # what the vehicle flies until this command acts: its own velocity and the commands still in flight
        # (the one being followed now was sent up to a tick before the latency: the vehicle may still be
        # speeding up toward it)
        ahead = tau + tick_s
        w = self._in_flight(t_s, state, u, ahead)
        left, bound = _bounds(room, w, closing, tau, a, tick_s)
        least = float(left.min())
        if float((u @ demanded - bound).max()) <= 1e-9:
            if view is not None:
                capped = self._unseen(t_s, state, demanded, view, response, tick_s, pos_m is None and vel_mps is None)
                if capped is not None:
                    self._remember(t_s, capped, ahead)
                    return Guarded(None, capped, True, least, capped)
            self._remember(t_s, demanded, ahead)
            return Guarded(pos_m, vel_mps, False, least, demanded)
        if pos_m is None and vel_mps is None:          # a rate planner's: brake to a hover (module docstring)
            safe = project_below(np.zeros(3), u, bound)
        else:
            safe = _steady(project_below(demanded, u, bound), state.vel_mps, u, bound, demanded)
        # never faster than asked or already flying (giving way aside): conflicting bounds from a crowd of
        # tracks, each with a noisy velocity, must not turn into a dash
        limit = max(_norm(demanded), _norm(state.vel_mps)) + (GIVE_WAY_MPS if float(bound.min()) < 0 else 0.0)
        speed = _norm(safe)
        if speed > limit:
            safe = safe * (limit / speed)
        if view is not None:
            capped = self._unseen(t_s, state, safe, view, response, tick_s, pos_m is None and vel_mps is None)
            safe = safe if capped is None else capped
        self._remember(t_s, safe, ahead)
        return Guarded(None, safe, True, least, safe)

    def _in_flight(self, t_s: float, state: VehicleState, u: FloatArray, ahead_s: float) -> FloatArray:
        """The most the vehicle flies toward each u (N,) until a command sent now acts (>= 0): its own
        velocity and the commands sent within ahead_s."""
        w = u @ state.vel_mps
        for t_sent, v_sent in self._sent:
            if t_s - t_sent <= ahead_s:
                w = np.maximum(w, u @ v_sent)
        out: FloatArray = np.maximum(w, 0.0)
        return out

    def _unseen(self, t_s: float, state: VehicleState, vel_mps: FloatArray, view: Sight, response: Response,
                tick_s: float, rates: bool) -> FloatArray | None:
        """vel_mps cut to the stop speed for the space seen along its own direction, the edge of the seen region
        taken as an obstacle's surface (None: it is within that already). A rate planner's command brakes to a
        hover instead."""
        speed = _norm(vel_mps)
        if speed <= 1e-9:
            return None
        d = vel_mps / speed
        room = np.array([view.seen_m(state.pos_m, d) - self.radius_m - self.margin_m])
        u = d[None, :]
        w = self._in_flight(t_s, state, u, response.latency_s + tick_s)
        _, bound = _bounds(room, w, np.zeros(1), response.latency_s, response.decel_mps2, tick_s)
        top = max(float(bound[0]), 0.0)
        if speed <= top + 1e-9:
            return None
        out: FloatArray = np.zeros(3) if rates else d * top
        return out

    def _constraints(self, state: VehicleState, obstacles: Obstacles) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Unit vectors (N, 3) toward each obstacle (and the ground), the room (N,) from the hull to each less
        the margin, and each one's closing speed (N,) (its own motion toward the vehicle, >= 0)."""
        rows: list[FloatArray] = []
        rooms: list[FloatArray] = []
        closing: list[FloatArray] = []
        if len(obstacles):
            u, dist = toward(state.pos_m, obstacles)
            rows.append(u)
            rooms.append(dist - self.radius_m - self.margin_m)
            closing.append(np.maximum(-np.add.reduce(obstacles.vel_mps * u, axis=1), 0.0))
        if self.ground:
            rows.append(_DOWN)
            rooms.append(np.array([float(state.pos_m[2]) - self.radius_m - self.margin_m]))
            closing.append(np.zeros(1))
        if not rows:
            return np.zeros((0, 3)), np.zeros(0), np.zeros(0)
        if len(rows) == 1:
            return rows[0], rooms[0], closing[0]
        return np.concatenate(rows), np.concatenate(rooms), np.concatenate(closing)

    def _remember(self, t_s: float, demanded: FloatArray, keep_s: float) -> None:
        sent = self._sent
        while sent and t_s - sent[0][0] > keep_s:
            sent.popleft()
        sent.append((t_s, demanded.copy()))


def _bounds(room: FloatArray, w: FloatArray, closing: FloatArray, tau: float, a: float,
            tick_s: float) -> tuple[FloatArray, FloatArray]:
    """The room left (N,) once the command acts, and the bound (N,) on the command's velocity toward each
    constraint (the module's docstring)."""
    # (an obstacle closing in gains on the vehicle during the latency, and while the vehicle speeds up to
    # give way at its pace: closing^2 / 2a)
    left = room - w * tau - closing * (tau + tick_s) - closing * closing / (2.0 * a)
    # an obstacle closing in must be kept off: the bound falls below 0 by its closing speed (the vehicle
    # gives way), and where the vehicle could not stop in the room left it may not approach at all
    bound = np.maximum(stop_speed(left, a, max(tick_s, 0.0), 0.0), 0.0) - closing
    bound = np.where(w * w > 2.0 * a * np.maximum(left, 0.0), np.minimum(bound, 0.0), bound)
    bound = np.maximum(bound, -GIVE_WAY_MPS)
    return left, bound


def _steady(safe: FloatArray, vel: FloatArray, u: FloatArray, bound: FloatArray, demanded: FloatArray) -> FloatArray:
    """A braking command that turns no harder than it brakes: the vehicle's acceleration is one budget, and a
    turn asked for at the same time would take from the braking. The change from the vehicle's velocity is
    split along the constraint broken worst (u*) and across it; the part across is cut to the part along,
    where the result still keeps every bound."""
    i = int((u @ demanded - bound).argmax())
    change = safe - vel
    along = float(change @ u[i]) * u[i]
    across = change - along
    n_along, n_across = float(np.sqrt(along @ along)), float(np.sqrt(across @ across))
    if n_across <= n_along:
        return safe
    steadier: FloatArray = vel + along + across * (n_along / n_across)
    return steadier if float((u @ steadier - bound).max()) <= 1e-9 else safe


def _demanded(state: VehicleState, pos_m: FloatArray | None, vel_mps: FloatArray | None, gain: float) -> FloatArray:
    """The velocity the autopilot will fly for (pos_m, vel_mps): the feed-forward plus its position loop's pull
    (axes whose target is not finite pull nothing); for a rate planner (neither given), the vehicle's own."""
    if pos_m is None and vel_mps is None:
        return np.array(state.vel_mps, dtype=np.float64)
    out = np.zeros(3) if vel_mps is None else np.where(np.isfinite(vel_mps), vel_mps, 0.0)
    if pos_m is not None:
        out = out + gain * np.where(np.isfinite(pos_m), pos_m - state.pos_m, 0.0)
    return out
