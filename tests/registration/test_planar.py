"""Point-to-plane scan-to-map ICP (registration.planar) and its use inside KissOdometry."""

import numpy as np
import pytest

from sgm_odometry.config import KissIcpConfig
from sgm_odometry.errors import RegistrationError
from sgm_odometry.geometry.se3 import rotation_angle_rad, se3_inverse
from sgm_odometry.registration.kiss import KissOdometry
from sgm_odometry.registration.planar import PlanarVoxelMap, align_point_to_plane

from .synth import observe, se3, structured_scene

CFG = KissIcpConfig(max_threads=1, max_range_m=50.0)


def _err(T, T_gt):
    E = se3_inverse(T_gt) @ T
    return np.linalg.norm(E[:3, 3]), np.degrees(rotation_angle_rad(E[:3, :3]))


def test_map_keeps_kiss_icps_voxel_policy() -> None:
    m = PlanarVoxelMap(voxel_size_m=1.0, max_distance_m=10.0, max_points_per_voxel=4)
    assert m.empty() and m.point_cloud().shape == (0, 3)
    # 10 points in one voxel, 0.3 m apart along a line: at most 4 kept, none closer than 1/sqrt(4) = 0.5 m
    line = np.c_[0.05 + 0.09 * np.arange(10), np.full(10, 0.5), np.full(10, 0.5)]
    m.add_points(line)
    kept = m.point_cloud()
    assert m.n_voxels == 1 and 1 <= len(kept) <= 4
    d = np.linalg.norm(kept[:, None] - kept[None], axis=-1) + np.eye(len(kept)) * 9
    assert d.min() >= 0.5
    # far voxels go when the origin moves away; many voxels grow the storage and the hash table
    rng = np.random.default_rng(0)
    m.add_points(rng.uniform(-30, 30, size=(5000, 3)))
    n_before = m.n_voxels
    assert n_before > 1000
    m.remove_far_away(np.zeros(3))
    pts = m.point_cloud()
    assert m.n_voxels < n_before and len(pts) > 0
    # a voxel is judged by its first point: every kept voxel's points lie within 10 m + one voxel diagonal
    assert np.linalg.norm(pts, axis=1).max() <= 10.0 + np.sqrt(3) + 1e-9
    # lookups still work after compaction: re-adding the same points adds no voxel
    n = m.n_voxels
    m.add_points(pts)
    assert m.n_voxels == n


def test_point_to_plane_recovers_a_known_motion() -> None:
    pts, _ = structured_scene(5, length_m=80.0, n_boxes=30, n_poles=20)
    P0 = se3(t=(-10.0, 0.0, 1.7))
    P1 = P0 @ se3(yaw_deg=1.5, t=(0.9, 0.05, 0.01), roll_deg=0.2)
    m = PlanarVoxelMap(1.0, 50.0, 20)
    m.update(observe(pts, P0, 40.0, 0.01, seed=1), P0)
    src = observe(pts, P1, 40.0, 0.01, seed=2)
    src = src[np.random.default_rng(3).permutation(len(src))[:3000]]
    T, iters = align_point_to_plane(src, m, P0, max_correspondence_distance_m=1.5, kernel_m=0.2)
    t_err, r_err = _err(T, P1)
    assert t_err < 0.03 and r_err < 0.05, (t_err, r_err)
    assert 2 <= iters < 30
    # an empty map or no points: the guess comes back, no iteration
    T0, n0 = align_point_to_plane(src, PlanarVoxelMap(1.0, 50.0, 20), P0, 1.5, 0.2)
    np.testing.assert_array_equal(T0, P0)
    assert n0 == 0
    assert align_point_to_plane(np.zeros((0, 3)), m, P0, 1.5, 0.2)[1] == 0


def test_kiss_odometry_with_plane_residual_tracks_and_can_be_corrected() -> None:
    pts, _ = structured_scene(3, length_m=120.0, n_boxes=40, n_poles=30)
    poses = np.stack([se3(yaw_deg=0.5 * i, t=(-30.0 + 1.0 * i, 0.02 * i * i, 1.7)) for i in range(10)])
    scans = [observe(pts, P, 40.0, 0.01, seed=100 + i) for i, P in enumerate(poses)]
    gt = se3_inverse(poses[0]) @ poses
    odo = KissOdometry(CFG, residual="point_to_plane")
    for i, s in enumerate(scans[:7]):
        T = odo.register(s)
        t_err, r_err = _err(T, gt[i])
        assert t_err < 0.03 and r_err < 0.1, (i, t_err, r_err)
    odo.flush()
    assert len(odo.local_map_points()) > 1000
    # a chosen pose is committed into our map: registration continues from it
    est = odo.estimate(scans[7])
    odo.commit(est, gt[7])
    assert _err(odo.estimate(scans[8]).T_world_lidar, gt[8])[0] < 0.03
    odo.reset(gt[8])
    assert len(odo.local_map_points()) == 0
    with pytest.raises(RegistrationError, match="unknown ICP residual"):
        KissOdometry(CFG, residual="plane")
