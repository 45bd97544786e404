"""The KISS-ICP baseline on the same data in the same run (what our figures are compared against)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.config import Config, resolve_for_dataset
from sgm_odometry.datasets.base import Dataset
from sgm_odometry.errors import DataError


@dataclass(frozen=True)
class BaselineResult:
    """KISS-ICP poses (F,4,4) ``T_world_lidar`` (world = first scan) for frames (F,), per-frame times (F,) [ms]."""

    frame_indices: NDArray[np.int64]
    poses_lidar: NDArray[np.float64]
    per_frame_ms: NDArray[np.float64]
    wall_s: float

    @property
    def fps(self) -> float:
        return float(len(self.frame_indices) / self.wall_s) if self.wall_s > 0 else 0.0


def run_kiss_baseline(
    dataset: Dataset,
    config: Config,
    frames: NDArray[np.int64] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> BaselineResult:
    """Plain KISS-ICP (``KissICP.register_frame`` semantics, same ``odometry.kiss_icp`` settings) over ``frames``.

    Scan loading is excluded from the per-frame times; unreadable scans are skipped, as in the pipeline.
    ``auto`` settings are decided for the dataset as in ``run_sequence``.
    """
    from sgm_odometry.registration.kiss import KissOdometry

    config = resolve_for_dataset(config, bool(getattr(dataset, "simulated", False)))

    frames = dataset.frame_indices if frames is None else frames
    kiss = KissOdometry(config.odometry.kiss_icp)
    out_idx: list[int] = []
    poses: list[NDArray[np.float64]] = []
    times: list[float] = []
    t_wall = 0.0
    for k, f in enumerate(frames):
        try:
            scan = dataset.scan(int(f))
        except DataError:
            continue
        t0 = time.perf_counter()
        T = kiss.register(scan.points)
        kiss.flush()
        dt = time.perf_counter() - t0
        t_wall += dt
        times.append(dt * 1e3)
        out_idx.append(int(f))
        poses.append(T)
        if progress:
            progress(k + 1, len(frames))
    return BaselineResult(
        np.array(out_idx, dtype=np.int64),
        np.stack(poses) if poses else np.zeros((0, 4, 4)),
        np.array(times),
        t_wall,
    )
