"""Least-squares rigid / similarity alignment of corresponding 3-D point sets (Kabsch, Umeyama 1991).

Given correspondences ``src[i] <-> dst[i]`` this finds the rotation ``R``, translation ``t`` and (optionally)
scale ``s`` minimising ``sum_i w_i * ||dst_i - (s * R @ src_i + t)||^2``. It is used for trajectory alignment
(ATE with SE(3)/Sim(3)) and for SVD registration on matched instance centroids.

Pure numpy, no IO. Degenerate inputs (fewer than 3 non-collinear points) still return a proper rotation
(``det R = +1``) that is optimal in the least-squares sense, but it is not unique about the line through the
points; call :func:`alignment_rank` to detect that case when it matters (registration should reject it).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


class DegenerateAlignmentError(ValueError):
    """The inputs cannot define an alignment (no points, zero total weight, or zero spread for a scale)."""


def _check_inputs(src: ArrayLike, dst: ArrayLike, weights: ArrayLike | None) -> tuple[Array, Array, Array]:
    src_a = np.asarray(src, dtype=np.float64)
    dst_a = np.asarray(dst, dtype=np.float64)
    if src_a.ndim != 2 or src_a.shape[1] != 3 or dst_a.shape != src_a.shape:
        raise ValueError(f"src and dst must both be (N,3); got {src_a.shape} and {dst_a.shape}")
    n = src_a.shape[0]
    if n == 0:
        raise DegenerateAlignmentError("no correspondences to align (N = 0)")
    if not (np.all(np.isfinite(src_a)) and np.all(np.isfinite(dst_a))):
        raise ValueError("src/dst contain NaN or inf")
    if weights is None:
        w = np.full(n, 1.0 / n)
    else:
        w = np.asarray(weights, dtype=np.float64).reshape(-1)
        if w.shape != (n,):
            raise ValueError(f"weights must be (N,) = ({n},), got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError("weights must be finite and non-negative")
        total = float(w.sum())
        if total <= 0.0:
            raise DegenerateAlignmentError("all weights are zero; nothing to align")
        w = w / total
    return src_a, dst_a, w


def kabsch_umeyama(
    src: ArrayLike,
    dst: ArrayLike,
    weights: ArrayLike | None = None,
    with_scale: bool = False,
) -> tuple[Array, float]:
    """Best rigid (or similarity) transform mapping ``src`` points onto ``dst`` points.

    Args:
        src: (N,3) points in frame ``src`` [m].
        dst: (N,3) corresponding points in frame ``dst`` [m].
        weights: optional (N,) non-negative weights (normalised internally); None = all equal.
        with_scale: also estimate a global scale ``s`` (Umeyama's Sim(3)); otherwise ``s = 1`` (Kabsch).

    Returns:
        ``(T_dst_src, scale)``: ``T_dst_src`` is a proper rigid (4,4) transform ``[R | t]`` (``R`` orthonormal,
        det +1) and ``scale`` a float; the alignment maps ``p_dst ~= scale * R @ p_src + t``. For
        ``with_scale=False`` this is a plain SE(3) transform usable as ``T_dst_src @ p``. Use
        :func:`similarity_matrix` for the (4,4) matrix with the scale folded in.

    Raises:
        ValueError: shapes differ or are not (N,3), non-finite values, bad weights.
        DegenerateAlignmentError: no points, zero total weight, or ``with_scale`` with all src points equal.
    """
    src_a, dst_a, w = _check_inputs(src, dst, weights)
    mu_src = w @ src_a
    mu_dst = w @ dst_a
    xs = src_a - mu_src
    xd = dst_a - mu_dst
    cov = (xd * w[:, None]).T @ xs  # (3,3) = sum_i w_i (dst_i - mu_d)(src_i - mu_s)^T
    U, D, Vt = np.linalg.svd(cov)
    S = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0.0:
        S[2] = -1.0  # reflection -> closest proper rotation
    R = (U * S) @ Vt
    if with_scale:
        var_src = float(np.sum(w * np.sum(xs * xs, axis=1)))
        if var_src <= np.finfo(np.float64).tiny:
            raise DegenerateAlignmentError("all src points coincide; a scale cannot be estimated")
        scale = float(np.sum(D * S) / var_src)
    else:
        scale = 1.0
    t = mu_dst - scale * (R @ mu_src)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T, scale


def similarity_matrix(T_dst_src: ArrayLike, scale: float) -> Array:
    """(4,4) similarity ``[scale * R | t]`` from a rigid ``[R | t]`` and a scale (as returned by kabsch_umeyama)."""
    S = np.array(T_dst_src, dtype=np.float64, copy=True)
    S[:3, :3] *= scale
    return S


def apply_alignment(T_dst_src: ArrayLike, scale: float, points_src: ArrayLike) -> Array:
    """Map (N,3) points with ``scale * R @ p + t``; returns (N,3) float64 points in the dst frame."""
    T = np.asarray(T_dst_src, dtype=np.float64)
    p = np.asarray(points_src, dtype=np.float64).reshape(-1, 3)
    return scale * (p @ T[:3, :3].T) + T[:3, 3]


def align_poses(T_dst_src: ArrayLike, scale: float, poses: ArrayLike) -> Array:
    """Apply an alignment to (N,4,4) poses ``T_src_frame`` -> ``T_dst_frame``.

    Rotations are left-multiplied by ``R``; positions map as points (``scale * R @ t + t0``), so the result
    is still a stack of rigid poses (the scale acts on positions only, as in evo's Sim(3) alignment).
    """
    T = np.asarray(T_dst_src, dtype=np.float64)
    P = np.array(poses, dtype=np.float64, copy=True)
    P[:, :3, :3] = T[:3, :3] @ P[:, :3, :3]
    P[:, :3, 3] = apply_alignment(T, scale, P[:, :3, 3])
    return P


def alignment_rank(points: ArrayLike, weights: ArrayLike | None = None, rel_tol: float = 1e-9) -> int:
    """Number of significant spread directions of (N,3) points: 0 (all equal), 1 (collinear), 2 (planar), 3.

    A rigid alignment is unique only for rank >= 2. ``rel_tol`` is relative to the largest singular value
    of the weighted, centred points.
    """
    p, _, w = _check_inputs(points, points, weights)
    x = (p - w @ p) * np.sqrt(w)[:, None]
    sv = np.linalg.svd(x, compute_uv=False)
    if sv.size == 0 or sv[0] <= np.finfo(np.float64).tiny:
        return 0
    return int(np.sum(sv > rel_tol * sv[0]))
