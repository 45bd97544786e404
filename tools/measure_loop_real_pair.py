"""Measure loop closure on the real SemanticKITTI seq 00 frames (not a test; run by hand).

Loop pair 000052 / 004501 (2.96 m apart in GT) and non-loop frames 000000-000002 (about 50 m away):
global similarity and local match score of every pair, verification from scratch (identity, no prior) of
every ordered pair with the default GeometricVerifier, its error against GT, and the same for 4501 turned
by 180 deg about z (a synthetic reverse revisit of the real scan). Also plain ICP from identity as a reference.

    python tools/measure_loop_real_pair.py
"""

from __future__ import annotations

import itertools
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from sgm_odometry.config import LoopClosureConfig, SemanticsConfig
from sgm_odometry.datasets.kitti import KittiDataset
from sgm_odometry.geometry.se3 import rotation_angle_rad, se3_inverse
from sgm_odometry.loop_closure.descriptor import local_match_score, similarity
from sgm_odometry.loop_closure.keyframes import KeyframeDatabase, make_keyframe
from sgm_odometry.loop_closure.verify import GeometricVerifier
from sgm_odometry.registration.coarse import register_instances
from sgm_odometry.registration.fine import refine_icp
from sgm_odometry.semantics.instances import extract_instances

FRAMES = [0, 1, 2, 52, 4501]


def err(T, T_gt):
    d = se3_inverse(T_gt) @ T
    return float(np.linalg.norm(d[:3, 3])), float(np.degrees(rotation_angle_rad(d[:3, :3])))


def main() -> None:
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from tests.real_data import kitti_tree

    tmp = Path(tempfile.mkdtemp())
    ds = KittiDataset(kitti_tree(tmp, "00", frames=FRAMES), "00")
    cfg = LoopClosureConfig()
    gt = {f: ds.gt_pose_lidar(f) for f in FRAMES}
    db = KeyframeDatabase()
    kf = {}
    for f in FRAMES:
        s = ds.scan(f)
        inst = extract_instances(s, SemanticsConfig())
        kf[f] = db.add(make_keyframe(f, np.eye(4), inst, s.points, scan_voxel_m=cfg.scan_voxel_m,
                                     scan_max_range_m=cfg.scan_max_range_m))
        print(f"frame {f}: {len(inst)} instances, {len(kf[f].scan_xyz_m)} stored points, {kf[f].nbytes} bytes")
    # 4501 turned by 180 deg about z: instances and scan rotated (a reverse visit seen by the same scan)
    Rz = np.diag([-1.0, -1.0, 1.0, 1.0])
    i4 = kf[4501].instances
    inst_r = replace(i4, centroids_m=i4.centroids_m @ Rz[:3, :3].T,
                     fps_points_m=(i4.fps_points_m @ Rz[:3, :3].T.astype(np.float32)))
    kf_r = make_keyframe(4502, np.eye(4), inst_r, kf[4501].scan_xyz_m @ Rz[:3, :3].T.astype(np.float32),
                         scan_voxel_m=cfg.scan_voxel_m, scan_max_range_m=cfg.scan_max_range_m)
    print("\nglobal similarity / local match score (rows query, cols candidate)")
    print("        " + "".join(f"{c:>14d}" for c in FRAMES))
    for q in FRAMES:
        row = [f"{similarity(kf[q].descriptor, kf[c].descriptor):.3f}/"
               f"{local_match_score(kf[q].instances, kf[q].descriptor, kf[c].instances, kf[c].descriptor):.3f}"
               for c in FRAMES]
        print(f"{q:>6d}  " + "".join(f"{r:>14s}" for r in row))
    v = GeometricVerifier(cfg.verify, cfg.descriptor)
    print("\nverification from scratch (query -> candidate): accepted, reason, RANSAC inliers, error vs GT")
    for q, c in itertools.permutations(FRAMES, 2):
        if {q, c} <= {0, 1, 2}:
            continue
        t0 = time.perf_counter()
        r = v(kf[q], kf[c])
        ms = 1000 * (time.perf_counter() - t0)
        T_gt = se3_inverse(gt[c]) @ gt[q]
        e = err(r.T_candidate_query, T_gt) if r.T_candidate_query is not None else (float("nan"),) * 2
        print(f"{q:>5d} -> {c:<5d} gt {np.linalg.norm(T_gt[:3, 3]):5.1f} m  acc={r.accepted!s:5}  inl={r.n_matches:3d} "
              f"err {e[0]:6.2f} m {e[1]:5.2f} deg  {ms:5.0f} ms  {r.reason[:90]}")
    T_gt = se3_inverse(gt[52]) @ gt[4501]
    r = v(kf_r, kf[52])
    e = err(r.T_candidate_query @ Rz, T_gt)
    print(f"\n4501 turned 180 deg -> 52: acc={r.accepted} inl={r.n_matches} err {e[0]:.2f} m {e[1]:.2f} deg  {r.reason}")
    co = register_instances(kf[4501].instances, kf[52].instances, v.propose(kf[4501], kf[52]),
                            cfg.verify.registration.coarse)
    e = err(co.T_target_source, T_gt)
    print(f"RANSAC only (descriptor proposals) 4501 -> 52: {co.n_inliers}/{co.n_correspondences} inliers, "
          f"err {e[0]:.2f} m {e[1]:.2f} deg")
    icp = refine_icp(kf[4501].scan_xyz_m, kf[52].scan_xyz_m, np.eye(4), cfg.verify.registration.fine)
    e = err(icp.T_target_source, T_gt)
    print(f"plain ICP 4501 -> 52 from identity: err {e[0]:.2f} m {e[1]:.2f} deg, fitness {icp.fitness:.3f}")
    icp = refine_icp(kf_r.scan_xyz_m, kf[52].scan_xyz_m, np.eye(4), cfg.verify.registration.fine)
    e = err(icp.T_target_source @ Rz, T_gt)
    print(f"plain ICP (4501 turned 180 deg) -> 52 from identity: err {e[0]:.2f} m {e[1]:.2f} deg, fitness {icp.fitness:.3f}")
    print(f"\nbytes per keyframe (database): {db.bytes_per_keyframe():.0f}")


if __name__ == "__main__":
    main()
