"""The compiled projection and post-processing kernels against plain-Python statements of what they compute."""

from __future__ import annotations

import numpy as np
import pytest

from sgm_odometry.segmentation._kernels import best_class, closest_point_per_pixel, fill_image, knn_vote, uniform_windows


def _knn_reference(r_img: np.ndarray, lab: np.ndarray, rows: np.ndarray, cols: np.ndarray, ranges: np.ndarray,
                   n_classes: int, window: int, k: int, cutoff: float, all_points: bool) -> np.ndarray:
    h, w = r_img.shape
    half = window // 2
    out = []
    for r0, c0, pr in zip(rows, cols, ranges):
        own = int(lab[r0, c0])
        near = not abs(pr - r_img[r0, c0]) > cutoff  # the surface its pixel shows
        if near and not all_points:
            out.append(own)
            continue
        if near:  # all points: the vote of the range the pixel shows
            pr = r_img[r0, c0]
        cand = []  # (difference, window order, label)
        for dr in range(window):
            for dc in range(window):
                rr, cc = r0 - half + dr, (c0 - half + dc) % w
                if 0 <= rr < h and r_img[rr, cc] > 0:
                    cand.append((abs(float(r_img[rr, cc]) - float(pr)), dr * window + dc, int(lab[rr, cc])))
                else:
                    cand.append((np.inf, dr * window + dc, 0))
        voters = [c for c in sorted(cand)[:k] if c[0] <= cutoff]
        if not voters:
            out.append(own)
            continue
        counts = np.bincount([c[2] for c in voters], minlength=n_classes)
        out.append(int(np.argmax(counts)))
    return np.array(out)


@pytest.mark.parametrize("layout", ["noise", "blocks"])
@pytest.mark.parametrize("all_points", [False, True])
def test_knn_vote_matches_the_plain_statement_of_the_rule(all_points: bool, layout: str) -> None:
    rng = np.random.default_rng(4)
    h, w, n_cls = 6, 12, 5
    # few distinct ranges (on a 0.25 m grid: exact float32 differences) so that distance ties are common
    r_img = rng.integers(1, 40, (h, w)).astype(np.float32) * np.float32(0.25)
    r_img[rng.random((h, w)) < 0.2] = 0.0  # empty pixels
    if layout == "noise":
        lab = rng.integers(0, n_cls, (h, w))
    else:  # regions of one label, where the uniform-window shortcut applies, with labels under the empty pixels
        lab = np.broadcast_to((np.arange(w) // 5) % n_cls + 2 * (np.arange(h)[:, None] // 4), (h, w)) % n_cls
        lab = np.where(r_img > 0, lab, rng.integers(0, n_cls, (h, w)))
        assert uniform_windows(r_img, lab, 3)[r_img > 0].mean() > 0.3
    n = 400
    rows, cols = rng.integers(0, h, n), rng.integers(0, w, n)
    ranges = (rng.integers(1, 40, n) * 0.25).astype(np.float32)
    for window, k, cutoff in ((3, 3, 0.5), (5, 5, 1.0), (3, 9, 2.0), (1, 1, 0.3)):
        got = knn_vote(r_img, lab, rows, cols, ranges, n_cls, window, k, cutoff, all_points)
        want = _knn_reference(r_img, lab, rows, cols, ranges, n_cls, window, k, cutoff, all_points)
        np.testing.assert_array_equal(got, want, err_msg=f"window {window}, k {k}, cutoff {cutoff}")


def test_uniform_windows_read_only_valid_pixels_with_rows_clipped_and_columns_wrapping() -> None:
    r_img = np.ones((3, 6), dtype=np.float32)
    lab = np.zeros((3, 6), dtype=np.int64)
    lab[0, 5] = 1
    uni = uniform_windows(r_img, lab, 3)
    want = np.ones((3, 6), dtype=bool)
    want[0:2, [4, 5, 0]] = False  # (0, 5) is in the windows of columns 4, 5 and, wrapping, 0; rows 0-1 only
    np.testing.assert_array_equal(uni, want)
    r_img[0, 5] = 0.0  # an empty pixel does not count, whatever its label
    assert uniform_windows(r_img, lab, 3).all()


def test_closest_point_per_pixel_keeps_the_nearest_and_ties_go_to_the_last_point() -> None:
    rows = np.array([0, 0, 0, 1, 1, 2], dtype=np.int64)
    cols = np.array([1, 1, 1, 2, 2, 0], dtype=np.int64)
    r = np.array([5.0, 3.0, 4.0, 2.0, 2.0, 0.2], dtype=np.float32)
    pp = closest_point_per_pixel(rows, cols, r, 0.5, 3, 3)
    want = np.full((3, 3), -1)
    want[0, 1] = 1  # 3 m is the nearest
    want[1, 2] = 4  # equal ranges: the later point
    np.testing.assert_array_equal(pp, want)  # the 0.2 m point is nearer than min_range: pixel (2, 0) stays empty
    r_nan = r.copy()
    r_nan[1] = np.nan
    assert closest_point_per_pixel(rows, cols, r_nan, 0.5, 3, 3)[0, 1] == 2  # a NaN range is never shown
    pts = np.arange(24, dtype=np.float32).reshape(6, 4)
    img = fill_image(pts, r, pp)
    assert img.shape == (5, 3, 3)
    np.testing.assert_array_equal(img[:, 0, 1], [3.0, 4, 5, 6, 7])
    np.testing.assert_array_equal(img[:, 1, 2], [2.0, 16, 17, 18, 19])
    assert (img[:, pp < 0] == 0).all()


def test_best_class_is_argmax_from_the_first_class_on_any_layout() -> None:
    rng = np.random.default_rng(1)
    logits = rng.integers(0, 4, (6, 5, 7)).astype(np.float32)  # many ties
    for first in (0, 1):
        np.testing.assert_array_equal(best_class(logits, first), logits[first:].argmax(axis=0) + first)
    hwc = np.ascontiguousarray(logits.transpose(1, 2, 0)).transpose(2, 0, 1)  # channels-last strides
    np.testing.assert_array_equal(best_class(hwc, 1), logits[1:].argmax(axis=0) + 1)

