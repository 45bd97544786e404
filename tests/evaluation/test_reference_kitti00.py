"""KITTI 00 with ORB-SLAM2 and S-PTAM trajectories against numbers from the reference tools themselves.

Reference numbers (computed outside this repo, tools not vendored):

- Devkit: ``evaluate_odometry.cpp`` (KITTI odometry devkit, copy in yfcube/kitti-devkit-odom ``cpp/``), its
  ``trajectoryDistances``/``lastFrameFromSegmentLength``/``calcSequenceErrors``/``saveStats`` compiled
  unchanged with g++ -O2 (x86-64, float distances) in a small driver: ``driver 00.txt KITTI_00_X.txt``.
  Values are the raw saveStats means (t_err as a fraction, r_err in rad/m) before ``%f`` rounding.
- evo 1.38.1 (PyPI, scratch venv): ``evo_ape kitti 00.txt KITTI_00_X.txt -a`` / ``-as`` (stats.json rmse),
  ``evo_rpe kitti 00.txt KITTI_00_X.txt --delta 1 -r trans_part`` / ``-r angle_deg`` (mean).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.cli.app import main
from sgm_odometry.evaluation.ate import ate_all
from sgm_odometry.evaluation.kitti_metric import kitti_metric
from sgm_odometry.evaluation.rpe import rpe_frames
from sgm_odometry.io.poses import read_trajectory

REAL = (Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real").resolve()
GT = REAL / "mdgat_kitti" / "KITTI" / "poses" / "00.txt"
EST = {m: REAL / "evo" / "test" / "data" / f"KITTI_00_{m}.txt" for m in ("ORB", "SPTAM")}

RAD_PER_M_TO_DEG_PER_100M = 18000.0 / math.pi

# devkit (float arithmetic, as shipped): t_err fraction, r_err rad/m, number of segments
DEVKIT = {"ORB": (0.0069973371, 4.421829e-05, 3283), "SPTAM": (0.0148696555, 9.73420028e-05, 3283)}
# devkit with two "sequences" (00 + ORB, 00 + S-PTAM) in one run: pooled over all 6566 segments
DEVKIT_POOLED = (0.01093351, 7.07801373e-05, 6566)
# evo_ape rmse [m]: -a (SE(3)), -as (Sim(3)), no alignment
EVO_APE = {
    "ORB": {"se3": 1.303449714565045, "sim3": 0.937709073611404, "none": 7.790288882656827},
    "SPTAM": {"se3": 3.7384879075826025, "sim3": 3.635293564338599, "none": 9.224541737237876},
}
# evo_rpe --delta 1 mean: trans_part [m], angle_deg [deg]
EVO_RPE = {"ORB": (0.019301310981393958, 0.059583454923114204), "SPTAM": (0.023406450624852342, 0.24171640511349465)}


@pytest.fixture(scope="module")
def gt_poses() -> np.ndarray:
    if not GT.is_file() or not all(p.is_file() for p in EST.values()):
        pytest.skip(f"real KITTI 00 poses / evo test trajectories not found under {REAL}")
    return read_trajectory(GT).poses


@pytest.mark.real
@pytest.mark.parametrize("method", ["ORB", "SPTAM"])
def test_devkit_metric_matches_devkit(gt_poses: np.ndarray, method: str) -> None:
    est = read_trajectory(EST[method]).poses
    t_ref, r_ref, n_ref = DEVKIT[method]
    for f32, tol in ((False, 2e-4), (True, 2e-6)):
        m = kitti_metric(gt_poses, est, float32_devkit=f32)
        assert m.segments == n_ref
        assert m.t_err_pct / 100.0 == pytest.approx(t_ref, rel=tol), f32
        assert m.r_err_deg_per_100m / RAD_PER_M_TO_DEG_PER_100M == pytest.approx(r_ref, rel=tol), f32


@pytest.mark.real
@pytest.mark.parametrize("method", ["ORB", "SPTAM"])
def test_ate_and_rpe_match_evo(gt_poses: np.ndarray, method: str) -> None:
    est = read_trajectory(EST[method]).poses
    res = ate_all(gt_poses[:, :3, 3], est[:, :3, 3])
    for align, ref in EVO_APE[method].items():
        assert res[align].rmse_m == pytest.approx(ref, rel=1e-4), align
    rpe = rpe_frames(gt_poses, est, 1)
    assert float(np.mean(rpe.trans_m)) == pytest.approx(EVO_RPE[method][0], rel=1e-4)
    assert float(np.mean(rpe.rot_deg)) == pytest.approx(EVO_RPE[method][1], rel=1e-4)


@pytest.mark.real
def test_cli_json_on_kitti00(gt_poses: np.ndarray, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "eval.json"
    rc = main(["eval", "--gt", str(GT), "--est", str(EST["ORB"]), "--est", str(EST["SPTAM"]), "--json", str(out)])
    assert rc == 0
    data = json.loads(out.read_text())
    assert set(data) == {"KITTI_00_ORB.txt", "KITTI_00_SPTAM.txt"}
    orb = data["KITTI_00_ORB.txt"]
    assert orb["t_err_pct"] == pytest.approx(DEVKIT["ORB"][0] * 100, rel=2e-4)
    assert orb["r_err_deg_per_100m"] == pytest.approx(DEVKIT["ORB"][1] * RAD_PER_M_TO_DEG_PER_100M, rel=2e-4)
    assert orb["segments"] == 3283
    assert orb["ate_m"]["se3"] == pytest.approx(EVO_APE["ORB"]["se3"], rel=1e-4)
    assert orb["ate_m"]["sim3"] == pytest.approx(EVO_APE["ORB"]["sim3"], rel=1e-4)
    assert orb["rpe_1f_m_mean"] == pytest.approx(EVO_RPE["ORB"][0], rel=1e-4)
    assert len(orb["per_length"]) == 8
    assert "KITTI_00_SPTAM.txt" in capsys.readouterr().out


@pytest.mark.real
def test_pooled_over_sequences_matches_devkit(gt_poses: np.ndarray, tmp_path: Path) -> None:
    gt_dir, est_dir = tmp_path / "poses", tmp_path / "mix"
    gt_dir.mkdir()
    est_dir.mkdir()
    for seq, method in (("00", "ORB"), ("01", "SPTAM")):
        (gt_dir / f"{seq}.txt").symlink_to(GT)
        (est_dir / f"{seq}.txt").symlink_to(EST[method])
    out = tmp_path / "pooled.json"
    assert main(["eval", "--gt-dir", str(gt_dir), "--est-dir", str(est_dir), "--json", str(out)]) == 0
    d = json.loads(out.read_text())["mix"]
    t_ref, r_ref, n_ref = DEVKIT_POOLED
    assert d["segments"] == n_ref
    assert d["t_err_pct"] / 100.0 == pytest.approx(t_ref, rel=2e-4)
    assert d["r_err_deg_per_100m"] / RAD_PER_M_TO_DEG_PER_100M == pytest.approx(r_ref, rel=2e-4)
    # a mean of the two per-sequence means would also be right here (equal segment counts): check the pooling
    # weights with the per-sequence entries instead
    s = d["sequences"]
    assert s["00"]["t_err_pct"] == pytest.approx(DEVKIT["ORB"][0] * 100, rel=2e-4)
    assert s["01"]["t_err_pct"] == pytest.approx(DEVKIT["SPTAM"][0] * 100, rel=2e-4)
