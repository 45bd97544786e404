"""Session-12 simulator: recessed facade windows and the right-hand lane offset."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sgm_odometry.simulation import LidarSimulator, SimSettings, builtin_route, make_route
from sgm_odometry.simulation.facades import (ROOM_DEPTH_M, WINDOW_BLIND, WINDOW_GLASS, WINDOW_LOST, window_extra_range,
                                             window_mask)
from sgm_odometry.simulation.world import BUILDING, World, build_road_network

FAST = SimSettings(neighbourhood_tiles=1, tile_cache=16)


def _wall_grid(normal_xy: tuple[float, float], n: int = 40000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(n,3) points on a 60 m x 20 m wall whose normal is ``normal_xy``, and their normals."""
    rng = np.random.default_rng(seed)
    nx, ny = normal_xy
    t = np.array([-ny, nx])
    a = rng.uniform(-30, 30, n)
    z = rng.uniform(0, 20, n)
    p = np.c_[t[0] * a + 5 * nx, t[1] * a + 5 * ny, z]
    return p, np.tile(np.array([nx, ny, 0.0], np.float32), (n, 1))


def test_windows_cover_part_of_a_wall_in_a_grid_fixed_per_building() -> None:
    p, nrm = _wall_grid((0.6, 0.8))
    masks = {i: window_mask(p, nrm, np.full(p.shape[0], i), seed=0) for i in range(1, 41)}
    windowed = [i for i, (on, _) in masks.items() if on.any()]
    assert 28 <= len(windowed) <= 40  # WINDOWED_SHARE 0.85 of 40 buildings
    for i in windowed:
        on, depth = masks[i]
        assert 0.08 < float(on.mean()) < 0.5
        assert np.all((depth >= 0.10) & (depth <= 0.25 + ROOM_DEPTH_M[1]))
    a, b = windowed[:2]
    assert not np.array_equal(masks[a][0], masks[b][0])  # each building has its own grid
    np.testing.assert_array_equal(masks[a][0], window_mask(p, nrm, np.full(p.shape[0], a), seed=0)[0])
    assert not np.array_equal(masks[a][0], window_mask(p, nrm, np.full(p.shape[0], a), seed=1)[0])


def test_roofs_and_floors_have_no_windows() -> None:
    p, _ = _wall_grid((1.0, 0.0))
    up = np.tile(np.array([0.0, 0.0, 1.0], np.float32), (p.shape[0], 1))
    for i in range(1, 10):
        on, _ = window_mask(p, up, np.full(p.shape[0], i), 0)
        assert not on.any()


def test_each_window_returns_from_one_static_depth() -> None:
    p, nrm = _wall_grid((1.0, 0.0), n=200000)
    on, depth = window_mask(p, nrm, np.full(p.shape[0], 7), seed=2)
    assert on.any()
    # windows: blocks of the grid; within one window (same cell) every hit has the same depth
    along = p[on, 1]
    z = p[on, 2]
    d = depth[on]
    cells = np.unique(np.c_[np.floor(along / 0.05), np.floor(z / 0.05)], axis=0, return_inverse=True)[1].ravel()
    spread = np.array([np.ptp(d[cells == c]) for c in np.unique(cells)[:200]])
    assert np.all(spread < 1e-9)
    recess = float(d.min())
    kinds = np.unique(np.round(d - recess, 6))
    assert kinds.size >= 3  # blinds, glass and rooms at several depths
    assert kinds.max() <= ROOM_DEPTH_M[1] + 1e-6


def test_window_returns_are_lost_or_come_from_the_windows_depth() -> None:
    rng = np.random.default_rng(0)
    n = 60000
    on = np.zeros(n, bool)
    on[: n // 2] = True
    extra = window_extra_range(on, np.full(n, 2.0), np.full(n, 1.0, np.float32), rng)
    assert np.all(extra[n // 2:] == 0)
    w = extra[: n // 2]
    assert abs(np.isinf(w).mean() - WINDOW_LOST) < 0.01
    np.testing.assert_allclose(w[np.isfinite(w)], 2.0)
    # at grazing incidence the depth is longer along the ray (cos clipped at 0.2)
    g = window_extra_range(np.ones(2000, bool), np.full(2000, 0.2), np.full(2000, 0.1, np.float32), rng)
    np.testing.assert_allclose(g[np.isfinite(g)], 1.0, rtol=1e-6)
    assert 0 < WINDOW_BLIND + WINDOW_GLASS < 1


def test_windows_reach_the_scans_and_can_be_turned_off() -> None:
    route = make_route("test", frames=4)
    on = LidarSimulator(route, seed=1, settings=FAST).simulate(1)
    off = LidarSimulator(route, seed=1, settings=dataclasses.replace(FAST, facade_windows=False)).simulate(1)
    b_on = int(np.sum(on.semantic_raw == BUILDING))
    b_off = int(np.sum(off.semantic_raw == BUILDING))
    assert b_off > 2000
    assert b_on < b_off  # lost returns on glass
    r_on = np.linalg.norm(on.points[on.semantic_raw == BUILDING, :3], axis=1)
    r_off = np.linalg.norm(off.points[off.semantic_raw == BUILDING, :3], axis=1)
    assert np.mean(r_on) > np.mean(r_off)  # returns from inside the rooms


def test_the_route_keeps_to_the_right_of_the_centreline() -> None:
    T = builtin_route("demo").T_world_lidar
    centred = build_road_network(T, 5, lane_offset_m=0.0)
    right = build_road_network(T, 5, lane_offset_m=1.6)
    assert right.lane_offset_m == 1.6
    p = T[::50, :2, 3]
    d0, _ = centred.query(p)
    d1, idx = right.query(p)
    assert np.median(d0) < 0.5 and abs(np.median(d1) - 1.6) < 0.2  # samples every 1 m along the street
    # the centreline lies to the left of the driving direction
    fwd = T[::50, :2, 0]
    off = right.xy[idx] - p
    assert np.median(fwd[:, 0] * off[:, 1] - fwd[:, 1] * off[:, 0]) > 1.0
    # cars in the ego's lane drive on the route, not on the centreline (t = 5 s: one is present, seed 5)
    lead = World(right, 5)._lane_traffic(5.0, 500.0, np.array([1e9, 1e9]))
    assert lead.n_triangles
    c = lead.vertices.reshape(-1, 3)[:, :2].mean(0)
    assert np.min(np.linalg.norm(T[:, :2, 3] - c, axis=1)) < 1.0


def test_the_ground_lies_under_the_route_on_steep_kitti_poses() -> None:
    from tests.real_data import KITTI_META, require_real

    from sgm_odometry.config import load_config
    from sgm_odometry.datasets.synthetic import SyntheticDataset

    require_real()
    cfg = load_config(None)
    ds = SyntheticDataset(poses_file=KITTI_META / "poses" / "08.txt", frames=60, seed=8, sequence="08",
                          config=cfg.simulation)
    T = next(v for v in vars(ds).values() if isinstance(v, LidarSimulator)).route.T_world_lidar
    road = build_road_network(T, 8, lane_offset_m=1.6)
    ground_m = T[:, 2, 3] - 1.73
    err = np.abs(road.ground_height(T[:, :2, 3]) - ground_m)
    assert float(err.max()) < 0.3
    # and the scans see the street: no frame has its sensor under the ground mesh (it did at frames 22 and 24)
    counts = [ds.scan(i).points.shape[0] for i in range(18, 30)]
    assert min(counts) > 60000, counts
