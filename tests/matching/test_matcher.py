from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from sgm_odometry.config import Config, config_from_dict
from sgm_odometry.errors import ModelError
from sgm_odometry.matching.matcher import DeepSGMMatcher, candidate_matches, hard_matches, read_weights, save_weights
from sgm_odometry.matching.model import DeepSGM
from sgm_odometry.matching.synthetic import knn_graph

from .helpers import pairs


def _weights(tmp_path: Path, config: Config | None = None, seed: int = 0) -> Path:
    config = config or Config()
    torch.manual_seed(seed)
    model = DeepSGM(config.matching, len(config.semantics.classes))
    return save_weights(model, tmp_path / "w.pt", tuple(config.semantics.classes), extra={"note": "test"})


def test_hard_matches_are_mutual_and_above_threshold() -> None:
    p = np.array(
        [
            [0.80, 0.10, 0.00, 0.10],  # 0 -> 0 (0.8 > T)
            [0.00, 0.55, 0.40, 0.05],  # 1 -> 1 but 0.55 < T
            [0.05, 0.05, 0.05, 0.85],  # 2 -> dustbin
            [0.15, 0.30, 0.55, 2.00],  # dustbin row
        ]
    )
    m = hard_matches(p, 0.7)
    assert m.pairs.tolist() == [[0, 0]] and m.scores.tolist() == [0.8]
    assert m.unmatched_x.tolist() == [1, 2] and m.unmatched_y.tolist() == [1, 2]
    low = hard_matches(p, 0.5)
    assert low.pairs.tolist() == [[0, 0], [1, 1]]
    # not mutual: row 1's best is column 1 but column 1's best is row 0
    q = np.array([[0.2, 0.75, 0.05], [0.1, 0.6, 0.3], [0.7, 0.1, 1.0]])
    assert hard_matches(q, 0.5).pairs.tolist() == [[0, 1]]


def test_candidate_matches_top_k_both_directions() -> None:
    p = np.array(
        [
            [0.50, 0.30, 0.01, 0.19],  # row 0: best 0, then 1
            [0.40, 0.05, 0.45, 0.10],  # row 1: best 2, then 0
            [0.03, 0.60, 0.02, 0.35],  # row 2: best 1
            [0.07, 0.05, 0.52, 0.00],  # dustbin row (never a candidate)
        ]
    )
    one = candidate_matches(p, 1, 0.0)
    # rows' bests (0,0), (1,2), (2,1) and columns' bests (0,0), (2,1), (1,2): the mutual set here
    assert sorted(map(tuple, one.pairs.tolist())) == [(0, 0), (1, 2), (2, 1)]
    two = candidate_matches(p, 2, 0.2)
    got = sorted(map(tuple, two.pairs.tolist()))
    # top-2 of rows: (0,0),(0,1),(1,2),(1,0),(2,1),(2,0); of columns: (0,0),(1,0),(2,1),(0,1),(1,2),(0,2); P > 0.2
    assert got == [(0, 0), (0, 1), (1, 0), (1, 2), (2, 1)]
    assert np.allclose(two.scores, [p[i, j] for i, j in two.pairs])
    for i, j in hard_matches(p, 0.4).pairs.tolist():  # a superset of the hard matches above min_prob
        assert (i, j) in got
    assert len(candidate_matches(p, 0, 0.0)) == 0 and len(candidate_matches(np.zeros((1, 3)), 2, 0.0)) == 0
    assert candidate_matches(p, 2, 0.99).unmatched_x.tolist() == [0, 1, 2]


def test_save_load_roundtrip_and_match(tmp_path: Path) -> None:
    path = _weights(tmp_path)
    meta, _ = read_weights(path)
    assert meta["ablation"] == "DeepSGM" and meta["version"] == 1 and meta["extra"] == {"note": "test"}
    p = pairs(3, (30,), max_yaw_rad=0.3)[0]
    cfg = Config()
    a = DeepSGMMatcher(cfg, weights_path=path)  # constructor reads nothing ...
    assert not a.loaded
    res = a.match_detailed(p.x, p.graph_x, p.y, p.graph_y)  # ... the first match does
    assert a.loaded and res.assignment.shape == (len(p.x) + 1, len(p.y) + 1)
    b = DeepSGMMatcher(cfg)
    b.load_weights(path)
    res_b = b.match_detailed(p.x, p.graph_x, p.y, p.graph_y)
    assert np.allclose(res.assignment, res_b.assignment, atol=1e-6)
    m = res.matches
    assert len(m) + len(m.unmatched_x) == len(p.x) and len(m) + len(m.unmatched_y) == len(p.y)
    if len(m):
        assert (m.scores > cfg.matching.match_threshold).all()
        assert np.allclose(m.scores, res.assignment[m.pairs[:, 0], m.pairs[:, 1]])
    assert res.status in ("ok", "no_match_above_threshold")


def test_too_few_instances_give_empty_matches_not_an_exception(tmp_path: Path) -> None:
    matcher = DeepSGMMatcher(Config(), weights_path=_weights(tmp_path))
    p = pairs(4, (12,))[0]
    two = replace(
        p.x, centroids_m=p.x.centroids_m[:2], class_ids=p.x.class_ids[:2], point_counts=p.x.point_counts[:2],
        extents_m=p.x.extents_m[:2], fps_points_m=p.x.fps_points_m[:2], gt_instance_ids=p.x.gt_instance_ids[:2],
    )
    res = matcher.match_detailed(two, knn_graph(two.centroids_m, 10), p.y, p.graph_y)
    assert res.status == "too_few_instances" and len(res.matches) == 0
    assert res.matches.unmatched_x.tolist() == [0, 1] and len(res.matches.unmatched_y) == len(p.y)
    bad = replace(p.x, centroids_m=np.where(np.arange(12)[:, None] == 3, np.nan, p.x.centroids_m))
    assert matcher.match_detailed(bad, p.graph_x, p.y, p.graph_y).status == "non_finite_input"


def test_weights_errors_are_model_errors(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="not found"):
        DeepSGMMatcher(Config()).load_weights(tmp_path / "missing.pt")
    with pytest.raises(ModelError, match="no weights"):
        p = pairs(5, (8,))[0]
        DeepSGMMatcher(Config()).match(p.x, p.graph_x, p.y, p.graph_y)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(ModelError, match="not a readable"):
        DeepSGMMatcher(Config()).load_weights(junk)
    other = tmp_path / "other.pt"
    torch.save({"metadata": {"format": "something-else"}, "state_dict": {}}, other)
    with pytest.raises(ModelError, match="unknown weights format"):
        DeepSGMMatcher(Config()).load_weights(other)
    path = _weights(tmp_path)
    ablated = config_from_dict({"matching": {"use_shape_branch": False}})
    with pytest.raises(ModelError, match="use_shape_branch"):
        DeepSGMMatcher(ablated).load_weights(path)
    runtime_only = config_from_dict({"matching": {"match_threshold": 0.5, "sinkhorn_iterations": 20}})
    DeepSGMMatcher(runtime_only).load_weights(path)  # runtime keys may differ from the file
    classes = dict(Config().semantics.classes)
    classes.pop("pole")
    fewer = config_from_dict({"semantics": {"classes": {k: v.model_dump() for k, v in classes.items()}}})
    with pytest.raises(ModelError, match="classes"):
        DeepSGMMatcher(fewer).load_weights(path)
    blob = torch.load(path, weights_only=True)
    blob["metadata"]["version"] = 99
    newer = tmp_path / "newer.pt"
    torch.save(blob, newer)
    with pytest.raises(ModelError, match="newer"):
        DeepSGMMatcher(Config()).load_weights(newer)
    blob["metadata"]["version"] = 1
    blob["state_dict"].pop("dustbin")
    broken = tmp_path / "broken.pt"
    torch.save(blob, broken)
    with pytest.raises(ModelError, match="do not fit"):
        DeepSGMMatcher(Config()).load_weights(broken)


def test_from_model_keeps_the_training_flag() -> None:
    cfg = Config()
    torch.manual_seed(0)
    model = DeepSGM(cfg.matching, len(cfg.semantics.classes)).train()
    matcher = DeepSGMMatcher.from_model(model, cfg)
    p = pairs(6, (10,))[0]
    matcher.match(p.x, p.graph_x, p.y, p.graph_y)
    assert model.training


def test_make_matcher_loads_configured_weights_or_returns_none(tmp_path: Path) -> None:
    from sgm_odometry.matching import make_matcher

    assert make_matcher(config_from_dict({"matching": {"weights_path": str(tmp_path / "none.pt")}})) is None
    path = _weights(tmp_path)
    matcher = make_matcher(config_from_dict({"matching": {"weights_path": str(path)}}))
    assert matcher is not None and matcher.loaded and matcher.weights_path == path
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"x")
    with pytest.raises(ModelError):
        make_matcher(config_from_dict({"matching": {"weights_path": str(junk)}}))


def test_geometry_key_is_part_of_the_architecture_check(tmp_path: Path) -> None:
    # a file of the network without the geometric term: no key in its architecture (as files from before it existed)
    plain = _weights(tmp_path, config_from_dict({"matching": {"self_attention_geometry": "none"}}))
    geo_cfg = config_from_dict({"matching": {"self_attention_geometry": "distance"}})
    with pytest.raises(ModelError, match="self_attention_geometry: file 'none'"):
        DeepSGMMatcher(geo_cfg).load_weights(plain)
    torch.manual_seed(1)
    geo = save_weights(DeepSGM(geo_cfg.matching, len(geo_cfg.semantics.classes)), tmp_path / "geo.pt",
                       tuple(geo_cfg.semantics.classes))
    assert read_weights(geo)[0]["architecture"]["self_attention_geometry"] == "distance"
    m = DeepSGMMatcher(geo_cfg)
    m.load_weights(geo)
    p = pairs(9, (15,))[0]
    assert m.match_detailed(p.x, p.graph_x, p.y, p.graph_y).assignment.shape == (len(p.x) + 1, len(p.y) + 1)
    with pytest.raises(ModelError, match="self_attention_geometry"):
        DeepSGMMatcher(config_from_dict({"matching": {"self_attention_geometry": "none"}})).load_weights(geo)
