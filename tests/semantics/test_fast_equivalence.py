"""The compiled extraction path must reproduce the numpy reference (tests/semantics/reference_impl.py) exactly.

Bit-for-bit equality of every Instances field, the point assignment and the graph, on seeded generated
scans laid out like a LiDAR scan (points in firing order), plus the kernels against the numpy calls they
replace.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from sgm_odometry.config import SemanticsConfig, config_from_dict
from sgm_odometry.semantics import _kernels, build_graph, extract_instances, extract_instances_with_assignment
from sgm_odometry.semantics.clustering import cluster_points, unique_inverse_runs
from sgm_odometry.semantics.fps import segment_fps
from sgm_odometry.types import Scan
from tests.semantics.reference_impl import (
    ref_cluster_points,
    ref_extract_instances_with_assignment,
    ref_segment_fps,
)

# raw SemanticKITTI ids: car, moving-car, truck, other-vehicle, road, sidewalk, building, fence, vegetation,
# trunk, terrain, pole, traffic-sign, person, unlabeled
_RAW = np.array([10, 252, 18, 20, 40, 48, 50, 51, 70, 71, 72, 80, 81, 30, 0], dtype=np.uint16)


def lidar_like_scan(seed: int, n_objects: int = 60, n_points: int = 30000, frame_index: int = 0) -> Scan:
    """A seeded scan: boxes of random classes/sizes around the sensor, sampled and sorted like a spinning
    LiDAR (ring, then azimuth), with instance ids for things and some points beyond 50 m."""
    rng = np.random.default_rng(seed)
    centres = np.column_stack(
        [rng.uniform(-60, 60, n_objects), rng.uniform(-60, 60, n_objects), rng.uniform(-2, 3, n_objects)]
    )
    sizes = rng.uniform(0.1, 8.0, (n_objects, 3)) * rng.choice([0.2, 1.0], (n_objects, 3))
    cls = rng.integers(0, _RAW.size, n_objects)
    obj = rng.integers(0, n_objects, n_points)
    xyz = centres[obj] + (rng.random((n_points, 3)) - 0.5) * sizes[obj]
    # near-duplicate points and points on cell boundaries (floor ties) for good measure
    xyz[:200] = np.round(xyz[:200] * 4.0) / 4.0
    xyz[200:300] = xyz[300:400] + 1e-6
    ring = np.floor((np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])) + 0.5) * 40).astype(int)
    az = np.arctan2(xyz[:, 1], xyz[:, 0])
    order = np.lexsort((az, ring))
    xyz, obj = xyz[order].astype(np.float32), obj[order]
    sem = _RAW[cls[obj]]
    inst = np.where(np.isin(sem, (10, 252, 18, 20, 30)), obj + 1, 0).astype(np.uint16)
    inst[rng.random(n_points) < 0.05] = 0  # some unlabelled instance ids inside things
    inst[rng.random(n_points) < 0.02] += 1  # and some foreign ids
    pts = np.column_stack([xyz, rng.random(n_points).astype(np.float32)]).astype(np.float32)
    return Scan(frame_index=frame_index, points=pts, semantic_raw=sem, instance_id=inst)


def assert_same_extraction(scan: Scan, cfg: SemanticsConfig) -> int:
    new = extract_instances_with_assignment(scan, cfg)
    ref = ref_extract_instances_with_assignment(scan, cfg)
    a, b = new.instances, ref.instances
    for field in ("centroids_m", "class_ids", "point_counts", "extents_m", "fps_points_m", "gt_instance_ids"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.dtype == y.dtype and x.shape == y.shape, field
        np.testing.assert_array_equal(x, y, err_msg=field)
    assert a.class_names == b.class_names and a.frame_index == b.frame_index
    np.testing.assert_array_equal(new.point_instance, ref.point_instance)
    plain = extract_instances(scan, cfg)  # the path without the point assignment (the SLAM front end's)
    for field in ("centroids_m", "class_ids", "point_counts", "extents_m", "fps_points_m", "gt_instance_ids"):
        np.testing.assert_array_equal(getattr(plain, field), getattr(b, field), err_msg=field)
    ga, gb = build_graph(a, cfg.graph_knn), build_graph(b, cfg.graph_knn)
    np.testing.assert_array_equal(ga.neighbors, gb.neighbors)
    np.testing.assert_array_equal(ga.edges, gb.edges)
    return len(a)


@pytest.mark.parametrize("seed", range(6))
def test_extraction_equals_reference_default_config(seed):
    scan = lidar_like_scan(seed, frame_index=seed)
    assert assert_same_extraction(scan, SemanticsConfig()) > 5  # non-trivial: several instances


@pytest.mark.parametrize("method", ["radius", "voxel"])
def test_extraction_equals_reference_other_configs(method):
    cfg = config_from_dict(
        {
            "semantics": {
                "cluster_method": method,
                "fps_points": 16,
                "fps_candidates": 40,
                "max_range_m": 70.0,
                "classes": {
                    "car": {"tolerance_m": 0.3, "min_points": 3},
                    "building": {"tolerance_m": 1.5, "min_points": 1},
                    "vegetation": {"tolerance_m": 0.7, "min_points": 20},
                    "pole": {"tolerance_m": 0.25, "min_points": 2},
                },
            }
        }
    ).semantics
    for seed in (11, 12):
        assert assert_same_extraction(lidar_like_scan(seed, n_points=20000), cfg) > 0


def test_extraction_equals_reference_uint32_labels_and_float64_free_edge_cases():
    scan = lidar_like_scan(3)
    wide = Scan(
        frame_index=1,
        points=scan.points,
        semantic_raw=(scan.semantic_raw.astype(np.uint32) | (7 << 16)),  # full label words
        instance_id=scan.instance_id,
    )
    assert_same_extraction(wide, SemanticsConfig())
    # no instance ids at all; a single point; nothing kept
    assert_same_extraction(Scan(frame_index=2, points=scan.points, semantic_raw=scan.semantic_raw), SemanticsConfig())
    one = Scan(frame_index=3, points=scan.points[:1], semantic_raw=np.array([10], np.uint16), instance_id=None)
    assert_same_extraction(one, config_from_dict({"semantics": {"classes": {"car": {"tolerance_m": 0.5, "min_points": 1}}}}).semantics)
    none = Scan(frame_index=4, points=scan.points, semantic_raw=np.zeros(len(scan), np.uint16))
    assert len(extract_instances_with_assignment(none, SemanticsConfig()).instances) == 0


@pytest.mark.parametrize("method", ["radius", "voxel"])
def test_cluster_points_equals_reference_with_invalid_points(method):
    rng = np.random.default_rng(5)
    xyz = (rng.random((5000, 3)) * 20).astype(np.float32)
    xyz = xyz[np.argsort(xyz[:, 0] // 2, kind="stable")]
    xyz[10] = np.nan
    xyz[20] = [1e12, 0, 0]  # beyond the key range
    xyz[30] = [np.inf, 1, 1]
    cls = rng.integers(0, 3, 5000)
    tol = np.array([0.4, 0.9, 0.6])
    lab, rep = cluster_points(xyz, cls, tol, method=method, return_representatives=True)
    lab_r, rep_r = ref_cluster_points(xyz, cls, tol, method=method, return_representatives=True)
    np.testing.assert_array_equal(lab, lab_r)
    np.testing.assert_array_equal(rep, rep_r)
    assert lab[10] == lab[20] == lab[30] == -1


def test_segment_fps_equals_reference():
    rng = np.random.default_rng(2)
    counts = np.array([1, 5, 128, 129, 300, 512, 513, 2000, 40])
    pts = (rng.normal(size=(counts.sum(), 3)) * rng.uniform(0.1, 10, (counts.sum(), 1))).astype(np.float32)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    pref = rng.integers(0, 600, counts.size)
    for k, cap in ((128, 512), (16, 40), (8, 8)):
        got = segment_fps(pts, starts, counts, k, max_candidates=cap, n_preferred=pref)
        np.testing.assert_array_equal(got, ref_segment_fps(pts, starts, counts, k, max_candidates=cap, n_preferred=pref))
    # rows: the same segments addressed through a permutation of the point rows
    perm = rng.permutation(len(pts))
    shuffled = np.empty_like(pts)
    shuffled[perm] = pts
    got = segment_fps(shuffled, starts, counts, 32, max_candidates=100, n_preferred=pref, rows=perm)
    np.testing.assert_array_equal(got, ref_segment_fps(pts, starts, counts, 32, max_candidates=100, n_preferred=pref))
    with pytest.raises(ValueError, match="finite"):
        bad = pts.copy()
        bad[starts[4] + 1] = np.nan
        segment_fps(bad, starts, counts, 128)


def test_segment_stats_match_numpy_reductions_bit_for_bit():
    rng = np.random.default_rng(4)
    counts = np.array([1, 2, 7, 8, 9, 127, 128, 129, 130, 1000, 8191, 8193, 20000])
    n = int(counts.sum())
    pts = np.column_stack([rng.normal(size=(n, 3)) * rng.choice([1e-3, 1.0, 40.0], (n, 3)), np.zeros(n)]).astype(np.float32)
    rows = rng.permutation(n).astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    sums, mins, maxs = _kernels.segment_stats(pts, rows, starts, counts.astype(np.int64))
    grouped = np.take(pts[:, :3], rows, axis=0)
    np.testing.assert_array_equal(sums, np.add.reduceat(grouped, starts, axis=0, dtype=np.float64))
    np.testing.assert_array_equal(mins, np.minimum.reduceat(grouped, starts, axis=0))
    np.testing.assert_array_equal(maxs, np.maximum.reduceat(grouped, starts, axis=0))


def test_unique_and_components_kernels_match_numpy_scipy():
    rng = np.random.default_rng(6)
    keys = np.repeat(rng.integers(0, 50, 400) * 1_000_003 + (3 << 57), rng.integers(1, 6, 400)).astype(np.int64)
    uniq, first, inv = unique_inverse_runs(keys)
    u2, f2, i2 = np.unique(keys, return_index=True, return_inverse=True)
    np.testing.assert_array_equal(uniq, u2)
    np.testing.assert_array_equal(first, f2)
    np.testing.assert_array_equal(inv, i2.reshape(-1))
    for size in (0, 1, 2, 5000):
        vals = rng.integers(0, 1 << 60, size).astype(np.int64)
        np.testing.assert_array_equal(_kernels.radix_sort(vals), np.sort(vals))
    n = 300
    pairs = rng.integers(0, n, (250, 2)).astype(np.int64)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)).tocsr()
    _, ref = connected_components(g, directed=False)
    np.testing.assert_array_equal(_kernels.components(n, pairs), ref)


def test_majority_ids_ties_and_zeros():
    ids = np.array([5, 5, 3, 3, 0, 0, 0, 9, 9, 0, 4, 4, 2, 2, 2, 0], dtype=np.uint16)
    rows = np.arange(ids.size, dtype=np.int64)
    starts = np.array([0, 4, 7, 10], dtype=np.int64)
    counts = np.array([4, 3, 3, 6], dtype=np.int64)
    # tie 5/3 -> smaller id 3; only zeros -> -1; 9 x2 beats one zero; 2 x3 beats 4 x2 and one zero
    np.testing.assert_array_equal(_kernels.majority_ids(ids, rows, starts, counts), [3, -1, 9, 2])


@pytest.mark.real
def test_real_frames_equal_reference(tmp_path):
    from sgm_odometry.datasets.kitti import KittiDataset
    from tests.real_data import kitti_tree

    ds = KittiDataset(kitti_tree(tmp_path, "07"), "07")  # skips when ../shared/data/real is absent
    for f in list(ds.frame_indices)[:2]:
        assert assert_same_extraction(ds.scan(int(f)), SemanticsConfig()) > 20
