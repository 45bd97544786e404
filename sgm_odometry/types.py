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


@dataclass(frozen=True)
class Instances:
    """Semantic instances of one scan (paper §III-A: I_i = {o_i, s_i, p_i}). M instances, C classes, K points.

    Attributes:
        centroids_m: (M, 3) float64 instance centroids o_i [m] in the scan's LiDAR frame (by default the mean over
            occupied voxels of each voxel's mean point, ``semantics.centroid_voxel_m``; else the mean of the points).
        class_ids: (M,) int64 index into ``class_names`` (the configured instance classes).
        class_names: (C,) names of the instance classes, in config order; one-hot s_i has C entries.
        point_counts: (M,) int64 number of scan points in each instance.
        extents_m: (M, 3) float64 axis-aligned bounding-box size [m] (x, y, z) in the LiDAR frame.
        fps_points_m: (M, K, 3) float32 K points per instance by farthest point sampling p_i [m], LiDAR frame
            (absolute coordinates; instances with fewer than K points repeat points).
        gt_instance_ids: (M,) int64 majority SemanticKITTI instance id of the member points, -1 where the
            labels carry none (stuff classes, or predicted labels).
        frame_index: the scan's frame index.
    """

    centroids_m: NDArray[np.float64]
    class_ids: NDArray[np.int64]
    class_names: tuple[str, ...]
    point_counts: NDArray[np.int64]
    extents_m: NDArray[np.float64]
    fps_points_m: NDArray[np.float32]
    gt_instance_ids: NDArray[np.int64]
    frame_index: int = -1

    def __len__(self) -> int:
        return int(self.centroids_m.shape[0])

    @property
    def one_hot(self) -> NDArray[np.float32]:
        """(M, C) float32 one-hot class vectors s_i."""
        out = np.zeros((len(self), len(self.class_names)), dtype=np.float32)
        out[np.arange(len(self)), self.class_ids] = 1.0
        return out

    @staticmethod
    def empty(class_names: tuple[str, ...], fps_points: int, frame_index: int = -1) -> "Instances":
        """A valid instance set with M = 0 (callers fall back to point registration)."""
        return Instances(
            centroids_m=np.zeros((0, 3)),
            class_ids=np.zeros(0, dtype=np.int64),
            class_names=class_names,
            point_counts=np.zeros(0, dtype=np.int64),
            extents_m=np.zeros((0, 3)),
            fps_points_m=np.zeros((0, fps_points, 3), dtype=np.float32),
            gt_instance_ids=np.zeros(0, dtype=np.int64),
            frame_index=frame_index,
        )


@dataclass(frozen=True)
class InstanceGraph:
    """kNN semantic adjacency graph over instance centroids (paper §III-B). M nodes, k neighbours each.

    Attributes:
        neighbors: (M, k) int64 indices of each node's k nearest other nodes (k = min(k_cfg, M - 1)),
            nearest first.
        edges: (E, 2) int64 undirected edge list (i < j), the union of the kNN relations, for drawing.
    """

    neighbors: NDArray[np.int64]
    edges: NDArray[np.int64]

    @property
    def k(self) -> int:
        return int(self.neighbors.shape[1]) if self.neighbors.ndim == 2 else 0


@dataclass(frozen=True)
class Matches:
    """Instance correspondences between a source scan X (M instances) and a target scan Y (N instances).

    Attributes:
        pairs: (L, 2) int64 rows (i in X, j in Y).
        scores: (L,) float64 assignment probability P_ij (1.0 for ground truth).
        unmatched_x: (M - L,) int64 indices of X assigned to the dustbin.
        unmatched_y: (N - L,) int64 indices of Y assigned to the dustbin.
    """

    pairs: NDArray[np.int64]
    scores: NDArray[np.float64]
    unmatched_x: NDArray[np.int64]
    unmatched_y: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.pairs.shape[0])
