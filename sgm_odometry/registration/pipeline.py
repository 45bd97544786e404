"""Pair registration: instance RANSAC (coarse) + ICP (fine) + an accept verdict computed without ground truth.

Frames: ``T_target_source`` maps points of the source scan into the target scan, both in their own LiDAR
frame. For the pair benchmark's ``T_i_j`` use source = j, target = i.

The verdict (:attr:`PairResult.accepted`) is what odometry fallback and loop-closure verification rely on:
ICP overlap of the whole scan (``min_fitness``), overlap of non-ground structure in both directions
(``min_structure_overlap``; pairs that only share a road surface fail it), geometric constraint on translation
(``min_translation_constraint``; corridors where ICP can slide fail it), ICP RMSE point to point (``max_rmse_m``) and point to plane
(``max_plane_rmse_m``) and,
when instances were used, enough RANSAC inliers and agreement between the coarse and the refined transform.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.config import RegistrationConfig
from sgm_odometry.registration.coarse import CoarseResult, register_instances
from sgm_odometry.registration.fine import FineResult, PreparedCloud, prepare_cloud, refine_icp
from sgm_odometry.types import Instances, Matches

log = logging.getLogger(__name__)

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PairResult:
    """Outcome of :func:`register_pair`.

    Attributes:
        T_target_source: (4, 4) float64 best estimate (after ICP when it ran, else the coarse one, else identity).
        accepted: the registration's own verdict (no ground truth involved).
        quality: ``min(fitness, structure_overlap)`` of the ICP result in [0, 1] (0 when ICP did not run).
        method: ``instances+icp``, ``prior+icp`` or ``none``.
        reason: None when accepted, else ``"; "``-joined failed checks (e.g. ``structure_overlap 0.12 < 0.4``).
        coarse: the RANSAC result when instances were given, else None.
        fine: the ICP result when ICP ran, else None.
        n_matches: number of putative instance matches given.
        timings_ms: ``coarse``, ``prepare``, ``fine`` wall times [ms].
    """

    T_target_source: Array
    accepted: bool
    quality: float
    method: str
    reason: str | None
    coarse: CoarseResult | None = None
    fine: FineResult | None = None
    n_matches: int = 0
    timings_ms: dict[str, float] = field(default_factory=dict, compare=False)


def verdict(
    fine: FineResult, coarse: CoarseResult | None, config: RegistrationConfig
) -> tuple[bool, float, str | None]:
    """(accepted, quality, reason) of an ICP result, using the coarse result for agreement checks if given."""
    fails: list[str] = []
    if not fine.ok:
        fails.append(f"icp failed ({fine.reason})")
    if fine.fitness < config.min_fitness:
        fails.append(f"fitness {fine.fitness:.3f} < {config.min_fitness}")
    if fine.structure_overlap < config.min_structure_overlap:
        fails.append(f"structure_overlap {fine.structure_overlap:.3f} < {config.min_structure_overlap}")
    if fine.translation_constraint < config.min_translation_constraint:
        fails.append(
            f"translation_constraint {fine.translation_constraint:.4f} < {config.min_translation_constraint} "
            "(degenerate geometry)"
        )
    if config.max_rmse_m is not None and not fine.inlier_rmse_m <= config.max_rmse_m:
        fails.append(f"rmse {fine.inlier_rmse_m:.3f} m > {config.max_rmse_m}")
    if config.max_plane_rmse_m is not None and not fine.plane_rmse_m <= config.max_plane_rmse_m:
        fails.append(f"plane rmse {fine.plane_rmse_m:.3f} m > {config.max_plane_rmse_m}")
    if coarse is not None:
        if coarse.n_inliers < config.min_coarse_inliers:
            fails.append(f"coarse inliers {coarse.n_inliers} < {config.min_coarse_inliers}")
        if fine.delta_translation_m > config.max_coarse_fine_translation_m:
            fails.append(
                f"icp moved coarse by {fine.delta_translation_m:.2f} m > {config.max_coarse_fine_translation_m}"
            )
        if fine.delta_rotation_deg > config.max_coarse_fine_rotation_deg:
            fails.append(
                f"icp rotated coarse by {fine.delta_rotation_deg:.2f} deg > {config.max_coarse_fine_rotation_deg}"
            )
    quality = float(min(fine.fitness, fine.structure_overlap)) if fine.ok else 0.0
    return (not fails), quality, ("; ".join(fails) if fails else None)


def register_pair(
    source_points: PreparedCloud | NDArray[np.floating],
    target_points: PreparedCloud | NDArray[np.floating],
    *,
    source_instances: Instances | None = None,
    target_instances: Instances | None = None,
    matches: Matches | None = None,
    T_target_source_init: Array | None = None,
    config: RegistrationConfig | None = None,
) -> PairResult:
    """Register the source scan to the target scan.

    The initial estimate comes from RANSAC on the matched instances when ``matches`` (with both instance
    sets) are given and succeed; otherwise from ``T_target_source_init`` (e.g. a motion-model prediction,
    or identity); with neither, the result is a reported failure (``method`` ``none``, not accepted). ICP
    then refines it on the raw scans and :func:`verdict` decides acceptance.

    Args:
        source_points: (N, 3+) source scan [m] in its LiDAR frame, or a :class:`PreparedCloud` of it.
        target_points: (M, 3+) target scan [m] in its LiDAR frame, or a :class:`PreparedCloud` of it.
        source_instances: instances of the source scan (X in ``matches``).
        target_instances: instances of the target scan (Y in ``matches``).
        matches: putative instance correspondences (source index, target index) with scores.
        T_target_source_init: (4, 4) fallback initial estimate mapping source into target.
        config: registration settings (defaults when None).
    """
    cfg = config or RegistrationConfig()
    timings: dict[str, float] = {}
    coarse: CoarseResult | None = None
    T0: Array | None = None
    method = "none"
    n_matches = len(matches) if matches is not None else 0
    if matches is not None and source_instances is not None and target_instances is not None:
        t0 = time.perf_counter()
        coarse = register_instances(source_instances, target_instances, matches, cfg.coarse)
        timings["coarse"] = 1000 * (time.perf_counter() - t0)
        if coarse.success:
            T0, method = coarse.T_target_source, "instances+icp"
    elif matches is not None:
        log.warning("register_pair: matches given without both instance sets; ignoring the matches")
    if T0 is None and T_target_source_init is not None:
        T0, method = np.asarray(T_target_source_init, dtype=np.float64), "prior+icp"
        coarse_for_verdict = None
    else:
        coarse_for_verdict = coarse
    if T0 is None:
        reason = coarse.reason if coarse is not None else "no_initial_estimate: no instance matches and no prior"
        return PairResult(np.eye(4), False, 0.0, "none", reason, coarse, None, n_matches, timings)

    t0 = time.perf_counter()
    src = source_points if isinstance(source_points, PreparedCloud) else prepare_cloud(source_points, cfg.fine)
    tgt = target_points if isinstance(target_points, PreparedCloud) else prepare_cloud(target_points, cfg.fine)
    timings["prepare"] = 1000 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    fine = refine_icp(src, tgt, T0, cfg.fine)
    timings["fine"] = 1000 * (time.perf_counter() - t0)
    accepted, quality, reason = verdict(fine, coarse_for_verdict, cfg)
    T = fine.T_target_source if fine.ok else T0
    if coarse is not None and not coarse.success and method == "prior+icp" and reason is None:
        log.debug("coarse failed (%s); accepted from the prior", coarse.reason)
    return PairResult(T, accepted, quality, method, reason, coarse, fine, n_matches, timings)
