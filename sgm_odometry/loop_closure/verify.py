"""Geometric verification of loop candidates, independent of the learned matcher.

:class:`GeometricVerifier` registers a query keyframe against a candidate keyframe from scratch (no
odometry prior, so drifted and reverse-direction revisits work):

1. correspondences: proposed from the per-instance descriptors
   (:func:`~sgm_odometry.loop_closure.descriptor.propose_correspondences`), or given by the caller
   (e.g. DeepSGM matches, :meth:`GeometricVerifier.verify_matches`);
2. coarse: RANSAC + Kabsch on the matched centroids (``sgm_odometry.registration.coarse.register_instances``);
3. fine: coarse-to-fine point-to-plane ICP on the stored downsampled scans
   (``sgm_odometry.registration.fine.refine_icp``);
4. verdict: ``sgm_odometry.registration.pipeline.verdict`` (RANSAC inliers, ICP fitness, structure
   overlap, translation constraint, inlier RMSE, coarse/fine agreement) with the loop thresholds of
   ``LoopVerifyConfig.registration``, plus ``max_translation_m``: a loop edge between keyframes farther
   apart than that is rejected even when the registration looks right (the evaluation protocol counts
   accepted loops with GT distance > 20 m as false, and long-baseline edges are the riskiest).

Frames: query = source, candidate = target; ``T_candidate_query`` maps query LiDAR points into the
candidate's LiDAR frame (the loop edge between the two keyframe poses).
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.config import LoopDescriptorConfig, LoopVerifyConfig
from sgm_odometry.loop_closure.descriptor import DescriptorParams, propose_correspondences
from sgm_odometry.loop_closure.keyframes import Keyframe
from sgm_odometry.registration.coarse import register_instances
from sgm_odometry.registration.fine import FineResult, PreparedCloud, prepare_cloud, refine_icp
from sgm_odometry.registration.pipeline import verdict
from sgm_odometry.types import Matches

log = logging.getLogger(__name__)

Array = NDArray[np.float64]


@dataclass(frozen=True)
class VerificationResult:
    """Outcome of verifying one (query, candidate) keyframe pair.

    Attributes:
        accepted: True when the pair is accepted as a loop.
        T_candidate_query: (4, 4) float64 estimate mapping query LiDAR points into the candidate LiDAR frame,
            or None when no transform was estimated (rejected before registration).
        score: confidence in [0, 1] (geometric verification: ``min(fitness, structure_overlap)`` of ICP; 0 when
            ICP did not run).
        reason: ``accepted``, ``coarse_failed: <registration reason>``, or the failed checks with their numbers
            (e.g. ``fitness 0.310 < 0.5; structure_overlap 0.120 < 0.35``).
        n_matches: correspondences that supported the transform (RANSAC inliers; 0 when none).
        details: named numbers of the checks (``n_proposals``, ``coarse_inliers``, ``fitness``, ...).
    """

    accepted: bool
    T_candidate_query: Array | None
    score: float
    reason: str
    n_matches: int
    details: dict[str, float] = field(default_factory=dict, compare=False)


def _fine_details(fine: FineResult) -> dict[str, float]:
    """The ICP figures a verification reports in ``VerificationResult.details``."""
    return {
        "fitness": fine.fitness,
        "overlap_target": fine.overlap_target,
        "structure_overlap": fine.structure_overlap,
        "translation_constraint": fine.translation_constraint,
        "inlier_rmse_m": fine.inlier_rmse_m,
        "plane_rmse_m": fine.plane_rmse_m,
        "icp_delta_translation_m": fine.delta_translation_m,
        "icp_delta_rotation_deg": fine.delta_rotation_deg,
    }


class GeometricVerifier:
    """Default verify callable: descriptor-proposed correspondences + RANSAC/Kabsch + ICP + thresholds.

    Callable as ``verifier(query, candidate) -> VerificationResult``. Keeps up to ``prepared_cache_size``
    keyframe clouds prepared for ICP (voxel grids + normals), keyed by ``keyframe_id``.

    Args:
        config: verification settings.
        descriptor_config: descriptor settings used for proposals (defaults when None).
    """

    def __init__(self, config: LoopVerifyConfig | None = None, descriptor_config: LoopDescriptorConfig | None = None) -> None:
        self.config = config or LoopVerifyConfig()
        self.params = DescriptorParams.from_config(descriptor_config or LoopDescriptorConfig())
        self._cache: OrderedDict[int, PreparedCloud] = OrderedDict()

    def _prepared(self, kf: Keyframe) -> PreparedCloud:
        if kf.keyframe_id < 0:
            return prepare_cloud(kf.scan_xyz_m, self.config.registration.fine)
        hit = self._cache.get(kf.keyframe_id)
        if hit is not None:
            self._cache.move_to_end(kf.keyframe_id)
            return hit
        pc = prepare_cloud(kf.scan_xyz_m, self.config.registration.fine)
        self._cache[kf.keyframe_id] = pc
        while len(self._cache) > self.config.prepared_cache_size:
            self._cache.popitem(last=False)
        return pc

    def propose(self, query: Keyframe, candidate: Keyframe) -> Matches:
        """Descriptor-proposed correspondences (query instances X, candidate instances Y)."""
        return propose_correspondences(
            query.instances, query.descriptor, candidate.instances, candidate.descriptor, self.params
        )

    def __call__(self, query: Keyframe, candidate: Keyframe) -> VerificationResult:
        return self.verify_matches(query, candidate, self.propose(query, candidate))

    def _too_far(self, T_candidate_query: Array, details: dict[str, float]) -> str | None:
        """The ``max_translation_m`` check of a loop transform (records ``translation_m`` in ``details``)."""
        t_loop = float(np.linalg.norm(T_candidate_query[:3, 3]))
        details["translation_m"] = t_loop
        if t_loop > self.config.max_translation_m:
            return f"too far: loop translation {t_loop:.1f} m > max_translation_m {self.config.max_translation_m}"
        return None

    def verify_seeded(self, query: Keyframe, candidate: Keyframe, T_candidate_query_init: Array) -> VerificationResult:
        """Verify from a transform estimate instead of correspondences: ICP from ``T_candidate_query_init``
        ((4, 4), query points into the candidate frame), the ICP checks of the verdict, ICP may move the seed by
        at most ``max_coarse_fine_translation_m`` / ``max_coarse_fine_rotation_deg``, and ``max_translation_m``.
        ``n_matches`` of the result is 0 (no correspondences were used)."""
        reg = self.config.registration
        T0 = np.asarray(T_candidate_query_init, dtype=np.float64)
        fine = refine_icp(self._prepared(query), self._prepared(candidate), T0, reg.fine)
        details = _fine_details(fine)
        accepted, quality, reason = verdict(fine, None, reg)
        fails = [] if accepted else [str(reason)]
        if fine.delta_translation_m > reg.max_coarse_fine_translation_m:
            fails.append(f"icp moved the seed by {fine.delta_translation_m:.2f} m > {reg.max_coarse_fine_translation_m}")
        if fine.delta_rotation_deg > reg.max_coarse_fine_rotation_deg:
            fails.append(f"icp rotated the seed by {fine.delta_rotation_deg:.2f} deg > {reg.max_coarse_fine_rotation_deg}")
        T = fine.T_target_source if fine.ok else T0
        far = self._too_far(T, details)
        if far:
            fails.append(far)
        ok = not fails
        return VerificationResult(ok, T, float(quality), "accepted" if ok else "; ".join(fails), 0, details)

    def verify_matches(self, query: Keyframe, candidate: Keyframe, matches: Matches) -> VerificationResult:
        """Verify with given correspondences (``pairs[:, 0]`` query instances, ``pairs[:, 1]`` candidate ones)."""
        reg = self.config.registration
        details: dict[str, float] = {"n_proposals": float(len(matches))}
        coarse = register_instances(query.instances, candidate.instances, matches, reg.coarse)
        details["coarse_inliers"] = float(coarse.n_inliers)
        details["coarse_rmse_m"] = float(coarse.rmse_m)
        if not coarse.success:
            return VerificationResult(False, None, 0.0, f"coarse_failed: {coarse.reason}", 0, details)
        if coarse.n_inliers < reg.min_coarse_inliers:  # cheap early exit; verdict() checks it again
            return VerificationResult(
                False,
                coarse.T_target_source,
                0.0,
                f"coarse inliers {coarse.n_inliers} < {reg.min_coarse_inliers}",
                coarse.n_inliers,
                details,
            )
        t_coarse = float(np.linalg.norm(coarse.T_target_source[:3, 3]))
        if t_coarse > self.config.max_translation_m + reg.max_coarse_fine_translation_m:  # ICP could not fix it
            return VerificationResult(
                False,
                coarse.T_target_source,
                0.0,
                f"too far: coarse loop translation {t_coarse:.1f} m > max_translation_m {self.config.max_translation_m}",
                coarse.n_inliers,
                details,
            )
        fine = refine_icp(self._prepared(query), self._prepared(candidate), coarse.T_target_source, reg.fine)
        details.update(_fine_details(fine))
        accepted, quality, reason = verdict(fine, coarse, reg)
        T = fine.T_target_source if fine.ok else coarse.T_target_source
        far = self._too_far(T, details)
        if far:
            reason = far if accepted else f"{reason}; {far}"
            accepted = False
        return VerificationResult(
            bool(accepted), T, float(quality), "accepted" if accepted else str(reason), coarse.n_inliers, details
        )
