"""Farthest point sampling (paper §IV-A: K = 128 points per instance), batched over instances.

All instances of a scan are sampled together: one (3, M, C) array, K - 1 vectorised steps. Instances with at
most K points return all their points (cycled to K). Larger instances are first reduced to at most
``max_candidates`` candidates, then sampled exactly by FPS from the candidate farthest from the centroid.
Candidates are the segment's ``n_preferred`` leading points (one point per occupied clustering cell: a
density-independent cover that keeps isolated points and extremities, which FPS would pick first) and, in
the remaining slots, an even stride through the other points. Cost: K x M x max_candidates per scan instead
of K x (all points); measured against exact FPS in the issue-4 report.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def segment_fps(
    points: NDArray[np.floating],
    starts: NDArray[np.integer],
    counts: NDArray[np.integer],
    k: int,
    max_candidates: int = 512,
    n_preferred: NDArray[np.integer] | None = None,
) -> NDArray[np.float32]:
    """K points per segment of ``points`` by farthest point sampling.

    Args:
        points: (P, 3) points grouped by segment (instance): segment i is ``points[starts[i]:starts[i]+counts[i]]``.
        starts: (M,) int start row of each segment.
        counts: (M,) int number of points of each segment (>= 1).
        k: number of samples per segment.
        max_candidates: at most this many points of a segment enter FPS (>= k).
        n_preferred: (M,) number of leading points of each segment to take as candidates first (default 0).

    Returns:
        (M, k, 3) float32 sampled points (same frame as ``points``). Deterministic.
    """
    pts = np.asarray(points, dtype=np.float32)
    starts = np.asarray(starts, dtype=np.int64)
    counts = np.asarray(counts, dtype=np.int64)
    m = int(starts.shape[0])
    out = np.empty((m, k, 3), dtype=np.float32)
    if m == 0:
        return out
    if np.any(counts < 1):
        raise ValueError("every segment needs at least one point")
    cap = max(int(max_candidates), k)

    small = counts <= k
    if small.any():
        s, c = starts[small], counts[small]
        idx = s[:, None] + (np.arange(k, dtype=np.int64)[None, :] % c[:, None])
        out[small] = np.take(pts, idx, axis=0)
    big = np.flatnonzero(~small)
    if big.size == 0:
        return out

    s, c = starts[big], counts[big]
    pref = np.zeros(big.size, dtype=np.int64) if n_preferred is None else np.asarray(n_preferred, dtype=np.int64)[big]
    pref = np.minimum(pref, c)
    n_cand = np.minimum(c, cap)
    width = int(n_cand.max())
    j = np.arange(width, dtype=np.int64)[None, :]
    # Slots j < min(pref, cap): preferred points (strided when there are more than cap); the other slots: an
    # even stride through the non-preferred points. Padding (j >= n_cand) repeats candidate 0 (distance 0 once
    # chosen: it never displaces a real point).
    n_pref = np.minimum(pref, n_cand)
    n_rest = n_cand - n_pref
    step_pref = pref / np.maximum(n_pref, 1)
    step_rest = (c - pref) / np.maximum(n_rest, 1)
    local = np.where(
        j < n_pref[:, None],
        np.floor(j * step_pref[:, None]),
        pref[:, None] + np.floor((j - n_pref[:, None]) * step_rest[:, None]),
    ).astype(np.int64)
    local = np.where(j < n_cand[:, None], local, 0)
    c3 = np.ascontiguousarray(np.take(pts, s[:, None] + local, axis=0).transpose(2, 0, 1))  # (3, B, W) candidates
    b = big.size
    rows = np.arange(b)

    # Start from the candidate farthest from the segment's candidate centroid (deterministic, well spread).
    centroid = (c3.sum(2) - (width - n_cand) * c3[:, :, 0]) / n_cand  # (3, B); padding = candidate 0
    d0 = ((c3 - centroid[:, :, None].astype(np.float32)) ** 2).sum(0)
    sel = np.empty((b, k), dtype=np.int64)
    sel[:, 0] = d0.argmax(1)

    mind = np.full((b, width), np.inf, dtype=np.float32)  # squared distance to the nearest selected point
    buf = np.empty((3, b, width), dtype=np.float32)
    d = np.empty((b, width), dtype=np.float32)
    for i in range(1, k):
        last = c3[:, rows, sel[:, i - 1]]  # (3, B)
        np.subtract(c3, last[:, :, None], out=buf)
        np.multiply(buf, buf, out=buf)
        np.add(buf[0], buf[1], out=d)
        np.add(d, buf[2], out=d)
        np.minimum(mind, d, out=mind)
        sel[:, i] = mind.argmax(1)
    out[big] = c3[:, rows[:, None], sel].transpose(1, 2, 0)
    return out
