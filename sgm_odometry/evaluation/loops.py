"""Loop-closure metrics from a run's ``loops.csv`` against ground truth.

Protocol (DESIGN.md): a true loop is a pair of frames < 3 m apart in GT, a false loop one > 20 m apart; pairs
in between are ambiguous (counted, excluded from precision). Precision = accepted true / (accepted true +
accepted false). Recall is given two ways: over the candidates the run verified (``recall_candidates``) and
over GT *revisits* (``revisits_closed / revisits``; a revisit is a maximal run of frames whose GT position is
within 3 m of a frame more than ``min_gap_frames`` earlier, closed when an accepted true loop has its query
in the run). Loop-pose RR: fraction of accepted loops with a relative pose whose error vs GT is < 2 m and
< 5 deg (a false loop counts as a failure).

``loops.csv`` (header row, comma separated) columns read here; others are ignored:
``query_frame`` (aliases ``query``, ``frame``, ``curr_frame``), ``match_frame`` (``match``,
``candidate_frame``, ``prev_frame``), ``accepted`` (1/0, true/false, yes/no), and optionally the relative pose
``T_match_query`` (maps query-scan points into the match scan's frame) as ``tx,ty,tz,qx,qy,qz,qw`` or as the
12 row-major values ``T00,T01,T02,T03,T10,...,T23``. The pose is in the sensor frame of the GT poses passed in
(LiDAR for our runs: pass LiDAR-frame GT, ``Calib.lidar_poses_from_camera``). This reads the files written
by ``io.loops_csv.LoopsCsvWriter`` and also hand-made ones with fewer columns.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.errors import EvaluationError
from sgm_odometry.evaluation.pairs import RR_MAX_RRE_DEG, RR_MAX_RTE_M, rotation_angle_robust_rad

TRUE_LOOP_MAX_M = 3.0
FALSE_LOOP_MIN_M = 20.0
REVISIT_MIN_GAP_FRAMES = 100

_QUERY = ("query_frame", "query", "frame", "curr_frame")
_MATCH = ("match_frame", "match", "candidate_frame", "prev_frame")
_TUM = ("tx", "ty", "tz", "qx", "qy", "qz", "qw")
_MAT = tuple(f"T{r}{c}" for r in range(3) for c in range(4))
_TRUE = {"1", "true", "yes", "y", "accepted", "t"}
_FALSE = {"0", "false", "no", "n", "rejected", "f", ""}


@dataclass(frozen=True)
class LoopTable:
    """Loop candidates of a run (L rows).

    Attributes:
        query_frame, match_frame: (L,) int64 frame indices.
        accepted: (L,) bool.
        T_match_query: (L,4,4) relative poses, NaN rows where absent; None when the file has no pose columns.
    """

    query_frame: NDArray[np.int64]
    match_frame: NDArray[np.int64]
    accepted: NDArray[np.bool_]
    T_match_query: NDArray[np.float64] | None = None

    def __len__(self) -> int:
        return int(self.query_frame.shape[0])


def _pick(header: list[str], names: tuple[str, ...], path: Path, what: str) -> str:
    for n in names:
        if n in header:
            return n
    raise EvaluationError(f"{path}: no {what} column (expected one of {', '.join(names)}); header is {header}")


def read_loops_csv(path: Path | str) -> LoopTable:
    """Read a ``loops.csv`` (see module doc). Raises EvaluationError naming the file and line."""
    from sgm_odometry.io.poses import quat_xyzw_to_rotation

    path = Path(path)
    if not path.is_file():
        raise EvaluationError(f"{path}: loops file not found")
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        header = [h.strip() for h in (reader.fieldnames or [])]
        reader.fieldnames = header
        qcol = _pick(header, _QUERY, path, "query frame")
        mcol = _pick(header, _MATCH, path, "match frame")
        acol = _pick(header, ("accepted",), path, "accepted")
        pose_kind = "tum" if all(c in header for c in _TUM) else "mat" if all(c in header for c in _MAT) else None
        q, m, a, poses = [], [], [], []
        for line_no, row in enumerate(reader, start=2):
            try:
                q.append(int(float(row[qcol])))
                m.append(int(float(row[mcol])))
            except (TypeError, ValueError):
                raise EvaluationError(f"{path}:{line_no}: frame indices must be integers") from None
            flag = str(row[acol]).strip().lower()
            if flag not in _TRUE and flag not in _FALSE:
                raise EvaluationError(f"{path}:{line_no}: accepted must be 1/0 or true/false, got {row[acol]!r}")
            a.append(flag in _TRUE)
            if pose_kind is not None:
                cols = _TUM if pose_kind == "tum" else _MAT
                vals = [str(row[c]).strip() for c in cols]
                if all(v == "" or v.lower() == "nan" for v in vals):
                    poses.append(np.full(len(cols), np.nan))
                    continue
                try:
                    poses.append(np.array([float(v) for v in vals]))
                except ValueError:
                    raise EvaluationError(f"{path}:{line_no}: non-numeric pose value") from None
    T = None
    if pose_kind is not None:
        raw = np.array(poses, dtype=np.float64).reshape(len(q), -1)
        T = np.full((len(q), 4, 4), np.nan)
        have = np.all(np.isfinite(raw), axis=1)
        T[have] = np.eye(4)
        if pose_kind == "tum":
            T[have, :3, :3] = quat_xyzw_to_rotation(raw[have, 3:7])
            T[have, :3, 3] = raw[have, :3]
        else:
            T[have, :3, :4] = raw[have].reshape(-1, 3, 4)
    return LoopTable(
        query_frame=np.array(q, dtype=np.int64),
        match_frame=np.array(m, dtype=np.int64),
        accepted=np.array(a, dtype=bool),
        T_match_query=T,
    )


def loop_table_from_records(records: list) -> LoopTable:  # type: ignore[type-arg]
    """LoopTable from objects with ``query_frame``, ``match_frame``, ``accepted`` and optional ``T_match_query``
    ((4,4) or None) attributes, e.g. ``io.loops_csv.LoopRecord`` or the pipeline's loop decisions."""
    T = np.full((len(records), 4, 4), np.nan)
    for k, r in enumerate(records):
        pose = getattr(r, "T_match_query", None)
        if pose is not None:
            T[k] = np.asarray(pose, dtype=np.float64)
    return LoopTable(
        query_frame=np.array([int(r.query_frame) for r in records], dtype=np.int64),
        match_frame=np.array([int(r.match_frame) for r in records], dtype=np.int64),
        accepted=np.array([bool(r.accepted) for r in records], dtype=bool),
        T_match_query=T,
    )


def revisit_runs(
    positions_m: NDArray[np.float64], max_dist_m: float = TRUE_LOOP_MAX_M, min_gap_frames: int = REVISIT_MIN_GAP_FRAMES
) -> tuple[NDArray[np.bool_], list[tuple[int, int]]]:
    """GT revisits of (N,3) positions: per-frame flag and the maximal runs ``(first, last)`` (inclusive rows).

    Frame i revisits when some frame j < i - min_gap_frames lies closer than ``max_dist_m``.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(positions_m, dtype=np.float64)
    flag = np.zeros(p.shape[0], dtype=bool)
    if p.shape[0] > min_gap_frames + 1:
        pairs = cKDTree(p).query_pairs(r=max_dist_m, output_type="ndarray")
        if pairs.size:
            lo, hi = pairs.min(axis=1), pairs.max(axis=1)
            ok = (hi - lo > min_gap_frames) & (np.linalg.norm(p[hi] - p[lo], axis=1) < max_dist_m)
            flag[hi[ok]] = True
    edges = np.diff(np.concatenate([[0], flag.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return flag, [(int(s), int(e)) for s, e in zip(starts, ends)]


def loop_metrics(
    gt_poses: NDArray[np.float64],
    loops: LoopTable,
    frame_indices: NDArray[np.int64] | None = None,
    true_max_m: float = TRUE_LOOP_MAX_M,
    false_min_m: float = FALSE_LOOP_MIN_M,
    rr_max_m: float = RR_MAX_RTE_M,
    rr_max_deg: float = RR_MAX_RRE_DEG,
    min_gap_frames: int = REVISIT_MIN_GAP_FRAMES,
    what: str = "loops",
) -> dict[str, float | int]:
    """Loop precision/recall and loop-pose RR of ``loops`` against (N,4,4) GT poses ``T_world_sensor``.

    ``frame_indices``: (N,) frame index of each GT row (default 0..N-1). Returns a flat dict: ``candidates``,
    ``accepted``, ``accepted_true``, ``accepted_false``, ``accepted_ambiguous``, ``precision``,
    ``candidates_true``, ``recall_candidates``, ``revisits``, ``revisits_closed``, ``recall_revisits``,
    ``loop_pose_pairs``, ``loop_pose_rr`` (NaN where a ratio has no denominator).
    """
    G = np.asarray(gt_poses, dtype=np.float64)
    fi = np.arange(G.shape[0]) if frame_indices is None else np.asarray(frame_indices, dtype=np.int64)
    row_of = {int(f): k for k, f in enumerate(fi)}
    try:
        qi = np.array([row_of[int(f)] for f in loops.query_frame], dtype=np.int64)
        mi = np.array([row_of[int(f)] for f in loops.match_frame], dtype=np.int64)
    except KeyError as err:
        raise EvaluationError(f"{what}: loop frame {err.args[0]} has no GT pose; wrong sequence?") from None
    pos = G[:, :3, 3]
    d = np.linalg.norm(pos[qi] - pos[mi], axis=1) if len(loops) else np.zeros(0)
    acc = loops.accepted
    tp = int(np.sum(acc & (d < true_max_m)))
    fp = int(np.sum(acc & (d > false_min_m)))
    cand_true = int(np.sum(d < true_max_m))
    flag, runs = revisit_runs(pos, true_max_m, min_gap_frames)
    closed_rows = set(qi[acc & (d < true_max_m)].tolist())
    closed = sum(1 for s, e in runs if any(s <= r <= e for r in closed_rows))
    out: dict[str, float | int] = {
        "candidates": len(loops),
        "accepted": int(acc.sum()),
        "accepted_true": tp,
        "accepted_false": fp,
        "accepted_ambiguous": int(acc.sum()) - tp - fp,
        "precision": tp / (tp + fp) if tp + fp else float("nan"),
        "candidates_true": cand_true,
        "recall_candidates": tp / cand_true if cand_true else float("nan"),
        "revisits": len(runs),
        "revisits_closed": closed,
        "recall_revisits": closed / len(runs) if runs else float("nan"),
        "loop_pose_pairs": 0,
        "loop_pose_rr": float("nan"),
    }
    if loops.T_match_query is not None:
        have = acc & np.all(np.isfinite(loops.T_match_query), axis=(1, 2))
        if have.any():
            T_gt = np.linalg.inv(G[mi[have]]) @ G[qi[have]]
            T_est = loops.T_match_query[have]
            t_err = np.linalg.norm(T_gt[:, :3, 3] - T_est[:, :3, 3], axis=1)
            r_err = np.degrees(rotation_angle_robust_rad(np.swapaxes(T_gt[:, :3, :3], 1, 2) @ T_est[:, :3, :3]))
            out["loop_pose_pairs"] = int(have.sum())
            out["loop_pose_rr"] = float(np.mean((t_err < rr_max_m) & (r_err < rr_max_deg)))
    return out
