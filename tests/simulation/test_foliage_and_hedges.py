"""Vegetation geometry: lumpy hedges (``simulation.lumpy_hedges``) and foliage depth along a laser's sweep
(``simulation.foliage_run_share``)."""

from __future__ import annotations

import dataclasses

import numpy as np

from sgm_odometry.cli.bench_sim_realism import _relief
from sgm_odometry.labelmap import semantic_kitti
from sgm_odometry.simulation import LidarSimulator, SimSettings, make_route
from sgm_odometry.simulation.meshes import boxes, hedges
from sgm_odometry.simulation.sensor import foliage_depth_from_normal
from sgm_odometry.simulation.world import VEGETATION

FAST = SimSettings(neighbourhood_tiles=1, tile_cache=16)


def test_hedges_are_rows_of_lumps_inside_their_footprint() -> None:
    rng = np.random.default_rng(0)
    bottom = np.array([[0.0, 0.0, 0.0], [20.0, 5.0, 1.0]])
    size = np.array([[4.0, 1.0, 1.5], [8.5, 0.8, 2.0]])
    yaw = np.array([0.0, np.pi / 2])
    mb = hedges(bottom, size, yaw, VEGETATION, np.array([7, 8], np.uint16), 0.4, rng)
    assert mb.triangles.shape[0] == (5 + 11) * 80  # ceil(length / 0.8 m) lumps of 80 triangles
    assert np.all(mb.semantic == VEGETATION)
    np.testing.assert_array_equal(np.unique(mb.instance), [7, 8])
    v = mb.vertices.reshape(-1, 42, 3)
    first, second = v[:5].reshape(-1, 3), v[5:].reshape(-1, 3)
    # hedge 1 runs along x, hedge 2 along y (yaw 90 deg); lumps stay within their length, width and height
    # (plus the vertices' 25 % roughness) and reach down into the ground
    assert first[:, 0].min() > -2.0 - 0.6 and first[:, 0].max() < 2.0 + 0.6 and np.abs(first[:, 1]).max() < 0.5 * 1.2 * 1.25 + 0.1
    assert second[:, 1].min() > 5.0 - 4.25 - 0.6 and second[:, 1].max() < 5.0 + 4.25 + 0.6
    assert np.abs(second[:, 0] - 20.0).max() < 0.4 * 1.2 * 1.25 + 0.1
    assert first[:, 2].min() < 0.0 < first[:, 2].max() < 1.5 * 1.4
    tops = v[:5, :, 2].max(axis=1)
    assert tops.std() > 0.01  # an uneven top, unlike a box
    assert hedges(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), VEGETATION, 0, 0.4, rng).triangles.shape[0] == 0


def test_foliage_depth_from_normals_is_exponential_and_keeps_their_correlation() -> None:
    rng = np.random.default_rng(1)
    z = rng.standard_normal(200_000)
    d = foliage_depth_from_normal(z, 0.14)
    assert d.dtype == np.float32 and np.all(d >= 0)
    assert abs(d.mean() - 0.14) < 0.003 and abs(np.mean(d > 0.14) - np.exp(-1.0)) < 0.005
    z2 = 0.9 * z + np.sqrt(1 - 0.81) * rng.standard_normal(z.size)
    assert np.corrcoef(d, foliage_depth_from_normal(z2, 0.14))[0, 1] > 0.8
    assert np.all(np.isfinite(foliage_depth_from_normal(np.array([40.0, -40.0]), 0.14)))


def _vegetation_relief(settings: SimSettings) -> tuple[float, float]:
    route = make_route("test", frames=4)
    f = LidarSimulator(route, seed=3, settings=settings).simulate(2)
    along, across, cls, _ = _relief(f.points, semantic_kitti().to_train(f.semantic_raw))
    veg = cls == next(k for k, n in semantic_kitti().train_names.items() if n == "vegetation")
    a, c = along[veg & np.isfinite(along)], across[veg & np.isfinite(across)]
    assert a.size > 200 and c.size > 200
    return float(np.median(a)), float(np.median(c))


def test_foliage_runs_make_vegetation_smoother_along_a_ring_than_across_rings() -> None:
    assert SimSettings().foliage_run_share > 0 and SimSettings().lumpy_hedges
    iid_along, iid_across = _vegetation_relief(dataclasses.replace(FAST, foliage_run_share=0.0))
    run_along, run_across = _vegetation_relief(FAST)
    assert run_across / run_along > 1.3 * (iid_across / iid_along)


def test_switching_lumpy_hedges_off_gives_boxes_again() -> None:
    route = make_route("test", frames=4)
    box = LidarSimulator(route, seed=3, settings=dataclasses.replace(FAST, lumpy_hedges=False))
    lumpy = LidarSimulator(route, seed=3, settings=FAST)
    box.simulate(1), lumpy.simulate(1)
    n_box = sum(t.mesh.triangles.shape[0] for t in box.world._tiles.values())
    n_lumpy = sum(t.mesh.triangles.shape[0] for t in lumpy.world._tiles.values())
    assert n_lumpy > n_box  # 80 triangles per lump instead of 12 per hedge
    assert boxes(np.zeros((1, 3)), np.ones((1, 3)), np.zeros(1), VEGETATION, 0, 0.4).triangles.shape[0] == 12
