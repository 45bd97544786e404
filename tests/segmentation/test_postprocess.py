from __future__ import annotations

import numpy as np

from sgm_odometry.segmentation.postprocess import KnnParams, knn_labels


def _scene() -> tuple[np.ndarray, np.ndarray]:
    h, w = 8, 16
    rng_img = np.full((h, w), 20.0, dtype=np.float32)  # a wall at 20 m labelled 3
    lab = np.full((h, w), 3)
    rng_img[:, 5] = 5.0  # a pole at 5 m in column 5 labelled 7
    lab[:, 5] = 7
    return rng_img, lab


def test_hidden_point_behind_an_occluder_takes_the_label_of_its_surface() -> None:
    r_img, lab = _scene()
    rows = np.array([4, 4, 4])
    cols = np.array([5, 5, 9])
    ranges = np.array([20.1, 5.05, 20.0], dtype=np.float32)  # wall point hidden by the pole, a pole point, a wall point
    for all_points in (False, True):
        out = knn_labels(r_img, lab, rows, cols, ranges, 10, KnnParams(window=5, k=5, cutoff_m=1.0, all_points=all_points))
        np.testing.assert_array_equal(out, [3, 7, 3])


def test_without_close_neighbours_the_pixel_label_stays_and_columns_wrap() -> None:
    r_img, lab = _scene()
    lab[:, 0] = 2
    lab[:, 15] = 2
    r_img[:, 15] = 40.0
    # a point at 40 m in column 0 only finds range-consistent neighbours across the wrap (column 15)
    out = knn_labels(r_img, lab, np.array([3, 3]), np.array([0, 1]), np.array([40.0, 60.0], np.float32), 10,
                     KnnParams(window=3, k=3, cutoff_m=1.0))
    assert out[0] == 2
    assert out[1] == 3  # nothing within 1 m of 60 m: keeps its own pixel's label


def test_empty_pixels_do_not_vote() -> None:
    r_img, lab = _scene()
    r_img[:, 8:12] = 0.0
    lab[:, 8:12] = 9
    out = knn_labels(r_img, lab, np.array([4]), np.array([10]), np.array([0.3], np.float32), 10, KnnParams())
    assert out[0] == 9  # no voter within the cutoff: own (empty) pixel's network label
