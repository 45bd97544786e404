"""Frozen copy of the numpy-only instance extraction before the compiled kernels (commit 5a04f8b).

The reference the fast path must reproduce exactly (tests/semantics/test_fast_equivalence.py): per-class
clustering by scipy KD-tree radius pairs + csgraph connected components, vectorised numpy FPS steps,
numpy segment reductions. Slow (~18 ms per 120k-point scan); test use only.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from sgm_odometry.config import SemanticsConfig
from sgm_odometry.errors import ConfigError, DataError
from sgm_odometry.semantics.instances import NO_LABELS_HINT
from sgm_odometry.semantics.labels import raw_to_class_lut
from sgm_odometry.types import Instances, Scan

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RefExtraction:
    instances: Instances
    point_instance: NDArray[np.int64]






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
    size = np.asarray(voxel_m, dtype=np.float32)[class_idx]
    v = np.floor(np.asarray(xyz, dtype=np.float32) / size[:, None])
    if v.size and float(np.abs(v).max()) <= MAX_VOXEL_INDEX:  # fast path: nothing overflows
        valid = np.ones(v.shape[0], dtype=bool)
    else:
        valid = np.all(np.abs(v) <= MAX_VOXEL_INDEX, axis=1)  # NaN rows are invalid too
        v[~valid] = -_AXIS_OFFSET
    vi = v.astype(np.int64)
    vi += _AXIS_OFFSET
    keys = np.asarray(class_idx, dtype=np.int64) << (3 * _AXIS_BITS)
    keys |= vi[:, 0] << (2 * _AXIS_BITS)
    keys |= vi[:, 1] << _AXIS_BITS
    keys |= vi[:, 2]
    return keys, valid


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
    n = int(keys.shape[0])
    if n == 0:
        return keys[:0].copy(), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    head = np.empty(n, dtype=bool)
    head[0] = True
    np.not_equal(keys[1:], keys[:-1], out=head[1:])
    starts = np.flatnonzero(head)
    uniq, first_run, inv_runs = np.unique(keys[starts], return_index=True, return_inverse=True)
    lengths = np.diff(np.append(starts, n))
    return uniq, starts[first_run], np.repeat(inv_runs.reshape(-1).astype(np.int64, copy=False), lengths)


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
    rows = np.tile(np.arange(n, dtype=np.int64), _OFFSET_KEYS.shape[0])[hit]
    cols = pos[hit]
    graph = coo_matrix((np.ones(rows.shape[0], dtype=np.int8), (rows, cols)), shape=(n, n)).tocsr()
    _, labels = connected_components(graph, directed=False)
    return labels.astype(np.int64, copy=False)


def radius_components(
    xyz: NDArray[np.floating], class_idx: NDArray[np.integer], tolerance_m: NDArray[np.floating]
) -> tuple[NDArray[np.int64], NDArray[np.bool_], NDArray[np.int64]]:
    """Cluster labels (N,), validity (N,) and cell representatives (V,) by the ``radius`` method."""
    from scipy.spatial import cKDTree

    cls = np.asarray(class_idx, dtype=np.int64)
    tol = np.asarray(tolerance_m, dtype=np.float32)
    # cells of tol/2: voxel_keys divides by the voxel size, so pass tol/2 and scale only the V representatives
    keys, valid = voxel_keys(xyz, cls, tol * np.float32(0.5))
    uniq, first, inv = unique_inverse_runs(keys)
    inv_tol = 1.0 / tol.astype(np.float64)
    reps = np.take(xyz, first, axis=0).astype(np.float64) * inv_tol[cls[first]][:, None]  # tolerance = 1 in these units
    rep_cls = uniq >> (3 * _AXIS_BITS)
    if not valid.all():
        reps[~valid[first]] = -1e15  # the overflow cell: far from everything (its points get -1)
    # Separate the classes in space so that one tree serves all (scaled coordinates are bounded by the key range).
    reps[:, 0] += rep_cls.astype(np.float64) * (4.0 * (MAX_VOXEL_INDEX + 2) * 0.5)
    pairs = cKDTree(reps, balanced_tree=False).query_pairs(1.0, output_type="ndarray")  # unbalanced: 2x faster build
    v = int(uniq.shape[0])
    graph = coo_matrix((np.ones(pairs.shape[0], dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(v, v)).tocsr()
    _, labels = connected_components(graph, directed=False)
    return labels.astype(np.int64, copy=False)[inv], valid, first


def ref_cluster_points(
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
    with np.errstate(over="ignore", invalid="ignore"):  # huge/NaN coordinates are flagged invalid
        if method == "radius":
            labels, valid, first = radius_components(xyz, class_idx, tolerance_m)
        else:
            keys, valid = voxel_keys(xyz, class_idx, tolerance_m)
            uniq, first, inv = unique_inverse_runs(keys)
            labels = voxel_components(uniq)[inv]
    if not valid.all():
        labels[~valid] = -1
    if not return_representatives:
        return labels
    rep = np.zeros(n, dtype=bool)
    rep[first] = True
    return labels, rep & valid







def ref_segment_fps(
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


def _class_params(config: SemanticsConfig) -> tuple[tuple[str, ...], NDArray[np.float32], NDArray[np.int64]]:
    names = tuple(config.classes)
    tol = np.array([config.classes[n].tolerance_m for n in names], dtype=np.float32)
    min_pts = np.array([config.classes[n].min_points for n in names], dtype=np.int64)
    if len(names) > MAX_CLASSES:
        raise ConfigError(f"semantics.classes: at most {MAX_CLASSES} classes are supported, got {len(names)}")
    if 2.0 * config.max_range_m / float(tol.min()) >= MAX_VOXEL_INDEX:
        raise ConfigError(
            f"semantics.max_range_m: {config.max_range_m} m / smallest tolerance {float(tol.min())} m exceeds "
            f"{MAX_VOXEL_INDEX} voxels; lower max_range_m or raise the tolerance"
        )
    return names, tol, min_pts


def ref_extract_instances_with_assignment(scan: Scan, config: SemanticsConfig) -> RefExtraction:
    """Cluster a labelled scan into semantic instances and keep the point -> instance assignment.

    Points of the configured classes within ``config.max_range_m`` (3-D distance from the sensor) are
    clustered per class with the class's ``tolerance_m``; clusters with fewer than ``min_points`` points are
    dropped. Instances are ordered by class index, then by cluster order (deterministic).

    Raises:
        DataError: the scan has no semantic labels, or labels and points differ in length.
    """
    names, tol, min_pts = _class_params(config)
    k = int(config.fps_points)
    n_all = len(scan)
    if scan.semantic_raw is None:
        raise DataError(f"frame {scan.frame_index:06d}: scan has no semantic labels; {NO_LABELS_HINT}")
    if scan.semantic_raw.shape[0] != n_all:
        raise DataError(
            f"frame {scan.frame_index:06d}: {scan.semantic_raw.shape[0]} labels for {n_all} points; "
            "labels must come from the same scan"
        )
    assignment = np.full(n_all, -1, dtype=np.int64)
    empty = RefExtraction(Instances.empty(names, k, scan.frame_index), assignment)
    if n_all == 0:
        return empty

    pts4 = scan.points
    sem = scan.semantic_raw if scan.semantic_raw.dtype == np.uint16 else np.asarray(scan.semantic_raw, np.int64) & 0xFFFF
    cls_all = raw_to_class_lut(names)[sem]
    x, y, z = pts4[:, 0], pts4[:, 1], pts4[:, 2]
    with np.errstate(over="ignore", invalid="ignore"):  # huge/NaN/inf rows compare False below: left out
        r2 = x * x + y * y + z * z
        keep = (cls_all >= 0) & (r2 <= np.float32(config.max_range_m) ** 2)
    kept_idx = np.flatnonzero(keep)
    if kept_idx.size == 0:
        return empty
    pts = np.take(pts4, kept_idx, axis=0)[:, :3]  # np.take on rows is ~15x faster than fancy indexing here
    cls = cls_all[kept_idx].astype(np.int64)

    lab, is_rep = ref_cluster_points(pts, cls, tol, method=config.cluster_method, return_representatives=True)
    n_clusters = int(lab.max()) + 1
    if n_clusters <= 0:
        return empty
    valid = lab >= 0
    lab_v = lab if valid.all() else lab[valid]
    counts = np.bincount(lab_v, minlength=n_clusters)
    cluster_cls = np.zeros(n_clusters, dtype=np.int64)
    cluster_cls[lab_v] = cls if lab_v is lab else cls[valid]
    big = counts >= min_pts[cluster_cls]
    if not big.any():
        return empty

    # Order instances by (class, cluster label) and relabel 0..M-1; non-members get M (sorted last).
    big_ids = np.flatnonzero(big)
    big_ids = big_ids[np.argsort(cluster_cls[big_ids], kind="stable")]
    m = int(big_ids.size)
    # sort key 2 * instance + (not a cell representative): instances contiguous, representatives first
    small_dtype = np.int16 if 2 * m + 2 < np.iinfo(np.int16).max else np.int64  # int16: numpy's radix sort
    remap = np.full(n_clusters + 1, m, dtype=small_dtype)  # index -1 (overflow points) maps to m too
    remap[big_ids] = np.arange(m)
    inst = remap[lab]
    point_counts = counts[big_ids].astype(np.int64)
    n_members = int(point_counts.sum())
    sort_key = inst * small_dtype(2)
    sort_key += ~is_rep
    order = np.argsort(sort_key, kind="stable")[:n_members]
    inst_sorted = inst[order].astype(np.int64)
    n_reps = np.bincount(inst_sorted[is_rep[order]], minlength=m)
    pts_sorted = np.take(pts, order, axis=0)
    starts = np.zeros(m, dtype=np.int64)
    np.cumsum(point_counts[:-1], out=starts[1:])

    centroids = np.add.reduceat(pts_sorted, starts, axis=0, dtype=np.float64) / point_counts[:, None]
    if config.centroid_voxel_m is not None:  # mean over occupied voxels of each voxel's mean point
        for seg, (s0, c0) in enumerate(zip(starts, point_counts)):
            q = pts_sorted[s0 : s0 + c0].astype(np.float64)
            _, inv = np.unique(np.floor(q / config.centroid_voxel_m).astype(np.int64), axis=0, return_inverse=True)
            inv = inv.ravel()
            vox = np.zeros((inv.max() + 1, 3))
            np.add.at(vox, inv, q)
            centroids[seg] = (vox / np.bincount(inv)[:, None]).mean(0)
    extents = np.maximum.reduceat(pts_sorted, starts, axis=0).astype(np.float64)
    extents -= np.minimum.reduceat(pts_sorted, starts, axis=0)
    fps = ref_segment_fps(pts_sorted, starts, point_counts, k, max_candidates=config.fps_candidates, n_preferred=n_reps)

    rows_sorted = kept_idx[order]
    gt_ids = _majority_instance_ids(scan, rows_sorted, inst_sorted, m)
    assignment[rows_sorted] = inst_sorted
    instances = Instances(
        centroids_m=centroids,
        class_ids=cluster_cls[big_ids],
        class_names=names,
        point_counts=point_counts,
        extents_m=extents,
        fps_points_m=fps,
        gt_instance_ids=gt_ids,
        frame_index=scan.frame_index,
    )
    log.debug("frame %d: %d instances from %d of %d points", scan.frame_index, m, n_members, n_all)
    return RefExtraction(instances, assignment)


def _majority_instance_ids(
    scan: Scan, point_rows: NDArray[np.int64], inst_sorted: NDArray[np.int64], m: int
) -> NDArray[np.int64]:
    """(M,) majority SemanticKITTI instance id of each instance's points; -1 where the mode is 0 (none)."""
    out = np.full(m, -1, dtype=np.int64)
    if scan.instance_id is None or m == 0:
        return out
    ids = scan.instance_id[point_rows].astype(np.int64)
    nz = ids != 0
    if not nz.any():
        return out
    zero_counts = np.bincount(inst_sorted[~nz], minlength=m)
    key = inst_sorted[nz] * 65536 + ids[nz]
    uk, uc = np.unique(key, return_counts=True)
    ui = uk // 65536
    # Per instance the id with the largest count (ties: the smaller id, since uk is sorted and we take the first).
    order = np.lexsort((-uc, ui))
    first = np.ones(order.size, dtype=bool)
    first[1:] = ui[order][1:] != ui[order][:-1]
    best = order[first]
    bi = ui[best]
    win = uc[best] > zero_counts[bi]
    out[bi[win]] = uk[best][win] % 65536
    return out


