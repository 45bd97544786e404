"""Garden fences and front gardens: slatted see-through fences (``simulation.picket_fences``) and house setbacks
(``simulation.front_gardens``)."""

from __future__ import annotations

import dataclasses
import types

import numpy as np

from sgm_odometry.simulation import LidarSimulator, SimSettings, make_route
from sgm_odometry.simulation.fences import PICKET_SOLID_SHARE, picket_returns
from sgm_odometry.simulation.meshes import MeshBatch, boxes
from sgm_odometry.simulation.world import BUILDING, FENCE, HOUSE_SETBACK_SPREAD_M, LAYERS, World, place_layer
from tests.simulation.test_realism_features import _straight_street, fence_heights


def _face(normal_y: float, n: int = 5000) -> tuple[np.ndarray, np.ndarray]:
    """Points along 20 m of a fence face at y = 0 (normal +-y), 0.5 m high."""
    p = np.c_[np.linspace(-10.0, 10.0, n), np.zeros(n), np.full(n, 0.5)]
    return p, np.tile([0.0, normal_y, 0.0], (n, 1))


def test_slat_pattern_is_fixed_in_the_world_and_the_same_on_both_faces() -> None:
    seen = []
    for inst in range(1, 41):
        p, n = _face(1.0)
        ids = np.full(p.shape[0], inst)
        picket, solid = picket_returns(p, n, ids, seed=0)
        assert picket.all() or not picket.any()  # one kind per fence
        if not picket.any():
            continue
        _, back = picket_returns(p, -n, ids, seed=0)
        np.testing.assert_array_equal(solid, back)  # a ray through a gap in the front face meets the same gap behind
        share = solid.mean()
        assert PICKET_SOLID_SHARE[0] - 0.03 < share < PICKET_SOLID_SHARE[1] + 0.03
        runs = np.flatnonzero(np.diff(solid.astype(np.int8)) != 0)
        assert runs.size >= 2 * 20 / 0.25  # slats every 8-22 cm along 20 m
        seen.append(share)
        # the top rail returns like a wall (no pattern)
        top, _ = picket_returns(p, np.tile([0.0, 0.0, 1.0], (p.shape[0], 1)), ids, seed=0)
        assert not top.any()
    assert 10 <= len(seen) <= 35  # about 60 % of the see-through fences are slatted
    assert np.std(seen) > 0.05  # the solid share differs between fences


def _fence_scene(inst: int) -> types.SimpleNamespace:
    """A see-through fence (x = 5 m, instance ``inst``) in front of a building wall (x = 10 m)."""
    import open3d as o3d

    mb = MeshBatch.concat([
        boxes(np.array([[5.0, 0.0, -5.0]]), np.array([[0.08, 20.0, 10.0]]), np.zeros(1), FENCE, inst, -0.3),
        boxes(np.array([[10.0, 0.0, -5.0]]), np.array([[0.5, 20.0, 10.0]]), np.zeros(1), BUILDING, 9, 0.36),
    ])
    sc = o3d.t.geometry.RaycastingScene()
    sc.add_triangles(o3d.core.Tensor(mb.vertices.astype(np.float32)), o3d.core.Tensor(mb.triangles.astype(np.uint32)))
    return types.SimpleNamespace(scene=sc, semantic=mb.semantic, instance=mb.instance, reflectivity=mb.reflectivity)


def _through(settings: SimSettings, inst: int, seed: int) -> np.ndarray:
    import open3d as o3d

    scene = _fence_scene(inst)
    n = 4000
    az = np.linspace(-0.5, 0.5, n)
    rays = np.zeros((n, 6), dtype=np.float32)
    rays[:, 3], rays[:, 4] = np.cos(az), np.sin(az)
    hit = scene.scene.cast_rays(o3d.core.Tensor(rays))
    prim = hit["primitive_ids"].numpy().astype(np.int64)
    sim = LidarSimulator(make_route("test", frames=2), seed=0, settings=settings)
    _, sem, _, _, _ = sim._through_glass(scene, rays, np.arange(n), hit["t_hit"].numpy(), scene.semantic[prim].copy(),
                                         scene.instance[prim].copy(), scene.reflectivity[prim].copy(),
                                         hit["primitive_normals"].numpy(), np.random.default_rng(seed))
    assert np.all((sem == FENCE) | (sem == BUILDING))
    return sem == FENCE


def test_rays_through_a_slatted_fence_follow_its_slats_not_a_draw() -> None:
    # a slatted fence (instance with picket kind): the same rays return whatever the random draws ...
    inst = next(i for i in range(1, 100) if picket_returns(*_face(1.0, 2), np.full(2, i), seed=0)[0].all())
    on = SimSettings()
    a, b = _through(on, inst, 0), _through(on, inst, 1)
    np.testing.assert_array_equal(a, b)
    assert 0.25 < a.mean() < 0.75 and np.count_nonzero(np.diff(a.astype(np.int8))) > 20  # runs of slats and gaps
    # ... while without the switch each ray is a draw per face (75 % return)
    off = dataclasses.replace(on, picket_fences=False)
    c, d = _through(off, inst, 0), _through(off, inst, 1)
    assert not np.array_equal(c, d) and abs(c.mean() - 0.75) < 0.04


def _houses_setback(front_gardens: bool) -> np.ndarray:
    road = _straight_street(0.5)
    w = World(road, 0, front_gardens=front_gardens)
    layer = next(L for L in w._layers if L.name == "house")
    d = []
    for x0 in (0.0, 80.0, 160.0, 240.0, 320.0):
        for y0 in (-40.0, 0.0):
            p = place_layer(road, layer, 0, x0, y0, 40.0)
            d.extend(np.abs(p.xy[:, 1]) - p.side_edge)
    return np.asarray(d)


def test_front_gardens_set_houses_back_by_different_depths() -> None:
    old, new = _houses_setback(False), _houses_setback(True)
    assert old.size >= 5 and new.size >= 5
    np.testing.assert_allclose(old, 2.5, atol=0.05)  # the snap line: all houses at 2.5 m (plus their own setback)
    assert new.min() >= 2.5 - 0.05 and new.max() <= 2.5 + HOUSE_SETBACK_SPREAD_M + 0.05 and new.std() > 0.5
    assert next(L for L in LAYERS if L.name == "house").snap_spread_m == 0.0  # the table itself is unchanged


def test_garden_fences_switch_makes_low_fences_see_through() -> None:
    low_mesh = {on: sum(h < 1.0 for h in fence_heights(World(_straight_street(0.5), 0, picket_fences=on))[True])
                for on in (False, True)}
    assert low_mesh[False] == 0 and low_mesh[True] >= 2
    assert SimSettings().picket_fences and SimSettings().front_gardens  # on by default
