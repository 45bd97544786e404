"""Pure-numpy geometry: SE(3) operations on (4,4) and (N,4,4) arrays."""

from sgm_odometry.geometry.se3 import (
    is_se3,
    se3_inverse,
    se3_from_rt,
    rotation_angle_rad,
    relative_poses,
    transform_points,
)

__all__ = [
    "is_se3",
    "se3_inverse",
    "se3_from_rt",
    "rotation_angle_rad",
    "relative_poses",
    "transform_points",
]
