"""The simulated forward depth camera: a D435-like stereo camera's depth image, from PyBullet's depth buffer.

Geometry (companion.core.camera): a pinhole camera of `width_px` x `height_px` spanning `hfov_deg` x `vfov_deg`
(a D435's 848 x 480 at 87 x 58 degrees by default), decimated by `decimation` (8: a 106 x 60 working image, K
scaled as realsense-ros's decimation filter scales it), mounted at `mount_m` with `mount_rpy_deg` in the body
frame (FLU). Each working pixel's depth is the nearest surface's distance along the optical axis (z) within
`min_range_m` to `max_range_m`, as a depth camera reports it.

Rendered with PyBullet's depth buffer (getCameraImage with ER_TINY_RENDERER, headless), not by batched rays: at the
working size (106 x 60) along random-dense's straight line the buffer took 1.9 ms a frame (p50) and the rays 27 ms
(rayTestBatch over 6360 rays, most of them near an obstacle's bounding sphere, so few are pruned), with the same
surfaces: over the pixels both see the depths differ by 3.5 cm (median), and 4 % of the pixels are seen by one and
not the other (silhouette edges, where the renderer's tessellated cylinders and spheres meet the exact shapes the
rays hit) (bench/depth-render-latest.json, bench/benchmarks/depth_render.py). At 30 Hz the rays would cost the
bridge four fifths of real time, the buffer a seventeenth. The renderer draws every body's collision shapes (the
obstacles have no other) as seen from the lens, so the near plane (`min_range_m`) must clear the vehicle's own
hull, as the default mount does; its depth buffer is turned back into metres along the optical axis.

Like a stereo camera's: depth noise grows with the square of the distance (std `noise_per_m` x z^2: a D435's
subpixel disparity error, about 0.08 px at its 50 mm baseline), a fraction `dropout` of the pixels read no depth
at random, pixels beyond range or nearer than `min_range_m` read 0, and so does the far side of each depth edge
steeper than `edge_m` (the occlusion shadow one imager sees and the other does not). Depth goes out in whole
millimetres (16UC1), 0 meaning no depth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from companion.core import ros2
from companion.core.camera import Intrinsics, optical_to_body
from companion.core.fields import Checked, Rule, bounded, checked, one_of, vector
from companion.core.state import FloatArray

if TYPE_CHECKING:      # PyBullet loads with the simulation, not with the config (a clean error first)
    from hil_bridge.body import RigidState

STAMP_CLOCKS = ("system", "sim")
NO_DEPTH_M = 1e6            # no depth, as a number for the edges' differences
FAR_PLANE = 1.0 - 1e-6      # a depth-buffer value from here on is the far plane: nothing within range


@dataclass(frozen=True, slots=True)
class DepthConfig(Checked):
    """[depth]: the simulated depth camera and the ROS 2 topics it publishes on (rmw_zenoh's keys)."""

    WHERE = "depth"
    RULES = (
        Rule("min_range_m", lambda c: c.min_range_m < c.max_range_m, "must be below max_range_m={max_range_m!r}"),
        Rule("width_px", lambda c: c.width_px >= c.decimation, "must be at least decimation={decimation}"),
        Rule("height_px", lambda c: c.height_px >= c.decimation, "must be at least decimation={decimation}"),
    )

    enabled: bool = False
    rate_hz: float = bounded(30.0, 1, 90, unit="Hz")
    width_px: int = bounded(848, 8, 4096)
    height_px: int = bounded(480, 8, 4096)
    decimation: int = bounded(8, 1, 64)
    hfov_deg: float = bounded(87.0, 10, 170, unit="deg")
    vfov_deg: float = bounded(58.0, 10, 170, unit="deg")
    min_range_m: float = bounded(0.2, 0.01, 10, unit="m")
    max_range_m: float = bounded(10.0, 0.1, 65, unit="m")      # 16UC1 in mm holds 65.535 m
    mount_m: tuple[float, float, float] = vector((0.1, 0.0, 0.0), 3, -360, 360, unit="m")     # body FLU
    mount_rpy_deg: tuple[float, float, float] = vector((0.0, 0.0, 0.0), 3, -360, 360, unit="deg")
    noise_per_m: float = bounded(0.004, 0, 1, unit="1/m")     # depth std = noise_per_m * z^2
    dropout: float = bounded(0.02, 0, 1, hi_open=True)
    edge_m: float = bounded(0.5, 0, 100, unit="m")            # 0: no occlusion shadow
    seed: int = 0
    domain_id: int = bounded(0, 0, ros2.MAX_DOMAIN_ID)
    image_topic: str = checked("/camera/camera/depth/image_rect_raw", problem=ros2.check_topic)
    info_topic: str = checked("/camera/camera/depth/camera_info", problem=ros2.check_topic)
    # "" publishes no PointCloud2
    points_topic: str = checked("", problem=lambda t: ros2.check_topic(t) if t else None)
    frame_id: str = checked("camera_depth_optical_frame", bool, "must not be empty")
    # header.stamp: "system" (the wall clock, as a ROS 2 driver) or "sim"
    stamp_clock: str = one_of("system", STAMP_CLOCKS)

    @property
    def intrinsics(self) -> Intrinsics:
        """The working image's nominal intrinsics (after decimation), centred; DepthCamera.intr is what the
        rendered image has and CameraInfo says."""
        full = Intrinsics.from_fov(self.width_px, self.height_px, self.hfov_deg, self.vfov_deg)
        return full.decimated(self.decimation)


@dataclass(frozen=True, slots=True)
class DepthImage:
    """One frame: the simulated time it was taken at and its depth in millimetres (height, width; 0 no depth)."""

    t_s: float
    depth_mm: NDArray[np.uint16]


@dataclass
class DepthCamera:
    """The camera on a vehicle of the PyBullet world `client_id`."""

    cfg: DepthConfig
    client_id: int
    rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        import pybullet as pb

        c = self.cfg.validate()
        self.rng = np.random.default_rng(c.seed)
        nominal = c.intrinsics
        # TINY_RENDERER samples pixel u at u - 0.5 and row v at v + 0.5 of a centred camera's (measured against
        # known geometry, tests/test_depth_camera.py): the image it renders has its principal point there
        self.intr = replace(nominal, cx_px=nominal.width_px / 2, cy_px=nominal.height_px / 2 - 1)
        self._to_body = optical_to_body(c.mount_rpy_deg)
        self._mount = np.array(c.mount_m)
        aspect = math.tan(math.radians(c.hfov_deg) / 2) / math.tan(math.radians(c.vfov_deg) / 2)
        self._proj = pb.computeProjectionMatrixFOV(c.vfov_deg, aspect, c.min_range_m, c.max_range_m,
                                                   physicsClientId=self.client_id)

    def depth_m(self, st: RigidState) -> FloatArray:
        """The noiseless depth (height, width) in metres along the optical axis; NaN: nothing within range."""
        import pybullet as pb

        c, intr = self.cfg, self.intr
        rot = np.array(st.rows)
        eye = st.pos_m + rot @ self._mount
        axes = rot @ self._to_body                 # the optical frame's axes in the world, as columns
        view = pb.computeViewMatrix(eye.tolist(), (eye + axes[:, 2]).tolist(), (-axes[:, 1]).tolist(),
                                    physicsClientId=self.client_id)
        _, _, _, buf, _ = pb.getCameraImage(intr.width_px, intr.height_px, view, self._proj,
                                            renderer=pb.ER_TINY_RENDERER, flags=pb.ER_NO_SEGMENTATION_MASK,
                                            physicsClientId=self.client_id)
        d = np.reshape(np.asarray(buf, dtype=np.float64), (intr.height_px, intr.width_px))
        near, far = c.min_range_m, c.max_range_m
        with np.errstate(divide="ignore"):
            z = far * near / (far - (far - near) * d)
        out: FloatArray = np.where(d < FAR_PLANE, z, np.nan)
        return out

    def capture(self, st: RigidState) -> DepthImage:
        """One frame as the camera gives it: noise, dropouts, the occlusion shadow, whole millimetres."""
        c = self.cfg
        z = self.depth_m(st)
        if c.noise_per_m > 0:
            z = z + self.rng.normal(0.0, 1.0, z.shape) * c.noise_per_m * z * z
        bad = ~((z >= c.min_range_m) & (z <= c.max_range_m))       # NaN (no hit) too
        if c.edge_m > 0:                  # the far side of a steep edge, either way along the row
            zf = np.where(np.isnan(z), NO_DEPTH_M, z)
            bad[:, 1:] |= zf[:, 1:] - zf[:, :-1] > c.edge_m
            bad[:, :-1] |= zf[:, :-1] - zf[:, 1:] > c.edge_m
        if c.dropout > 0:
            bad |= self.rng.uniform(size=z.shape) < c.dropout
        mm = np.where(bad, 0.0, np.rint(np.where(bad, 0.0, z) * 1000.0)).astype(np.uint16)
        return DepthImage(st.t_s, mm)
