from dataclasses import replace

import numpy as np
import pytest
import torch

from sgm_odometry.config import MatchingConfig
from sgm_odometry.matching.augment import transform_instances, yaw_transform
from sgm_odometry.matching.batching import InstanceBatch, collate_instances
from sgm_odometry.matching.loss import matching_loss
from sgm_odometry.matching.model import ABLATIONS, DeepSGM, ablation_name

from .helpers import N_CLASSES, batch, pairs, small_model


def test_output_shape_dustbin_last_and_padding_minus_inf() -> None:
    ps = pairs(0, (12, 20))
    bx, by, _ = batch(ps)
    model = small_model().eval()
    with torch.no_grad():
        out = model(bx, by)
    m, n = bx.max_instances, by.max_instances
    assert out.shape == (2, m + 1, n + 1)
    mx, ny = len(ps[0].x), len(ps[0].y)
    assert torch.isinf(out[0, mx:m]).all() and torch.isinf(out[0, :, ny:n]).all()
    p = out[0].exp()
    # columns are normalised last (exact); rows after 50 iterations to within Sinkhorn's convergence
    assert torch.allclose(torch.cat([p[:mx, :ny], p[-1:, :ny]], 0).sum(0), torch.ones(ny), atol=1e-4)
    assert torch.allclose(torch.cat([p[:mx, :ny], p[:mx, -1:]], 1).sum(1), torch.ones(mx), atol=0.03)


def _corrupt_padding(b: InstanceBatch) -> InstanceBatch:
    """Fill padded slots with large garbage (the model, not zero padding, must keep them out)."""
    pad = ~b.mask
    g = torch.Generator().manual_seed(7)
    cen = torch.where(pad[..., None], torch.randn(b.centroids_m.shape, generator=g) * 500, b.centroids_m)
    hot = torch.where(pad[..., None], torch.rand(b.one_hot.shape, generator=g) * 9, b.one_hot)
    pts = torch.where(pad[..., None, None], torch.randn(b.points_m.shape, generator=g) * 300, b.points_m)
    nb = torch.where(pad[..., None], torch.zeros_like(b.neighbors), b.neighbors)  # padded rows point at real node 0
    return InstanceBatch(cen, hot, pts, nb, b.mask)


@pytest.mark.parametrize("aggregation,geometry", [("max", "none"), ("sum", "none"), ("max", "distance")])
def test_scene_alone_equals_scene_in_padded_batch_eval(aggregation: str, geometry: str) -> None:
    ps = pairs(1, (15, 40, 9))
    model = small_model(gcn_aggregation=aggregation, self_attention_geometry=geometry).eval()
    bx, by, _ = batch(ps)
    bx, by = _corrupt_padding(bx), _corrupt_padding(by)
    with torch.no_grad():
        together = model(bx, by)
        for b, p in enumerate(ps):
            ax, ay, _ = batch([p])
            alone = model(ax, ay)[0]
            m, n = len(p.x), len(p.y)
            t = together[b]
            assert torch.allclose(alone[:m, :n], t[:m, :n], atol=1e-5)
            assert torch.allclose(alone[:m, -1], t[:m, -1], atol=1e-5)
            assert torch.allclose(alone[-1, :n], t[-1, :n], atol=1e-5)


@pytest.mark.parametrize("geometry", ["none", "distance"])
def test_padding_does_not_change_training_mode_output_or_bn_statistics(geometry: str) -> None:
    # In training mode batch-norm statistics depend on the batch (as in any BN network), so the check is:
    # one pair alone vs the same pair padded with garbage slots -> same output, same running stats.
    p = pairs(2, (18,))
    a = small_model(seed=3, self_attention_geometry=geometry).train()
    b = small_model(seed=3, self_attention_geometry=geometry).train()
    ax, ay, _ = batch(p)
    px, py, _ = batch(p, min_slots=31)
    px, py = _corrupt_padding(px), _corrupt_padding(py)
    out_a = a(ax, ay)
    out_b = b(px, py)
    m, n = len(p[0].x), len(p[0].y)
    assert torch.allclose(out_a[0, :m, :n], out_b[0, :m, :n], atol=1e-5)
    assert torch.allclose(out_a[0, -1, :n], out_b[0, -1, :n], atol=1e-5)
    for (ka, va), (_, vb) in zip(a.state_dict().items(), b.state_dict().items()):
        if "running" in ka:
            assert torch.allclose(va, vb, atol=1e-5), ka


def _rotated_pair(seed: int, yaw: float):
    p = pairs(seed, (25,))[0]
    y_rot = transform_instances(p.y, yaw_transform(yaw, (3.0, -2.0, 0.0)))
    return p, y_rot


@pytest.mark.parametrize("geometry", ["none", "distance"])
def test_yaw_invariant_config_gives_the_same_assignment_for_any_yaw(geometry: str) -> None:
    model = small_model(seed=4, self_attention_geometry=geometry).eval()
    p, y_rot = _rotated_pair(5, np.pi * 0.83)
    bx = collate_instances([p.x], [p.graph_x])
    with torch.no_grad():
        ref = model(bx, collate_instances([p.y], [p.graph_y]))
        rot = model(bx, collate_instances([y_rot], [p.graph_y]))
    assert torch.allclose(ref.exp(), rot.exp(), atol=1e-4)


def test_raw_centroid_config_depends_on_yaw() -> None:
    # the check above can fail: the paper's raw inputs are frame dependent
    model = small_model(seed=4, spatial_features="raw", shape_frame="sensor").eval()
    p, y_rot = _rotated_pair(5, np.pi * 0.83)
    bx = collate_instances([p.x], [p.graph_x])
    with torch.no_grad():
        ref = model(bx, collate_instances([p.y], [p.graph_y]))
        rot = model(bx, collate_instances([y_rot], [p.graph_y]))
    assert not torch.allclose(ref.exp(), rot.exp(), atol=1e-3)


@pytest.mark.parametrize("name", list(ABLATIONS))
def test_ablations_run_and_gradients_reach_every_parameter(name: str) -> None:
    cfg = MatchingConfig(**ABLATIONS[name])
    assert ablation_name(cfg) == name
    torch.manual_seed(0)
    model = DeepSGM(cfg, N_CLASSES).train()
    names = {n.split(".")[0] for n, _ in model.named_parameters()}
    assert ("shape_branch" in names) == cfg.use_shape_branch
    assert ("spatial_gcn" in names) == cfg.use_spatial_branch
    assert ("self_attention" in names) == cfg.use_self_attention
    assert ("cross_attention" in names) == cfg.use_cross_attention
    bx, by, t = batch(pairs(6, (14, 21)))
    out = model(bx, by)
    assert out.shape == (2, bx.max_instances + 1, by.max_instances + 1)
    loss = matching_loss(out, t)
    assert torch.isfinite(loss)
    loss.backward()
    dead = [n for n, prm in model.named_parameters() if prm.grad is None or not torch.isfinite(prm.grad).all() or float(prm.grad.abs().sum()) == 0.0]
    assert not dead, dead


@pytest.mark.parametrize(
    "overrides",
    [
        {"attention_residual": False, "attention_dim": None, "attention_heads": 1, "tnet": False, "shape_points": 16},  # paper-literal
        {"attention_ffn": True, "gcn_aggregation": "sum", "spatial_features": "raw", "shape_frame": "sensor"},
        {"self_attention_geometry": "distance", "distance_embedding_dim": 8},
        {"attention_dim": 32, "attention_heads": 2},  # attention narrower than the features
    ],
)
def test_other_variants_run_and_train(overrides: dict) -> None:
    model = small_model(**overrides).train()
    bx, by, t = batch(pairs(7, (10, 13)))
    loss = matching_loss(model(bx, by), t)
    loss.backward()
    assert torch.isfinite(loss)
    assert all(prm.grad is not None and torch.isfinite(prm.grad).all() for prm in model.parameters())


def test_constructor_loads_nothing_and_follows_input_dtype_device() -> None:
    model = small_model().double().eval()
    p = pairs(8, (11,))
    bx = collate_instances([p[0].x], [p[0].graph_x], dtype=torch.float64)
    by = collate_instances([p[0].y], [p[0].graph_y], dtype=torch.float64)
    with torch.no_grad():
        out = model(bx, by)
    assert out.dtype == torch.float64 and out.device == bx.mask.device
    assert torch.isfinite(out[0, : len(p[0].x), : len(p[0].y)]).all()


def test_tiny_scenes_do_not_crash() -> None:
    # a scene with one instance has no neighbours at all (k = 0)
    p = pairs(9, (6,))[0]
    one = replace(
        p.x, centroids_m=p.x.centroids_m[:1], class_ids=p.x.class_ids[:1], point_counts=p.x.point_counts[:1],
        extents_m=p.x.extents_m[:1], fps_points_m=p.x.fps_points_m[:1], gt_instance_ids=p.x.gt_instance_ids[:1],
    )
    from sgm_odometry.matching.synthetic import knn_graph

    bx = collate_instances([one], [knn_graph(one.centroids_m, 10)])
    by = collate_instances([p.y], [p.graph_y])
    model = small_model().eval()
    with torch.no_grad():
        out = model(bx, by)
    assert out.shape == (1, 2, len(p.y) + 1) and torch.isfinite(out[0, 0]).all()


def test_inference_caches_follow_weight_updates_and_loads() -> None:
    bx, by, t = batch(pairs(10, (12, 16)))
    model = small_model(seed=0).eval()
    with torch.inference_mode():
        model(bx, by)  # fills the folded-BN caches
    other = small_model(seed=5).eval()
    model.load_state_dict(other.state_dict())
    with torch.inference_mode():
        assert torch.allclose(model(bx, by), other(bx, by), atol=1e-6, equal_nan=True)
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    model.train()
    matching_loss(model(bx, by), t).backward()
    opt.step()  # in-place parameter and running-statistic updates
    model.eval()
    fresh = small_model(seed=0).eval()
    fresh.load_state_dict(model.state_dict())
    with torch.no_grad():
        assert torch.allclose(model(bx, by), fresh(bx, by), atol=1e-6, equal_nan=True)


def test_distance_geometry_changes_the_output_and_old_files_keep_their_architecture() -> None:
    from sgm_odometry.matching.matcher import architecture_dict

    p = pairs(8, (20,))[0]
    bx, by = collate_instances([p.x], [p.graph_x]), collate_instances([p.y], [p.graph_y])
    plain = small_model(seed=5, self_attention_geometry="none").eval()
    geo = small_model(seed=5, self_attention_geometry="distance").eval()
    with torch.no_grad():
        assert not torch.allclose(plain(bx, by).exp(), geo(bx, by).exp(), atol=1e-3)
    # the keys added for the geometric term stay out of the architecture (and hash) of the earlier network
    assert "self_attention_geometry" not in architecture_dict(MatchingConfig(self_attention_geometry="none"))
    arch = architecture_dict(MatchingConfig(self_attention_geometry="distance"))
    assert arch["self_attention_geometry"] == "distance" and arch["distance_embedding_dim"] == 12


def test_narrow_attention_stacked_inference_equals_the_per_kind_path() -> None:
    # the stacked inference path (scene_cache + cached_features) against the per-kind layers of features()
    model = small_model(seed=3, attention_dim=32, attention_heads=2).eval()
    p = pairs(12, (21,), extra_fraction=0.0, drop_fraction=0.0)[0]
    bx, by = collate_instances([p.x], [p.graph_x]), collate_instances([p.y], [p.graph_y])
    with torch.inference_mode():
        cx, cy = model.scene_cache(bx), model.scene_cache(by)
        assert "stack:q" in cx and cx["stack:q"].shape[-1] == 16  # 32 wide, 2 heads
        fx, fy = model.cached_features(cx, bx.mask, cy, by.mask)
        rx, ry = model.features(bx, by)
    assert fx.shape == rx.shape and fx.shape[-1] == 3 * model.dim
    assert torch.allclose(fx, rx, atol=1e-5) and torch.allclose(fy, ry, atol=1e-5)


def test_attention_width_is_checked_and_absent_from_older_architectures() -> None:
    from pydantic import ValidationError

    from sgm_odometry.matching.matcher import architecture_dict

    with pytest.raises(ValidationError, match="multiple of attention_heads"):
        MatchingConfig(attention_dim=30, attention_heads=4)
    with pytest.raises(ValidationError, match="attention_dim: null"):
        MatchingConfig(attention_dim=64, attention_residual=False)
    assert MatchingConfig(attention_dim=None, attention_residual=False).attention_dim is None
    assert "attention_dim" not in architecture_dict(MatchingConfig(attention_dim=None))
    assert architecture_dict(MatchingConfig(attention_dim=64, attention_heads=2))["attention_dim"] == 64


@pytest.mark.parametrize(("k", "c"), [(128, 16), (128, 8), (128, 48), (128, 32), (7, 16), (6, 24), (1, 3)])
def test_max_over_middle_equals_amax(k: int, c: int) -> None:
    from sgm_odometry.matching.model import max_over_middle

    x = torch.randn(5, k, c)
    assert torch.equal(max_over_middle(x), x.amax(1))
