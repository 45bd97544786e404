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


class KissBaseline:
    """Plain KISS-ICP stepped one frame at a time (``KissICP.register_frame`` semantics, same
    ``odometry.kiss_icp`` settings; ``auto`` settings decided for the dataset as in ``run_sequence``).

    Stepping it right after the pipeline's own frame (``bench slam``) times both under the same machine load.
    Scan loading is excluded from the per-frame times; unreadable scans are skipped, as in the pipeline.
    """

    def __init__(self, dataset: Dataset, config: Config) -> None:
        from sgm_odometry.registration.kiss import KissOdometry

        self.dataset = dataset
        config = resolve_for_dataset(config, bool(getattr(dataset, "simulated", False)))
        self._kiss = KissOdometry(config.odometry.kiss_icp)
        self._idx: list[int] = []
        self._poses: list[NDArray[np.float64]] = []
        self._ms: list[float] = []

    def step(self, frame_index: int) -> bool:
        """Register frame ``frame_index``; False when its scan cannot be read (skipped)."""
        try:
            scan = self.dataset.scan(int(frame_index))
        except DataError:
            return False
        t0 = time.perf_counter()
        T = self._kiss.register(scan.points)
        self._kiss.flush()
        self._ms.append((time.perf_counter() - t0) * 1e3)
        self._idx.append(int(frame_index))
        self._poses.append(T)
        return True

    def result(self) -> BaselineResult:
        ms = np.array(self._ms)
        return BaselineResult(
            np.array(self._idx, dtype=np.int64),
            np.stack(self._poses) if self._poses else np.zeros((0, 4, 4)),
            ms,
            float(ms.sum() / 1e3),
        )


def run_kiss_baseline(
    dataset: Dataset,
    config: Config,
    frames: NDArray[np.int64] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> BaselineResult:
    """:class:`KissBaseline` over ``frames`` (default all) in one go."""
    frames = dataset.frame_indices if frames is None else frames
    base = KissBaseline(dataset, config)
    for k, f in enumerate(frames):
        base.step(int(f))
        if progress:
            progress(k + 1, len(frames))
    return base.result()
