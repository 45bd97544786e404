"""Evaluate one or several estimates (methods) on one or several sequences.

A *method* is one estimate per sequence (e.g. our run, KISS-ICP, ORB-SLAM2). Per sequence we compute the
devkit metric, ATE (none/SE(3)/Sim(3)), RPE per frame and per distance; across sequences the devkit metric is
pooled over all segments (not a mean of means) and ATE is pooled as the RMSE over all frames of the
per-sequence aligned errors (each sequence aligned on its own).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sgm_odometry.errors import EvaluationError
from sgm_odometry.evaluation.ate import ALIGNMENTS, Alignment, AteResult, ate_all
from sgm_odometry.evaluation.kitti_metric import (
    DEVKIT_LENGTHS_M,
    KittiMetric,
    SegmentErrors,
    concat_segments,
    kitti_segment_errors,
    summarize_segments,
    trajectory_distances_m,
)
from sgm_odometry.evaluation.rpe import RpeResult, rpe_distance, rpe_frames
from sgm_odometry.evaluation.trajectories import PosePair

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SequenceEvaluation:
    """All metrics of one estimate on one sequence (arrays kept for plots)."""

    sequence: str
    pair: PosePair
    segments: SegmentErrors
    kitti: KittiMetric | None
    kitti_note: str | None
    ate: dict[str, AteResult]
    rpe_1f: RpeResult
    rpe_dist: dict[float, RpeResult]
    gt_length_m: float


@dataclass(frozen=True)
class MethodEvaluation:
    """One method over its sequences, with the pooled devkit metric."""

    name: str
    sequences: list[SequenceEvaluation]
    kitti: KittiMetric | None
    kitti_note: str | None
    align: Alignment
    float32_devkit: bool
    loops: dict[str, Any] | None = field(default=None)


def evaluate_sequence(
    pair: PosePair, sequence: str = "", float32_devkit: bool = False, short_ok: bool = False
) -> SequenceEvaluation:
    """Metrics of one associated GT/estimate pair (camera frame). See module doc."""
    if len(pair) < 2:
        raise EvaluationError(f"{pair.name}: only {len(pair)} pose(s) in common with GT; need at least 2")
    # starts on frame indices divisible by 10 (identical to the devkit for complete 0..N-1 sequences)
    seg = kitti_segment_errors(
        pair.gt_poses, pair.est_poses, float32_devkit=float32_devkit, frame_indices=pair.frame_indices
    )
    gt_len = float(trajectory_distances_m(pair.gt_poses[:, :3, 3])[-1])
    kitti, note = None, None
    try:
        kitti = summarize_segments(seg, float32_devkit=float32_devkit, what=pair.name, gt_length_m=gt_len)
    except EvaluationError as err:
        if not short_ok:
            raise
        note = str(err)
        log.warning("%s", note)
    return SequenceEvaluation(
        sequence=sequence,
        pair=pair,
        segments=seg,
        kitti=kitti,
        kitti_note=note,
        ate=ate_all(pair.gt_poses[:, :3, 3], pair.est_poses[:, :3, 3]),
        rpe_1f=rpe_frames(pair.gt_poses, pair.est_poses, 1),
        rpe_dist=rpe_distance(pair.gt_poses, pair.est_poses),
        gt_length_m=gt_len,
    )


def evaluate_method(
    name: str,
    pairs: list[tuple[str, PosePair]],
    align: Alignment = "se3",
    float32_devkit: bool = False,
    short_ok: bool = False,
) -> MethodEvaluation:
    """Evaluate a method given ``(sequence_name, PosePair)`` per sequence; pools the devkit metric."""
    if align not in ALIGNMENTS:
        raise EvaluationError(f"unknown alignment {align!r}; use none, se3 or sim3")
    seqs = [evaluate_sequence(p, s, float32_devkit, short_ok) for s, p in pairs]
    pooled = concat_segments([s.segments for s in seqs])
    kitti, note = None, None
    try:
        kitti = summarize_segments(
            pooled, float32_devkit=float32_devkit, what=name, gt_length_m=sum(s.gt_length_m for s in seqs)
        )
    except EvaluationError as err:
        if not short_ok:
            raise
        note = str(err)
    return MethodEvaluation(
        name=name, sequences=seqs, kitti=kitti, kitti_note=note, align=align, float32_devkit=float32_devkit
    )


def _pooled_ate(seqs: list[SequenceEvaluation], align: str) -> float:
    e = np.concatenate([s.ate[align].errors_m for s in seqs])
    return float(np.sqrt(np.mean(e**2)))


def _per_length(kitti: KittiMetric | None, rpe: dict[float, list[RpeResult]]) -> list[dict[str, float]]:
    rows = []
    for k, length in enumerate(DEVKIT_LENGTHS_M):
        parts = rpe.get(float(length), [])
        tr = np.concatenate([p.trans_m for p in parts]) if parts else np.zeros(0)
        rd = np.concatenate([p.rot_deg for p in parts]) if parts else np.zeros(0)
        nan = float("nan")
        row = dict(kitti.per_length[k]) if kitti is not None else {
            "length_m": float(length), "segments": int(tr.size), "t_err_pct": nan, "r_err_deg_per_100m": nan}
        row["rpe_m_mean"] = float(np.mean(tr)) if tr.size else float("nan")
        row["rpe_deg_mean"] = float(np.mean(rd)) if rd.size else float("nan")
        rows.append(row)
    return rows


def _summary(seqs: list[SequenceEvaluation], kitti: KittiMetric | None, note: str | None, align: str,
             float32: bool) -> dict[str, Any]:
    t1 = np.concatenate([s.rpe_1f.trans_m for s in seqs])
    r1 = np.concatenate([s.rpe_1f.rot_deg for s in seqs])
    rpe_by_len: dict[float, list[RpeResult]] = {}
    for s in seqs:
        for d, r in s.rpe_dist.items():
            rpe_by_len.setdefault(d, []).append(r)
    out: dict[str, Any] = {
        "frames": int(sum(len(s.pair) for s in seqs)),
        "gt_length_m": float(sum(s.gt_length_m for s in seqs)),
        "t_err_pct": kitti.t_err_pct if kitti else None,
        "r_err_deg_per_100m": kitti.r_err_deg_per_100m if kitti else None,
        "segments": kitti.segments if kitti else 0,
        "ate_m": {a: _pooled_ate(seqs, a) for a in ALIGNMENTS},
        "align": align,
        "ate_selected_m": _pooled_ate(seqs, align),
        "rpe_1f_m_mean": float(np.mean(t1)) if t1.size else float("nan"),
        "rpe_1f_m_rmse": float(np.sqrt(np.mean(t1**2))) if t1.size else float("nan"),
        "rpe_1f_deg_mean": float(np.mean(r1)) if r1.size else float("nan"),
        "rpe_1f_deg_rmse": float(np.sqrt(np.mean(r1**2))) if r1.size else float("nan"),
        "per_length": _per_length(kitti, rpe_by_len),
        "devkit_arithmetic": "float32" if float32 else "float64",
    }
    if len(seqs) == 1:
        out["sim3_scale"] = seqs[0].ate["sim3"].scale
    if note:
        out["note"] = note
    return out


def method_summary(m: MethodEvaluation) -> dict[str, Any]:
    """JSON-ready summary of a method; with several sequences, ``sequences`` holds the per-sequence summaries."""
    out = _summary(m.sequences, m.kitti, m.kitti_note, m.align, m.float32_devkit)
    if len(m.sequences) > 1:
        out["sequences"] = {
            (s.sequence or s.pair.name): _summary([s], s.kitti, s.kitti_note, m.align, m.float32_devkit)
            for s in m.sequences
        }
    if m.loops is not None:
        out["loops"] = m.loops
    return out


def evaluate_poses(
    gt_poses: np.ndarray,
    est_poses: np.ndarray,
    name: str = "estimate",
    frame_indices: np.ndarray | None = None,
    align: Alignment = "se3",
    short_ok: bool = True,
) -> dict[str, Any]:
    """Summary dict (same keys as the ``eval`` JSON entry) of in-memory (N,4,4) poses, row k <-> row k.

    Both stacks must be in the same sensor frame (e.g. both LiDAR-frame for a run; the devkit metric is then
    computed on LiDAR poses, which differs slightly from the camera-frame number: convert with
    ``Calib.camera_poses_from_lidar`` to match the devkit). ``short_ok`` (default here) gives null devkit
    figures instead of raising for runs shorter than 100 m.
    """
    G = np.asarray(gt_poses, dtype=np.float64)
    E = np.asarray(est_poses, dtype=np.float64)
    if G.shape != E.shape:
        raise EvaluationError(f"{name}: {E.shape[0]} poses but GT has {G.shape[0]}")
    fi = np.arange(G.shape[0], dtype=np.int64) if frame_indices is None else np.asarray(frame_indices, dtype=np.int64)
    pair = PosePair(gt_poses=G, est_poses=E, frame_indices=fi, timestamps_s=None, name=name)
    return method_summary(evaluate_method(name, [("", pair)], align=align, short_ok=short_ok))
