from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.cli.app import main
from sgm_odometry.datasets import make_dataset
from sgm_odometry.datasets.kitti import KittiDataset
from sgm_odometry.errors import SimulationError
from sgm_odometry.simulation import LidarSimulator, make_route, write_sequence

from .conftest import FAST


def test_written_sequence_reads_back_like_the_in_memory_dataset(tmp_path: Path) -> None:
    sim = LidarSimulator(make_route("test", frames=2, seed=1), seed=1, settings=FAST)
    write_sequence(sim, tmp_path, "05")
    ds = KittiDataset(tmp_path, "05")
    assert len(ds) == 2 and ds.has_labels
    syn = make_dataset("synthetic", route="test", frames=2, seed=1, sequence="05", config=FAST)
    for i in (0, 1):
        a, b = ds.scan(i), syn.scan(i)
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.semantic_raw, b.semantic_raw)
        np.testing.assert_array_equal(a.instance_id, b.instance_id)
        assert a.timestamp_s == pytest.approx(0.1 * i, abs=1e-6)
    # poses files hold camera-frame poses; the loader's LiDAR poses equal the route's
    np.testing.assert_allclose(ds.gt_poses_lidar(), sim.route.T_world_lidar, atol=1e-9)
    np.testing.assert_allclose(ds.gt_poses_camera(), syn.gt_poses_camera(), atol=1e-12)
    assert (tmp_path / "poses" / "05.txt").read_text() == (tmp_path / "sequences" / "05" / "poses.txt").read_text()
    np.testing.assert_allclose(ds.calib.T_cam_lidar[2, 3], -2.921968648686e-01)
    with pytest.raises(SimulationError, match="already exists"):
        write_sequence(sim, tmp_path, "05")


def test_cli_simulate_and_its_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "sim"
    assert main(["simulate", "--route", "test", "--frames", "1", "--out", str(out), "--sequence", "03"]) == 0
    assert (out / "sequences" / "03" / "velodyne" / "000000.bin").is_file()
    assert (out / "poses" / "03.txt").is_file()
    from sgm_odometry.datasets.kitti import KittiDataset

    ds = KittiDataset(out, "03")
    assert ds.simulated  # the marker that keeps KITTI's scan correction off simulated data
    assert (ds.seq_dir / "simulation.json").read_text().count('"seed": 0') == 1
    capsys.readouterr()
    cases = [
        (["--route", "test", "--frames", "1", "--out", str(out), "--sequence", "03"], "--overwrite"),
        (["--route", "nope", "--frames", "1", "--out", str(out)], "unknown route 'nope'"),
        (["--route", "test", "--frames", "0", "--out", str(out)], "must be positive"),
        (["--route", "test", "--frames", "-3", "--out", str(out)], "must be positive"),
    ]
    afile = tmp_path / "afile"
    afile.write_text("x")
    cases.append((["--route", "test", "--frames", "1", "--out", str(afile)], "is a file"))
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3 four\n")
    cases.append((["--poses", str(bad), "--frames", "1", "--out", str(tmp_path / "o2")], "bad.txt:1"))
    for argv, msg in cases:
        assert main(["simulate", *argv]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert msg in err and len(err.splitlines()) == 1, err
    assert main(["simulate", "--route", "test", "--frames", "1", "--out", str(out), "--sequence", "03", "--overwrite"]) == 0
