"""Routes from pose files: height drift between passes of one place is spread along the route (level_revisits)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sgm_odometry.geometry.se3 import se3_from_rt
from sgm_odometry.simulation import LidarSimulator, SimSettings, kitti00_calib, route_from_pose_file
from sgm_odometry.simulation.routes import level_revisits


def _loop(drift_m: float, laps: float = 1.15, radius_m: float = 40.0, step_m: float = 0.8) -> np.ndarray:
    """(N, 4, 4) LiDAR poses driving a circle ``laps`` times, the height drifting linearly by ``drift_m``."""
    n = int(laps * 2 * np.pi * radius_m / step_m)
    a = np.arange(n) * step_m / radius_m
    T = np.zeros((n, 4, 4))
    for k, ak in enumerate(a):
        yaw = ak + np.pi / 2
        R = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
        t = np.array([radius_m * np.cos(ak), radius_m * np.sin(ak), 1.73 + drift_m * k / (n - 1)])
        T[k] = se3_from_rt(R, t)
    return T


def _revisit_mismatch_m(T: np.ndarray) -> float:
    from scipy.spatial import cKDTree

    g = T[:, :3, 3] - 1.73 * T[:, :3, 2]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(g[:, :2], axis=0), axis=1))])
    pr = cKDTree(g[:, :2]).query_pairs(2.0, output_type="ndarray")
    pr = pr[np.abs(s[pr[:, 1]] - s[pr[:, 0]]) > 100.0]
    assert len(pr) > 10
    return float(np.max(np.abs(g[pr[:, 0], 2] - g[pr[:, 1], 2])))


def test_a_loop_that_comes_back_higher_meets_its_own_ground_and_the_correction_is_spread() -> None:
    T0 = _loop(drift_m=3.0)
    assert _revisit_mismatch_m(T0) > 2.5
    T, c = level_revisits(T0)
    assert _revisit_mismatch_m(T) < 0.1
    assert np.max(np.abs(np.diff(c))) < 0.02  # at most 2 cm per 0.8 m step: spread over the lap, not a wall
    np.testing.assert_array_equal(T[:, :3, :3], T0[:, :3, :3])  # rotations and the plane position stay
    np.testing.assert_array_equal(T[:, :2, 3], T0[:, :2, 3])
    assert abs(c[0]) < 0.05


def test_routes_without_revisits_and_stops_are_left_alone() -> None:
    T0 = _loop(drift_m=2.0, laps=0.8)  # no place passed twice
    T, c = level_revisits(T0)
    np.testing.assert_array_equal(T, T0)
    assert not np.any(c)
    stop = np.concatenate([T0[:50], np.repeat(T0[50:51], 300, axis=0), T0[51:]])  # 30 s at a light
    stop[:, 2, 3] += np.linspace(0.0, 0.5, len(stop))
    _, c_stop = level_revisits(stop)
    assert not np.any(c_stop)


def test_the_last_scan_of_a_drifting_loop_stands_on_its_ground(tmp_path: Path) -> None:
    calib = kitti00_calib()
    T = _loop(drift_m=3.0)
    cam = calib.camera_poses_from_lidar(T)
    f = tmp_path / "loop.txt"
    np.savetxt(f, cam[:, :3, :4].reshape(len(cam), 12))
    settings = SimSettings(neighbourhood_tiles=1, tile_cache=16, moving_objects=False)
    on_ground = []
    for level in (False, True):
        route = route_from_pose_file(f, level=level)
        frame = LidarSimulator(route, seed=2, settings=settings).simulate(len(route) - 1)
        r = np.linalg.norm(frame.points[:, :3], axis=1)
        ground = np.isin(frame.semantic_raw, (40, 44, 48, 49, 72))  # road, parking, sidewalk, other-ground, terrain
        near = ground & (r < 12.0)
        on_ground.append(float(np.mean(np.abs(frame.points[near, 2] + 1.73) < 0.3)))  # under the sensor's wheels
    assert on_ground[0] < 0.5 and on_ground[1] > 0.95, on_ground
