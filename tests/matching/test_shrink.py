"""Shrinking trained weights (fewer heads, narrower last shape layer, fewer RBFs) for a fine-tune start."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sgm_odometry.config import MatchingConfig
from sgm_odometry.matching.model import DeepSGM
from sgm_odometry.matching.shrink import _rbf, attention_inputs, refit_geo, shape_channel_scores, shrink_state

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
        shrink_state(src.state_dict(), SRC, SRC.model_copy(update={"shape_mlp_dims": [4, 16, 24]}), N_CLASSES)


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


def test_shape_scores_see_the_pooled_activations() -> None:
    torch.manual_seed(4)
    model = DeepSGM(SRC, N_CLASSES)
    bx, by, _ = batch(pairs(5, (9, 12)))
    scores = shape_channel_scores(model, [bx, by])
    assert scores.shape == (24,) and torch.isfinite(scores).all() and (scores >= 0).all()
    weights_only = shape_channel_scores(model, [])
    assert torch.allclose(weights_only, model.shape_branch.head.weight.norm(dim=0))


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
