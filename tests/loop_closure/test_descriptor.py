"""Descriptor: invariant to yaw (incl. 180 deg reverse revisits), separates places, proposes correspondences."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sgm_odometry.loop_closure.descriptor import (
    DescriptorParams,
    compute_descriptor,
    global_dimension,
    local_match_score,
    propose_correspondences,
    similarity,
    similarity_matrix,
)
from sgm_odometry.types import Instances
from tests.loop_closure.synth import CLASS_NAMES, make_place, observe, se3


def _rigid(inst: Instances, T: np.ndarray) -> Instances:
    return replace(inst, centroids_m=inst.centroids_m @ T[:3, :3].T + T[:3, 3])


@pytest.mark.parametrize("yaw_deg", [30.0, 90.0, 180.0, -135.0])
def test_global_and_local_descriptors_are_yaw_invariant(yaw_deg: float) -> None:
    _, inst = observe(make_place(1), se3(), seed=0)
    a = compute_descriptor(inst)
    b = compute_descriptor(_rigid(inst, se3(yaw_deg, (5.0, -3.0, 0.2))))
    assert similarity(a, b) == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_allclose(a.local, b.local, atol=1e-5)


def test_descriptor_depends_on_layout_not_only_class_counts() -> None:
    place = make_place(1)
    _, inst = observe(place, se3(), seed=0)
    _, revisit = observe(place, se3(180.0, (3.0, 1.0, 0.0)), seed=5)
    rng = np.random.default_rng(0)
    shuffled = replace(inst, centroids_m=rng.permutation(inst.centroids_m))  # same classes, other layout
    d, d_shuf, d_rev = compute_descriptor(inst), compute_descriptor(shuffled), compute_descriptor(revisit)
    assert similarity(d, d_shuf) < 0.99  # uniform random layouts share distance statistics: global is weak here
    assert local_match_score(inst, d, shuffled, d_shuf) < 0.3  # ... the local neighbourhoods are not
    assert local_match_score(revisit, d_rev, inst, d) > 0.5


def test_local_match_score_separates_revisits_from_other_places() -> None:
    negs = [observe(make_place(100 + i), se3(), seed=i)[1] for i in range(15)]
    d_negs = [compute_descriptor(n) for n in negs]
    for s in range(3):
        place = make_place(s)
        _, a = observe(place, se3(), seed=1)
        _, b = observe(place, se3(180.0, (3.0, 1.5, 0.0)), seed=2)
        da, db = compute_descriptor(a), compute_descriptor(b)
        pos = local_match_score(b, db, a, da)
        neg = max(local_match_score(b, db, n, dn) for n, dn in zip(negs, d_negs))
        assert pos > neg + 0.2, (pos, neg)


def test_reverse_revisit_is_more_similar_than_other_places() -> None:
    place = make_place(7)
    _, first = observe(place, se3(0.0, (0.0, 0.0, 0.0)), seed=1)
    # drive back the other way, 3 m beside the first visit, other samples and missed objects
    _, back = observe(place, se3(180.0, (3.0, 1.5, 0.0)), seed=2)
    d_first, d_back = compute_descriptor(first), compute_descriptor(back)
    s_pos = similarity(d_first, d_back)
    s_neg = [similarity(d_back, compute_descriptor(observe(make_place(100 + i), se3(), seed=i)[1])) for i in range(20)]
    assert s_pos > 0.9
    assert s_pos > max(s_neg) + 0.05


def test_similarity_matrix_is_pairwise_similarity_and_dimension_is_documented() -> None:
    descs = [compute_descriptor(observe(make_place(s), se3(), seed=s)[1]) for s in range(4)]
    G = np.stack([d.global_vec for d in descs])
    S = similarity_matrix(G[:2], G)
    assert S.shape == (2, 4)
    assert S[1, 3] == pytest.approx(similarity(descs[1], descs[3]), abs=1e-6)
    assert G.shape[1] == global_dimension(len(CLASS_NAMES), DescriptorParams())
    np.testing.assert_allclose(np.linalg.norm(G, axis=1), 1.0, atol=1e-5)


def test_empty_and_single_instance_scans() -> None:
    empty = Instances.empty(CLASS_NAMES, 8)
    d0 = compute_descriptor(empty)
    assert not d0.global_vec.any() and d0.local.shape[0] == 0
    _, inst = observe(make_place(3), se3(), seed=0)
    one = Instances(
        centroids_m=inst.centroids_m[:1], class_ids=inst.class_ids[:1], class_names=CLASS_NAMES,
        point_counts=inst.point_counts[:1], extents_m=inst.extents_m[:1], fps_points_m=inst.fps_points_m[:1],
        gt_instance_ids=inst.gt_instance_ids[:1],
    )
    d1 = compute_descriptor(one)
    assert similarity(d0, compute_descriptor(inst)) == 0.0
    assert not d1.can_propose.any()  # no neighbours: nothing to describe it
    m = propose_correspondences(empty, d0, inst, compute_descriptor(inst))
    assert len(m) == 0 and m.unmatched_y.size == len(inst)


def test_proposals_contain_the_true_correspondences_of_a_reverse_revisit() -> None:
    place = make_place(11)
    _, a = observe(place, se3(), seed=1)
    _, b = observe(place, se3(180.0, (2.0, -1.0, 0.0)), seed=2)
    m = propose_correspondences(b, compute_descriptor(b), a, compute_descriptor(a))
    assert len(m) > 0
    same_class = b.class_ids[m.pairs[:, 0]] == a.class_ids[m.pairs[:, 1]]
    assert same_class.all()
    correct = b.gt_instance_ids[m.pairs[:, 0]] == a.gt_instance_ids[m.pairs[:, 1]]
    common = np.intersect1d(a.gt_instance_ids, b.gt_instance_ids)
    # most objects seen in both scans get their true partner among the proposals
    assert correct.sum() >= 0.6 * len(common)
    assert correct.mean() > 0.2  # enough for RANSAC
