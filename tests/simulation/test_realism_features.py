"""Realism features of the world and sensor: glass pass-through, sidewalk breaks, separate buildings."""

from __future__ import annotations

import types

import numpy as np
from scipy import ndimage

from sgm_odometry.simulation import LidarSimulator, SimSettings, builtin_route, make_route
from sgm_odometry.simulation.meshes import MeshBatch, boxes
from sgm_odometry.simulation.sensor import GLASS_RETURN_PROB, MESH_FENCE_RETURN_PROB
from scipy.spatial import cKDTree

from sgm_odometry.simulation.world import (
    _RASTER_CODES,
    BUILDING,
    CAR,
    FENCE,
    LAYERS,
    SIDEWALK,
    RoadNetwork,
    World,
    build_road_network,
    place_layer,
)


def _glass_scene() -> types.SimpleNamespace:
    """A car window (glass, x = 5 m) in front of a building wall (x = 10 m)."""
    import open3d as o3d

    mb = MeshBatch.concat([
        boxes(np.array([[5.0, 0.0, -5.0]]), np.array([[0.02, 20.0, 10.0]]), np.zeros(1), CAR, 7, -0.2),
        boxes(np.array([[10.0, 0.0, -5.0]]), np.array([[0.5, 20.0, 10.0]]), np.zeros(1), BUILDING, 9, 0.36),
    ])
    sc = o3d.t.geometry.RaycastingScene()
    sc.add_triangles(o3d.core.Tensor(mb.vertices.astype(np.float32)), o3d.core.Tensor(mb.triangles.astype(np.uint32)))
    return types.SimpleNamespace(scene=sc, semantic=mb.semantic, instance=mb.instance, reflectivity=mb.reflectivity)


def test_rays_through_car_windows_hit_what_lies_behind() -> None:
    scene = _glass_scene()
    n = 4000
    az = np.linspace(-0.5, 0.5, n)
    rays = np.zeros((n, 6), dtype=np.float32)
    rays[:, 3], rays[:, 4] = np.cos(az), np.sin(az)
    hit = scene.scene.cast_rays(__import__("open3d").core.Tensor(rays))
    t = hit["t_hit"].numpy()
    prim = hit["primitive_ids"].numpy().astype(np.int64)
    assert np.all(np.isfinite(t)) and np.all(scene.semantic[prim] == CAR)
    sim = LidarSimulator(make_route("test", frames=2), seed=0)
    t2, sem, inst, refl, _ = sim._through_glass(scene, rays, np.arange(n), t, scene.semantic[prim].copy(),
                                                scene.instance[prim].copy(), scene.reflectivity[prim].copy(),
                                                hit["primitive_normals"].numpy(), np.random.default_rng(0))
    on_glass = sem == CAR
    assert abs(on_glass.mean() - GLASS_RETURN_PROB) < 0.04  # the others pass through ...
    assert np.all(refl[on_glass] > 0)  # ... and those that return are not drawn again by the detector
    behind = sem == BUILDING
    assert np.all(on_glass | behind) and np.all(inst[behind] == 9)
    np.testing.assert_allclose(t2[behind] * np.cos(az[behind]), 9.75, atol=0.08)  # the wall's near face


def _street_tiles(w: World, lo: float, hi: float) -> list[tuple[int, int]]:
    road = w.road
    ok = np.flatnonzero((road.urbanity > lo) & (road.urbanity <= hi) & (road.sidewalk_m > 0) & ~road.open_land)
    return sorted({w.tile_index(road.xy[i]) for i in ok[:: max(ok.size // 6, 1)]})[:4]


def test_driveways_and_crossings_break_the_sidewalks() -> None:
    w = World(build_road_network(builtin_route("demo").T_world_lidar, 0), 0)
    counts = []
    for ix, iy in _street_tiles(w, 0.33, 1.0):
        side = w.tile(ix, iy).raster == _RASTER_CODES[SIDEWALK]
        lab, n = ndimage.label(side, structure=np.ones((3, 3)))
        sizes = np.bincount(lab.ravel())[1:]
        counts.append(int(np.sum(sizes >= 100)))  # segments of at least 4 m^2
    # 40 m of street with sidewalks on both sides and a break every 17-26 m per side
    assert counts and np.median(counts) >= 4


def _surface_samples(mb: MeshBatch, n: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Points spread over every triangle (barycentric grid), with the triangle's instance id."""
    g = np.array([(i, j) for i in range(n + 1) for j in range(n + 1 - i)], dtype=np.float64) / n
    w = np.c_[g, 1.0 - g.sum(1)]
    v = mb.vertices[mb.triangles]  # (T, 3, 3)
    pts = np.einsum("kc,tcd->tkd", w, v).reshape(-1, 3)
    return pts, np.repeat(mb.instance, w.shape[0])


def _straight_street(urbanity: float, length_m: float = 400.0) -> RoadNetwork:
    """A straight street along x with constant urbanity (suburban: 0.5, urban: 0.8)."""
    x = np.arange(0.0, length_m + 1e-9, 1.0)
    n = x.size
    xy = np.c_[x, np.zeros(n)]
    return RoadNetwork(xy, np.zeros(n), np.tile([1.0, 0.0], (n, 1)), x, np.full(n, urbanity), np.full(n, 3.5),
                       np.full(n, 2.1), np.full(n, 2.8), np.zeros(n, dtype=bool), cKDTree(xy))


def test_street_buildings_keep_passages_between_them() -> None:
    checked = 0
    for name, urb in (("house", 0.5), ("building_urban", 0.8)):
        road = _straight_street(urb)
        w = World(road, 0)
        layer = next(L for L in LAYERS if L.name == name)
        for x0 in (80.0, 160.0, 240.0):
            for y0 in (-40.0, 0.0):
                p = place_layer(road, layer, 0, x0, y0, 40.0)
                if p.xy.shape[0] < 2:
                    continue
                assert p.gap_m is not None and np.all(p.gap_m >= layer.spacing_m - 1e-6)
                mb = w._build(name, p, np.arange(1, p.xy.shape[0] + 1, dtype=np.uint16), np.random.default_rng(0))
                pts, inst = _surface_samples(mb)
                tree = cKDTree(pts[:, :2])
                for k in np.unique(inst):
                    d, j = tree.query(pts[inst == k, :2], k=40, distance_upper_bound=2.0)
                    other = (d < np.inf) & (inst[np.minimum(j, len(inst) - 1)] != k)
                    assert not other.any(), f"{name} {k} is within 2 m of a neighbour (tile at {x0}, {y0})"
                    checked += 1
    assert checked >= 10


def fence_heights(w: World) -> dict[bool, list[float]]:
    """Heights [m] of the fences ``w`` places along 320 m of its street, keyed by see-through (negative reflectivity)."""
    layer = next(L for L in LAYERS if L.name == "fence")
    heights: dict[bool, list[float]] = {True: [], False: []}
    for x0 in (0.0, 80.0, 160.0, 240.0):
        for y0 in (-40.0, 0.0):
            p = place_layer(w.road, layer, 0, x0, y0, 40.0)
            if p.xy.shape[0] == 0:
                continue
            fb = w._build("fence", p, np.arange(1, p.xy.shape[0] + 1, dtype=np.uint16), np.random.default_rng(0))
            for k in np.unique(fb.instance):
                z = fb.vertices[fb.triangles[fb.instance == k].ravel(), 2]
                heights[bool(np.all(fb.reflectivity[fb.instance == k] < 0))].append(float(z.max() - z.min()))
    return heights


def test_mesh_fences_let_rays_through_and_only_tall_fences_are_mesh() -> None:
    import open3d as o3d

    mb = MeshBatch.concat([
        boxes(np.array([[5.0, 0.0, -5.0]]), np.array([[0.08, 20.0, 10.0]]), np.zeros(1), FENCE, 7, -0.3),
        boxes(np.array([[10.0, 0.0, -5.0]]), np.array([[0.5, 20.0, 10.0]]), np.zeros(1), BUILDING, 9, 0.36),
    ])
    sc = o3d.t.geometry.RaycastingScene()
    sc.add_triangles(o3d.core.Tensor(mb.vertices.astype(np.float32)), o3d.core.Tensor(mb.triangles.astype(np.uint32)))
    scene = types.SimpleNamespace(scene=sc, semantic=mb.semantic, instance=mb.instance, reflectivity=mb.reflectivity)
    n = 4000
    az = np.linspace(-0.5, 0.5, n)
    rays = np.zeros((n, 6), dtype=np.float32)
    rays[:, 3], rays[:, 4] = np.cos(az), np.sin(az)
    hit = sc.cast_rays(o3d.core.Tensor(rays))
    prim = hit["primitive_ids"].numpy().astype(np.int64)
    # wire mesh: one draw per ray (slatted fences, ``picket_fences``: tests/simulation/test_fences_and_gardens.py)
    sim = LidarSimulator(make_route("test", frames=2), seed=0, settings=SimSettings(picket_fences=False))
    _, sem, _, _, _ = sim._through_glass(scene, rays, np.arange(n), hit["t_hit"].numpy(), scene.semantic[prim].copy(),
                                         scene.instance[prim].copy(), scene.reflectivity[prim].copy(),
                                         hit["primitive_normals"].numpy(), np.random.default_rng(0))
    p_fence = 1.0 - (1.0 - MESH_FENCE_RETURN_PROB) ** 2  # a ray crosses the front and the back face of the fence
    assert abs(np.mean(sem == FENCE) - p_fence) < 0.04 and np.all((sem == FENCE) | (sem == BUILDING))
    # in a world: some fences are mesh, all of them at least 1 m high; the low walls are solid
    heights = fence_heights(World(_straight_street(0.5), 0))
    assert len(heights[True]) >= 3 and len(heights[False]) >= 3
    assert min(heights[True]) >= 1.0 - 1e-3 and min(heights[False]) < 1.0
