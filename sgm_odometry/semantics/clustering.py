"""Fast per-class Euclidean clustering (single linkage at the class's tolerance), two approximations.

``radius`` (default): points are binned in cells of edge ``tolerance/2`` of their class; one member point per
cell represents it; representatives of the same class closer than ``tolerance`` are linked (a KD-tree radius
graph on about 5k representatives instead of 85k points) and the connected components are the clusters. On the
real SemanticKITTI frames it reproduces exact Euclidean clustering closely: no exact cluster is merged with
another, and 99-100 % of points lie in the cluster that holds most of their exact cluster (measured in the
issue-4 report).

``voxel``: cells of edge ``tolerance``; occupied cells of the same class that touch (26-neighbourhood) are
joined. An exact cluster is never split (two points within ``tol`` are in the same or adjacent cells), but
points up to ``2*sqrt(3)*tol`` apart can be joined, so nearby objects (parked cars 0.5-1 m apart) merge. It is
about 2x cheaper than ``radius`` and kept for speed comparisons.

Both sort only the run heads of the cell keys (LiDAR points come in firing order), never all the points; the
per-point passes (cell keys, run heads, label expansion) and the union-find run as compiled kernels
(``_kernels``), the radius pairs come from scipy's KD-tree. About 3 ms per 120k-point scan, 2 of them the
KD-tree (open3d DBSCAN: ~1 s).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

# Key layout (int64, non-negative): class (5 bits) | ix (19 bits) | iy (19 bits) | iz (19 bits).
_AXIS_BITS = 19
_AXIS_OFFSET = 1 << (_AXIS_BITS - 1)
#: Largest |voxel index| per axis that the key can hold (points beyond it are left unclustered).
MAX_VOXEL_INDEX = _AXIS_OFFSET - 2
MAX_CLASSES = 1 << (63 - 3 * _AXIS_BITS)

# The 13 "forward" offsets of the 26-neighbourhood (the other 13 are their negatives).
_OFFSETS = np.array(
    [(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1) if (dx, dy, dz) > (0, 0, 0)],
    dtype=np.int64,
)
_OFFSET_KEYS = (_OFFSETS[:, 0] << (2 * _AXIS_BITS)) + (_OFFSETS[:, 1] << _AXIS_BITS) + _OFFSETS[:, 2]


def voxel_keys(
    xyz: NDArray[np.floating], class_idx: NDArray[np.integer], voxel_m: NDArray[np.floating]
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """Voxel keys of points: (N,) int64 keys and (N,) bool ``valid`` (False where the index would overflow).

    Args:
        xyz: (N, 3) point coordinates [m].
        class_idx: (N,) class index per point, 0 <= c < MAX_CLASSES.
        voxel_m: (C,) voxel edge [m] per class.
    """
    keys, valid, _ = _voxel_keys(xyz, class_idx, voxel_m)
    return keys, valid


def _voxel_keys(
    xyz: NDArray[np.floating], class_idx: NDArray[np.integer], voxel_m: NDArray[np.floating]
) -> tuple[NDArray[np.int64], NDArray[np.bool_], bool]:
    """:func:`voxel_keys` plus whether every point is valid (one compiled pass over the points)."""
    from sgm_odometry.semantics import _kernels

    xyz = np.asarray(xyz)
    if xyz.dtype not in (np.float32, np.float64):
        xyz = xyz.astype(np.float32)
    cls = np.asarray(class_idx)
    if cls.dtype != np.int64:
        cls = cls.astype(np.int64)
    size = np.asarray(voxel_m, dtype=np.float32)
    return _kernels.cell_keys(xyz, cls, size, _AXIS_BITS, _AXIS_OFFSET, MAX_VOXEL_INDEX)


def unique_inverse_runs(
    keys: NDArray[np.int64],
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """``np.unique(keys, return_index=True, return_inverse=True)`` computed on runs of equal consecutive keys.

    LiDAR scans are stored in firing order, so consecutive points mostly share a cell: sorting the run heads
    only (about 8x fewer than the points on KITTI scans) gives the same result much faster. Correct for any order.

    Returns:
        (V,) sorted unique keys, (V,) int64 index of the first point with each key, and (N,) int64 index of
        each point's key in the unique keys.
    """
    from sgm_odometry.semantics import _kernels

    keys = np.asarray(keys, dtype=np.int64)
    n = int(keys.shape[0])
    if n == 0:
        return keys[:0].copy(), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    starts = _kernels.run_starts(keys)
    uniq, first_run, inv_runs = np.unique(keys[starts], return_index=True, return_inverse=True)
    inv = _kernels.expand_runs(inv_runs.reshape(-1).astype(np.int64, copy=False), starts, n)
    return uniq, starts[first_run], inv


def voxel_components(sorted_unique_keys: NDArray[np.int64]) -> NDArray[np.int64]:
    """Connected components of occupied voxels under the 26-neighbourhood (same class only).

    Args:
        sorted_unique_keys: (V,) int64 sorted unique voxel keys from :func:`voxel_keys`.

    Returns:
        (V,) int64 component label per voxel, 0..n_components-1.
    """
    keys = sorted_unique_keys
    n = int(keys.shape[0])
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    # All 13 forward neighbour keys at once; class bits are untouched because axis fields never over/underflow.
    query = (keys[None, :] + _OFFSET_KEYS[:, None]).ravel()
    pos = np.searchsorted(keys, query)
    np.minimum(pos, n - 1, out=pos)
    hit = keys[pos] == query
    from sgm_odometry.semantics import _kernels

    rows = np.tile(np.arange(n, dtype=np.int64), _OFFSET_KEYS.shape[0])[hit]
    cols = pos[hit]
    return _kernels.components(n, np.stack([rows, cols], axis=1))


def _unique_index_inverse(keys: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """``np.unique(keys, return_index=True, return_inverse=True)``, by one radix sort of compacted keys."""
    from sgm_odometry.semantics import _kernels

    comp, ok = _kernels.compact_keys(keys, _AXIS_BITS)
    if not ok:
        uniq, first, inv = np.unique(keys, return_index=True, return_inverse=True)
        return uniq, first, inv.reshape(-1)
    comp = _kernels.radix_sort(comp)  # distinct non-negative composites: any sort gives the same order
    index_mask = (1 << max(1, (int(keys.shape[0]) - 1).bit_length())) - 1
    return _kernels.decode_sorted(comp, keys, np.int64(index_mask))


def components_from_keys(
    keys: NDArray[np.int64],
    valid: NDArray[np.bool_],
    all_valid: bool,
    xyz: NDArray[np.floating],
    rows: NDArray[np.int64] | None,
    class_idx: NDArray[np.int64],
    tolerance_m: NDArray[np.floating],
    method: str,
) -> tuple[NDArray[np.int64], NDArray[np.int64], int]:
    """Clusters of points from their cell keys (cells of tol/2 for ``radius``, tol for ``voxel``).

    Args:
        keys, valid, all_valid: (N,) cell keys and validity of the points (:func:`voxel_keys`).
        xyz: coordinates; point i is ``xyz[rows[i], :3]`` (``xyz[i, :3]`` when ``rows`` is None).
        class_idx: (N,) int64 class index per point.
        tolerance_m: (C,) tolerance [m] per class.
        method: ``radius`` or ``voxel``.

    Returns:
        (N,) int64 labels (-1 for invalid points), (V,) int64 first point of each occupied cell (cell
        representatives, in sorted-key order) and the number of clusters.
    """
    from sgm_odometry.semantics import _kernels

    n = int(keys.shape[0])
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), 0
    # unique_inverse_runs, with the per-point expansion done once on the component labels
    starts = _kernels.run_starts(keys)
    uniq, first_run, inv_runs = _unique_index_inverse(keys[starts])
    first = starts[first_run]
    if method == "voxel":
        comp = voxel_components(uniq)
    else:
        from scipy.spatial import cKDTree

        tol = np.asarray(tolerance_m, dtype=np.float32)
        inv_tol = 1.0 / tol.astype(np.float64)
        src_rows = first if rows is None else rows[first]
        rep_cls = uniq >> (3 * _AXIS_BITS)
        # float64(x) / tol per axis (tolerance = 1 in these units); classes separated along x so that one
        # tree serves all (scaled coordinates are bounded by the key range)
        reps = _kernels.scaled_reps(
            np.asarray(xyz), src_rows, class_idx[first], inv_tol, rep_cls, 4.0 * (MAX_VOXEL_INDEX + 2) * 0.5
        )
        if not all_valid:  # the overflow cell: far from everything (its points get -1)
            bad = ~valid[first]
            reps[bad] = -1e15
            reps[bad, 0] += rep_cls[bad].astype(np.float64) * (4.0 * (MAX_VOXEL_INDEX + 2) * 0.5)
        pairs = cKDTree(reps, balanced_tree=False).query_pairs(1.0, output_type="ndarray")  # unbalanced: 2x faster build
        comp = _kernels.components(int(uniq.shape[0]), pairs.astype(np.int64, copy=False))
    n_clusters = int(comp.max()) + 1 if comp.size else 0
    labels = _kernels.expand_runs(comp[inv_runs.reshape(-1)], starts, n)
    if not all_valid:
        labels[~valid] = -1
    return labels, first, n_clusters


def cluster_points(
    xyz: NDArray[np.floating],
    class_idx: NDArray[np.integer],
    tolerance_m: NDArray[np.floating],
    method: str = "radius",
    return_representatives: bool = False,
) -> Any:
    """Per-class Euclidean clustering of points (see the module docstring for the exact semantics).

    Args:
        xyz: (N, 3) point coordinates [m] (one frame).
        class_idx: (N,) int class index per point, all >= 0 (filter unkept points before).
        tolerance_m: (C,) clustering tolerance [m] per class.
        method: ``radius`` (close to exact single linkage) or ``voxel`` (faster, merges nearby objects).
        return_representatives: also return the (N,) bool mask of one point per occupied cell (cells of
            ``tolerance/2`` for ``radius``, ``tolerance`` for ``voxel``): a density-independent subset.

    Returns:
        (N,) int64 cluster label per point, 0..n_clusters-1; -1 for points whose cell index would overflow
        (coordinates beyond ``MAX_VOXEL_INDEX`` cells) or are not finite. Clusters never mix classes.
        With ``return_representatives``: (labels, mask).
    """
    n = int(np.asarray(xyz).shape[0])
    if method not in ("radius", "voxel"):
        raise ValueError(f"unknown clustering method {method!r}; use 'radius' or 'voxel'")
    if n == 0:
        labels = np.zeros(0, dtype=np.int64)
        return (labels, np.zeros(0, dtype=bool)) if return_representatives else labels
    xyz = np.asarray(xyz)
    cls = np.asarray(class_idx, dtype=np.int64)
    tol = np.asarray(tolerance_m, dtype=np.float32)
    keys, valid, all_valid = _voxel_keys(xyz, cls, tol * np.float32(0.5) if method == "radius" else tol)
    labels, first, _ = components_from_keys(keys, valid, all_valid, xyz, None, cls, tol, method)
    if not return_representatives:
        return labels
    rep = np.zeros(n, dtype=bool)
    rep[first] = True
    return labels, rep & valid
