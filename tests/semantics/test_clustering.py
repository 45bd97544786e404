import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from sgm_odometry.semantics.clustering import cluster_points


def exact_single_linkage(xyz, cls, tol):
    """Reference: exact Euclidean clustering (per class) by a KD-tree radius graph on all points."""
    scaled = xyz / tol[cls][:, None]
    scaled[:, 0] += cls * 1e6
    pairs = cKDTree(scaled).query_pairs(1.0, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(xyz), len(xyz)))
    return connected_components(g, directed=False)[1]


def n_groups(labels):
    return len(np.unique(labels))


@pytest.mark.parametrize("method", ["radius", "voxel"])
def test_separate_blobs_and_classes(method):
    rng = np.random.default_rng(0)
    a = rng.normal((0, 0, 0), 0.2, (300, 3))
    b = rng.normal((5, 0, 0), 0.2, (300, 3))
    xyz = np.concatenate([a, b, a]).astype(np.float32)
    cls = np.array([0] * 600 + [1] * 300)  # the third blob overlaps the first but is another class
    lab = cluster_points(xyz, cls, np.array([0.5, 0.5]), method=method)
    assert n_groups(lab[:300]) == 1 and n_groups(lab[300:600]) == 1 and n_groups(lab[600:]) == 1
    assert len({lab[0], lab[300], lab[600]}) == 3


def test_radius_method_separates_objects_that_voxel_method_merges():
    # two dense slabs 0.55 m apart (tolerance 0.5) in adjacent 0.5 m voxels: exact clustering gives two
    rng = np.random.default_rng(1)
    a = rng.random((2000, 3)) * (2.0, 0.05, 1.0) + (0.01, 0.30, 0.01)
    b = a + (0.0, 0.60, 0.0)
    xyz = np.concatenate([a, b]).astype(np.float32)
    cls = np.zeros(len(xyz), dtype=np.int64)
    lab = cluster_points(xyz, cls, np.array([0.5]), method="radius")
    assert n_groups(lab) == 2 and n_groups(lab[:2000]) == 1
    assert n_groups(cluster_points(xyz, cls, np.array([0.5]), method="voxel")) == 1  # the documented merge


def test_radius_method_agrees_with_exact_single_linkage():
    rng = np.random.default_rng(2)
    # random walks (curves of points) with varied spacing, several classes
    steps = rng.normal(0, 0.12, (3000, 3))
    steps[::150] += rng.normal(0, 3.0, (20, 3))  # jumps start new pieces
    xyz = np.cumsum(steps, axis=0).astype(np.float32)
    cls = (np.arange(3000) // 700) % 3
    tol = np.array([0.5, 0.3, 1.0])
    ref = exact_single_linkage(xyz.astype(np.float64), cls, tol)
    lab = cluster_points(xyz, cls, tol, method="radius")
    # never merges two exact clusters: every approximate cluster lies inside one exact cluster
    key = np.unique(lab.astype(np.int64) * 100000 + ref)
    assert len(np.unique(key // 100000)) == len(key)
    # and splits little: >= 95 % of points are in the largest approximate piece of their exact cluster
    pairs, counts = np.unique(np.stack([ref, lab], 1), axis=0, return_counts=True)
    best = np.zeros(ref.max() + 1, dtype=np.int64)
    np.maximum.at(best, pairs[:, 0], counts)
    assert best.sum() / len(xyz) >= 0.95


@pytest.mark.parametrize("method", ["radius", "voxel"])
def test_degenerate_inputs(method):
    tol = np.array([0.5])
    assert cluster_points(np.zeros((0, 3), np.float32), np.zeros(0, int), tol, method=method).shape == (0,)
    dup = np.ones((500, 3), dtype=np.float32)  # all points identical
    assert n_groups(cluster_points(dup, np.zeros(500, int), tol, method=method)) == 1
    huge = np.array([[1e30, 0, 0], [np.nan, 0, 0], [0, 0, 0], [0.1, 0, 0]], dtype=np.float32)
    lab = cluster_points(huge, np.zeros(4, int), tol, method=method)
    assert lab[0] == -1 and lab[1] == -1 and lab[2] == lab[3] >= 0


def test_unknown_method_is_rejected():
    with pytest.raises(ValueError, match="unknown clustering method"):
        cluster_points(np.zeros((2, 3), np.float32), np.zeros(2, int), np.array([0.5]), method="dbscan")
