"""Trajectory files: KITTI (12 columns, or 13 = frame index + 12 with gaps), TUM, and ``times.txt``.

Which frame a file holds is a property of the file, not of the format: KITTI ground truth and files meant
for the KITTI devkit/evo hold **camera-frame** poses ``T_world_cam``; our ``poses_lidar_kitti.txt`` outputs
hold **LiDAR-frame** poses. Readers therefore take the frame as an argument and record it on the returned
:class:`~sgm_odometry.types.Trajectory`; writers write whatever poses they are given.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.errors import PoseFileError
from sgm_odometry.geometry.se3 import is_se3
from sgm_odometry.types import PoseFrame, Trajectory

_SE3_ATOL = 2e-3  # published files carry 9-10 digits, some tools write 6; beyond this a row is not a rotation


def _rows(path: Path) -> list[tuple[int, list[str]]]:
    if not path.is_file():
        raise PoseFileError(f"{path}: pose file not found")
    out = []
    with path.open() as fh:
        for line_no, line in enumerate(fh, start=1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            out.append((line_no, s.replace(",", " ").split()))
    if not out:
        raise PoseFileError(f"{path}: pose file is empty")
    return out


def _to_float(path: Path, line_no: int, fields: list[str]) -> NDArray[np.float64]:
    try:
        vals = np.array([float(v) for v in fields], dtype=np.float64)
    except ValueError:
        raise PoseFileError(f"{path}:{line_no}: non-numeric value in pose line") from None
    if not np.all(np.isfinite(vals)):
        raise PoseFileError(f"{path}:{line_no}: NaN or inf in pose line")
    return vals


def _check_se3(path: Path, line_nos: list[int], poses: NDArray[np.float64]) -> None:
    ok = is_se3(poses, atol=_SE3_ATOL)
    if not np.all(ok):
        bad = int(np.flatnonzero(~ok)[0])
        raise PoseFileError(
            f"{path}:{line_nos[bad]}: rotation block is not a rotation matrix (not SE(3)); "
            "check the file's format (KITTI rows are 3x4 row-major [R|t])"
        )


def read_kitti_poses(path: Path | str, frame: PoseFrame = "camera", validate: bool = True) -> Trajectory:
    """Read a KITTI pose file into a Trajectory of ``T_world_frame`` poses.

    Accepts 12 columns (row-major 3x4 ``[R|t]``, line i = frame i) or 13 columns (frame index first, then the
    12 values; frames may have gaps). ``frame`` states which sensor frame the file holds (KITTI GT: camera).
    Raises PoseFileError naming the line for a wrong column count, non-numeric or non-finite values, mixed
    formats, or (``validate``) a rotation block that is not a rotation.
    """
    path = Path(path)
    rows = _rows(path)
    ncols = len(rows[0][1])
    if ncols not in (12, 13):
        raise PoseFileError(
            f"{path}:{rows[0][0]}: {ncols} columns; KITTI pose lines have 12 (3x4 [R|t]) or 13 (index + 12)"
        )
    line_nos: list[int] = []
    data = np.empty((len(rows), ncols), dtype=np.float64)
    for k, (line_no, fields) in enumerate(rows):
        if len(fields) != ncols:
            raise PoseFileError(f"{path}:{line_no}: {len(fields)} columns, expected {ncols} like line {rows[0][0]}")
        data[k] = _to_float(path, line_no, fields)
        line_nos.append(line_no)
    if ncols == 13:
        idx_f = data[:, 0]
        if np.any(idx_f != np.round(idx_f)) or np.any(idx_f < 0):
            raise PoseFileError(f"{path}: first of 13 columns must be a non-negative integer frame index")
        indices = idx_f.astype(np.int64)
        if np.any(np.diff(indices) <= 0):
            bad = int(np.flatnonzero(np.diff(indices) <= 0)[0]) + 1
            raise PoseFileError(f"{path}:{line_nos[bad]}: frame indices must increase strictly")
        flat = data[:, 1:]
    else:
        indices = np.arange(len(rows), dtype=np.int64)
        flat = data
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :4] = flat.reshape(-1, 3, 4)
    if validate:
        _check_se3(path, line_nos, poses)
    return Trajectory(poses=poses, frame_indices=indices, frame=frame, metadata={"path": str(path), "format": f"kitti{ncols}"})


def write_kitti_poses(
    path: Path | str, poses: NDArray[np.float64], frame_indices: NDArray[np.integer] | None = None
) -> None:
    """Write (N,4,4) poses as KITTI lines: 12 columns, or 13 (index first) when ``frame_indices`` is given.

    Values are written with 17 significant digits, so a read gives back the same doubles.
    """
    poses = np.asarray(poses, dtype=np.float64)
    flat = poses[:, :3, :4].reshape(-1, 12)
    with Path(path).open("w") as fh:
        for k, row in enumerate(flat):
            prefix = f"{int(frame_indices[k])} " if frame_indices is not None else ""
            fh.write(prefix + " ".join(f"{v:.17g}" for v in row) + "\n")


def append_kitti_pose(fh, pose: NDArray[np.float64], frame_index: int | None = None) -> None:  # type: ignore[no-untyped-def]
    """Append one pose line to an open text file handle and flush it (incremental run output)."""
    prefix = f"{int(frame_index)} " if frame_index is not None else ""
    fh.write(prefix + " ".join(f"{v:.17g}" for v in np.asarray(pose)[:3, :4].reshape(-1)) + "\n")
    fh.flush()


# --- quaternions (TUM order: qx qy qz qw) -------------------------------------------------------------


def rotation_to_quat_xyzw(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrices (N,3,3) -> unit quaternions (N,4) as x, y, z, w with w >= 0.

    Uses the symmetric 4x4 eigen-formulation (Bar-Itzhack), which returns the quaternion of the nearest
    rotation even when R carries rounding noise from a text file.
    """
    R = np.asarray(R, dtype=np.float64).reshape(-1, 3, 3)
    m = R
    K = np.empty((R.shape[0], 4, 4))
    K[:, 0, 0] = m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2]
    K[:, 1, 1] = m[:, 1, 1] - m[:, 0, 0] - m[:, 2, 2]
    K[:, 2, 2] = m[:, 2, 2] - m[:, 0, 0] - m[:, 1, 1]
    K[:, 3, 3] = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    K[:, 0, 1] = K[:, 1, 0] = m[:, 1, 0] + m[:, 0, 1]
    K[:, 0, 2] = K[:, 2, 0] = m[:, 2, 0] + m[:, 0, 2]
    K[:, 1, 2] = K[:, 2, 1] = m[:, 2, 1] + m[:, 1, 2]
    K[:, 0, 3] = K[:, 3, 0] = m[:, 2, 1] - m[:, 1, 2]
    K[:, 1, 3] = K[:, 3, 1] = m[:, 0, 2] - m[:, 2, 0]
    K[:, 2, 3] = K[:, 3, 2] = m[:, 1, 0] - m[:, 0, 1]
    _, vecs = np.linalg.eigh(K / 3.0)
    q = vecs[:, :, -1]  # eigenvector of the largest eigenvalue: (x, y, z, w)
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def quat_xyzw_to_rotation(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Quaternions (N,4) x, y, z, w (normalised here) -> rotation matrices (N,3,3)."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - z * w)
    R[:, 0, 2] = 2 * (x * z + y * w)
    R[:, 1, 0] = 2 * (x * y + z * w)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - x * w)
    R[:, 2, 0] = 2 * (x * z - y * w)
    R[:, 2, 1] = 2 * (y * z + x * w)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def read_tum(path: Path | str, frame: PoseFrame = "lidar") -> Trajectory:
    """Read a TUM file (``timestamp tx ty tz qx qy qz qw`` per line, ``#`` comments) into a Trajectory.

    Frame indices are 0..N-1 in file order; ``frame`` states which sensor frame the file holds.
    """
    path = Path(path)
    rows = _rows(path)
    data = np.empty((len(rows), 8))
    for k, (line_no, fields) in enumerate(rows):
        if len(fields) != 8:
            raise PoseFileError(f"{path}:{line_no}: {len(fields)} columns; TUM lines have 8 (t tx ty tz qx qy qz qw)")
        data[k] = _to_float(path, line_no, fields)
        qn = np.linalg.norm(data[k, 4:8])
        if abs(qn - 1.0) > 1e-2:
            raise PoseFileError(f"{path}:{line_no}: quaternion norm {qn:.4f} is not 1; not a TUM pose line")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :3] = quat_xyzw_to_rotation(data[:, 4:8])
    poses[:, :3, 3] = data[:, 1:4]
    return Trajectory(
        poses=poses,
        frame_indices=np.arange(len(rows), dtype=np.int64),
        timestamps_s=data[:, 0].copy(),
        frame=frame,
        metadata={"path": str(path), "format": "tum"},
    )


def write_tum(path: Path | str, timestamps_s: NDArray[np.float64], poses: NDArray[np.float64]) -> None:
    """Write (N,) timestamps [s] and (N,4,4) poses as a TUM file with 17 significant digits."""
    poses = np.asarray(poses, dtype=np.float64)
    q = rotation_to_quat_xyzw(poses[:, :3, :3])
    with Path(path).open("w") as fh:
        fh.write("# timestamp tx ty tz qx qy qz qw\n")
        for k in range(poses.shape[0]):
            vals = [float(timestamps_s[k]), *poses[k, :3, 3], *q[k]]
            fh.write(" ".join(f"{v:.17g}" for v in vals) + "\n")


def read_trajectory(path: Path | str, frame: PoseFrame = "camera", fmt: str = "auto") -> Trajectory:
    """Read a KITTI (12/13 columns) or TUM (8 columns) trajectory; ``fmt`` in {auto, kitti, tum}."""
    path = Path(path)
    if fmt == "auto":
        ncols = len(_rows(path)[0][1])
        if ncols in (12, 13):
            fmt = "kitti"
        elif ncols == 8:
            fmt = "tum"
        else:
            raise PoseFileError(
                f"{path}: unknown trajectory format ({ncols} columns); expected KITTI (12 or 13) or TUM (8)"
            )
    if fmt == "kitti":
        return read_kitti_poses(path, frame=frame)
    if fmt == "tum":
        return read_tum(path, frame=frame)
    raise PoseFileError(f"{path}: unknown format {fmt!r}; use auto, kitti or tum")


def read_times(path: Path | str) -> NDArray[np.float64]:
    """Read a KITTI ``times.txt`` (one timestamp in seconds per line): (N,) float64."""
    path = Path(path)
    rows = _rows(path)
    out = np.empty(len(rows))
    for k, (line_no, fields) in enumerate(rows):
        if len(fields) != 1:
            raise PoseFileError(f"{path}:{line_no}: times.txt lines hold one number, got {len(fields)}")
        out[k] = _to_float(path, line_no, fields)[0]
    return out


def write_times(path: Path | str, timestamps_s: NDArray[np.float64]) -> None:
    """Write (N,) timestamps [s] in KITTI ``times.txt`` style (%e)."""
    Path(path).write_text("".join(f"{t:.6e}\n" for t in np.asarray(timestamps_s)))
