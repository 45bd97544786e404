import numpy as np
from scipy.spatial.transform import Rotation

from sgm_odometry.semantics import gt_correspondences
from sgm_odometry.types import Instances


def make(centroids, classes, ids=None):
    c = np.asarray(centroids, dtype=np.float64).reshape(-1, 3)
    m = len(c)
    return Instances(
        centroids_m=c,
        class_ids=np.asarray(classes, dtype=np.int64),
        class_names=("car", "pole", "building"),
        point_counts=np.full(m, 500, dtype=np.int64),
        extents_m=np.ones((m, 3)),
        fps_points_m=np.zeros((m, 8, 3), dtype=np.float32),
        gt_instance_ids=np.full(m, -1, dtype=np.int64) if ids is None else np.asarray(ids, dtype=np.int64),
    )


def se3(rotvec, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def test_recovers_permutation_under_transform_with_unmatched_sets():
    rng = np.random.default_rng(0)
    ca = rng.random((30, 3)) * 60 - 30
    cls = rng.integers(0, 3, 30)
    T_a_b = se3([0.0, 0.0, 0.3], [2.0, -1.0, 0.1])
    perm = rng.permutation(30)
    # B holds A's instances 0..24 (permuted, seen from frame b, with 0.3 m noise) plus 3 new ones
    keep = perm[:25]
    cb = (ca[keep] - T_a_b[:3, 3]) @ T_a_b[:3, :3]  # p_b = R^T (p_a - t)
    cb += rng.normal(0, 0.1, cb.shape)
    cb = np.concatenate([cb, rng.random((3, 3)) * 60 + 100])
    clsb = np.concatenate([cls[keep], [0, 1, 2]])
    m = gt_correspondences(make(ca, cls), make(cb, clsb), T_a_b, 1.0)
    truth = {(int(i), j) for j, i in enumerate(keep)}
    assert {tuple(p) for p in m.pairs.tolist()} == truth
    assert np.all(np.diff(m.pairs[:, 0]) > 0) and np.all(m.scores == 1.0)
    assert sorted(m.unmatched_x.tolist()) == sorted(perm[25:].tolist())
    assert m.unmatched_y.tolist() == [25, 26, 27]
    assert len(m) + len(m.unmatched_x) == 30 and len(m) + len(m.unmatched_y) == 28


def test_class_radius_and_mutual_nearest():
    I = np.eye(4)
    a = make([[0, 0, 0], [10, 0, 0], [20, 0, 0]], [0, 0, 1])
    b = make([[0.5, 0, 0], [11.5, 0, 0], [20, 0, 0], [0.2, 0, 0]], [0, 0, 2, 0])
    m = gt_correspondences(a, b, I, 1.0)
    # (0, 3) is the mutual nearest pair (0.2 m) rather than (0, 0); 1 is 1.5 m away; 2 differs in class
    assert m.pairs.tolist() == [[0, 3]]
    assert m.unmatched_x.tolist() == [1, 2] and m.unmatched_y.tolist() == [0, 1, 2]
    assert len(gt_correspondences(a, b, I, 2.0)) == 2


def test_instance_ids_resolve_ambiguity_and_veto_conflicts():
    I = np.eye(4)
    # two parked cars 0.8 m apart; in B the centroids shifted so that geometry alone pairs them crosswise
    a = make([[0, 0, 0], [0.8, 0, 0]], [0, 0], ids=[5, 6])
    b = make([[0.75, 0, 0], [1.5, 0, 0]], [0, 0], ids=[5, 6])
    geo = gt_correspondences(a, b, I, 1.0, use_instance_ids=False)
    assert geo.pairs.tolist() == [[1, 0]]
    ids = gt_correspondences(a, b, I, 1.0)
    assert ids.pairs.tolist() == [[0, 0], [1, 1]]
    # a geometric pair whose ids differ is rejected
    c = make([[0, 0, 0]], [0], ids=[7])
    d = make([[0.1, 0, 0]], [0], ids=[8])
    assert len(gt_correspondences(c, d, I, 1.0)) == 0
    assert len(gt_correspondences(c, d, I, 1.0, use_instance_ids=False)) == 1
    # an id split over two clusters is ambiguous: geometry decides
    e = make([[0, 0, 0], [3, 0, 0]], [0, 0], ids=[9, 9])
    f = make([[0.1, 0, 0]], [0], ids=[9])
    assert gt_correspondences(e, f, I, 1.0).pairs.tolist() == [[0, 0]]


def test_empty_sets():
    I = np.eye(4)
    a = make(np.zeros((0, 3)), [])
    b = make([[0, 0, 0]], [0])
    m = gt_correspondences(a, b, I, 1.0)
    assert m.pairs.shape == (0, 2) and m.unmatched_y.tolist() == [0] and m.unmatched_x.size == 0
    m2 = gt_correspondences(b, a, I, 1.0)
    assert m2.pairs.shape == (0, 2) and m2.unmatched_x.tolist() == [0]


def test_same_id_in_another_class_is_not_a_duplicate():
    I = np.eye(4)
    # a car and a pole both carry id 4; in B the pole is gone and the car moved 0.9 m, with a decoy car
    # (no id) 0.5 m from the old position: the id pins the car pair
    a = make([[0, 0, 0], [5, 5, 0]], [0, 1], ids=[4, 4])
    b = make([[0.9, 0, 0], [-0.5, 0, 0]], [0, 0], ids=[4, -1])
    assert gt_correspondences(a, b, I, 1.0).pairs.tolist() == [[0, 0]]
