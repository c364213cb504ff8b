"""The bridge's simulated depth camera: depth where the world puts it, a stereo camera's noise and holes, and its
config (TOML, flags, every field checked)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion.core.camera import Intrinsics, deproject, optical_to_body
from companion.core.errors import ConfigError
from companion.core.frames import euler_to_quat, quat_to_rows
from companion.vehicle.airframe import load_airframe
from companion.world.scenario import parse_scenario
from hil_bridge.body import RigidState
from hil_bridge.cli import build_parser, config_from_args
from hil_bridge.config import load_config
from hil_bridge.depth import DepthCamera, DepthConfig
from hil_bridge.physics import Physics


def _pose(pos: tuple[float, float, float], yaw: float, pitch: float = 0.0) -> RigidState:
    q = euler_to_quat(0.0, pitch, yaw)
    return RigidState(0.0, pos, (0.0, 0.0, 0.0), tuple(q.tolist()), (0.0, 0.0, 0.0), (0.0, pitch, yaw),
                      quat_to_rows(*q.tolist()))


def _world(obstacles: list[dict[str, object]]) -> Physics:
    sc = parse_scenario({"name": "t", "start_m": [0, 0, 1], "goal_m": [0, 9, 1], "obstacle": obstacles}, "t")
    return Physics(sc, load_airframe(), spawn_on_ground=False)


def _wall(name: str, x: float, y: float, width: float) -> dict[str, object]:
    return {"name": name, "shape": "box", "centre_m": [x, y, 1.5], "size_m": [width, 0.2, 3.0]}


def test_depth_is_the_distance_along_the_optical_axis_to_what_the_world_holds() -> None:
    """A wall 3 m north (its face at 2.9 m) of a vehicle facing north: the noiseless depth is 2.9 m less the
    mount's 0.1 m across the whole wall, not the longer range along the slanted rays; deprojected and put in
    the world it lies on the wall's face; above the horizon beyond the wall's top nothing is seen."""
    ph = _world([_wall("w", 0.0, 3.0, 8.0)])
    try:
        cam = DepthCamera(DepthConfig(enabled=True), ph.cid)
        st = _pose((0.0, 0.0, 1.0), math.pi / 2)
        z = cam.depth_m(st)
        assert z.shape == (60, 106)
        on_wall = z[20:40, 10:96]
        assert np.all(np.isfinite(on_wall))
        assert np.allclose(on_wall, 2.8, atol=0.02)
        pts = deproject(np.nan_to_num(z), cam.intr, 1, 0.2, 10.0)
        rot = np.array(st.rows)
        world = st.pos_m + rot @ np.array([0.1, 0.0, 0.0]) + (pts @ optical_to_body((0.0, 0.0, 0.0)).T) @ rot.T
        wall = world[world[:, 2] > 0.2]                 # the ground's points aside
        assert np.allclose(wall[:, 1], 2.9, atol=0.03)
        assert abs(float(np.median(wall[:, 0]))) < 0.1
    finally:
        ph.close()


def test_a_pitched_mount_looks_down_and_the_sky_reads_no_depth() -> None:
    """Pitched 30 degrees down at 1 m over an empty world, the principal point meets the ground 2 m along the
    axis, and every pixel deprojected with the camera's intrinsics (K, as CameraInfo says) lands on the ground;
    level, the image above the horizon sees nothing."""
    ph = _world([])
    try:
        cam = DepthCamera(DepthConfig(enabled=True, mount_m=(0.0, 0.0, 0.0), mount_rpy_deg=(0.0, 30.0, 0.0)),
                          ph.cid)
        st = _pose((0.0, 0.0, 1.0), 0.0)
        z = cam.depth_m(st)
        i = cam.intr
        assert z[round(i.cy_px), round(i.cx_px)] == pytest.approx(2.0, rel=0.005)
        pts = deproject(np.nan_to_num(z), i, 1, 0.2, 10.0)
        world = st.pos_m + pts @ optical_to_body((0.0, 30.0, 0.0)).T
        assert len(world) > 0.85 * z.size              # all but the rows that reach past 10 m
        assert np.abs(world[:, 2]).max() < 0.03 * np.abs(world[:, 0]).max()
        assert np.median(np.abs(world[:, 2])) < 0.01
        level = DepthCamera(DepthConfig(enabled=True), ph.cid).depth_m(st)
        assert np.all(np.isnan(level[:29]))
        assert np.all(np.isfinite(level[40:]))
    finally:
        ph.close()


def test_noise_grows_with_the_square_of_the_distance_and_holes_read_zero() -> None:
    """Two walls, 1.8 m and 5.8 m from the lens: the depth's spread over frames grows about ten-fold
    ((5.8 / 1.8)^2 = 10.4); the sky, the edge between the walls' silhouettes and a few per cent of dropouts are
    0, and every depth is whole millimetres."""
    ph = _world([_wall("near", -1.5, 2.0, 2.0), _wall("far", 0.0, 6.0, 6.0)])
    try:
        cfg = DepthConfig(enabled=True, dropout=0.05, seed=3)
        cam = DepthCamera(cfg, ph.cid)
        st = _pose((0.0, 0.0, 1.0), math.pi / 2)
        clean = cam.depth_m(st)
        frames = np.stack([cam.capture(st).depth_mm for _ in range(60)]).astype(np.float64) / 1000.0
        near = np.abs(clean - 1.8) < 0.02
        far = np.abs(clean - 5.8) < 0.05
        assert near.sum() > 50 and far.sum() > 50

        def spread(mask: np.ndarray) -> float:
            vals = np.where(frames > 0, frames, np.nan)[:, mask]
            vals = vals[:, np.count_nonzero(np.isfinite(vals), axis=0) >= 10]   # the shadow's pixels read none
            return float(np.median(np.nanstd(vals, axis=0)))

        ratio = spread(far) / spread(near)
        assert 7.0 < ratio < 15.0
        assert spread(far) == pytest.approx(0.004 * 5.8 ** 2, rel=0.35)
        sky = np.isnan(clean)
        assert np.all(frames[:, sky] == 0)
        holes = (frames[:, near | far] == 0).mean()
        assert 0.03 < holes < 0.12                     # the dropouts (and the shadow next to the silhouettes)
        wall = clean < 2.2                             # the near wall, its face and its end
        beside = np.zeros_like(near)                   # beside a pixel of the near wall, along the row
        beside[:, 1:] |= wall[:, :-1]
        beside[:, :-1] |= wall[:, 1:]
        shadow = far & beside
        rim = wall & (np.roll(far, 1, axis=1) | np.roll(far, -1, axis=1))
        assert shadow.sum() > 10 and rim.sum() > 10
        assert np.all(frames[:, shadow] == 0)          # the far side of the edge: the occlusion shadow
        assert (frames[:, rim] > 0).mean() > 0.9       # the near side keeps its depth (dropouts aside)
    finally:
        ph.close()


def test_depth_config_from_toml_and_flags_every_field_checked(tmp_path: Path) -> None:
    toml = tmp_path / "b.toml"
    toml.write_text('[zenoh]\nenabled = true\n[depth]\nenabled = true\nrate_hz = 15\nmount_rpy_deg = [0, 10, 0]\n'
                    'points_topic = "/camera/camera/depth/color/points"\n')
    cfg = load_config(toml)
    assert cfg.depth.enabled and cfg.depth.rate_hz == 15.0 and cfg.depth.mount_rpy_deg == (0.0, 10.0, 0.0)
    assert cfg.depth.intrinsics == Intrinsics.from_fov(848, 480, 87.0, 58.0).decimated(8)
    args = build_parser().parse_args(["--depth-camera", "--depth-hz", "20"])
    flagged = config_from_args(args)
    assert flagged.depth.enabled and flagged.zenoh.enabled and flagged.depth.rate_hz == 20.0
    for table, needle in (('[depth]\nhfov_deg = 200', "depth.hfov_deg=200"),
                          ('[depth]\nmin_range_m = 5.0\nmax_range_m = 4.0', "depth.min_range_m=5.0"),
                          ('[depth]\nimage_topic = "/camera/1x"', "depth.image_topic='/camera/1x'"),
                          ('[depth]\nstamp_clock = "gps"', "depth.stamp_clock='gps'"),
                          ('[depth]\nmount_m = [0, 0]', "depth.mount_m"),
                          ('[depth]\nenabled = true', "needs zenoh.enabled = true"),
                          ('[depth]\nrate = 30', "unknown field(s) ['rate'] in [depth]")):
        toml.write_text(table + "\n")
        with pytest.raises(ConfigError, match=needle.replace("[", r"\[").replace("]", r"\]").replace("(", r"\(")
                           .replace(")", r"\)")):
            load_config(toml)
