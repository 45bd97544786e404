"""Simulator switches of session 14: crash barriers, kerb variety, per-laser intensity gains (on by default)."""

from __future__ import annotations

import dataclasses

import numpy as np

from sgm_odometry.cli.bench_sim_realism import _relief, _ring_intensity_step
from sgm_odometry.labelmap import semantic_kitti
from sgm_odometry.simulation import LidarSimulator, SimSettings, builtin_route, make_route
from sgm_odometry.simulation.world import FENCE, World, build_road_network

FAST = SimSettings(neighbourhood_tiles=1, tile_cache=16, guard_rails=False, ring_intensity_gain_sigma=0.0,
                   weak_laser_share=0.0, laser_intensity_drift_sigma=0.0)


def _road(**kw):  # type: ignore[no-untyped-def]
    return build_road_network(builtin_route("demo").T_world_lidar, 5, **kw)


def test_switches_off_keep_the_road_network_as_before() -> None:
    assert SimSettings().guard_rails and SimSettings().kerb_variety and SimSettings().ring_intensity_gain_sigma > 0
    road = _road()
    assert road.curb_m is None and road.guard_rail is None


def test_guard_rails_run_along_the_road_edge_where_there_is_no_parking() -> None:
    road = _road(guard_rails=True)
    rail = road.guard_rail
    assert rail.shape == (road.xy.shape[0], 2) and 0.02 < rail.mean() < 0.4
    assert not np.any(rail & (road.parking_m > 0)[:, None])
    assert not np.any(rail & road.open_land[:, None])
    w = World(road, 5)
    # a tile the rail on the right passes through
    i = np.flatnonzero(rail[:, 1] & np.r_[rail[1:, 1], False])[10]
    normal = -np.array([-road.tangent[i, 1], road.tangent[i, 0]])  # the right side
    p = road.xy[i] + normal * (road.road_half_m[i] + World.RAIL_OFFSET_M)
    t = w.tile(*w.tile_index(p))
    m = t.mesh
    fence = m.semantic == FENCE
    v = m.vertices[m.triangles[fence]].reshape(-1, 3).astype(np.float64)
    near = np.linalg.norm(v[:, :2] - p, axis=1) < 2.0
    assert near.sum() >= 8, "a beam and a post at the rail's position"
    h = v[near, 2] - w._terrain_height(v[near, :2])  # on the kerb where a sidewalk follows
    assert h.min() > -0.05 and h.max() < World.RAIL_BOTTOM_M + World.RAIL_BEAM_M + 0.05
    d, idx = road.query(v[near, :2])
    da, ia = road.query(v[:, :2])
    assert np.all(da > road.road_half_m[ia] - 0.05), "no barrier stands on a street"
    off = d - road.road_half_m[idx]
    assert abs(np.median(off) - World.RAIL_OFFSET_M) < 0.15 and off.min() > 0.2


def test_guard_rails_show_in_a_scan_as_low_fence_and_can_be_turned_off() -> None:
    route = builtin_route("demo")
    road = _road(guard_rails=True)
    frame = int(np.flatnonzero(road.guard_rail.any(axis=1))[40])  # about 1 m per sample, ~0.75 m per frame
    p = route.T_world_lidar[:, :2, 3]
    d = np.linalg.norm(p - road.xy[frame], axis=1)
    i = int(np.argmin(d))
    on = LidarSimulator(route, seed=5, settings=dataclasses.replace(FAST, guard_rails=True)).simulate(i)
    off = LidarSimulator(route, seed=5, settings=FAST).simulate(i)
    lut = semantic_kitti().learning_lut
    fence_on = lut[on.semantic_raw.astype(np.int64)] == 14
    fence_off = lut[off.semantic_raw.astype(np.int64)] == 14
    assert fence_on.sum() > fence_off.sum() + 500
    new = on.points[fence_on]
    assert np.median(new[:, 2]) < -0.8  # below 1 m above the ground (sensor 1.73 m up)


def test_kerb_variety_makes_some_sidewalks_flush_and_others_higher() -> None:
    road = _road(kerb_variety=True)
    c = road.curb_m
    assert c.min() >= 0.0 and c.max() <= 0.16 + 1e-9
    assert 0.08 < np.mean(c < 0.04) < 0.4  # flush sidewalks on some streets
    assert np.ptp(c[c >= 0.04]) > 0.04  # kerbs of several heights
    w = World(road, 5)
    side = np.flatnonzero(road.sidewalk_m > 0)
    i = side[np.argmin(c[side])], side[np.argmax(c[side])]
    for k in i:
        normal = np.c_[-road.tangent[k, 1], road.tangent[k, 0]]
        on_walk = road.xy[k] + normal[0] * (road.road_half_m[k] + road.parking_m[k] + 0.5 * road.sidewalk_m[k])
        step = w._terrain_height(on_walk[None])[0] - road.ground_height(on_walk[None])[0]
        assert abs(step - c[k]) < 0.02


def test_ring_intensity_gains_make_the_rings_read_unlike_and_leave_geometry_alone() -> None:
    route = make_route("test", frames=4)
    on = LidarSimulator(route, seed=1, settings=dataclasses.replace(FAST, ring_intensity_gain_sigma=0.1)).simulate(1)
    off = LidarSimulator(route, seed=1, settings=FAST).simulate(1)
    np.testing.assert_array_equal(on.points[:, :3], off.points[:, :3])
    lut = semantic_kitti().learning_lut
    steps = []
    for f in (on, off):
        train = lut[f.semantic_raw.astype(np.int64)]
        _, _, cls, inten = _relief(f.points, train)
        steps.append(_ring_intensity_step(inten, cls == 9))  # road
    assert steps[0] > steps[1] + 0.03
    sim = LidarSimulator(route, seed=1, settings=dataclasses.replace(FAST, ring_intensity_gain_sigma=0.1))
    assert sim.ring_intensity_gain.shape == (64,) and 0.05 < np.std(np.log(sim.ring_intensity_gain)) < 0.15
