"""Simulated vs real data: the simulation marker and the data-dependent KITTI scan correction."""

from pathlib import Path

import numpy as np

from sgm_odometry.baseline import run_kiss_baseline
from sgm_odometry.config import Config, config_from_dict, resolve_for_dataset
from sgm_odometry.datasets.kitti import KittiDataset
from sgm_odometry.io.provenance import SIMULATION_MARKER, read_simulation_marker, write_simulation_marker
from tests.datasets.test_kitti import _mini_copy


def test_marker_roundtrip_and_malformed(tmp_path: Path) -> None:
    assert read_simulation_marker(tmp_path) is None
    write_simulation_marker(tmp_path, {"seed": 3})
    assert read_simulation_marker(tmp_path)["seed"] == 3
    (tmp_path / SIMULATION_MARKER).write_text("{not json")
    assert read_simulation_marker(tmp_path) == {}  # still marks the sequence as simulated


def test_kitti_dataset_simulated_flag(kitti_mini: Path, tmp_path: Path) -> None:
    root = _mini_copy(kitti_mini, tmp_path)
    ds = KittiDataset(root, "00")
    assert ds.simulated is False
    write_simulation_marker(ds.seq_dir, {"seed": 0})
    assert KittiDataset(root, "00").simulated is True


def test_resolve_correct_kitti_scan() -> None:
    cfg = Config()
    assert cfg.odometry.kiss_icp.correct_kitti_scan == "auto"
    assert resolve_for_dataset(cfg, simulated=False).odometry.kiss_icp.correct_kitti_scan is True
    assert resolve_for_dataset(cfg, simulated=True).odometry.kiss_icp.correct_kitti_scan is False
    for explicit in (True, False):
        c = config_from_dict({"odometry": {"kiss_icp": {"correct_kitti_scan": explicit}}})
        for sim in (True, False):
            assert resolve_for_dataset(c, simulated=sim).odometry.kiss_icp.correct_kitti_scan is explicit
    assert cfg.odometry.kiss_icp.correct_kitti_scan == "auto"  # resolving returns a copy


def test_baseline_applies_correction_only_to_real_data(tmp_path: Path) -> None:
    from sgm_odometry.io.provenance import SIMULATION_MARKER
    from sgm_odometry.simulation import LidarSimulator, make_route, write_sequence

    route = make_route("test", None, frames=3, seed=3)
    seq = write_sequence(LidarSimulator(route, seed=3), tmp_path, "00")
    (seq / SIMULATION_MARKER).unlink(missing_ok=True)  # as real KITTI: no marker
    ds = KittiDataset(tmp_path, "00")
    real = run_kiss_baseline(ds, Config()).poses_lidar
    off = run_kiss_baseline(ds, config_from_dict({"odometry": {"kiss_icp": {"correct_kitti_scan": False}}})).poses_lidar
    write_simulation_marker(ds.seq_dir, {"seed": 3})
    sim = run_kiss_baseline(KittiDataset(tmp_path, "00"), Config()).poses_lidar
    assert np.allclose(sim, off)  # simulated: no correction
    assert not np.allclose(real, off, atol=1e-6)  # real KITTI layout: corrected scans give other poses
