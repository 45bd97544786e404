"""Session-13 simulator: intensity speckle, 1 m patch texture, class calibration, sign backs."""

from __future__ import annotations

import dataclasses

import numpy as np

from sgm_odometry.simulation import LidarSimulator, SimSettings, builtin_route, make_route
from sgm_odometry.simulation.intensity_texture import (INTENSITY_GAIN, PATCH_LOG_SIGMA, SPECKLE_LOG_SIGMA,
                                                       intensity_gain)
from sgm_odometry.simulation.world import BUILDING, ROAD, SIGN, SIGN_BACK_REFLECTIVITY, World, build_road_network

FAST = SimSettings(neighbourhood_tiles=1, tile_cache=16)


def _cells(n_cells: int, per_cell: int) -> np.ndarray:
    """(n_cells * per_cell, 3) points, ``per_cell`` of them inside each of n_cells distinct 1 m cells."""
    rng = np.random.default_rng(0)
    base = np.c_[np.arange(n_cells) * 3.0, np.zeros(n_cells), np.zeros(n_cells)] + 0.1
    return np.repeat(base, per_cell, axis=0) + rng.uniform(0, 0.8, (n_cells * per_cell, 3))


def test_the_patch_texture_is_fixed_in_the_world_and_the_speckle_is_not() -> None:
    p = _cells(6, 3000)
    sem = np.full(p.shape[0], BUILDING, np.uint16)
    a = intensity_gain(sem, p, 3, np.random.default_rng(1)).reshape(6, -1)
    b = intensity_gain(sem, p, 3, np.random.default_rng(2)).reshape(6, -1)
    assert not np.allclose(a, b)  # per-return speckle
    med_a, med_b = np.median(a, axis=1), np.median(b, axis=1)
    np.testing.assert_allclose(med_a, med_b, rtol=0.03)  # the patch factor: the same in every frame
    assert med_a.max() / med_a.min() > 1.1  # and different between patches
    other = np.median(intensity_gain(sem, p, 4, np.random.default_rng(1)).reshape(6, -1), axis=1)
    assert np.max(np.abs(other / med_a - 1)) > 0.05  # another world, another texture


def test_the_class_median_is_calibrated_and_the_spread_is_that_of_the_tables() -> None:
    p = _cells(4000, 5)
    rng = np.random.default_rng(0)
    for cls in (BUILDING, ROAD):
        g = intensity_gain(np.full(p.shape[0], cls, np.uint16), p, 0, rng)
        assert abs(np.median(g) / INTENSITY_GAIN.get(cls, 1.0) - 1) < 0.03
        sd = float(np.std(np.log(g)))
        want = np.hypot(SPECKLE_LOG_SIGMA[cls], PATCH_LOG_SIGMA[cls])
        assert abs(sd / want - 1) < 0.1, (cls, sd, want)


def test_sign_plates_are_retroreflective_on_the_front_only() -> None:
    T = builtin_route("demo").T_world_lidar
    w = World(build_road_network(T, 0, lane_offset_m=1.6), seed=0)
    tiles = {tuple(k) for k in np.floor(T[::40, :2, 3] / w.tile_size_m).astype(int)}
    refl = np.concatenate([w.tile(ix, iy).mesh.reflectivity[w.tile(ix, iy).mesh.semantic == SIGN] for ix, iy in tiles])
    assert refl.size >= 5 * 12
    front = refl > 0.5
    assert abs(front.mean() - 2 / 12) < 1e-6  # 2 of the 12 triangles of each plate
    np.testing.assert_allclose(refl[~front], SIGN_BACK_REFLECTIVITY)


def test_the_texture_widens_simulated_building_intensities_and_can_be_turned_off() -> None:
    route = make_route("test", frames=4)
    on = LidarSimulator(route, seed=1, settings=FAST).simulate(1)
    off = LidarSimulator(route, seed=1, settings=dataclasses.replace(FAST, intensity_texture=False)).simulate(1)
    spread = {}
    for name, f in (("on", on), ("off", off)):
        it = f.points[(f.semantic_raw == BUILDING) & (f.points[:, 3] > 0), 3]
        assert it.size > 2000
        q10, q50, q90 = np.percentile(it, [10, 50, 90])
        spread[name] = (q90 - q10) / q50
    assert spread["on"] > 1.3 * spread["off"]
    np.testing.assert_array_equal(on.points[:, :3], off.points[:, :3])  # geometry untouched
