"""Analytic ray casts and surface distances against spheres, boxes and vertical cylinders (the ground:
`dvz.ground_ranges` in closed form; collisions with it: the simulator checks the height).

Used by the training simulator (thousands of vehicles at once) and by the GNN planner in the fast
harness (one vehicle, obstacles as their bounding cylinders). Broad phase: only (vehicle, obstacle)
pairs whose bounding sphere lies within the vehicle's reach (the DVZ's extent) are cast; the rest
cannot deform the zone. Narrow phase per pair over all rays of the grid at once, then a scatter-min
into each vehicle's range image. Boxes are axis-aligned in the world, cylinders vertical.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from companion.world.shapes import Motion, Shape, WorldObstacle

Tensor = torch.Tensor
SPHERE, BOX, CYLINDER = 0, 1, 2
NONE = -1                          # padding slot in a world with fewer obstacles
KIND_OF = {Shape.SPHERE: SPHERE, Shape.BOX: BOX, Shape.CYLINDER: CYLINDER}
SHAPE_OF = {kind: shape for shape, kind in KIND_OF.items()}


@dataclass(frozen=True, slots=True)
class Shapes:
    """E worlds of N obstacle slots: kind (E, N) long, centre (E, N, 3), half (E, N, 3), vel (E, N, 3).

    half: sphere (r, r, r); box half-extents; cylinder (r, r, half-height). Slots of kind NONE are empty.
    """

    kind: Tensor
    centre: Tensor
    half: Tensor
    vel: Tensor

    @classmethod
    def of(cls, worlds: Sequence[Sequence[WorldObstacle]], slots: int = 0, dtype: torch.dtype = torch.float64,
           t_s: float | None = None) -> Shapes:
        """E worlds' obstacles (the numpy `World`'s description) as tensors, padded with NONE to
        max(slots, the most obstacles of a world). Built in float64, then cast to dtype.

        t_s None: static and linear motion only, exact at every time through `moved`; a time: the
        obstacles where they are at t_s, with their velocity then (any scripted motion)."""
        n = max([slots, *(len(w) for w in worlds)])
        kind = torch.full((len(worlds), n), NONE, dtype=torch.long)
        num = torch.zeros((3, len(worlds), n, 3), dtype=torch.float64)      # centre, half, vel
        for e, world in enumerate(worlds):
            for j, ob in enumerate(world):
                kind[e, j] = KIND_OF[ob.shape]
                if t_s is None:
                    centre, vel = ob.centre_m, _velocity(ob)
                else:
                    centre = tuple((ob.motion.offset(t_s) + ob.centre_m).tolist())
                    vel = tuple(ob.motion.velocity(t_s).tolist())
                num[:, e, j] = torch.tensor([centre, ob.half_extents_m, vel], dtype=torch.float64)
        centre, half, vel = num.to(dtype)
        return cls(kind, centre, half, vel)

    def obstacles(self, e: int) -> list[WorldObstacle]:
        """World e as the numpy `World`'s description (slot j named oj; a moving slot moves linearly)."""
        out = []
        for j in range(self.kind.shape[1]):
            k = int(self.kind[e, j])
            if k == NONE:
                continue
            c, h, v = (tuple(float(x) for x in t[e, j].tolist()) for t in (self.centre, self.half, self.vel))
            motion = Motion(kind="linear", vel_mps=(v[0], v[1], v[2])) if any(v) else Motion()
            out.append(WorldObstacle(SHAPE_OF[k], (c[0], c[1], c[2]), (h[0], h[1], h[2]), motion, f"o{j}"))
        return out

    def moved(self, dt_s: float) -> Shapes:
        return Shapes(self.kind, self.centre + self.vel * dt_s, self.half, self.vel)

    def to(self, device: torch.device | str) -> Shapes:
        return Shapes(self.kind.to(device), self.centre.to(device), self.half.to(device), self.vel.to(device))

    @property
    def bound_m(self) -> Tensor:
        """Bounding-sphere radius (E, N)."""
        h = self.half
        r_box = torch.linalg.vector_norm(h, dim=-1)
        r_cyl = torch.hypot(h[..., 0], h[..., 2])
        return torch.where(self.kind == SPHERE, h[..., 0], torch.where(self.kind == BOX, r_box, r_cyl))


def _velocity(ob: WorldObstacle) -> tuple[float, float, float]:
    """The constant velocity the tensors can carry: static or linear motion only."""
    if ob.motion.kind not in ("static", "linear"):
        raise ValueError(f"obstacle {ob.name!r}: {ob.motion.kind} motion has no tensor form (static or linear only)")
    return ob.motion.vel_mps if ob.motion.kind == "linear" else (0.0, 0.0, 0.0)


def world_to_heading(vec: Tensor, yaw_rad: Tensor) -> Tensor:
    """Rotate world ENU vectors (B, ..., 3) into each vehicle's heading frame (yaw (B,)): FLU levelled,
    the frame of the DVZ's rays (`companion.perception.dvz`), so the casts and the zone share it."""
    c, s = torch.cos(yaw_rad), torch.sin(yaw_rad)
    shape = (-1,) + (1,) * (vec.dim() - 2)
    c, s = c.view(shape), s.view(shape)
    x, y = vec[..., 0], vec[..., 1]
    return torch.stack([c * x + s * y, -s * x + c * y, vec[..., 2]], dim=-1)


def surface_distance(pos: Tensor, env: Tensor, shapes: Shapes) -> Tensor:
    """Distance (B, N) from each vehicle position (B, 3) to each obstacle surface of its world (env (B,))."""
    rel = pos[:, None, :] - shapes.centre[env]                   # (B, N, 3) obstacle -> vehicle
    h = shapes.half[env]
    kind = shapes.kind[env]
    d_sph = torch.linalg.vector_norm(rel, dim=-1) - h[..., 0]
    q = rel.abs() - h
    d_box = torch.linalg.vector_norm(q.clamp_min(0.0), dim=-1) + q.max(dim=-1).values.clamp_max(0.0)
    qr = torch.hypot(rel[..., 0], rel[..., 1]) - h[..., 0]
    qz = rel[..., 2].abs() - h[..., 2]
    d_cyl = torch.hypot(qr.clamp_min(0.0), qz.clamp_min(0.0)) + torch.maximum(qr, qz).clamp_max(0.0)
    d = torch.where(kind == SPHERE, d_sph, torch.where(kind == BOX, d_box, d_cyl))
    return torch.where(kind == NONE, torch.full_like(d, math.inf), d)


def _slab(o: Tensor, inv: Tensor, h: Tensor) -> tuple[Tensor, Tensor]:
    t1 = (-h - o) * inv
    t2 = (h - o) * inv
    return torch.minimum(t1, t2), torch.maximum(t1, t2)


def _nonzero(d: Tensor) -> Tensor:
    return torch.where(d.abs() < 1e-12, torch.full_like(d, 1e-12), d)


_BUCKETS = (4, 12, 36)          # window sizes (rays per side), then the full grid: few sizes, few calls


def _bucket(n: Tensor, full: int) -> Tensor:
    out = torch.full_like(n, full)
    for b in reversed(_BUCKETS):
        out = torch.where(n <= b, torch.full_like(n, min(b, full)), out)
    return out


def _windows(rel_h: Tensor, half: Tensor, kind: Tensor, n_phi: int,
             n_theta: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Per pair, the first row/column and bucketed size of the grid window the obstacle can cover.

    From its horizontal footprint (a circle of radius r_xy: azimuths within asin(r_xy / D_xy)) and its
    vertical extent (elevations between the lowest and highest corner seen from the nearest/farthest
    horizontal distance): tight for tall poles and walls, which a bounding sphere is not.
    """
    r_xy = torch.where(kind == BOX, torch.hypot(half[:, 0], half[:, 1]), half[:, 0])
    d_xy = torch.hypot(rel_h[:, 0], rel_h[:, 1])
    over = d_xy <= r_xy * 1.02 + 1e-3                     # above, below or inside the footprint
    half_t = torch.asin((r_xy / d_xy.clamp_min(1e-9)).clamp(max=1.0))
    theta_c = torch.atan2(rel_h[:, 1], rel_h[:, 0])
    near = torch.where(over, torch.zeros_like(d_xy), d_xy - r_xy)
    far = d_xy + r_xy
    z_hi, z_lo = rel_h[:, 2] + half[:, 2], rel_h[:, 2] - half[:, 2]
    phi_hi = torch.atan2(z_hi, torch.where(z_hi > 0, near, far))
    phi_lo = torch.atan2(z_lo, torch.where(z_lo < 0, near, far))
    d_phi, d_theta = math.pi / n_phi, 2 * math.pi / n_theta
    row_lo = torch.floor((phi_lo + math.pi / 2) / d_phi).long().clamp(0, n_phi - 1)
    row_hi = torch.floor((phi_hi + math.pi / 2) / d_phi).long().clamp(0, n_phi - 1)
    col_lo = torch.floor((theta_c - half_t) / d_theta).long()
    col_hi = torch.floor((theta_c + half_t) / d_theta).long()
    n_cols = torch.where(over, torch.full_like(col_lo, n_theta), (col_hi - col_lo + 1).clamp(max=n_theta))
    col_lo = torch.where(over, torch.zeros_like(col_lo), col_lo)
    return row_lo, _bucket(row_hi - row_lo + 1, n_phi), col_lo, _bucket(n_cols, n_theta)


def cast(pos: Tensor, yaw: Tensor, env: Tensor, shapes: Shapes, dirs: Tensor, reach_m: Tensor) -> Tensor:
    """Range image (B, n_phi * n_theta) of the obstacles along heading-frame rays dirs (n_phi, n_theta, 3).

    inf: no hit. The ground is not cast here: the DVZ adds it in closed form (`dvz.ground_ranges`).

    pos (B, 3) world positions, yaw (B,), env (B,) each vehicle's world, reach_m (B,) the cull distance.
    Each close pair is cast only over the grid window its bounding sphere covers (bucketed sizes), so
    the cost goes with the obstacles' angular size, not the grid's.
    """
    b_n = pos.shape[0]
    n_phi, n_theta = dirs.shape[0], dirs.shape[1]
    flat = dirs.reshape(-1, 3)                                          # (R, 3)
    n_rays = flat.shape[0]
    out = torch.full((b_n, n_rays), math.inf, dtype=pos.dtype, device=pos.device)
    if shapes.kind.shape[1]:
        rel = shapes.centre[env] - pos[:, None, :]                      # (B, N, 3) vehicle -> obstacle
        bound = shapes.bound_m[env]
        gap = torch.linalg.vector_norm(rel, dim=-1) - bound
        near = (gap < reach_m[:, None]) & (shapes.kind[env] != NONE)
        bi, ni = torch.nonzero(near, as_tuple=True)
        if bi.numel():
            rel_p = rel[bi, ni]                                         # (P, 3)
            half = shapes.half[env[bi], ni]
            kind = shapes.kind[env[bi], ni]
            yaw_p = yaw[bi]
            row_lo, n_rows, col_lo, n_cols = _windows(world_to_heading(rel_p, yaw_p), half, kind, n_phi, n_theta)
            flat_out = out.view(-1)
            key = n_rows * (n_theta + 1) + n_cols
            for kv in torch.unique(key).tolist():
                wr, wc = divmod(int(kv), n_theta + 1)
                sel = torch.nonzero(key == kv, as_tuple=True)[0]
                rows = (row_lo[sel, None] + torch.arange(wr, device=pos.device)).clamp_max(n_phi - 1)
                cols = torch.remainder(col_lo[sel, None] + torch.arange(wc, device=pos.device), n_theta)
                ray = (rows[:, :, None] * n_theta + cols[:, None, :]).reshape(sel.numel(), -1)   # (S, W)
                d_w = flat[ray]                                         # (S, W, 3)
                t = torch.full(ray.shape, math.inf, dtype=pos.dtype, device=pos.device)
                for k, fn in ((SPHERE, _sphere), (BOX, _box), (CYLINDER, _cylinder)):
                    sub = torch.nonzero(kind[sel] == k, as_tuple=True)[0]
                    if sub.numel():
                        j = sel[sub]
                        t[sub] = fn(rel_p[j], half[j], yaw_p[j], d_w[sub])
                flat_out.scatter_reduce_(0, (bi[sel, None] * n_rays + ray).reshape(-1), t.reshape(-1), "amin")
    return out


def _sphere(rel: Tensor, half: Tensor, yaw: Tensor, d_h: Tensor) -> Tensor:
    rel_h = world_to_heading(rel, yaw)
    tc = (d_h * rel_h[:, None, :]).sum(-1)                               # (P, W)
    c = (rel_h * rel_h).sum(-1, keepdim=True) - half[:, :1] ** 2         # < 0: inside
    disc = tc * tc - c
    t = tc - torch.sqrt(disc.clamp_min(0.0))
    hit = (disc >= 0) & (t >= 0)
    t = torch.where(hit, t, torch.full_like(t, math.inf))
    return torch.where(c < 0, torch.zeros_like(t), t)


def _world_dirs(yaw: Tensor, d_h: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    c, s = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
    dx = c * d_h[..., 0] - s * d_h[..., 1]
    dy = s * d_h[..., 0] + c * d_h[..., 1]
    return dx, dy, d_h[..., 2]


def _box(rel: Tensor, half: Tensor, yaw: Tensor, d_h: Tensor) -> Tensor:
    o = -rel                                                            # vehicle relative to the box centre
    dx, dy, dz = _world_dirs(yaw, d_h)
    lo = torch.full_like(dx, -math.inf)
    hi = torch.full_like(dx, math.inf)
    for axis, d in enumerate((dx, dy, dz)):
        a, b = _slab(o[:, axis:axis + 1], 1.0 / _nonzero(d), half[:, axis:axis + 1])
        lo = torch.maximum(lo, a)
        hi = torch.minimum(hi, b)
    hit = hi >= lo.clamp_min(0.0)
    return torch.where(hit, lo.clamp_min(0.0), torch.full_like(lo, math.inf))


def _cylinder(rel: Tensor, half: Tensor, yaw: Tensor, d_h: Tensor) -> Tensor:
    o = -rel
    dx, dy, dz = _world_dirs(yaw, d_h)
    a = dx * dx + dy * dy
    b = o[:, 0:1] * dx + o[:, 1:2] * dy
    c = (o[:, 0:1] ** 2 + o[:, 1:2] ** 2) - half[:, 0:1] ** 2
    disc = b * b - a * c
    sq = torch.sqrt(disc.clamp_min(0.0))
    a_safe = a.clamp_min(1e-12)
    vertical = a < 1e-12
    inside_xy = c < 0
    t_in = torch.where(vertical, torch.where(inside_xy, -math.inf, math.inf), (-b - sq) / a_safe)
    t_out = torch.where(vertical, torch.where(inside_xy, math.inf, -math.inf), (-b + sq) / a_safe)
    miss = (disc < 0) & ~vertical
    zl, zh = _slab(o[:, 2:3], 1.0 / _nonzero(dz), half[:, 2:3])
    lo = torch.maximum(t_in, zl)
    hi = torch.minimum(t_out, zh)
    hit = ~miss & (hi >= lo.clamp_min(0.0))
    return torch.where(hit, lo.clamp_min(0.0), torch.full_like(lo, math.inf))
