"""kNN semantic adjacency graph over instance centroids (paper §III-B)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.types import InstanceGraph, Instances

_BRUTE_FORCE_MAX = 1024


def knn_indices(points: NDArray[np.floating], k: int) -> NDArray[np.int64]:
    """(M, k') indices of each point's k' = min(k, M-1) nearest other points, nearest first.

    Ties (duplicate points) are broken by index; a point is never its own neighbour.
    """
    pts = np.asarray(points, dtype=np.float64)
    m = int(pts.shape[0])
    kk = max(0, min(int(k), m - 1))
    if kk == 0:
        return np.zeros((m, 0), dtype=np.int64)
    if m <= _BRUTE_FORCE_MAX:
        d2 = np.sum((pts[:, None, :] - pts[None, :, :]) ** 2, axis=-1)
        np.fill_diagonal(d2, np.inf)
        if kk < m - 1:
            part = np.argpartition(d2, kk - 1, axis=1)[:, :kk]
        else:
            part = np.argsort(d2, axis=1, kind="stable")[:, :kk]
        rows = np.arange(m)[:, None]
        # sort the kept k by (distance, index) for a deterministic nearest-first order
        order = np.lexsort((part, d2[rows, part]), axis=1)
        return part[rows, order].astype(np.int64)
    from scipy.spatial import cKDTree

    _, idx = cKDTree(pts).query(pts, k=kk + 1)
    idx = np.asarray(idx, dtype=np.int64).reshape(m, kk + 1)
    is_self = idx == np.arange(m)[:, None]
    # drop self (or, with > k duplicates, the last entry) keeping order
    drop = np.where(is_self.any(1), is_self.argmax(1), kk)
    keep = np.ones_like(is_self)
    keep[np.arange(m), drop] = False
    return idx[keep].reshape(m, kk)


def build_graph(instances: Instances, k: int) -> InstanceGraph:
    """Semantic adjacency graph: each instance linked to its k nearest centroids (fewer when M <= k).

    Args:
        instances: M instances (centroids in their scan's LiDAR frame).
        k: neighbours per node (config ``semantics.graph_knn``).

    Returns:
        :class:`InstanceGraph` with ``neighbors`` (M, min(k, M-1)) and the undirected edge list (E, 2), i < j.
    """
    nbr = knn_indices(instances.centroids_m, k)
    m = nbr.shape[0]
    if nbr.size == 0:
        return InstanceGraph(neighbors=nbr, edges=np.zeros((0, 2), dtype=np.int64))
    i = np.repeat(np.arange(m, dtype=np.int64), nbr.shape[1])
    j = nbr.ravel()
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    key = np.unique(lo * m + hi)
    edges = np.stack([key // m, key % m], axis=1)
    return InstanceGraph(neighbors=nbr, edges=edges)
