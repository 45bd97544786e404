"""Session-15 intensity model: a smooth world-fixed texture, weak lasers, each laser's gain drifting over a sweep."""

from __future__ import annotations

import dataclasses

import numpy as np

from sgm_odometry.cli.bench_sim_realism import _intensity_correlation, _relief
from sgm_odometry.labelmap import semantic_kitti
from sgm_odometry.simulation import LidarSimulator, SimSettings, make_route
from sgm_odometry.simulation.intensity_texture import _value_noise3, laser_drift_gain, smooth_field
from sgm_odometry.simulation.world import hash01

FAST = SimSettings(neighbourhood_tiles=1, tile_cache=16)
OFF = dataclasses.replace(FAST, smooth_intensity_texture=False, weak_laser_share=0.0, laser_intensity_drift_sigma=0.0)


def _value_noise3_numpy(g: np.ndarray, key: np.ndarray, seed: int, layer: int) -> np.ndarray:
    """The numpy reference of the compiled value noise (``_texture_kernel.value_noise3``)."""
    i = np.floor(g).astype(np.int64)
    f = g - i
    f = f * f * (3.0 - 2.0 * f)
    out = np.zeros(g.shape[0])
    for dx in (0, 1):
        wx = f[:, 0] if dx else 1.0 - f[:, 0]
        for dy in (0, 1):
            wy = f[:, 1] if dy else 1.0 - f[:, 1]
            for dz in (0, 1):
                wz = f[:, 2] if dz else 1.0 - f[:, 2]
                u = hash01(seed, layer, key, i[:, 0] + dx, i[:, 1] + dy, i[:, 2] + dz)
                out += wx * wy * wz * (u - 0.5)
    return out * np.sqrt(12.0)


def test_the_compiled_value_noise_is_the_numpy_reference() -> None:
    rng = np.random.default_rng(0)
    g = rng.uniform(-50, 50, (5000, 3))
    key = rng.integers(0, 300, 5000)
    np.testing.assert_allclose(_value_noise3(g, key, 4, 91), _value_noise3_numpy(g, key, 4, 91), atol=1e-12)


def test_the_smooth_field_has_unit_variance_is_smooth_over_its_scale_and_fixed_per_world_and_key() -> None:
    rng = np.random.default_rng(1)
    p = rng.uniform(-500, 500, (40000, 3))
    scale = np.full(len(p), 1.0)
    key = np.full(len(p), 50)
    f = smooth_field(p, scale, key, 0)
    assert abs(np.std(f) - 1.0) < 0.05 and abs(np.mean(f)) < 0.05
    step = rng.normal(size=p.shape)
    step /= np.linalg.norm(step, axis=1, keepdims=True)
    near = smooth_field(p + 0.05 * step, scale, key, 0)  # 5 cm away: almost the same value
    far = smooth_field(p + 4.0 * step, scale, key, 0)  # 4 scales away: unrelated
    assert np.corrcoef(f, near)[0, 1] > 0.9
    assert abs(np.corrcoef(f, far)[0, 1]) < 0.05
    np.testing.assert_array_equal(f, smooth_field(p, scale, key, 0))  # fixed in the world
    assert abs(np.corrcoef(f, smooth_field(p, scale, key, 1))[0, 1]) < 0.05  # another world
    assert abs(np.corrcoef(f, smooth_field(p, scale, key + 1, 0))[0, 1]) < 0.05  # another class


def test_a_lasers_drift_is_smooth_along_the_sweep_periodic_and_its_own() -> None:
    n = 20000
    az = np.random.default_rng(2).uniform(0, 360, n)
    ring = np.repeat(np.arange(4), n // 4)
    az4 = np.tile(az[: n // 4], 4)
    g = np.log(laser_drift_gain(ring, az4, 4, 0.2, np.random.default_rng(3)))
    assert abs(np.std(g) / 0.2 - 1) < 0.1
    g_near = np.log(laser_drift_gain(ring, az4 + 0.35, 4, 0.2, np.random.default_rng(3)))  # the same draw
    assert np.corrcoef(g, g_near)[0, 1] > 0.95
    wrapped = np.log(laser_drift_gain(ring, az4 + 360.0, 4, 0.2, np.random.default_rng(3)))
    np.testing.assert_allclose(wrapped, g, rtol=1e-5, atol=1e-6)
    by_ring = g.reshape(4, -1)
    assert abs(np.corrcoef(by_ring[0], by_ring[1])[0, 1]) < 0.2  # another laser, another drift
    other_frame = np.log(laser_drift_gain(ring, az4, 4, 0.2, np.random.default_rng(4)))
    assert abs(np.corrcoef(g, other_frame)[0, 1]) < 0.2


def test_weak_lasers_are_a_share_of_the_rings_and_leave_the_other_gains_alone() -> None:
    route = make_route("test", frames=4)
    shares, equal = [], []
    for seed in range(8):
        base = LidarSimulator(route, seed=seed, settings=dataclasses.replace(FAST, weak_laser_share=0.0))
        weak = LidarSimulator(route, seed=seed, settings=dataclasses.replace(FAST, weak_laser_share=0.1))
        ratio = weak.ring_intensity_gain / base.ring_intensity_gain
        dark = ratio < 0.99
        assert np.all((ratio[dark] >= 0.3 - 1e-6) & (ratio[dark] <= 0.6 + 1e-6))
        shares.append(dark.mean())
        equal.append(np.all(ratio[~dark] == 1.0))
    assert all(equal) and 0.05 < np.mean(shares) < 0.15


def test_the_smooth_model_makes_road_intensities_correlate_along_rings_and_leaves_geometry_alone() -> None:
    route = make_route("test", frames=4)
    on = LidarSimulator(route, seed=1, settings=FAST).simulate(2)
    off = LidarSimulator(route, seed=1, settings=OFF).simulate(2)
    np.testing.assert_array_equal(on.points[:, :3], off.points[:, :3])
    np.testing.assert_array_equal(on.semantic_raw, off.semantic_raw)
    lut = semantic_kitti().learning_lut
    corr = []
    for f in (on, off):
        _, _, cls, inten = _relief(f.points, lut[f.semantic_raw.astype(np.int64)])
        corr.append(_intensity_correlation(inten, cls == 9, -1))  # road, along the rings
    assert corr[0] > 0.5 and corr[1] < 0.3, corr
    lit_on, lit_off = on.points[on.points[:, 3] > 0, 3], off.points[off.points[:, 3] > 0, 3]
    assert abs(np.median(lit_on) / np.median(lit_off) - 1) < 0.1  # the bands stay where they were calibrated


def test_clustered_uniforms_keep_the_dark_share_and_put_dark_returns_in_patches() -> None:
    from sgm_odometry.simulation.intensity_texture import clustered_uniform
    from sgm_odometry.simulation.world import CAR

    rng = np.random.default_rng(5)
    p = rng.uniform(-300, 300, (60000, 3))
    sem = np.full(len(p), CAR, np.uint16)
    u = clustered_uniform(sem, p, 0, np.random.default_rng(1))
    assert 0.0 <= u.min() and u.max() < 1.0
    assert abs(np.mean(u < 0.5) - 0.5) < 0.03 and abs(np.mean(u < 0.1) - 0.1) < 0.02  # uniform: shares stay
    near = clustered_uniform(sem, p + 0.02, 0, np.random.default_rng(2))  # 3.5 cm away, other noise
    dark, dark_near = u < 0.5, near < 0.5
    assert np.mean(dark_near[dark]) > 0.75  # a dark return's neighbour is mostly dark too
    coin = np.random.default_rng(3).random(len(p)) < 0.5
    assert abs(np.mean(coin[dark]) - 0.5) < 0.03
