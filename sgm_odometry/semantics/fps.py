"""Farthest point sampling (paper §IV-A: K = 128 points per instance), batched over instances.

All instances of a scan are sampled together: one (3, M, C) candidate array, K - 1 steps in a compiled kernel
(``_kernels.fps_steps``, the same float32 arithmetic and first-argmax as vectorised numpy steps). Instances with at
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
    rows: NDArray[np.integer] | None = None,
) -> NDArray[np.float32]:
    """K points per segment of ``points`` by farthest point sampling.

    Args:
        points: (P, 3) points grouped by segment (instance): segment i is ``points[starts[i]:starts[i]+counts[i]]``.
        starts: (M,) int start row of each segment.
        counts: (M,) int number of points of each segment (>= 1).
        k: number of samples per segment.
        max_candidates: at most this many points of a segment enter FPS (>= k).
        n_preferred: (M,) number of leading points of each segment to take as candidates first (default 0).
        rows: optional (P,) row of ``points`` for each grouped position: segment i is then
            ``points[rows[starts[i]:starts[i]+counts[i]]]`` (saves gathering all points first). Only the
            first three columns of ``points`` are used.

    Returns:
        (M, k, 3) float32 sampled points (same frame as ``points``). Deterministic.
    """
    pts = np.asarray(points, dtype=np.float32)  # (P, >=3): rows are gathered whole, then cut to x, y, z
    pos = None if rows is None else np.asarray(rows, dtype=np.int64)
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
        out[small] = np.take(pts, idx if pos is None else pos[idx], axis=0)[..., :3]
    big = np.flatnonzero(~small)
    if big.size == 0:
        return out

    s, c = starts[big], counts[big]
    pref = np.zeros(big.size, dtype=np.int64) if n_preferred is None else np.asarray(n_preferred, dtype=np.int64)[big]
    pref = np.minimum(pref, c)
    n_cand = np.minimum(c, cap)
    width = int(n_cand.max())
    # Slots j < min(pref, cap): preferred points (strided when there are more than cap); the other slots: an
    # even stride through the non-preferred points. Padding (j >= n_cand) repeats candidate 0 (distance 0 once
    # chosen: it never displaces a real point).
    n_pref = np.minimum(pref, n_cand)
    n_rest = n_cand - n_pref
    step_pref = pref / np.maximum(n_pref, 1)
    step_rest = (c - pref) / np.maximum(n_rest, 1)
    from sgm_odometry.semantics import _kernels

    if pos is None:
        pos = np.arange(pts.shape[0], dtype=np.int64)
    # (3, B, W) candidates: slot j of segment b is point floor(j * step_pref) (j < n_pref), else
    # pref + floor((j - n_pref) * step_rest) (j < n_cand), else 0
    c3 = _kernels.fps_candidates(pts, pos, s, pref, n_pref, n_cand, step_pref, step_rest, width)
    b = big.size
    brow = np.arange(b)

    # Start from the candidate farthest from the segment's candidate centroid (deterministic, well spread).
    centroid = (c3.sum(2) - (width - n_cand) * c3[:, :, 0]) / n_cand  # (3, B); padding = candidate 0
    d0 = ((c3 - centroid[:, :, None].astype(np.float32)) ** 2).sum(0)
    sel = np.empty((b, k), dtype=np.int64)
    sel[:, 0] = d0.argmax(1)

    if not np.isfinite(c3).all():
        raise ValueError("segment_fps: points must be finite (filter NaN/inf rows first)")
    # Steps 1..k-1 compiled: the same float32 arithmetic and first-argmax as the vectorised numpy steps
    # (mind = min(mind, |c - last|^2) over the (B, W) candidates; padding never wins an argmax).
    _kernels.fps_steps(c3, n_cand, sel)
    out[big] = c3[:, brow[:, None], sel].transpose(1, 2, 0)
    return out
