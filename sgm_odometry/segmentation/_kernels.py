"""Compiled (numba) inner loops of the segmenter's projection and post-processing.

Each kernel gives the result of the numpy code it replaced (the closest point per pixel with ties to the
highest point index, the image fill, the argmax over classes with ties to the lowest class); only the kNN vote
orders neighbours at exactly equal range differences by their place in the window, where numpy's
``argpartition`` left that order unspecified. They remove the temporary arrays and the ``ufunc.at`` calls that
cost ~10 ms per 120k-point scan. Compiled on first use and cached next to this file (``cache=True``); the
modules that use them import this one lazily.
"""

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
def knn_vote(range_image: np.ndarray, label_image: np.ndarray, rows: np.ndarray, cols: np.ndarray,
             ranges_m: np.ndarray, n_classes: int, window: int, k: int, cutoff_m: float, all_points: bool) -> np.ndarray:
    """(N,) int64 label per point: the kNN clean-up of :func:`~sgm_odometry.segmentation.postprocess.knn_labels`.

    range_image: (H, W) float32 range [m] per pixel, <= 0 where empty; label_image: (H, W) int64; rows, cols: (N,)
    int64 pixel of each point; ranges_m: (N,) float32. A point votes when ``all_points`` or its range differs from
    its pixel's by more than ``cutoff_m``: the ``k`` window pixels (rows clipped, columns wrapping) with the
    smallest range difference, ties in window order, vote if within ``cutoff_m``; the most votes win (ties to
    the lowest label); no vote keeps the pixel's label.
    """
    h, w = range_image.shape
    n = rows.shape[0]
    half = window // 2
    s = window * window
    kk = min(k, s)
    cut = np.float32(cutoff_m)
    inf = np.float32(np.inf)
    out = np.empty(n, dtype=np.int64)
    d_best = np.empty(kk, dtype=np.float32)
    l_best = np.empty(kk, dtype=np.int64)
    counts = np.zeros(n_classes, dtype=np.int64)
    for i in range(n):
        r0 = rows[i]
        c0 = cols[i]
        own = label_image[r0, c0]
        out[i] = own
        pr = ranges_m[i]
        if not all_points:
            shown = range_image[r0, c0]
            if not abs(pr - shown) > cut:
                continue
        # the kk smallest differences so far, sorted ascending (insertion; a later equal one goes after)
        m = 0
        for dr in range(window):
            rr = r0 - half + dr
            for dc in range(window):
                if rr < 0 or rr >= h:
                    d = inf
                    lab = 0
                else:
                    cc = (c0 - half + dc) % w
                    rv = range_image[rr, cc]
                    d = abs((rv if rv > 0 else inf) - pr)
                    lab = label_image[rr, cc]
                if m < kk:
                    j = m
                    m += 1
                elif d < d_best[kk - 1]:
                    j = kk - 1
                else:
                    continue
                while j > 0 and d_best[j - 1] > d:
                    d_best[j] = d_best[j - 1]
                    l_best[j] = l_best[j - 1]
                    j -= 1
                d_best[j] = d
                l_best[j] = lab
        n_votes = 0
        for j in range(m):
            if d_best[j] <= cut:
                counts[l_best[j]] += 1
                n_votes += 1
        if n_votes > 0:
            best = 0
            for c in range(n_classes):
                if counts[c] > counts[best]:
                    best = c
            out[i] = best
            for j in range(m):
                counts[l_best[j]] = 0
    return out
