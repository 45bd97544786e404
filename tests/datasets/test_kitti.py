import shutil
from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.datasets import Dataset, make_dataset
from sgm_odometry.datasets.kitti import KittiDataset
from sgm_odometry.errors import DataError
from sgm_odometry.io.calib import read_calib
from sgm_odometry.io.pointcloud import write_bin, write_label
from sgm_odometry.io.poses import read_kitti_poses
from sgm_odometry.labelmap import semantic_kitti
from tests.real_data import KITTI_META, kitti_tree


def test_fixture_sparse_sequence(kitti_mini: Path) -> None:
    ds = KittiDataset(kitti_mini, "07")
    assert isinstance(ds, Dataset)
    np.testing.assert_array_equal(ds.frame_indices, [0, 3])
    assert len(ds) == 2 and 3 in ds and 1 not in ds
    s = ds.scan(3)
    assert s.frame_index == 3 and s.has_labels and len(s) == s.semantic_raw.shape[0]
    assert s.timestamp_s == pytest.approx(0.3108, abs=2e-3)
    with pytest.raises(DataError, match="frame 000001 is not present"):
        ds.scan(1)
    assert [sc.frame_index for sc in ds] == [0, 3]
    # the pose file has one line per frame although only two frames are present
    assert ds.gt_poses_lidar().shape == (6, 4, 4)


def test_make_dataset_registry(kitti_mini: Path) -> None:
    ds = make_dataset("kitti", root=kitti_mini, sequence="00")
    assert ds.scan(0).points.shape == (50, 4)
    with pytest.raises(DataError, match="unknown dataset"):
        make_dataset("nuscenes")


def test_real_seq07_frame0_and_motion(tmp_path: Path) -> None:
    root = kitti_tree(tmp_path, "07")
    ds = KittiDataset(root, "07", require_labels=True)
    s0 = ds.scan(0)
    assert s0.points.shape == (122626, 4) and s0.points.dtype == np.float32
    assert s0.semantic_raw.shape == (122626,) and s0.instance_id.shape == (122626,)
    # label decoding: raw ids are SemanticKITTI ids, moving-person (254) present, instances on things
    assert 254 in set(np.unique(s0.semantic_raw).tolist())
    train = semantic_kitti().to_train(s0.semantic_raw)
    assert train[s0.semantic_raw == 10].min() == 1  # car
    assert np.all(s0.instance_id[s0.semantic_raw == 40] == 0)  # road has no instance id
    # GT LiDAR-frame relative motion 0 -> 3 equals inv(Tr) T_cam Tr computed by hand
    Tr = np.eye(4)
    vals = [ln for ln in (KITTI_META / "calib/sequences/07/calib.txt").read_text().splitlines() if ln.startswith("Tr:")]
    Tr[:3, :4] = np.array(vals[0].split()[1:], dtype=float).reshape(3, 4)
    lines = (KITTI_META / "poses/07.txt").read_text().splitlines()
    cam = [np.vstack([np.array(lines[i].split(), dtype=float).reshape(3, 4), [0, 0, 0, 1]]) for i in (0, 3)]
    expected = np.linalg.inv(Tr) @ np.linalg.inv(cam[0]) @ cam[1] @ Tr
    P = ds.gt_poses_lidar()
    got = np.linalg.inv(P[0]) @ P[3]
    np.testing.assert_allclose(got, expected, atol=1e-6)  # Tr is projected onto SO(3) (moves ~1e-7)
    R = got[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-7)  # only the pose file's own rounding left
    assert 0.1 < np.linalg.norm(got[:3, 3]) < 5.0  # seq 07 starts slowly: ~0.28 m over 0.3 s
    # the LiDAR x axis points forward: the motion is mostly along +x
    assert got[0, 3] > 0.9 * np.linalg.norm(got[:3, 3])
    np.testing.assert_allclose(ds.gt_pose_lidar(3), P[3])
    np.testing.assert_allclose(ds.gt_poses_camera(), read_kitti_poses(KITTI_META / "poses/07.txt").poses)


def test_real_seq00_loop_pair_sparse(tmp_path: Path) -> None:
    root = kitti_tree(tmp_path, "00", frames=[52, 4501])
    ds = KittiDataset(root, "00")
    np.testing.assert_array_equal(ds.frame_indices, [52, 4501])
    d = np.linalg.norm(ds.gt_pose_lidar(52)[:3, 3] - ds.gt_pose_lidar(4501)[:3, 3])
    assert d == pytest.approx(2.96, abs=0.05)
    assert ds.scan(4501).has_labels


def _mini_copy(kitti_mini: Path, tmp_path: Path) -> Path:
    root = tmp_path / "k"
    shutil.copytree(kitti_mini, root)
    return root


def test_nan_points_dropped_with_labels(kitti_mini: Path, tmp_path: Path) -> None:
    root = _mini_copy(kitti_mini, tmp_path)
    seq = root / "sequences/00"
    pts = np.fromfile(seq / "velodyne/000000.bin", dtype=np.float32).reshape(-1, 4)
    pts[[3, 10], 1] = np.nan
    pts[20, 0] = np.inf
    write_bin(seq / "velodyne/000000.bin", pts)
    s = KittiDataset(root, "00").scan(0)
    assert s.n_nonfinite_dropped == 3 and len(s) == 47 and s.semantic_raw.shape == (47,)
    assert np.all(np.isfinite(s.points))


def test_bad_inputs(kitti_mini: Path, tmp_path: Path) -> None:
    with pytest.raises(DataError, match="sequence directory does not exist"):
        KittiDataset(kitti_mini, "99")
    root = _mini_copy(kitti_mini, tmp_path)
    seq = root / "sequences/00"
    # label count != point count
    write_label(seq / "labels/000000.label", np.zeros(49))
    with pytest.raises(DataError, match="49 labels for a scan of 50 points"):
        KittiDataset(root, "00").scan(0)
    # missing labels where required: say how to supply them
    (seq / "labels/000000.label").unlink()
    with pytest.raises(DataError, match="labels_dir"):
        KittiDataset(root, "00", require_labels=True).scan(0)
    assert not KittiDataset(root, "00").scan(0).has_labels
    # truncated scan
    (seq / "velodyne/000000.bin").write_bytes(b"\0" * 33)
    with pytest.raises(DataError, match="not a multiple of 16"):
        KittiDataset(root, "00").scan(0)
    # missing calib
    (seq / "calib.txt").unlink()
    with pytest.raises(DataError, match="calib.txt not found"):
        KittiDataset(root, "00")


def test_labels_dir_predictions(kitti_mini: Path, tmp_path: Path) -> None:
    pred = tmp_path / "pred"
    pred.mkdir()
    write_label(pred / "000000.label", np.full(50, 40))
    s = KittiDataset(kitti_mini, "00", labels_dir=pred).scan(0)
    assert np.all(s.semantic_raw == 40)


def test_pose_file_too_short(kitti_mini: Path, tmp_path: Path) -> None:
    root = _mini_copy(kitti_mini, tmp_path)
    (root / "poses/07.txt").write_text("".join((kitti_mini / "poses/07.txt").read_text().splitlines(True)[:2]))
    with pytest.raises(DataError, match="another sequence"):
        KittiDataset(root, "07")


def test_lazy_loading_does_not_read_scans(kitti_mini: Path, tmp_path: Path) -> None:
    root = _mini_copy(kitti_mini, tmp_path)
    seq = root / "sequences/07"
    (root / "poses/07.txt").unlink()  # only 6 GT lines: scans without GT are fine
    for f in range(4, 200):
        (seq / "velodyne" / f"{f:06d}.bin").write_bytes(b"\0" * 17)  # corrupt: only fails when read
    ds = KittiDataset(root, "07")
    assert len(ds) == 198
    assert ds.scan(0).frame_index == 0 and ds.gt_poses_lidar() is None
    with pytest.raises(DataError, match="not a multiple of 16"):
        ds.scan(100)
    assert read_calib(seq / "calib.txt").T_cam_lidar.shape == (4, 4)
