"""3-D range-image perception: voxels joined into objects, structure kept still."""

from __future__ import annotations

import numpy as np

from companion.perception.tracker import Tracker, TrackerConfig, voxel_cluster


def test_touching_voxels_are_one_object_and_separate_ones_are_not() -> None:
    rng = np.random.default_rng(0)
    wall = np.column_stack([rng.uniform(-1, 1.5, 800), np.full(800, 2.3), rng.uniform(0.15, 0.7, 800)])
    pole = np.column_stack([rng.normal(3, 0.02, 200), rng.normal(3, 0.02, 200), rng.uniform(0.2, 2, 200)])
    ball = rng.normal([-2.0, 1.0, 1.0], 0.05, size=(100, 3))
    c, r, h = voxel_cluster(np.vstack([wall, pole, ball]), 0.3)
    assert len(c) == 3
    w = int(np.argmax(r))
    assert abs(c[w, 0] - 0.25) < 0.05 and abs(r[w] - 1.25) < 0.15 and abs(c[w, 2] + h[w] - 0.7) < 0.1
    tall = int(np.argmax(h))
    assert np.allclose(c[tall, :2], [3, 3], atol=0.05) and h[tall] > 0.8


def test_structure_wider_than_a_mover_gets_no_velocity() -> None:
    tr = Tracker(TrackerConfig())
    tr.update(np.array([[0.0, 2.3, 0.4], [3.0, 0.0, 1.0]]), np.array([1.2, 0.2]), 0.0, np.array([0.35, 0.2]))
    tr.update(np.array([[0.3, 2.3, 0.4], [3.1, 0.0, 1.0]]), np.array([1.1, 0.2]), 0.1, np.array([0.35, 0.2]))
    ob = tr.obstacles(0.1, 1.0)
    wide = int(np.argmax(ob.radius_m))
    assert np.all(ob.vel_mps[wide] == 0.0)                 # the wall's centre moved with the view
    assert ob.vel_mps[1 - wide, 0] > 0.15                  # the small one keeps its estimate
