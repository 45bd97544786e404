"""Relative pose error (RPE) per frame step and per travelled distance.

The error of a pair (i, j) is ``E_ij = inv(dG_ij) @ dE_ij`` with ``dX_ij = inv(X_i) @ X_j`` (evo's
``relative_se3``); we report its translation norm [m] and geodesic rotation angle [deg] (computed with
atan2 of the skew and symmetric parts, which, unlike the devkit's acos, stays accurate for the small
per-frame angles of files with 6-9 digits). Both are invariant
to a rigid alignment of the estimate, so RPE needs none. ``rpe_frames(delta=1)`` equals evo's
``evo_rpe kitti GT EST --delta 1`` (trans_part / angle_deg).

Per distance: pairs start every ``step_frames`` frames and end at the first frame whose GT path distance is
strictly greater than start + d (the devkit's segment rule), errors in metres and degrees (not normalised).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.errors import EvaluationError
from sgm_odometry.evaluation.kitti_metric import DEVKIT_LENGTHS_M, DEVKIT_STEP_FRAMES, trajectory_distances_m
from sgm_odometry.evaluation.pairs import rotation_angle_robust_rad


@dataclass(frozen=True)
class RpeResult:
    """RPE over a set of pairs (P pairs).

    Attributes:
        first, last: (P,) int64 row positions of the pair ends.
        trans_m: (P,) translation error [m].
        rot_deg: (P,) rotation error [deg].
    """

    first: NDArray[np.int64]
    last: NDArray[np.int64]
    trans_m: NDArray[np.float64]
    rot_deg: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.first.shape[0])

    def stats(self) -> dict[str, float]:
        """``pairs``, ``trans_m_mean``/``_rmse``/``_max`` [m] and ``rot_deg_mean``/``_rmse``/``_max`` [deg]."""
        if len(self) == 0:
            nan = float("nan")
            return {"pairs": 0, "trans_m_mean": nan, "trans_m_rmse": nan, "trans_m_max": nan,
                    "rot_deg_mean": nan, "rot_deg_rmse": nan, "rot_deg_max": nan}
        return {
            "pairs": len(self),
            "trans_m_mean": float(np.mean(self.trans_m)),
            "trans_m_rmse": float(np.sqrt(np.mean(self.trans_m**2))),
            "trans_m_max": float(np.max(self.trans_m)),
            "rot_deg_mean": float(np.mean(self.rot_deg)),
            "rot_deg_rmse": float(np.sqrt(np.mean(self.rot_deg**2))),
            "rot_deg_max": float(np.max(self.rot_deg)),
        }


def _pair_errors(
    G: NDArray[np.float64], E: NDArray[np.float64], i: NDArray[np.int64], j: NDArray[np.int64]
) -> RpeResult:
    dG = np.linalg.inv(G[i]) @ G[j]
    dE = np.linalg.inv(E[i]) @ E[j]
    err = np.linalg.inv(dG) @ dE
    return RpeResult(
        first=i.astype(np.int64),
        last=j.astype(np.int64),
        trans_m=np.linalg.norm(err[:, :3, 3], axis=1),
        rot_deg=np.degrees(rotation_angle_robust_rad(err[:, :3, :3])),
    )


def _check(G: NDArray[np.float64], E: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    G = np.asarray(G, dtype=np.float64)
    E = np.asarray(E, dtype=np.float64)
    if G.shape != E.shape or G.ndim != 3 or G.shape[1:] != (4, 4):
        raise EvaluationError(f"RPE needs equal (N,4,4) pose stacks; got {G.shape} and {E.shape}")
    return G, E


def rpe_frames(gt_poses: NDArray[np.float64], est_poses: NDArray[np.float64], delta: int = 1) -> RpeResult:
    """RPE over all pairs (i, i+delta) of (N,4,4) camera-frame poses (positions in the arrays)."""
    G, E = _check(gt_poses, est_poses)
    if delta < 1:
        raise EvaluationError(f"RPE delta must be >= 1 frame, got {delta}")
    i = np.arange(max(G.shape[0] - delta, 0), dtype=np.int64)
    return _pair_errors(G, E, i, i + delta)


def rpe_distance(
    gt_poses: NDArray[np.float64],
    est_poses: NDArray[np.float64],
    distances_m: tuple[float, ...] = DEVKIT_LENGTHS_M,
    step_frames: int = DEVKIT_STEP_FRAMES,
) -> dict[float, RpeResult]:
    """RPE over pairs that span each GT path distance (devkit segment rule); keyed by distance [m]."""
    G, E = _check(gt_poses, est_poses)
    dist = trajectory_distances_m(G[:, :3, 3])
    starts = np.arange(0, G.shape[0], step_frames, dtype=np.int64)
    out: dict[float, RpeResult] = {}
    for d in distances_m:
        last = np.searchsorted(dist, dist[starts] + d, side="right")
        ok = last < G.shape[0]
        out[float(d)] = _pair_errors(G, E, starts[ok], last[ok].astype(np.int64))
    return out
