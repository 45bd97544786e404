"""A run directory and its incremental writers.

Layout of ``RUN_DIR`` (every pose file line is written and flushed as the frame is processed, so an
interrupted run leaves valid partial output that ``--resume`` continues)::

    config.yaml                 resolved config of the run (resume refuses a different one)
    odometry_kitti.txt          front-end poses T_world_cam, camera frame (KITTI devkit / evo format)
    odometry_lidar_kitti.txt    front-end poses T_world_lidar, LiDAR frame
    odometry_tum.txt            front-end poses T_world_lidar, LiDAR frame, TUM (timestamps from times.txt)
    poses_kitti.txt             optimised poses (pose graph), camera frame; rewritten atomically on updates
    poses_lidar_kitti.txt       optimised poses, LiDAR frame
    poses_tum.txt               optimised poses, LiDAR frame, TUM
    stats.csv                   one row per frame: path used, why, counts, per-stage times
    loops.csv                   every loop decision, accepted and rejected (see io/loops_csv.py)
    recording.rrd               rerun recording (unless --no-rerun)
    summary.json                figures of the run (written at the end)

KITTI pose files have 12 columns (line k = frame k) when the processed frames are 0..N-1 without gaps,
otherwise 13 columns (frame index + 12).
"""

from __future__ import annotations

import csv
import datetime as _dt
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.errors import RunError
from sgm_odometry.io.calib import Calib
from sgm_odometry.io.loops_csv import LoopsCsvWriter
from sgm_odometry.io.poses import append_kitti_pose, read_kitti_poses, write_kitti_poses, write_tum

STATS_COLUMNS = [
    "frame",
    "timestamp_s",
    "path",
    "reason",
    "n_points",
    "n_instances",
    "n_matches",
    "n_inliers",
    "keyframe",
    "loop_candidates",
    "loops_accepted",
    "t_load_ms",
    "t_instances_ms",
    "t_match_ms",
    "t_register_ms",
    "t_loop_ms",
    "t_backend_ms",
    "t_total_ms",
]


def make_run_dir(out: Path | None, base: Path, resume: bool = False) -> Path:
    """Create (or, with ``resume``, reopen) a run directory.

    ``out`` None: a timestamped directory under ``base`` and a ``base/latest`` symlink to it. An existing
    non-empty ``out`` is refused unless ``resume`` (never overwritten silently).
    """
    if out is None:
        if resume:
            latest = base / "latest"
            if not latest.exists():
                raise RunError(f"{latest}: nothing to resume; pass --out RUN_DIR of the run to continue")
            return latest.resolve()
        out = base / _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        k = 1
        while out.exists():
            out = base / (_dt.datetime.now().strftime("%Y%m%d-%H%M%S") + f"-{k}")
            k += 1
    if out.exists() and not out.is_dir():
        raise RunError(f"{out}: exists and is not a directory; choose another --out")
    if out.is_dir() and any(out.iterdir()):
        if not resume:
            raise RunError(f"{out}: run directory exists and is not empty; use --resume to continue it or another --out")
        if not (out / "config.yaml").is_file():
            raise RunError(f"{out}: not a run directory (no config.yaml); cannot resume")
    elif resume:
        raise RunError(f"{out}: nothing to resume (directory missing or empty); run without --resume")
    try:
        out.mkdir(parents=True, exist_ok=True)
        latest = out.parent / "latest"
        if latest.is_symlink() or not latest.exists():
            tmp = out.parent / f".latest-{os.getpid()}"
            if tmp.is_symlink():
                tmp.unlink()
            tmp.symlink_to(out.name)
            os.replace(tmp, latest)
    except OSError as err:
        raise RunError(f"{out}: cannot create run directory ({err.strerror})") from None
    return out


@dataclass(frozen=True)
class ResumeState:
    """What an interrupted run left: (F,) processed frame indices and (F,4,4) front-end T_world_lidar."""

    frame_indices: NDArray[np.int64]
    poses_lidar: NDArray[np.float64]
    stats_rows: list[dict[str, str]]


def read_resume_state(run_dir: Path) -> ResumeState:
    """Frames an interrupted run completed: the prefix that both the LiDAR pose file and stats.csv hold."""
    pose_path = run_dir / "odometry_lidar_kitti.txt"
    stats_path = run_dir / "stats.csv"
    if not pose_path.is_file() or pose_path.stat().st_size == 0:
        return ResumeState(np.zeros(0, dtype=np.int64), np.zeros((0, 4, 4)), [])
    traj = read_kitti_poses(pose_path, frame="lidar", validate=False)
    rows: list[dict[str, str]] = []
    if stats_path.is_file():
        with stats_path.open(newline="") as fh:
            rows = [r for r in csv.DictReader(fh) if r.get("t_total_ms")]
    n = min(len(traj), len(rows))
    idx = traj.frame_indices[:n]
    if rows and traj.metadata.get("format") == "kitti12":
        idx = np.array([int(r["frame"]) for r in rows[:n]], dtype=np.int64)
    return ResumeState(idx, traj.poses[:n], rows[:n])


class RunWriter:
    """Incremental writers of one run directory (see the module docstring for the files).

    Args:
        run_dir: the directory (from :func:`make_run_dir`).
        calib: converts LiDAR-frame poses to the camera frame for the KITTI files.
        indexed: write 13-column KITTI files (frame index first): for sequences with gaps.
        resume: a :class:`ResumeState` to continue from (files are rewritten to its consistent prefix).
    """

    def __init__(self, run_dir: Path, calib: Calib, indexed: bool, resume: ResumeState | None = None) -> None:
        self.run_dir = run_dir
        self.calib = calib
        self.indexed = indexed
        self._frames: list[int] = []
        self._times: list[float] = []
        self._poses: list[NDArray[np.float64]] = []
        self._fh: dict[str, TextIO] = {}
        self._open(resume)

    def _open(self, resume: ResumeState | None) -> None:
        rd = self.run_dir
        n = 0 if resume is None else len(resume.frame_indices)
        if n:
            # rewrite the consistent prefix, then append
            idx = resume.frame_indices if self.indexed else None  # type: ignore[union-attr]
            write_kitti_poses(rd / "odometry_lidar_kitti.txt", resume.poses_lidar, idx)  # type: ignore[union-attr]
            write_kitti_poses(rd / "odometry_kitti.txt", self.calib.camera_poses_from_lidar(resume.poses_lidar), idx)  # type: ignore[union-attr]
            self._frames = [int(i) for i in resume.frame_indices]  # type: ignore[union-attr]
            self._poses = list(resume.poses_lidar)  # type: ignore[union-attr]
            self._times = [float(r.get("timestamp_s") or "nan") for r in resume.stats_rows]  # type: ignore[union-attr]
        mode = "a" if n else "w"
        self._fh["lidar"] = (rd / "odometry_lidar_kitti.txt").open(mode)
        self._fh["camera"] = (rd / "odometry_kitti.txt").open(mode)
        self._fh["stats"] = (rd / "stats.csv").open("w", newline="")
        self._stats = csv.DictWriter(self._fh["stats"], fieldnames=STATS_COLUMNS, extrasaction="ignore")
        self._stats.writeheader()
        if n:
            for row in resume.stats_rows:  # type: ignore[union-attr]
                self._stats.writerow(row)
        self._fh["stats"].flush()
        loops_path = rd / "loops.csv"
        keep_loops = bool(n) and loops_path.is_file()
        self._fh["loops"] = loops_path.open("a" if keep_loops else "w", newline="")
        self.loops = LoopsCsvWriter(self._fh["loops"], write_header=not keep_loops)

    @property
    def frames_written(self) -> list[int]:
        return list(self._frames)

    def write_frame(self, frame_index: int, T_world_lidar: NDArray[np.float64], stats: dict[str, Any]) -> None:
        """Append one frame's front-end pose (both frames) and its stats row; flushed immediately."""
        idx = frame_index if self.indexed else None
        append_kitti_pose(self._fh["lidar"], T_world_lidar, idx)
        append_kitti_pose(self._fh["camera"], self.calib.camera_poses_from_lidar(T_world_lidar[None])[0], idx)
        row = {k: _fmt(stats.get(k, "")) for k in STATS_COLUMNS}
        row["frame"] = str(frame_index)
        self._stats.writerow(row)
        self._fh["stats"].flush()
        self._frames.append(int(frame_index))
        self._poses.append(np.asarray(T_world_lidar, dtype=np.float64))
        t = stats.get("timestamp_s")
        self._times.append(float(t) if t not in (None, "") else float("nan"))

    def _timestamps(self, n: int) -> NDArray[np.float64]:
        ts = np.array(self._times[:n], dtype=np.float64)
        bad = ~np.isfinite(ts)
        ts[bad] = np.array(self._frames[:n], dtype=np.float64)[bad] * 0.1
        return ts

    def write_optimised(self, frame_indices: NDArray[np.int64], poses_lidar: NDArray[np.float64]) -> None:
        """(Re)write the optimised trajectory files atomically (tmp file + rename)."""
        idx = frame_indices if self.indexed else None
        ts_by_frame = dict(zip(self._frames, self._timestamps(len(self._frames))))
        ts = np.array([ts_by_frame.get(int(i), float(i) * 0.1) for i in frame_indices])
        for name, poses in (
            ("poses_lidar_kitti.txt", poses_lidar),
            ("poses_kitti.txt", self.calib.camera_poses_from_lidar(poses_lidar)),
        ):
            tmp = self.run_dir / f".{name}.tmp"
            write_kitti_poses(tmp, poses, idx)
            os.replace(tmp, self.run_dir / name)
        tmp = self.run_dir / ".poses_tum.txt.tmp"
        write_tum(tmp, ts, poses_lidar)
        os.replace(tmp, self.run_dir / "poses_tum.txt")

    def close(self) -> None:
        """Write the odometry TUM file and close every handle (safe to call twice)."""
        if self._poses:
            write_tum(self.run_dir / "odometry_tum.txt", self._timestamps(len(self._poses)), np.stack(self._poses))
        for fh in self._fh.values():
            if not fh.closed:
                fh.close()


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)
