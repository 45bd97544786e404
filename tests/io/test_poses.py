from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.errors import PoseFileError
from sgm_odometry.io.poses import (
    read_kitti_poses,
    read_times,
    read_trajectory,
    read_tum,
    rotation_to_quat_xyzw,
    quat_xyzw_to_rotation,
    write_kitti_poses,
    write_tum,
)
from tests.real_data import KITTI_META, require_real


def _random_poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = quat_xyzw_to_rotation(q)
    T[:, :3, 3] = rng.normal(scale=100, size=(n, 3))
    return T


def test_kitti12_roundtrip_exact(tmp_path: Path) -> None:
    T = _random_poses(20)
    write_kitti_poses(tmp_path / "p.txt", T)
    traj = read_kitti_poses(tmp_path / "p.txt")
    assert traj.frame == "camera"
    np.testing.assert_array_equal(traj.frame_indices, np.arange(20))
    np.testing.assert_array_equal(traj.poses, T)  # 17 significant digits: bit exact


def test_kitti13_with_gaps(tmp_path: Path) -> None:
    T = _random_poses(3)
    write_kitti_poses(tmp_path / "p.txt", T, frame_indices=np.array([0, 52, 4501]))
    traj = read_kitti_poses(tmp_path / "p.txt", frame="lidar")
    np.testing.assert_array_equal(traj.frame_indices, [0, 52, 4501])
    assert traj.frame == "lidar"
    np.testing.assert_allclose(traj.poses, T, atol=1e-12)


def test_quaternion_roundtrip_and_sign() -> None:
    R = _random_poses(200, seed=3)[:, :3, :3]
    q = rotation_to_quat_xyzw(R)
    assert np.all(q[:, 3] >= 0)
    np.testing.assert_allclose(quat_xyzw_to_rotation(q), R, atol=1e-12)
    # 180-degree rotations (w = 0) are the numerically hard case for trace-based formulas
    Rz = np.diag([-1.0, -1.0, 1.0])[None]
    np.testing.assert_allclose(quat_xyzw_to_rotation(rotation_to_quat_xyzw(Rz)), Rz, atol=1e-12)


def test_tum_roundtrip(tmp_path: Path) -> None:
    T = _random_poses(10)
    ts = np.linspace(0, 1, 10)
    write_tum(tmp_path / "t.tum", ts, T)
    traj = read_tum(tmp_path / "t.tum")
    np.testing.assert_allclose(traj.poses, T, atol=1e-12)
    np.testing.assert_array_equal(traj.timestamps_s, ts)
    assert read_trajectory(tmp_path / "t.tum").metadata["format"] == "tum"


def test_real_kitti00_roundtrip_via_tum(tmp_path: Path) -> None:
    """KITTI -> TUM -> KITTI of the real seq-00 GT.

    Translations come back exactly. The file's rotation blocks are printed with 9 decimals and are off
    orthonormal by up to ~2e-7; a quaternion stores the nearest rotation, so rotations come back equal to the
    SVD-orthonormalised input to 1e-9 (and to the raw text within its own rounding, 3e-7).
    """
    require_real()
    gt = read_kitti_poses(KITTI_META / "poses" / "00.txt")
    assert len(gt) == 4541
    write_tum(tmp_path / "00.tum", np.arange(len(gt)) * 0.1, gt.poses)
    write_kitti_poses(tmp_path / "00.txt", read_tum(tmp_path / "00.tum").poses)
    back = read_kitti_poses(tmp_path / "00.txt")
    np.testing.assert_allclose(back.poses[:, :3, 3], gt.poses[:, :3, 3], atol=1e-9, rtol=0)
    U, _, Vt = np.linalg.svd(gt.poses[:, :3, :3])
    np.testing.assert_allclose(back.poses[:, :3, :3], U @ Vt, atol=1e-9, rtol=0)
    assert np.abs(back.poses - gt.poses).max() < 3e-7
    # a second round trip is lossless against the first
    write_tum(tmp_path / "b.tum", np.arange(len(gt)) * 0.1, back.poses)
    np.testing.assert_allclose(read_tum(tmp_path / "b.tum").poses, back.poses, atol=1e-12, rtol=0)


@pytest.mark.parametrize(
    "text, needle",
    [
        ("1 0 0 0 0 1 0 0 0 0 1\n", ":1: 11 columns"),
        ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n", ":2: 11 columns, expected 12"),
        ("1 0 0 0 0 1 0 0 0 0 1 nan\n", "NaN"),
        ("1 0 0 0 0 1 0 0 0 0 1 x\n", "non-numeric"),
        ("2 0 0 0 0 1 0 0 0 0 1 0\n", "not a rotation"),
        ("", "empty"),
        ("5 1 0 0 0 0 1 0 0 0 0 1 0\n3 1 0 0 0 0 1 0 0 0 0 1 0\n", "increase"),
    ],
)
def test_bad_pose_files(tmp_path: Path, text: str, needle: str) -> None:
    p = tmp_path / "bad.txt"
    p.write_text(text)
    with pytest.raises(PoseFileError, match=needle) as info:
        read_kitti_poses(p)
    assert str(p) in str(info.value) and "\n" not in str(info.value)


def test_unknown_format_and_missing(tmp_path: Path) -> None:
    p = tmp_path / "x.txt"
    p.write_text("1 2 3\n")
    with pytest.raises(PoseFileError, match="unknown trajectory format"):
        read_trajectory(p)
    with pytest.raises(PoseFileError, match="not found"):
        read_trajectory(tmp_path / "missing.txt")


def test_times(tmp_path: Path) -> None:
    p = tmp_path / "times.txt"
    p.write_text("0.000000e+00\n1.036224e-01\n")
    np.testing.assert_allclose(read_times(p), [0.0, 0.1036224])
    p.write_text("0.0 1.0\n")
    with pytest.raises(PoseFileError, match=":1:"):
        read_times(p)
