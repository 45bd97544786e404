"""Frozen data types passed between stages. Shapes are documented per field.

Frames: points are in the LiDAR (velodyne) frame of their own scan unless a name says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

PoseFrame = Literal["camera", "lidar"]


@dataclass(frozen=True)
class Scan:
    """One LiDAR scan.

    Attributes:
        frame_index: index of the frame in its sequence (the file stem, ``000123`` -> 123).
        points: (N, 4) float32 x, y, z [m], intensity [0..1] in the LiDAR frame; non-finite rows removed.
        semantic_raw: (N,) uint16 raw SemanticKITTI ids (low 16 bits of the label), or None without labels.
        instance_id: (N,) uint16 SemanticKITTI instance ids (high 16 bits), or None without labels.
        timestamp_s: time of the scan in seconds from the sequence start (times.txt), or None.
        n_nonfinite_dropped: number of NaN/inf points removed while loading.
    """

    frame_index: int
    points: NDArray[np.float32]
    semantic_raw: NDArray[np.uint16] | None = None
    instance_id: NDArray[np.uint16] | None = None
    timestamp_s: float | None = None
    n_nonfinite_dropped: int = 0

    @property
    def xyz(self) -> NDArray[np.float32]:
        """(N, 3) point coordinates [m] in the LiDAR frame."""
        return self.points[:, :3]

    @property
    def has_labels(self) -> bool:
        return self.semantic_raw is not None

    def __len__(self) -> int:
        return int(self.points.shape[0])


@dataclass(frozen=True)
class Trajectory:
    """A sequence of poses ``T_world_frame`` of one sensor frame (evo's PoseTrajectory3D, in spirit).

    Attributes:
        poses: (N, 4, 4) float64 poses ``T_world_frame``.
        frame_indices: (N,) int64 frame index per pose (KITTI 12-column files: 0..N-1).
        timestamps_s: (N,) float64 seconds, or None when unknown.
        frame: which sensor frame the poses describe: ``camera`` (KITTI GT convention) or ``lidar``.
    """

    poses: NDArray[np.float64]
    frame_indices: NDArray[np.int64]
    timestamps_s: NDArray[np.float64] | None = None
    frame: PoseFrame = "camera"
    metadata: dict[str, str] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if self.poses.ndim != 3 or self.poses.shape[1:] != (4, 4):
            raise ValueError(f"poses must be (N,4,4), got {self.poses.shape}")
        if self.frame_indices.shape != (self.poses.shape[0],):
            raise ValueError("frame_indices must have one entry per pose")
        if self.timestamps_s is not None and self.timestamps_s.shape != (self.poses.shape[0],):
            raise ValueError("timestamps_s must have one entry per pose")

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    @property
    def positions_m(self) -> NDArray[np.float64]:
        """(N, 3) positions of the frame origin in the world frame [m]."""
        return self.poses[:, :3, 3]
