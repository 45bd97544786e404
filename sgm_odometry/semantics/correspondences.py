"""Ground-truth instance correspondences between two scans (paper's IP/IR definition, beta = 1 m)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.types import Instances, Matches


def _transform(T_a_b: NDArray[np.floating], p_b: NDArray[np.floating]) -> NDArray[np.float64]:
    T = np.asarray(T_a_b, dtype=np.float64)
    return np.asarray(p_b, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def centroid_distances(inst_a: Instances, inst_b: Instances, T_a_b: NDArray[np.floating]) -> NDArray[np.float64]:
    """(M, N) distances [m] between A's centroids and B's centroids mapped into A (``T_a_b`` maps b -> a);
    +inf where the classes differ."""
    if inst_a.class_names != inst_b.class_names:
        raise ValueError("instance sets use different class lists; extract both with the same config")
    cb = _transform(T_a_b, inst_b.centroids_m)
    d = np.sqrt(np.sum((inst_a.centroids_m[:, None, :] - cb[None, :, :]) ** 2, axis=-1))
    d[inst_a.class_ids[:, None] != inst_b.class_ids[None, :]] = np.inf
    return d


def _repeated(class_ids: NDArray[np.int64], ids: NDArray[np.int64]) -> NDArray[np.bool_]:
    """(M,) True where the (class, instance id) of an instance occurs more than once in its set."""
    key = class_ids * 65536 + ids
    valid = ids >= 0
    u, c = np.unique(key[valid], return_counts=True)
    return valid & np.isin(key, u[c > 1])


def _mutual_nearest(d: NDArray[np.float64], radius_m: float) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    if d.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    j_of_i = d.argmin(1)
    i_of_j = d.argmin(0)
    i = np.arange(d.shape[0])
    ok = (i_of_j[j_of_i] == i) & (d[i, j_of_i] <= radius_m)
    return i[ok], j_of_i[ok]


def gt_correspondences(
    inst_a: Instances,
    inst_b: Instances,
    T_a_b: NDArray[np.floating],
    radius_m: float = 1.0,
    use_instance_ids: bool = True,
) -> Matches:
    """Ground-truth correspondences between the instances of scan A (X) and scan B (Y).

    A pair (i, j) is a correspondence when both are of the same class and their centroids lie within
    ``radius_m`` after mapping B into A with the GT relative pose ``T_a_b`` (b -> a). Two sources:

    1. SemanticKITTI instance ids (when ``use_instance_ids`` and both carry one, i.e. ``gt_instance_ids >= 0``):
       same class and same id, the id occurring once in each set, within ``radius_m``;
    2. geometry for the rest: mutual nearest centroids of the same class within ``radius_m``; a geometric pair
       whose members carry different valid ids is rejected (two different labelled objects).

    Returns:
        :class:`Matches` with pairs (L, 2) sorted by i, scores 1.0, and the unmatched indices of both sets.
    """
    m, n = len(inst_a), len(inst_b)
    d = centroid_distances(inst_a, inst_b, T_a_b) if m and n else np.zeros((m, n))
    pi: list[NDArray[np.int64]] = []
    pj: list[NDArray[np.int64]] = []
    taken_a = np.zeros(m, dtype=bool)
    taken_b = np.zeros(n, dtype=bool)
    ga, gb = inst_a.gt_instance_ids, inst_b.gt_instance_ids
    if use_instance_ids and m and n:
        same_id = (ga[:, None] == gb[None, :]) & (ga[:, None] >= 0) & np.isfinite(d) & (d <= radius_m)
        # ids occurring more than once in a set (one object split into clusters) are ambiguous: skip them
        dup_a = _repeated(inst_a.class_ids, ga)
        dup_b = _repeated(inst_b.class_ids, gb)
        same_id &= ~dup_a[:, None] & ~dup_b[None, :]
        ii, jj = np.nonzero(same_id)
        pi.append(ii.astype(np.int64))
        pj.append(jj.astype(np.int64))
        taken_a[ii] = True
        taken_b[jj] = True
    rest_a, rest_b = np.flatnonzero(~taken_a), np.flatnonzero(~taken_b)
    sub = d[np.ix_(rest_a, rest_b)]
    gi, gj = _mutual_nearest(sub, radius_m)
    gi, gj = rest_a[gi], rest_b[gj]
    if use_instance_ids:
        conflict = (ga[gi] >= 0) & (gb[gj] >= 0) & (ga[gi] != gb[gj])
        gi, gj = gi[~conflict], gj[~conflict]
    pi.append(gi)
    pj.append(gj)
    i_all = np.concatenate(pi) if pi else np.zeros(0, dtype=np.int64)
    j_all = np.concatenate(pj) if pj else np.zeros(0, dtype=np.int64)
    order = np.argsort(i_all, kind="stable")
    pairs = np.stack([i_all[order], j_all[order]], axis=1).astype(np.int64).reshape(-1, 2)
    un_a = np.setdiff1d(np.arange(m, dtype=np.int64), pairs[:, 0])
    un_b = np.setdiff1d(np.arange(n, dtype=np.int64), pairs[:, 1])
    return Matches(pairs=pairs, scores=np.ones(pairs.shape[0]), unmatched_x=un_a, unmatched_y=un_b)
