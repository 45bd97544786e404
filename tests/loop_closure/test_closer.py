"""LoopCloser (the pipeline's per-frame facade): keyframes, a reverse-direction loop, matcher as a source."""

from __future__ import annotations

import numpy as np
import pytest

from sgm_odometry.config import Config, LoopClosureConfig
from sgm_odometry.geometry.se3 import se3_inverse
from sgm_odometry.loop_closure.closer import CorrespondenceVerifier, LoopCloser, make_loop_closer, merge_matches
from sgm_odometry.loop_closure.keyframes import make_keyframe
from sgm_odometry.types import InstanceGraph, Matches, Scan
from tests.loop_closure.synth import make_place, observe, se3

_G = InstanceGraph(np.zeros((0, 0), dtype=np.int64), np.zeros((0, 2), dtype=np.int64))


def _scan(f: int, pts: np.ndarray) -> Scan:
    return Scan(f, np.column_stack([pts, np.zeros(len(pts), np.float32)]).astype(np.float32))


def _out_and_back(cfg: LoopClosureConfig) -> tuple[LoopCloser, dict, list, int]:
    place = make_place(31, ground_per_m2=0.6)
    closer = LoopCloser(cfg)
    gt = {}
    decisions = []
    n_kf = 0
    for f in range(82):  # out along +x (yaw 0) for 41 frames, 1 m/frame, then back (yaw 180)
        T = se3(0.0, (f - 20.0, 0.0, 0.0)) if f <= 40 else se3(180.0, (20.0 - (f - 41), 1.5, 0.0))
        gt[f] = T
        pts, inst = observe(place, T, seed=f, frame_index=f)
        is_kf, dec = closer.add_frame(_scan(f, pts), inst, _G, T)
        n_kf += is_kf
        decisions += dec
    return closer, gt, decisions, n_kf


def test_out_and_back_drive_closes_the_reverse_loop_with_the_right_transform() -> None:
    cfg = LoopClosureConfig(min_frame_gap=30, max_verifications=2, keyframe_distance_m=4.0, cooldown_keyframes=0)
    closer, gt, decisions, n_kf = _out_and_back(cfg)
    assert n_kf == len(closer.database) and 18 <= n_kf <= 22  # every 4 m
    accepted = [d for d in decisions if d.accepted]
    assert len(accepted) >= 5
    for d in accepted:
        assert d.query_frame - d.match_frame >= 30
        T_gt = se3_inverse(gt[d.match_frame]) @ gt[d.query_frame]
        err = se3_inverse(T_gt) @ d.T_match_query
        assert np.linalg.norm(err[:3, 3]) < 0.3
    assert all(d.reason.startswith("accepted") == d.accepted for d in decisions)  # rejections carry reasons
    assert closer.nbytes() == closer.database.nbytes() > 0


def test_cooldown_pauses_detection_after_an_accepted_loop() -> None:
    cfg = LoopClosureConfig(min_frame_gap=30, max_verifications=2, keyframe_distance_m=4.0, cooldown_keyframes=2)
    closer, _, decisions, _ = _out_and_back(cfg)
    kf_of = {kf.frame_index: kf.keyframe_id for kf in closer.database}
    queries = sorted({kf_of[d.query_frame] for d in decisions})
    accepted = sorted(kf_of[d.query_frame] for d in decisions if d.accepted)
    assert len(accepted) >= 2
    for a in accepted:  # the two keyframes after an accepted loop make no decisions at all
        assert a + 1 not in queries and a + 2 not in queries
    closer0, _, decisions0, _ = _out_and_back(cfg.model_copy(update={"cooldown_keyframes": 0}))
    kf0 = {kf.frame_index: kf.keyframe_id for kf in closer0.database}
    q0 = {kf0[d.query_frame] for d in decisions0}
    assert any(kf0[d.query_frame] + 1 in q0 for d in decisions0 if d.accepted)  # without it they would
    assert sum(d.accepted for d in decisions) < sum(d.accepted for d in decisions0)


class _Matcher:
    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.calls = 0

    def match(self, inst_x, graph_x, inst_y, graph_y) -> Matches:
        self.calls += 1
        if self.kind == "raise":
            raise RuntimeError("no weights")
        rng = np.random.default_rng(0)  # garbage: random pairs
        n = min(len(inst_x), len(inst_y))
        pairs = np.stack([rng.permutation(len(inst_x))[:n], rng.permutation(len(inst_y))[:n]], axis=1)
        return Matches(pairs.astype(np.int64), np.full(n, 0.9), np.zeros(0, np.int64), np.zeros(0, np.int64))


@pytest.mark.parametrize("kind", ["garbage", "raise"])
def test_a_bad_matcher_does_not_lose_the_loop_in_both_mode(kind: str) -> None:
    place = make_place(41)
    pa, a = observe(place, se3(), seed=1)
    pb, b = observe(place, se3(180.0, (2.0, 1.0, 0.0)), seed=2)
    ka = make_keyframe(0, np.eye(4), a, pa, graph=_G)
    kb = make_keyframe(300, np.eye(4), b, pb, graph=_G)
    m = _Matcher(kind)
    v = CorrespondenceVerifier(LoopClosureConfig(correspondences="both"), m)
    assert v(kb, ka).accepted and m.calls == 1
    only = CorrespondenceVerifier(LoopClosureConfig(correspondences="matcher"), _Matcher("garbage"))
    assert not only(kb, ka).accepted  # the garbage matcher alone cannot verify it
    assert CorrespondenceVerifier(LoopClosureConfig(correspondences="matcher"), None).mode == "descriptor"


def test_merge_matches_dedupes_keeping_the_best_score() -> None:
    a = Matches(np.array([[0, 1], [2, 2]]), np.array([0.5, 0.9]), np.zeros(0, np.int64), np.zeros(0, np.int64))
    b = Matches(np.array([[0, 1], [3, 0]]), np.array([0.7, 0.4]), np.zeros(0, np.int64), np.zeros(0, np.int64))
    m = merge_matches(a, b, 4, 3)
    got = {tuple(p): s for p, s in zip(m.pairs.tolist(), m.scores)}
    assert got == {(0, 1): 0.7, (2, 2): 0.9, (3, 0): 0.4}
    assert m.unmatched_x.tolist() == [1] and m.unmatched_y.tolist() == []


def test_make_loop_closer_respects_enabled() -> None:
    assert make_loop_closer(Config(loop_closure=LoopClosureConfig(enabled=False))) is None
    assert isinstance(make_loop_closer(Config()), LoopCloser)


def test_the_final_frame_is_a_keyframe_checked_for_loops_even_in_the_cooldown() -> None:
    cfg = LoopClosureConfig(min_frame_gap=30, max_verifications=2, keyframe_distance_m=4.0, cooldown_keyframes=1000)
    place = make_place(31, ground_per_m2=0.6)
    closer = LoopCloser(cfg)
    last_decisions: list = []
    accepted_before = 0
    for f in range(70):  # out and back as above; the cooldown silences detection after the first loop
        T = se3(0.0, (f - 20.0, 0.0, 0.0)) if f <= 40 else se3(180.0, (20.0 - (f - 41), 1.5, 0.0))
        pts, inst = observe(place, T, seed=f, frame_index=f)
        final = f == 69
        is_kf, dec = closer.add_frame(_scan(f, pts), inst, _G, T, final=final)
        if final:
            assert is_kf  # 69 is < 4 m after the last keyframe but still one
            last_decisions = dec
        else:
            accepted_before += sum(d.accepted for d in dec)
    assert accepted_before == 1
    assert last_decisions and last_decisions[0].query_frame == 69 and any(d.accepted for d in last_decisions)
