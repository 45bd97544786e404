"""Retrieval among many places and the detector's candidate logic, with an injected verify callable."""

from __future__ import annotations

import numpy as np

from sgm_odometry.config import LoopClosureConfig
from sgm_odometry.geometry.se3 import se3_inverse
from sgm_odometry.loop_closure.detector import LoopDetector
from sgm_odometry.loop_closure.keyframes import KeyframeDatabase, make_keyframe
from sgm_odometry.loop_closure.verify import VerificationResult
from tests.loop_closure.synth import make_place, observe, se3

_NO_PTS = np.zeros((1, 3), dtype=np.float32)


def _db_of_places(n: int, gap: int = 10) -> tuple[KeyframeDatabase, list]:
    db = KeyframeDatabase()
    places = []
    for i in range(n):
        place = make_place(1000 + i, n_objects=60, ground_per_m2=0.0)
        _, inst = observe(place, se3(), seed=i)
        # odometry positions along a line, 5 m apart; the revisits below come back drifted
        db.add(make_keyframe(i * gap, se3(0.0, (5.0 * i, 0.0, 0.0)), inst, _NO_PTS))
        places.append(place)
    return db, places


def test_retrieval_finds_the_revisited_place_among_200() -> None:
    db, places = _db_of_places(200)
    cfg = LoopClosureConfig(top_k=1, min_frame_gap=1)
    det = LoopDetector(cfg, db, verify=lambda q, c: VerificationResult(True, np.eye(4), 1.0, "accepted", 0))
    rng = np.random.default_rng(0)
    targets = rng.choice(200, 20, replace=False)
    hits = 0
    for j, t in enumerate(targets):
        yaw = 180.0 if j % 2 == 0 else float(rng.uniform(-180, 180))
        shift = rng.uniform(-3, 3, 2)
        _, inst = observe(places[t], se3(yaw, (shift[0], shift[1], 0.0)), seed=500 + j)
        # the query's odometry pose is 1 km off: only the descriptor can find the place
        q = make_keyframe(5000 + j, se3(0.0, (1000.0, 0.0, 0.0)), inst, _NO_PTS)
        cands = det.candidates(q)
        hits += int(len(cands) == 1 and cands[0].candidate_keyframe == t and cands[0].source == "descriptor")
    assert hits >= 19, f"top-1 retrieval found {hits}/20 revisits"


def test_min_frame_gap_radius_or_and_rejections_with_reasons() -> None:
    db, places = _db_of_places(30)
    calls = []

    def verify(q, c):  # accept only keyframe 12, give a reason otherwise
        calls.append(c.keyframe_id)
        ok = c.keyframe_id == 12
        return VerificationResult(ok, np.eye(4) if ok else None, 0.9 if ok else 0.0, "accepted" if ok else "no", 0)

    _, inst = observe(places[12], se3(180.0, (1.0, 0.0, 0.0)), seed=99)
    # query frame 150: keyframes with frame index > 150 - 40 = 110 (ids 12..29) are too recent
    cfg = LoopClosureConfig(min_frame_gap=40, top_k=3, radius_m=0.0, max_verifications=5)
    q = make_keyframe(150, se3(0.0, (5.0 * 3, 0.0, 0.0)), inst, _NO_PTS)
    det = LoopDetector(cfg, db, verify=verify)
    assert all(c.candidate_frame <= 110 for c in det.candidates(q))
    assert 12 not in [c.candidate_keyframe for c in det.candidates(q)]

    # frame 160 lets keyframe 12 (frame 120) in; a 6 m radius around the (drifted) odometry pose at x = 15 m
    # adds keyframes 2..4 as radius candidates even though their descriptors do not match
    cfg = LoopClosureConfig(
        min_frame_gap=40, top_k=3, radius_m=6.0, radius_top_k=3, max_verifications=10, max_drift_fraction=0.0
    )
    det = LoopDetector(cfg, db, verify=verify)
    q = make_keyframe(160, se3(0.0, (5.0 * 3, 0.0, 0.0)), inst, _NO_PTS)
    cands = det.candidates(q)
    by_id = {c.candidate_keyframe: c for c in cands}
    assert cands[0].candidate_keyframe == 12 and cands[0].source == "descriptor"
    assert {2, 3, 4} <= set(by_id) and all(by_id[k].source == "radius" for k in (2, 3, 4))
    out = det.detect(q)
    assert [r.candidate.candidate_keyframe for r in out.accepted] == [12]
    assert calls[0] == 12 and len(calls) == 1  # max_accepted = 1 stops after the first acceptance

    cfg = LoopClosureConfig(min_frame_gap=40, top_k=3, radius_m=6.0, radius_top_k=3, max_accepted=5, max_drift_fraction=0)
    calls.clear()
    out = LoopDetector(cfg, db, verify=verify).detect(q)
    assert len(out.accepted) == 1 and len(out.rejected) >= 3
    assert all(r.verification.reason == "no" for r in out.rejected)
    rec = out.rejected[0].to_record()
    assert rec.accepted is False and rec.reason.startswith("no") and rec.T_match_query is None
    rec = out.accepted[0].to_record()
    assert rec.query_frame == 160 and rec.match_frame == 120 and rec.accepted


def test_disabled_detector_and_empty_database() -> None:
    _, inst = observe(make_place(5, ground_per_m2=0.0), se3(), seed=0)
    q = make_keyframe(500, np.eye(4), inst, _NO_PTS)
    assert LoopDetector(LoopClosureConfig(), KeyframeDatabase()).detect(q).candidates == ()
    db, _ = _db_of_places(3)
    det = LoopDetector(LoopClosureConfig(enabled=False, radius_m=100.0), db, verify=lambda q, c: 1 / 0)
    assert det.detect(q).candidates == ()


def test_drift_gate_rejects_loops_implying_implausible_odometry_corrections() -> None:
    db, places = _db_of_places(30)  # keyframe i at odometry x = 5 i, path length 5 i
    assert db.path_lengths_m[12] == 60.0
    _, inst = observe(places[12], se3(180.0, (1.0, 0.0, 0.0)), seed=99)
    # the query comes back along the line to x = 63 m after keyframe 29 (x = 145 m): path 145 + 82 - 60 = 167 m
    T_w_q = se3(180.0, (63.0, 0.0, 0.0))
    q = make_keyframe(400, T_w_q, inst, _NO_PTS)
    T_odom = se3_inverse(db.poses[12]) @ T_w_q  # what odometry says: 3 m apart, turned around

    def run(T_loop):
        det = LoopDetector(LoopClosureConfig(min_frame_gap=40, top_k=1),
                           db, verify=lambda a, b: VerificationResult(True, T_loop, 0.9, "accepted", 9))
        return det.detect(q)

    drift = se3(4.0, (6.0, -8.0, 0.0))  # 10 m / 4 deg of drift after 167 m: plausible (limit 21.7 m / 20 deg)
    assert len(run(T_odom @ drift).accepted) == 1
    far = se3(0.0, (20.0, 15.0, 0.0))  # 25 m: an alias, not drift
    out = run(T_odom @ far)
    assert not out.accepted and out.rejected[0].verification.reason.startswith("implausible drift")
    turned = se3(90.0, (0.0, 0.0, 0.0))  # a 90 deg correction is not drift either
    assert not run(T_odom @ turned).accepted


class _SeededVerify:
    """verify callable with ``verify_seeded``: records the seeds, accepts them as they are (or rejects)."""

    def __init__(self, accept: bool) -> None:
        self.accept = accept
        self.seeds: list[tuple[int, np.ndarray]] = []

    def __call__(self, q, c):
        return VerificationResult(True, np.eye(4), 1.0, "accepted", 7)

    def verify_seeded(self, q, c, T_init):
        self.seeds.append((c.keyframe_id, T_init))
        return VerificationResult(self.accept, T_init, 0.8, "accepted" if self.accept else "fitness 0.1 < 0.5", 0)


def _line_db(n: int = 10) -> KeyframeDatabase:
    db, _ = _db_of_places(n, gap=3)  # keyframes 5 m apart along x, frames 0, 3, 6, ...
    return db


def test_retarget_moves_an_accepted_loop_to_the_nearest_neighbour_keyframe() -> None:
    from sgm_odometry.loop_closure.detector import LoopCandidate

    db = _line_db()
    # matched keyframe 3 (x = 15 m); the loop puts the query 4.2 m ahead of it, i.e. at x = 19.2 m, 0.8 m from
    # keyframe 4 (x = 20 m)
    T_cq = se3(90.0, (4.2, 0.0, 0.0))
    q = make_keyframe(500, db.poses[3] @ T_cq @ se3(2.0, (0.3, 0.2, 0.0)), db[0].instances, _NO_PTS)  # small drift
    cand = LoopCandidate(-1, 3, 500, 9, 0.9, 0.8, "descriptor", 4.0)
    res = VerificationResult(True, T_cq, 0.9, "accepted", 12)
    v = _SeededVerify(accept=True)
    det = LoopDetector(LoopClosureConfig(min_frame_gap=100, retarget_window_keyframes=2), db, verify=v)
    moved, out = det.retarget(q, cand, res)
    assert [k for k, _ in v.seeds] == [4]
    expected_seed = se3_inverse(db.poses[4]) @ db.poses[3] @ T_cq  # the same query pose, seen from keyframe 4
    np.testing.assert_allclose(v.seeds[0][1], expected_seed, atol=1e-9)
    assert moved.candidate_keyframe == 4 and moved.candidate_frame == 12
    assert out.accepted and "retargeted from frame 9 (4.20 -> 0.80 m)" in out.reason and out.n_matches == 12

    # a rejected re-verification, no nearer keyframe, or the switch off: the loop stays as it was
    for v2, cfg, T in [
        (_SeededVerify(accept=False), LoopClosureConfig(min_frame_gap=100), T_cq),
        (_SeededVerify(accept=True), LoopClosureConfig(min_frame_gap=100), se3(0.0, (0.9, 0.0, 0.0))),
        (_SeededVerify(accept=True), LoopClosureConfig(min_frame_gap=100, retarget_window_keyframes=0), T_cq),
    ]:
        r = VerificationResult(True, T, 0.9, "accepted", 12)
        kept, out2 = LoopDetector(cfg, db, verify=v2).retarget(q, cand, r)
        assert kept is cand and out2 is r
    # keyframes too recent for the query (min_frame_gap) are never targets
    v3 = _SeededVerify(accept=True)
    q_recent = make_keyframe(110, q.T_world_lidar, db[0].instances, _NO_PTS)  # keyframe 4 (frame 12) is < 100 older
    kept, _ = LoopDetector(LoopClosureConfig(min_frame_gap=100), db, verify=v3).retarget(
        q_recent, LoopCandidate(-1, 3, 110, 9, 0.9, 0.8, "descriptor", 4.0), res)
    assert kept.candidate_keyframe == 3 and v3.seeds == []
