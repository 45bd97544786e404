"""The Dataset protocol every data source implements (KITTI layout on disk, simulated in memory)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.io.calib import Calib
from sgm_odometry.types import Scan


@runtime_checkable
class Dataset(Protocol):
    """A sequence of LiDAR scans addressed by frame index (the KITTI file stem).

    ``frame_indices`` lists the frames present, in increasing order; a sequence may be sparse (only some
    frames on disk). ``scan(i)`` loads frame ``i`` lazily and raises DataError when it is not present.
    """

    sequence: str

    @property
    def frame_indices(self) -> NDArray[np.int64]:
        """(F,) int64 indices of the frames present, increasing."""
        ...

    @property
    def calib(self) -> Calib: ...

    def scan(self, frame_index: int) -> Scan:
        """Load one frame."""
        ...

    def gt_poses_lidar(self) -> NDArray[np.float64] | None:
        """(P,4,4) ground-truth ``T_world_lidar`` for every line of the pose file (P >= max frame + 1), or None."""
        ...

    def timestamps_s(self) -> NDArray[np.float64] | None:
        """(P,) timestamps [s] per frame index, or None."""
        ...

    def __len__(self) -> int: ...

    def __iter__(self) -> Iterator[Scan]: ...
