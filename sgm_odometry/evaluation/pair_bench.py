"""Pair-registration benchmark (DeepSGM paper §IV): instance correspondences + RANSAC/Kabsch (coarse) + ICP
(fine), side by side with plain point-to-plane ICP from identity and two-frame KISS-ICP, on the same pairs.

Frames and conventions
    A pair ``(i, j)`` is registered with source = frame j and target = frame i: every estimate is ``T_i_j``
    (4, 4), mapping LiDAR points of frame j into the LiDAR frame of frame i. Ground truth is
    ``inv(T_world_lidar[i]) @ T_world_lidar[j]`` from the sequence's poses (LiDAR frame).
    With ``yaw_source_deg`` the source scan is turned by that angle about its z axis before anything is
    computed from it (instances, clouds, descriptors): a reverse-direction revisit when 180. Estimates are
    turned back, so every reported ``T_i_j`` and error refers to the original frames.

Ground truth refinement (FCGF protocol)
    KITTI's GT is not consistent between visits of the same place (loop pair 00: 000052/004501 is ~0.26 m off
    in height). With ``refine_gt`` ``auto`` pairs more than ``refine_gt_min_gap`` frames apart (loop pairs) are
    judged against GT refined by point-to-plane ICP started from GT; ``always`` refines every pair, ``never``
    none. A refinement is kept only when ICP succeeds and moves GT by less than the RR thresholds
    (2 m / 5 deg); otherwise the raw GT is used and the pair says so.

Metrics (``sgm_odometry.evaluation.pairs``)
    RTE [cm]; RRE [deg] as the paper's sum of |Euler angles| and the geodesic angle; success = RRE(Euler sum)
    < 5 deg and RTE < 2 m; RR = successes / pairs, a pair without an estimate counting as a failure. Means
    and medians of RTE/RRE are over successful pairs (the FCGF/GeoTransformer convention; a failed pair's
    error would dominate any mean); ``*_all`` variants are over every pair with an estimate.
    IP / IR (β = ``semantics.gt_match_radius_m``, 1 m) of the correspondences handed to RANSAC against
    :func:`~sgm_odometry.semantics.gt_correspondences` under the judging GT, as the mean over pairs (IP over
    pairs with at least one correspondence, IR over pairs with at least one GT correspondence).
    ``accepted`` is each method's own verdict without GT (``registration.pipeline.verdict`` thresholds of
    ``registration``); KISS-ICP has no verdict of its own, so it is judged by the same overlap checks on its
    result (without the coarse checks).

Timing
    ``ms`` per pair (wall): correspondences + coarse + ICP on clouds prepared once per frame (voxel grids and normals),
    so every method is timed on the same prepared input; per-frame preparation (instance extraction, graph,
    descriptors, cloud preparation) is reported separately. KISS-ICP's time is its two ``register`` calls
    (it voxelises internally). The correspondence step also reports its thread CPU time (``match_cpu_ms``),
    which a busy machine inflates less than wall time.
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.config import Config
from sgm_odometry.errors import DataError
from sgm_odometry.evaluation.pairs import (
    RR_MAX_RRE_DEG,
    RR_MAX_RTE_M,
    inlier_precision,
    inlier_recall,
    pair_metrics,
)
from sgm_odometry.geometry.se3 import se3_inverse
from sgm_odometry.types import InstanceGraph, Instances, Matches, Scan

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

RefineGt = Literal["auto", "always", "never"]
#: baseline names, in table order
BASELINES = ("icp", "kiss_icp")


# ------------------------------------------------------------------------------------------------ pairs file


def parse_pairs(text: str, source: str = "<pairs>") -> NDArray[np.int64]:
    """Parse a pairs file: one ``i j`` (two non-negative frame indices) per line; ``#`` comments and blank
    lines are ignored. Returns (P, 2) int64 rows ``(i, j)`` (target i, source j).

    Raises:
        DataError: a line without exactly two integer columns (naming the line), or no pairs at all.
    """
    rows: list[tuple[int, int]] = []
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        cols = line.replace(",", " ").split()
        if len(cols) != 2:
            raise DataError(f"{source}:{n}: expected 2 columns 'i j', got {len(cols)}: {raw.strip()!r}")
        try:
            i, j = int(cols[0]), int(cols[1])
        except ValueError:
            raise DataError(f"{source}:{n}: frame indices must be integers, got {raw.strip()!r}") from None
        if i < 0 or j < 0:
            raise DataError(f"{source}:{n}: frame indices must be >= 0, got {raw.strip()!r}")
        rows.append((i, j))
    if not rows:
        raise DataError(f"{source}: no pairs (write one 'i j' per line)")
    return np.asarray(rows, dtype=np.int64).reshape(-1, 2)


def check_pairs_present(
    pairs: NDArray[np.int64], frames: Iterable[int], n_poses: int | None, source: str = "<pairs>"
) -> None:
    """DataError naming the first pair whose frame has no scan, or no GT pose (``n_poses`` poses)."""
    have = {int(f) for f in frames}
    for k, (i, j) in enumerate(np.asarray(pairs).reshape(-1, 2).tolist()):
        for f in (i, j):
            if f not in have:
                lo, hi = (min(have), max(have)) if have else (0, -1)
                raise DataError(
                    f"{source}: pair {k + 1} ({i} {j}): frame {f:06d} is not present "
                    f"({len(have)} scans, indices {lo}..{hi})"
                )
            if n_poses is not None and f >= n_poses:
                raise DataError(f"{source}: pair {k + 1} ({i} {j}): no GT pose for frame {f} ({n_poses} poses)")


# ------------------------------------------------------------------------------------------------ frames


def yaw_matrix(yaw_deg: float) -> Array:
    """(4, 4) rotation by ``yaw_deg`` about z."""
    a = np.radians(float(yaw_deg))
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return T


@dataclass(frozen=True)
class FrameData:
    """One frame prepared for every method.

    Attributes:
        frame: frame index.
        yaw_deg: the scan was turned by this about z (0: as recorded); everything below is in the turned frame.
        points: (N, 4) float32 scan (x, y, z [m], intensity) in the (turned) LiDAR frame.
        instances: semantic instances of the scan.
        graph: their kNN graph.
        prepared: ``registration.fine.PreparedCloud`` of the scan (voxel grids + normals).
        descriptor: ``loop_closure.descriptor.GraphDescriptor`` (None when not needed).
        prep_ms: wall times [ms] of ``instances`` (extraction + graph), ``descriptor``, ``cloud``.
    """

    frame: int
    yaw_deg: float
    points: NDArray[np.float32]
    instances: Instances
    graph: InstanceGraph
    prepared: Any
    descriptor: Any = None
    prep_ms: dict[str, float] = field(default_factory=dict, compare=False)


def turn_scan(scan: Scan, yaw_deg: float) -> Scan:
    """The scan with its points turned by ``yaw_deg`` about z (labels unchanged)."""
    if yaw_deg == 0.0:
        return scan
    R = yaw_matrix(yaw_deg)[:3, :3].astype(np.float32)
    pts = scan.points.copy()
    pts[:, :3] = pts[:, :3] @ R.T
    return replace(scan, points=pts)


def prepare_frame(scan: Scan, config: Config, yaw_deg: float = 0.0, with_descriptor: bool = True) -> FrameData:
    """Instances, graph, ICP cloud (and descriptors) of one labelled scan, turned by ``yaw_deg`` first."""
    from sgm_odometry.registration.fine import prepare_cloud
    from sgm_odometry.semantics import build_graph, extract_instances

    s = turn_scan(scan, yaw_deg)
    ms: dict[str, float] = {}
    t0 = time.perf_counter()
    inst = extract_instances(s, config.semantics)
    graph = build_graph(inst, config.semantics.graph_knn)
    ms["instances"] = 1e3 * (time.perf_counter() - t0)
    desc = None
    if with_descriptor:
        from sgm_odometry.loop_closure.descriptor import DescriptorParams, compute_descriptor

        t0 = time.perf_counter()
        desc = compute_descriptor(inst, DescriptorParams.from_config(config.loop_closure.descriptor))
        ms["descriptor"] = 1e3 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    prepared = prepare_cloud(s.points, config.registration.fine)
    ms["cloud"] = 1e3 * (time.perf_counter() - t0)
    return FrameData(int(scan.frame_index), float(yaw_deg), s.points, inst, graph, prepared, desc, ms)


class FrameCache:
    """LRU cache of :class:`FrameData` keyed by (frame, yaw); ``load(frame) -> Scan`` reads a scan."""

    def __init__(self, load: Callable[[int], Scan], config: Config, size: int = 48, with_descriptor: bool = True) -> None:
        self._load = load
        self._config = config
        self._size = max(2, int(size))
        self._with_descriptor = with_descriptor
        self._cache: OrderedDict[tuple[int, float], FrameData] = OrderedDict()
        self.prep_ms: list[dict[str, float]] = []

    def get(self, frame: int, yaw_deg: float = 0.0) -> FrameData:
        key = (int(frame), float(yaw_deg))
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        fd = prepare_frame(self._load(int(frame)), self._config, yaw_deg, self._with_descriptor)
        self.prep_ms.append(fd.prep_ms)
        self._cache[key] = fd
        while len(self._cache) > self._size:
            self._cache.popitem(last=False)
        return fd


# ------------------------------------------------------------------------------------------------ correspondences


class CorrespondenceSource(Protocol):
    """Putative instance correspondences source (X) -> target (Y); ``name`` is reported as the method."""

    name: str

    def __call__(self, source: FrameData, target: FrameData) -> Matches: ...


class DescriptorCorrespondences:
    """Weight-free correspondences from the loop-closure instance descriptors (many-to-many, top-k)."""

    name = "descriptor"

    def __init__(self, config: Config) -> None:
        from sgm_odometry.loop_closure.descriptor import DescriptorParams

        self.params = DescriptorParams.from_config(config.loop_closure.descriptor)

    def __call__(self, source: FrameData, target: FrameData) -> Matches:
        from sgm_odometry.loop_closure.descriptor import propose_correspondences

        if source.descriptor is None or target.descriptor is None:
            raise ValueError("descriptor correspondences need frames prepared with descriptors")
        return propose_correspondences(source.instances, source.descriptor, target.instances, target.descriptor, self.params)


class MatcherCorrespondences:
    """DeepSGM correspondences from a loaded matcher (anything with ``match_detailed``): RANSAC gets the
    registration candidates (``matching.registration_top_k`` / ``_min_prob``: each instance's most probable
    partners; the hard matches when top_k is 0); ``last_hard`` keeps the hard mutual matches (``P_ij > T``),
    on which IP / IR are measured as in the paper."""

    name = "deepsgm"

    def __init__(self, matcher: Any, top_k: int = 0, min_prob: float = 0.0) -> None:
        self.matcher = matcher
        self.top_k = int(top_k)
        self.min_prob = float(min_prob)
        self.last_status = ""
        self.last_hard: Matches | None = None

    def __call__(self, source: FrameData, target: FrameData) -> Matches:
        res = self.matcher.match_detailed(source.instances, source.graph, target.instances, target.graph)
        self.last_status = str(res.status)
        self.last_hard = res.matches
        return res.candidates(self.top_k, self.min_prob) if self.top_k > 0 else res.matches


class UnionCorrespondences:
    """Union of DeepSGM matches and descriptor proposals (RANSAC picks the consistent subset), as the loop
    closer's ``correspondences: both``."""

    name = "deepsgm+descriptor"

    def __init__(self, matcher: Any, config: Config) -> None:
        mc = config.matching
        self.matcher = MatcherCorrespondences(matcher, mc.registration_top_k, mc.registration_min_prob)
        self.descriptor = DescriptorCorrespondences(config)
        self.last_hard: Matches | None = None

    def __call__(self, source: FrameData, target: FrameData) -> Matches:
        from sgm_odometry.loop_closure.closer import merge_matches

        out = merge_matches(self.matcher(source, target), self.descriptor(source, target),
                            len(source.instances), len(target.instances))
        self.last_hard = self.matcher.last_hard
        return out


# ------------------------------------------------------------------------------------------------ one pair


@dataclass(frozen=True)
class BenchOptions:
    """Benchmark settings.

    Attributes:
        refine_gt: ``auto`` (pairs more than ``refine_gt_min_gap`` frames apart), ``always`` or ``never``.
        refine_gt_min_gap: frame gap above which ``auto`` refines GT (default 100: loop pairs, not odometry).
        yaw_source_deg: turn every source scan by this about z before registration (180: reverse revisit).
        baselines: also run plain ICP from identity and two-frame KISS-ICP.
    """

    refine_gt: RefineGt = "auto"
    refine_gt_min_gap: int = 100
    yaw_source_deg: float = 0.0
    baselines: bool = True


def _judge(T_gt: Array, T_est: Array | None) -> dict[str, Any]:
    if T_est is None:
        return {"rte_cm": None, "rre_deg": None, "rre_geodesic_deg": None, "success": False}
    m = pair_metrics(T_gt, T_est)
    return {
        "rte_cm": float(100.0 * m["rte_m"][0]),
        "rre_deg": float(m["rre_deg"][0]),
        "rre_geodesic_deg": float(m["rre_geodesic_deg"][0]),
        "success": bool(m["success"][0]),
    }


def refine_ground_truth(
    source: FrameData, target: FrameData, T_target_source_gt: Array, config: Config
) -> tuple[Array, dict[str, Any]]:
    """GT refined by ICP started from GT (frames of ``source``/``target``), with what happened.

    Returns (T, info): T is the refined GT when ICP succeeded and moved GT by less than 2 m / 5 deg, else the
    given GT; info has ``gt_refined`` (bool), ``gt_refine_delta_cm``, ``gt_refine_delta_deg`` and, when the
    refinement was discarded, ``gt_refine_note``.
    """
    from sgm_odometry.evaluation.pairs import rotation_angle_robust_rad
    from sgm_odometry.registration.fine import refine_icp

    fine = refine_icp(source.prepared, target.prepared, T_target_source_gt, config.registration.fine)
    d = se3_inverse(T_target_source_gt) @ fine.T_target_source
    dt_m = float(np.linalg.norm(d[:3, 3]))
    dr_deg = float(np.degrees(rotation_angle_robust_rad(d[:3, :3])))
    info: dict[str, Any] = {"gt_refined": False, "gt_refine_delta_cm": 100.0 * dt_m, "gt_refine_delta_deg": dr_deg}
    if not fine.ok:
        info["gt_refine_note"] = f"ICP from GT failed ({fine.reason}); raw GT used"
        return T_target_source_gt, info
    if dt_m >= RR_MAX_RTE_M or dr_deg >= RR_MAX_RRE_DEG:
        info["gt_refine_note"] = f"ICP from GT moved it {dt_m:.2f} m / {dr_deg:.2f} deg; raw GT used"
        return T_target_source_gt, info
    info["gt_refined"] = True
    info["gt_refine_fitness"] = float(fine.fitness)
    return fine.T_target_source, info


def _ip_ir(source: FrameData, target: FrameData, matches: Matches, T_t_s_gt: Array, beta_m: float) -> dict[str, Any]:
    from sgm_odometry.semantics import gt_correspondences

    gt = gt_correspondences(source.instances, target.instances, se3_inverse(T_t_s_gt), radius_m=beta_m)
    p = np.asarray(matches.pairs, dtype=np.int64).reshape(-1, 2)
    n_pred = int(p.shape[0])
    if n_pred:
        src = source.instances.centroids_m[p[:, 0]]
        tgt = target.instances.centroids_m[p[:, 1]]
        ip = inlier_precision(src, tgt, T_t_s_gt, beta_m)
        n_inl = int(round(ip * n_pred))
    else:
        ip, n_inl = float("nan"), 0
    ir = inlier_recall(p, gt.pairs)
    return {
        "ip": None if not np.isfinite(ip) else float(ip),
        "ir": None if not np.isfinite(ir) else float(ir),
        "n_correct_matches": n_inl,
        "n_gt_correspondences": int(len(gt)),
    }


def _kiss_two_frames(target: FrameData, source: FrameData, config: Config) -> tuple[Array, float]:
    """KISS-ICP on two frames: register the target (frame i, the world origin), then the source (frame j)."""
    from sgm_odometry.registration.kiss import KissOdometry

    t0 = time.perf_counter()
    odo = KissOdometry(config.odometry.kiss_icp)
    odo.register(target.points)
    T = odo.register(source.points)
    return T, 1e3 * (time.perf_counter() - t0)


def bench_pair(
    i: int,
    j: int,
    target: FrameData,
    source: FrameData,
    T_i_j_gt: Array,
    correspondences: CorrespondenceSource,
    config: Config,
    options: BenchOptions = BenchOptions(),
) -> dict[str, Any]:
    """Register one pair with every method and judge it.

    Args:
        i, j: frame indices (target i, source j).
        target: frame i, as recorded.
        source: frame j, turned by ``options.yaw_source_deg`` (``source.yaw_deg`` must match).
        T_i_j_gt: (4, 4) GT mapping frame-j points into frame i (original frames, LiDAR).
        correspondences: instance correspondence source.
        config: root configuration (``registration``, ``semantics``, ``odometry.kiss_icp``).
        options: benchmark settings.

    Returns:
        dict with ``i``, ``j``, ``frame_gap``, ``gt_distance_m``, GT refinement info, ``main`` and ``coarse``
        records (``T_i_j``, errors, ``success``, ``accepted``, ``n_matches``, ``method``, ``ms``, ...) and,
        with baselines, ``icp`` and ``kiss_icp`` records.
    """
    from sgm_odometry.registration.fine import overlap_measures, refine_icp
    from sgm_odometry.registration.pipeline import register_pair, verdict

    reg = config.registration
    Y = yaw_matrix(source.yaw_deg)  # T_turned_original of the source
    Y_inv = se3_inverse(Y)
    T_gt = np.asarray(T_i_j_gt, dtype=np.float64)
    gap = abs(int(j) - int(i))
    out: dict[str, Any] = {
        "i": int(i),
        "j": int(j),
        "frame_gap": gap,
        "gt_distance_m": float(np.linalg.norm(T_gt[:3, 3])),
        "yaw_source_deg": float(source.yaw_deg),
        "n_instances_i": len(target.instances),
        "n_instances_j": len(source.instances),
    }
    refine = options.refine_gt == "always" or (options.refine_gt == "auto" and gap > options.refine_gt_min_gap)
    T_judge_turned = T_gt @ Y_inv  # maps turned-source points into frame i
    if refine:
        T_judge_turned, info = refine_ground_truth(source, target, T_judge_turned, config)
        out.update(info)
    else:
        out["gt_refined"] = False
    T_judge = T_judge_turned @ Y
    out["T_i_j_gt"] = T_gt
    out["T_i_j_judge"] = T_judge
    refined = bool(out["gt_refined"])

    def back(T_turned: Array | None) -> Array | None:
        return None if T_turned is None else np.asarray(T_turned, dtype=np.float64) @ Y

    def judge(T_est: Array | None) -> dict[str, Any]:
        j_ = _judge(T_judge, T_est)
        if refined:  # errors against the raw GT as well, for reference
            raw = _judge(T_gt, T_est)
            j_.update(rte_cm_raw_gt=raw["rte_cm"], rre_deg_raw_gt=raw["rre_deg"], success_raw_gt=raw["success"])
        return j_

    # --- instance method
    t0, c0 = time.perf_counter(), time.thread_time()
    matches = correspondences(source, target)  # what RANSAC gets (registration candidates)
    match_ms = 1e3 * (time.perf_counter() - t0)
    match_cpu_ms = 1e3 * (time.thread_time() - c0)
    hard = getattr(correspondences, "last_hard", None)
    hard = matches if hard is None else hard  # the matcher's own matches: IP / IR and n_matches
    res = register_pair(
        source.prepared,
        target.prepared,
        source_instances=source.instances,
        target_instances=target.instances,
        matches=matches,
        T_target_source_init=None,
        config=reg,
    )
    co = res.coarse
    n_inl = int(co.n_inliers) if co is not None else 0
    quality = {"match_ms": match_ms, "match_cpu_ms": match_cpu_ms, **{f"{k}_ms": v for k, v in res.timings_ms.items()}}
    main_T = back(res.T_target_source) if res.method != "none" else None
    out["main"] = {
        "T_i_j": main_T,
        **judge(main_T),
        "accepted": bool(res.accepted),
        "n_matches": int(len(hard)),
        "n_candidates": int(len(matches)),
        "n_ransac_inliers": n_inl,
        "method": f"{correspondences.name}+ransac+icp" if res.method != "none" else "none",
        "quality": float(res.quality),
        "reason": res.reason,
        "ms": match_ms + sum(v for k, v in res.timings_ms.items() if k != "prepare"),
        "timings_ms": quality,
    }
    coarse_T = back(co.T_target_source) if co is not None and co.success else None
    coarse_acc = bool(co is not None and co.success and co.n_inliers >= reg.min_coarse_inliers)
    out["coarse"] = {
        "T_i_j": coarse_T,
        **judge(coarse_T),
        "accepted": coarse_acc,
        "n_matches": int(len(hard)),
        "n_candidates": int(len(matches)),
        "n_ransac_inliers": n_inl,
        "method": f"{correspondences.name}+ransac" if coarse_T is not None else "none",
        "reason": None if coarse_T is not None else (co.reason if co is not None else "no coarse step"),
        "ms": match_ms + float(res.timings_ms.get("coarse", 0.0)),
    }
    out["matching"] = _ip_ir(source, target, hard, T_judge_turned, config.semantics.gt_match_radius_m)
    if co is not None and co.success and co.n_inliers:
        inl = Matches(
            np.asarray(matches.pairs)[co.inlier_indices], np.asarray(matches.scores)[co.inlier_indices],
            np.zeros(0, np.int64), np.zeros(0, np.int64),
        )
        out["matching"]["ip_ransac_inliers"] = _ip_ir(
            source, target, inl, T_judge_turned, config.semantics.gt_match_radius_m
        )["ip"]
    else:
        out["matching"]["ip_ransac_inliers"] = None

    if not options.baselines:
        return out
    # --- plain point-to-plane ICP from identity
    t0 = time.perf_counter()
    fine = refine_icp(source.prepared, target.prepared, np.eye(4), reg.fine)
    icp_ms = 1e3 * (time.perf_counter() - t0)
    acc, q, why = verdict(fine, None, reg)
    icp_T = back(fine.T_target_source) if fine.ok else None
    out["icp"] = {
        "T_i_j": icp_T,
        **judge(icp_T),
        "accepted": bool(acc),
        "n_matches": 0,
        "method": "icp",
        "quality": float(q),
        "reason": why,
        "ms": icp_ms,
    }
    # --- KISS-ICP, two frames: i then j
    T_kiss_turned, kiss_ms = _kiss_two_frames(target, source, config)
    m = overlap_measures(source.prepared, target.prepared, T_kiss_turned, reg.fine)
    from sgm_odometry.registration.fine import FineResult

    kf = FineResult(
        T_target_source=T_kiss_turned, fitness=m["overlap_source"], inlier_rmse_m=m["inlier_rmse_m"],
        overlap_source=m["overlap_source"], overlap_target=m["overlap_target"],
        structure_overlap=m["structure_overlap"], translation_constraint=m["translation_constraint"],
        icp_fitness=m["overlap_source"], icp_inlier_rmse_m=m["inlier_rmse_m"], delta_translation_m=0.0,
        delta_rotation_deg=0.0, n_source_points=len(source.prepared), n_target_points=len(target.prepared),
        plane_rmse_m=m["plane_rmse_m"],
    )
    acc, q, why = verdict(kf, None, reg)
    kiss_T = back(T_kiss_turned)
    out["kiss_icp"] = {
        "T_i_j": kiss_T,
        **judge(kiss_T),
        "accepted": bool(acc),
        "n_matches": 0,
        "method": "kiss_icp",
        "quality": float(q),
        "reason": why,
        "ms": kiss_ms,
    }
    return out


# ------------------------------------------------------------------------------------------------ summary


def _mean(v: Sequence[float]) -> float | None:
    return float(np.mean(v)) if len(v) else None


def _median(v: Sequence[float]) -> float | None:
    return float(np.median(v)) if len(v) else None


def summarize_method(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """RR and error statistics of one method's per-pair records (``rte_cm``, ``rre_deg``, ``success`` ...)."""
    n = len(records)
    ok = [r for r in records if r["success"]]
    est = [r for r in records if r["rte_cm"] is not None]
    acc = [r for r in records if r["accepted"]]
    return {
        "n_pairs": n,
        "rr_pct": 100.0 * len(ok) / n if n else None,
        "rte_cm_mean": _mean([r["rte_cm"] for r in ok]),
        "rte_cm_median": _median([r["rte_cm"] for r in ok]),
        "rre_deg_mean": _mean([r["rre_deg"] for r in ok]),
        "rre_deg_median": _median([r["rre_deg"] for r in ok]),
        "rre_geodesic_deg_mean": _mean([r["rre_geodesic_deg"] for r in ok]),
        "rte_cm_mean_all": _mean([r["rte_cm"] for r in est]),
        "rre_deg_mean_all": _mean([r["rre_deg"] for r in est]),
        "n_estimated": len(est),
        "accepted_pct": 100.0 * len(acc) / n if n else None,
        "accepted_but_failed": int(sum(1 for r in acc if not r["success"])),
        "succeeded_but_rejected": int(sum(1 for r in ok if not r["accepted"])),
        "ms_per_pair_median": _median([r["ms"] for r in records]),
    }


def summarize(pairs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Benchmark summary of :func:`bench_pair` outputs: top-level keys for the instance method after ICP
    (``rr_pct``, ``rte_cm_mean``, ``rre_deg_mean``, ``rre_geodesic_deg_mean``, ``ip_pct``, ``ir_pct``,
    ``ms_per_pair_median`` ...), ``coarse`` (same for the coarse step) and ``baselines`` {``icp``, ``kiss_icp``}."""
    main = summarize_method([p["main"] for p in pairs])
    m = [p["matching"] for p in pairs]
    ip = [x["ip"] for x in m if x["ip"] is not None]
    ir = [x["ir"] for x in m if x["ir"] is not None]
    ipr = [x["ip_ransac_inliers"] for x in m if x["ip_ransac_inliers"] is not None]
    n_pred = sum(p["main"]["n_matches"] for p in pairs)
    n_good = sum(x["n_correct_matches"] for x in m)
    out: dict[str, Any] = {
        **main,
        "ip_pct": 100.0 * float(np.mean(ip)) if ip else None,
        "ir_pct": 100.0 * float(np.mean(ir)) if ir else None,
        "ip_pooled_pct": 100.0 * n_good / n_pred if n_pred else None,
        "ip_ransac_inliers_pct": 100.0 * float(np.mean(ipr)) if ipr else None,
        "matches_per_pair_mean": float(np.mean([p["main"]["n_matches"] for p in pairs])) if pairs else None,
        "gt_correspondences_per_pair_mean": float(np.mean([x["n_gt_correspondences"] for x in m])) if pairs else None,
        "match_ms_median": _median([p["main"]["timings_ms"]["match_ms"] for p in pairs]),
        "match_cpu_ms_median": _median([p["main"]["timings_ms"]["match_cpu_ms"] for p in pairs]),
        "n_gt_refined": int(sum(1 for p in pairs if p.get("gt_refined"))),
    }
    out["coarse"] = summarize_method([p["coarse"] for p in pairs])
    out["baselines"] = {b: summarize_method([p[b] for p in pairs]) for b in BASELINES if pairs and b in pairs[0]}
    return out


def pair_rows(pairs: Sequence[dict[str, Any]], key: str) -> list[dict[str, Any]]:
    """Per-pair JSON rows ``{i, j, T_i_j, rte_cm, rre_deg, rre_geodesic_deg, success, accepted, n_matches,
    method, ms, ...}`` of one method (``main``, ``coarse``, ``icp``, ``kiss_icp``)."""
    rows = []
    for p in pairs:
        r = p[key]
        row = {"i": p["i"], "j": p["j"], **{k: v for k, v in r.items() if k != "timings_ms"}}
        if key == "main":
            row.update(
                gt_distance_m=p["gt_distance_m"],
                frame_gap=p["frame_gap"],
                gt_refined=p["gt_refined"],
                ip=p["matching"]["ip"],
                ir=p["matching"]["ir"],
                n_gt_correspondences=p["matching"]["n_gt_correspondences"],
                n_instances_i=p["n_instances_i"],
                n_instances_j=p["n_instances_j"],
                timings_ms=r.get("timings_ms"),
            )
            for k in ("gt_refine_delta_cm", "gt_refine_delta_deg", "gt_refine_note"):
                if k in p:
                    row[k] = p[k]
        rows.append(row)
    return rows


def run_pair_bench(
    load_scan: Callable[[int], Scan],
    poses_lidar: Array,
    pairs: NDArray[np.int64],
    correspondences: CorrespondenceSource,
    config: Config,
    options: BenchOptions = BenchOptions(),
    cache_size: int = 48,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run the benchmark on ``pairs`` (P, 2) ``(i, j)`` of one sequence.

    Args:
        load_scan: ``frame -> Scan`` with labels (e.g. ``KittiDataset.scan``).
        poses_lidar: (F, 4, 4) GT ``T_world_lidar`` indexed by frame.
        pairs: (P, 2) int frame indices, target i and source j.
        correspondences: instance correspondence source (DeepSGM matches or descriptor proposals).
        config: root configuration.
        options: benchmark settings.
        cache_size: prepared frames kept in memory.
        progress: called with (done, total) after each pair.

    Returns:
        the summary of :func:`summarize` plus ``pairs`` (rows of the instance method after ICP), ``coarse``
        with its ``pairs``, ``baselines`` {name: summary with ``pairs``}, ``frame_prep_ms_median`` per stage
        and ``options``.
    """
    P = np.asarray(poses_lidar, dtype=np.float64)
    need_desc = isinstance(correspondences, DescriptorCorrespondences | UnionCorrespondences)
    cache = FrameCache(load_scan, config, cache_size, with_descriptor=need_desc)
    results = []
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    for k, (i, j) in enumerate(pairs.tolist()):
        tgt = cache.get(i)
        src = cache.get(j, options.yaw_source_deg)
        T_gt = se3_inverse(P[i]) @ P[j]
        results.append(bench_pair(i, j, tgt, src, T_gt, correspondences, config, options))
        if progress is not None:
            progress(k + 1, len(pairs))
    summary = summarize(results)
    summary["pairs"] = pair_rows(results, "main")
    summary["coarse"]["pairs"] = pair_rows(results, "coarse")
    for b in summary["baselines"]:
        summary["baselines"][b]["pairs"] = pair_rows(results, b)
    stages = sorted({k for d in cache.prep_ms for k in d})
    summary["frame_prep_ms_median"] = {s: _median([d[s] for d in cache.prep_ms if s in d]) for s in stages}
    summary["instances_per_frame_mean"] = float(
        np.mean([p["n_instances_i"] for p in results] + [p["n_instances_j"] for p in results])
    ) if results else None
    summary["options"] = {
        "refine_gt": options.refine_gt,
        "refine_gt_min_gap": options.refine_gt_min_gap,
        "yaw_source_deg": options.yaw_source_deg,
        "baselines": options.baselines,
        "correspondences": correspondences.name,
    }
    return summary


def table_rows(summary: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """(method label, summary) rows in table order: instance method after ICP, coarse only, baselines."""
    name = summary.get("options", {}).get("correspondences", "instances")
    rows = [(f"{name}+ransac+icp", summary), (f"{name}+ransac (coarse)", summary["coarse"])]
    for b in BASELINES:
        if b in summary.get("baselines", {}):
            rows.append(({"icp": "icp (identity)", "kiss_icp": "kiss-icp (2 frames)"}[b], summary["baselines"][b]))
    return rows


__all__ = [
    "BASELINES",
    "BenchOptions",
    "CorrespondenceSource",
    "DescriptorCorrespondences",
    "FrameCache",
    "FrameData",
    "MatcherCorrespondences",
    "UnionCorrespondences",
    "bench_pair",
    "check_pairs_present",
    "parse_pairs",
    "prepare_frame",
    "refine_ground_truth",
    "run_pair_bench",
    "summarize",
    "summarize_method",
    "table_rows",
    "turn_scan",
    "yaw_matrix",
]

