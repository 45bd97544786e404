from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from sgm_odometry.geometry.se3 import transform_points
from sgm_odometry.labelmap import semantic_kitti
from sgm_odometry.simulation import LidarSimulator, make_route

from .conftest import FAST


def test_scan_shape_rings_and_labels(test_sim: LidarSimulator) -> None:
    f = test_sim.simulate(0)
    n = f.points.shape[0]
    assert f.points.dtype == np.float32 and f.points.shape == (n, 4)
    assert 80_000 < n < 64 * 2011
    assert f.semantic_raw.shape == f.instance_id.shape == f.ring.shape == (n,)
    assert np.all(np.diff(f.ring) >= 0) and f.ring[0] == 0 and f.ring[-1] == 63  # stored ring by ring
    known = set(semantic_kitti().raw_names)
    assert set(np.unique(f.semantic_raw).tolist()) <= known
    r = np.linalg.norm(f.points[:, :3], axis=1)
    assert r.min() > 0.8 and r.max() <= 120.0
    assert np.all(f.semantic_raw[r > 50.5] == 0)  # SemanticKITTI leaves > 50 m unlabelled
    assert np.all((f.points[:, 3] >= 0) & (f.points[:, 3] <= 1))
    # the ground is under the sensor: road points near z = -1.73 m
    road = f.points[(f.semantic_raw == 40) & (r < 10)]
    assert abs(np.median(road[:, 2]) + 1.73) < 0.15


def test_frames_are_deterministic_in_any_order(test_sim: LidarSimulator) -> None:
    a = test_sim.simulate(4)
    fresh = LidarSimulator(make_route("test", frames=6), seed=3, settings=FAST)
    b = fresh.simulate(4)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.labels, b.labels)
    other = LidarSimulator(make_route("test", frames=6), seed=4, settings=FAST).simulate(4)
    assert other.points.shape != a.points.shape or not np.array_equal(other.points, a.points)


def test_consecutive_scans_differ_by_noise_but_instances_persist(test_sim: LidarSimulator) -> None:
    f0, f1 = test_sim.simulate(0), test_sim.simulate(1)
    T0, T1 = f0.T_world_lidar, f1.T_world_lidar
    # (semantic, instance) identifies an object part (a tree's trunk and crown share the tree's id)
    l0, l1 = f0.labels, f1.labels
    shared = np.intersect1d(np.unique(l0[f0.instance_id > 0]), np.unique(l1[f1.instance_id > 0]))
    assert shared.size >= 5
    checked = 0
    for k in shared:
        m0, m1 = l0 == k, l1 == k
        if m0.sum() < 50 or m1.sum() < 50:
            continue
        if f0.semantic_raw[m0][0] >= 252:
            continue  # moving objects move
        w0 = transform_points(T0, f0.points[m0, :3])
        w1 = transform_points(T1, f1.points[m1, :3])
        # the same surface in the world: frame-1 points lie on frame-0 points of the same id (view shifts a bit)
        d, _ = cKDTree(w0).query(w1)
        assert np.median(d) < 0.5  # ring spacing at 30 m is ~0.26 m; another object would be metres away
        checked += 1
    assert checked >= 3
    # a static world seen again: the noise differs (no identical ranges)
    assert not np.array_equal(f0.points[:1000], f1.points[:1000])
