"""Farthest point sampling (paper §IV-A: K = 128 points per instance), batched over instances.

All instances of a scan are sampled together: one (M, C) array per coordinate, K - 1 vectorised steps.
Instances with at most K points return all their points (cycled to K). Larger instances are first reduced to
at most ``max_candidates`` points by an even stride through their points (a uniform subsample in point
density), then sampled exactly by FPS from the point farthest from the centroid. With ``max_candidates`` >=
4 K the samples cover the instance as true FPS does (the covering radius differs by less than the candidate
spacing), at a fixed cost of K x M x max_candidates per scan instead of K x (all points).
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
) -> NDArray[np.float32]:
    """K points per segment of ``points`` by farthest point sampling.

    Args:
        points: (P, 3) points grouped by segment (instance): segment i is ``points[starts[i]:starts[i]+counts[i]]``.
        starts: (M,) int start row of each segment.
        counts: (M,) int number of points of each segment (>= 1).
        k: number of samples per segment.
        max_candidates: at most this many points of a segment enter FPS (>= k).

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
    n_cand = np.minimum(c, cap)
    width = int(n_cand.max())
    j = np.arange(width, dtype=np.int64)[None, :]
    # Even stride through each segment; padding repeats candidate 0 (distance 0 once it is chosen: never re-picked
    # before a real point with positive distance).
    step = c.astype(np.float64) / n_cand
    local = np.where(j < n_cand[:, None], np.floor(j * step[:, None]).astype(np.int64), 0)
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
