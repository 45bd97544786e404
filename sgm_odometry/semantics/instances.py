"""Semantic instance extraction (paper §III-A): labelled scan -> per-class clusters -> :class:`Instances`."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.config import SemanticsConfig
from sgm_odometry.errors import ConfigError, DataError
from sgm_odometry.semantics.clustering import MAX_CLASSES, MAX_VOXEL_INDEX, cluster_points
from sgm_odometry.semantics.fps import segment_fps
from sgm_odometry.semantics.labels import raw_to_class_lut
from sgm_odometry.types import Instances, Scan

log = logging.getLogger(__name__)

NO_LABELS_HINT = (
    "supply SemanticKITTI labels (sequences/XX/labels/NNNNNN.label), predictions from a segmenter in the same "
    "format (config data.labels: files + data.labels_dir), or the built-in segmenter (data.labels: predicted)"
)


@dataclass(frozen=True)
class Extraction:
    """Instances of a scan plus the per-point assignment (for purity checks and drawing).

    Attributes:
        instances: the instances (M of them).
        point_instance: (N,) int64 instance index per scan point, -1 for points in no instance (other
            classes, beyond range, in clusters below the minimum size).
    """

    instances: Instances
    point_instance: NDArray[np.int64]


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


def extract_instances_with_assignment(scan: Scan, config: SemanticsConfig) -> Extraction:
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
    empty = Extraction(Instances.empty(names, k, scan.frame_index), assignment)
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

    lab, is_rep = cluster_points(pts, cls, tol, method=config.cluster_method, return_representatives=True)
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
    extents = np.maximum.reduceat(pts_sorted, starts, axis=0).astype(np.float64)
    extents -= np.minimum.reduceat(pts_sorted, starts, axis=0)
    fps = segment_fps(pts_sorted, starts, point_counts, k, max_candidates=config.fps_candidates, n_preferred=n_reps)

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
    return Extraction(instances, assignment)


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


def extract_instances(scan: Scan, config: SemanticsConfig) -> Instances:
    """Semantic instances of a labelled scan (M >= 0; an empty set is a valid result).

    Args:
        scan: the scan, with ``semantic_raw`` labels (ground truth or predictions), LiDAR frame.
        config: clustering classes, tolerances and minimum sizes, range, FPS size.

    Returns:
        :class:`Instances` in the scan's LiDAR frame.

    Raises:
        DataError: the scan has no labels (the message says how to supply them).
    """
    return extract_instances_with_assignment(scan, config).instances
