from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from sgm_odometry.errors import ModelError
from sgm_odometry.segmentation.interpolate import interpolate_weights
from sgm_odometry.segmentation.model import RangeSegNet, SegNetSpec
from sgm_odometry.segmentation.segmenter import load_weights, save_weights
from tests.segmentation.conftest import TINY_PROJ, TINY_SPEC


def _fine_tune_of(tiny_weights: Path, path: Path) -> Path:
    """A copy of the tiny weights with every float tensor moved, as a fine-tune would."""
    model, meta = load_weights(tiny_weights)
    with torch.no_grad():
        for t in model.state_dict().values():
            if t.is_floating_point():
                t.add_(1.0)
    return save_weights(path, model, TINY_PROJ, meta["channel_mean"], meta["channel_std"], {"summary": "moved"})


def test_interpolation_walks_the_line_between_the_two_networks(tiny_weights: Path, tmp_path: Path) -> None:
    b = _fine_tune_of(tiny_weights, tmp_path / "b.pt")
    sa, sb = load_weights(tiny_weights)[0].state_dict(), load_weights(b)[0].state_dict()
    for alpha in (0.0, 0.3, 1.0):
        model, meta = load_weights(interpolate_weights(tiny_weights, b, alpha, tmp_path / f"m{alpha}.pt"))
        for k, v in model.state_dict().items():
            want = (1 - alpha) * sa[k] + alpha * sb[k] if v.is_floating_point() else sb[k]
            torch.testing.assert_close(v, want)
        assert meta["extra"]["interpolated"]["alpha"] == alpha
        assert meta["extra"]["val"] is None  # a's and b's validation figures are not the mixture's
        assert meta["spec"] == load_weights(b)[1]["spec"]


def test_interpolation_refuses_other_networks_and_alphas_off_the_line(tiny_weights: Path, tmp_path: Path) -> None:
    other = save_weights(tmp_path / "other.pt", RangeSegNet(SegNetSpec(widths=(4, 8, 8), blocks=(0, 1), stem_stride_w=2)),
                         TINY_PROJ, np.zeros(5), np.full(5, 10.0))
    with pytest.raises(ModelError, match="differ in spec"):
        interpolate_weights(tiny_weights, other, 0.5, tmp_path / "x.pt")
    renormed = save_weights(tmp_path / "renormed.pt", RangeSegNet(TINY_SPEC), TINY_PROJ, np.ones(5), np.full(5, 10.0))
    with pytest.raises(ModelError, match="channel_mean"):
        interpolate_weights(tiny_weights, renormed, 0.5, tmp_path / "x.pt")
    with pytest.raises(ModelError, match="alpha"):
        interpolate_weights(tiny_weights, tiny_weights, 1.5, tmp_path / "x.pt")
