"""KITTI velodyne ``.bin`` (N x 4 float32) and SemanticKITTI ``.label`` (N x uint32) files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.errors import DataError

_BIN_RECORD_BYTES = 16  # 4 x float32


def read_bin(path: Path | str) -> NDArray[np.float32]:
    """Read a KITTI velodyne scan: (N, 4) float32 x, y, z [m], intensity, in the LiDAR frame.

    Raises DataError when the file is missing or its size is not a multiple of 16 bytes (truncated or
    not a KITTI scan). Non-finite points are returned as they are; callers decide what to drop.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise DataError(f"{path}: scan file not found") from None
    if size % _BIN_RECORD_BYTES != 0:
        raise DataError(
            f"{path}: size {size} B is not a multiple of 16 (x,y,z,intensity float32): "
            "the file is truncated or not a KITTI .bin scan; re-export or remove it"
        )
    return np.fromfile(path, dtype=np.float32).reshape(-1, 4)


def write_bin(path: Path | str, points: NDArray[np.floating]) -> None:
    """Write (N, 4) points (x, y, z, intensity) as a KITTI float32 ``.bin``."""
    pts = np.ascontiguousarray(points, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise ValueError(f"points must be (N,4), got {pts.shape}")
    pts.tofile(Path(path))


def read_label(path: Path | str, n_points: int | None = None) -> NDArray[np.uint32]:
    """Read a SemanticKITTI ``.label`` file: (N,) uint32 (low 16 bits semantic, high 16 bits instance).

    ``n_points``: when given, the label count must equal it (one label per scan point).
    """
    path = Path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise DataError(f"{path}: label file not found") from None
    if size % 4 != 0:
        raise DataError(f"{path}: size {size} B is not a multiple of 4 (uint32 labels): file is truncated")
    labels = np.fromfile(path, dtype=np.uint32)
    if n_points is not None and labels.shape[0] != n_points:
        raise DataError(
            f"{path}: {labels.shape[0]} labels for a scan of {n_points} points; "
            "labels must come from the same scan (check labels_dir and the frame index)"
        )
    return labels


def write_label(path: Path | str, semantic: NDArray[np.integer], instance: NDArray[np.integer] | None = None) -> None:
    """Write semantic ids (N,) and optional instance ids (N,) as a SemanticKITTI ``.label`` file."""
    sem = np.asarray(semantic).astype(np.uint32) & 0xFFFF
    inst = np.zeros_like(sem) if instance is None else (np.asarray(instance).astype(np.uint32) & 0xFFFF)
    if sem.shape != inst.shape:
        raise ValueError("semantic and instance arrays must have the same shape")
    ((inst << 16) | sem).astype(np.uint32).tofile(Path(path))


def decode_labels(labels: NDArray[np.uint32]) -> tuple[NDArray[np.uint16], NDArray[np.uint16]]:
    """Split raw labels (N,) into (semantic_raw (N,) uint16, instance_id (N,) uint16)."""
    labels = np.asarray(labels, dtype=np.uint32)
    return (labels & 0xFFFF).astype(np.uint16), (labels >> 16).astype(np.uint16)
