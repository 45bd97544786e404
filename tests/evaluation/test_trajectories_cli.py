"""Association (12/13 columns, TUM, LiDAR frame), bad inputs, and the ``sgm-odometry eval`` command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.cli.app import main
from sgm_odometry.errors import EvaluationError, PoseFileError
from sgm_odometry.evaluation.trajectories import load_pair
from sgm_odometry.io.calib import Calib, write_calib
from sgm_odometry.io.poses import write_times, write_tum
from tests.evaluation.synth import drive, perturb, write_kitti

TR = np.array(
    [[0.0, -1.0, 0.0, 0.02], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27], [0.0, 0.0, 0.0, 1.0]]
)  # velodyne -> camera, like KITTI's Tr


@pytest.fixture
def files(tmp_path: Path) -> dict[str, Path]:
    G = drive(400, seed=1)
    E = perturb(G, seed=2)
    out = {"gt": tmp_path / "gt.txt", "est": tmp_path / "est.txt"}
    write_kitti(out["gt"], G)
    write_kitti(out["est"], E)
    return out


def _one_line_error(capsys, argv: list[str], *needles: str) -> None:  # type: ignore[no-untyped-def]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    for n in needles:
        assert n in err[0], err[0]


def test_13_column_estimate_with_gaps_uses_common_frames(tmp_path: Path, files: dict[str, Path]) -> None:
    G = drive(400, seed=1)
    keep = np.setdiff1d(np.arange(400), [5, 6, 7, 100, 399])
    write_kitti(tmp_path / "gaps.txt", G[keep], indices=keep)
    pair = load_pair(files["gt"], tmp_path / "gaps.txt")
    np.testing.assert_array_equal(pair.frame_indices, keep)
    np.testing.assert_allclose(pair.gt_poses, pair.est_poses, atol=1e-9)


def test_13_column_frames_beyond_gt_are_rejected(tmp_path: Path, files: dict[str, Path]) -> None:
    G = drive(410, seed=1)
    idx = np.arange(0, 410, 2)
    write_kitti(tmp_path / "far.txt", G[idx], indices=idx)
    with pytest.raises(EvaluationError, match=r"far\.txt: frame 400 .*not in"):
        load_pair(files["gt"], tmp_path / "far.txt")


def test_lidar_frame_estimate_is_converted_with_tr(tmp_path: Path, files: dict[str, Path]) -> None:
    calib = Calib(T_cam_lidar=TR)
    G = drive(400, seed=1)
    write_kitti(tmp_path / "lidar.txt", calib.lidar_poses_from_camera(G))
    pair = load_pair(files["gt"], tmp_path / "lidar.txt", est_frame="lidar", calib=calib)
    np.testing.assert_allclose(pair.est_poses, pair.gt_poses, atol=1e-9)
    # read as camera frame it is wrong, and without calib it is refused
    wrong = load_pair(files["gt"], tmp_path / "lidar.txt")
    assert np.abs(wrong.est_poses - wrong.gt_poses).max() > 0.1
    with pytest.raises(EvaluationError, match="LiDAR frame but no calib"):
        load_pair(files["gt"], tmp_path / "lidar.txt", est_frame="lidar")


def test_tum_estimate_by_order_and_by_time(tmp_path: Path, files: dict[str, Path]) -> None:
    G = drive(400, seed=1)
    t = np.arange(400) * 0.1 + 0.003
    write_tum(tmp_path / "est.tum", t[50:], G[50:])  # starts at frame 50
    write_times(tmp_path / "times.txt", np.arange(400) * 0.1)
    pair = load_pair(files["gt"], tmp_path / "est.tum", gt_times_path=tmp_path / "times.txt")
    np.testing.assert_array_equal(pair.frame_indices, np.arange(50, 400))
    np.testing.assert_allclose(pair.est_poses, pair.gt_poses, atol=1e-9)
    with pytest.raises(EvaluationError, match="350 poses but .* has 400"):
        load_pair(files["gt"], tmp_path / "est.tum")  # no times: by order, lengths differ


def test_cli_json_keys_and_report(tmp_path: Path, files: dict[str, Path], capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "e.json"
    rep = tmp_path / "rep"
    rc = main(["eval", "--gt", str(files["gt"]), "--est", str(files["est"]), "--est", str(files["gt"]),
               "--align", "sim3", "--json", str(out), "--report-dir", str(rep)])
    assert rc == 0
    data = json.loads(out.read_text())
    assert set(data) == {"est.txt", "gt.txt"}
    e = data["est.txt"]
    for key in ("t_err_pct", "r_err_deg_per_100m", "segments", "ate_m", "rpe_1f_m_mean", "rpe_1f_deg_mean", "per_length"):
        assert key in e
    assert set(e["ate_m"]) == {"none", "se3", "sim3"}
    assert e["ate_selected_m"] == e["ate_m"]["sim3"]
    assert e["ate_m"]["none"] >= e["ate_m"]["se3"] >= e["ate_m"]["sim3"] > 0
    assert data["gt.txt"]["t_err_pct"] == pytest.approx(0.0, abs=1e-6)
    assert e["t_err_pct"] > 0.1
    table = capsys.readouterr().out
    assert "est.txt" in table and "t_err [%]" in table
    for f in ("report.md", "report.json", "trajectory.png", "error_vs_length.png", "error_over_time.png"):
        assert (rep / f).is_file() and (rep / f).stat().st_size > 0, f
    assert "| est.txt |" in (rep / "report.md").read_text()


def test_cli_several_sequences_pool_segments(tmp_path: Path) -> None:
    gt_dir, a_dir = tmp_path / "poses", tmp_path / "ours"
    gt_dir.mkdir()
    a_dir.mkdir()
    for s, (n, sig) in {"00": (500, 0.01), "01": (250, 0.1)}.items():
        G = drive(n, seed=int(s) + 3)
        write_kitti(gt_dir / f"{s}.txt", G)
        write_kitti(a_dir / f"{s}.txt", perturb(G, seed=9, sigma_t=sig))
    out = tmp_path / "m.json"
    assert main(["eval", "--gt-dir", str(gt_dir), "--est-dir", str(a_dir), "--json", str(out)]) == 0
    d = json.loads(out.read_text())["ours"]
    seqs = d["sequences"]
    assert set(seqs) == {"00", "01"}
    n0, n1 = seqs["00"]["segments"], seqs["01"]["segments"]
    assert d["segments"] == n0 + n1
    pooled = (seqs["00"]["t_err_pct"] * n0 + seqs["01"]["t_err_pct"] * n1) / (n0 + n1)
    assert d["t_err_pct"] == pytest.approx(pooled, rel=1e-12)
    assert d["frames"] == 750


def test_bad_inputs_one_line_each(tmp_path: Path, files: dict[str, Path], capsys) -> None:  # type: ignore[no-untyped-def]
    G = drive(400, seed=1)
    gt = str(files["gt"])
    write_kitti(tmp_path / "short.txt", G[:300])
    _one_line_error(capsys, ["eval", "--gt", gt, "--est", str(tmp_path / "short.txt")], "300 poses", "has 400")
    bad = G.copy()
    bad[7, :3, :3] *= 1.5
    write_kitti(tmp_path / "notse3.txt", bad)
    _one_line_error(capsys, ["eval", "--gt", gt, "--est", str(tmp_path / "notse3.txt")], "notse3.txt:8", "not SE(3)")
    lines = (files["est"]).read_text().splitlines()
    lines[3] = " ".join(["nan"] + lines[3].split()[1:])
    (tmp_path / "nan.txt").write_text("\n".join(lines) + "\n")
    _one_line_error(capsys, ["eval", "--gt", gt, "--est", str(tmp_path / "nan.txt")], "nan.txt:4", "NaN")
    (tmp_path / "five.txt").write_text("1 2 3 4 5\n")
    _one_line_error(capsys, ["eval", "--gt", gt, "--est", str(tmp_path / "five.txt")], "unknown trajectory format")
    write_kitti(tmp_path / "gt_small.txt", G[:60])
    _one_line_error(capsys, ["eval", "--gt", str(tmp_path / "gt_small.txt"), "--est", str(tmp_path / "gt_small.txt")],
                    "shorter than 100 m")
    _one_line_error(capsys, ["eval", "--gt", gt, "--est", str(tmp_path / "missing.txt")], "not found")
    _one_line_error(capsys, ["eval"], "nothing to evaluate")
    _one_line_error(capsys, ["eval", "--gt", gt, "--est", str(files["est"]), "--est-frame", "lidar"], "no calib")


def test_short_ok_reports_ate_without_devkit(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    G = drive(60, seed=1)
    write_kitti(tmp_path / "g.txt", G)
    write_kitti(tmp_path / "e.txt", perturb(G, seed=3))
    out = tmp_path / "s.json"
    assert main(["eval", "--gt", str(tmp_path / "g.txt"), "--est", str(tmp_path / "e.txt"), "--short-ok",
                 "--json", str(out)]) == 0
    d = json.loads(out.read_text())["e.txt"]
    assert d["t_err_pct"] is None and d["segments"] == 0 and d["ate_m"]["se3"] > 0
    assert "shorter than 100 m" in d["note"]
    assert "note:" in capsys.readouterr().out


def test_lidar_estimate_through_cli_with_calib(tmp_path: Path, files: dict[str, Path]) -> None:
    calib = Calib(T_cam_lidar=TR, projections={"P0": np.eye(3, 4)})
    write_calib(tmp_path / "calib.txt", calib)
    G = drive(400, seed=1)
    write_kitti(tmp_path / "lidar.txt", calib.lidar_poses_from_camera(G))
    out = tmp_path / "l.json"
    assert main(["eval", "--gt", str(files["gt"]), "--est", str(tmp_path / "lidar.txt"), "--calib",
                 str(tmp_path / "calib.txt"), "--est-frame", "lidar", "--json", str(out)]) == 0
    d = json.loads(out.read_text())["lidar.txt"]
    assert d["t_err_pct"] == pytest.approx(0.0, abs=1e-6) and d["ate_m"]["none"] < 1e-6


def test_pose_file_error_is_the_io_error(tmp_path: Path, files: dict[str, Path]) -> None:
    (tmp_path / "x.txt").write_text("1 2 3\n")
    with pytest.raises(PoseFileError):
        load_pair(files["gt"], tmp_path / "x.txt")
