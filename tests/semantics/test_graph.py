import numpy as np

from sgm_odometry.semantics import build_graph
from sgm_odometry.semantics.graph import knn_indices
from sgm_odometry.types import Instances


def instances_at(centroids):
    c = np.asarray(centroids, dtype=np.float64).reshape(-1, 3)
    m = len(c)
    return Instances(
        centroids_m=c,
        class_ids=np.zeros(m, dtype=np.int64),
        class_names=("car",),
        point_counts=np.full(m, 100, dtype=np.int64),
        extents_m=np.ones((m, 3)),
        fps_points_m=np.zeros((m, 8, 3), dtype=np.float32),
        gt_instance_ids=np.full(m, -1, dtype=np.int64),
    )


def brute_knn(c, k):
    d = np.linalg.norm(c[:, None] - c[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return np.argsort(d, axis=1, kind="stable")[:, :k]


def test_knn_nearest_first_no_self():
    rng = np.random.default_rng(0)
    c = rng.random((60, 3)) * 50
    g = build_graph(instances_at(c), 10)
    assert g.neighbors.shape == (60, 10) and g.k == 10
    np.testing.assert_array_equal(g.neighbors, brute_knn(c, 10))
    assert not np.any(g.neighbors == np.arange(60)[:, None])
    # edges: undirected union of kNN relations, i < j, unique
    e = g.edges
    assert np.all(e[:, 0] < e[:, 1]) and len(np.unique(e, axis=0)) == len(e)
    expected = {tuple(sorted((i, int(j)))) for i in range(60) for j in g.neighbors[i]}
    assert {tuple(r) for r in e.tolist()} == expected


def test_fewer_instances_than_k():
    g = build_graph(instances_at([[0, 0, 0], [1, 0, 0], [3, 0, 0]]), 10)
    assert g.neighbors.tolist() == [[1, 2], [0, 2], [1, 0]]
    assert build_graph(instances_at([[0, 0, 0]]), 10).neighbors.shape == (1, 0)
    empty = build_graph(instances_at(np.zeros((0, 3))), 10)
    assert empty.neighbors.shape == (0, 0) and empty.edges.shape == (0, 2)


def test_large_sets_use_kdtree_with_same_result():
    rng = np.random.default_rng(1)
    c = rng.random((1500, 3)) * 100
    np.testing.assert_array_equal(knn_indices(c, 10), brute_knn(c, 10))


def test_duplicate_centroids_never_list_self():
    c = np.zeros((1200, 3))
    nbr = knn_indices(c, 5)
    assert nbr.shape == (1200, 5)
    assert not np.any(nbr == np.arange(1200)[:, None])
    small = knn_indices(np.zeros((20, 3)), 5)
    assert not np.any(small == np.arange(20)[:, None])
