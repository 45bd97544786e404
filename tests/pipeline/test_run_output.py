from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.errors import RunError
from sgm_odometry.io.calib import read_calib
from sgm_odometry.io.poses import read_kitti_poses, read_tum
from sgm_odometry.run_output import RunWriter, make_run_dir, read_resume_state


def _pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


def test_run_dir_timestamped_latest_and_refusal(tmp_path: Path) -> None:
    d = make_run_dir(None, tmp_path)
    assert d.parent == tmp_path and (tmp_path / "latest").resolve() == d.resolve()
    (d / "config.yaml").write_text("{}\n")
    with pytest.raises(RunError, match="--resume"):
        make_run_dir(d, tmp_path)
    assert make_run_dir(d, tmp_path, resume=True) == d
    assert make_run_dir(None, tmp_path, resume=True) == d.resolve()
    with pytest.raises(RunError, match="nothing to resume"):
        make_run_dir(tmp_path / "new", tmp_path, resume=True)
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(RunError, match="not a directory"):
        make_run_dir(f, tmp_path)


def test_incremental_writes_and_resume(kitti_mini: Path, tmp_path: Path) -> None:
    calib = read_calib(kitti_mini / "sequences/07/calib.txt")
    d = make_run_dir(tmp_path / "run", tmp_path)
    (d / "config.yaml").write_text("{}\n")
    w = RunWriter(d, calib, indexed=False)
    for k in range(3):
        w.write_frame(k, _pose(k), {"path": "kiss_icp", "reason": "warmup", "timestamp_s": 0.1 * k, "t_total_ms": 5.0})
    # "interrupted": nothing closed, yet files are valid and complete for the frames written
    lidar = read_kitti_poses(d / "odometry_lidar_kitti.txt", frame="lidar")
    assert len(lidar) == 3 and lidar.poses[2, 0, 3] == 2.0
    cam = read_kitti_poses(d / "odometry_kitti.txt")
    np.testing.assert_allclose(calib.lidar_poses_from_camera(cam.poses), lidar.poses, atol=1e-9)
    # a half-written last line of stats (crash mid-write) must not break resume
    with (d / "odometry_lidar_kitti.txt").open("a") as fh:
        fh.write("1 0 0 3 0 1 0 0 0 0 1 0\n")  # pose of frame 3 written, its stats row not
    state = read_resume_state(d)
    np.testing.assert_array_equal(state.frame_indices, [0, 1, 2])
    w2 = RunWriter(d, calib, indexed=False, resume=state)
    w2.write_frame(3, _pose(3.5), {"path": "deepsgm", "reason": "", "timestamp_s": 0.3, "t_total_ms": 6.0})
    w2.write_optimised(np.arange(4), np.stack([_pose(k) for k in range(4)]))
    w2.close()
    lidar = read_kitti_poses(d / "odometry_lidar_kitti.txt", frame="lidar")
    assert len(lidar) == 4 and lidar.poses[3, 0, 3] == 3.5
    tum = read_tum(d / "odometry_tum.txt")
    np.testing.assert_allclose(tum.timestamps_s, [0.0, 0.1, 0.2, 0.3])
    assert len(read_kitti_poses(d / "poses_kitti.txt")) == 4
    assert (d / "stats.csv").read_text().count("\n") == 5


def test_indexed_output_for_sparse_frames(kitti_mini: Path, tmp_path: Path) -> None:
    calib = read_calib(kitti_mini / "sequences/07/calib.txt")
    w = RunWriter(tmp_path, calib, indexed=True)
    w.write_frame(52, _pose(0), {"t_total_ms": 1.0})
    w.write_frame(4501, _pose(1), {"t_total_ms": 1.0})
    w.close()
    traj = read_kitti_poses(tmp_path / "odometry_lidar_kitti.txt", frame="lidar")
    np.testing.assert_array_equal(traj.frame_indices, [52, 4501])
    np.testing.assert_array_equal(read_resume_state(tmp_path).frame_indices, [52, 4501])
