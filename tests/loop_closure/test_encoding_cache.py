"""Loop verification encodes each keyframe once for the matcher (encode_scene/match_encoded), not per pair."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from sgm_odometry.config import LoopClosureConfig
from sgm_odometry.loop_closure.closer import CorrespondenceVerifier
from sgm_odometry.types import Matches


class CountingMatcher:
    """match(x, y) pairs instance i of x with i of y; the encoded path gives the same and counts encodings."""

    def __init__(self) -> None:
        self.encoded: list[int] = []

    def match(self, inst_x, graph_x, inst_y, graph_y) -> Matches:  # noqa: ANN001
        n = min(inst_x, inst_y)
        pairs = np.stack([np.arange(n), np.arange(n)], axis=1)
        return Matches(pairs, np.ones(n), np.arange(n, inst_x), np.arange(n, inst_y))

    def encode_scene(self, instances, graph):  # noqa: ANN001
        self.encoded.append(instances)
        return ("enc", instances)

    def match_encoded(self, enc_x, enc_y) -> Matches:  # noqa: ANN001
        return self.match(enc_x[1], None, enc_y[1], None)


def _kf(kid: int, n: int) -> SimpleNamespace:
    return SimpleNamespace(keyframe_id=kid, instances=n, graph=object())


def test_keyframes_are_encoded_once_and_matches_equal_the_plain_path() -> None:
    m = CountingMatcher()
    v = CorrespondenceVerifier(LoopClosureConfig(), m)
    query, cands = _kf(9, 7), [_kf(1, 5), _kf(2, 9), _kf(3, 6)]
    for c in cands:
        got = v._matcher_matches(query, c)
        want = m.match(query.instances, None, c.instances, None)
        np.testing.assert_array_equal(got.pairs, want.pairs)
    assert sorted(m.encoded) == [5, 6, 7, 9]  # the query once, each candidate once
    v._matcher_matches(_kf(10, 8), cands[0])  # next query: the candidate's encoding is reused
    assert sorted(m.encoded) == [5, 6, 7, 8, 9]
    unsaved = _kf(-1, 4)  # not in the database yet: encoded, never cached
    v._matcher_matches(unsaved, cands[1]); v._matcher_matches(unsaved, cands[1])
    assert m.encoded.count(4) == 2


def test_verifier_uses_the_soft_assignment_candidates() -> None:
    from sgm_odometry.matching.matcher import MatchResult, candidate_matches, hard_matches

    prob = np.array([[0.50, 0.30, 0.20], [0.35, 0.40, 0.25], [0.15, 0.30, 0.0]])  # 2 x 2 + dustbins

    class SoftMatcher(CountingMatcher):
        def match_encoded_detailed(self, enc_x, enc_y) -> MatchResult:  # noqa: ANN001
            return MatchResult(hard_matches(prob, 0.45), prob, "ok")

    q, c = _kf(5, 2), _kf(1, 2)
    hard = CorrespondenceVerifier(LoopClosureConfig(matcher_top_k=0), SoftMatcher())._matcher_matches(q, c)
    assert hard.pairs.tolist() == [[0, 0], [1, 1]]  # top_k 0: match_encoded (here the plain i <-> i path)
    soft = CorrespondenceVerifier(LoopClosureConfig(), SoftMatcher(), top_k=2, min_prob=0.2)._matcher_matches(q, c)
    want = candidate_matches(prob, 2, 0.2)
    assert soft.pairs.tolist() == want.pairs.tolist() and len(soft) == 4


def test_a_query_encoding_made_elsewhere_is_used_and_does_not_evict_candidates() -> None:
    m = CountingMatcher()
    v = CorrespondenceVerifier(LoopClosureConfig(), m)
    v._encodings_max = 2
    c1, c2 = _kf(1, 5), _kf(2, 6)
    for qid, n in ((20, 7), (21, 8), (22, 9)):
        q = _kf(qid, n)
        v.set_query_encoding(qid, ("enc", n))  # e.g. the odometry front end's encoding of this scan
        for c in (c1, c2):
            got = v._matcher_matches(q, c)
            assert got.pairs.tolist() == m.match(n, None, c.instances, None).pairs.tolist()
    assert sorted(m.encoded) == [5, 6]  # queries never encoded here; both candidates stayed cached
    v.set_query_encoding(23, None)
    v._matcher_matches(_kf(23, 4), c1)
    assert m.encoded.count(4) == 1  # without one, the verifier encodes the query itself
