"""KITTI odometry devkit metric (``evaluate_odometry.cpp``), vectorised.

Definition (as in the devkit): cumulative trajectory distances along the **ground truth**; segment lengths
100, 200, ..., 800 m; every 10th frame is a start; the last frame of a segment is the first frame whose
distance is *strictly greater* than ``dist[first] + length``; error pose ``inv(dE) @ dG`` with
``dG = inv(G_first) @ G_last`` and ``dE`` likewise for the estimate; rotation error ``acos(clamp((tr-1)/2))``;
both errors divided by the nominal length. The summary is the plain mean over all segments of all lengths,
pooled across sequences (not a mean of per-sequence means). t_err is reported in %, r_err in deg/100 m.

Precision: the devkit accumulates distances (and computes the per-segment errors) in single precision.
By default we use float64 throughout; ``float32_devkit=True`` mimics the devkit's float arithmetic
(distance accumulation, segment end search, error terms and the final float sums). Measured on KITTI 00
(4541 frames, 3283 segments) with ORB-SLAM2 / S-PTAM trajectories: float64 distances select a different end
frame for 4 of 3283 segments, which moves t_err by 7e-6 and r_err by 8e-5 (relative); the float32 mode
reproduces the devkit to about 1e-6 relative (see tests/evaluation/test_reference_kitti00.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.errors import EvaluationError

DEVKIT_LENGTHS_M: tuple[float, ...] = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
DEVKIT_STEP_FRAMES = 10
_RAD_PER_M_TO_DEG_PER_100M = 180.0 / np.pi * 100.0


@dataclass(frozen=True)
class SegmentErrors:
    """Per-segment devkit errors (S segments), in devkit order (by start frame, then by length).

    Attributes:
        first_frame: (S,) int64 position of the segment start within the evaluated pose arrays.
        last_frame: (S,) int64 position of the segment end.
        length_m: (S,) float64 nominal segment length [m].
        t_err: (S,) float64 translation error / length (a fraction; x100 for %).
        r_err_rad_per_m: (S,) float64 rotation error / length [rad/m].
        speed_m_s: (S,) float64 ``length / (0.1 * (last - first + 1))`` as the devkit (assumes 10 Hz).
    """

    first_frame: NDArray[np.int64]
    last_frame: NDArray[np.int64]
    length_m: NDArray[np.float64]
    t_err: NDArray[np.float64]
    r_err_rad_per_m: NDArray[np.float64]
    speed_m_s: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.first_frame.shape[0])


@dataclass(frozen=True)
class KittiMetric:
    """Devkit summary over a pool of segments.

    Attributes:
        t_err_pct: mean translation error over all segments [%].
        r_err_deg_per_100m: mean rotation error over all segments [deg/100 m].
        segments: number of segments pooled.
        per_length: one dict per length with ``length_m``, ``segments``, ``t_err_pct``, ``r_err_deg_per_100m``
            (NaN where a length has no segment).
    """

    t_err_pct: float
    r_err_deg_per_100m: float
    segments: int
    per_length: list[dict[str, float]]


def trajectory_distances_m(positions_m: NDArray[np.floating], float32_devkit: bool = False) -> NDArray:
    """Cumulative path length along (N,3) positions [m]: (N,), starting at 0.

    ``float32_devkit`` reproduces the devkit's ``vector<float>`` accumulation (float differences, float sqrt,
    sequential float sum) and returns float32.
    """
    p = np.asarray(positions_m, dtype=np.float64)
    if float32_devkit:
        d = (p[:-1] - p[1:]).astype(np.float32)
        step = np.sqrt((d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2])
        out = np.zeros(p.shape[0], dtype=np.float32)
        out[1:] = np.cumsum(step, dtype=np.float32)  # add.accumulate is sequential, like the C++ loop
        return out
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def kitti_segment_errors(
    gt_poses: NDArray[np.float64],
    est_poses: NDArray[np.float64],
    lengths_m: tuple[float, ...] = DEVKIT_LENGTHS_M,
    step_frames: int = DEVKIT_STEP_FRAMES,
    float32_devkit: bool = False,
    frame_indices: NDArray[np.integer] | None = None,
) -> SegmentErrors:
    """Devkit segment errors of an estimate against GT.

    Args:
        gt_poses: (N,4,4) GT poses ``T_world_cam`` (camera frame, as KITTI GT).
        est_poses: (N,4,4) estimated poses in the same sensor frame, row k <-> GT row k.
        lengths_m: nominal segment lengths [m].
        step_frames: start every ``step_frames`` frames (positions in the arrays).
        float32_devkit: mimic the devkit's single-precision arithmetic (see module doc).
        frame_indices: (N,) frame index per row when the rows have gaps (13-column files): segments then start
            at rows whose frame index is a multiple of ``step_frames`` (identical to the devkit without gaps).

    Returns SegmentErrors (possibly empty when the GT path is shorter than every length).
    """
    G = np.asarray(gt_poses, dtype=np.float64)
    E = np.asarray(est_poses, dtype=np.float64)
    if G.shape != E.shape or G.ndim != 3 or G.shape[1:] != (4, 4):
        raise EvaluationError(f"GT and estimate must be equal-length (N,4,4) stacks; got {G.shape} and {E.shape}")
    n = G.shape[0]
    dist = trajectory_distances_m(G[:, :3, 3], float32_devkit=float32_devkit)
    if frame_indices is None:
        starts = np.arange(0, n, step_frames, dtype=np.int64)
    else:
        fi = np.asarray(frame_indices).reshape(-1)
        if fi.shape != (n,):
            raise EvaluationError(f"frame_indices must be ({n},), got {fi.shape}")
        starts = np.flatnonzero(fi % step_frames == 0).astype(np.int64)
    lengths = np.asarray(lengths_m, dtype=np.float32 if float32_devkit else np.float64)
    # target[s, l] = dist[start] + len; last = first index with dist > target (dist is non-decreasing)
    target = dist[starts][:, None] + lengths[None, :]
    last = np.searchsorted(dist, target.ravel(), side="right").reshape(target.shape)
    valid = last < n  # devkit order: outer loop over starts, inner over lengths -> row-major flattening
    first_f = np.broadcast_to(starts[:, None], last.shape)[valid]
    last_f = last[valid]
    len_f = np.broadcast_to(lengths[None, :], last.shape)[valid]
    if first_f.size == 0:
        empty_f = np.zeros(0)
        return SegmentErrors(first_f.astype(np.int64), last_f.astype(np.int64), empty_f, empty_f, empty_f, empty_f)
    # general 4x4 inverses as the devkit (files with 6-9 digits are not exactly orthonormal)
    dG = np.linalg.inv(G[first_f]) @ G[last_f]
    dE = np.linalg.inv(E[first_f]) @ E[last_f]
    err = np.linalg.inv(dE) @ dG
    if float32_devkit:
        diag = np.diagonal(err[:, :3, :3], axis1=1, axis2=2).astype(np.float32)
        tr = (diag[:, 0] + diag[:, 1]) + diag[:, 2]
        d = (0.5 * (tr.astype(np.float64) - 1.0)).astype(np.float32)
        r = np.arccos(np.clip(d, np.float32(-1.0), np.float32(1.0)))
        tv = err[:, :3, 3].astype(np.float32)
        t = np.sqrt((tv[:, 0] * tv[:, 0] + tv[:, 1] * tv[:, 1]) + tv[:, 2] * tv[:, 2])
        r_err = (r / len_f).astype(np.float32).astype(np.float64)
        t_err = (t / len_f).astype(np.float32).astype(np.float64)
        num = (last_f - first_f + 1).astype(np.float32)
        speed = (len_f.astype(np.float64) / (0.1 * num.astype(np.float64))).astype(np.float32).astype(np.float64)
    else:
        tr = np.trace(err[:, :3, :3], axis1=1, axis2=2)
        r = np.arccos(np.clip(0.5 * (tr - 1.0), -1.0, 1.0))
        t = np.linalg.norm(err[:, :3, 3], axis=1)
        r_err = r / len_f
        t_err = t / len_f
        speed = len_f / (0.1 * (last_f - first_f + 1))
    return SegmentErrors(
        first_frame=first_f.astype(np.int64),
        last_frame=last_f.astype(np.int64),
        length_m=len_f.astype(np.float64),
        t_err=np.asarray(t_err, dtype=np.float64),
        r_err_rad_per_m=np.asarray(r_err, dtype=np.float64),
        speed_m_s=np.asarray(speed, dtype=np.float64),
    )


def concat_segments(parts: list[SegmentErrors]) -> SegmentErrors:
    """Pool segment errors of several sequences (in the given order, as the devkit's ``total_err``)."""
    if not parts:
        raise EvaluationError("no sequences to pool")
    return SegmentErrors(
        *(np.concatenate([getattr(p, f) for p in parts]) for f in SegmentErrors.__dataclass_fields__)
    )


def summarize_segments(
    seg: SegmentErrors,
    lengths_m: tuple[float, ...] = DEVKIT_LENGTHS_M,
    float32_devkit: bool = False,
    what: str = "trajectory",
    gt_length_m: float | None = None,
) -> KittiMetric:
    """Mean over all segments (the devkit's ``saveStats``) plus the per-length table.

    Raises EvaluationError when there is no segment: the devkit metric is undefined for a GT path shorter
    than the shortest segment length (100 m). ``what``/``gt_length_m`` only shape that message.
    """
    n = len(seg)
    if n == 0:
        span = f" spans {gt_length_m:.1f} m of GT path;" if gt_length_m is not None else ""
        raise EvaluationError(
            f"{what}:{span} the KITTI devkit metric is undefined for trajectories shorter than "
            f"{min(lengths_m):.0f} m (segment lengths {min(lengths_m):.0f}..{max(lengths_m):.0f} m); "
            "use ATE/RPE for short runs"
        )
    if float32_devkit:
        # saveStats: sequential float sums, float division
        t_sum = np.cumsum(seg.t_err.astype(np.float32), dtype=np.float32)[-1]
        r_sum = np.cumsum(seg.r_err_rad_per_m.astype(np.float32), dtype=np.float32)[-1]
        t_mean = float(t_sum / np.float32(n))
        r_mean = float(r_sum / np.float32(n))
    else:
        t_mean = float(np.mean(seg.t_err))
        r_mean = float(np.mean(seg.r_err_rad_per_m))
    table: list[dict[str, float]] = []
    for length in lengths_m:
        sel = np.abs(seg.length_m - length) < 1.0
        k = int(sel.sum())
        table.append(
            {
                "length_m": float(length),
                "segments": k,
                "t_err_pct": float(np.mean(seg.t_err[sel]) * 100.0) if k else float("nan"),
                "r_err_deg_per_100m": float(np.mean(seg.r_err_rad_per_m[sel]) * _RAD_PER_M_TO_DEG_PER_100M)
                if k
                else float("nan"),
            }
        )
    return KittiMetric(
        t_err_pct=t_mean * 100.0,
        r_err_deg_per_100m=r_mean * _RAD_PER_M_TO_DEG_PER_100M,
        segments=n,
        per_length=table,
    )


def kitti_metric(
    gt_poses: NDArray[np.float64],
    est_poses: NDArray[np.float64],
    float32_devkit: bool = False,
    what: str = "trajectory",
    frame_indices: NDArray[np.integer] | None = None,
) -> KittiMetric:
    """Devkit t_err [%] / r_err [deg/100 m] of one sequence; see :func:`kitti_segment_errors`."""
    seg = kitti_segment_errors(gt_poses, est_poses, float32_devkit=float32_devkit, frame_indices=frame_indices)
    gt_len = float(trajectory_distances_m(np.asarray(gt_poses)[:, :3, 3])[-1]) if len(gt_poses) else 0.0
    return summarize_segments(seg, float32_devkit=float32_devkit, what=what, gt_length_m=gt_len)
