"""SlamPipeline: DeepSGM odometry with KISS-ICP fallback, loop closure and a pose graph.

Per scan (the verbs of :meth:`SlamPipeline.process`):

1. ``extract``: semantic instances and their kNN graph (``semantics``).
2. ``match``: instances of the current scan against the previous scan (an :class:`InstanceMatcher`:
   DeepSGM, or any other correspondence source).
3. ``register``: robust SVD on matched centroids gives ``T_prev_curr``; it seeds the fine ICP, which is
   KISS-ICP's scan-to-local-map registration (``odometry.icp_residual``: with a point-to-plane residual on
   our own voxel map by default, ``registration.planar``; or KISS-ICP's point-to-point itself). When there are too few instances or matches, the coarse step
   fails, or the ICP result leaves the instance estimate (quality check), KISS-ICP runs from its own
   constant-velocity prediction instead (the fallback). Either way KISS-ICP's local map and motion model are
   updated at the chosen pose, so switching is seamless.
4. ``close_loops``: keyframes go to a loop closer (``loop_closure``) whose accepted loops become robust
   between-factors.
5. ``optimise``: odometry edges every frame, iSAM2 when a loop is added, batch LM at the end
   (``graph_backend``).

The pipeline never imports rerun: it talks to a :class:`~sgm_odometry.viz.protocol.FrameLogger`.
Frames: ``T_world_lidar`` poses, world = LiDAR frame of the first processed scan.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.config import Config
from sgm_odometry.geometry.se3 import rotation_angle_rad, se3_inverse
from sgm_odometry.types import InstanceGraph, Instances, Matches, Scan

log = logging.getLogger(__name__)

PATH_DEEPSGM = "deepsgm"
PATH_KISS = "kiss_icp"


class InstanceMatcher(Protocol):
    """Anything that matches instance sets: ``pairs`` rows are (index in x, index in y).

    A matcher that also has ``encode_scene(instances, graph)`` and ``match_encoded(enc_x, enc_y)`` (DeepSGM)
    gets each scan encoded once: the previous scan's encoding is reused for the next match.
    """

    def match(self, inst_x: Instances, graph_x: InstanceGraph, inst_y: Instances, graph_y: InstanceGraph) -> Matches:
        ...


@dataclass(frozen=True)
class LoopDecision:
    """One loop-closure decision reported by a loop closer.

    ``T_match_query`` maps points of the query (current) scan into the matched keyframe's scan.
    """

    query_frame: int
    match_frame: int
    accepted: bool
    score: float
    n_matches: int
    reason: str
    T_match_query: NDArray[np.float64] | None = None


class LoopCloser(Protocol):
    """Keyframe bookkeeping + loop detection + verification (implemented in ``loop_closure``)."""

    def add_frame(
        self,
        scan: Scan,
        instances: Instances,
        graph: InstanceGraph,
        T_world_lidar: NDArray[np.float64],
        *,
        scan_downsampled_m: NDArray[np.float64] | None = None,
        matcher_encoding: Any | None = None,
        final: bool = False,
    ) -> tuple[bool, list[LoopDecision]]:
        """Offer a processed frame; returns (became a keyframe, loop decisions made for it).

        ``scan_downsampled_m``: the scan voxelised at ``loop_closure.scan_voxel_m`` by the odometry, or None;
        ``matcher_encoding``: the matcher's encoding of ``instances``, or None (both only save work);
        ``final``: the run's last frame (always a keyframe, checked for loops).
        """
        ...


@dataclass
class FrameResult:
    """What the pipeline did with one scan (one row of stats.csv)."""

    frame_index: int
    T_world_lidar: NDArray[np.float64]
    path: str
    reason: str
    n_points: int
    n_instances: int
    n_matches: int = 0
    n_inliers: int = 0
    keyframe: bool = False
    loops: list[LoopDecision] = field(default_factory=list)
    times_ms: dict[str, float] = field(default_factory=dict)
    matches: Matches | None = None
    instances: Instances | None = None
    graph: InstanceGraph | None = None
    prev_instances: Instances | None = None
    T_world_prev: NDArray[np.float64] | None = None

    def stats_row(self, timestamp_s: float | None) -> dict[str, Any]:
        row: dict[str, Any] = {
            "timestamp_s": "" if timestamp_s is None else timestamp_s,
            "path": self.path,
            "reason": self.reason,
            "n_points": self.n_points,
            "n_instances": self.n_instances,
            "n_matches": self.n_matches,
            "n_inliers": self.n_inliers,
            "keyframe": self.keyframe,
            "loop_candidates": len(self.loops),
            "loops_accepted": sum(d.accepted for d in self.loops),
        }
        row.update({f"t_{k}_ms": v for k, v in self.times_ms.items()})
        return row


class _Timer:
    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self._t = time.perf_counter()

    def restart(self) -> None:
        self._t = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.ms[name] = self.ms.get(name, 0.0) + (now - self._t) * 1e3
        self._t = now


def _rot_deg(T: NDArray[np.float64]) -> float:
    return float(np.degrees(rotation_angle_rad(T[:3, :3])))


@dataclass(frozen=True)
class FrontendFrame:
    """Front-end work on one scan (``extract`` + ``match`` + coarse SVD): depends only on the scan and the
    previous scan's instances, never on poses, so it can run ahead of registration (another process).

    ``T_prev_curr`` maps the current scan's LiDAR points into the previous scan's frame (None with ``reason``).
    ``times_ms`` holds ``instances`` and ``match`` [ms] as measured where the work ran.
    """

    frame_index: int
    prev_frame_index: int | None
    instances: Instances
    graph: InstanceGraph
    T_prev_curr: NDArray[np.float64] | None
    reason: str
    n_matches: int
    n_inliers: int
    matches: Matches | None
    times_ms: dict[str, float]


class Frontend:
    """Instance extraction, matching against the previous scan and robust SVD (steps 1-2 of the module docstring).

    Holds the previous scan's instances; call it on the scans in order.

    Args:
        config: resolved configuration (``semantics``, ``frontend``, ``registration.coarse``).
        matcher: instance matcher (None: every frame reports "no matcher").
    """

    def __init__(self, config: Config, matcher: InstanceMatcher | None = None) -> None:
        self.config = config
        self.matcher = matcher if config.frontend.use_matcher else None
        self._prev: tuple[int, Instances, InstanceGraph] | None = None
        self._encoded: tuple[Instances, Any] | None = None  # (instances, matcher encoding) of the latest scan

    def reset(self, prev: tuple[int, Instances, InstanceGraph] | None) -> None:
        """Continue after ``prev`` = (frame index, instances, graph) of the last processed scan (None: none)."""
        self._prev = prev

    def _encode(self, inst: Instances, graph: InstanceGraph) -> Any:
        if self._encoded is not None and self._encoded[0] is inst:
            return self._encoded[1]
        enc = self.matcher.encode_scene(inst, graph)  # type: ignore[union-attr]
        self._encoded = (inst, enc)
        return enc

    def _match(self, inst: Instances, graph: InstanceGraph, prev_inst: Instances, prev_graph: InstanceGraph) -> Matches:
        m = self.matcher
        assert m is not None
        if not (hasattr(m, "encode_scene") and hasattr(m, "match_encoded")):
            return m.match(inst, graph, prev_inst, prev_graph)
        enc_prev = self._encode(prev_inst, prev_graph)  # cached when the previous scan was matched too
        enc = self._encode(inst, graph)
        return m.match_encoded(enc, enc_prev)  # type: ignore[attr-defined]

    def encoding_of(self, inst: Instances) -> Any | None:
        """The matcher's encoding of ``inst`` when this front end made one (the latest matched scan), else None."""
        if self._encoded is not None and self._encoded[0] is inst:
            return self._encoded[1]
        return None

    def extract(self, scan: Scan) -> tuple[Instances, InstanceGraph]:
        from sgm_odometry.semantics import build_graph, extract_instances

        cfg = self.config.semantics
        if not scan.has_labels:
            inst = Instances.empty(tuple(cfg.classes), cfg.fps_points, scan.frame_index)
        else:
            inst = extract_instances(scan, cfg)
        return inst, build_graph(inst, cfg.graph_knn)

    def _coarse(
        self, inst: Instances, graph: InstanceGraph
    ) -> tuple[NDArray[np.float64] | None, str, int, int, Matches | None]:
        fe = self.config.frontend
        if self._prev is None:
            return None, "first frame", 0, 0, None
        if self.matcher is None:
            return None, "no matcher", 0, 0, None
        _, prev_inst, prev_graph = self._prev
        if len(inst) < fe.min_instances or len(prev_inst) < fe.min_instances:
            return None, f"too few instances ({len(prev_inst)} -> {len(inst)})", 0, 0, None
        from sgm_odometry.registration.coarse import register_instances

        matches = self._match(inst, graph, prev_inst, prev_graph)
        if len(matches) < fe.min_matches:
            return None, f"too few matches ({len(matches)})", len(matches), 0, matches
        coarse = register_instances(inst, prev_inst, matches, self.config.registration.coarse)
        if not coarse.success:
            return None, f"coarse failed: {coarse.reason}", len(matches), coarse.n_inliers, matches
        return coarse.T_target_source, "", len(matches), coarse.n_inliers, matches

    def __call__(self, scan: Scan) -> FrontendFrame:
        timer = _Timer()
        inst, graph = self.extract(scan)
        timer.lap("instances")
        T, reason, n_matches, n_inliers, matches = self._coarse(inst, graph)
        timer.lap("match")
        prev_index = None if self._prev is None else self._prev[0]
        self._prev = (scan.frame_index, inst, graph)
        return FrontendFrame(
            scan.frame_index, prev_index, inst, graph, T, reason, n_matches, n_inliers, matches, dict(timer.ms)
        )


class SlamPipeline:
    """Processes scans in order; see the module docstring.

    Args:
        config: resolved configuration.
        matcher: instance matcher for odometry (None: KISS-ICP only, reported per frame).
        loop_closer: loop closer (None: odometry only).
        pose_graph_factory: builds the backend (``graph_backend.PoseGraph``); None: no pose graph.
        logger: FrameLogger for rerun (None: nothing is logged).
    """

    def __init__(
        self,
        config: Config,
        matcher: InstanceMatcher | None = None,
        loop_closer: LoopCloser | None = None,
        pose_graph_factory: Callable[[], Any] | None = None,
        logger: Any | None = None,
    ) -> None:
        self.config = config
        self.matcher = matcher if config.frontend.use_matcher else None
        self.frontend = Frontend(config, matcher)
        self.loop_closer = loop_closer
        self._graph_factory = pose_graph_factory
        self.logger = logger
        self._kiss: Any | None = None
        self._graph: Any | None = None
        self._prev: tuple[int, Instances, InstanceGraph, NDArray[np.float64]] | None = None
        self.loops_accepted: list[LoopDecision] = []
        self._graph_dirty = False

    # ------------------------------------------------------------------ state
    def _ensure_components(self, T_world_lidar_initial: NDArray[np.float64] | None) -> None:
        if self._kiss is None:
            from sgm_odometry.registration.kiss import KissOdometry

            odo = self.config.odometry
            self._kiss = KissOdometry(odo.kiss_icp, T_world_lidar_initial, residual=odo.icp_residual, plane_knn=odo.plane_knn)
        if self._graph is None and self._graph_factory is not None:
            self._graph = self._graph_factory()

    def restore(
        self, frames: NDArray[np.int64], poses: NDArray[np.float64], scans: Callable[[int], Scan], n_map_frames: int = 20
    ) -> None:
        """Rebuild state after an interrupted run: odometry edges for all frames, and KISS-ICP's local map and
        motion model from the last ``n_map_frames`` scans at their recorded poses."""
        if len(frames) == 0:
            return
        self._ensure_components(poses[0])
        assert self._kiss is not None
        self._kiss.reset(poses[max(0, len(frames) - n_map_frames)])
        for k in range(max(0, len(frames) - n_map_frames), len(frames)):
            self._kiss.correct(poses[k], points=scans(int(frames[k])).points)
        if self._graph is not None:
            self._graph.add_first_pose(int(frames[0]), poses[0])
            for k in range(1, len(frames)):
                self._add_odometry_edge(int(frames[k - 1]), int(frames[k]), poses[k - 1], poses[k])
        last = scans(int(frames[-1]))
        inst, graph = self.frontend.extract(last)
        self.frontend.reset((int(frames[-1]), inst, graph))
        self._prev = (int(frames[-1]), inst, graph, poses[-1])

    # ------------------------------------------------------------------ verbs
    def process(self, scan: Scan, front: FrontendFrame | None = None, final: bool = False) -> FrameResult:
        """Register one scan, update the map, keyframes, loops and the pose graph.

        ``front``: this scan's front-end result when it was computed elsewhere (a prefetching worker that
        ran :class:`Frontend` over the same scans in order); default: computed here. ``final``: the last scan
        of the run: it becomes a keyframe and is checked for loops (a run that ends in a revisit can close it).
        """
        timer = _Timer()
        if front is None:
            front = self.frontend(scan)
            timer.ms.update(front.times_ms)
            timer.restart()
            concurrent: tuple[str, ...] = ()
        else:
            if front.frame_index != scan.frame_index:
                raise ValueError(f"front-end result of frame {front.frame_index} given for scan {scan.frame_index}")
            timer.ms.update(front.times_ms)
            concurrent = tuple(front.times_ms)  # ran in parallel: not part of this frame's critical path
        inst, graph, matches = front.instances, front.graph, front.matches
        T_prev_curr, reason, n_matches, n_inliers = front.T_prev_curr, front.reason, front.n_matches, front.n_inliers
        prev_index = None if self._prev is None else self._prev[0]
        if T_prev_curr is not None and front.prev_frame_index != prev_index:
            # the front end matched against another scan than the pipeline registered last (a scan that only
            # one side could read): its relative motion does not apply here
            T_prev_curr, reason = None, f"front end matched against frame {front.prev_frame_index}, not {prev_index}"
        if concurrent:  # keep the in-process front end in step, so it can take over at any frame
            self.frontend.reset((front.frame_index, inst, graph))
        self._ensure_components(None)
        assert self._kiss is not None
        path = PATH_KISS
        # frames since the last registered scan (> 1 after unreadable scans): the motion model spans the gap
        steps = 1 if self._prev is None else max(1, scan.frame_index - self._prev[0])
        if T_prev_curr is not None and self._prev is not None:
            T_init = self._prev[3] @ T_prev_curr
            fe = self.config.frontend
            seed: NDArray[np.float64] | None = T_init
            T_pred = self._kiss.prediction(steps)
            agree = se3_inverse(T_init) @ T_pred
            pt, pr = float(np.linalg.norm(agree[:3, 3])), _rot_deg(agree)
            if pt <= fe.seed_agree_translation_m and pr <= fe.seed_agree_rotation_deg:
                # both estimates agree: ICP from KISS-ICP's own prediction ends at the same optimum, and
                # cheaper; the instance estimate still checks the result below
                seed = T_pred
                reason = "ICP seeded by the motion model (agrees with the instance estimate)"
            elif n_inliers < fe.min_inliers_against_prediction:
                # a few-inlier instance estimate far from the motion model is more likely a wrong match
                seed = None
                reason = f"instance estimate ({n_inliers} inliers) disagrees with the motion model ({pt:.2f} m, {pr:.1f} deg)"
            if seed is None:
                est = self._kiss.estimate(scan.points, steps=steps)
            else:
                est = self._kiss.estimate(scan.points, initial_guess=seed, max_iterations=fe.seeded_icp_max_iterations,
                                          steps=steps)
                dev = se3_inverse(T_init) @ est.T_world_lidar
                dt, dr = float(np.linalg.norm(dev[:3, 3])), _rot_deg(dev)
                back = se3_inverse(T_pred) @ est.T_world_lidar
                bt, br = float(np.linalg.norm(back[:3, 3])), _rot_deg(back)
                if seed is T_init and bt <= fe.seed_agree_translation_m and br <= fe.seed_agree_rotation_deg:
                    # the instance estimate disagreed with the motion model, but ICP from it came back to the
                    # prediction: the motion model had not broken (the instances were ambiguous, e.g. a regular row
                    # of poles); ICP from the prediction is KISS-ICP's own result (sim KITTI-00 frame 1277: 16/16
                    # inliers 1.5 m off, ICP from there ended 4 cm from KISS-ICP's pose and the error stayed)
                    reason = (f"instance estimate off the motion model ({pt:.2f} m, {pr:.1f} deg) but ICP from it "
                              f"returned to the prediction ({bt:.2f} m): ICP from the prediction")
                    est = self._kiss.estimate(scan.points, steps=steps)
                elif dt <= fe.max_coarse_fine_translation_m and dr <= fe.max_coarse_fine_rotation_deg:
                    path = PATH_DEEPSGM
                else:
                    reason = f"ICP left the instance estimate ({dt:.2f} m, {dr:.1f} deg)"
                    est = self._kiss.estimate(scan.points, steps=steps)
        else:
            est = self._kiss.estimate(scan.points, steps=steps)
        self._kiss.commit(est, steps=steps)
        T_world_lidar = np.asarray(est.T_world_lidar, dtype=np.float64)
        timer.lap("register")

        keyframe, decisions = False, []
        if self.loop_closer is not None:
            # KISS-ICP voxelised this scan already: the keyframe stores that when the voxel sizes agree
            same_voxel = abs(self._kiss.frame_voxel_m - self.config.loop_closure.scan_voxel_m) < 1e-9
            keyframe, decisions = self.loop_closer.add_frame(
                scan, inst, graph, T_world_lidar,
                scan_downsampled_m=est.frame_downsample if same_voxel and len(est.frame_downsample) else None,
                matcher_encoding=self.frontend.encoding_of(inst),
                final=final,
            )
        timer.lap("loop")

        self._update_graph(scan.frame_index, T_world_lidar, decisions)
        timer.lap("backend")
        prev = self._prev
        self._prev = (scan.frame_index, inst, graph, T_world_lidar)
        times = dict(timer.ms)
        times["total"] = sum(v for k, v in times.items() if k not in concurrent)
        return FrameResult(
            frame_index=scan.frame_index,
            T_world_lidar=T_world_lidar,
            path=path,
            reason=reason,
            n_points=len(scan),
            n_instances=len(inst),
            n_matches=n_matches,
            n_inliers=n_inliers,
            keyframe=keyframe,
            loops=decisions,
            times_ms=times,
            matches=matches,
            instances=inst,
            graph=graph,
            prev_instances=None if prev is None else prev[1],
            T_world_prev=None if prev is None else prev[3],
        )

    # ------------------------------------------------------------------ backend
    def _sigmas(self, loop: bool) -> NDArray[np.float64]:
        from graph_backend.noise import pose3_sigmas

        b = self.config.backend
        if loop:
            return pose3_sigmas(rot_rad=b.loop_sigma_rot_rad, trans_m=b.loop_sigma_trans_m)
        return pose3_sigmas(rot_rad=b.odometry_sigma_rot_rad, trans_m=b.odometry_sigma_trans_m)

    def _add_odometry_edge(self, i: int, j: int, T_world_i: NDArray[np.float64], T_world_j: NDArray[np.float64]) -> None:
        assert self._graph is not None
        self._graph.add_odometry(i, j, se3_inverse(T_world_i) @ T_world_j, self._sigmas(loop=False))

    def _update_graph(self, frame: int, T_world_lidar: NDArray[np.float64], decisions: list[LoopDecision]) -> None:
        if self._graph is None:
            return
        if self._prev is None:
            self._graph.add_first_pose(frame, T_world_lidar)
        else:
            self._add_odometry_edge(self._prev[0], frame, self._prev[3], T_world_lidar)
        self._add_loops(decisions)

    def _add_loops(self, decisions: list[LoopDecision]) -> None:
        if self._graph is None:
            return
        b = self.config.backend
        for d in decisions:
            if d.accepted and d.T_match_query is not None:
                self._graph.add_loop(
                    d.match_frame, d.query_frame, d.T_match_query, self._sigmas(loop=True),
                    kernel=b.loop_kernel, kernel_param=b.loop_kernel_param,
                )
                self.loops_accepted.append(d)
                self._graph_dirty = True
        if self._graph_dirty:
            self._graph.update(return_poses=False)
            self._graph_dirty = False

    def finish_loops(self) -> list[LoopDecision]:
        """Wait for a loop closer that works asynchronously (``drain()``: decisions that arrive after their
        keyframe's frame) and add what it still reports to the pose graph; returns those decisions."""
        drain = getattr(self.loop_closer, "drain", None)
        if drain is None:
            return []
        decisions = list(drain())
        self._add_loops(decisions)
        return decisions

    def optimised_trajectory(self, final: bool = False) -> tuple[NDArray[np.int64], NDArray[np.float64]] | None:
        """(frame indices, (N,4,4) optimised ``T_world_lidar``), or None without a pose graph.

        ``final``: run iSAM2 on what is pending and, if configured, a batch Levenberg-Marquardt pass.
        """
        if self._graph is None:
            return None
        poses = self._graph.update()
        if final and self.config.backend.final_batch and self.loops_accepted:
            poses = self._graph.optimize_batch()
        return np.asarray(self._graph.keys(), dtype=np.int64), np.asarray(poses)
