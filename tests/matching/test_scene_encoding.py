"""encode_scene / match_encoded (per-scene encoding cache) agree with match and with the batched network."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from sgm_odometry.config import config_from_dict
from sgm_odometry.errors import ModelError
from sgm_odometry.matching.batching import collate_instances
from sgm_odometry.matching.matcher import SHIPPED_WEIGHTS, DeepSGMMatcher, hard_matches, save_weights
from sgm_odometry.matching.model import DeepSGM
from sgm_odometry.matching.synthetic import knn_graph

from .helpers import pairs


def _matcher(tmp_path: Path, threshold: float = 0.2, seed: int | None = None) -> DeepSGMMatcher:
    """The shipped weights (seed None; matches on synthetic pairs) or random ones."""
    cfg = config_from_dict({"matching": {"match_threshold": threshold}})
    if seed is None:
        if not SHIPPED_WEIGHTS.is_file():
            pytest.skip(f"no shipped weights at {SHIPPED_WEIGHTS}")
        return DeepSGMMatcher(cfg, weights_path=SHIPPED_WEIGHTS)
    torch.manual_seed(seed)
    model = DeepSGM(cfg.matching, len(cfg.semantics.classes))
    path = save_weights(model, tmp_path / f"w{seed}.pt", tuple(cfg.semantics.classes))
    return DeepSGMMatcher(cfg, weights_path=path)


def test_match_encoded_equals_match_and_batched_forward(tmp_path: Path) -> None:
    matcher = _matcher(tmp_path)
    p = pairs(11, (37,), max_yaw_rad=0.4, extra_fraction=0.4)[0]
    assert len(p.x) != len(p.y)  # different sizes: the stacked cross step pads the smaller scene
    enc_x = matcher.encode_scene(p.x, p.graph_x)
    enc_y = matcher.encode_scene(p.y, p.graph_y)
    via_enc = matcher.match_encoded_detailed(enc_x, enc_y)
    direct = matcher.match_detailed(p.x, p.graph_x, p.y, p.graph_y)
    assert via_enc.status == direct.status == "ok"
    assert np.array_equal(via_enc.assignment, direct.assignment)
    assert np.array_equal(via_enc.matches.pairs, direct.matches.pairs) and len(direct.matches) >= 3
    assert np.array_equal(matcher.match_encoded(enc_x, enc_y).pairs, direct.matches.pairs)
    # the training path (both scenes stacked and padded in one batch) gives the same assignment
    bx = collate_instances([p.x], [p.graph_x])
    by = collate_instances([p.y], [p.graph_y])
    with torch.inference_mode():
        ref = torch.exp(matcher.model.eval()(bx, by, fast_sinkhorn=True)[0]).double().numpy()
    assert np.allclose(ref, direct.assignment, atol=1e-5)
    ref_m = hard_matches(ref, matcher.cfg.match_threshold)
    assert np.array_equal(ref_m.pairs, direct.matches.pairs)


def test_one_encoding_matches_many_and_sizes_may_differ(tmp_path: Path) -> None:
    matcher = _matcher(tmp_path)
    a, b = pairs(12, (25, 60))
    enc_ax = matcher.encode_scene(a.x, a.graph_x)
    # an encoding does not change when it is used: matching it twice, against scenes of other sizes, is stable
    for inst, graph in ((b.x, b.graph_x), (a.y, a.graph_y), (b.y, b.graph_y)):
        enc = matcher.encode_scene(inst, graph)
        r1 = matcher.match_encoded_detailed(enc_ax, enc)
        r2 = matcher.match_detailed(a.x, a.graph_x, inst, graph)
        assert r1.assignment.shape == (len(a.x) + 1, len(inst) + 1)
        assert np.array_equal(r1.assignment, r2.assignment)
        rt = matcher.match_encoded_detailed(enc, enc_ax)  # reverse order: the transposed problem
        assert rt.assignment.shape == (len(inst) + 1, len(a.x) + 1)
    # X against itself: every instance finds itself
    self_match = matcher.match_encoded(enc_ax, enc_ax)
    assert len(self_match) > 0 and (self_match.pairs[:, 0] == self_match.pairs[:, 1]).all()


def test_bad_scenes_encode_to_a_status_and_foreign_encodings_are_refused(tmp_path: Path) -> None:
    matcher = _matcher(tmp_path)
    p = pairs(13, (12,))[0]
    two = replace(
        p.x, centroids_m=p.x.centroids_m[:2], class_ids=p.x.class_ids[:2], point_counts=p.x.point_counts[:2],
        extents_m=p.x.extents_m[:2], fps_points_m=p.x.fps_points_m[:2], gt_instance_ids=p.x.gt_instance_ids[:2],
    )
    enc_two = matcher.encode_scene(two, knn_graph(two.centroids_m, 10))
    assert enc_two.status == "too_few_instances" and enc_two.num_instances == 2
    enc_y = matcher.encode_scene(p.y, p.graph_y)
    res = matcher.match_encoded_detailed(enc_two, enc_y)
    assert res.status == "too_few_instances" and len(res.matches) == 0 and res.assignment.shape == (3, len(p.y) + 1)
    bad = replace(p.x, centroids_m=np.where(np.arange(12)[:, None] == 3, np.nan, p.x.centroids_m))
    enc_bad = matcher.encode_scene(bad, p.graph_x)
    assert enc_bad.status == "non_finite_input"
    assert matcher.match_encoded_detailed(enc_y, enc_bad).status == "non_finite_input"
    other = _matcher(tmp_path, seed=4)
    with pytest.raises(ModelError, match="another matcher"):
        other.match_encoded(other.encode_scene(p.x, p.graph_x), enc_y)
    # reloading weights invalidates old encodings (they hold the old weights' features)
    enc_x = matcher.encode_scene(p.x, p.graph_x)
    matcher.load_weights()
    with pytest.raises(ModelError, match="re-encode"):
        matcher.match_encoded(enc_x, enc_y)
