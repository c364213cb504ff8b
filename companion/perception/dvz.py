"""The deformable virtual zone (thesis, "Deformable Virtual Zone"; design.md section 5).

An ellipsoid around the vehicle stretched along its main axis of motion:
c_x = lambda V^2 + c_min, c_y = c_z = sqrt(5)/3 c_x, centre 2/3 c_x ahead along the velocity (the
text's "in front"; the printed sign of a_x would put it behind). Along each ray of a spherical grid
d_h(theta, phi) is the distance from the vehicle to the ellipsoid's surface, d = min(range, d_h) the
deformed zone, and I = sum (d_h - d) / d dtheta dphi the intrusion (the thesis's double integral as a
sum over the grid cells).

Frame: the heading frame, FLU levelled (x forward along the heading, z up), so that tilting does not
move the ground in the image. theta is the azimuth counter-clockwise from forward over [0, 2 pi),
phi the elevation over [-pi/2, pi/2]; cell centres. Images are (..., n_phi, n_theta), row 0 looking
down. Torch throughout: the same code runs one vehicle in the service and thousands in training.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from companion.core.fields import Checked, bounded
from companion.perception.dvz_grid import MIN_N_PHI, MIN_N_THETA, parse_grid

Tensor = torch.Tensor
MIN_RANGE_M = 1e-3            # ranges are clamped here, so I stays finite at contact


@dataclass(frozen=True, slots=True)
class DvzGrid(Checked):
    """The ray grid: n_theta azimuth bins by n_phi elevation bins (default 5 degrees)."""

    PREFIX = "DVZ grid: "

    n_theta: int = bounded(72, MIN_N_THETA, math.inf)
    n_phi: int = bounded(36, MIN_N_PHI, math.inf)

    @classmethod
    def parse(cls, text: str) -> DvzGrid:
        """"72x36" -> DvzGrid(72, 36); a clear ValueError otherwise."""
        return cls(*parse_grid(text)).validate()

    @property
    def cell_sr(self) -> float:
        """d_theta * d_phi, the weight of one cell in the intrusion sum."""
        return (2 * math.pi / self.n_theta) * (math.pi / self.n_phi)

    def angles(self, dtype: torch.dtype = torch.float32) -> tuple[Tensor, Tensor]:
        """Cell-centre azimuths (n_theta,) and elevations (n_phi,)."""
        cpu = torch.device("cpu")
        theta = (torch.arange(self.n_theta, dtype=torch.float64, device=cpu) + 0.5) * (2 * math.pi / self.n_theta)
        phi = -math.pi / 2 + (torch.arange(self.n_phi, dtype=torch.float64, device=cpu) + 0.5) * (math.pi / self.n_phi)
        return theta.to(dtype), phi.to(dtype)

    def directions(self, dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu") -> Tensor:
        """Unit rays (n_phi, n_theta, 3) in the heading frame (built in float64 on the CPU, then moved)."""
        theta, phi = self.angles(torch.float64)
        cp, sp = torch.cos(phi)[:, None], torch.sin(phi)[:, None]
        d = torch.stack([cp * torch.cos(theta)[None, :], cp * torch.sin(theta)[None, :],
                         sp.expand(-1, self.n_theta)], dim=-1)
        return d.to(dtype).to(device)


@dataclass(frozen=True, slots=True)
class DvzParams(Checked):
    """Zone size and shape. ratio_yz and offset are the thesis's sqrt(5)/3 and 2/3; a sphere is (1, 0). offset
    below 1: the vehicle must be inside the zone."""

    WHERE = "dvz"

    lambda_s2_per_m: float = bounded(0.3, 0, 1e6)    # c_x = lambda V^2 + c_min
    c_min_m: float = bounded(0.8, 0, 1e6, unit="m", lo_open=True)
    ratio_yz: float = bounded(math.sqrt(5.0) / 3.0, 0, 1e6, lo_open=True)
    offset: float = bounded(2.0 / 3.0, 0, 1, hi_open=True)       # centre ahead by offset * c_x
    v_min_mps: float = bounded(0.2, 0, 1e6, unit="m/s")          # below this the main axis is the heading

    def shape_factor(self, p: Tensor) -> Tensor:
        """d_h / c_x along a ray whose cosine with the main axis is p (any shape).

        Solves (s p - o)^2 + s^2 (1 - p^2) / k^2 = 1 for s > 0 (lengths in units of c_x, k = c_y/c_x,
        o the centre offset): the ray from the vehicle meets the ellipsoid once, as o < 1.
        """
        o, k2 = self.offset, self.ratio_yz ** 2
        a = p * p + (1.0 - p * p) / k2
        b = p * o
        return (b + torch.sqrt(b * b - a * (o * o - 1.0))) / a

    def max_extent(self, speed_mps: Tensor) -> Tensor:
        """A bound on d_h over all rays, for broad-phase culling: the centre offset plus the largest semi-axis."""
        cx = self.lambda_s2_per_m * speed_mps * speed_mps + self.c_min_m
        return cx * (self.offset + max(1.0, self.ratio_yz))


def undeformed(vel_h: Tensor, dirs: Tensor, params: DvzParams) -> Tensor:
    """d_h (B, n_phi, n_theta) for heading-frame velocities vel_h (B, 3) and rays dirs (n_phi, n_theta, 3)."""
    axis, cx, _ = _axis(vel_h, params)
    p = (axis @ dirs.reshape(-1, 3).T).view(-1, *dirs.shape[:2])
    return cx[:, None, None] * params.shape_factor(p)


def deform(d_h: Tensor, ranges: Tensor) -> Tensor:
    """d = min(range, d_h), clamped away from zero (ranges: inf where nothing was seen)."""
    return torch.minimum(d_h, ranges).clamp_min(MIN_RANGE_M)


def intrusion(d_h: Tensor, d: Tensor, grid: DvzGrid) -> Tensor:
    """I = sum over cells of (d_h - d) / d * dtheta dphi, one value per leading index (B,)."""
    return ((d_h - d) / d).sum(dim=(-2, -1)) * grid.cell_sr


def occupancy(d_h: Tensor, d: Tensor) -> Tensor:
    """(d_h - d) / d_h in [0, 1): the fraction of each ray's zone taken by an obstacle (network input)."""
    return (d_h - d) / d_h


def _axis(vel_h: Tensor, params: DvzParams) -> tuple[Tensor, Tensor, Tensor]:
    """Main axis of motion (B, 3), c_x (B,) and speed (B,) from heading-frame velocities (B, 3)."""
    speed = torch.linalg.vector_norm(vel_h, dim=-1)
    fwd = torch.zeros_like(vel_h)
    fwd[:, 0] = 1.0
    moving = (speed > params.v_min_mps)[:, None]
    axis = torch.where(moving, vel_h / speed.clamp_min(1e-9)[:, None], fwd)
    return axis, params.lambda_s2_per_m * speed * speed + params.c_min_m, speed


def ground_ranges(height_m: Tensor, dirs: Tensor) -> Tensor:
    """Range (B, n_phi, n_theta) to flat ground height_m (B,) below along each ray; inf for rays that rise."""
    dz = dirs[..., 2]
    down = (-dz).clamp_min(1e-9)
    return torch.where(dz < 0, height_m.clamp_min(0.0)[:, None, None] / down, torch.full_like(dz, math.inf))


def zone(ranges: Tensor, height_m: Tensor | None, vel_h: Tensor, dirs: Tensor, params: DvzParams,
         pooled: tuple[int, int]) -> tuple[Tensor, Tensor]:
    """The deformed zone as the GNN sees it: block-max occupancy (B, *pooled) and intrusion I (B,).

    ranges (B, n_phi, n_theta) to obstacles along dirs (n_phi, n_theta, 3), inf where nothing was seen;
    height_m (B,) above flat ground (None: no ground). Elementwise only, so `torch.compile` fuses it
    into one pass for training. The grid must divide into the pooled blocks.
    """
    n_phi, n_theta = dirs.shape[0], dirs.shape[1]
    ph, pt = pooled
    b = ranges.shape[0]
    d_h = undeformed(vel_h, dirs, params)
    r = ranges if height_m is None else torch.minimum(ranges, ground_ranges(height_m, dirs))
    d = deform(d_h, r)
    intr = intrusion(d_h, d, DvzGrid(n_theta, n_phi))
    occ = occupancy(d_h, d).reshape(b, ph, n_phi // ph, pt, n_theta // pt).amax(dim=(2, 4))
    return occ, intr


def ranges_from_points(points_h: Tensor, grid: DvzGrid) -> Tensor:
    """Range image (n_phi, n_theta) from heading-frame points (K, 3): the nearest point per cell, inf if none."""
    out = torch.full((grid.n_phi * grid.n_theta,), math.inf, dtype=points_h.dtype, device=points_h.device)
    if points_h.shape[0] == 0:
        return out.view(grid.n_phi, grid.n_theta)
    r = torch.linalg.vector_norm(points_h, dim=-1)
    ok = r > 1e-6
    pts, r = points_h[ok], r[ok]
    theta = torch.remainder(torch.atan2(pts[:, 1], pts[:, 0]), 2 * math.pi)
    phi = torch.asin((pts[:, 2] / r).clamp(-1.0, 1.0))
    ti = (theta * (grid.n_theta / (2 * math.pi))).long().clamp(0, grid.n_theta - 1)
    pi = ((phi + math.pi / 2) * (grid.n_phi / math.pi)).long().clamp(0, grid.n_phi - 1)
    out.scatter_reduce_(0, pi * grid.n_theta + ti, r, reduce="amin")
    return out.view(grid.n_phi, grid.n_theta)

