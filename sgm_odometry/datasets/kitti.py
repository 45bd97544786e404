"""KITTI Odometry / SemanticKITTI loader for ``<root>/sequences/XX/{velodyne,labels,calib.txt,times.txt,poses.txt}``
and ``<root>/poses/XX.txt``.

Scans are read lazily, one file per call. GT poses are read once (a few hundred KB) and served in the LiDAR
frame, ``T_world_lidar = inv(Tr) @ T_world_cam @ Tr``, with the camera-frame poses available too.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.errors import DataError
from sgm_odometry.io.calib import Calib, read_calib
from sgm_odometry.io.pointcloud import decode_labels, read_bin, read_label
from sgm_odometry.io.poses import read_kitti_poses, read_times
from sgm_odometry.io.provenance import read_simulation_marker
from sgm_odometry.types import Scan, Trajectory

log = logging.getLogger(__name__)


def _frame_files(directory: Path, suffix: str) -> dict[int, Path]:
    out: dict[int, Path] = {}
    if not directory.is_dir():
        return out
    for p in directory.iterdir():
        if p.suffix == suffix and p.stem.isdigit():
            out[int(p.stem)] = p
    return out


class KittiDataset:
    """One KITTI-layout sequence.

    Args:
        root: dataset root holding ``sequences/`` (and optionally ``poses/``).
        sequence: sequence name, e.g. ``"07"``.
        labels_dir: directory of ``NNNNNN.label`` files to use instead of ``sequences/XX/labels`` (predictions
            from any segmenter, in SemanticKITTI format).
        require_labels: raise DataError from :meth:`scan` when a frame has no label file.
        load_labels: set False to ignore labels entirely (points only).
    """

    def __init__(
        self,
        root: Path | str,
        sequence: str,
        labels_dir: Path | str | None = None,
        require_labels: bool = False,
        load_labels: bool = True,
    ) -> None:
        self.root = Path(root)
        self.sequence = str(sequence)
        self.seq_dir = self.root / "sequences" / self.sequence
        if not self.seq_dir.is_dir():
            raise DataError(
                f"{self.seq_dir}: sequence directory does not exist; expected <root>/sequences/{self.sequence}/velodyne/*.bin"
            )
        self._scans = _frame_files(self.seq_dir / "velodyne", ".bin")
        if not self._scans:
            raise DataError(f"{self.seq_dir / 'velodyne'}: no NNNNNN.bin scans found")
        self._indices = np.array(sorted(self._scans), dtype=np.int64)
        self.labels_dir = Path(labels_dir) if labels_dir is not None else self.seq_dir / "labels"
        self._labels = _frame_files(self.labels_dir, ".label") if load_labels else {}
        self.require_labels = require_labels
        self._calib = read_calib(self.seq_dir / "calib.txt")
        self._gt_cam: Trajectory | None = self._read_gt()
        times_path = self.seq_dir / "times.txt"
        self._times = read_times(times_path) if times_path.is_file() else None
        self._simulation = read_simulation_marker(self.seq_dir)

    # -- metadata -----------------------------------------------------------------------------------

    def _pose_path(self) -> Path | None:
        for p in (self.root / "poses" / f"{self.sequence}.txt", self.seq_dir / "poses.txt"):
            if p.is_file():
                return p
        return None

    def _read_gt(self) -> Trajectory | None:
        path = self._pose_path()
        if path is None:
            return None
        traj = read_kitti_poses(path, frame="camera")
        last = int(self._indices[-1])
        if traj.frame_indices.shape[0] and traj.metadata.get("format") == "kitti12" and len(traj) <= last:
            raise DataError(
                f"{path}: {len(traj)} pose lines but scans go up to frame {last}; the pose file belongs to another sequence"
            )
        return traj

    @property
    def frame_indices(self) -> NDArray[np.int64]:
        return self._indices

    @property
    def calib(self) -> Calib:
        return self._calib

    @property
    def simulated(self) -> bool:
        """Whether the sequence was written by the simulator (``sequences/XX/simulation.json`` exists)."""
        return self._simulation is not None

    @property
    def has_labels(self) -> bool:
        return bool(self._labels)

    def gt_trajectory_camera(self) -> Trajectory | None:
        """GT ``T_world_cam`` as in the pose file (camera frame), or None when there is no pose file."""
        return self._gt_cam

    def gt_poses_camera(self) -> NDArray[np.float64] | None:
        """(P,4,4) GT camera-frame poses, one per pose-file line (12-column files: indexed by frame)."""
        return None if self._gt_cam is None else self._gt_cam.poses

    def gt_poses_lidar(self) -> NDArray[np.float64] | None:
        """(P,4,4) GT LiDAR-frame poses ``inv(Tr) @ T_cam @ Tr``, one per pose-file line."""
        if self._gt_cam is None:
            return None
        return self._calib.lidar_poses_from_camera(self._gt_cam.poses)

    def gt_pose_lidar(self, frame_index: int) -> NDArray[np.float64]:
        """(4,4) GT ``T_world_lidar`` of one frame; DataError when there is no pose for it."""
        poses = self.gt_poses_lidar()
        assert self._gt_cam is not None or poses is None
        if poses is None or self._gt_cam is None:
            raise DataError(f"{self.seq_dir}: no ground-truth poses (poses/{self.sequence}.txt or poses.txt)")
        hit = np.flatnonzero(self._gt_cam.frame_indices == frame_index)
        if hit.size == 0:
            raise DataError(f"{self._pose_path()}: no pose for frame {frame_index}")
        return poses[int(hit[0])]

    def timestamps_s(self) -> NDArray[np.float64] | None:
        return self._times

    # -- frames -------------------------------------------------------------------------------------

    def __len__(self) -> int:
        return int(self._indices.shape[0])

    def __contains__(self, frame_index: object) -> bool:
        return frame_index in self._scans

    def scan_path(self, frame_index: int) -> Path:
        try:
            return self._scans[int(frame_index)]
        except KeyError:
            present = f"{self._indices[0]}..{self._indices[-1]}" if len(self) > 1 else str(self._indices[0])
            raise DataError(
                f"{self.seq_dir / 'velodyne'}: frame {int(frame_index):06d} is not present "
                f"({len(self)} frames present, indices {present})"
            ) from None

    def scan(self, frame_index: int) -> Scan:
        """Load frame ``frame_index``: points, labels (when present) and timestamp.

        Non-finite points are dropped together with their labels; the count is logged and kept on the Scan.
        """
        path = self.scan_path(frame_index)
        points = read_bin(path)
        # one reduction over the whole array first (~20x cheaper than the per-row mask on a clean scan)
        finite = None if np.isfinite(points).all() else np.all(np.isfinite(points), axis=1)
        n_bad = 0 if finite is None else int(points.shape[0] - np.count_nonzero(finite))
        semantic = instance = None
        label_path = self._labels.get(int(frame_index))
        if label_path is not None:
            raw = read_label(label_path, n_points=points.shape[0])
            semantic, instance = decode_labels(raw)
        elif self.require_labels:
            raise DataError(
                f"{self.labels_dir / f'{int(frame_index):06d}.label'}: labels missing; supply SemanticKITTI labels "
                "(sequences/XX/labels), predictions via labels_dir, or use the built-in segmenter (labels: predicted)"
            )
        if n_bad:
            log.warning("%s: dropped %d non-finite points", path, n_bad)
            points = points[finite]
            if semantic is not None and instance is not None:
                semantic, instance = semantic[finite], instance[finite]
        t = None
        if self._times is not None and int(frame_index) < self._times.shape[0]:
            t = float(self._times[int(frame_index)])
        return Scan(
            frame_index=int(frame_index),
            points=points,
            semantic_raw=semantic,
            instance_id=instance,
            timestamp_s=t,
            n_nonfinite_dropped=n_bad,
        )

    def __iter__(self) -> Iterator[Scan]:
        for i in self._indices:
            yield self.scan(int(i))
