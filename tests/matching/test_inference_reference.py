"""Inference speed work must not change the matcher's results: outputs agree with those saved from the code
before it (``make_inference_reference.py``, seeded inputs), with the shipped weights and with random ones."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.matching.make_inference_reference import (
    BATCH_SIZES,
    FACADE_CASES,
    OUT,
    batch_inputs,
    facade_pair,
    random_model,
    weights_sha256,
)

ATOL_LOG_P = 1e-4  # on log assignments (the brief's tolerance)
ATOL_PROB = 1e-5  # on probabilities (plus a relative 1e-5: the dustbin corner holds ~min(M, N))


@pytest.fixture(scope="module")
def ref() -> dict[str, np.ndarray]:
    if not OUT.is_file():
        pytest.skip(f"{OUT} missing: run python -m tests.matching.make_inference_reference")
    with np.load(OUT) as z:
        return {k: z[k] for k in z.files}


def _close_log(got: np.ndarray, want: np.ndarray) -> None:
    assert got.shape == want.shape
    fin = np.isfinite(want)
    assert np.array_equal(np.isfinite(got), fin)  # padding stays -inf, nothing else does
    np.testing.assert_allclose(got[fin], want[fin], rtol=0, atol=ATOL_LOG_P)


@pytest.mark.parametrize("seed,n", FACADE_CASES)
def test_facade_matches_reference_with_shipped_weights(ref: dict[str, np.ndarray], seed: int, n: int) -> None:
    from sgm_odometry.config import config_from_dict
    from sgm_odometry.matching.matcher import SHIPPED_WEIGHTS, make_matcher

    if not SHIPPED_WEIGHTS.is_file() or weights_sha256(SHIPPED_WEIGHTS) != str(ref["weights_sha256"]):
        pytest.skip("shipped weights differ from those of the reference: regenerate it (make_inference_reference)")
    matcher = make_matcher(config_from_dict({}))
    assert matcher is not None
    p = facade_pair(seed, n)
    want = ref[f"facade_{seed}_prob"].astype(np.float64)
    for res in (
        matcher.match_detailed(p.x, p.graph_x, p.y, p.graph_y),
        # the streaming path: each scan encoded once, encodings reused
        matcher.match_encoded_detailed(matcher.encode_scene(p.x, p.graph_x), matcher.encode_scene(p.y, p.graph_y)),
    ):
        assert res.assignment.shape == want.shape
        np.testing.assert_allclose(res.assignment, want, rtol=ATOL_PROB, atol=ATOL_PROB)
        keep = want > 1e-3  # log assignment where it carries mass
        np.testing.assert_allclose(np.log(res.assignment[keep]), np.log(want[keep]), rtol=0, atol=ATOL_LOG_P)
        assert np.array_equal(res.matches.pairs, ref[f"facade_{seed}_pairs"])
    assert len(ref[f"facade_{seed}_pairs"]) >= 5  # the reference has matches to agree on


def test_padded_batch_forward_matches_reference(ref: dict[str, np.ndarray]) -> None:
    bx, by = batch_inputs()
    assert bx.max_instances != by.max_instances or len(set(BATCH_SIZES)) > 1  # padding is exercised
    model = random_model().eval()
    with torch.inference_mode():
        _close_log(model(bx, by).numpy(), ref["eval_log_p"])
        _close_log(model(bx, by, fast_sinkhorn=False).numpy(), ref["eval_log_p_logdomain"])


def test_training_forward_matches_reference(ref: dict[str, np.ndarray]) -> None:
    bx, by = batch_inputs()
    model = random_model().train()
    _close_log(model(bx, by).detach().numpy(), ref["train_log_p"])


def test_reference_detects_a_change(ref: dict[str, np.ndarray]) -> None:
    """The comparison can fail: a slightly different dustbin score moves the outputs beyond tolerance."""
    bx, by = batch_inputs()
    model = random_model().eval()
    with torch.no_grad():
        model.dustbin.add_(0.01)
    with torch.inference_mode():
        with pytest.raises(AssertionError):
            _close_log(model(bx, by).numpy(), ref["eval_log_p"])


def _real_blocks(log_p: np.ndarray, m: int, n: int) -> np.ndarray:
    """(M+1, N+1) real rows / columns plus the dustbin (last) of a possibly padded (L+1, L'+1) assignment."""
    rows = [*range(m), log_p.shape[0] - 1]
    cols = [*range(n), log_p.shape[1] - 1]
    return log_p[np.ix_(rows, cols)]


VARIANTS = [
    {},
    {"spatial_features": "raw", "shape_frame": "sensor"},
    {"gcn_aggregation": "sum", "tnet": False},
    {"self_attention_geometry": "none"},
    {"attention_ffn": True},
    {"attention_residual": False, "attention_dim": None},
    {"attention_dim": None, "attention_heads": 2},
    {"use_shape_branch": False},
    {"use_spatial_branch": False},
    {"use_self_attention": False},
    {"use_cross_attention": False},
]


@pytest.mark.parametrize("over", VARIANTS, ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "default")
@pytest.mark.parametrize("equal_sizes", [True, False])
def test_unpadded_fast_paths_equal_the_masked_paths(over: dict, equal_sizes: bool) -> None:
    """The eval fast paths (stacked attention, per-instance shape layers, node-wise first EdgeConv layer, numpy
    Sinkhorn scaling) run on unpadded scenes only; padded inputs take the general masked code. Both agree."""
    from tests.matching.helpers import batch, pairs

    kw = {"drop_fraction": 0.0, "extra_fraction": 0.0} if equal_sizes else {}
    ps = pairs(21, (33,), **kw)
    model = random_model(**over).eval()
    bx, by, _ = batch(ps)
    px, py, _ = batch(ps, min_slots=41)
    m, n = bx.max_instances, by.max_instances
    with torch.inference_mode():
        slow = _real_blocks(model(px, py)[0].numpy(), m, n)
        fast = _real_blocks(model(bx, by)[0].numpy(), m, n)
        cx, cy = model.scene_cache(bx), model.scene_cache(by)
        fx, fy = model.cached_features(cx, bx.mask, cy, by.mask)
        cached = model.log_assignment(fx, fy, bx.mask, by.mask, fast_sinkhorn=True)[0].numpy()
    for got in (fast, cached):
        _close_log(got, slow)
