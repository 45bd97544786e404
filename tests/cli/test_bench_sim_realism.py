"""bench sim-realism: the range-relief figures, and the bench end to end on a few frames."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sgm_odometry.cli import main
from sgm_odometry.cli.bench_sim_realism import (
    _intensity_correlation, _relief, _ring_intensity_step, _road_plane, _seen_through, _zero_after_zero,
)
from sgm_odometry.simulation.sensor import HDL64E_ELEVATIONS_DEG


def _cylinder_wall(noise_m: float, ring_offset_m: np.ndarray | None = None) -> np.ndarray:
    """A round wall 10 m around the sensor seen by 64 rings x 2048 columns, with range noise / ring offsets."""
    rng = np.random.default_rng(0)
    el = np.deg2rad(np.asarray(HDL64E_ELEVATIONS_DEG))[:, None]
    az = np.linspace(-np.pi, np.pi, 2048, endpoint=False)[None, :]
    r = 10.0 / np.cos(el) + rng.normal(0.0, noise_m, (64, 2048))
    if ring_offset_m is not None:
        r = r + ring_offset_m[:, None]
    r = np.broadcast_to(r, (64, 2048))
    pts = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el) * np.ones_like(az),
                    np.full((64, 2048), 0.3)], -1).reshape(-1, 4)
    return pts.astype(np.float32)


def test_relief_reads_noise_along_rings_and_offsets_across() -> None:
    pts = _cylinder_wall(0.01)
    along, across, cls, _ = _relief(pts, np.full(len(pts), 13))
    a = along[np.isfinite(along)]
    assert a.size > 20000 and np.all(cls[np.isfinite(along)] == 13)
    # |N(0, 1.5 sigma^2)| has median 0.83 sigma; the closest of the 2 points per pixel is kept, which lowers it a bit
    assert 0.5 < np.median(a) < 0.9
    a2, _, _, _ = _relief(_cylinder_wall(0.02), np.full(len(pts), 13))
    assert 1.8 < np.nanmedian(a2) / np.median(a) < 2.2  # in proportion to the noise
    offsets = np.random.default_rng(1).normal(0.0, 0.04, 64)
    along2, across2, _, _ = _relief(_cylinder_wall(0.01, offsets), np.full(len(pts), 13))
    assert abs(np.nanmedian(along2) - np.median(a)) < 0.1  # a ring's own offset does not show along it ...
    assert np.nanmedian(across2) > 2.0 * np.nanmedian(across)  # ... but across the rings


def test_seen_through_finds_a_wall_behind_the_gaps_of_a_railing() -> None:
    """A wall 12 m away seen through a railing 6 m away whose slats block every other 4 columns (of 2048)."""
    wall = _cylinder_wall(0.005)
    near = _cylinder_wall(0.005)
    near[:, :3] *= 0.5
    col = np.tile(np.arange(2048), 64)
    slat = (col // 4) % 2 == 0
    pts = np.where(slat[:, None], near, wall)
    pts[:, :3] *= 1.2
    train = np.where(slat, 14, 13)  # fence, building
    _, _, pix, _ = _relief(pts, train)
    near_pix, through = _seen_through(pts, pix)
    wall_pix = near_pix & (pix == 13)
    assert wall_pix.sum() > 10000 and through[wall_pix].mean() > 0.9  # the wall is seen through the gaps
    assert through[near_pix & (pix == 14)].mean() < 0.01  # the railing is not seen through anything
    _, _, pix_w, _ = _relief(wall, np.full(len(wall), 13))
    assert not _seen_through(wall, pix_w)[1].any()  # nothing in front of a bare wall


def test_ring_intensity_step_reads_each_laser_s_own_gain() -> None:
    pts = _cylinder_wall(0.01)
    _, _, cls, inten = _relief(pts, np.full(len(pts), 13))
    assert _ring_intensity_step(inten, cls == 13) < 1e-6  # every laser reads alike
    gains = np.exp(np.random.default_rng(2).normal(0.0, 0.15, 64))
    pts[:, 3] *= np.repeat(gains, 2048)
    _, _, cls, inten = _relief(pts, np.full(len(pts), 13))
    step = _ring_intensity_step(inten, cls == 13)
    # |difference of two N(0, 0.15^2)| has median 0.674 * 0.15 * sqrt(2) = 0.14
    assert 0.08 < step < 0.22
    assert np.isnan(_ring_intensity_step(inten, np.zeros_like(cls, dtype=bool)))


def test_intensity_correlation_tells_smooth_rings_from_per_return_noise() -> None:
    rng = np.random.default_rng(0)
    mask = np.ones((16, 512), bool)
    noise = np.exp(rng.normal(0.0, 0.3, (16, 512))) * 0.3
    smooth = np.exp(np.repeat(rng.normal(0.0, 0.3, (16, 32)), 16, axis=1)) * 0.3
    assert abs(_intensity_correlation(noise, mask, -1)) < 0.1
    assert _intensity_correlation(smooth, mask, -1) > 0.8
    assert abs(_intensity_correlation(smooth, mask, -2)) < 0.2  # rows drawn apart
    assert np.isnan(_intensity_correlation(smooth, np.zeros_like(mask), -1))


def test_bench_sim_realism_end_to_end(tmp_path: Path) -> None:
    js = tmp_path / "r.json"
    assert main(["bench", "sim-realism", "--frames", "2", "--speed-frames", "1", "--route", "test", "--json", str(js)]) == 0
    rep = json.loads(js.read_text())
    simu = rep["simulated"] if "simulated" in rep else rep["sim"]
    surf = simu["surface"]
    assert any("relief_along_cm" in v for v in surf.values())
    # the intensity band of each class, in order, inside [0, 1]
    bands = [v for v in surf.values() if "intensity_q50" in v]
    assert bands
    for v in bands:
        assert 0.0 < v["intensity_q10"]["mean"] <= v["intensity_q50"]["mean"] <= v["intensity_q90"]["mean"] <= 1.0


def test_zero_after_zero_tells_clustered_dark_returns_from_independent_ones() -> None:
    rng = np.random.default_rng(0)
    mask = np.ones((64, 1024), dtype=bool)
    coin = np.where(rng.random((64, 1024)) < 0.5, 0.0, 0.3)  # each return on its own
    assert abs(_zero_after_zero(coin, mask) - 0.5) < 0.03
    runs = np.repeat(rng.random((64, 64)) < 0.5, 16, axis=1)  # dark in runs of 16 pixels
    patches = np.where(runs, 0.0, 0.3)
    assert _zero_after_zero(patches, mask) > 0.9
    assert np.isnan(_zero_after_zero(patches, np.zeros_like(mask)))


def test_road_plane_reads_the_tilt_and_height_of_the_road_under_the_sensor() -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(-25, 25, (4000, 2))
    z = np.tan(np.radians(0.8)) * xy[:, 0] + np.tan(np.radians(-1.2)) * xy[:, 1] - 1.78 + rng.normal(0, 0.02, 4000)
    pts = np.c_[xy, z, np.full(4000, 0.3)]
    train = np.where(np.arange(4000) % 4 == 0, 11, 9)  # a quarter sidewalk: left out
    train[(np.abs(xy[:, 0]) < 12) & (xy[:, 1] > 5)] = 11
    pts[train == 11, 2] += 0.5
    p = _road_plane(pts, train)
    assert abs(p["road_pitch_deg"] - 0.8) < 0.05 and abs(p["road_roll_deg"] + 1.2) < 0.05
    assert abs(p["road_height_m"] + 1.78) < 0.01 and abs(p["road_plane_residual_cm"] - 2.0) < 0.3
    assert np.isnan(_road_plane(pts[:100], train[:100])["road_pitch_deg"])
