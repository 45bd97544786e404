"""Default geometric verifier: recovers a reverse (180 deg) revisit from scratch, rejects unrelated places."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sgm_odometry.config import LoopClosureConfig
from sgm_odometry.geometry.se3 import rotation_angle_rad, se3_inverse
from sgm_odometry.loop_closure.detector import LoopDetector
from sgm_odometry.loop_closure.keyframes import KeyframeDatabase, make_keyframe
from sgm_odometry.loop_closure.verify import GeometricVerifier
from tests.loop_closure.synth import make_place, observe, se3

CFG = LoopClosureConfig()


def _kf(place, T_world_lidar, seed, frame, T_odom=None):
    pts, inst = observe(place, T_world_lidar, seed=seed, frame_index=frame)
    T = T_world_lidar if T_odom is None else T_odom
    return make_keyframe(frame, T, inst, pts, scan_voxel_m=CFG.scan_voxel_m, scan_max_range_m=CFG.scan_max_range_m)


def _err(T, T_gt):
    d = se3_inverse(T_gt) @ T
    return float(np.linalg.norm(d[:3, 3])), float(np.degrees(rotation_angle_rad(d[:3, :3])))


@pytest.fixture(scope="module")
def revisit():
    place = make_place(21)
    T_w_c = se3(0.0, (0.0, 0.0, 0.0))
    T_w_q = se3(180.0, (3.0, -2.0, 0.0))  # driving back the other way, 3.6 m beside the first visit
    db = KeyframeDatabase()
    cand = db.add(_kf(place, T_w_c, seed=1, frame=10))
    db.add(_kf(make_place(22), se3(), seed=2, frame=20, T_odom=se3(0.0, (150.0, 0.0, 0.0))))  # unrelated place
    # after 280 m of path the odometry has drifted by 20 m and 15 deg: the verifier must not rely on it (the
    # detector's drift gate allows 5 m + 10 % of the path and 15 deg + 3 deg / 100 m)
    query = db.add(_kf(place, T_w_q, seed=3, frame=400, T_odom=se3(195.0, (20.0, 8.0, 0.0))))
    return db, cand, query, se3_inverse(T_w_c) @ T_w_q


def test_verifier_recovers_a_reverse_revisit_from_scratch(revisit) -> None:
    db, cand, query, T_gt = revisit
    res = GeometricVerifier(CFG.verify, CFG.descriptor)(query, cand)
    assert res.accepted, res.reason
    t_err, r_err = _err(res.T_candidate_query, T_gt)
    assert t_err < 0.2 and r_err < 1.0, (t_err, r_err)
    reg = CFG.verify.registration
    assert res.n_matches >= reg.min_coarse_inliers and res.details["fitness"] >= reg.min_fitness
    assert res.details["structure_overlap"] >= reg.min_structure_overlap


def test_verifier_rejects_a_pair_without_overlap(revisit) -> None:
    db, cand, query, _ = revisit
    other = db[1]
    v = GeometricVerifier(CFG.verify, CFG.descriptor)
    res = v(query, other)
    assert not res.accepted and res.reason != "accepted"
    assert res.reason.startswith("coarse_failed") or res.reason.startswith("coarse inliers")


def test_icp_overlap_rejects_when_instances_agree_but_scans_do_not(revisit) -> None:
    db, cand, query, _ = revisit
    # the candidate's instances agree with the query (RANSAC succeeds) but its stored scan is another place's
    fake = replace(cand, scan_xyz_m=db[1].scan_xyz_m, keyframe_id=-1)
    res = GeometricVerifier(CFG.verify, CFG.descriptor)(query, fake)
    assert res.details["coarse_inliers"] >= CFG.verify.registration.min_coarse_inliers
    assert not res.accepted
    assert any(k in res.reason for k in ("fitness", "structure_overlap", "rmse", "icp moved", "icp rotated")), res.reason


def test_detector_with_default_verifier_closes_the_reverse_loop(revisit) -> None:
    db, cand, query, T_gt = revisit
    det = LoopDetector(LoopClosureConfig(min_frame_gap=100, top_k=3), db)  # default GeometricVerifier
    out = det.detect(query)
    assert [r.candidate.candidate_frame for r in out.accepted] == [10]
    assert all(r.candidate.candidate_frame == 20 for r in out.rejected)
    t_err, r_err = _err(out.accepted[0].verification.T_candidate_query, T_gt)
    assert t_err < 0.2 and r_err < 1.0


def test_seeded_verification_refines_a_close_seed_and_rejects_a_wrong_place(revisit) -> None:
    db, cand, query, T_gt = revisit
    v = GeometricVerifier(CFG.verify, CFG.descriptor)
    res = v.verify_seeded(query, cand, T_gt @ se3(3.0, (0.4, -0.3, 0.0)))  # the seed a retargeted loop brings
    assert res.accepted, res.reason
    t_err, r_err = _err(res.T_candidate_query, T_gt)
    assert t_err < 0.2 and r_err < 1.0, (t_err, r_err)
    assert res.n_matches == 0 and res.details["fitness"] >= CFG.verify.registration.min_fitness
    # the same seed against a keyframe of another place: ICP finds no overlap
    bad = v.verify_seeded(query, db[1], T_gt)
    assert not bad.accepted and bad.reason != "accepted"
