"""Run the SLAM pipeline over a whole sequence: components from config, incremental outputs, resume.

Used by ``sgm-odometry run``, ``demo`` and ``bench slam``. Library code: it reports progress through a
callback and never prints.

Processes (runs of at least ``PREFETCH_MIN_FRAMES`` frames): KISS-ICP holds the GIL while it registers, so
the work that does not need the current pose runs in worker processes (``spawn``), not threads:
:class:`FrontendPrefetch` (``frontend.prefetch_worker``) loads scans and extracts/matches instances up to 4
frames ahead; :class:`AsyncLoopCloser` (``loop_closure.worker_process``) stores keyframes and verifies loop
candidates while the main process registers the next scans. The main process keeps registration, keyframe
selection, the pose graph and all output. Poses and loop decisions equal the in-process ones; an accepted
loop reaches the pose graph when its verification finishes (a few frames after its keyframe).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.config import Config, dump_config, load_config, resolve_for_dataset
from sgm_odometry.datasets.base import Dataset
from sgm_odometry.errors import DataError, RunError
from sgm_odometry.io.loops_csv import LoopRecord
from sgm_odometry.pipeline import FrameResult, FrontendFrame, InstanceMatcher, LoopCloser, SlamPipeline
from sgm_odometry.types import Scan
from sgm_odometry.run_output import RunWriter, make_run_dir, read_resume_state

log = logging.getLogger(__name__)

ProgressFn = Callable[[int, int, FrameResult | None], None]


@dataclass
class RunSummary:
    """Figures of one run (the CLI prints them and writes them as JSON)."""

    run_dir: Path
    frames: int
    frames_skipped: int
    fallback_frames: int
    wall_s: float
    fps: float
    per_frame_ms_median: float
    loops_accepted: int
    loops_rejected: int
    frame_indices: NDArray[np.int64]
    odometry_poses_lidar: NDArray[np.float64]
    optimised_poses_lidar: NDArray[np.float64] | None
    interrupted: bool = False
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "run_dir": str(self.run_dir),
            "frames": self.frames,
            "frames_skipped": self.frames_skipped,
            "fallback_frames": self.fallback_frames,
            "wall_s": self.wall_s,
            "fps": self.fps,
            "per_frame_ms_median": self.per_frame_ms_median,
            "loops_accepted": self.loops_accepted,
            "loops_rejected": self.loops_rejected,
            "interrupted": self.interrupted,
            **self.extra,
        }


def make_matcher(config: Config) -> InstanceMatcher | None:
    """The instance matcher for odometry, or None (KISS-ICP only) when no trained weights are available."""
    if not config.frontend.use_matcher:
        return None
    try:
        from sgm_odometry.matching import make_matcher as _make
    except ImportError:
        log.warning("no instance matcher available: odometry runs on KISS-ICP only")
        return None
    return _make(config)


def make_loop_closer(config: Config, matcher: InstanceMatcher | None) -> LoopCloser | None:
    """The loop closer from config (None when disabled or not available)."""
    try:
        from sgm_odometry.loop_closure import make_loop_closer as _make
    except ImportError:
        log.warning("loop closure not available: odometry only")
        return None
    return _make(config, matcher)


def make_pose_graph(config: Config) -> Callable[[], Any]:
    def factory() -> Any:
        from graph_backend import PoseGraph

        return PoseGraph()

    return factory


PREFETCH_MIN_FRAMES = 50  # shorter runs stay in process: the worker's start-up (imports, weights) costs seconds


def _frontend_worker(dataset: Dataset, frames: list[int], config: Config, warmup: int | None, out_q: Any, stop: Any) -> None:
    """Worker process: loads the scans and runs :class:`~sgm_odometry.pipeline.Frontend` over ``frames`` in
    order; puts ``(frame, (Scan, FrontendFrame) | None, error message | None)`` on ``out_q`` (the scan travels
    with it, so a dataset that segments its scans does so once), then ``None``; on a crash
    ``("crash", None, traceback)``. ``warmup``: a frame processed first (not sent) so that matching continues
    from it (resume)."""
    import signal
    import traceback

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle
    try:
        from sgm_odometry.pipeline import Frontend

        frontend = Frontend(config, make_matcher(config))
        if warmup is not None:
            scan = dataset.scan(warmup)
            inst, graph = frontend.extract(scan)
            frontend.reset((int(warmup), inst, graph))
        for frame in frames:
            if stop.is_set():
                break
            t0 = time.perf_counter()
            try:
                scan = dataset.scan(frame)
            except DataError as err:
                out_q.put((frame, None, str(err)))
                continue
            load_ms = (time.perf_counter() - t0) * 1e3
            front = frontend(scan)
            front.times_ms["load"] = load_ms
            out_q.put((frame, (scan, front), None))
        out_q.put(None)
    except BaseException:  # noqa: BLE001 - reported to the main process, which raises
        out_q.put(("crash", None, traceback.format_exc()))


class FrontendPrefetch:
    """Runs the pipeline's front end (scan loading, instance extraction, matching, SVD) in a worker process,
    up to ``depth`` frames ahead of registration: the main process spends its time in KISS-ICP (which holds the
    GIL, so a thread would not overlap), loop closure and the pose graph. Results are identical to the
    in-process front end (same code on the same scans in the same order).

    Args:
        dataset: picklable dataset (sent to the worker).
        frames: frame indices in processing order.
        config: resolved configuration.
        warmup: frame processed before ``frames`` so that matching continues from it (resume), or None.
        depth: frames the worker may run ahead.
    """

    def __init__(self, dataset: Dataset, frames: list[int], config: Config, warmup: int | None = None, depth: int = 4) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # never fork a process that holds torch/TBB thread pools
        self._q = ctx.Queue(maxsize=depth)
        self._stop = ctx.Event()
        self._proc = ctx.Process(
            target=_frontend_worker, args=(dataset, list(frames), config, warmup, self._q, self._stop), daemon=True
        )
        self._proc.start()
        self._done = False

    def get(self, frame: int) -> tuple[Scan, FrontendFrame]:
        """The scan and front-end result of ``frame`` (the next one in order).

        Raises:
            DataError: the worker could not read the scan (the caller skips the frame, as in process).
            RunError: the worker crashed or sent another frame.
        """
        import queue

        while True:
            try:
                item = self._q.get(timeout=5.0)
                break
            except queue.Empty:
                if not self._proc.is_alive():
                    raise RunError(f"front-end worker exited (code {self._proc.exitcode}) before frame {frame:06d}") from None
        if item is None:
            self._done = True
            raise RunError(f"front-end worker finished before frame {frame:06d}")
        got, front, err = item
        if got == "crash":
            self._done = True
            raise RunError(f"front-end worker failed:\n{err}")
        if got != frame:
            raise RunError(f"front-end worker sent frame {got}, expected {frame:06d}")
        if front is None:
            raise DataError(str(err))
        return front

    def close(self) -> None:
        """Stop the worker (drains its queue so it can exit) and wait for it."""
        import queue

        self._stop.set()
        deadline = time.perf_counter() + 10.0
        while self._proc.is_alive() and time.perf_counter() < deadline:
            try:
                self._q.get(timeout=0.2)
            except queue.Empty:
                pass
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join(timeout=5.0)
        self._q.close()


def _loop_worker(config: Config, in_q: Any, out_q: Any) -> None:
    """Worker process of :class:`AsyncLoopCloser`: ``(scan, instances, graph, T_world_lidar)`` keyframes in,
    ``(frame, decisions)`` out; ``None`` in ends it (answered by ``None``); a crash sends ``("crash", traceback)``."""
    import signal
    import traceback

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        from sgm_odometry.loop_closure import LoopCloser

        closer = LoopCloser(config.loop_closure, make_matcher(config))
        while True:
            item = in_q.get()
            if item is None:
                break
            scan, inst, graph, T, down, final = item
            out_q.put((scan.frame_index, closer.add_keyframe(scan, inst, graph, T, scan_downsampled_m=down, final=final)))
        out_q.put(None)
    except BaseException:  # noqa: BLE001 - reported to the main process, which raises
        out_q.put(("crash", traceback.format_exc()))


class AsyncLoopCloser:
    """The pipeline's loop closer in a worker process: keyframe selection stays here (same selector, so the
    keyframes are the same), keyframe storage, retrieval and verification run there, off the registration's
    critical path. :meth:`add_frame` returns the decisions that have arrived so far (for earlier keyframes);
    :meth:`drain` waits for the rest. Decisions are the in-process ones, only reported later; the pose graph
    receives each accepted loop when it arrives.
    """

    def __init__(self, config: Config) -> None:
        import multiprocessing as mp

        from sgm_odometry.loop_closure.keyframes import KeyframeSelector

        lc = config.loop_closure
        self.selector = KeyframeSelector(lc.keyframe_distance_m, lc.keyframe_rotation_deg, lc.keyframe_max_frame_gap)
        ctx = mp.get_context("spawn")
        self._in, self._out = ctx.Queue(), ctx.Queue()
        self._proc = ctx.Process(target=_loop_worker, args=(config, self._in, self._out), daemon=True)
        self._proc.start()
        self._pending = 0

    def _take(self, item: Any) -> list[Any]:
        if item is None or item[0] == "crash":
            raise RunError(f"loop-closure worker failed:\n{'' if item is None else item[1]}")
        self._pending -= 1
        return list(item[1])

    def add_frame(
        self,
        scan: Any,
        instances: Any,
        graph: Any,
        T_world_lidar: NDArray[np.float64],
        *,
        scan_downsampled_m: NDArray[np.float64] | None = None,
        matcher_encoding: Any | None = None,
        final: bool = False,
    ) -> tuple[bool, list[Any]]:
        """As ``LoopCloser.add_frame``; ``matcher_encoding`` is not sent (the worker's matcher encodes)."""
        import queue

        keyframe = self.selector.update(scan.frame_index, T_world_lidar, force=final)
        if keyframe:
            self._in.put((scan, instances, graph, np.asarray(T_world_lidar, dtype=np.float64), scan_downsampled_m,
                          final))
            self._pending += 1
        decisions: list[Any] = []
        while self._pending:
            try:
                decisions += self._take(self._out.get_nowait())
            except queue.Empty:
                break
        return keyframe, decisions

    def drain(self) -> list[Any]:
        """Block until every keyframe sent so far is verified; returns their decisions."""
        import queue

        decisions: list[Any] = []
        while self._pending:
            try:
                decisions += self._take(self._out.get(timeout=5.0))
            except queue.Empty:
                if not self._proc.is_alive():
                    raise RunError(f"loop-closure worker exited (code {self._proc.exitcode}) with keyframes pending") from None
        return decisions

    def close(self) -> None:
        """Stop the worker (pending keyframes are dropped) and wait for it."""
        if self._proc.is_alive():
            self._in.put(None)
            self._proc.join(timeout=10.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5.0)


def _check_config_for_resume(run_dir: Path, config: Config) -> None:
    stored = load_config(run_dir / "config.yaml")
    if stored != config:
        raise RunError(
            f"{run_dir / 'config.yaml'}: the run was started with another config; resume with the same --config "
            "or start a new run"
        )


def run_sequence(
    dataset: Dataset,
    config: Config,
    out: Path | None,
    runs_base: Path = Path("runs"),
    resume: bool = False,
    logger_factory: Callable[[Path, bool], Any] | None = None,
    progress: ProgressFn | None = None,
    max_frames: int | None = None,
) -> RunSummary:
    """Process every frame of ``dataset`` (or the first ``max_frames``) and write the run directory.

    Corrupt or unreadable scans midway are skipped: the frame is recorded in stats.csv with path ``skipped``
    and the reason, and the odometry continues from the next scan (KISS-ICP's motion model bridges the gap).
    Ctrl-C stops cleanly: everything written so far stays valid and ``resume=True`` continues.
    ``logger_factory(run_dir, append)`` builds the FrameLogger (a rerun recording in the run directory;
    ``append`` when resuming). ``auto`` settings are decided for the dataset first (``resolve_for_dataset``;
    the run's config.yaml holds the decided values).
    """
    config = resolve_for_dataset(config, bool(getattr(dataset, "simulated", False)))
    run_dir = make_run_dir(out, runs_base, resume=resume)
    state = read_resume_state(run_dir) if resume else None
    if resume:
        _check_config_for_resume(run_dir, config)
    else:
        (run_dir / "config.yaml").write_text(dump_config(config))
    frames = dataset.frame_indices if max_frames is None else dataset.frame_indices[:max_frames]
    indexed = not (len(frames) and frames[0] == 0 and np.all(np.diff(frames) == 1))
    writer = RunWriter(run_dir, dataset.calib, indexed=indexed, resume=state)
    logger = logger_factory(run_dir, resume) if logger_factory is not None else None
    done = set(writer.frames_written)
    todo = [int(f) for f in frames if int(f) not in done]
    workers = len(todo) >= PREFETCH_MIN_FRAMES
    matcher = make_matcher(config)
    loop_closer: Any = None
    if workers and config.loop_closure.worker_process and config.loop_closure.enabled:
        loop_closer = AsyncLoopCloser(config)
    else:
        loop_closer = make_loop_closer(config, matcher)
    pipeline = SlamPipeline(
        config,
        matcher=matcher,
        loop_closer=loop_closer,
        pose_graph_factory=make_pose_graph(config),
        logger=logger,
    )
    if state is not None and len(state.frame_indices):
        pipeline.restore(state.frame_indices, state.poses_lidar, dataset.scan)
    fallback = sum(1 for r in (state.stats_rows if state else []) if r.get("path") == "kiss_icp")
    skipped = 0
    rejected = 0
    totals_ms: list[float] = []
    positions: dict[int, NDArray[np.float64]] = {}
    if state is not None:
        positions = {int(f): p[:3, 3].copy() for f, p in zip(state.frame_indices, state.poses_lidar)}
    t0 = time.perf_counter()
    last_opt_write = -np.inf  # when the optimised pose files were last rewritten
    interrupted = False
    prefetch: FrontendPrefetch | None = None
    if config.frontend.prefetch_worker and workers:
        warmup = int(state.frame_indices[-1]) if state is not None and len(state.frame_indices) else None
        prefetch = FrontendPrefetch(dataset, todo, config, warmup=warmup)
    try:
        for k, frame in enumerate(todo):
            t_wait = time.perf_counter()
            front = None
            try:
                if prefetch is not None:
                    scan, front = prefetch.get(frame)
                else:
                    scan = dataset.scan(frame)
            except DataError as err:
                log.warning("frame %06d skipped: %s", frame, err)
                skipped += 1
                if progress:
                    progress(k + 1, len(todo), None)
                continue
            got_ms = (time.perf_counter() - t_wait) * 1e3  # in process: loading; with the worker: blocked on it
            res = pipeline.process(scan, front, final=k == len(todo) - 1)
            if front is not None:  # the worker's load time is in res.times_ms; the wait is on the critical path
                res.times_ms["wait"] = got_ms
            else:
                res.times_ms["load"] = got_ms
            res.times_ms["total"] = res.times_ms.get("total", 0.0) + (got_ms if front is not None else 0.0)
            row = res.stats_row(scan.timestamp_s)
            writer.write_frame(frame, res.T_world_lidar, row)
            for d in res.loops:
                writer.loops.write(
                    LoopRecord(d.query_frame, d.match_frame, d.accepted, d.score, d.n_matches, d.reason, d.T_match_query)
                )
                rejected += not d.accepted
            if res.loops and any(d.accepted for d in res.loops):
                # the whole optimised trajectory is rewritten (~0.1 s at 4500 frames): at most every
                # backend.write_interval_s, and at the end (also after Ctrl-C)
                now = time.perf_counter()
                if now - last_opt_write >= config.backend.write_interval_s:
                    opt = pipeline.optimised_trajectory()
                    if opt is not None:
                        writer.write_optimised(*opt)
                    last_opt_write = now
            fallback += res.path == "kiss_icp"
            totals_ms.append(res.times_ms.get("total", 0.0))
            positions[frame] = res.T_world_lidar[:3, 3].copy()  # 24 B per frame, for drawing loop edges
            if logger is not None:
                _log_frame(logger, scan, res, positions)
            if progress:
                progress(k + 1, len(todo), res)
    except KeyboardInterrupt:
        interrupted = True
        log.warning("interrupted: partial output in %s is valid; continue with --resume", run_dir)
    finally:
        if prefetch is not None:
            prefetch.close()
    try:
        if not interrupted:
            for d in pipeline.finish_loops():  # decisions of the last keyframes (asynchronous loop closer)
                writer.loops.write(
                    LoopRecord(d.query_frame, d.match_frame, d.accepted, d.score, d.n_matches, d.reason, d.T_match_query)
                )
                rejected += not d.accepted
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if isinstance(loop_closer, AsyncLoopCloser):
            loop_closer.close()
    wall = time.perf_counter() - t0
    opt = pipeline.optimised_trajectory(final=not interrupted)
    if opt is not None and len(opt[0]):
        writer.write_optimised(*opt)
    writer.close()
    if logger is not None:
        if opt is not None and len(opt[0]):
            logger.log_optimized_trajectory(int(opt[0][-1]), opt[1])
        logger.close()
    frames_done = np.array(writer.frames_written, dtype=np.int64)
    from sgm_odometry.io.poses import read_kitti_poses

    odo = read_kitti_poses(run_dir / "odometry_lidar_kitti.txt", frame="lidar", validate=False).poses if len(frames_done) else np.zeros((0, 4, 4))
    summary = RunSummary(
        run_dir=run_dir,
        frames=int(len(frames_done)),
        frames_skipped=skipped,
        fallback_frames=int(fallback),
        wall_s=wall,
        fps=(len(totals_ms) / wall) if wall > 0 else 0.0,
        per_frame_ms_median=float(np.median(totals_ms)) if totals_ms else 0.0,
        loops_accepted=len(pipeline.loops_accepted),
        loops_rejected=rejected,
        frame_indices=frames_done,
        odometry_poses_lidar=odo,
        optimised_poses_lidar=None if opt is None else opt[1],
        interrupted=interrupted,
    )
    (run_dir / "summary.json").write_text(json.dumps(summary.to_json(), indent=2) + "\n")
    return summary


def _log_frame(logger: Any, scan: Any, res: FrameResult, positions: dict[int, NDArray[np.float64]]) -> None:
    from sgm_odometry.geometry.se3 import transform_points

    logger.log_frame(res.frame_index, res.T_world_lidar, scan.xyz, scan.semantic_raw, scan.timestamp_s)
    if res.instances is not None:
        inst = res.instances
        edges = res.graph.edges if res.graph is not None else None
        logger.log_instances(res.frame_index, inst.centroids_m, inst.class_ids, inst.class_names, edges, inst.extents_m)
        m = res.matches
        if m is not None and len(m) and res.prev_instances is not None and res.T_world_prev is not None:
            src = transform_points(res.T_world_lidar, inst.centroids_m[m.pairs[:, 0]])
            dst = transform_points(res.T_world_prev, res.prev_instances.centroids_m[m.pairs[:, 1]])
            logger.log_matches(res.frame_index, src, dst, m.scores)
        else:
            logger.log_matches(res.frame_index, np.zeros((0, 3)), np.zeros((0, 3)))
    for d in res.loops:
        p_m = positions.get(d.match_frame, res.T_world_lidar[:3, 3])
        logger.log_loop(res.frame_index, d.match_frame, d.query_frame, d.accepted, d.reason, p_m, res.T_world_lidar[:3, 3])
    logger.log_scalars(
        res.frame_index,
        {**{f"time/{k}_ms": v for k, v in res.times_ms.items()}, "count/instances": res.n_instances, "count/matches": res.n_matches},
    )
