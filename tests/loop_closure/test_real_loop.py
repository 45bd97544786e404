"""Real SemanticKITTI seq 00 loop pair 000052 / 004501 (2.96 m apart in GT) against non-loop frames 0-2
(about 50 m away): descriptor ranking and verification from scratch. Skips without ../shared/data/real."""

from __future__ import annotations

import numpy as np
import pytest

from sgm_odometry.config import LoopClosureConfig, SemanticsConfig
from sgm_odometry.datasets.kitti import KittiDataset
from sgm_odometry.geometry.se3 import rotation_angle_rad, se3_inverse
from sgm_odometry.loop_closure.descriptor import local_match_score, similarity
from sgm_odometry.loop_closure.keyframes import KeyframeDatabase, make_keyframe
from sgm_odometry.loop_closure.verify import GeometricVerifier
from sgm_odometry.semantics.instances import extract_instances
from tests.real_data import kitti_tree

FRAMES = [0, 1, 2, 52, 4501]


@pytest.fixture(scope="module")
def keyframes(tmp_path_factory):
    root = kitti_tree(tmp_path_factory.mktemp("kitti"), "00", frames=FRAMES)
    ds = KittiDataset(root, "00")
    cfg = LoopClosureConfig()
    gt = {f: ds.gt_pose_lidar(f) for f in FRAMES}
    db = KeyframeDatabase()
    out = {}
    for f in FRAMES:
        scan = ds.scan(f)
        inst = extract_instances(scan, SemanticsConfig())
        out[f] = db.add(make_keyframe(f, np.eye(4), inst, scan.points, scan_voxel_m=cfg.scan_voxel_m,
                                      scan_max_range_m=cfg.scan_max_range_m))
    return out, gt, cfg


def test_real_loop_pair_outranks_non_loops(keyframes) -> None:
    kf, gt, _ = keyframes
    for q in (52, 4501):
        c = 4501 if q == 52 else 52
        pos = similarity(kf[q].descriptor, kf[c].descriptor)
        negs = [similarity(kf[q].descriptor, kf[n].descriptor) for n in (0, 1, 2)]
        assert np.linalg.norm(gt[q][:3, 3] - gt[c][:3, 3]) < 3.0
        assert all(np.linalg.norm(gt[q][:3, 3] - gt[n][:3, 3]) > 20.0 for n in (0, 1, 2))
        assert pos > max(negs) + 0.05, (pos, negs)
        lpos = local_match_score(kf[q].instances, kf[q].descriptor, kf[c].instances, kf[c].descriptor)
        lneg = [local_match_score(kf[q].instances, kf[q].descriptor, kf[n].instances, kf[n].descriptor) for n in (0, 1, 2)]
        assert lpos > max(lneg) + 0.2, (lpos, lneg)


def test_real_loop_pair_verifies_within_rr_and_non_loops_are_rejected(keyframes) -> None:
    kf, gt, cfg = keyframes
    v = GeometricVerifier(cfg.verify, cfg.descriptor)
    res = v(kf[4501], kf[52])
    assert res.accepted, res.reason
    T_gt = se3_inverse(gt[52]) @ gt[4501]
    d = se3_inverse(T_gt) @ res.T_candidate_query
    assert np.linalg.norm(d[:3, 3]) < 2.0 and np.degrees(rotation_angle_rad(d[:3, :3])) < 5.0  # pair RR
    for q, c in [(4501, 0), (4501, 2), (52, 0), (52, 2)]:
        assert not v(kf[q], kf[c]).accepted
