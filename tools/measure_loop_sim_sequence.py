"""Measure loop closure on a simulated sequence (not a test; run by hand).

Keyframes along a simulated route (default: the KITTI 00 GT trajectory, frames 0..N), GT poses plus a
planted drift as the "odometry" (so pose proximity cannot find the loops), descriptor retrieval and the
default GeometricVerifier per keyframe. Reports accepted loops, false loops (GT > 20 m), loop-pose RR
(2 m / 5 deg), revisits (runs of frames within 3 m of a frame > 100 frames earlier) closed, timings and
bytes per keyframe.

    python tools/measure_loop_sim_sequence.py --frames 2000 [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import pickle
from dataclasses import replace
import logging
import time
from pathlib import Path

import numpy as np

from sgm_odometry.config import LoopClosureConfig, SemanticsConfig
from sgm_odometry.geometry.se3 import rotation_angle_rad, se3_inverse
from sgm_odometry.loop_closure.descriptor import compute_descriptor
from sgm_odometry.loop_closure.detector import LoopDetector
from sgm_odometry.loop_closure.keyframes import KeyframeDatabase, KeyframeSelector, make_keyframe
from sgm_odometry.semantics.instances import extract_instances
from sgm_odometry.simulation.routes import route_from_pose_file, truncate
from sgm_odometry.simulation.simulator import LidarSimulator
from sgm_odometry.types import Scan

REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real"


def revisit_runs(pos: np.ndarray, frames: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs of frames whose GT position is within 3 m of a frame more than 100 frames earlier."""
    from scipy.spatial import cKDTree

    tree = cKDTree(pos)
    flag = np.zeros(len(frames), bool)
    for i, nb in enumerate(tree.query_ball_point(pos, 3.0)):
        flag[i] = any(frames[j] < frames[i] - 100 for j in nb)
    runs, start = [], None
    for i, f in enumerate(flag):
        if f and start is None:
            start = i
        if not f and start is not None:
            runs.append((int(frames[start]), int(frames[i - 1])))
            start = None
    if start is not None:
        runs.append((int(frames[start]), int(frames[-1])))
    return runs


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--poses", default=str(REAL / "mdgat_kitti/KITTI/poses/00.txt"))
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--drift-deg-per-100m", type=float, default=1.0, help="planted yaw drift of the odometry")
    ap.add_argument("--json", default=None)
    ap.add_argument("--cache", default=None, help="pickle of the keyframes (built once, reused by later runs)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    route = truncate(route_from_pose_file(args.poses), args.frames)
    sim = LidarSimulator(route, seed=0)
    gt = route.T_world_lidar
    cfg = LoopClosureConfig()
    sem = SemanticsConfig()
    sel = KeyframeSelector(cfg.keyframe_distance_m, cfg.keyframe_rotation_deg)
    db = KeyframeDatabase()
    det = LoopDetector(cfg, db)
    # planted drift: odometry = GT with a yaw error growing with travelled distance (about the start)
    step = np.r_[0.0, np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)]
    dist = np.cumsum(step)
    # stage 1: keyframes (simulate + extract + downsample), optionally cached across runs
    cache = Path(args.cache) if args.cache else None
    t_sim = t_kf = 0.0
    if cache is not None and cache.is_file():
        with cache.open("rb") as fh:
            kfs = pickle.load(fh)
    else:
        kfs = []
        for f in range(len(route)):
            a = np.radians(args.drift_deg_per_100m * dist[f] / 100.0)
            D = np.eye(4)
            D[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
            T_odom = D @ gt[f]
            if not sel.update(f, T_odom):
                continue
            t0 = time.perf_counter()
            fr = sim.simulate(f)
            t1 = time.perf_counter()
            inst = extract_instances(Scan(f, fr.points, fr.semantic_raw, fr.instance_id), sem)
            kfs.append(make_keyframe(f, T_odom, inst, fr.points, scan_voxel_m=cfg.scan_voxel_m,
                                     scan_max_range_m=cfg.scan_max_range_m, descriptor_params=det.params))
            t_sim += t1 - t0
            t_kf += time.perf_counter() - t1
        if cache is not None:
            with cache.open("wb") as fh:
                pickle.dump(kfs, fh)
    # stage 2: detection, keyframe by keyframe (descriptors recomputed: cheap, follows the current params)
    loops, rej, t_det = [], [], 0.0
    for k in kfs:
        k = replace(k, descriptor=compute_descriptor(k.instances, det.params))
        kf = db.add(k)
        t2 = time.perf_counter()
        out = det.detect(kf)
        t_det += time.perf_counter() - t2
        for r in out.rejected:
            c = r.candidate
            rej.append({"query": c.query_frame, "match": c.candidate_frame, "local": c.local_score,
                        "gt_dist_m": float(np.linalg.norm(gt[c.query_frame][:3, 3] - gt[c.candidate_frame][:3, 3])),
                        "reason": r.verification.reason.split(":")[0].split(" ")[0],
                        "coarse_inliers": r.verification.details.get("coarse_inliers", 0.0)})
        for r in out.accepted:
            c = r.candidate
            T_gt = se3_inverse(gt[c.candidate_frame]) @ gt[c.query_frame]
            d = se3_inverse(T_gt) @ r.verification.T_candidate_query
            loops.append({
                "query": c.query_frame, "match": c.candidate_frame,
                "gt_dist_m": float(np.linalg.norm(gt[c.query_frame][:3, 3] - gt[c.candidate_frame][:3, 3])),
                "odom_dist_m": c.odometry_distance_m, "sim": c.similarity, "local": c.local_score,
                "n_matches": r.verification.n_matches,
                "rte_m": float(np.linalg.norm(d[:3, 3])), "rre_deg": float(np.degrees(rotation_angle_rad(d[:3, :3]))),
            })
    rejected = len(rej)
    frames = np.arange(len(route))
    runs = revisit_runs(gt[:, :3, 3], frames)
    closed = sum(any(s <= lp["query"] <= e for lp in loops) for s, e in runs)
    # a revisit run can only be closed at a keyframe: count runs containing a keyframe too
    kf_frames = db.frame_indices
    runs_kf = [r for r in runs if np.any((kf_frames >= r[0]) & (kf_frames <= r[1]))]
    n = len(db)
    reasons: dict[str, int] = {}
    for r in rej:
        reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
    res = {
        "frames": len(route), "keyframes": n,
        "loops_accepted": len(loops),
        "loops_false": sum(lp["gt_dist_m"] > 20 for lp in loops),
        "loops_true_lt3m": sum(lp["gt_dist_m"] < 3 for lp in loops),
        "loop_rr": float(np.mean([lp["rte_m"] < 2 and lp["rre_deg"] < 5 for lp in loops])) if loops else None,
        "loop_rte_median_m": float(np.median([lp["rte_m"] for lp in loops])) if loops else None,
        "rejected_verified": rejected,
        "rejected_reasons": reasons,
        "rejected_true_lt3m": sum(r["gt_dist_m"] < 3 for r in rej),
        "revisits": len(runs), "revisits_with_keyframe": len(runs_kf), "revisits_closed": closed,
        "revisit_runs": runs,
        "ms_per_keyframe": {"simulate": 1000 * t_sim / n, "extract+keyframe": 1000 * t_kf / n, "detect": 1000 * t_det / n},
        "bytes_per_keyframe": db.bytes_per_keyframe(),
        "max_odom_gt_gap_m": float(max((lp["odom_dist_m"] for lp in loops), default=0.0)),
        "loops": loops,
        "rejected": rej,
    }
    print(json.dumps({k: v for k, v in res.items() if k not in ("loops", "rejected")}, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
