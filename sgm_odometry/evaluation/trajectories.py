"""Bring an estimate and its ground truth onto common frames and a common sensor frame.

GT files (KITTI ``poses/XX.txt``) hold camera-frame poses ``T_world_cam``. An estimate may hold camera- or
LiDAR-frame poses; LiDAR-frame estimates are converted with the calib's ``Tr`` (``T_cam = Tr @ T_lidar @
inv(Tr)``) so every metric is computed in the camera frame, as the devkit and evo do.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.errors import EvaluationError
from sgm_odometry.geometry.se3 import is_se3
from sgm_odometry.io.calib import Calib
from sgm_odometry.types import PoseFrame, Trajectory

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PosePair:
    """GT and estimate on the same frames, both camera-frame ``T_world_cam`` (N,4,4).

    Attributes:
        gt_poses: (N,4,4) GT poses.
        est_poses: (N,4,4) estimated poses (same sensor frame as GT).
        frame_indices: (N,) int64 frame index of each row.
        timestamps_s: (N,) seconds when known (from the estimate or the GT), else None.
        name: label for messages and reports (usually the estimate's file name).
    """

    gt_poses: NDArray[np.float64]
    est_poses: NDArray[np.float64]
    frame_indices: NDArray[np.int64]
    timestamps_s: NDArray[np.float64] | None
    name: str

    def __len__(self) -> int:
        return int(self.gt_poses.shape[0])


def _check_poses(poses: NDArray[np.float64], what: str) -> None:
    if not np.all(np.isfinite(poses)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(poses), axis=(1, 2)))[0])
        raise EvaluationError(f"{what}: pose {bad} contains NaN or inf; fix or drop that line")
    ok = is_se3(poses, atol=2e-3)
    if not np.all(ok):
        bad = int(np.flatnonzero(~ok)[0])
        raise EvaluationError(f"{what}: pose {bad} is not SE(3) (rotation block not orthonormal with det +1)")


def to_camera_frame(traj: Trajectory, calib: Calib | None, what: str) -> NDArray[np.float64]:
    """(N,4,4) camera-frame poses of ``traj``; LiDAR-frame trajectories need ``calib``."""
    if traj.frame == "camera":
        return traj.poses
    if calib is None:
        raise EvaluationError(
            f"{what}: the estimate is in the LiDAR frame but no calib was given; pass --calib calib.txt "
            "(KITTI odometry calib with 'Tr') or --est-frame camera"
        )
    return calib.camera_poses_from_lidar(traj.poses)


def associate(
    gt: Trajectory,
    est: Trajectory,
    calib: Calib | None = None,
    name: str | None = None,
    max_dt_s: float | None = None,
) -> PosePair:
    """Match estimate rows to GT rows and return both in the camera frame.

    Association:
    - KITTI 12-column GT and estimate: row k is frame k; the lengths must be equal (the devkit rejects
      anything else).
    - 13-column files (index + 12, with gaps), either side: evaluate on the frame indices present in both.
    - ``max_dt_s`` given and both sides carry timestamps (TUM estimate, GT with times.txt): nearest timestamp
      within ``max_dt_s`` (as evo's ``associate_trajectories``).

    Raises EvaluationError (one line) for length mismatches, no common frames, NaN or non-SE(3) poses.
    """
    label = name or Path(est.metadata.get("path", "estimate")).name
    gt_path = gt.metadata.get("path", "GT")
    gt_cam = gt.poses if gt.frame == "camera" else to_camera_frame(gt, calib, f"{gt_path}")
    est_cam = to_camera_frame(est, calib, label)
    _check_poses(gt_cam, gt_path)
    _check_poses(est_cam, label)
    gaps = gt.metadata.get("format") == "kitti13" or est.metadata.get("format") == "kitti13"
    if max_dt_s is not None and gt.timestamps_s is not None and est.timestamps_s is not None:
        gi, ei = _associate_by_time(gt.timestamps_s, est.timestamps_s, max_dt_s)
        if gi.size == 0:
            raise EvaluationError(f"{label}: no timestamp within {max_dt_s} s of a GT timestamp; check the time base")
        ts = gt.timestamps_s[gi]
    elif gaps:
        common, gi, ei = np.intersect1d(gt.frame_indices, est.frame_indices, return_indices=True)
        if common.size == 0:
            raise EvaluationError(f"{label}: no frame index in common with {gt_path}; check the sequence")
        extra = np.setdiff1d(est.frame_indices, gt.frame_indices)
        if extra.size:
            raise EvaluationError(
                f"{label}: frame {int(extra[0])} (and {extra.size - 1} more) not in {gt_path} "
                f"({len(gt)} GT frames); wrong sequence?"
            )
        if common.size < len(est):
            log.info("%s: evaluating %d of %d estimate frames present in GT", label, common.size, len(est))
        ts = None
    else:
        if len(gt) != len(est):
            raise EvaluationError(
                f"{label}: {len(est)} poses but {gt_path} has {len(gt)}; 12-column KITTI files need one line per "
                "frame (write 13-column 'index + 12' lines for a subset)"
            )
        gi = ei = np.arange(len(gt))
        ts = est.timestamps_s if est.timestamps_s is not None else gt.timestamps_s
    return PosePair(
        gt_poses=gt_cam[gi],
        est_poses=est_cam[ei],
        frame_indices=gt.frame_indices[gi].astype(np.int64),
        timestamps_s=None if ts is None else np.asarray(ts, dtype=np.float64),
        name=label,
    )


def _associate_by_time(
    t_gt: NDArray[np.float64], t_est: NDArray[np.float64], max_dt_s: float
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Nearest-timestamp association, one-to-one in estimate order; returns (gt_idx, est_idx)."""
    order = np.argsort(t_gt)
    tg = t_gt[order]
    pos = np.clip(np.searchsorted(tg, t_est), 1, len(tg) - 1) if len(tg) > 1 else np.zeros(len(t_est), dtype=int)
    left = np.maximum(pos - 1, 0)
    choose = np.where(np.abs(tg[left] - t_est) <= np.abs(tg[pos] - t_est), left, pos)
    ok = np.abs(tg[choose] - t_est) <= max_dt_s
    gi = order[choose[ok]]
    ei = np.flatnonzero(ok)
    gi, first = np.unique(gi, return_index=True)  # drop duplicates (keep first estimate)
    return gi.astype(np.int64), ei[first].astype(np.int64)


def load_pair(
    gt_path: Path | str,
    est_path: Path | str,
    est_frame: PoseFrame = "camera",
    calib: Calib | None = None,
    gt_times_path: Path | str | None = None,
    max_dt_s: float = 0.01,
) -> PosePair:
    """Read a GT file (camera frame) and an estimate (KITTI 12/13 columns or TUM) and associate them.

    A TUM estimate is associated by timestamp when ``gt_times_path`` (KITTI ``times.txt``) is given,
    otherwise by file order like a 12-column file.
    """
    from sgm_odometry.io.poses import read_times, read_trajectory

    gt = read_trajectory(gt_path, frame="camera")
    if gt_times_path is not None:
        times = read_times(gt_times_path)
        if times.shape[0] != len(gt):
            raise EvaluationError(f"{gt_times_path}: {times.shape[0]} timestamps but {gt_path} has {len(gt)} poses")
        gt = Trajectory(gt.poses, gt.frame_indices, times, gt.frame, gt.metadata)
    est = read_trajectory(est_path, frame=est_frame)
    use_time = gt_times_path is not None and est.metadata.get("format") == "tum"
    return associate(gt, est, calib=calib, name=Path(est_path).name, max_dt_s=max_dt_s if use_time else None)
