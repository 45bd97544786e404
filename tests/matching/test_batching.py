from dataclasses import replace

import numpy as np
import pytest
import torch

from sgm_odometry.errors import ModelError
from sgm_odometry.matching.batching import collate_instances, collate_matches
from sgm_odometry.matching.synthetic import knn_graph
from sgm_odometry.types import InstanceGraph, Matches

from .helpers import K_POINTS, N_CLASSES, pairs


def test_collate_pads_features_neighbours_and_masks() -> None:
    ps = pairs(0, (5, 12))
    ps[0] = replace(ps[0], graph_x=knn_graph(ps[0].x.centroids_m, 3))  # k differs per scene
    b = collate_instances([p.x for p in ps], [p.graph_x for p in ps])
    assert b.centroids_m.shape == (2, 12, 3) and b.one_hot.shape == (2, 12, N_CLASSES)
    assert b.points_m.shape == (2, 12, K_POINTS, 3) and b.neighbors.shape == (2, 12, 10)
    assert b.counts.tolist() == [5, 12]
    assert b.mask[0, :5].all() and not b.mask[0, 5:].any()
    assert (b.neighbors[0, :5, 3:] == -1).all() and (b.neighbors[0, 5:] == -1).all()
    assert torch.equal(b.neighbors[0, :5, :3], torch.from_numpy(ps[0].graph_x.neighbors))
    assert float(b.centroids_m[0, 5:].abs().sum()) == 0.0
    assert np.allclose(b.centroids_m[1].numpy(), ps[1].x.centroids_m, atol=1e-5)
    assert torch.equal(b.one_hot[1].argmax(1), torch.from_numpy(ps[1].x.class_ids))


def test_collate_rejects_inconsistent_inputs() -> None:
    p = pairs(1, (6,))[0]
    with pytest.raises(ModelError, match="graph has"):
        collate_instances([p.x], [knn_graph(p.x.centroids_m[:4], 3)])
    bad = InstanceGraph(np.full((6, 2), 9, dtype=np.int64), np.zeros((0, 2), dtype=np.int64))
    with pytest.raises(ModelError, match="out of range"):
        collate_instances([p.x], [bad])
    other = replace(p.y, class_names=tuple(reversed(p.y.class_names)))
    with pytest.raises(ModelError, match="class_names"):
        collate_instances([p.x, other], [p.graph_x, p.graph_y])


def test_collate_matches_targets_and_dustbin_index() -> None:
    ps = pairs(2, (10, 7))
    bx = collate_instances([p.x for p in ps], [p.graph_x for p in ps])
    by = collate_instances([p.y for p in ps], [p.graph_y for p in ps])
    t = collate_matches([p.matches for p in ps], bx, by)
    n_max = by.max_instances
    for b, p in enumerate(ps):
        col = t.col_of_x[b].numpy()
        assert (col[p.matches.pairs[:, 0]] == p.matches.pairs[:, 1]).all()
        assert (col[p.matches.unmatched_x] == n_max).all()
        assert (col[len(p.x):] == -1).all()
        assert np.flatnonzero(t.y_to_dustbin[b].numpy()).tolist() == p.matches.unmatched_y.tolist()
    dup = Matches(np.array([[0, 1], [0, 2]]), np.ones(2), np.zeros(0, np.int64), np.zeros(0, np.int64))
    with pytest.raises(ModelError, match="twice"):
        collate_matches([dup, ps[1].matches], bx, by)
    out = Matches(np.array([[0, 99]]), np.ones(1), np.zeros(0, np.int64), np.zeros(0, np.int64))
    with pytest.raises(ModelError, match="outside"):
        collate_matches([out, ps[1].matches], bx, by)
