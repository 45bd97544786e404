from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.errors import PoseFileError, SimulationError
from sgm_odometry.io.poses import read_kitti_poses, write_kitti_poses
from sgm_odometry.simulation import HDL64E, builtin_route, make_route, route_from_pose_file, truncate
from sgm_odometry.simulation.sensor import ray_grid

REAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real"


def test_ray_grid_is_hdl64e_ring_major() -> None:
    s = HDL64E()
    dirs, blocked, ring = ray_grid(s)
    assert s.n_rings == 64 and s.n_columns == 2011
    assert dirs.shape == (64 * 2011, 3)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0, atol=1e-6)
    el = np.degrees(np.arcsin(dirs[:, 2])).reshape(64, -1)
    assert np.all(np.diff(el[:, 0]) < 0)  # ring 0 on top, descending
    assert 2.0 < el[0, 0] < 3.0 and -24.9 < el[-1, 0] < -23.0
    # non-uniform: the lower block is spaced wider than the upper one (0.50 vs 0.34 deg)
    gaps = -np.diff(el[:, 0])
    assert gaps[32:].mean() > 1.3 * gaps[:31].mean()
    # each ring starts facing forward with increasing azimuth
    az = np.degrees(np.arctan2(dirs[:2011, 1], dirs[:2011, 0]))
    assert abs(az[0]) < 1e-6 and 0.17 < az[1] < 0.19
    # the ego vehicle hides rays of low rings only
    b = blocked.reshape(64, -1)
    assert not b[:40].any() and b[-1].sum() > 200
    assert ring[0] == 0 and ring[-1] == 63


def test_elevation_table_matches_a_real_scan() -> None:
    from sgm_odometry.io.pointcloud import read_bin

    path = REAL / "segnet4d" / "demo_data" / "velodyne" / "000000.bin"
    if not path.is_file():
        pytest.skip(f"real KITTI data not found at {REAL} (needs ../shared/data/real beside the repo)")
    p = read_bin(path)
    az = np.arctan2(p[:, 1], p[:, 0])
    starts = np.flatnonzero((az[:-1] < 0) & (az[1:] >= 0) & (np.diff(az) < np.pi / 2)) + 1
    ring = np.zeros(len(p), int)
    ring[starts] = 1
    ring = np.cumsum(ring)
    assert ring.max() == 63
    el = np.degrees(np.arctan2(p[:, 2], np.linalg.norm(p[:, :2], axis=1)))
    med = np.array([np.median(el[ring == k]) for k in range(64)])
    assert np.max(np.abs(med - np.array(HDL64E().elevations_deg))) < 0.25


def _heading(T: np.ndarray) -> np.ndarray:
    return np.arctan2(T[:, 1, 0], T[:, 0, 0])


def test_demo_route_is_closed_with_both_kinds_of_revisit() -> None:
    r = builtin_route("demo")
    p = r.T_world_lidar[:, :3, 3]
    length = np.linalg.norm(np.diff(p, axis=0), axis=1).sum()
    assert 1000 < length < 2000
    assert np.linalg.norm(p[-1] - p[0]) < 10.0
    # revisits: frames > 60 s apart within 5 m; headings either agree or are opposite
    idx = np.arange(0, len(r), 5)
    d = np.linalg.norm(p[idx, None, :2] - p[None, idx, :2], axis=-1)
    dt = np.abs(idx[:, None] - idx[None, :]) * 0.1
    i, j = np.nonzero((d < 5.0) & (dt > 60.0))
    dh = np.abs(np.angle(np.exp(1j * (_heading(r.T_world_lidar[idx[i]]) - _heading(r.T_world_lidar[idx[j]])))))
    assert np.any(dh < np.radians(20)) and np.any(dh > np.radians(160))
    # 10 Hz at car speeds, valid rotations
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert 0.2 < step.min() and step.max() < 1.2
    R = r.T_world_lidar[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)


def test_route_errors() -> None:
    with pytest.raises(SimulationError, match="unknown route 'nope'"):
        make_route("nope")
    with pytest.raises(SimulationError, match="positive"):
        truncate(builtin_route("test"), 0)
    with pytest.raises(SimulationError, match="has"):
        make_route("test", frames=10_000)


def test_pose_file_route_round_trips_camera_poses(tmp_path: Path) -> None:
    cam = builtin_route("test").camera_poses()[:7]
    f = tmp_path / "07.txt"
    write_kitti_poses(f, cam)
    r = route_from_pose_file(f)
    assert len(r) == 7
    np.testing.assert_allclose(r.camera_poses(), cam, atol=1e-9)
    np.testing.assert_allclose(r.T_world_lidar, builtin_route("test").T_world_lidar[:7], atol=1e-9)
    bad = tmp_path / "bad.txt"
    bad.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0\n")
    with pytest.raises(PoseFileError, match=":2:"):
        route_from_pose_file(bad)
    assert read_kitti_poses(f).poses.shape == (7, 4, 4)


def test_body_oscillation_has_the_asked_std_and_is_smooth() -> None:
    from sgm_odometry.simulation.routes import body_oscillation

    x = body_oscillation(20_000, np.random.default_rng(3), std_deg=0.2)
    assert np.degrees(x.std()) == pytest.approx(0.2, rel=0.05)
    # smooth: a second difference is much smaller than for white noise of the same std (sqrt(6) x std)
    assert np.degrees(np.abs(np.diff(x, 2)).std()) < 0.25 * np.sqrt(6) * 0.2
    assert body_oscillation(0, np.random.default_rng(0), 0.2).shape == (0,)


def test_demo_route_motion_is_as_predictable_as_kittis() -> None:
    """KISS-ICP's threshold grows with the constant-velocity error: the built-in route's must be in KITTI's range."""
    from sgm_odometry.evaluation.motion import motion_statistics
    from sgm_odometry.io.poses import read_kitti_poses
    from sgm_odometry.simulation.routes import kitti00_calib
    from tests.real_data import KITTI_META, require_real

    require_real()
    calib = kitti00_calib()
    kitti = [motion_statistics(calib.lidar_poses_from_camera(read_kitti_poses(KITTI_META / "poses" / f"{s:02d}.txt").poses))
             for s in (0, 5, 7, 8)]
    sim = motion_statistics(builtin_route("demo").T_world_lidar)
    for key in ("cv_roll_deg", "cv_pitch_deg", "cv_yaw_deg", "cv_translation_m"):
        lo, hi = min(getattr(k, key) for k in kitti), max(getattr(k, key) for k in kitti)
        assert 0.8 * lo <= getattr(sim, key) <= 1.2 * hi, key
