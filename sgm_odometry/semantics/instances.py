"""Semantic instance extraction (paper §III-A): labelled scan -> per-class clusters -> :class:`Instances`."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.config import SemanticsConfig
from sgm_odometry.errors import ConfigError, DataError
from sgm_odometry.semantics.clustering import (
    _AXIS_BITS,
    _AXIS_OFFSET,
    MAX_CLASSES,
    MAX_VOXEL_INDEX,
    components_from_keys,
)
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

    See :func:`extract_instances` for the arguments and errors.
    """
    return _extract(scan, config, with_assignment=True)


def _extract(scan: Scan, config: SemanticsConfig, with_assignment: bool) -> Extraction:
    """The extraction; without ``with_assignment`` the returned ``point_instance`` is an empty array.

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
    assignment = np.full(n_all if with_assignment else 0, -1, dtype=np.int64)
    empty = Extraction(Instances.empty(names, k, scan.frame_index), assignment)
    if n_all == 0:
        return empty

    from sgm_odometry.semantics import _kernels

    pts4 = scan.points if scan.points.dtype == np.float32 else scan.points.astype(np.float32)  # contract: float32
    raw = scan.semantic_raw
    sem = raw if raw.dtype == np.uint16 else (np.asarray(raw, np.int64) & 0xFFFF).astype(np.uint16)
    method = config.cluster_method
    cell_m = tol * np.float32(0.5) if method == "radius" else tol
    with np.errstate(over="ignore", invalid="ignore"):  # huge/NaN/inf rows fail the range test: left out
        r2_max = np.float32(config.max_range_m) ** 2
    # One pass: class LUT, range test (float32 x*x + y*y + z*z), cell keys of the kept points.
    kept_idx, cls, keys, valid, all_valid = _kernels.select_keys(
        pts4, sem, raw_to_class_lut(names), r2_max, cell_m, _AXIS_BITS, _AXIS_OFFSET, MAX_VOXEL_INDEX
    )
    if kept_idx.size == 0:
        return empty
    lab, first, n_clusters = components_from_keys(keys, valid, all_valid, pts4, kept_idx, cls, tol, method)
    if n_clusters <= 0:
        return empty
    counts = _kernels.cluster_sizes(lab, n_clusters)
    cluster_cls = np.zeros(n_clusters, dtype=np.int64)
    rep_lab = lab[first]  # one point per occupied cell; clusters never mix classes
    live = rep_lab >= 0  # the overflow cell's points have label -1
    cluster_cls[rep_lab[live]] = cls[first[live]]
    big = counts >= min_pts[cluster_cls]
    if not big.any():
        return empty

    # Order instances by (class, cluster label) and relabel 0..M-1; points in no instance get M.
    big_ids = np.flatnonzero(big)
    big_ids = big_ids[np.argsort(cluster_cls[big_ids], kind="stable")]
    m = int(big_ids.size)
    remap = np.full(n_clusters, m, dtype=np.int64)
    remap[big_ids] = np.arange(m)
    point_counts = counts[big_ids]
    n_members = int(point_counts.sum())
    # Grouped by instance, cell representatives first (stable: scan order within both parts).
    rows_sorted, inst_sorted, n_reps = _kernels.group_points(
        lab, first, valid, remap, m, n_members, kept_idx, assignment, with_assignment
    )
    starts = np.zeros(m, dtype=np.int64)
    np.cumsum(point_counts[:-1], out=starts[1:])

    sums, mins, maxs = _kernels.segment_stats(pts4, rows_sorted, starts, point_counts)
    if config.centroid_voxel_m is None:
        centroids = sums / point_counts[:, None]
    else:
        centroids = _kernels.voxel_mean_centroids(pts4, rows_sorted, starts, point_counts, float(config.centroid_voxel_m))
    extents = maxs.astype(np.float64)
    extents -= mins
    fps = segment_fps(
        pts4, starts, point_counts, k, max_candidates=config.fps_candidates, n_preferred=n_reps, rows=rows_sorted
    )

    gt_ids = _majority_instance_ids(scan, rows_sorted, starts, point_counts)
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
    scan: Scan, point_rows: NDArray[np.int64], starts: NDArray[np.int64], counts: NDArray[np.int64]
) -> NDArray[np.int64]:
    """(M,) majority SemanticKITTI instance id of each instance's points; -1 where the mode is 0 (none).

    Instance i holds the scan rows ``point_rows[starts[i]:starts[i]+counts[i]]``; ties go to the smaller id.
    """
    from sgm_odometry.semantics import _kernels

    m = int(starts.shape[0])
    if scan.instance_id is None or m == 0:
        return np.full(m, -1, dtype=np.int64)
    return _kernels.majority_ids(scan.instance_id, point_rows, starts, counts)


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
    return _extract(scan, config, with_assignment=False).instances
