"""Batched weighted Kabsch (rigid SVD fit) in pure numpy.

Local to ``registration/`` until ``geometry/umeyama.py`` lands; then this can delegate to it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def kabsch_batched(src_m: Array, dst_m: Array, weights: Array | None = None) -> Array:
    """Rigid transforms minimising ``sum_i w_i |R src_i + t - dst_i|^2``, one per batch row.

    Args:
        src_m: (..., L, 3) source points [m] (frame ``source``).
        dst_m: (..., L, 3) corresponding target points [m] (frame ``target``).
        weights: (..., L) non-negative weights, or None for uniform. Rows whose weights sum to 0 fall back
            to uniform weights.

    Returns:
        (..., 4, 4) float64 ``T_target_source`` (det(R) = +1, reflections corrected).
    """
    src = np.asarray(src_m, dtype=np.float64)
    dst = np.asarray(dst_m, dtype=np.float64)
    if weights is None:
        w = np.ones(src.shape[:-1])
    else:
        w = np.broadcast_to(np.asarray(weights, dtype=np.float64), src.shape[:-1]).copy()
    wsum = w.sum(axis=-1, keepdims=True)
    bad = wsum[..., 0] <= 0
    if np.any(bad):
        w[bad] = 1.0
        wsum = w.sum(axis=-1, keepdims=True)
    wn = w / wsum
    mu_s = np.einsum("...l,...lk->...k", wn, src)
    mu_d = np.einsum("...l,...lk->...k", wn, dst)
    sc = src - mu_s[..., None, :]
    dc = dst - mu_d[..., None, :]
    H = np.einsum("...l,...li,...lj->...ij", wn, sc, dc)  # (...,3,3) = sum w s d^T
    U, _, Vt = np.linalg.svd(H)
    V = np.swapaxes(Vt, -1, -2)
    d = np.sign(np.linalg.det(V @ np.swapaxes(U, -1, -2)))
    d = np.where(d == 0, 1.0, d)
    D = np.zeros(H.shape)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = d
    R = V @ D @ np.swapaxes(U, -1, -2)
    t = mu_d - np.einsum("...ij,...j->...i", R, mu_s)
    T = np.zeros(src.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T
