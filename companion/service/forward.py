"""A depth camera's frames to the autopilot (`[perception.depth] forward_to_autopilot`), so that its own
collision prevention (PX4's, ArduPilot's BendyRuler and simple avoidance) sees what the camera sees.

For each frame folded in (companion.service.depth) the service sends, from its own system and component ids:

- one OBSTACLE_DISTANCE: 72 sectors of 5 degrees, MAV_FRAME_BODY_FRD, angle_offset 0 (companion.perception.sectors:
  the nearest return's horizontal distance in each sector, max_distance + 1 where the view saw nothing, UINT16_MAX
  outside the view), min_distance / max_distance the camera's range in cm. Only returns above the ground
  (`[perception] ground_clear_m`) and within `[perception] half_height_m` of the vehicle's height count: the
  planar boundary the autopilot keeps is the flight level's.
- up to FORWARD_OBSTACLES OBSTACLE_DISTANCE_3D, the nearest obstacles the frame gave the tracker (each as its
  return nearest the vehicle), MAV_FRAME_BODY_FRD, obstacle_id 0, 1, ... within the frame, min_distance /
  max_distance the camera's range in m.

Both carry the frame's capture time on the autopilot's boot clock (time_usec, time_boot_ms), all of a frame's the
same, as ArduPilot's proximity library groups OBSTACLE_DISTANCE_3D into frames by it. One set per frame: at most
at the camera's rate. The service never reads these back: with forwarding on, its own (system_id, component_id)
is not a sensor source (companion.config.ServiceConfig.range_sources).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as M

from companion.mavlink.link import Link
from companion.perception.depth import DepthInputConfig
from companion.perception.sectors import SECTOR_DEG, nearest_obstacles_frd, sector_distances_cm, view_edges_deg
from companion.perception.tracker import TrackerConfig
from companion.service.depth import DepthFold
from companion.service.fusion import VehicleView

FORWARD_OBSTACLES = 8         # OBSTACLE_DISTANCE_3D per frame, at most
SENSOR_TYPE = M.MAV_DISTANCE_SENSOR_UNKNOWN


@dataclass
class Forwarder:
    """Sends each folded frame on the link (see the module's docstring); `frames` counts the frames sent."""

    link: Link
    cfg: DepthInputConfig
    perception: TrackerConfig
    view: VehicleView
    frames: int = 0

    def __call__(self, f: DepthFold) -> None:
        c, p = self.cfg, self.perception
        rel_z = f.body_m @ f.body_to_world[2]                  # each return's height above the vehicle (world)
        z = f.pos_m[2] + rel_z
        level = f.body_m[(z > p.ground_clear_m) & (np.abs(rel_z) <= p.half_height_m)]
        min_cm, max_cm = round(c.min_range_m * 100), min(round(c.max_range_m * 100), 65534)
        bins = sector_distances_cm(level, view_edges_deg(f.intr, c.mount_rpy_deg[2]), min_cm, max_cm)
        v = self.view
        boot_ms = max(0, round(v.sim_ms - (v.clock() - f.t_s) * 1000.0))
        mav = self.link.mav
        self.link.send(mav.obstacle_distance_encode(boot_ms * 1000, SENSOR_TYPE, bins.tolist(), round(SECTOR_DEG),
                                                    min_cm, max_cm, SECTOR_DEG, 0.0, M.MAV_FRAME_BODY_FRD))
        above = f.body_m[z > p.ground_clear_m] @ f.body_to_world.T + f.pos_m      # the returns the tracker got
        near = nearest_obstacles_frd(f.centres_m, f.radii_m, f.half_height_m, above, f.pos_m, f.body_to_world,
                                     FORWARD_OBSTACLES)
        for i, (x, y, zz) in enumerate(near.tolist()):
            self.link.send(mav.obstacle_distance_3d_encode(boot_ms, SENSOR_TYPE, M.MAV_FRAME_BODY_FRD, i, x, y, zz,
                                                           c.min_range_m, c.max_range_m))
        self.frames += 1
