"""Coarse registration on matched instance centroids: RANSAC over minimal 3-point samples + weighted Kabsch.

Frames: ``source`` is scan X of :class:`~sgm_odometry.types.Matches` (``pairs[:, 0]``), ``target`` is scan Y
(``pairs[:, 1]``). The result ``T_target_source`` maps source-scan points into the target scan
(``p_target = T_target_source @ p_source``).

Failures (fewer than 3 matches, collinear centroids, too few inliers) are reported in
:attr:`CoarseResult.reason`, never raised.
"""

from __future__ import annotations

import dataclasses

import logging
from dataclasses import dataclass, field
from math import comb

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.config import CoarseRegistrationConfig
from sgm_odometry.registration._kabsch import kabsch_batched

try:  # shared single-set weighted Kabsch (geometry layer); the batched local one scores the hypotheses
    from sgm_odometry.geometry.umeyama import kabsch_umeyama as _kabsch_single
except ImportError:  # pragma: no cover - until geometry/umeyama.py is merged
    _kabsch_single = None
from sgm_odometry.types import Instances, Matches

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

#: Reason codes of a failed coarse registration.
REASON_TOO_FEW_MATCHES = "too_few_matches"
REASON_COLLINEAR = "degenerate_collinear"
REASON_NO_VALID_SAMPLE = "no_valid_sample"
REASON_TOO_FEW_INLIERS = "too_few_inliers"
REASON_BAD_INPUT = "bad_input"


@dataclass(frozen=True)
class CoarseResult:
    """Outcome of :func:`ransac_kabsch` / :func:`register_instances`.

    Attributes:
        success: True when a transform was found that passes the inlier checks.
        T_target_source: (4, 4) float64 transform mapping source points into the target frame (identity on
            failure).
        inlier_indices: (K,) int64 indices into the correspondence rows given to :func:`ransac_kabsch`
            (for :func:`register_instances`: rows of ``matches.pairs``).
        n_inliers: K.
        n_correspondences: number of correspondences considered (after class filtering).
        inlier_ratio: K / n_correspondences (0 when there are none).
        rmse_m: RMS centroid residual over the inliers [m] (inf on failure).
        n_hypotheses: number of non-degenerate minimal samples that were scored.
        reason: None on success, else a reason code (``too_few_matches``, ``degenerate_collinear``,
            ``no_valid_sample``, ``too_few_inliers``, ``bad_input``) followed by details.
    """

    success: bool
    T_target_source: Array
    inlier_indices: NDArray[np.int64]
    n_inliers: int
    n_correspondences: int
    inlier_ratio: float
    rmse_m: float
    n_hypotheses: int = 0
    reason: str | None = None
    extra: dict[str, float] = field(default_factory=dict, compare=False)


def _failure(reason: str, n: int, n_hyp: int = 0) -> CoarseResult:
    log.debug("coarse registration failed: %s", reason)
    return CoarseResult(
        success=False,
        T_target_source=np.eye(4),
        inlier_indices=np.zeros(0, dtype=np.int64),
        n_inliers=0,
        n_correspondences=n,
        inlier_ratio=0.0,
        rmse_m=float("inf"),
        n_hypotheses=n_hyp,
        reason=reason,
    )


def off_axis_spread_m(points_m: Array) -> float:
    """RMS distance [m] of (L, 3) points from their best-fit line (second singular value / sqrt(L))."""
    p = np.asarray(points_m, dtype=np.float64)
    if p.shape[0] < 2:
        return 0.0
    s = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    return float(s[1] / np.sqrt(p.shape[0])) if s.size > 1 else 0.0


def loo_off_axis_spread_m(points_m: Array) -> float:
    """Smallest off-axis RMS spread [m] of (K, 3) points after leaving any one point out (K >= 4).

    A line of points plus one stray point has a large plain spread but a leave-one-out spread near zero:
    the rotation about the line would hinge on a single correspondence. For K < 4 the plain spread.
    """
    p = np.asarray(points_m, dtype=np.float64)
    k = p.shape[0]
    if k < 4:
        return off_axis_spread_m(p)
    p = p - p.mean(axis=0)
    n = k - 1
    s1 = p.sum(axis=0)[None, :] - p  # (K,3) sums without point i
    outer = p.T @ p  # (3,3)
    cov = (outer[None] - p[:, :, None] * p[:, None, :]) / n - (s1[:, :, None] * s1[:, None, :]) / n**2
    ev = np.linalg.eigvalsh(cov)  # ascending, (K,3)
    return float(np.sqrt(max(ev[:, 1].min(), 0.0)))


def _sample_triplets(n: int, n_hyp: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """(H, 3) index triplets with distinct entries: all of them when C(n,3) <= n_hyp, else random ones."""
    if comb(n, 3) <= n_hyp:
        a, b, c = np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij")
        keep = (a < b) & (b < c)
        return np.stack([a[keep], b[keep], c[keep]], axis=1).astype(np.int64)
    # draw with replacement per row, then redraw rows that repeat an index (vectorised, few rounds)
    idx = rng.integers(0, n, size=(n_hyp, 3))
    for _ in range(20):
        dup = (idx[:, 0] == idx[:, 1]) | (idx[:, 0] == idx[:, 2]) | (idx[:, 1] == idx[:, 2])
        if not dup.any():
            break
        idx[dup] = rng.integers(0, n, size=(int(dup.sum()), 3))
    dup = (idx[:, 0] == idx[:, 1]) | (idx[:, 0] == idx[:, 2]) | (idx[:, 1] == idx[:, 2])
    return idx[~dup].astype(np.int64)


#: hypotheses scored per round when RANSAC stops adaptively
RANSAC_CHUNK = 64


def _enough_samples(n_scored: int, inlier_ratio: float, confidence: float) -> bool:
    """Whether ``n_scored`` minimal 3-point samples find an all-inlier one with ``confidence`` at ``inlier_ratio``."""
    p_good = inlier_ratio**3
    if p_good >= 1.0:
        return True
    if p_good <= 0.0:
        return False
    return n_scored >= np.log(1.0 - confidence) / np.log1p(-p_good)


def _triangle_area(p: Array) -> Array:
    """(H,) areas [m^2] of (H, 3, 3) triangles."""
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


def _residuals(T: Array, src: Array, dst: Array) -> Array:
    """(..., L) distances |T src - dst| for transforms (..., 4, 4) and points (L, 3)."""
    moved = np.einsum("...ij,lj->...li", T[..., :3, :3], src) + T[..., None, :3, 3]
    return np.linalg.norm(moved - dst, axis=-1)


def _refit(src: Array, dst: Array, w: Array) -> Array:
    """Weighted Kabsch on (K, 3) inliers (uniform weights when the scores sum to 0)."""
    if w.sum() <= 0:
        w = np.ones_like(w)
    if _kabsch_single is not None:
        T, _ = _kabsch_single(src, dst, weights=w, with_scale=False)
        return np.asarray(T, dtype=np.float64)
    return kabsch_batched(src, dst, w)


def ransac_kabsch(
    src_m: Array,
    dst_m: Array,
    weights: Array | None = None,
    config: CoarseRegistrationConfig | None = None,
) -> CoarseResult:
    """Robust rigid fit ``dst ~ T_target_source @ src`` from putative correspondences.

    Minimal 3-point samples are drawn (seeded by ``config.seed``; exhaustively when few), degenerate ones
    (triangle area below ``min_triangle_area_m2`` in either frame, or side lengths that disagree by more
    than twice the inlier threshold) are skipped, hypotheses are scored all at once (inlier count, ties
    broken by the truncated squared error), and the best one is refit on its inliers with ``weights``.

    Args:
        src_m: (L, 3) source centroids [m] in the source frame.
        dst_m: (L, 3) corresponding target centroids [m] in the target frame.
        weights: (L,) non-negative correspondence weights (match scores), or None for uniform.
        config: RANSAC settings (defaults when None).

    Returns:
        A :class:`CoarseResult`; ``success`` False with a ``reason`` when no reliable transform exists.
    """
    cfg = config or CoarseRegistrationConfig()
    src = np.asarray(src_m, dtype=np.float64).reshape(-1, 3) if np.size(src_m) else np.zeros((0, 3))
    dst = np.asarray(dst_m, dtype=np.float64).reshape(-1, 3) if np.size(dst_m) else np.zeros((0, 3))
    n = src.shape[0]
    if dst.shape[0] != n:
        return _failure(f"{REASON_BAD_INPUT}: {n} source vs {dst.shape[0]} target points", n)
    if n < 3:
        return _failure(f"{REASON_TOO_FEW_MATCHES}: {n} correspondences, need at least 3", n)
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape[0] != n:
        return _failure(f"{REASON_BAD_INPUT}: {w.shape[0]} weights for {n} correspondences", n)
    finite = np.isfinite(src).all(axis=1) & np.isfinite(dst).all(axis=1) & np.isfinite(w)
    if not finite.all():
        return _failure(f"{REASON_BAD_INPUT}: {int((~finite).sum())} non-finite correspondences", n)
    w = np.clip(w, 0.0, None)
    spread_src, spread_dst = off_axis_spread_m(src), off_axis_spread_m(dst)
    if min(spread_src, spread_dst) < cfg.min_spread_m:
        return _failure(
            f"{REASON_COLLINEAR}: centroids off-axis spread {min(spread_src, spread_dst):.3f} m "
            f"< min_spread_m {cfg.min_spread_m}",
            n,
        )

    thr = cfg.ransac_inlier_threshold_m
    rng = np.random.default_rng(cfg.seed)
    trip = _sample_triplets(n, cfg.ransac_hypotheses, rng)
    if cfg.ransac_confidence < 1.0:
        trip = trip[rng.permutation(trip.shape[0])]  # exhaustive triplets come sorted: stop on a random subset
    ps, pd = src[trip], dst[trip]  # (H,3,3)
    ok = (_triangle_area(ps) >= cfg.min_triangle_area_m2) & (_triangle_area(pd) >= cfg.min_triangle_area_m2)
    # rigid-invariant pre-check: the three side lengths must agree in both frames
    sides = lambda p: np.linalg.norm(p[:, [1, 2, 0]] - p, axis=2)  # noqa: E731
    ok &= np.all(np.abs(sides(ps) - sides(pd)) <= 2.0 * thr, axis=1)
    trip, ps, pd = trip[ok], ps[ok], pd[ok]
    n_hyp = int(trip.shape[0])
    if n_hyp == 0:
        return _failure(
            f"{REASON_NO_VALID_SAMPLE}: no non-degenerate, length-consistent 3-point sample among {n} matches", n
        )

    # score in chunks (bounded memory at chunk x L); with ransac_confidence < 1 stop once the best inlier
    # ratio w makes a better minimal sample unlikely: N = log(1 - confidence) / log(1 - w^3) samples
    best_count, best_cost, best_T = -1, np.inf, np.eye(4)
    adaptive = cfg.ransac_confidence < 1.0
    chunk = min(max(1, 2_000_000 // max(n, 1)), RANSAC_CHUNK if adaptive else n_hyp)
    n_scored = 0
    for s in range(0, n_hyp, chunk):
        T_h = kabsch_batched(ps[s : s + chunk], pd[s : s + chunk])  # (h,4,4)
        r = _residuals(T_h, src, dst)  # (h, L)
        counts = (r < thr).sum(axis=1)
        cost = np.minimum(r, thr) ** 2
        cost = cost.sum(axis=1)
        # lexicographic: max count, then min truncated cost
        order = np.lexsort((cost, -counts))
        k = int(order[0])
        if counts[k] > best_count or (counts[k] == best_count and cost[k] < best_cost):
            best_count, best_cost, best_T = int(counts[k]), float(cost[k]), T_h[k]
        n_scored = min(s + chunk, n_hyp)
        if adaptive and n_scored < n_hyp and _enough_samples(n_scored, best_count / n, cfg.ransac_confidence):
            break
    n_hyp = n_scored

    T = best_T
    inl = np.flatnonzero(_residuals(T, src, dst) < thr)
    for _ in range(cfg.refit_iterations):
        if inl.size < 3 or off_axis_spread_m(src[inl]) < cfg.min_spread_m:
            break
        T_new = _refit(src[inl], dst[inl], w[inl])
        inl_new = np.flatnonzero(_residuals(T_new, src, dst) < thr)
        if inl_new.size < inl.size:
            break
        converged = np.array_equal(inl_new, inl)
        T, inl = T_new, inl_new
        if converged:
            break

    if cfg.irls_iterations and inl.size >= 3 and off_axis_spread_m(src[inl]) >= cfg.min_spread_m:
        # robust refinement on the fixed inlier set: an inlier that is a wrong match (residual near the
        # threshold) pulls a least-squares fit; Cauchy weights shrink its say (Huber / Cauchy IRLS)
        for _ in range(cfg.irls_iterations):
            r = _residuals(T, src[inl], dst[inl])
            T = _refit(src[inl], dst[inl], w[inl] / (1.0 + (r / cfg.irls_scale_m) ** 2))

    n_in = int(inl.size)
    ratio = n_in / n
    rmse = float(np.sqrt(np.mean(_residuals(T, src[inl], dst[inl]) ** 2))) if n_in else float("inf")
    if n_in < cfg.min_inliers or ratio < cfg.min_inlier_ratio:
        res = _failure(
            f"{REASON_TOO_FEW_INLIERS}: {n_in}/{n} inliers (min_inliers {cfg.min_inliers}, "
            f"min_inlier_ratio {cfg.min_inlier_ratio})",
            n,
            n_hyp,
        )
        return res
    inl_spread = min(loo_off_axis_spread_m(src[inl]), loo_off_axis_spread_m(dst[inl]))
    if inl_spread < cfg.min_spread_m:
        return _failure(
            f"{REASON_COLLINEAR}: inlier centroids off-axis spread (leave-one-out) {inl_spread:.3f} m < min_spread_m "
            f"{cfg.min_spread_m}",
            n,
            n_hyp,
        )
    return CoarseResult(
        success=True,
        T_target_source=T,
        inlier_indices=inl.astype(np.int64),
        n_inliers=n_in,
        n_correspondences=n,
        inlier_ratio=ratio,
        rmse_m=rmse,
        n_hypotheses=n_hyp,
        reason=None,
        extra={"inlier_spread_m": inl_spread},
    )


def register_instances(
    source: Instances,
    target: Instances,
    matches: Matches,
    config: CoarseRegistrationConfig | None = None,
) -> CoarseResult:
    """Coarse ``T_target_source`` from matched instance centroids.

    Args:
        source: instances of scan X (``matches.pairs[:, 0]`` index them), centroids in the source LiDAR frame.
        target: instances of scan Y (``matches.pairs[:, 1]``), centroids in the target LiDAR frame.
        matches: putative correspondences with scores (used as refit weights).
        config: settings; with ``require_same_class`` matches across classes are dropped first.

    Returns:
        :class:`CoarseResult` whose ``inlier_indices`` index rows of ``matches.pairs``.
    """
    cfg = config or CoarseRegistrationConfig()
    pairs = np.asarray(matches.pairs, dtype=np.int64).reshape(-1, 2)
    scores = np.asarray(matches.scores, dtype=np.float64).reshape(-1)
    if pairs.shape[0] != scores.shape[0]:
        return _failure(f"{REASON_BAD_INPUT}: {pairs.shape[0]} pairs but {scores.shape[0]} scores", pairs.shape[0])
    if pairs.size and (
        pairs[:, 0].min() < 0 or pairs[:, 0].max() >= len(source) or pairs[:, 1].min() < 0
        or pairs[:, 1].max() >= len(target)
    ):
        return _failure(f"{REASON_BAD_INPUT}: match indices out of range", pairs.shape[0])
    rows = np.arange(pairs.shape[0])
    if cfg.require_same_class and pairs.size:
        same = source.class_ids[pairs[:, 0]] == target.class_ids[pairs[:, 1]]
        rows = rows[same]
    res = ransac_kabsch(
        source.centroids_m[pairs[rows, 0]], target.centroids_m[pairs[rows, 1]], scores[rows], cfg
    )
    if rows.size == pairs.shape[0]:
        return res
    # inlier indices refer to the class-filtered rows: map them back to rows of matches.pairs
    return dataclasses.replace(res, inlier_indices=rows[res.inlier_indices].astype(np.int64))
