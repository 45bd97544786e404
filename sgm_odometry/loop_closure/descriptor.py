"""Rotation-invariant place descriptors over semantic instances, for loop-candidate retrieval.

Two levels, both built only from instance classes and centroid-to-centroid distances, so they are invariant
to any rotation of the scan (yaw included: a revisit driven in the reverse direction looks the same) and,
because they never use the sensor origin, robust to a few metres of translation between visits:

* **Global** (one vector per scan, SGPR/SGLC-style "semantic graph" statistics):
  ``[w_c * sqrt(class counts) ; w_p * sqrt(per class-pair histograms of pairwise centroid distances)]``,
  soft (linear) binning, each block L2-normalised, the whole L2-normalised. The similarity of two scans is
  the dot product, in [0, 1]; retrieval over N keyframes is one (N, D) @ (D,) matrix product.
* **Local** (one vector per instance): a histogram over (neighbour class, distance) of the other instances
  within ``local_radius_m``, sqrt + L2-normalised. Same-class instances of two scans with similar local
  vectors are proposed as correspondences (:func:`propose_correspondences`) for geometric verification,
  independently of any learned matcher.

Global dimension: ``C + C (C + 1) / 2 * B`` with C classes and B distance bins (12 classes, 15 bins: 1182).
Pure numpy, no IO.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.types import Instances, Matches

F32 = NDArray[np.float32]


@dataclass(frozen=True)
class DescriptorParams:
    """Parameters of the descriptors (mirrors :class:`sgm_odometry.config.LoopDescriptorConfig`).

    Attributes:
        pair_bin_m: width of one pairwise-distance bin of the global descriptor [m].
        pair_max_distance_m: centroid pairs farther apart than this are ignored [m].
        count_weight: weight of the class-count block relative to the pair-distance block (weight 1).
        local_radius_m: neighbours within this distance enter an instance's local descriptor [m].
        local_bin_m: distance bin width of the local descriptor [m].
        proposal_top_k: at most this many candidate instances are proposed per query instance.
        min_local_similarity: proposals need a local cosine similarity of at least this.
        proposal_max_extent_m: instances whose largest horizontal extent exceeds this (long walls, sidewalks,
            terrain patches whose centroid moves with the viewpoint) propose no correspondences.
    """

    pair_bin_m: float = 4.0
    pair_max_distance_m: float = 60.0
    count_weight: float = 0.5
    local_radius_m: float = 30.0
    local_bin_m: float = 3.0
    proposal_top_k: int = 3
    min_local_similarity: float = 0.5
    proposal_max_extent_m: float = 20.0

    @property
    def n_pair_bins(self) -> int:
        return max(2, int(np.ceil(self.pair_max_distance_m / self.pair_bin_m)))

    @property
    def n_local_bins(self) -> int:
        return max(2, int(np.ceil(self.local_radius_m / self.local_bin_m)))

    @staticmethod
    def from_config(cfg: object) -> "DescriptorParams":
        """Build from a ``LoopDescriptorConfig`` (any object with the same attribute names)."""
        return DescriptorParams(**{k: getattr(cfg, k) for k in DescriptorParams.__dataclass_fields__})


@dataclass(frozen=True)
class GraphDescriptor:
    """Descriptors of one scan's instances. M instances, C classes.

    Attributes:
        global_vec: (D,) float32 unit-norm global descriptor (all zeros for a scan without instances).
        local: (M, C * B_local) float32 unit-norm local descriptor per instance (zero rows for isolated ones).
        can_propose: (M,) bool, instances allowed to propose correspondences (compact ones with neighbours).
        n_classes: C.
    """

    global_vec: F32
    local: F32
    can_propose: NDArray[np.bool_]
    n_classes: int

    @property
    def nbytes(self) -> int:
        return int(self.global_vec.nbytes + self.local.nbytes + self.can_propose.nbytes)


def global_dimension(n_classes: int, params: DescriptorParams) -> int:
    """Length D of the global descriptor for ``n_classes`` classes."""
    return n_classes + n_classes * (n_classes + 1) // 2 * params.n_pair_bins


def _soft_bins(d: NDArray[np.float64], bin_m: float, n_bins: int) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Linear soft binning with bin centres at (k + 0.5) * bin_m: lower bin index (E,) and upper weight (E,)."""
    u = np.clip(d / bin_m - 0.5, 0.0, n_bins - 1.0)
    k0 = np.minimum(np.floor(u).astype(np.int64), n_bins - 2)
    return k0, u - k0


def _unit(v: NDArray[np.float64], axis: int = -1) -> NDArray[np.float64]:
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return np.divide(v, n, out=np.zeros_like(v), where=n > 0)


def compute_descriptor(instances: Instances, params: DescriptorParams | None = None) -> GraphDescriptor:
    """Global and per-instance descriptors of a scan's instances (see the module docstring).

    Args:
        instances: M instances, centroids [m] in the scan's LiDAR frame (any frame works: only distances
            between centroids are used).
        params: descriptor parameters (defaults when None).

    Returns:
        :class:`GraphDescriptor`; an empty scan gives a zero global vector (similarity 0 to everything).
    """
    p = params or DescriptorParams()
    C = len(instances.class_names)
    M = len(instances)
    B = p.n_pair_bins
    BL = p.n_local_bins
    cls = np.asarray(instances.class_ids, dtype=np.int64)
    xyz = np.asarray(instances.centroids_m, dtype=np.float64).reshape(-1, 3)

    counts = np.bincount(cls, minlength=C).astype(np.float64)[:C]
    pair_hist = np.zeros(C * (C + 1) // 2 * B)
    local = np.zeros((M, C * BL))
    if M >= 2:
        diff = xyz[:, None, :] - xyz[None, :, :]
        dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))  # (M, M)
        # global: unordered pairs i < j, class pair (a <= b) in upper-triangle order
        iu, ju = np.triu_indices(M, k=1)
        d = dist[iu, ju]
        keep = d <= p.pair_max_distance_m
        a = np.minimum(cls[iu], cls[ju])[keep]
        b = np.maximum(cls[iu], cls[ju])[keep]
        pair = a * C - a * (a - 1) // 2 + (b - a)
        k0, w1 = _soft_bins(d[keep], p.pair_bin_m, B)
        base = pair * B + k0
        n_pair = pair_hist.size
        pair_hist = np.bincount(base, weights=1.0 - w1, minlength=n_pair) + np.bincount(
            base + 1, weights=w1, minlength=n_pair
        )
        # local: ordered pairs i != j within the radius, indexed by (i, class_j, bin)
        ii, jj = np.nonzero((dist <= p.local_radius_m) & ~np.eye(M, dtype=bool))
        k0l, w1l = _soft_bins(dist[ii, jj], p.local_bin_m, BL)
        flat = ii * (C * BL) + cls[jj] * BL + k0l
        size = M * C * BL
        local = (
            np.bincount(flat, weights=1.0 - w1l, minlength=size) + np.bincount(flat + 1, weights=w1l, minlength=size)
        ).reshape(M, C * BL)

    count_block = _unit(np.sqrt(counts)) * p.count_weight
    pair_block = _unit(np.sqrt(pair_hist))
    g = _unit(np.concatenate([count_block, pair_block]))
    local_u = _unit(np.sqrt(local), axis=1)
    extent_xy = np.max(np.asarray(instances.extents_m, dtype=np.float64).reshape(-1, 3)[:, :2], axis=1) if M else np.zeros(0)
    can = (extent_xy <= p.proposal_max_extent_m) & (np.linalg.norm(local_u, axis=1) > 0)
    return GraphDescriptor(
        global_vec=g.astype(np.float32),
        local=local_u.astype(np.float32),
        can_propose=can,
        n_classes=C,
    )


def similarity(a: GraphDescriptor, b: GraphDescriptor) -> float:
    """Global similarity of two scans in [0, 1] (cosine of the non-negative global vectors)."""
    return float(np.dot(a.global_vec, b.global_vec))


def similarity_matrix(query: F32, database: F32) -> F32:
    """Similarities (Q, N) of Q query global vectors (Q, D) against N database vectors (N, D): one matmul."""
    return np.asarray(query, dtype=np.float32) @ np.asarray(database, dtype=np.float32).T


def local_match_score(
    query: Instances,
    query_desc: GraphDescriptor,
    candidate: Instances,
    candidate_desc: GraphDescriptor,
    params: DescriptorParams | None = None,
) -> float:
    """Place similarity from the per-instance descriptors, in [0, 1] (for re-ranking retrieved candidates).

    Sum of the local cosine similarities of mutual-best same-class instance pairs (similarity at least
    ``min_local_similarity``), divided by ``sqrt(M * N)`` over the proposing instances of both scans. Far more
    selective than the global vector (it needs the same neighbourhoods, not the same distance statistics),
    and still rotation invariant. Cost: one (M, N) product of the local descriptors.
    """
    p = params or DescriptorParams()
    qi = np.flatnonzero(query_desc.can_propose)
    ci = np.flatnonzero(candidate_desc.can_propose)
    if qi.size == 0 or ci.size == 0:
        return 0.0
    S = query_desc.local[qi].astype(np.float64) @ candidate_desc.local[ci].astype(np.float64).T
    S = np.where(query.class_ids[qi][:, None] == candidate.class_ids[ci][None, :], S, 0.0)
    best_c = S.argmax(axis=1)
    best_q = S.argmax(axis=0)
    s_best = S[np.arange(qi.size), best_c]
    mutual = (best_q[best_c] == np.arange(qi.size)) & (s_best >= p.min_local_similarity)
    return float(s_best[mutual].sum() / np.sqrt(qi.size * ci.size))


def propose_correspondences(
    query: Instances,
    query_desc: GraphDescriptor,
    candidate: Instances,
    candidate_desc: GraphDescriptor,
    params: DescriptorParams | None = None,
) -> Matches:
    """Putative instance correspondences query (X) -> candidate (Y) from the local descriptors.

    Each proposing query instance gets up to ``proposal_top_k`` same-class candidate instances, by local cosine
    similarity of at least ``min_local_similarity``. The result is many-to-many (meant for RANSAC), scored by
    the similarity; ``unmatched_x`` / ``unmatched_y`` list the instances that appear in no pair.

    Returns:
        :class:`Matches` with ``pairs[:, 0]`` indexing ``query`` and ``pairs[:, 1]`` indexing ``candidate``.
    """
    p = params or DescriptorParams()
    M, N = len(query), len(candidate)
    empty = Matches(
        pairs=np.zeros((0, 2), dtype=np.int64),
        scores=np.zeros(0),
        unmatched_x=np.arange(M, dtype=np.int64),
        unmatched_y=np.arange(N, dtype=np.int64),
    )
    if M == 0 or N == 0:
        return empty
    if query.class_names != candidate.class_names:
        raise ValueError("query and candidate instances use different class lists")
    S = query_desc.local.astype(np.float64) @ candidate_desc.local.astype(np.float64).T  # (M, N)
    ok = (query.class_ids[:, None] == candidate.class_ids[None, :]) & query_desc.can_propose[:, None]
    ok &= candidate_desc.can_propose[None, :]
    S = np.where(ok, S, -1.0)
    k = min(p.proposal_top_k, N)
    top = np.argsort(-S, axis=1, kind="stable")[:, :k]  # (M, k)
    rows = np.repeat(np.arange(M), k)
    cols = top.reshape(-1)
    s = S[rows, cols]
    keep = s >= p.min_local_similarity
    pairs = np.stack([rows[keep], cols[keep]], axis=1).astype(np.int64)
    scores = s[keep].astype(np.float64)
    return Matches(
        pairs=pairs,
        scores=scores,
        unmatched_x=np.setdiff1d(np.arange(M), pairs[:, 0]).astype(np.int64),
        unmatched_y=np.setdiff1d(np.arange(N), pairs[:, 1]).astype(np.int64),
    )
