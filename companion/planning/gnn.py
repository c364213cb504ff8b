"""The GNN's network: a small CNN over the last 4 DVZ images (thesis "Network Design", after Lei et al.).

One implementation for one member and for a population: every member's weights are one flat genome
(the GA's solution vector, length L), and the forward pass runs M members on E inputs each with
batched matrix products, so the service (M = E = 1) and training (M = 2000) share this code.

Architecture (`GnnArch`):
  input   history x n_phi x n_theta occupancy images (d_h - d) / d_h in [0, 1)
  pool    block max to pool_phi x pool_theta (the deepest intrusion per block survives)
  conv    3 x 3, history -> conv_channels, circular in azimuth, zero-padded in elevation; ReLU
  pool    2 x 2 max
  fc      (features + extras) -> hidden, tanh; hidden -> 3, tanh, scaled to the airframe's limits
extras: goal direction (3) and distance (1, saturating at 5 m) in the heading frame, velocity in the
heading frame (3, per 3 m/s), roll and pitch (2, per the tilt limit): the thesis's fitness needs the
goal and its outputs are rates, so the network is told where the goal is and how the vehicle lies.
Outputs: body roll rate, pitch rate (FLU, rad/s) and climb rate (m/s).

`policy_step` is the one policy tick (range image -> DVZ -> network -> command) that the planner, the
training simulator and the PyBullet bench all run; only where the range image comes from differs.
"""

from __future__ import annotations

import json
import math
import pickle
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn.functional as F

from companion.core.fields import Checked, Rule, bounded
from companion.perception.dvz import DvzGrid, DvzParams, zone
from companion.perception.dvz_grid import MIN_N_PHI, MIN_N_THETA
from companion.vehicle.airframe import Airframe
from companion.world.raycast_torch import world_to_heading

Tensor = torch.Tensor
N_EXTRA = 9
N_OUT = 3
FORMAT = "companion-gnn/1"


class ModelError(ValueError):
    """A model file is missing, unreadable or does not match the expected grid; the message names it."""


@dataclass(frozen=True, slots=True)
class GnnArch(Checked):
    """The network's shape: the DVZ grid (n_theta x n_phi, divided into pool_theta x pool_phi blocks), the
    images it sees at once, the conv channels and the hidden layer's width."""

    WHERE = "gnn"
    RULES = (
        Rule("n_theta", lambda a: a.n_theta % a.pool_theta == 0, "must divide into pool_theta={pool_theta} blocks"),
        Rule("n_phi", lambda a: a.n_phi % a.pool_phi == 0, "must divide into pool_phi={pool_phi} blocks"),
    )

    n_theta: int = bounded(72, MIN_N_THETA, math.inf)
    n_phi: int = bounded(36, MIN_N_PHI, math.inf)
    history: int = bounded(4, 1, math.inf)
    pool_theta: int = bounded(18, 2, math.inf)
    pool_phi: int = bounded(9, 2, math.inf)
    conv_channels: int = bounded(4, 1, math.inf)
    hidden: int = bounded(16, 1, math.inf)

    @property
    def features(self) -> int:
        return self.conv_channels * (self.pool_phi // 2) * (self.pool_theta // 2)

    def layout(self) -> list[tuple[str, tuple[int, ...], int]]:
        """Named parameter blocks of the genome in order, with their fan-in (matmul shapes: in x out)."""
        k = self.history * 9
        f_in = self.features + N_EXTRA
        return [("conv_w", (k, self.conv_channels), k), ("conv_b", (self.conv_channels,), k),
                ("fc1_w", (f_in, self.hidden), f_in), ("fc1_b", (self.hidden,), f_in),
                ("fc2_w", (self.hidden, N_OUT), self.hidden), ("fc2_b", (N_OUT,), self.hidden)]

    @property
    def n_params(self) -> int:
        return sum(math.prod(shape) for _, shape, _ in self.layout())


def init_genomes(arch: GnnArch, m: int, gen: torch.Generator, dtype: torch.dtype = torch.float32) -> Tensor:
    """M random genomes (M, L): each block N(0, 1/fan_in), biases zero-mean with the same scale."""
    parts = [torch.randn((m, math.prod(shape)), generator=gen, dtype=torch.float64).to(dtype) / math.sqrt(fan_in)
             for _, shape, fan_in in arch.layout()]
    return torch.cat(parts, dim=1)


def _unpack(arch: GnnArch, genomes: Tensor) -> dict[str, Tensor]:
    out, i = {}, 0
    m = genomes.shape[0]
    for name, shape, _ in arch.layout():
        n = math.prod(shape)
        out[name] = genomes[:, i:i + n].reshape((m, *shape))
        i += n
    return out


def forward(arch: GnnArch, genomes: Tensor, images: Tensor, extras: Tensor) -> Tensor:
    """Outputs in [-1, 1], (M, E, 3), of M networks (genomes (M, L)) on E inputs each.

    images (M, E, history, pool_phi, pool_theta): the block-max occupancy of each DVZ image
    (`companion.perception.dvz.zone`); extras (M, E, 9). The members' convolutions run as one grouped
    convolution (a group per member).
    """
    w = _unpack(arch, genomes)
    m, e = images.shape[:2]
    c, hist = arch.conv_channels, arch.history
    x = images.permute(1, 0, 2, 3, 4).reshape(e, m * hist, arch.pool_phi, arch.pool_theta)
    x = F.pad(F.pad(x, (1, 1, 0, 0), mode="circular"), (0, 0, 1, 1))
    kernel = w["conv_w"].permute(0, 2, 1).reshape(m * c, hist, 3, 3)
    h = torch.relu(F.conv2d(x, kernel, w["conv_b"].reshape(m * c), groups=m))   # (E, M C, pool_phi, pool_theta)
    h = F.max_pool2d(h, 2).reshape(e, m, arch.features).transpose(0, 1)       # (M, E, features)
    z = torch.cat([h, extras], dim=-1)
    z = torch.tanh(torch.bmm(z, w["fc1_w"]) + w["fc1_b"][:, None, :])
    return torch.tanh(torch.bmm(z, w["fc2_w"]) + w["fc2_b"][:, None, :])


def extras(pos: Tensor, vel: Tensor, att: Tensor, goal: Tensor, max_tilt_rad: float) -> Tensor:
    """The non-image inputs (B, 9) from world ENU pos, vel, goal (B, 3) and roll/pitch/yaw att (B, 3)."""
    yaw = att[:, 2]
    g = world_to_heading(goal - pos, yaw)
    dist = torch.linalg.vector_norm(g, dim=-1, keepdim=True)
    unit = g / dist.clamp_min(1e-6)
    v = world_to_heading(vel, yaw) / 3.0
    return torch.cat([unit, dist.clamp_max(5.0) / 5.0, v, att[:, :2] / max_tilt_rad], dim=-1)


@dataclass(frozen=True, slots=True)
class Policy:
    """What the network needs besides its weights: architecture, DVZ, airframe limits."""

    arch: GnnArch
    dvz: DvzParams
    airframe: Airframe

    @property
    def grid(self) -> DvzGrid:
        return DvzGrid(self.arch.n_theta, self.arch.n_phi)

    def command(self, out: Tensor) -> tuple[Tensor, Tensor]:
        """Network outputs in [-1, 1] (B, 3) -> body roll/pitch rates (B, 2) and climb rate (B,), in out's dtype."""
        af = self.airframe
        return out[:, :2] * af.max_body_rate_rad_s, out[:, 2] * af.max_vz_mps


def perceive(policy: Policy, dirs: Tensor, height_m: Tensor | None, vel: Tensor, yaw: Tensor,
             ranges: Tensor) -> tuple[Tensor, Tensor]:
    """Pooled occupancy (B, pool_phi, pool_theta) and intrusion (B,) from obstacle ranges (B, n_phi * n_theta)
    along dirs; height_m (B,) above flat ground (None: the ranges already hold the ground)."""
    a = policy.arch
    return zone(ranges.view(-1, a.n_phi, a.n_theta), height_m, world_to_heading(vel, yaw), dirs, policy.dvz,
                (a.pool_phi, a.pool_theta))


Perceive = Callable[[Policy, Tensor, Tensor | None, Tensor, Tensor, Tensor], tuple[Tensor, Tensor]]


def remember(hist: Tensor | None, occ: Tensor, history: int, rows: Tensor | None = None) -> Tensor:
    """The image history (B, history, h, w) after this tick's images occ for `rows` (None: every vehicle).

    The first tick fills the history with its image; vehicles not in rows repeat their last image."""
    if hist is None:
        return occ[:, None].expand(occ.shape[0], history, -1, -1).clone()
    if rows is None:
        newest = occ
    else:
        newest = hist[:, -1].clone()
        newest[rows] = occ
    return torch.cat([hist[:, 1:], newest[:, None]], dim=1)


@dataclass(frozen=True, slots=True)
class Step:
    """One policy tick: the new history (B, ...), the perceived rows' intrusion, the network outputs (B, 3)."""

    hist: Tensor
    intrusion: Tensor
    out: Tensor


def policy_step(policy: Policy, genomes: Tensor, hist: Tensor | None, ranges: Tensor, dirs: Tensor,
                height_m: Tensor | None, pos: Tensor, vel: Tensor, att: Tensor, goal: Tensor,
                rows: Tensor | None = None, see: Perceive = perceive) -> Step:
    """Range image -> DVZ -> CNN for B = M E vehicles (row b = m E + e; genomes (M, L)).

    ranges (R, n_phi * n_theta) for the R vehicles in `rows` (None: all B), their height_m (R,) or None;
    pos, vel, att (roll, pitch, yaw), goal (B, 3) of every vehicle: a vehicle not perceived this tick
    (finished, in training) acts on its last image. `see` is `perceive` or a compiled form of it.
    `policy.command(step.out)` scales the outputs to rates."""
    a = policy.arch
    v, yaw = (vel, att[:, 2]) if rows is None else (vel[rows], att[rows, 2])
    occ, intr = see(policy, dirs, height_m, v, yaw, ranges)
    hist = remember(hist, occ, a.history, rows)
    b, m = pos.shape[0], genomes.shape[0]
    ex = extras(pos, vel, att, goal, policy.airframe.max_tilt_rad)
    out = forward(a, genomes, hist.view(m, b // m, *hist.shape[1:]), ex.view(m, b // m, -1)).reshape(b, N_OUT)
    return Step(hist, intr, out)


@dataclass(frozen=True, slots=True)
class GnnModel:
    """A trained member: architecture, genome (L,), the DVZ and control settings it was trained with."""

    arch: GnnArch
    genome: Tensor
    dvz: dict[str, float]
    control_hz: float
    airframe: str
    meta: dict[str, object]

    def save(self, path: str | Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        header = {"format": FORMAT, "arch": asdict(self.arch), "dvz": self.dvz, "control_hz": self.control_hz,
                  "airframe": self.airframe, "meta": self.meta}
        torch.save({"header": json.dumps(header), "genome": self.genome.detach().to(torch.float32).clone()}, path)


def _unreadable(exc: Exception) -> str:
    """Why torch could not read a file, in our words: torch's own advice (load again with
    weights_only=False) runs arbitrary code from a file of unknown origin, and our format never needs it."""
    if isinstance(exc, pickle.UnpicklingError):
        return "it holds objects other than tensors and plain data (corrupt, or not a model file)"
    if isinstance(exc, EOFError | OSError) or "zip" in str(exc).lower():
        return "it is corrupt or truncated (not a complete torch archive)"
    first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    return type(exc).__name__ if "weights_only" in first else first


def load_model(path: str | Path, grid: tuple[int, int] | None = None) -> GnnModel:
    """Load a model file; grid (n_theta, n_phi), when given, must be the one the model was trained on."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"GNN model file {str(path)!r} not found (expected a companion-gnn/1 file for "
                         f"a {grid[0] if grid else 72} x {grid[1] if grid else 36} DVZ grid; train one "
                         f"with `companion train` or use models/gnn-72x36.pt)")
    try:
        with warnings.catch_warnings():      # torch warns about pickle protocols of files it cannot read anyway
            warnings.simplefilter("ignore")
            raw = torch.load(path, map_location="cpu", weights_only=True)
        header = json.loads(raw["header"])
        genome = raw["genome"]
        if header.get("format") != FORMAT:
            raise ModelError(f"{path}: format {header.get('format')!r}, expected {FORMAT!r}")
        arch = GnnArch(**header["arch"]).validate()
    except ModelError:
        raise
    except Exception as exc:  # any unreadable content: name the file
        raise ModelError(f"GNN model file {str(path)!r} is not a readable {FORMAT} file: {_unreadable(exc)}") from exc
    if grid is not None and (arch.n_theta, arch.n_phi) != tuple(grid):
        raise ModelError(f"GNN model file {str(path)!r} was trained on a {arch.n_theta} x {arch.n_phi} DVZ "
                         f"grid; the configured grid is {grid[0]} x {grid[1]}")
    if genome.shape != (arch.n_params,):
        raise ModelError(f"GNN model file {str(path)!r} holds {tuple(genome.shape)} weights; its architecture "
                         f"needs ({arch.n_params},)")
    if not bool(torch.isfinite(genome).all()):
        raise ModelError(f"GNN model file {str(path)!r} has non-finite weights")
    return GnnModel(arch, genome, dict(header["dvz"]), float(header["control_hz"]), str(header["airframe"]),
                    dict(header.get("meta", {})))
