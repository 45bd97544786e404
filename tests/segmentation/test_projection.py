from __future__ import annotations

import numpy as np

from sgm_odometry.segmentation.dataset import AugmentSettings, augment
from sgm_odometry.segmentation.projection import ProjectionParams, pixel_coordinates, project, project_labels


def _pt(az_deg: float, el_deg: float, r: float, inten: float = 0.3) -> list[float]:
    a, e = np.deg2rad(az_deg), np.deg2rad(el_deg)
    return [r * np.cos(e) * np.cos(a), r * np.cos(e) * np.sin(a), r * np.sin(e), inten]


def test_pixel_convention_forward_is_middle_column_and_top_row_is_up() -> None:
    p = ProjectionParams(height=64, width=1024)
    pts = np.array([_pt(0.5 * 360 / 1024 * 0.5, 2.9, 10), _pt(90, -24.9, 10), _pt(-179.9, -10, 5)], dtype=np.float32)
    rows, cols, r = pixel_coordinates(pts, p)
    assert cols[0] == 511  # just left of the forward direction (azimuth decreases to the right)
    assert rows[0] == 0 and rows[1] == 63
    assert cols[1] == 256  # +y (left) is a quarter turn before the middle
    assert cols[2] == 1023
    np.testing.assert_allclose(r, [10, 10, 5], rtol=1e-5)


def test_closest_point_wins_and_every_point_keeps_its_pixel() -> None:
    pts = np.array([_pt(10, -5, 20), _pt(10, -5, 8), _pt(10, -5, 30), _pt(-60, -1, 12)], dtype=np.float32)
    rimg = project(pts, ProjectionParams(width=512))
    assert rimg.rows[0] == rimg.rows[1] == rimg.rows[2] and rimg.cols[0] == rimg.cols[1]
    assert rimg.pixel_point[rimg.rows[0], rimg.cols[0]] == 1
    assert rimg.mask.sum() == 2
    assert np.isclose(rimg.image[0, rimg.rows[0], rimg.cols[0]], 8.0)
    np.testing.assert_allclose(rimg.image[1:, rimg.rows[3], rimg.cols[3]], pts[3], rtol=1e-5)
    lab = project_labels(np.array([5, 7, 9, 11]), rimg)
    assert lab[rimg.rows[0], rimg.cols[0]] == 7 and lab[rimg.rows[3], rimg.cols[3]] == 11
    assert (lab[~rimg.mask] == 0).all()


def test_points_closer_than_min_range_are_not_shown() -> None:
    pts = np.array([_pt(0, -5, 0.2), _pt(40, -5, 3)], dtype=np.float32)
    rimg = project(pts, ProjectionParams(width=256, min_range_m=0.5))
    assert rimg.mask.sum() == 1 and rimg.rows.shape == (2,)


def _rotz(pts: np.ndarray, ang: float) -> np.ndarray:
    c, s = np.cos(ang), np.sin(ang)
    out = pts.copy()
    out[:, 0] = c * pts[:, 0] - s * pts[:, 1]
    out[:, 1] = s * pts[:, 0] + c * pts[:, 1]
    return out


def test_yaw_and_flip_augmentation_match_reprojecting_the_transformed_points() -> None:
    rng = np.random.default_rng(3)
    w = 256
    p = ProjectionParams(width=w)
    # one point per column centre so that the column quantisation is exact
    cols = np.arange(w)
    az = np.pi * (1.0 - 2.0 * (cols + 0.5) / w)
    el = np.deg2rad(rng.uniform(-20, 0, w))
    r = rng.uniform(5, 30, w)
    pts = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el), rng.uniform(0, 1, w)], 1).astype(np.float32)
    labels = rng.integers(1, 20, w)
    rimg = project(pts, p)
    lab = project_labels(labels, rimg)
    img_a, lab_a = augment(rimg.image, lab, np.random.default_rng(7), AugmentSettings(random_yaw=True, flip_y_prob=0.0, max_dropout=0.0, crop_width=w))
    shift = int(np.random.default_rng(7).integers(0, w))
    ref = project(_rotz(pts, -2 * np.pi * shift / w), p)
    np.testing.assert_allclose(img_a, ref.image, atol=1e-3)
    np.testing.assert_array_equal(lab_a, project_labels(labels, ref))
    img_f, lab_f = augment(rimg.image, lab, np.random.default_rng(0), AugmentSettings(random_yaw=False, flip_y_prob=1.0, max_dropout=0.0, crop_width=w))
    flipped = pts.copy()
    flipped[:, 1] *= -1
    ref_f = project(flipped, p)
    np.testing.assert_allclose(img_f, ref_f.image, atol=1e-3)
    np.testing.assert_array_equal(lab_f, project_labels(labels, ref_f))


def test_dropout_and_crop() -> None:
    rng = np.random.default_rng(0)
    img = rng.uniform(1, 2, (5, 64, 128)).astype(np.float32)
    lab = rng.integers(1, 20, (64, 128))
    out, lo = augment(img, lab, rng, AugmentSettings(random_yaw=False, flip_y_prob=0.0, max_dropout=0.9, crop_width=32))
    assert out.shape == (5, 64, 32) and lo.shape == (64, 32)
    dropped = out[0] == 0
    assert (lo[dropped] == 0).all() and (out[:, dropped] == 0).all()


def test_intensity_jitter_changes_only_the_intensity_of_valid_pixels() -> None:
    rng = np.random.default_rng(0)
    img = rng.uniform(1, 2, (5, 64, 128)).astype(np.float32)
    img[4] = rng.uniform(0.2, 0.4, (64, 128))
    img[:, :, :10] = 0.0
    lab = rng.integers(1, 20, (64, 128))
    aug = AugmentSettings(random_yaw=False, flip_y_prob=0.0, max_dropout=0.0, crop_width=128, intensity_scale=0.5,
                          intensity_noise=0.1)
    out, lo = augment(img, lab, np.random.default_rng(1), aug)
    np.testing.assert_array_equal(out[:4], img[:4])
    np.testing.assert_array_equal(lo, lab)
    assert (out[4, :, :10] == 0).all() and out[4].min() >= 0 and out[4].max() <= 1
    assert not np.allclose(out[4, :, 10:], img[4, :, 10:])
