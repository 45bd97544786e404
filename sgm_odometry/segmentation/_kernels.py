"""Compiled (numba) inner loops of the segmenter's projection and post-processing.

Each kernel gives the result of the numpy code it replaced (the closest point per pixel with ties to the
highest point index, the image fill, the argmax over classes with ties to the lowest class); only the kNN vote
orders neighbours at exactly equal range differences by their place in the window, where numpy's
``argpartition`` left that order unspecified, and, voting for every point, gives the points within the cutoff of
their pixel's range that pixel's vote. They remove the temporary arrays and the ``ufunc.at`` calls that
cost ~10 ms per 120k-point scan. Compiled on first use and cached next to this file (``cache=True``); the
modules that use them import this one lazily. All are serial."""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = {"cache": True, "nogil": True, "boundscheck": False}


@njit(**_JIT)
def closest_point_per_pixel(rows: np.ndarray, cols: np.ndarray, ranges_m: np.ndarray, min_range_m: float,
                            height: int, width: int) -> np.ndarray:
    """(height, width) int64 index of the point with the smallest range in each pixel, -1 where empty.

    Points nearer than ``min_range_m`` are left out; among equal ranges the highest point index wins.
    rows, cols: (N,) int64 pixel of each point (inside the image); ranges_m: (N,) float32.
    """
    pixel_point = np.full((height, width), -1, dtype=np.int64)
    lo = np.float32(min_range_m)
    for i in range(rows.shape[0]):
        r = ranges_m[i]
        if not r >= lo:  # NaN ranges are left out too
            continue
        j = pixel_point[rows[i], cols[i]]
        if j < 0 or r <= ranges_m[j]:
            pixel_point[rows[i], cols[i]] = i
    return pixel_point


@njit(**_JIT)
def fill_image(points: np.ndarray, ranges_m: np.ndarray, pixel_point: np.ndarray) -> np.ndarray:
    """(5, H, W) float32 range [m], x, y, z [m], intensity of the point each pixel shows; 0 where empty.

    points: (N, >=4) float32; ranges_m: (N,) float32; pixel_point: (H, W) int64 from :func:`closest_point_per_pixel`.
    """
    h, w = pixel_point.shape
    image = np.zeros((5, h, w), dtype=np.float32)
    for r in range(h):
        for c in range(w):
            i = pixel_point[r, c]
            if i >= 0:
                image[0, r, c] = ranges_m[i]
                image[1, r, c] = points[i, 0]
                image[2, r, c] = points[i, 1]
                image[3, r, c] = points[i, 2]
                image[4, r, c] = points[i, 3]
    return image


@njit(**_JIT)
def best_class(logits: np.ndarray, first_class: int) -> np.ndarray:
    """(H, W) int64 class with the highest logit per pixel among classes ``first_class``.. of (C, H, W) logits
    (any strides); ties go to the lowest class, as ``argmax`` does."""
    n, h, w = logits.shape
    out = np.full((h, w), first_class, dtype=np.int64)
    for r in range(h):
        for c in range(w):
            best = logits[first_class, r, c]
            k_best = first_class
            for k in range(first_class + 1, n):
                v = logits[k, r, c]
                if v > best:
                    best = v
                    k_best = k
            out[r, c] = k_best
    return out


@njit(**_JIT)
def _wrap_column(c: int, w: int) -> int:
    """Column ``c`` of an image ``w`` wide, wrapping once around the azimuth (-w <= c < 2w)."""
    if c < 0:
        return c + w
    if c >= w:
        return c - w
    return c


@njit(**_JIT)
def uniform_windows(range_image: np.ndarray, label_image: np.ndarray, window: int) -> np.ndarray:
    """(H, W) bool: the valid pixels (range > 0) of the ``window`` x ``window`` window around each pixel (rows
    clipped, columns wrapping) all carry one label; True also where the window has no valid pixel.

    The kNN vote of a point whose own pixel is valid and whose window is uniform gives that label, whatever the
    ranges: :func:`knn_vote` skips those points (~60 % of a scan).
    """
    h, w = range_image.shape
    half = window // 2
    big = np.iinfo(np.int64).max
    lo_row = np.empty((h, w), dtype=np.int64)  # min / max label of the valid pixels along each row's window
    hi_row = np.empty((h, w), dtype=np.int64)
    for r in range(h):
        for c in range(w):
            lo = big
            hi = -1
            for dc in range(-half, half + 1):
                cc = _wrap_column(c + dc, w)
                if range_image[r, cc] > 0:
                    lab = label_image[r, cc]
                    lo = min(lo, lab)
                    hi = max(hi, lab)
            lo_row[r, c] = lo
            hi_row[r, c] = hi
    out = np.empty((h, w), dtype=np.bool_)
    for r in range(h):
        for c in range(w):
            lo = big
            hi = -1
            for rr in range(max(0, r - half), min(h, r + half + 1)):
                lo = min(lo, lo_row[rr, c])
                hi = max(hi, hi_row[rr, c])
            out[r, c] = hi <= lo
    return out


@njit(**_JIT)
def _window_vote(range_image: np.ndarray, label_image: np.ndarray, r0: int, c0: int, pr: np.float32, own: int,
                 window: int, kk: int, cut: np.float32, d_cand: np.ndarray, l_cand: np.ndarray,
                 counts: np.ndarray) -> int:
    """The vote of :func:`knn_vote` for a point of range ``pr`` in pixel (r0, c0) whose pixel label is ``own``.

    Only valid pixels within the cutoff can vote, so only they are ranked (the kk nearest of them are the voters
    among the kk nearest of all), and only where they disagree. d_cand, l_cand: (window^2,) scratch;
    counts: (n_classes,) zeros, left zero.
    """
    h, w = range_image.shape
    half = window // 2
    m = 0
    first = -1
    one_label = True
    for rr in range(max(0, r0 - half), min(h, r0 + half + 1)):  # window order: rows, then columns
        for dc in range(-half, half + 1):
            cc = _wrap_column(c0 + dc, w)
            rv = range_image[rr, cc]
            if not rv > 0:
                continue
            d = abs(rv - pr)
            if not d <= cut:
                continue
            lab = label_image[rr, cc]
            if first < 0:
                first = lab
            elif lab != first:
                one_label = False
            d_cand[m] = d
            l_cand[m] = lab
            m += 1
    if m == 0:
        return own
    if one_label:  # every voter has this label, whichever they are
        return first
    if m > kk:  # the kk smallest differences, sorted ascending (insertion; a later equal one goes after)
        for q in range(m):
            d = d_cand[q]
            if q < kk:
                j = q
            elif d < d_cand[kk - 1]:
                j = kk - 1
            else:
                continue
            lab = l_cand[q]
            while j > 0 and d_cand[j - 1] > d:
                d_cand[j] = d_cand[j - 1]
                l_cand[j] = l_cand[j - 1]
                j -= 1
            d_cand[j] = d
            l_cand[j] = lab
        m = kk
    for j in range(m):
        counts[l_cand[j]] += 1
    best = 0
    for c in range(counts.shape[0]):
        if counts[c] > counts[best]:
            best = c
    for j in range(m):
        counts[l_cand[j]] = 0
    return best


@njit(**_JIT)
def pixel_votes(range_image: np.ndarray, label_image: np.ndarray, uniform: np.ndarray, n_classes: int, window: int,
                k: int, cutoff_m: float) -> np.ndarray:
    """(H, W) int64 vote of the range each valid pixel shows (:func:`knn_vote`'s rule), -1 where empty; a pixel
    with a uniform window (``uniform``, :func:`uniform_windows`) keeps its label.

    Serial: on 2 cores, numba's OpenMP threads running it in parallel (5.4 vs 7.5 ms) then spin beside torch's and
    slowed the next scan's network 2.5-fold.
    """
    h, w = range_image.shape
    kk = min(k, window * window)
    cut = np.float32(cutoff_m)
    out = np.full((h, w), -1, dtype=np.int64)
    d_cand = np.empty(window * window, dtype=np.float32)
    l_cand = np.empty(window * window, dtype=np.int64)
    counts = np.zeros(n_classes, dtype=np.int64)
    for r in range(h):
        for c in range(w):
            shown = range_image[r, c]
            if not shown > 0:
                continue
            own = label_image[r, c]
            out[r, c] = own if uniform[r, c] else _window_vote(range_image, label_image, r, c, shown, own, window, kk,
                                                               cut, d_cand, l_cand, counts)
    return out


@njit(**_JIT)
def knn_vote(range_image: np.ndarray, label_image: np.ndarray, rows: np.ndarray, cols: np.ndarray,
             ranges_m: np.ndarray, n_classes: int, window: int, k: int, cutoff_m: float, all_points: bool) -> np.ndarray:
    """(N,) int64 label per point: the kNN clean-up of :func:`~sgm_odometry.segmentation.postprocess.knn_labels`.

    range_image: (H, W) float32 range [m] per pixel, <= 0 where empty; label_image: (H, W) int64; rows, cols: (N,)
    int64 pixel of each point; ranges_m: (N,) float32.

    The vote of a range: the ``k`` window pixels (rows clipped, columns wrapping) with the smallest difference to
    it, ties in window order, vote if within ``cutoff_m``; the most votes win (ties to the lowest label); no vote
    keeps the pixel's label. A point farther than ``cutoff_m`` in range from the point its pixel shows (a hidden
    point of another surface) takes the vote of its own range. A point within ``cutoff_m`` keeps its pixel's label,
    or with ``all_points`` takes the vote of the range its pixel shows (:func:`pixel_votes`): one vote per pixel
    for the point it shows and the points of the same surface behind it.

    A point on a valid pixel whose window is uniform (:func:`uniform_windows`) keeps its label without a search
    (every voter would have it).
    """
    n = rows.shape[0]
    kk = min(k, window * window)
    cut = np.float32(cutoff_m)
    uniform = uniform_windows(range_image, label_image, window)
    votes = (pixel_votes(range_image, label_image, uniform, n_classes, window, k, cutoff_m) if all_points
             else np.empty((0, 0), dtype=np.int64))
    out = np.empty(n, dtype=np.int64)
    d_cand = np.empty(window * window, dtype=np.float32)
    l_cand = np.empty(window * window, dtype=np.int64)
    counts = np.zeros(n_classes, dtype=np.int64)
    for i in range(n):
        r0 = rows[i]
        c0 = cols[i]
        own = label_image[r0, c0]
        shown = range_image[r0, c0]
        pr = ranges_m[i]
        if (shown > 0 and uniform[r0, c0]) or (not all_points and not abs(pr - shown) > cut):
            out[i] = own
        elif abs(pr - shown) > cut:
            out[i] = _window_vote(range_image, label_image, r0, c0, pr, own, window, kk, cut, d_cand, l_cand, counts)
        elif shown > 0:
            out[i] = votes[r0, c0]
        else:  # an empty pixel (points nearer than the projection's minimum range) under a point within the cutoff
            out[i] = _window_vote(range_image, label_image, r0, c0, shown, own, window, kk, cut, d_cand, l_cand, counts)
    return out
