"""A :class:`~sgm_odometry.viz.protocol.FrameLogger` that writes a rerun (0.41) recording to an ``.rrd`` file.

Entity tree (paths follow the transform tree; ``T_a_b`` maps b -> a)::

    world                                   ViewCoordinates RIGHT_HAND_Z_UP, AnnotationContext (static)
    world/ego                               Transform3D T_world_lidar per frame (+ axes)
    world/ego/lidar                         identity (static): the pipeline tracks the LiDAR itself
    world/ego/lidar/scan                    Points3D, LiDAR frame, class ids = SemanticKITTI train ids
    world/ego/lidar/instances/centroids     Points3D, LiDAR frame, train ids, labels
    world/ego/lidar/instances/boxes         Boxes3D (axis-aligned extents), LiDAR frame
    world/ego/lidar/instances/graph         LineStrips3D kNN edges, LiDAR frame
    world/matches                           LineStrips3D source -> target centroids, world frame
    world/trajectory/odometry/block_NNNNN   LineStrips3D, one polyline per block of frames
    world/trajectory/optimized              LineStrips3D, replaced on each back-end update
    world/trajectory/<name>                 LineStrips3D reference (e.g. ground_truth), static
    world/loops/{accepted,rejected}/block_NNNNN   LineStrips3D loop edges, blocks of edges
    stats/times/<name>, stats/counts/<name> Scalars per frame
    log/loops, log/events                   TextLog

Class ids are SemanticKITTI **train ids** (0..19, ``learning_map``; moving-car folds into car, as the pipeline
sees it); the static AnnotationContext on ``world`` gives their names and the SemanticKITTI colours (train id 0,
"unlabeled", is drawn grey instead of black so it stays visible on the dark background).

The trajectory is never re-logged whole per frame: each frame appends its pose to the current block of
``viz.trajectory_block_frames`` poses and re-logs only that block (bounded cost per frame, O(block) bytes).
Earlier blocks keep their last state, and scrubbing the timeline back shows the trajectory up to that frame.
Loop edges accumulate the same way in blocks of ``viz.loop_block_edges``. The optimised trajectory changes
as a whole after a loop closure, so it is logged whole, but only when the pipeline reports a back-end update.

Resumed runs (``append=True``): when the file exists, the logger continues the *same* recording (same
recording id) in a part file beside it, ``recording.part1.rrd``, ``recording.part2.rrd``, ...; the viewer
merges the parts (``sgm-odometry view`` passes them all). Block entities of part k are named
``partK_block_NNNNN`` so they never overwrite the earlier part's blocks. A run killed hard (no footer) stays
readable up to its last flushed frames.
"""

from __future__ import annotations

import logging
import re
import uuid
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import NDArray

from sgm_odometry.config import VizConfig
from sgm_odometry.errors import RunError
from sgm_odometry.labelmap import semantic_kitti
from sgm_odometry.viz.playback import has_display

log = logging.getLogger(__name__)

TIMELINE = "frame"
SENSOR_TIMELINE = "sensor_time"

WORLD = "world"
EGO = "world/ego"
LIDAR = "world/ego/lidar"
SCAN = "world/ego/lidar/scan"
INSTANCES = "world/ego/lidar/instances"
MATCHES = "world/matches"
ODOMETRY = "world/trajectory/odometry"
OPTIMIZED = "world/trajectory/optimized"
TRAJECTORY = "world/trajectory"
LOOPS = "world/loops"
STATS_TIMES = "stats/times"
STATS_COUNTS = "stats/counts"
LOG_LOOPS = "log/loops"
LOG_EVENTS = "log/events"

_UNLABELED_RGB = (128, 128, 128)
_NO_LABEL_RGB = (200, 200, 200)
_ODOMETRY_RGB = (255, 170, 0)
_OPTIMIZED_RGB = (0, 200, 255)
_REFERENCE_RGB = (255, 255, 255)
_ACCEPTED_RGB = (0, 230, 0)
_REJECTED_RGB = (230, 0, 0)
_SAFE_NAME = re.compile(r"[^A-Za-z0-9_\-]+")


def train_annotation_context() -> tuple[rr.AnnotationContext, dict[str, int]]:
    """The static AnnotationContext over SemanticKITTI train ids, and train-class name -> train id."""
    lm = semantic_kitti()
    infos = []
    name_to_id: dict[str, int] = {}
    for tid in sorted(lm.train_names):
        name = lm.train_names[tid]
        name_to_id[name] = tid
        rgb = _UNLABELED_RGB if tid == 0 else lm.raw_colors_rgb[lm.raw_id(name)]
        infos.append(rr.AnnotationInfo(id=tid, label=name, color=rgb))
    return rr.AnnotationContext(infos), name_to_id


def default_blueprint() -> rrb.Blueprint:
    """3D view of ``world``, time series of per-frame times and counts, and the text log of loop decisions."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="map", origin=WORLD, contents="$origin/**"),
            rrb.Vertical(
                rrb.TimeSeriesView(name="times [ms]", origin=STATS_TIMES),
                rrb.TimeSeriesView(name="counts", origin=STATS_COUNTS),
                rrb.TextLogView(name="loops and events", origin="log"),
                row_shares=[2, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE, fps=10.0, play_state="following"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def _quat_xyzw(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (3, 3), robust for all angles."""
    m = np.asarray(R, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    cand = np.array([tr, m[0, 0], m[1, 1], m[2, 2]])
    k = int(np.argmax(cand))
    if k == 0:
        w = 0.5 * np.sqrt(max(1.0 + tr, 0.0))
        q = np.array([(m[2, 1] - m[1, 2]), (m[0, 2] - m[2, 0]), (m[1, 0] - m[0, 1]), 0.0]) / (4 * w)
        q[3] = w
    else:
        i = k - 1
        j, l = (i + 1) % 3, (i + 2) % 3
        s = 0.5 * np.sqrt(max(1.0 + m[i, i] - m[j, j] - m[l, l], 0.0))
        q = np.zeros(4)
        q[i] = s
        q[j] = (m[j, i] + m[i, j]) / (4 * s)
        q[l] = (m[l, i] + m[i, l]) / (4 * s)
        q[3] = (m[l, j] - m[j, l]) / (4 * s)
    return q / np.linalg.norm(q)


def _transform(T_parent_child: NDArray[np.float64]) -> rr.Transform3D:
    T = np.asarray(T_parent_child, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"pose must be a finite (4, 4) matrix, got shape {T.shape}")
    return rr.Transform3D(
        translation=T[:3, 3], quaternion=rr.Quaternion(xyzw=_quat_xyzw(T[:3, :3])),
        relation=rr.TransformRelation.ParentFromChild,
    )


def _check_xyz(name: str, a: NDArray[np.floating]) -> NDArray[np.float32]:
    arr = np.asarray(a)
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise ValueError(f"{name} must be (N, 3), got shape {arr.shape}")
    return np.ascontiguousarray(arr[:, :3], dtype=np.float32)


def _score_colors(scores: NDArray[np.floating]) -> NDArray[np.uint8]:
    """(L,) scores in [0, 1] -> (L, 3) RGB from red (0) to green (1)."""
    s = np.clip(np.nan_to_num(np.asarray(scores, dtype=np.float64), nan=0.0), 0.0, 1.0)
    out = np.zeros((s.shape[0], 3), dtype=np.uint8)
    out[:, 0] = np.round(255 * (1.0 - s)).astype(np.uint8)
    out[:, 1] = np.round(230 * s).astype(np.uint8)
    out[:, 2] = 40
    return out


def stride_indices(n: int, max_points: int) -> NDArray[np.int64] | slice:
    """Indices keeping at most ``max_points`` of ``n`` points by an even stride (deterministic, no RNG)."""
    if max_points <= 0:
        return np.zeros(0, dtype=np.int64)
    if n <= max_points:
        return slice(None)
    step = -(-n // max_points)  # ceil
    return slice(0, n, step)


def _next_part(path: Path) -> tuple[Path, str, int]:
    """The next part file beside ``path``, and the recording id of ``path`` to continue."""
    from rerun.chunk import RrdReader

    from sgm_odometry.viz.playback import recording_parts

    try:
        recordings = RrdReader(path).recordings()
    except Exception as err:  # the bindings raise plain exceptions with the decoder's message
        raise RunError(f"{path}: cannot continue this rerun recording ({err}); move it away to start a new one") from None
    if not recordings:
        raise RunError(f"{path}: holds no recording to continue; move it away to start a new one")
    part = len(recording_parts(path))
    return path.with_name(f"{path.stem}.part{part}{path.suffix}"), str(recordings[0].recording_id), part


class RerunLogger:
    """Writes everything the pipeline reports to ``path_rrd`` (and optionally streams it to a spawned viewer).

    Nothing happens at construction: the file is created on the first logged item (or :meth:`open`), the
    recording is finished by :meth:`close` (also on ``with`` exit). Uses its own :class:`rr.RecordingStream`
    (no global rerun state), so several loggers may coexist in one process.

    Args:
        path_rrd: the ``.rrd`` file to write (its folder must exist). An existing file is overwritten unless
            ``append``.
        application_id: rerun application id (the viewer keys blueprints on it).
        spawn: also spawn a native rerun viewer and stream to it live (needs a display).
        config: the ``viz`` config stage (defaults when None).
        recording_name: shown in the viewer's recording list (e.g. ``"seq 00"``).
        append: for ``--resume``: if ``path_rrd`` exists, continue its recording in the next part file.
    """

    def __init__(
        self,
        path_rrd: Path | str,
        application_id: str = "sgm_odometry",
        spawn: bool = False,
        config: VizConfig | None = None,
        recording_name: str | None = None,
        append: bool = False,
    ) -> None:
        self.path_rrd = Path(path_rrd)
        self.append = append
        #: the file actually written (``path_rrd`` or a part file in append mode); set by :meth:`open`
        self.written_path: Path | None = None
        self._block_prefix = ""
        self.application_id = application_id
        self.spawn = spawn
        self.config = config if config is not None else VizConfig()
        self.recording_name = recording_name
        self._rec: rr.RecordingStream | None = None
        self._closed = False
        self._name_to_train: dict[str, int] = {}
        self._train_lut: NDArray[np.uint8] | None = None
        self._scan_calls = 0
        # per-frame entities: last frame they were logged at (cleared on a new frame otherwise)
        self._last_instances_frame: int | None = None
        self._last_matches_frame: int | None = None
        # odometry trajectory: current block of positions
        self._traj_block = 0
        self._traj_points: list[NDArray[np.float64]] = []
        self._traj_frames_in_block = 0
        # loop edges: current blocks
        self._loop_blocks = {True: 0, False: 0}
        self._loop_segments: dict[bool, list[NDArray[np.float64]]] = {True: [], False: []}
        self._n_frames = 0

    # ---------------------------------------------------------------- lifecycle

    def open(self) -> None:
        """Create the recording file, send the blueprint and the static data. Called lazily by every verb."""
        if self._rec is not None or self._closed:
            return
        if not self.path_rrd.parent.is_dir():
            raise RunError(f"{self.path_rrd.parent}: folder for the rerun recording does not exist; create the run directory first")
        target, recording_id, part = self.path_rrd, str(uuid.uuid4()), 0
        if self.append and self.path_rrd.exists():
            target, recording_id, part = _next_part(self.path_rrd)
            self._block_prefix = f"part{part}_"
        rec = rr.RecordingStream(self.application_id, recording_id=recording_id)
        blueprint = default_blueprint()
        spawn = self.spawn
        if spawn and not has_display():
            log.warning("no display (DISPLAY/WAYLAND_DISPLAY unset): not spawning a rerun viewer, recording to %s only", self.path_rrd)
            spawn = False
        try:
            if spawn:
                rec.spawn(connect=False, default_blueprint=blueprint)
                rec.set_sinks(rr.GrpcSink(), rr.FileSink(str(target)), default_blueprint=blueprint)
            else:
                rec.save(target, default_blueprint=blueprint)
        except (OSError, RuntimeError) as err:
            raise RunError(f"{target}: cannot write the rerun recording ({err})") from None
        self.written_path = target
        if self.recording_name:
            rec.send_recording_name(self.recording_name)
        context, self._name_to_train = train_annotation_context()
        self._train_lut = semantic_kitti().learning_lut
        rec.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(WORLD, context, static=True)
        rec.log(EGO, rr.TransformAxes3D(axis_length=2.0), static=True)
        rec.log(LIDAR, _transform(np.eye(4)), static=True)
        self._rec = rec
        log.debug("rerun recording %s opened (recording id %s, part %d)", target, recording_id, part)

    def close(self) -> None:
        """Flush and finish the file (writes the rrd footer). Idempotent."""
        if self._closed:
            return
        self._closed = True
        rec, self._rec = self._rec, None
        if rec is None:
            return
        try:
            rec.flush()
        except RuntimeError as err:  # a live viewer that went away must not lose the file
            log.warning("rerun flush: %s", err)
        rec.disconnect()
        log.info("rerun recording written: %s (%d frames)", self.written_path, self._n_frames)

    def __enter__(self) -> RerunLogger:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _at(self, frame_index: int, timestamp_s: float | None = None) -> rr.RecordingStream | None:
        if self._closed:
            return None
        self.open()
        rec = self._rec
        assert rec is not None
        rec.set_time(TIMELINE, sequence=int(frame_index))
        if timestamp_s is not None and np.isfinite(timestamp_s):
            rec.set_time(SENSOR_TIMELINE, duration=float(timestamp_s))
        return rec

    # ---------------------------------------------------------------- per frame

    def log_odometry_pose(
        self, frame_index: int, T_world_lidar: NDArray[np.float64], timestamp_s: float | None = None
    ) -> None:
        rec = self._at(frame_index, timestamp_s)
        if rec is None:
            return
        rec.log(EGO, _transform(T_world_lidar))
        self._append_trajectory(rec, np.asarray(T_world_lidar, dtype=np.float64)[:3, 3])
        self._clear_stale(rec, frame_index)
        self._n_frames += 1

    def log_frame(
        self,
        frame_index: int,
        T_world_lidar: NDArray[np.float64],
        points_xyz: NDArray[np.floating],
        semantic_raw: NDArray[np.integer] | None = None,
        timestamp_s: float | None = None,
    ) -> None:
        xyz_all = np.asarray(points_xyz)
        if xyz_all.ndim != 2 or xyz_all.shape[1] < 3:
            raise ValueError(f"points_xyz must be (N, 3), got shape {xyz_all.shape}")
        n = xyz_all.shape[0]
        if semantic_raw is not None and np.shape(semantic_raw) != (n,):
            raise ValueError(f"semantic_raw must be ({n},), got shape {np.shape(semantic_raw)}")
        self.log_odometry_pose(frame_index, T_world_lidar, timestamp_s)
        rec = self._rec
        if rec is None:
            return
        cfg = self.config
        take = self._scan_calls % cfg.scan_every_n_frames == 0 and cfg.max_points_per_scan > 0
        self._scan_calls += 1
        if not take:
            rec.log(SCAN, rr.Clear(recursive=False))
            return
        sel = stride_indices(n, cfg.max_points_per_scan)
        pts = _check_xyz("points_xyz", xyz_all[sel])
        radii = rr.Radius.ui_points(cfg.point_radius_ui)
        if semantic_raw is not None:
            assert self._train_lut is not None
            train = self._train_lut[np.asarray(semantic_raw, dtype=np.int64)[sel] & 0xFFFF].astype(np.uint16)
            rec.log(SCAN, rr.Points3D(pts, class_ids=train, radii=radii))
        else:
            rec.log(SCAN, rr.Points3D(pts, colors=_NO_LABEL_RGB, radii=radii))

    def log_instances(
        self,
        frame_index: int,
        centroids_m: NDArray[np.floating],
        class_ids: NDArray[np.integer],
        class_names: tuple[str, ...],
        edges: NDArray[np.integer] | None = None,
        extents_m: NDArray[np.floating] | None = None,
    ) -> None:
        c = np.asarray(centroids_m, dtype=np.float32).reshape(-1, 3)
        ids = np.asarray(class_ids, dtype=np.int64).reshape(-1)
        if ids.shape[0] != c.shape[0]:
            raise ValueError(f"class_ids must have one entry per centroid ({c.shape[0]}), got {ids.shape[0]}")
        if ids.size and (ids.min() < 0 or ids.max() >= len(class_names)):
            raise ValueError(f"class_ids must index class_names (0..{len(class_names) - 1})")
        rec = self._at(frame_index)
        if rec is None:
            return
        self._last_instances_frame = int(frame_index)
        if c.shape[0] == 0:
            rec.log(INSTANCES, rr.Clear(recursive=True))
            return
        names_lut = np.array([self._name_to_train.get(n, 0) for n in class_names], dtype=np.uint16)
        train = names_lut[ids]
        rec.log(
            f"{INSTANCES}/centroids",
            rr.Points3D(c, class_ids=train, radii=rr.Radius.ui_points(5.0), show_labels=False),
        )
        if extents_m is not None:
            ext = np.asarray(extents_m, dtype=np.float32).reshape(-1, 3)
            if ext.shape[0] != c.shape[0]:
                raise ValueError(f"extents_m must be ({c.shape[0]}, 3), got {ext.shape}")
            rec.log(f"{INSTANCES}/boxes", rr.Boxes3D(centers=c, sizes=ext, class_ids=train, show_labels=False))
        if edges is not None and self.config.log_graph_edges:
            e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
            if e.size and (e.min() < 0 or e.max() >= c.shape[0]):
                raise ValueError(f"edges must index the {c.shape[0]} centroids")
            strips = np.stack([c[e[:, 0]], c[e[:, 1]]], axis=1)
            rec.log(f"{INSTANCES}/graph", rr.LineStrips3D(strips, colors=(180, 180, 255), radii=rr.Radius.ui_points(0.75)))

    def log_matches(
        self,
        frame_index: int,
        src_centroids_world: NDArray[np.floating],
        dst_centroids_world: NDArray[np.floating],
        scores: NDArray[np.floating] | None = None,
    ) -> None:
        src = np.asarray(src_centroids_world, dtype=np.float32).reshape(-1, 3)
        dst = np.asarray(dst_centroids_world, dtype=np.float32).reshape(-1, 3)
        if src.shape != dst.shape:
            raise ValueError(f"source and target centroids must have the same shape, got {src.shape} and {dst.shape}")
        rec = self._at(frame_index)
        if rec is None:
            return
        self._last_matches_frame = int(frame_index)
        if src.shape[0] == 0:
            rec.log(MATCHES, rr.Clear(recursive=False))
            return
        colors = _score_colors(scores) if scores is not None else (255, 0, 255)
        rec.log(MATCHES, rr.LineStrips3D(np.stack([src, dst], axis=1), colors=colors, radii=rr.Radius.ui_points(1.5)))

    def _clear_stale(self, rec: rr.RecordingStream, frame_index: int) -> None:
        # A new frame: per-frame entities not (yet) logged for it are cleared, so nothing stale is drawn at the
        # new ego pose. Logged later at the same frame they win (latest row at the same time).
        if self._last_instances_frame is not None and self._last_instances_frame != frame_index:
            rec.log(INSTANCES, rr.Clear(recursive=True))
            self._last_instances_frame = None
        if self._last_matches_frame is not None and self._last_matches_frame != frame_index:
            rec.log(MATCHES, rr.Clear(recursive=False))
            self._last_matches_frame = None

    def _append_trajectory(self, rec: rr.RecordingStream, p_world: NDArray[np.float64]) -> None:
        block = self.config.trajectory_block_frames
        if self._traj_frames_in_block >= block:
            # start the next block at the previous block's last point, so the polyline stays connected
            self._traj_block += 1
            self._traj_points = self._traj_points[-1:]
            self._traj_frames_in_block = 0
        self._traj_points.append(p_world)
        self._traj_frames_in_block += 1
        strip = np.asarray(self._traj_points, dtype=np.float32)
        rec.log(
            f"{ODOMETRY}/{self._block_prefix}block_{self._traj_block:05d}",
            rr.LineStrips3D([strip], colors=_ODOMETRY_RGB, radii=rr.Radius.ui_points(2.0)),
        )

    # ---------------------------------------------------------------- back end and loops

    def log_optimized_trajectory(self, frame_index: int, poses_world_lidar: NDArray[np.float64]) -> None:
        poses = np.asarray(poses_world_lidar, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ValueError(f"poses must be (N, 4, 4), got shape {poses.shape}")
        rec = self._at(frame_index)
        if rec is None:
            return
        rec.log(OPTIMIZED, rr.LineStrips3D([poses[:, :3, 3].astype(np.float32)], colors=_OPTIMIZED_RGB, radii=rr.Radius.ui_points(2.0)))

    def log_reference_trajectory(self, poses_world_lidar: NDArray[np.float64], name: str = "ground_truth") -> None:
        poses = np.asarray(poses_world_lidar, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ValueError(f"poses must be (N, 4, 4), got shape {poses.shape}")
        safe = _SAFE_NAME.sub("_", name).strip("_") or "reference"
        if safe in ("odometry", "optimized"):
            raise ValueError(f"reference trajectory name {name!r} is reserved")
        if self._closed:
            return
        self.open()
        assert self._rec is not None
        self._rec.log(
            f"{TRAJECTORY}/{safe}",
            rr.LineStrips3D([poses[:, :3, 3].astype(np.float32)], colors=_REFERENCE_RGB, radii=rr.Radius.ui_points(1.0)),
            static=True,
        )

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
        seg = np.stack([np.asarray(p_i_world, dtype=np.float64).reshape(3), np.asarray(p_j_world, dtype=np.float64).reshape(3)])
        rec = self._at(frame_index)
        if rec is None:
            return
        acc = bool(accepted)
        segs = self._loop_segments[acc]
        if len(segs) >= self.config.loop_block_edges:
            self._loop_blocks[acc] += 1
            segs.clear()
        segs.append(seg)
        kind = "accepted" if acc else "rejected"
        rec.log(
            f"{LOOPS}/{kind}/{self._block_prefix}block_{self._loop_blocks[acc]:05d}",
            rr.LineStrips3D(
                np.asarray(segs, dtype=np.float32),
                colors=_ACCEPTED_RGB if acc else _REJECTED_RGB,
                radii=rr.Radius.ui_points(2.5 if acc else 1.0),
            ),
        )
        dist = float(np.linalg.norm(seg[1] - seg[0]))
        text = f"loop {i} <-> {j} {kind}: {reason} (edge {dist:.1f} m)"
        rec.log(LOG_LOOPS, rr.TextLog(text, level="INFO" if acc else "WARN"))

    # ---------------------------------------------------------------- figures and events

    def log_scalars(self, frame_index: int, values: Mapping[str, float]) -> None:
        rec = self._at(frame_index)
        if rec is None:
            return
        for name, value in values.items():
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"scalar {name!r} is not a number: {value!r}") from None
            if not np.isfinite(v):
                continue
            parts = [_SAFE_NAME.sub("_", part).strip("_") for part in str(name).split("/")]
            safe = "/".join(p for p in parts if p) or "value"
            root = STATS_TIMES if safe.endswith(("_ms", "_s")) else STATS_COUNTS
            rec.log(f"{root}/{safe}", rr.Scalars(v))

    def log_event(self, frame_index: int, message: str, level: str = "INFO") -> None:
        rec = self._at(frame_index)
        if rec is None:
            return
        rec.log(LOG_EVENTS, rr.TextLog(str(message), level=str(level).upper()))
