"""Shrinking trained weights (fewer / narrower heads, narrower shape and T-Net layers, fewer RBFs) for a fine-tune start."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sgm_odometry.config import MatchingConfig
from sgm_odometry.matching.model import DeepSGM
from sgm_odometry.matching.shrink import _rbf, attention_inputs, point_mlp_activations, refit_geo, shrink_state

from .helpers import N_CLASSES, batch, pairs

SRC = MatchingConfig(gcn_dims=[16, 16, 32], attention_dim=None, attention_heads=4, shape_mlp_dims=[8, 16, 24], tnet_dims=[8, 16])


def _assignment(model: DeepSGM, seed: int = 3) -> torch.Tensor:
    bx, by, _ = batch(pairs(seed, (14, 19)))
    with torch.inference_mode():
        return model.eval()(bx, by).exp()


def test_dropping_unused_heads_and_channels_keeps_the_function_exactly() -> None:
    torch.manual_seed(0)
    src = DeepSGM(SRC, N_CLASSES)
    state = {k: v.clone() for k, v in src.state_dict().items()}
    dh = 32 // 4
    for key in [k for k in state if k.endswith(".kv.weight")]:  # heads 1 and 3 carry no values (only a bias)
        for h in (1, 3):
            state[key][32 + h * dh: 32 + (h + 1) * dh] = 0.0
    state["shape_branch.head.weight"][:, 16:] = 0.0  # channels 16..23 of the last shape layer are unused
    src.load_state_dict(state)
    dst_cfg = SRC.model_copy(update={"attention_heads": 2, "attention_dim": 16, "shape_mlp_dims": [8, 16, 16]})
    new, missing = shrink_state(state, SRC, dst_cfg, N_CLASSES)
    assert not missing
    dst = DeepSGM(dst_cfg, N_CLASSES)
    dst.load_state_dict(new)
    assert sum(p.numel() for p in dst.parameters()) < sum(p.numel() for p in src.parameters())
    assert torch.allclose(_assignment(dst), _assignment(src), atol=1e-5)


def test_pruning_real_heads_changes_the_function_and_bad_targets_are_refused() -> None:
    torch.manual_seed(1)
    src = DeepSGM(SRC, N_CLASSES)
    dst_cfg = SRC.model_copy(update={"attention_heads": 2, "attention_dim": 16})
    new, _ = shrink_state(src.state_dict(), SRC, dst_cfg, N_CLASSES)
    dst = DeepSGM(dst_cfg, N_CLASSES)
    dst.load_state_dict(new)
    assert not torch.allclose(_assignment(dst), _assignment(src), atol=1e-3)
    with pytest.raises(ValueError, match="heads"):
        shrink_state(src.state_dict(), SRC, SRC.model_copy(update={"attention_heads": 2}), N_CLASSES)  # 16 per head
    with pytest.raises(ValueError, match="shape_mlp_dims"):
        shrink_state(src.state_dict(), SRC, SRC.model_copy(update={"shape_mlp_dims": [8, 16, 32]}), N_CLASSES)  # wider


def test_refitted_distance_term_agrees_with_the_source() -> None:
    torch.manual_seed(2)
    smooth = torch.randn(2, 8, 12)  # a term that 12 RBFs can express, written with 24 (finer) RBFs
    geo = refit_geo(smooth, 24, 60.0)
    d = np.linspace(0.0, 50.0, 300)  # (towards and beyond the last centre the two embeddings decay differently)
    want = smooth.double().numpy() @ _rbf(d, 12, 60.0)
    assert np.abs(geo.double().numpy() @ _rbf(d, 24, 60.0) - want).max() < 0.05 * np.abs(want).max()
    new = refit_geo(geo, 12, 60.0)
    assert new.shape == (2, 8, 12)
    assert np.abs(new.double().numpy() @ _rbf(d, 12, 60.0) - want).max() < 0.05 * np.abs(want).max()
    rough = torch.randn(2, 8, 24)  # independent weights per fine RBF: 12 RBFs can only follow it roughly
    fit = refit_geo(rough, 12, 60.0).double().numpy() @ _rbf(d, 12, 60.0)
    target = rough.double().numpy() @ _rbf(d, 24, 60.0)
    assert np.abs(fit - target).mean() < np.abs(target).mean()


def test_point_mlp_activations_cover_every_layer_and_the_pooled_outputs() -> None:
    torch.manual_seed(4)
    model = DeepSGM(SRC, N_CLASSES)
    bx, by, _ = batch(pairs(5, (9, 12)))
    acts = point_mlp_activations(model, [bx, by], max_points=500)
    n_inst = int(bx.mask.sum() + by.mask.sum())
    for prefix, dims in (("shape_branch.mlp", SRC.shape_mlp_dims), ("shape_branch.tnet", SRC.tnet_dims)):
        for i, c in enumerate(dims):
            assert acts[f"{prefix}.layers.{i}"].shape == (500, c)
            assert (acts[f"{prefix}.layers.{i}"] >= 0).all()  # after the ReLU
        assert acts[f"{prefix}:pooled"].shape == (n_inst, dims[-1])


def _shape_output(model: DeepSGM, b) -> torch.Tensor:
    with torch.inference_mode():
        return model.eval().shape_branch(b.points_m, b.centroids_m, b.mask)


def test_narrowed_point_layers_are_exact_for_redundant_channels_and_refits_beat_plain_selection() -> None:
    torch.manual_seed(6)
    src = DeepSGM(SRC, N_CLASSES)
    state = {k: v.clone() for k, v in src.state_dict().items()}
    # shape MLP layer 1 (16 wide): channels 8..15 are half of channels 0..7, and the T-Net's last layer (16 wide)
    # likewise; the consumers read both (the copies more weakly, so they are the ones dropped; a positive bias
    # keeps every channel alive): a plain selection is wrong, a refit exact
    for pre, nxt in (("shape_branch.mlp.layers.1", "shape_branch.mlp.layers.2.linear.weight"),
                     ("shape_branch.tnet.layers.1", "shape_branch.tnet_head.weight")):
        state[f"{pre}.bn.bias"][:8] = 1.0
        for t in ("linear.weight", "bn.running_mean", "bn.running_var"):
            state[f"{pre}.{t}"][8:] = state[f"{pre}.{t}"][:8]
        for t in ("bn.weight", "bn.bias"):
            state[f"{pre}.{t}"][8:] = 0.5 * state[f"{pre}.{t}"][:8]
        state[nxt][:, 8:] = 0.3 * state[nxt][:, :8]
    src.load_state_dict(state)
    bx, by, _ = batch(pairs(7, (15, 18)))
    acts = point_mlp_activations(src, [bx, by])
    dst_cfg = SRC.model_copy(update={"shape_mlp_dims": [8, 8, 24], "tnet_dims": [8, 8]})
    errors = {}
    for name, a in (("refit", acts), ("plain", None)):
        new, missing = shrink_state(state, SRC, dst_cfg, N_CLASSES, point_acts=a)
        assert not missing
        dst = DeepSGM(dst_cfg, N_CLASSES)
        dst.load_state_dict(new)
        errors[name] = float((_shape_output(dst, by) - _shape_output(src, by)).abs().max())
    scale = float(_shape_output(src, by).abs().max())
    assert errors["refit"] < 1e-4 * scale
    assert errors["plain"] > 1e-2 * scale
    with pytest.raises(ValueError, match="tnet_dims"):
        shrink_state(state, SRC, SRC.model_copy(update={"tnet_dims": [8]}), N_CLASSES)


def test_narrowing_heads_is_exact_when_each_head_lives_in_a_smaller_subspace() -> None:
    torch.manual_seed(5)
    src = DeepSGM(SRC, N_CLASSES)
    state = {k: v.clone() for k, v in src.state_dict().items()}
    dh, keep = 8, 4  # 4 heads of 8 -> 4 heads of 4: coordinates 4..7 of every head carry nothing
    for key in [k for k in state if k.endswith((".q.weight", ".q.bias", ".kv.weight", ".kv.bias"))]:
        t = state[key]
        for blk in range(t.shape[0] // dh):
            t[blk * dh + keep:(blk + 1) * dh] = 0.0
    for key in [k for k in state if k.endswith(".geo")]:
        state[key][:, keep:] = 0.0
    src.load_state_dict(state)
    dst_cfg = SRC.model_copy(update={"attention_dim": 16})
    batches = [batch(pairs(s, (11,)))[0] for s in (30, 31, 32)]
    stats = attention_inputs(src, batches)
    assert set(stats) == {f"{w}.{k}" for w in ("self_attention", "cross_attention") for k in src.kinds}
    for with_stats in (None, stats):
        new, missing = shrink_state(state, SRC, dst_cfg, N_CLASSES, attention_stats=with_stats)
        assert not missing
        dst = DeepSGM(dst_cfg, N_CLASSES)
        dst.load_state_dict(new)
        assert torch.allclose(_assignment(dst), _assignment(src), atol=1e-5)
    torch.manual_seed(6)
    full = DeepSGM(SRC, N_CLASSES)  # every coordinate used: narrowing is an approximation
    new, _ = shrink_state(full.state_dict(), SRC, dst_cfg, N_CLASSES, attention_stats=attention_inputs(full, batches))
    dst = DeepSGM(dst_cfg, N_CLASSES)
    dst.load_state_dict(new)
    assert not torch.allclose(_assignment(dst), _assignment(full), atol=1e-3)
