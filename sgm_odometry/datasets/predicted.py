"""A Dataset wrapper whose scans carry labels predicted by the built-in segmenter (``data.labels: predicted``).

Any Dataset (KITTI layout, simulated) is wrapped; ``scan(i)`` loads the base scan and replaces its labels by
the segmenter's prediction (raw SemanticKITTI ids, instance ids 0), so the rest of the pipeline maps them
through the label map exactly like ground-truth files. Poses, calibration and timestamps pass through.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.datasets.base import Dataset
from sgm_odometry.io.calib import Calib
from sgm_odometry.types import Scan

log = logging.getLogger(__name__)


class LabelPredictor(Protocol):
    """What the wrapper needs of a segmenter: (N, 4) points -> (N,) uint32 SemanticKITTI labels."""

    def predict(self, points: NDArray[np.floating]) -> NDArray[np.uint32]: ...


class PredictedLabelsDataset:
    """``base`` with every scan's labels replaced by ``segmenter.predict(points)``.

    Args:
        base: the wrapped dataset (its own labels, if any, are ignored).
        segmenter: a loaded segmenter (``sgm_odometry.segmentation.make_segmenter(config)``; built by the caller,
            since datasets sit below segmentation in the layering).
    """

    def __init__(self, base: Dataset, segmenter: LabelPredictor) -> None:
        self.base = base
        self.segmenter = segmenter
        self.sequence = base.sequence
        #: seconds spent in the segmenter per scan, in call order
        self.predict_seconds: list[float] = []

    @property
    def frame_indices(self) -> NDArray[np.int64]:
        return self.base.frame_indices

    @property
    def calib(self) -> Calib:
        return self.base.calib

    @property
    def simulated(self) -> bool:
        """Whether the wrapped sequence is simulated (see ``KittiDataset.simulated``)."""
        return bool(getattr(self.base, "simulated", False))

    @property
    def has_labels(self) -> bool:
        """Every scan gets predicted labels."""
        return True

    def scan(self, frame_index: int) -> Scan:
        import time

        s = self.base.scan(frame_index)
        t0 = time.perf_counter()
        labels = np.asarray(self.segmenter.predict(s.points), dtype=np.uint32)
        self.predict_seconds.append(time.perf_counter() - t0)
        return replace(s, semantic_raw=(labels & 0xFFFF).astype(np.uint16),
                       instance_id=np.zeros(labels.shape[0], dtype=np.uint16))

    def gt_poses_lidar(self) -> NDArray[np.float64] | None:
        return self.base.gt_poses_lidar()

    def timestamps_s(self) -> NDArray[np.float64] | None:
        return self.base.timestamps_s()

    def __len__(self) -> int:
        return len(self.base)

    def __iter__(self) -> Iterator[Scan]:
        for i in self.frame_indices:
            yield self.scan(int(i))

    def __getattr__(self, name: str) -> Any:
        # anything else the base offers (gt_poses_camera, gt_trajectory_camera, root, ...) passes through
        if name == "base":
            raise AttributeError(name)
        return getattr(self.base, name)

