"""Keyframe selection by distance/angle, scan downsampling, the keyframe database."""

from __future__ import annotations

import numpy as np
import pytest

from sgm_odometry.loop_closure.keyframes import KeyframeDatabase, KeyframeSelector, downsample_scan, make_keyframe
from tests.loop_closure.synth import FPS_K, make_place, observe, se3


def test_selector_by_distance_and_angle() -> None:
    sel = KeyframeSelector(distance_m=2.0, rotation_deg=15.0)
    taken = [i for i in range(11) if sel.update(i, se3(0.0, (0.5 * i, 0.0, 0.0)))]  # 0.5 m per frame
    assert taken == [0, 4, 8]
    sel = KeyframeSelector(distance_m=2.0, rotation_deg=15.0)
    taken = [i for i in range(10) if sel.update(i, se3(4.0 * i, (0.0, 0.0, 0.0)))]  # turning on the spot, 4 deg/frame
    assert taken == [0, 4, 8]
    sel = KeyframeSelector(distance_m=2.0, rotation_deg=15.0, max_frame_gap=3)
    taken = [i for i in range(7) if sel.update(i, np.eye(4))]  # standing still
    assert taken == [0, 3, 6]
    assert not KeyframeSelector(2.0, 15.0).is_keyframe(0, np.eye(4)) is False  # the first frame is always one
    with pytest.raises(ValueError):
        KeyframeSelector(0.0, 15.0)


def test_selector_is_relative_to_the_last_keyframe_pose() -> None:
    sel = KeyframeSelector(distance_m=2.0, rotation_deg=15.0)
    sel.mark(0, se3(90.0, (10.0, 0.0, 0.0)))
    assert not sel.is_keyframe(1, se3(95.0, (11.5, 0.5, 0.0)))
    assert sel.is_keyframe(1, se3(90.0, (10.0, 2.1, 0.0)))
    assert sel.is_keyframe(1, se3(106.0, (10.0, 0.0, 0.0)))


def test_downsample_scan_keeps_one_point_per_voxel() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(0.0, 10.0, (20000, 4)).astype(np.float32)
    out = downsample_scan(pts, 1.0)
    assert out.dtype == np.float32 and out.shape == (1000, 3)  # all 10^3 voxels occupied
    vox = np.floor(out / 1.0).astype(int)
    assert len({tuple(v) for v in vox}) == 1000  # each point stays inside its voxel, one per voxel
    near = downsample_scan(pts, 1.0, max_range_m=5.0)
    assert np.linalg.norm(near, axis=1).max() <= 5.0 and len(near) < 1000
    assert downsample_scan(np.zeros((0, 4)), 0.5).shape == (0, 3)


def test_make_keyframe_and_bounded_bytes() -> None:
    pts, inst = observe(make_place(2), se3(), seed=0)
    kf = make_keyframe(7, se3(10.0, (1, 2, 0)), inst, pts, scan_voxel_m=0.5)
    assert kf.scan_xyz_m.dtype == np.float32 and len(kf.scan_xyz_m) < len(pts)
    assert kf.instances.fps_points_m.shape == (len(inst), FPS_K, 3)
    slim = make_keyframe(7, np.eye(4), inst, pts, scan_voxel_m=1.0, keep_fps_points=False)
    assert slim.instances.fps_points_m.shape == (len(inst), 0, 3)
    assert slim.nbytes < kf.nbytes
    expected = kf.scan_xyz_m.nbytes + kf.instances.fps_points_m.nbytes + kf.descriptor.nbytes
    assert expected < kf.nbytes < expected + 64 * len(inst) + 1024
    with pytest.raises(ValueError):
        make_keyframe(7, np.eye(4), inst, pts, matcher_features=np.zeros((len(inst) + 1, 4)))


def test_database_grows_updates_poses_and_rejects_out_of_order() -> None:
    _, inst = observe(make_place(3), se3(), seed=0)
    pts = np.zeros((10, 3), dtype=np.float32)
    db = KeyframeDatabase()
    for i in range(40):  # beyond the initial capacity
        kf = db.add(make_keyframe(10 * i, se3(0.0, (i, 0, 0)), inst, pts))
        assert kf.keyframe_id == i
    assert len(db) == 40 and db.descriptors.shape[0] == 40
    np.testing.assert_array_equal(db.frame_indices, 10 * np.arange(40))
    assert db.poses[39, 0, 3] == 39.0
    db.update_poses(np.stack([se3(0.0, (0, 5, 0))] * 2), np.array([0, 39]))
    assert db.poses[39, 1, 3] == 5.0 and db[39].T_world_lidar[1, 3] == 0.0  # insertion pose kept
    np.testing.assert_allclose(db.similarities(db[0].descriptor.global_vec), 1.0, atol=1e-5)
    assert db.bytes_per_keyframe() > db[0].nbytes
    with pytest.raises(ValueError):
        db.add(make_keyframe(5, np.eye(4), inst, pts))


def test_make_keyframe_stores_a_given_downsampled_scan_cropped_to_range() -> None:
    from kiss_icp.pybind import kiss_icp_pybind

    pts, inst = observe(make_place(2), se3(), seed=0)
    pts = pts[np.linalg.norm(pts[:, :3], axis=1) < 50.0]
    own = make_keyframe(7, np.eye(4), inst, pts, scan_voxel_m=0.5, scan_max_range_m=60.0)
    # what KISS-ICP's voxelize() gives at voxel_size / 2 = 0.5 m (the pipeline passes that)
    kiss = np.asarray(kiss_icp_pybind._voxel_down_sample(
        kiss_icp_pybind._Vector3dVector(pts[:, :3].astype(np.float64)), 0.5))
    given = make_keyframe(7, np.eye(4), inst, pts, scan_voxel_m=0.5, scan_max_range_m=60.0, scan_downsampled_m=kiss)
    np.testing.assert_array_equal(given.scan_xyz_m, own.scan_xyz_m)
    near = make_keyframe(7, np.eye(4), inst, pts, scan_voxel_m=0.5, scan_max_range_m=20.0, scan_downsampled_m=kiss)
    assert given.scan_xyz_m.dtype == np.float32 and 0 < len(near.scan_xyz_m) < len(given.scan_xyz_m)
    assert np.linalg.norm(near.scan_xyz_m, axis=1).max() <= 20.0
