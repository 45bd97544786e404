import numpy as np

from sgm_odometry.geometry.se3 import se3_inverse
from sgm_odometry.matching.augment import random_yaw_transform, transform_instances, yaw_transform
from sgm_odometry.matching.synthetic import knn_graph, synthetic_scene


def test_transform_instances_moves_everything_rigidly_and_keeps_the_graph() -> None:
    rng = np.random.default_rng(0)
    inst = synthetic_scene(rng, 30, fps_points=16)
    T = yaw_transform(2.5, (4.0, -1.0, 0.3))
    moved = transform_instances(inst, T)
    assert np.allclose(moved.centroids_m, inst.centroids_m @ T[:3, :3].T + T[:3, 3])
    assert np.allclose(moved.fps_points_m[3], inst.fps_points_m[3] @ T[:3, :3].T + T[:3, 3], atol=1e-4)
    assert np.array_equal(knn_graph(moved.centroids_m, 10).neighbors, knn_graph(inst.centroids_m, 10).neighbors)
    assert (moved.extents_m[:, 2] == inst.extents_m[:, 2]).all() and (moved.extents_m >= 0).all()
    back = transform_instances(moved, se3_inverse(T))
    assert np.allclose(back.centroids_m, inst.centroids_m)
    assert moved.class_ids is inst.class_ids  # nothing else changes


def test_random_yaw_transform_ranges() -> None:
    rng = np.random.default_rng(1)
    Ts = np.stack([random_yaw_transform(rng, np.pi, 5.0, 0.2) for _ in range(300)])
    yaw = np.arctan2(Ts[:, 1, 0], Ts[:, 0, 0])
    assert yaw.min() < -2.5 and yaw.max() > 2.5
    assert np.linalg.norm(Ts[:, :2, 3], axis=1).max() <= 5.0 and np.abs(Ts[:, 2, 3]).max() <= 0.2
    assert np.allclose(Ts[:, 2, :3], [0, 0, 1])
