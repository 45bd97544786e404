"""The loop closer the SLAM pipeline drives: keyframe selection + database + detection, one call per frame.

``LoopCloser.add_frame(scan, instances, graph, T_world_lidar)`` decides whether the frame becomes a keyframe
(travelled distance / rotation since the last one, odometry poses), stores it, retrieves and verifies loop
candidates for it, and returns ``(is_keyframe, decisions)``; each decision is a
:class:`~sgm_odometry.io.loops_csv.LoopRecord` (``query_frame, match_frame, accepted, score, n_matches,
reason, T_match_query``; ``T_match_query`` maps query LiDAR points into the matched keyframe's LiDAR frame),
the shape the pipeline's ``LoopDecision`` protocol and ``loops.csv`` expect.

Correspondences for verification (``loop_closure.correspondences``): ``descriptor`` (instance-descriptor
proposals, no network), ``matcher`` (the injected instance matcher, e.g. DeepSGM), or ``both`` (the union:
RANSAC picks the consistent subset, so an untrained or failing matcher cannot lose a loop the descriptors
find). Without a matcher, ``descriptor`` is used.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.config import Config, LoopClosureConfig
from sgm_odometry.loop_closure.descriptor import DescriptorParams
from sgm_odometry.loop_closure.detector import LoopDetection, LoopDetector
from sgm_odometry.loop_closure.keyframes import KeyframeDatabase, KeyframeSelector, make_keyframe
from sgm_odometry.types import InstanceGraph, Instances, Matches, Scan

if TYPE_CHECKING:
    from sgm_odometry.io.loops_csv import LoopRecord
    from sgm_odometry.loop_closure.keyframes import Keyframe
    from sgm_odometry.loop_closure.verify import VerificationResult

log = logging.getLogger(__name__)


class InstanceMatcherLike(Protocol):
    def match(self, inst_x: Instances, graph_x: InstanceGraph, inst_y: Instances, graph_y: InstanceGraph) -> Matches:
        ...


def merge_matches(a: Matches, b: Matches, n_x: int, n_y: int) -> Matches:
    """Union of two correspondence sets (duplicate pairs keep the higher score)."""
    pairs = np.concatenate([a.pairs.reshape(-1, 2), b.pairs.reshape(-1, 2)]).astype(np.int64)
    scores = np.concatenate([a.scores, b.scores]).astype(np.float64)
    if pairs.shape[0] == 0:
        return Matches(pairs, scores, np.arange(n_x, dtype=np.int64), np.arange(n_y, dtype=np.int64))
    order = np.lexsort((-scores, pairs[:, 1], pairs[:, 0]))
    pairs, scores = pairs[order], scores[order]
    first = np.ones(pairs.shape[0], dtype=bool)
    first[1:] = np.any(pairs[1:] != pairs[:-1], axis=1)
    pairs, scores = pairs[first], scores[first]
    return Matches(
        pairs=pairs,
        scores=scores,
        unmatched_x=np.setdiff1d(np.arange(n_x), pairs[:, 0]).astype(np.int64),
        unmatched_y=np.setdiff1d(np.arange(n_y), pairs[:, 1]).astype(np.int64),
    )


class CorrespondenceVerifier:
    """Verify callable using descriptor proposals, an instance matcher, or both (see the module docstring)."""

    def __init__(self, config: LoopClosureConfig, matcher: InstanceMatcherLike | None = None,
                 top_k: int = 0, min_prob: float = 0.0) -> None:
        from sgm_odometry.loop_closure.verify import GeometricVerifier

        self.geometric = GeometricVerifier(config.verify, config.descriptor)
        self.matcher = matcher
        #: registration candidates per instance from the matcher's soft assignment (0: its hard matches)
        self.top_k, self.min_prob = int(top_k), float(min_prob)
        self.mode = config.correspondences if matcher is not None else "descriptor"
        # matcher encodings of recently verified candidate keyframes (LRU), and the current query's encoding
        # (made by the caller, e.g. the odometry front end, which encoded the same scan): (keyframe id, encoding)
        self._encodings: OrderedDict[int, Any] = OrderedDict()
        self._encodings_max = 64
        self._query: tuple[int, Any] | None = None

    def set_query_encoding(self, keyframe_id: int, encoding: Any | None) -> None:
        """Use ``encoding`` (the matcher's ``encode_scene`` of that keyframe's instances and graph, made
        elsewhere) for keyframe ``keyframe_id`` instead of encoding it again; None forgets it."""
        self._query = None if encoding is None else (int(keyframe_id), encoding)

    def _encoding(self, kf: "Keyframe") -> Any:
        key = kf.keyframe_id
        if self._query is not None and key >= 0 and self._query[0] == key:
            return self._query[1]
        enc = self._encodings.get(key) if key >= 0 else None
        if enc is None:
            enc = self.matcher.encode_scene(kf.instances, kf.graph)  # type: ignore[union-attr]
            if key >= 0:
                self._encodings[key] = enc
                while len(self._encodings) > self._encodings_max:
                    self._encodings.popitem(last=False)
        else:
            self._encodings.move_to_end(key)
        return enc

    def _matcher_matches(self, query: "Keyframe", candidate: "Keyframe") -> Matches | None:
        if self.matcher is None or query.graph is None or candidate.graph is None:
            return None
        try:
            if hasattr(self.matcher, "encode_scene") and hasattr(self.matcher, "match_encoded"):
                # each keyframe encoded once, not once per (query, candidate) pair
                eq, ec = self._encoding(query), self._encoding(candidate)
                if self.top_k > 0 and hasattr(self.matcher, "match_encoded_detailed"):
                    # RANSAC gets the registration candidates of the soft assignment, as in pair registration
                    return self.matcher.match_encoded_detailed(eq, ec).candidates(self.top_k, self.min_prob)  # type: ignore[attr-defined]
                return self.matcher.match_encoded(eq, ec)  # type: ignore[attr-defined]
            return self.matcher.match(query.instances, query.graph, candidate.instances, candidate.graph)
        except Exception as err:  # noqa: BLE001 - a failing matcher must not stop the run; proposals remain
            log.warning("loop verification: matcher failed (%s); using descriptor proposals", err)
            return None

    def verify_seeded(self, query: "Keyframe", candidate: "Keyframe", T_candidate_query_init: NDArray[np.float64]) -> "VerificationResult":
        """ICP-only verification from a transform estimate (:meth:`GeometricVerifier.verify_seeded`)."""
        return self.geometric.verify_seeded(query, candidate, T_candidate_query_init)

    def __call__(self, query: "Keyframe", candidate: "Keyframe") -> "VerificationResult":
        nq, nc = len(query.instances), len(candidate.instances)
        if self.mode == "descriptor":
            return self.geometric(query, candidate)
        m = self._matcher_matches(query, candidate)
        if self.mode == "matcher" and m is not None:
            return self.geometric.verify_matches(query, candidate, m)
        proposals = self.geometric.propose(query, candidate)
        both = proposals if m is None else merge_matches(m, proposals, nq, nc)
        return self.geometric.verify_matches(query, candidate, both)


class LoopCloser:
    """Keyframes + loop detection for the pipeline (``add_frame``); memory grows with keyframes only.

    Args:
        config: loop-closure settings.
        matcher: optional instance matcher used as a correspondence source for verification.
    """

    def __init__(self, config: LoopClosureConfig, matcher: InstanceMatcherLike | None = None) -> None:
        self.config = config
        self.selector = KeyframeSelector(
            config.keyframe_distance_m, config.keyframe_rotation_deg, config.keyframe_max_frame_gap
        )
        self.database = KeyframeDatabase()
        self.verifier = CorrespondenceVerifier(config, matcher, config.matcher_top_k, config.matcher_min_prob)
        self.detector = LoopDetector(config, self.database, verify=self.verifier)
        self._params = DescriptorParams.from_config(config.descriptor)
        self.last_detection: LoopDetection | None = None
        #: keyframes stored since the last accepted loop (detection pauses for ``cooldown_keyframes`` of them)
        self.keyframes_since_loop: int | None = None

    def add_frame(
        self,
        scan: Scan,
        instances: Instances,
        graph: InstanceGraph | None,
        T_world_lidar: NDArray[np.float64],
        matcher_features: NDArray[np.floating] | None = None,
        *,
        scan_downsampled_m: NDArray[np.floating] | None = None,
        matcher_encoding: Any | None = None,
        final: bool = False,
    ) -> tuple[bool, list["LoopRecord"]]:
        """Offer a processed frame (odometry pose ``T_world_lidar``); returns (became a keyframe, decisions).

        Optional work already done elsewhere on this scan: ``scan_downsampled_m`` (P, 3) the scan voxelised at
        ``scan_voxel_m`` (see :func:`~sgm_odometry.loop_closure.keyframes.make_keyframe`), ``matcher_encoding``
        the matcher's ``encode_scene(instances, graph)``. ``final``: the last frame of the run; it becomes a
        keyframe and is checked for loops even during the cooldown (no later keyframe could close a revisit the
        run ends in).
        """
        if not self.selector.update(scan.frame_index, T_world_lidar, force=final):
            return False, []
        return True, self.add_keyframe(scan, instances, graph, T_world_lidar, matcher_features,
                                       scan_downsampled_m=scan_downsampled_m, matcher_encoding=matcher_encoding,
                                       final=final)

    def add_keyframe(
        self,
        scan: Scan,
        instances: Instances,
        graph: InstanceGraph | None,
        T_world_lidar: NDArray[np.float64],
        matcher_features: NDArray[np.floating] | None = None,
        *,
        scan_downsampled_m: NDArray[np.floating] | None = None,
        matcher_encoding: Any | None = None,
        final: bool = False,
    ) -> list["LoopRecord"]:
        """Store a frame already selected as a keyframe (by ``selector`` or an identical one elsewhere), detect
        and verify loops for it; returns the decisions. Optional arguments as in :meth:`add_frame`."""
        kf = self.database.add(
            make_keyframe(
                scan.frame_index,
                T_world_lidar,
                instances,
                scan.points,
                graph=graph,
                matcher_features=matcher_features,
                scan_voxel_m=self.config.scan_voxel_m,
                scan_max_range_m=self.config.scan_max_range_m,
                keep_fps_points=self.config.keep_fps_points,
                descriptor_params=self._params,
                timestamp_s=scan.timestamp_s,
                scan_downsampled_m=scan_downsampled_m,
            )
        )
        self.verifier.set_query_encoding(kf.keyframe_id, matcher_encoding)
        if not self.config.enabled:
            return []
        if self.keyframes_since_loop is not None:
            self.keyframes_since_loop += 1
            if self.keyframes_since_loop <= self.config.cooldown_keyframes and not final:
                self.last_detection = None
                return []
        det = self.detector.detect(kf)
        self.last_detection = det
        if det.accepted:
            self.keyframes_since_loop = 0
        return [r.to_record() for r in (*det.accepted, *det.rejected)]

    def nbytes(self) -> int:
        """Bytes held by the keyframe database."""
        return self.database.nbytes()


def make_loop_closer(config: Config, matcher: InstanceMatcherLike | None = None) -> LoopCloser | None:
    """The pipeline's loop closer from the root config (None when ``loop_closure.enabled`` is false)."""
    if not config.loop_closure.enabled:
        return None
    return LoopCloser(config.loop_closure, matcher)
