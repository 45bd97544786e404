from __future__ import annotations

import pytest
import torch

from sgm_odometry.config import config_from_dict
from sgm_odometry.errors import ConfigError
from sgm_odometry.segmentation.graph import InferenceGraph, resolve_graph
from sgm_odometry.segmentation.model import RangeSegNet, fuse_batchnorm
from tests.segmentation.conftest import TINY_SPEC


def _net(dtype: torch.dtype) -> torch.nn.Module:
    torch.manual_seed(0)
    model = RangeSegNet(TINY_SPEC)
    with torch.no_grad():  # BatchNorm statistics that are not the identity, so folding them matters
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
    return fuse_batchnorm(model.eval()).to(dtype=dtype, memory_format=torch.channels_last)


def _input(batch: int, dtype: torch.dtype) -> torch.Tensor:
    x = torch.randn(batch, TINY_SPEC.in_channels, 64, 64, generator=torch.Generator().manual_seed(batch))
    return x.to(dtype).contiguous(memory_format=torch.channels_last)


def test_resolve_graph_and_config_values() -> None:
    assert resolve_graph("auto", "bfloat16") == "fused" and resolve_graph("auto", "float32") == "frozen"
    assert resolve_graph("eager", "bfloat16") == "eager"
    with pytest.raises(ValueError, match="inference graph"):
        resolve_graph("compiled", "float32")
    with pytest.raises(ValueError, match="inference graph"):
        InferenceGraph(_net(torch.float32), "auto")  # must be resolved first
    with pytest.raises(ConfigError, match="inference_graph"):
        config_from_dict({"segmentation": {"inference_graph": "compiled"}})


def test_frozen_graph_gives_the_eager_logits_per_input_shape() -> None:
    net = _net(torch.float32)
    eager, frozen = InferenceGraph(net, "eager"), InferenceGraph(net, "frozen")
    for batch in (1, 2, 1):  # each shape is traced once, then reused
        x = _input(batch, torch.float32)
        torch.testing.assert_close(frozen(x), eager(x), rtol=1e-4, atol=1e-4)
    assert len(frozen._traced) == 2 and not frozen._traced.keys() - {((b, TINY_SPEC.in_channels, 64, 64), torch.float32)
                                                                      for b in (1, 2)}
    assert not frozen(_input(1, torch.float32)).requires_grad


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_fused_graph_follows_eager_and_leaves_the_fusion_flag_as_it_was(dtype: torch.dtype) -> None:
    net = _net(dtype)
    x = _input(2, dtype)
    before = torch.jit.onednn_fusion_enabled()
    fused = InferenceGraph(net, "fused")
    out = fused(x).float()
    assert torch.jit.onednn_fusion_enabled() == before
    ref = InferenceGraph(net, "eager")(x).float()
    scale = float(ref.abs().max())
    tol = 1e-4 if dtype == torch.float32 else 0.05  # bfloat16 keeps 8 bits of mantissa; fused kernels round otherwise
    torch.testing.assert_close(out, ref, rtol=0.0, atol=tol * scale)


def test_a_failing_trace_runs_eager(monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    def broken(*_a: object, **_k: object) -> None:
        raise RuntimeError("no TorchScript here")

    net = _net(torch.float32)
    monkeypatch.setattr(torch.jit, "trace", broken)
    x = _input(1, torch.float32)
    with caplog.at_level("WARNING"):
        out = InferenceGraph(net, "frozen")(x)
    assert "running it eager" in caplog.text
    torch.testing.assert_close(out, InferenceGraph(net, "eager")(x))
