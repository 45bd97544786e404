"""Figures of a SLAM run next to the KISS-ICP baseline: what ``run``/``demo``/``bench slam`` report.

All poses here are LiDAR-frame ``T_world_lidar``; they are converted to the camera frame with the
sequence's calib before the devkit metric, so the figures equal what the KITTI devkit / evo give on the
run's ``*_kitti.txt`` files.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.evaluation.evaluate import MethodEvaluation, evaluate_method, method_summary
from sgm_odometry.evaluation.loops import loop_metrics, loop_table_from_records, revisit_runs
from sgm_odometry.evaluation.trajectories import PosePair
from sgm_odometry.io.calib import Calib


def _method(name: str, gt_cam: NDArray[np.float64], est_cam: NDArray[np.float64], idx: NDArray[np.int64]) -> MethodEvaluation:
    pair = PosePair(gt_poses=gt_cam, est_poses=est_cam, frame_indices=idx, timestamps_s=None, name=name)
    return evaluate_method(name, [("", pair)], align="se3", short_ok=True)


def _figures(m: MethodEvaluation) -> dict[str, Any]:
    s = method_summary(m)
    return {
        "t_err_pct": s.get("t_err_pct"),
        "r_err_deg_per_100m": s.get("r_err_deg_per_100m"),
        "ate_se3_m": s["ate_m"]["se3"],
        "ate_none_m": s["ate_m"]["none"],
        "rpe_1f_m_mean": s.get("rpe_1f_m_mean"),
    }


def slam_figures(
    gt_poses_lidar: NDArray[np.float64],
    calib: Calib,
    frame_indices: NDArray[np.int64],
    odometry_lidar: NDArray[np.float64],
    optimised_lidar: NDArray[np.float64] | None,
    loop_records: list[Any] | None = None,
    baseline: tuple[NDArray[np.int64], NDArray[np.float64]] | None = None,
    plot_dir: Path | None = None,
) -> dict[str, Any]:
    """Accuracy figures vs GT (``gt_poses_lidar`` indexed by frame index).

    Returns ``t_err_pct``/``r_err_deg_per_100m`` of the odometry (front end, no loop closure),
    ``ate_se3_m`` of the final (optimised if available) trajectory, ``ate_se3_m_odometry``, loop figures
    (``loops_accepted``, ``loops_false``, ``revisits``, ``revisits_closed``, precision) and, with a baseline,
    the same accuracy figures under ``kiss_icp``. Writes trajectory/error plots to ``plot_dir`` if given.
    """
    idx = np.asarray(frame_indices, dtype=np.int64)
    gt_cam = calib.camera_poses_from_lidar(gt_poses_lidar[idx])
    odo = _method("sgm-odometry (odometry)", gt_cam, calib.camera_poses_from_lidar(odometry_lidar), idx)
    methods = [odo]
    out: dict[str, Any] = {}
    f_odo = _figures(odo)
    out.update({k: f_odo[k] for k in ("t_err_pct", "r_err_deg_per_100m")})
    out["ate_se3_m_odometry"] = f_odo["ate_se3_m"]
    out["ate_se3_m"] = f_odo["ate_se3_m"]
    if optimised_lidar is not None and len(optimised_lidar) == len(idx):
        opt = _method("sgm-odometry (loop closure)", gt_cam, calib.camera_poses_from_lidar(optimised_lidar), idx)
        methods.append(opt)
        f_opt = _figures(opt)
        out["ate_se3_m"] = f_opt["ate_se3_m"]
        out["t_err_pct_optimised"] = f_opt["t_err_pct"]
    if baseline is not None and len(baseline[0]) > 1:
        b_idx = np.asarray(baseline[0], dtype=np.int64)
        kiss = _method("KISS-ICP", calib.camera_poses_from_lidar(gt_poses_lidar[b_idx]),
                       calib.camera_poses_from_lidar(baseline[1]), b_idx)
        methods.append(kiss)
        out["kiss_icp"] = _figures(kiss)
    # loops: GT truth of accepted loops and revisit coverage
    _, runs = revisit_runs(gt_poses_lidar[idx][:, :3, 3])
    out["revisits"] = len(runs)
    out["revisits_closed"] = 0
    out["loops_accepted"] = 0
    out["loops_false"] = 0
    if loop_records:
        lm = loop_metrics(gt_poses_lidar[idx], loop_table_from_records(loop_records), frame_indices=idx)
        out["loops_accepted"] = int(lm["accepted"])
        out["loops_false"] = int(lm["accepted_false"])
        out["loops_precision"] = lm["precision"]
        out["loop_pose_rr"] = lm["loop_pose_rr"]
        out["revisits"] = int(lm["revisits"]) if lm["revisits"] else len(runs)
        out["revisits_closed"] = int(lm["revisits_closed"])
    if plot_dir is not None:
        from sgm_odometry.evaluation.plots import write_plots

        out["plots"] = [str(p) for p in write_plots(methods, plot_dir)]
    return out
