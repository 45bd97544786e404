"""The logging protocol the SLAM pipeline talks to, and a logger that does nothing.

The pipeline never imports rerun: it is handed a :class:`FrameLogger` (a :class:`~sgm_odometry.viz.RerunLogger`
when a recording is wanted, :class:`NullLogger` for ``--no-rerun``) and calls its verbs once per event.

Frames and units (``T_a_b`` maps points from frame b to frame a):

* ``T_world_lidar`` (4, 4) float64: pose of the LiDAR in the world (odometry) frame; positions in metres.
* ``points_xyz``, ``centroids_m``: in the LiDAR frame of their own scan (as in :class:`~sgm_odometry.types.Scan`
  and :class:`~sgm_odometry.types.Instances`).
* anything named ``*_world``: already in the world frame.

Class ids: ``semantic_raw`` are raw SemanticKITTI ids (the low 16 bits of a ``.label``, e.g. 10 car, 252
moving-car), exactly as :attr:`Scan.semantic_raw <sgm_odometry.types.Scan.semantic_raw>` holds them;
instance classes are given as indices into ``class_names`` (train-class names, as in
:class:`~sgm_odometry.types.Instances`). A logger decides how to show them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

LogLevel = str  # "INFO", "WARN", "ERROR", "DEBUG"


@runtime_checkable
class FrameLogger(Protocol):
    """What the pipeline reports while it runs. Every ``frame_index`` is the scan's index in its sequence."""

    def log_frame(
        self,
        frame_index: int,
        T_world_lidar: NDArray[np.float64],
        points_xyz: NDArray[np.floating],
        semantic_raw: NDArray[np.integer] | None = None,
        timestamp_s: float | None = None,
    ) -> None:
        """One processed scan: its odometry pose (4, 4) and its points (N, 3) [m] in the LiDAR frame.

        ``semantic_raw`` (N,) raw SemanticKITTI ids or None (no labels). Also extends the odometry trajectory,
        so do not call :meth:`log_odometry_pose` for the same frame.
        """
        ...

    def log_odometry_pose(
        self, frame_index: int, T_world_lidar: NDArray[np.float64], timestamp_s: float | None = None
    ) -> None:
        """The odometry pose (4, 4) of a frame whose scan is not logged (the trajectory still grows)."""
        ...

    def log_instances(
        self,
        frame_index: int,
        centroids_m: NDArray[np.floating],
        class_ids: NDArray[np.integer],
        class_names: tuple[str, ...],
        edges: NDArray[np.integer] | None = None,
        extents_m: NDArray[np.floating] | None = None,
    ) -> None:
        """The frame's instances: centroids (M, 3) [m] in the LiDAR frame, class indices (M,) into
        ``class_names``, optional graph edges (E, 2) node indices and axis-aligned box sizes (M, 3) [m]."""
        ...

    def log_matches(
        self,
        frame_index: int,
        src_centroids_world: NDArray[np.floating],
        dst_centroids_world: NDArray[np.floating],
        scores: NDArray[np.floating] | None = None,
    ) -> None:
        """The frame's instance matches as L segments: (L, 3) source and (L, 3) target centroids [m] in the
        world frame, optional (L,) scores in [0, 1]. L = 0 clears the previous frame's matches."""
        ...

    def log_optimized_trajectory(self, frame_index: int, poses_world_lidar: NDArray[np.float64]) -> None:
        """The whole optimised trajectory (N, 4, 4) ``T_world_lidar`` after a back-end update.

        It replaces the previous one, so call it after an update that changed it (an accepted loop, the final
        batch optimisation), not every frame.
        """
        ...

    def log_reference_trajectory(self, poses_world_lidar: NDArray[np.float64], name: str = "ground_truth") -> None:
        """A reference trajectory (N, 4, 4) ``T_world_lidar`` known up front (e.g. GT), logged once, static."""
        ...

    def log_loop(
        self,
        frame_index: int,
        i: int,
        j: int,
        accepted: bool,
        reason: str,
        p_i_world: NDArray[np.floating],
        p_j_world: NDArray[np.floating],
    ) -> None:
        """A loop-closure decision between frames ``i`` and ``j`` made while processing ``frame_index``:
        accepted or rejected with a one-line ``reason``; ``p_i_world``, ``p_j_world`` (3,) [m] are the two
        frames' positions in the world frame (the edge drawn)."""
        ...

    def log_scalars(self, frame_index: int, values: Mapping[str, float]) -> None:
        """Per-frame figures, e.g. ``{"instances": 23, "matches": 17, "total_ms": 41.2}``. Names ending in
        ``_ms`` or ``_s`` are times; the others are counts or ratios; ``/`` groups names (``time/icp_ms``).
        Non-finite values are skipped."""
        ...

    def log_event(self, frame_index: int, message: str, level: LogLevel = "INFO") -> None:
        """A one-line event for the text log (e.g. a switch to the KISS-ICP fallback and why)."""
        ...

    def close(self) -> None:
        """Finish the recording (idempotent). Later calls to the verbs are ignored."""
        ...


class NullLogger:
    """A :class:`FrameLogger` that records nothing (``--no-rerun``); it never imports rerun."""

    def log_frame(
        self,
        frame_index: int,
        T_world_lidar: NDArray[np.float64],
        points_xyz: NDArray[np.floating],
        semantic_raw: NDArray[np.integer] | None = None,
        timestamp_s: float | None = None,
    ) -> None:
        return None

    def log_odometry_pose(
        self, frame_index: int, T_world_lidar: NDArray[np.float64], timestamp_s: float | None = None
    ) -> None:
        return None

    def log_instances(
        self,
        frame_index: int,
        centroids_m: NDArray[np.floating],
        class_ids: NDArray[np.integer],
        class_names: tuple[str, ...],
        edges: NDArray[np.integer] | None = None,
        extents_m: NDArray[np.floating] | None = None,
    ) -> None:
        return None

    def log_matches(
        self,
        frame_index: int,
        src_centroids_world: NDArray[np.floating],
        dst_centroids_world: NDArray[np.floating],
        scores: NDArray[np.floating] | None = None,
    ) -> None:
        return None

    def log_optimized_trajectory(self, frame_index: int, poses_world_lidar: NDArray[np.float64]) -> None:
        return None

    def log_reference_trajectory(self, poses_world_lidar: NDArray[np.float64], name: str = "ground_truth") -> None:
        return None

    def log_loop(
        self,
        frame_index: int,
        i: int,
        j: int,
        accepted: bool,
        reason: str,
        p_i_world: NDArray[np.floating],
        p_j_world: NDArray[np.floating],
    ) -> None:
        return None

    def log_scalars(self, frame_index: int, values: Mapping[str, float]) -> None:
        return None

    def log_event(self, frame_index: int, message: str, level: LogLevel = "INFO") -> None:
        return None

    def close(self) -> None:
        return None

    def __enter__(self) -> NullLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
