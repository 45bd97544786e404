"""How predictable a trajectory is for a constant-velocity motion model (what KISS-ICP predicts with).

For consecutive relative motions ``D_k = inv(T_{k-1}) @ T_k`` the model predicts ``D_k = D_{k-1}``; its error
is ``E_k = inv(D_{k-1}) @ D_k``. The rotation error per axis of the LiDAR (vehicle) frame (x forward: roll,
y left: pitch, z up: yaw) and the translation error are what KISS-ICP's adaptive threshold grows with, and
what a simulated route's body motion has to match for odometry timings on it to mean something.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.geometry.se3 import relative_poses, se3_inverse


@dataclass(frozen=True)
class MotionStatistics:
    """Medians over the frames where the vehicle moves (``min_step_m`` per frame or more).

    Attributes:
        frames: frames the medians are over.
        cv_roll_deg, cv_pitch_deg, cv_yaw_deg: median |rotation error| of the constant-velocity prediction
            about the LiDAR x / y / z axis [deg per frame].
        cv_translation_m: median translation error of that prediction [m per frame].
        rate_roll_deg, rate_pitch_deg, rate_yaw_deg: median |rotation| per frame about each axis [deg].
        step_m: median distance travelled per frame [m].
    """

    frames: int
    cv_roll_deg: float
    cv_pitch_deg: float
    cv_yaw_deg: float
    cv_translation_m: float
    rate_roll_deg: float
    rate_pitch_deg: float
    rate_yaw_deg: float
    step_m: float

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.__dict__.items()}


def _rotvec_deg(R: NDArray[np.float64]) -> NDArray[np.float64]:
    from scipy.spatial.transform import Rotation

    return np.degrees(Rotation.from_matrix(R).as_rotvec())


def motion_statistics(T_world_lidar: NDArray[np.float64], min_step_m: float = 0.2) -> MotionStatistics:
    """Constant-velocity predictability of a trajectory.

    Args:
        T_world_lidar: (N, 4, 4) LiDAR poses at the scan rate (N >= 3).
        min_step_m: frames that move less than this (standing still) are left out.

    Raises:
        ValueError: fewer than 3 poses, or no moving frames.
    """
    T = np.asarray(T_world_lidar, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) < 3:
        raise ValueError(f"motion statistics need (N >= 3, 4, 4) poses, got shape {T.shape}")
    D = relative_poses(T)
    E = se3_inverse(D[:-1]) @ D[1:]  # (N-2, 4, 4) constant-velocity errors
    step = np.linalg.norm(D[:, :3, 3], axis=1)
    moving = (step[1:] >= min_step_m) & (step[:-1] >= min_step_m)
    if not moving.any():
        raise ValueError(f"no frame moves {min_step_m} m or more: motion statistics are undefined")
    cv = np.abs(_rotvec_deg(E[:, :3, :3]))[moving]
    rate = np.abs(_rotvec_deg(D[1:, :3, :3]))[moving]
    return MotionStatistics(
        frames=int(moving.sum()),
        cv_roll_deg=float(np.median(cv[:, 0])),
        cv_pitch_deg=float(np.median(cv[:, 1])),
        cv_yaw_deg=float(np.median(cv[:, 2])),
        cv_translation_m=float(np.median(np.linalg.norm(E[:, :3, 3], axis=1)[moving])),
        rate_roll_deg=float(np.median(rate[:, 0])),
        rate_pitch_deg=float(np.median(rate[:, 1])),
        rate_yaw_deg=float(np.median(rate[:, 2])),
        step_m=float(np.median(step[1:][moving])),
    )
