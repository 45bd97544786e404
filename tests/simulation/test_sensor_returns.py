"""Return model of the sensor: dark returns, the intensity floor of weak returns, foliage and grass depth."""

from __future__ import annotations

import dataclasses

import numpy as np

from sgm_odometry.config import SimulationConfig
from sgm_odometry.simulation import HDL64E, LidarSimulator, SimSettings, make_route
from sgm_odometry.simulation.sensor import foliage_depth, intensity_from_reflectivity, received_power
from sgm_odometry.simulation.world import CAR, TERRAIN, VEGETATION

FAST = SimSettings(neighbourhood_tiles=1)


def test_dark_returns_read_zero_with_their_probability() -> None:
    rng = np.random.default_rng(0)
    n = 20000
    refl = np.full(n, 0.3, dtype=np.float32)
    cos = np.ones(n, dtype=np.float32)
    none = intensity_from_reflectivity(refl, cos, rng)
    assert np.mean(none == 0) < 0.001  # a bright surface alone never reads 0
    half = intensity_from_reflectivity(refl, cos, rng, dark_prob=np.full(n, 0.5, np.float32))
    assert abs(np.mean(half == 0) - 0.5) < 0.02
    assert abs(half[half > 0].mean() - none.mean()) < 0.01  # the other returns keep the material's brightness


def test_weak_returns_fall_below_the_intensity_floor() -> None:
    rng = np.random.default_rng(1)
    n = 5000
    refl = np.full(n, 0.3, dtype=np.float32)
    cos = np.ones(n, dtype=np.float32)
    weak = intensity_from_reflectivity(refl, cos, rng, power=np.full(n, 0.05, np.float32), floor_power=0.2)
    strong = intensity_from_reflectivity(refl, cos, rng, power=np.full(n, 2.0, np.float32), floor_power=0.2)
    at_floor = intensity_from_reflectivity(refl, cos, rng, power=np.full(n, 0.2, np.float32), floor_power=0.2)
    assert np.mean(weak == 0) > 0.98 and np.mean(strong == 0) < 0.01
    assert abs(np.mean(at_floor == 0) - 0.5) < 0.03


def test_lambertian_power_makes_far_grazing_road_weaker_than_a_wall() -> None:
    s = HDL64E()
    r = np.array([35.0, 35.0], dtype=np.float32)
    refl = np.array([0.24, 0.36], dtype=np.float32)
    cos = np.array([0.05, 1.0], dtype=np.float32)  # road seen at 3 deg, a wall head-on
    lam = received_power(r, refl, cos, s, incidence_exponent=1.0, min_cos=0.0)
    det = received_power(r, refl, cos, s)
    assert lam[0] < 0.2 < lam[1]  # the road reads 0 there, the wall does not
    assert np.all(det > 1.0) and det[1] / det[0] < 3.0 < lam[1] / lam[0]  # ... but both are detected


def test_foliage_depth_is_exponential_and_off_at_zero() -> None:
    rng = np.random.default_rng(2)
    d = foliage_depth(50000, 0.08, rng)
    assert np.all(d >= 0) and abs(d.mean() - 0.08) < 0.002 and abs(np.median(d) - 0.08 * np.log(2)) < 0.003
    assert not np.any(foliage_depth(10, 0.0, rng))


def test_simulated_vegetation_and_grass_lie_behind_their_surfaces() -> None:
    """Same frame and seed, foliage/grass depth off vs on: the same points, vegetation and terrain farther."""
    route = make_route("test", frames=4)
    off = LidarSimulator(route, seed=3, settings=dataclasses.replace(FAST, foliage_depth_m=0.0, grass_depth_m=0.0)).simulate(2)
    on = LidarSimulator(route, seed=3, settings=dataclasses.replace(FAST, foliage_depth_m=0.5, grass_depth_m=0.05)).simulate(2)
    assert off.points.shape == on.points.shape
    r_off = np.linalg.norm(off.points[:, :3], axis=1)
    r_on = np.linalg.norm(on.points[:, :3], axis=1)
    near = r_off < 45.0  # labels end at 50 m, and the depth moves a few points across
    np.testing.assert_array_equal(off.semantic_raw[near], on.semantic_raw[near])
    veg = near & (off.semantic_raw == VEGETATION)
    grass = near & (off.semantic_raw == TERRAIN)
    other = near & ~(veg | grass)
    assert veg.sum() > 500 and grass.sum() > 500
    assert abs(float(np.mean(r_on[veg] - r_off[veg])) - 0.5) < 0.05
    assert float(np.mean(r_on[grass] - r_off[grass])) > 0.05  # along grazing rays: more than the normal depth
    assert abs(float(np.mean(r_on[other] - r_off[other]))) < 0.005  # only range noise differs


def test_simulated_cars_read_zero_about_half_of_the_time() -> None:
    f = LidarSimulator(make_route("test", frames=4), seed=1, settings=FAST).simulate(1)
    car = (f.semantic_raw == CAR) & (np.linalg.norm(f.points[:, :3], axis=1) < 20.0)
    assert car.sum() > 300
    assert 0.4 < float(np.mean(f.points[car, 3] == 0)) < 0.7  # real SemanticKITTI: 0.54
    no_dark = LidarSimulator(make_route("test", frames=4), seed=1,
                             settings=dataclasses.replace(FAST, dark_returns=False)).simulate(1)
    car2 = (no_dark.semantic_raw == CAR) & (np.linalg.norm(no_dark.points[:, :3], axis=1) < 20.0)
    assert float(np.mean(no_dark.points[car2, 3] == 0)) < 0.2


def test_config_fields_reach_the_simulator() -> None:
    cfg = SimulationConfig(foliage_depth_m=0.2, grass_depth_m=0.0, dark_returns=False, intensity_floor_power=0.0)
    st = SimSettings.from_config(cfg)
    assert (st.foliage_depth_m, st.grass_depth_m, st.dark_returns, st.intensity_floor_power) == (0.2, 0.0, False, 0.0)
    d = SimSettings.from_config(SimulationConfig())
    assert d == SimSettings()  # the defaults agree


def test_ring_range_bias_is_one_offset_per_laser_fixed_per_seed() -> None:
    """Same frame, bias off vs on: each ring's points move along their rays by that ring's own offset."""
    route = make_route("test", frames=4)
    off_sim = LidarSimulator(route, seed=3, settings=dataclasses.replace(FAST, ring_range_bias_sigma_m=0.0))
    on_sim = LidarSimulator(route, seed=3, settings=dataclasses.replace(FAST, ring_range_bias_sigma_m=0.05))
    assert not np.any(off_sim.ring_range_bias_m)
    bias = on_sim.ring_range_bias_m
    assert bias.shape == (64,) and 0.03 < float(np.std(bias)) < 0.07
    np.testing.assert_array_equal(bias, LidarSimulator(route, seed=3, settings=on_sim.settings).ring_range_bias_m)
    assert not np.allclose(bias, LidarSimulator(route, seed=4, settings=on_sim.settings).ring_range_bias_m)
    off, on = off_sim.simulate(2), on_sim.simulate(2)
    assert off.points.shape == on.points.shape
    np.testing.assert_array_equal(off.ring, on.ring)
    dr = np.linalg.norm(on.points[:, :3], axis=1) - np.linalg.norm(off.points[:, :3], axis=1)
    np.testing.assert_allclose(dr, bias[on.ring], atol=2e-4)


def test_range_noise_defaults_match_real_scans() -> None:
    """Real KITTI HDL-64E rings are smooth along a ring (~7 mm) and step between rings (a few cm, per laser)."""
    st = SimSettings()
    assert st.range_noise_sigma_m < 0.01 < st.ring_range_bias_sigma_m
