"""Wire formats and Zenoh session settings shared by the bridge and the service (a leaf module).

Zenoh: every session gets an explicit config: peer mode, multicast and gossip scouting off, and
tcp/127.0.0.1 endpoints unless the user names others. Key expressions:
  companion/<vehicle>/range_image     dense range image (a 3-D scanner or depth camera driver)
  companion/<vehicle>/state           the service's state; in a fleet also its intent (PeerState, JSON)
  hil_bridge/<vehicle>/ground_truth   the simulator's per-step truth (JSON)
Range image payload: a little-endian header (magic b"RIMG", version, elevation bins, azimuth bins,
time, vehicle position ENU, attitude quaternion ENU/FLU (w, x, y, z)) followed by el x az float32
ranges in metres, row-major from the lowest elevation, azimuth clockwise from forward (body FRD);
NaN means no return within range.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.core.state import FloatArray

RANGE_IMAGE_MAGIC = b"RIMG"
_HEADER = struct.Struct("<4sBHHd3d4d")


def range_image_key(vehicle: str) -> str:
    return f"companion/{vehicle}/range_image"


def ground_truth_key(vehicle: str) -> str:
    return f"hil_bridge/{vehicle}/ground_truth"


@dataclass(frozen=True, slots=True)
class RangeImage:
    t_s: float
    pos_m: FloatArray          # (3,) ENU at capture
    quat: FloatArray           # (4,) body FLU in ENU, (w, x, y, z)
    ranges_m: FloatArray       # (el_bins, az_bins)

    def encode(self) -> bytes:
        el, az = self.ranges_m.shape
        head = _HEADER.pack(RANGE_IMAGE_MAGIC, 1, el, az, self.t_s, *self.pos_m.tolist(), *self.quat.tolist())
        return head + np.ascontiguousarray(self.ranges_m, dtype="<f4").tobytes()

    @classmethod
    def decode(cls, data: bytes) -> RangeImage:
        if len(data) < _HEADER.size:
            raise ValueError(f"range image too short: {len(data)} bytes")
        magic, version, el, az, t, *rest = _HEADER.unpack_from(data)
        if magic != RANGE_IMAGE_MAGIC or version != 1:
            raise ValueError(f"not a version-1 range image (magic {magic!r}, version {version})")
        body = data[_HEADER.size:]
        if len(body) != el * az * 4 or el == 0 or az == 0:
            raise ValueError(f"range image body is {len(body)} bytes, header says {el} x {az} float32")
        ranges = np.frombuffer(body, dtype="<f4").reshape(el, az).astype(np.float64)
        return cls(float(t), np.array(rest[:3]), np.array(rest[3:7]), ranges)


def state_key(vehicle: str) -> str:
    return f"companion/{vehicle}/state"


STATE_KEYS = "companion/*/state"
MAX_PEER_SPEED_MPS = 50.0
MAX_PEER_RADIUS_M = 10.0


def vehicle_of_key(key: str) -> str | None:
    """The <vehicle> of companion/<vehicle>/state (None for any other key)."""
    parts = str(key).split("/")
    return parts[1] if len(parts) == 3 and parts[0] == "companion" and parts[2] == "state" and parts[1] else None


@dataclass(frozen=True, slots=True)
class PeerState:
    """What a fleet's vehicle shares each tick: where it is (ENU), the velocity it chose (its intent), its hull
    radius, and whether it takes its half of an avoidance (False: holding at its goal or in a failsafe)."""

    t_s: float
    pos_m: tuple[float, float, float]
    intent_mps: tuple[float, float, float]
    radius_m: float
    yields: bool

    def as_dict(self) -> dict[str, Any]:
        return {"t_s": self.t_s, "pos_m": list(self.pos_m), "intent_mps": list(self.intent_mps),
                "radius_m": self.radius_m, "yields": self.yields}

    @classmethod
    def decode(cls, payload: bytes) -> PeerState:
        """A state message's fleet fields, each checked (ValueError names the field)."""
        try:
            d = json.loads(payload)
        except (UnicodeDecodeError, ValueError):
            raise ValueError("peer state is not JSON") from None
        if not isinstance(d, dict):
            raise ValueError("peer state must be a JSON object")

        def vec(name: str, limit: float) -> tuple[float, float, float]:
            v = d.get(name)
            if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, int | float) and not isinstance(x, bool)
                                                                 and abs(x) <= limit for x in v)):
                raise ValueError(f"peer state {name}={v!r} must be 3 finite numbers within {limit:g}")
            return float(v[0]), float(v[1]), float(v[2])

        t, r, y = d.get("t_s"), d.get("radius_m"), d.get("yields")
        if not (isinstance(t, int | float) and not isinstance(t, bool) and abs(t) < 1e9):
            raise ValueError(f"peer state t_s={t!r} must be a finite number")
        if not (isinstance(r, int | float) and not isinstance(r, bool) and 0 < r <= MAX_PEER_RADIUS_M):
            raise ValueError(f"peer state radius_m={r!r} must be in (0, {MAX_PEER_RADIUS_M:g}] m")
        if not isinstance(y, bool):
            raise ValueError(f"peer state yields={y!r} must be true or false")
        return cls(float(t), vec("pos_m", 1e5), vec("intent_mps", MAX_PEER_SPEED_MPS), float(r), y)


def encode_json(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def zenoh_config(listen: list[str] | None = None, connect: list[str] | None = None) -> Any:
    """A Zenoh config that never scouts the network: peer mode, multicast and gossip off, explicit endpoints.

    Raises ImportError naming the package when Zenoh is not installed.
    """
    try:
        import zenoh
    except ImportError as e:  # pragma: no cover - the package is a core dependency
        raise ImportError("Zenoh telemetry needs the eclipse-zenoh package: pip install eclipse-zenoh") from e
    for ep in (listen or []) + (connect or []):
        if not ep.startswith(("tcp/", "udp/", "unixsock-stream/")):
            raise ValueError(f"zenoh endpoint {ep!r} must look like tcp/127.0.0.1:PORT")
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(listen or []))
    conf.insert_json5("connect/endpoints", json.dumps(connect or []))
    return conf
