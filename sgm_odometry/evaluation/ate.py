"""Absolute trajectory error (ATE): RMSE of positions after none / SE(3) / Sim(3) Umeyama alignment.

Matches evo's ``evo_ape kitti GT EST`` (translation part; ``-a`` = SE(3), ``-as`` = Sim(3)): the estimate is
aligned onto the GT with Umeyama on all positions, and the error per frame is the Euclidean distance of the
positions [m].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.errors import EvaluationError
from sgm_odometry.geometry.umeyama import DegenerateAlignmentError, align_poses, apply_alignment, kabsch_umeyama

Alignment = Literal["none", "se3", "sim3"]
ALIGNMENTS: tuple[Alignment, ...] = ("none", "se3", "sim3")


@dataclass(frozen=True)
class AteResult:
    """ATE of one estimate under one alignment.

    Attributes:
        align: ``none``, ``se3`` or ``sim3``.
        rmse_m, mean_m, median_m, max_m: statistics of the per-frame position errors [m].
        errors_m: (N,) per-frame position error [m].
        T_gt_est: (4,4) rigid part of the alignment (identity for ``none``); positions map ``s*R@p+t``.
        scale: Sim(3) scale (1 otherwise).
    """

    align: Alignment
    rmse_m: float
    mean_m: float
    median_m: float
    max_m: float
    errors_m: NDArray[np.float64]
    T_gt_est: NDArray[np.float64]
    scale: float

    def aligned(self, est_poses: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N,4,4) estimate poses with this alignment applied (for plots)."""
        return align_poses(self.T_gt_est, self.scale, est_poses)


def ate(
    gt_positions_m: NDArray[np.float64], est_positions_m: NDArray[np.float64], align: Alignment = "se3"
) -> AteResult:
    """ATE of (N,3) estimated positions against (N,3) GT positions [m] (same frame, row k <-> row k)."""
    g = np.asarray(gt_positions_m, dtype=np.float64)
    e = np.asarray(est_positions_m, dtype=np.float64)
    if g.shape != e.shape or g.ndim != 2 or g.shape[1] != 3:
        raise EvaluationError(f"ATE needs equal (N,3) position arrays; got {g.shape} and {e.shape}")
    if align not in ALIGNMENTS:
        raise EvaluationError(f"unknown alignment {align!r}; use none, se3 or sim3")
    if align == "none":
        T, s = np.eye(4), 1.0
    else:
        try:
            T, s = kabsch_umeyama(e, g, with_scale=(align == "sim3"))
        except DegenerateAlignmentError as err:
            raise EvaluationError(f"ATE {align} alignment impossible: {err}") from None
    err_m = np.linalg.norm(apply_alignment(T, s, e) - g, axis=1)
    return AteResult(
        align=align,
        rmse_m=float(np.sqrt(np.mean(err_m**2))),
        mean_m=float(np.mean(err_m)),
        median_m=float(np.median(err_m)),
        max_m=float(np.max(err_m)),
        errors_m=err_m,
        T_gt_est=T,
        scale=float(s),
    )


def ate_all(gt_positions_m: NDArray[np.float64], est_positions_m: NDArray[np.float64]) -> dict[str, AteResult]:
    """ATE under every alignment, keyed ``none`` / ``se3`` / ``sim3``."""
    return {a: ate(gt_positions_m, est_positions_m, a) for a in ALIGNMENTS}
