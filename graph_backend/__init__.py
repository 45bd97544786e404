"""Pose-graph backend on GTSAM (gtsam + numpy only; never imports sgm_odometry).

Poses are ``T_world_frame`` (4,4) float64; an edge ``T_i_j`` maps points of frame ``j`` into frame ``i``.
Pose3 sigmas are rotation first ``[rx, ry, rz, tx, ty, tz]``: build them with :func:`pose3_sigmas`.
"""

from graph_backend.errors import GraphBackendError
from graph_backend.g2o import G2oGraph, read_g2o, write_g2o
from graph_backend.noise import (
    DEFAULT_KERNEL_PARAM,
    ROBUST_KERNELS,
    RobustKernel,
    diagonal_noise,
    pose3_sigmas,
    robust_noise,
)
from graph_backend.pose_graph import CHI2_6DOF_999_SQRT, LoopHandle, LoopResidual, PoseGraph

__all__ = [
    "CHI2_6DOF_999_SQRT",
    "DEFAULT_KERNEL_PARAM",
    "G2oGraph",
    "GraphBackendError",
    "LoopHandle",
    "LoopResidual",
    "PoseGraph",
    "ROBUST_KERNELS",
    "RobustKernel",
    "diagonal_noise",
    "pose3_sigmas",
    "read_g2o",
    "robust_noise",
    "write_g2o",
]
