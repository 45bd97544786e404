"""KITTI odometry ``calib.txt``: projection matrices P0..P3 and ``Tr`` (velodyne -> camera 0)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.errors import DataError


@dataclass(frozen=True)
class Calib:
    """Sequence calibration.

    Attributes:
        T_cam_lidar: (4, 4) ``Tr``: maps LiDAR points into the left camera frame (``p_cam = Tr @ p_lidar``).
            Its rotation block is projected onto SO(3): KITTI prints ``Tr`` with ~7 significant digits, which
            leaves it ~1e-7 off orthonormal and would put a 0.02 deg floor under every rotation error against
            converted GT. The projection moves entries by < 1e-6.
        projections: the other entries (``P0``..``P3``) as (3, 4) arrays, by name.
    """

    T_cam_lidar: NDArray[np.float64]
    projections: dict[str, NDArray[np.float64]] = field(default_factory=dict)

    def lidar_poses_from_camera(self, T_world_cam: NDArray[np.float64]) -> NDArray[np.float64]:
        """Camera-frame poses (N,4,4) -> LiDAR-frame poses ``inv(Tr) @ T_cam @ Tr`` (N,4,4)."""
        Tr = self.T_cam_lidar
        return np.linalg.inv(Tr) @ T_world_cam @ Tr

    def camera_poses_from_lidar(self, T_world_lidar: NDArray[np.float64]) -> NDArray[np.float64]:
        """LiDAR-frame poses (N,4,4) -> camera-frame poses ``Tr @ T_lidar @ inv(Tr)`` (N,4,4)."""
        Tr = self.T_cam_lidar
        return Tr @ T_world_lidar @ np.linalg.inv(Tr)


def _parse_floats(path: Path, line_no: int, text: str) -> NDArray[np.float64]:
    try:
        return np.array([float(v) for v in text.split()], dtype=np.float64)
    except ValueError:
        raise DataError(f"{path}:{line_no}: non-numeric value in calib entry") from None


def read_calib(path: Path | str) -> Calib:
    """Read a KITTI odometry calib file. Raises DataError when missing or when ``Tr`` is absent/malformed."""
    path = Path(path)
    if not path.is_file():
        raise DataError(
            f"{path}: calib.txt not found; copy the KITTI odometry calibration of this sequence "
            "(data_odometry_calib: sequences/XX/calib.txt) next to velodyne/"
        )
    entries: dict[str, NDArray[np.float64]] = {}
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        if ":" not in line:
            raise DataError(f"{path}:{line_no}: expected 'KEY: v1 v2 ...', got {line[:40]!r}")
        key, values = line.split(":", 1)
        entries[key.strip()] = _parse_floats(path, line_no, values)
    tr = entries.pop("Tr", None)
    if tr is None:
        raise DataError(f"{path}: no 'Tr:' entry (velodyne -> camera transform); use the odometry calib.txt")
    if tr.size != 12 or not np.all(np.isfinite(tr)):
        raise DataError(f"{path}: 'Tr' must hold 12 finite numbers (3x4 row-major), got {tr.size}")
    T = np.eye(4)
    T[:3, :4] = tr.reshape(3, 4)
    U, sv, Vt = np.linalg.svd(T[:3, :3])
    if np.abs(sv - 1.0).max() > 1e-3 or np.linalg.det(U @ Vt) < 0:
        raise DataError(f"{path}: 'Tr' rotation block is not a rotation (singular values {sv.round(4).tolist()})")
    T[:3, :3] = U @ Vt
    projections = {k: v.reshape(3, 4) for k, v in entries.items() if v.size == 12}
    return Calib(T_cam_lidar=T, projections=projections)


def write_calib(path: Path | str, calib: Calib) -> None:
    """Write a KITTI-style calib.txt (P entries first, then Tr)."""
    lines = []
    for name, P in calib.projections.items():
        lines.append(f"{name}: " + " ".join(f"{v:.12e}" for v in P.reshape(-1)))
    lines.append("Tr: " + " ".join(f"{v:.12e}" for v in calib.T_cam_lidar[:3, :4].reshape(-1)))
    Path(path).write_text("\n".join(lines) + "\n")
