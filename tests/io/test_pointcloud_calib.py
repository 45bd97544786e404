from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.errors import DataError
from sgm_odometry.io.calib import read_calib, write_calib
from sgm_odometry.io.pointcloud import decode_labels, read_bin, read_label, write_bin, write_label


def test_bin_roundtrip(tmp_path: Path) -> None:
    pts = np.random.default_rng(0).normal(size=(100, 4)).astype(np.float32)
    write_bin(tmp_path / "a.bin", pts)
    np.testing.assert_array_equal(read_bin(tmp_path / "a.bin"), pts)


def test_truncated_bin(tmp_path: Path) -> None:
    (tmp_path / "t.bin").write_bytes(b"\0" * 30)
    with pytest.raises(DataError, match=r"t\.bin: size 30 B is not a multiple of 16"):
        read_bin(tmp_path / "t.bin")


def test_label_encoding(tmp_path: Path) -> None:
    sem = np.array([10, 252, 40, 0], dtype=np.uint16)
    inst = np.array([7, 65535, 0, 3], dtype=np.uint16)
    write_label(tmp_path / "a.label", sem, inst)
    raw = read_label(tmp_path / "a.label", n_points=4)
    assert raw[1] == (65535 << 16) | 252
    s, i = decode_labels(raw)
    np.testing.assert_array_equal(s, sem)
    np.testing.assert_array_equal(i, inst)


def test_label_count_mismatch(tmp_path: Path) -> None:
    write_label(tmp_path / "a.label", np.zeros(5))
    with pytest.raises(DataError, match="5 labels for a scan of 6 points"):
        read_label(tmp_path / "a.label", n_points=6)
    (tmp_path / "b.label").write_bytes(b"\0" * 7)
    with pytest.raises(DataError, match="multiple of 4"):
        read_label(tmp_path / "b.label")


def test_calib(kitti_mini: Path, tmp_path: Path) -> None:
    c = read_calib(kitti_mini / "sequences/07/calib.txt")
    assert c.T_cam_lidar.shape == (4, 4)
    assert abs(c.T_cam_lidar[0, 1] - (-9.999659513510e-01)) < 1e-6
    np.testing.assert_allclose(c.T_cam_lidar[:3, :3].T @ c.T_cam_lidar[:3, :3], np.eye(3), atol=1e-14)
    assert set(c.projections) == {"P0", "P1", "P2", "P3"}
    write_calib(tmp_path / "c.txt", c)
    np.testing.assert_allclose(read_calib(tmp_path / "c.txt").T_cam_lidar, c.T_cam_lidar, atol=1e-12)
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, 0, 3] = [0, 1, 2]
    np.testing.assert_allclose(c.camera_poses_from_lidar(c.lidar_poses_from_camera(T)), T, atol=1e-12)


def test_bad_calib(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="calib.txt not found"):
        read_calib(tmp_path / "calib.txt")
    (tmp_path / "calib.txt").write_text("P0: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(DataError, match="no 'Tr:'"):
        read_calib(tmp_path / "calib.txt")
    (tmp_path / "calib.txt").write_text("Tr: 1 0 0\n")
    with pytest.raises(DataError, match="12 finite"):
        read_calib(tmp_path / "calib.txt")
