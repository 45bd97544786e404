"""Loop detection: retrieve candidates for a keyframe by descriptor (plus an optional odometry radius), verify.

Candidates for a query keyframe are keyframes at least ``min_frame_gap`` frames older that are

* among the ``top_k`` best by local match score (mutual same-class instance-descriptor matches,
  :func:`~sgm_odometry.loop_closure.descriptor.local_match_score` >= ``min_local_score``) of the
  ``rerank_top_n`` most similar by global descriptor (matrix product; similarity >= ``min_similarity``), OR
* within ``radius_m`` of the query's odometry position (current database poses; at most ``radius_top_k``,
  most similar first; ``radius_m = 0`` turns this source off).

Retrieval never needs the poses, so drifted and reverse-direction revisits are found. Candidates are
verified most similar first by an injected ``verify(query, candidate) -> VerificationResult`` callable
(default: :class:`~sgm_odometry.loop_closure.verify.GeometricVerifier`), best local score first; at most ``max_verifications`` per
query, stopping after ``max_accepted`` accepted loops. Every verified candidate is returned, accepted or
rejected with its reason.

Drift plausibility (``max_drift_fraction > 0``): a verified loop is still rejected when the correction it
implies to the odometry, ``inv(T_cand_query_odometry) @ T_candidate_query``, exceeds
``max_drift_base_m + max_drift_fraction * path`` in translation or ``max_drift_rotation_deg +
max_drift_deg_per_100m * path / 100`` in rotation, with ``path`` the odometry path length between the two
keyframes. The bound grows with the distance driven, so drifted revisits pass; it stops perceptual aliases
(two far-apart places that register well) from entering the pose graph.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable, Literal

import numpy as np
from numpy.typing import NDArray

from dataclasses import replace

from sgm_odometry.config import LoopClosureConfig
from sgm_odometry.geometry.se3 import rotation_angle_rad, se3_inverse
from sgm_odometry.loop_closure.descriptor import DescriptorParams, local_match_score
from sgm_odometry.loop_closure.keyframes import Keyframe, KeyframeDatabase

if TYPE_CHECKING:
    from sgm_odometry.loop_closure.verify import VerificationResult
    from sgm_odometry.io.loops_csv import LoopRecord

log = logging.getLogger(__name__)

VerifyFn = Callable[[Keyframe, Keyframe], "VerificationResult"]
CandidateSource = Literal["descriptor", "radius", "both"]


@dataclass(frozen=True)
class LoopCandidate:
    """A retrieved (query, candidate) keyframe pair before verification.

    Attributes:
        query_keyframe, candidate_keyframe: keyframe ids (``candidate_keyframe`` in the database).
        query_frame, candidate_frame: their frame indices.
        similarity: global descriptor similarity in [0, 1].
        local_score: local match score in [0, 1] (the verification order).
        source: how it was retrieved: ``descriptor``, ``radius`` or ``both``.
        odometry_distance_m: distance of the two keyframes' current pose estimates [m].
    """

    query_keyframe: int
    candidate_keyframe: int
    query_frame: int
    candidate_frame: int
    similarity: float
    local_score: float
    source: CandidateSource
    odometry_distance_m: float


@dataclass(frozen=True)
class LoopResult:
    """A verified candidate. ``verification.T_candidate_query`` is the loop edge when accepted."""

    candidate: LoopCandidate
    verification: "VerificationResult"

    @property
    def accepted(self) -> bool:
        return bool(self.verification.accepted)

    def to_record(self) -> "LoopRecord":
        """The row for ``loops.csv`` (:class:`sgm_odometry.io.loops_csv.LoopRecord`; match = candidate)."""
        from sgm_odometry.io.loops_csv import LoopRecord

        v = self.verification
        return LoopRecord(
            query_frame=self.candidate.query_frame,
            match_frame=self.candidate.candidate_frame,
            accepted=bool(v.accepted),
            score=float(v.score),
            n_matches=int(v.n_matches),
            reason=f"{v.reason} (sim {self.candidate.similarity:.3f}, local {self.candidate.local_score:.3f}, "
            f"{self.candidate.source})",
            T_match_query=v.T_candidate_query,
        )


@dataclass(frozen=True)
class LoopDetection:
    """All loop decisions for one query keyframe.

    Attributes:
        query_frame: the query's frame index.
        candidates: every retrieved candidate, in verification order (best local score first); those beyond
            ``max_verifications`` or after ``max_accepted`` acceptances were not verified.
        accepted: verified and accepted.
        rejected: verified and rejected (reason in ``verification.reason``).
    """

    query_frame: int
    candidates: tuple[LoopCandidate, ...]
    accepted: tuple[LoopResult, ...]
    rejected: tuple[LoopResult, ...]


class LoopDetector:
    """Retrieves and verifies loop candidates against a :class:`KeyframeDatabase`.

    Args:
        config: loop-closure settings.
        database: the keyframes (the query may already be in it; it is excluded by ``min_frame_gap``).
        verify: ``verify(query, candidate) -> VerificationResult``; None builds the default
            :class:`~sgm_odometry.loop_closure.verify.GeometricVerifier` (open3d ICP) on first use.
    """

    def __init__(
        self, config: LoopClosureConfig | None = None, database: KeyframeDatabase | None = None, verify: VerifyFn | None = None
    ) -> None:
        self.config = config or LoopClosureConfig()
        self.database = database if database is not None else KeyframeDatabase()
        self._verify = verify
        self.params = DescriptorParams.from_config(self.config.descriptor)

    @property
    def verify(self) -> VerifyFn:
        if self._verify is None:
            from sgm_odometry.loop_closure.verify import GeometricVerifier

            self._verify = GeometricVerifier(self.config.verify, self.config.descriptor)
        return self._verify

    def candidates(self, query: Keyframe, T_world_query: NDArray[np.float64] | None = None) -> list[LoopCandidate]:
        """Retrieve candidates for ``query`` (see the module docstring), best local score first.

        Args:
            query: the query keyframe.
            T_world_query: (4, 4) current pose of the query for the radius source (None: ``query.T_world_lidar``).
        """
        cfg = self.config
        db = self.database
        n = len(db)
        if n == 0:
            return []
        frames = db.frame_indices
        eligible = np.flatnonzero(frames <= query.frame_index - cfg.min_frame_gap)
        if eligible.size == 0:
            return []
        sims_all = db.similarities(query.descriptor.global_vec)
        sims = sims_all[eligible]
        T_q = np.asarray(query.T_world_lidar if T_world_query is None else T_world_query, dtype=np.float64)
        dist = np.linalg.norm(db.poses[eligible, :3, 3] - T_q[:3, 3], axis=1)

        order = np.argsort(-sims, kind="stable")
        pre = order[sims[order] >= cfg.min_similarity][: cfg.rerank_top_n]
        by_radius = np.zeros(0, dtype=np.int64)
        if cfg.radius_m > 0 and cfg.radius_top_k > 0:
            by_radius = order[dist[order] <= cfg.radius_m][: cfg.radius_top_k]
        local: dict[int, float] = {}
        for c in np.union1d(pre, by_radius).tolist():
            kf = db[int(eligible[c])]
            local[c] = local_match_score(query.instances, query.descriptor, kf.instances, kf.descriptor, self.params)
        ranked = sorted((c for c in pre.tolist() if local[c] >= cfg.min_local_score), key=lambda c: -local[c])
        desc_set, rad_set = set(ranked[: cfg.top_k]), set(by_radius.tolist())
        chosen = sorted(desc_set | rad_set, key=lambda c: (-local[c], -float(sims[c])))
        out = []
        for c in chosen:
            src: CandidateSource = "both" if (c in desc_set and c in rad_set) else ("descriptor" if c in desc_set else "radius")
            kid = int(eligible[c])
            out.append(
                LoopCandidate(
                    query_keyframe=int(query.keyframe_id),
                    candidate_keyframe=kid,
                    query_frame=int(query.frame_index),
                    candidate_frame=int(frames[kid]),
                    similarity=float(sims[c]),
                    local_score=float(local[c]),
                    source=src,
                    odometry_distance_m=float(dist[c]),
                )
            )
        return out

    def implausible_drift(
        self,
        query: Keyframe,
        candidate_keyframe: int,
        T_candidate_query: NDArray[np.float64] | None,
        T_world_query: NDArray[np.float64] | None = None,
    ) -> str | None:
        """None when the loop's implied odometry correction is within the drift bound, else the reason."""
        cfg = self.config
        if cfg.max_drift_fraction <= 0 or T_candidate_query is None:
            return None
        db = self.database
        T_q = np.asarray(query.T_world_lidar if T_world_query is None else T_world_query, dtype=np.float64)
        T_odom = se3_inverse(db.poses[candidate_keyframe]) @ T_q  # candidate <- query by odometry
        E = se3_inverse(T_odom) @ np.asarray(T_candidate_query, dtype=np.float64)
        if 0 <= query.keyframe_id < len(db):
            path_q = float(db.path_lengths_m[query.keyframe_id])
        else:
            path_q = db.path_length_to(query.T_world_lidar)
        path = max(0.0, path_q - float(db.path_lengths_m[candidate_keyframe]))
        dt = float(np.linalg.norm(E[:3, 3]))
        dr = float(np.degrees(rotation_angle_rad(E[:3, :3])))
        t_max = cfg.max_drift_base_m + cfg.max_drift_fraction * path
        r_max = cfg.max_drift_rotation_deg + cfg.max_drift_deg_per_100m * path / 100.0
        if dt > t_max or dr > r_max:
            return (
                f"implausible drift: loop implies an odometry correction of {dt:.1f} m / {dr:.1f} deg after "
                f"{path:.0f} m of path (allowed {t_max:.1f} m / {r_max:.1f} deg)"
            )
        return None

    def retarget(
        self,
        query: Keyframe,
        candidate: LoopCandidate,
        result: "VerificationResult",
        T_world_query: NDArray[np.float64] | None = None,
    ) -> tuple[LoopCandidate, "VerificationResult"]:
        """Move an accepted loop to the keyframe nearest the query among the matched keyframe's neighbours.

        Retrieval ranks by appearance, so the matched keyframe can be one that lies farther from the query than
        its neighbours (a short crossing: matched 3.1 m away, a neighbour 1.6 m). The query's position follows
        from the loop transform and the matched keyframe's pose; the neighbours within
        ``retarget_window_keyframes`` (and ``min_frame_gap`` older than the query) are placed by their poses,
        which agree locally. When one is at least ``retarget_min_gain_m`` nearer, ICP from the implied seed
        re-verifies the loop there (``verify_seeded`` of the verify callable; the drift bound applies again).
        The loop moves only when that is accepted; otherwise, or without ``verify_seeded``, it stays as it was.
        """
        cfg = self.config
        seeded = getattr(self.verify, "verify_seeded", None)
        T_cq = result.T_candidate_query
        if cfg.retarget_window_keyframes <= 0 or seeded is None or T_cq is None:
            return candidate, result
        db = self.database
        kid = candidate.candidate_keyframe
        lo = max(0, kid - cfg.retarget_window_keyframes)
        hi = min(len(db) - 1, kid + cfg.retarget_window_keyframes)
        ids = np.arange(lo, hi + 1)
        ids = ids[db.frame_indices[ids] <= query.frame_index - cfg.min_frame_gap]
        if ids.size < 2:
            return candidate, result
        T_world_q = db.poses[kid] @ np.asarray(T_cq, dtype=np.float64)
        dist = np.linalg.norm(db.poses[ids, :3, 3] - T_world_q[:3, 3], axis=1)
        d_now = float(np.linalg.norm(np.asarray(T_cq)[:3, 3]))
        best = int(ids[int(np.argmin(dist))])
        d_best = float(dist.min())
        if best == kid or d_best > d_now - cfg.retarget_min_gain_m:
            return candidate, result
        res = seeded(query, db[best], se3_inverse(db.poses[best]) @ T_world_q)
        if res.accepted:
            why = self.implausible_drift(query, best, res.T_candidate_query, T_world_query)
            if why is not None:
                res = replace(res, accepted=False, reason=why)
        if not res.accepted:
            log.debug("loop retarget %d -> %d rejected (%s); kept %d", query.frame_index, int(db.frame_indices[best]),
                      res.reason, candidate.candidate_frame)
            return candidate, result
        d_new = float(np.linalg.norm(res.T_candidate_query[:3, 3]))  # type: ignore[index]
        T_q = np.asarray(query.T_world_lidar if T_world_query is None else T_world_query, dtype=np.float64)
        moved = replace(candidate, candidate_keyframe=best, candidate_frame=int(db.frame_indices[best]),
                        odometry_distance_m=float(np.linalg.norm(db.poses[best, :3, 3] - T_q[:3, 3])))
        res = replace(res, n_matches=result.n_matches,
                      reason=f"accepted; retargeted from frame {candidate.candidate_frame} ({d_now:.2f} -> {d_new:.2f} m)")
        return moved, res

    def detect(self, query: Keyframe, T_world_query: NDArray[np.float64] | None = None) -> LoopDetection:
        """Retrieve candidates for ``query`` and verify them; returns accepted and rejected loops."""
        cands = self.candidates(query, T_world_query) if self.config.enabled else []
        accepted: list[LoopResult] = []
        rejected: list[LoopResult] = []
        for c in cands[: self.config.max_verifications]:
            res = self.verify(query, self.database[c.candidate_keyframe])
            if res.accepted:
                why = self.implausible_drift(query, c.candidate_keyframe, res.T_candidate_query, T_world_query)
                if why is not None:
                    res = replace(res, accepted=False, reason=why)
            if res.accepted:
                c, res = self.retarget(query, c, res, T_world_query)
            lr = LoopResult(c, res)
            if res.accepted:
                accepted.append(lr)
                log.info(
                    "loop accepted: frame %d -> %d (sim %.3f, local %.3f, %s, score %.3f)",
                    c.query_frame, c.candidate_frame, c.similarity, c.local_score, c.source, res.score,
                )
                if len(accepted) >= self.config.max_accepted:
                    break
            else:
                rejected.append(lr)
                log.debug("loop rejected: frame %d -> %d: %s", c.query_frame, c.candidate_frame, res.reason)
        return LoopDetection(query.frame_index, tuple(cands), tuple(accepted), tuple(rejected))
