from __future__ import annotations

import numpy as np

from sgm_odometry.simulation import builtin_route
from sgm_odometry.simulation.meshes import GROUND
from sgm_odometry.simulation.world import TILE_PERIOD, World, build_road_network, hash01


def _world(seed: int = 5) -> World:
    return World(build_road_network(builtin_route("demo").T_world_lidar, seed), seed)


def test_hash_is_a_pure_function() -> None:
    a = hash01(1, 2, np.arange(-5, 5), np.full(10, 7))
    b = hash01(1, 2, np.arange(-5, 5), np.full(10, 7))
    c = hash01(2, 2, np.arange(-5, 5), np.full(10, 7))
    np.testing.assert_array_equal(a, b)
    assert np.all((a >= 0) & (a < 1)) and not np.allclose(a, c)


def test_tiles_do_not_depend_on_generation_order() -> None:
    w1, w2 = _world(), _world()
    t1 = w1.tile(1, 0)
    for k in (3, 2, 0, -1):
        w2.tile(k, 0)
    t2 = w2.tile(1, 0)
    np.testing.assert_array_equal(t1.mesh.vertices, t2.mesh.vertices)
    np.testing.assert_array_equal(t1.mesh.instance, t2.mesh.instance)
    np.testing.assert_array_equal(t1.raster, t2.raster)
    assert t1.n_objects > 0


def test_objects_stay_off_the_road_and_have_distinct_ids() -> None:
    w = _world()
    t = w.tile(2, 0)  # on the first street of the demo route
    m = t.mesh
    obj = m.semantic != GROUND
    v = m.vertices[m.triangles[obj]].reshape(-1, 3).astype(np.float64)
    d, idx = w.road.query(v[:, :2])
    low = v[:, 2] < w.road.ground_height(v[:, :2]) + 3.0  # tree crowns may overhang the road higher up
    assert np.all(d[low] > w.road.road_half_m[idx][low] - 0.05)
    assert np.unique(m.instance[obj]).size >= 10
    assert set(np.unique(m.semantic[obj]).tolist()) <= {10, 11, 18, 20, 30, 50, 51, 70, 71, 80, 81, 99}
    codes = np.unique(t.raster)
    assert 0 in codes  # road cells


def test_moving_objects_move_and_use_moving_ids() -> None:
    w = _world()
    found = False
    for s in np.arange(50.0, 1800.0, 150.0):
        xy, _, _ = w.road.at_arclength(np.array([s]))
        a = w.moving_mesh(10.0, float(s), xy[0] + 100.0)
        b = w.moving_mesh(10.5, float(s), xy[0] + 100.0)
        if a.n_triangles and a.n_triangles == b.n_triangles:
            found = True
            assert set(np.unique(a.semantic).tolist()) <= set(range(252, 260))
            assert np.all(a.instance > TILE_PERIOD**2 * 256)  # above every static id
            moved = np.linalg.norm(a.vertices - b.vertices, axis=1)
            assert moved.max() > 0.3  # 0.5 s at >= 0.8 m/s
            break
    assert found, "no moving objects anywhere along the demo route"


def test_density_varies_and_open_land_has_few_objects() -> None:
    w = _world(seed=0)
    road = w.road
    assert road.open_land.any() and (road.urbanity > 0.62).any()  # the demo route crosses fields and town

    def objects_near(i: int) -> int:
        ix, iy = w.tile_index(road.xy[i])
        return w.tile(ix, iy).n_objects

    open_i = np.flatnonzero(road.open_land)
    urban_i = np.flatnonzero(road.urbanity > 0.62)
    # tiles whose whole street stretch is open land vs urban
    n_open = np.median([objects_near(i) for i in open_i[len(open_i) // 2:: max(len(open_i) // 8, 1)][:4]])
    n_urban = np.median([objects_near(i) for i in urban_i[:: max(len(urban_i) // 4, 1)][:4]])
    assert n_open * 3 < n_urban


def test_stuff_instance_ids_can_be_switched_off() -> None:
    road = build_road_network(builtin_route("demo").T_world_lidar, 5)
    w = World(road, 5, stuff_instance_ids=False)
    m = w.tile(2, 0).mesh
    stuff = np.isin(m.semantic, [50, 51, 70, 71, 80, 81])
    things = np.isin(m.semantic, [10, 11, 18, 20, 30])
    assert stuff.any() and np.all(m.instance[stuff] == 0)
    assert not things.any() or np.all(m.instance[things] > 0)
