"""Inference graphs of the segmentation network: eager, TorchScript-frozen, or frozen with oneDNN Graph fusion.

- ``eager``: the ``nn.Module`` as it is. Every call reorders the conv weights into oneDNN's blocked layout.
- ``frozen``: ``torch.jit.trace`` + ``torch.jit.freeze``: the weights become constants, prepacked once. Same
  logits as eager; on this project's 2-core Xeon 23.0 -> 14.0 ms per forward in float32, 11.6 -> 9.0 in bfloat16
  (2 threads, one 64 x 1024 image).
- ``fused``: frozen, traced with oneDNN Graph fusion on (``torch.jit.enable_onednn_fusion``): each conv runs as one
  kernel with the skip addition and the leaky ReLU that follow it. In bfloat16 5.2 ms (2 threads) and 6.2 ms
  (1 thread) per image, against 11.6 / 18.3 eager; the fused kernels round differently, ~0.3 % of the pixel argmaxes
  change. In float32 it is no faster than frozen (16.3 ms), so ``auto`` is fused in bfloat16 and frozen in float32.

A graph is traced for each input shape and dtype on its first call, then warmed up: TorchScript's profiling
executor optimises (and fuses) on the first calls. About a second per shape; :class:`InferenceGraph` keeps the
traced graphs, and the fusion flag is global to torch only while it traces and warms up.

TorchScript is deprecated in torch 2.x (``torch.compile`` replaces it, but needs a C++ toolchain at run time and
compiles for minutes on 2 cores); torch is pinned. Where tracing fails, the shape runs eager, with one warning.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import torch
from torch import nn

log = logging.getLogger(__name__)

#: the values of ``segmentation.inference_graph``
GRAPHS: tuple[str, ...] = ("auto", "eager", "frozen", "fused")
#: calls on the first input of a shape during which the profiling executor optimises the traced graph
WARM_UP_CALLS = 3


def resolve_graph(requested: str, precision: str) -> str:
    """``eager``, ``frozen`` or ``fused`` for a ``segmentation.inference_graph`` value and a resolved precision
    (``auto``: fused in bfloat16, frozen in float32)."""
    if requested not in GRAPHS:
        raise ValueError(f"inference graph {requested!r}: {' | '.join(GRAPHS)}")
    if requested == "auto":
        return "fused" if precision == "bfloat16" else "frozen"
    return requested


@contextmanager
def _onednn_fusion(on: bool) -> Iterator[None]:
    before = torch.jit.onednn_fusion_enabled()
    torch.jit.enable_onednn_fusion(on)
    try:
        yield
    finally:
        torch.jit.enable_onednn_fusion(before)


class InferenceGraph:
    """The network as a callable (B, C, H, W) -> (B, n_classes, H, W) in the chosen graph, without autograd.

    Args:
        model: the network in eval mode (BatchNorm folded, cast to the inference dtype, channels-last).
        graph: ``eager``, ``frozen`` or ``fused`` (:func:`resolve_graph`).
    """

    def __init__(self, model: nn.Module, graph: str) -> None:
        if graph not in GRAPHS[1:]:
            raise ValueError(f"inference graph {graph!r}: eager | frozen | fused")
        self.model = model
        self.graph = graph
        self._traced: dict[tuple[Any, ...], Any] = {}  # (shape, dtype) -> traced, frozen module

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            if self.graph == "eager":
                return self.model(x)
            key = (tuple(x.shape), x.dtype)
            net = self._traced.get(key)
            if net is None:
                net = self._traced[key] = self._trace(x)
            return net(x)

    def _trace(self, x: torch.Tensor) -> Any:
        with _onednn_fusion(self.graph == "fused"), warnings.catch_warnings():
            warnings.simplefilter("ignore", torch.jit.TracerWarning)  # the upsampling sizes become constants
            warnings.simplefilter("ignore", DeprecationWarning)  # TorchScript, see the module docstring
            try:
                net = torch.jit.freeze(torch.jit.trace(self.model, x, check_trace=False))
                for _ in range(WARM_UP_CALLS):
                    net(x)
            except Exception as err:  # noqa: BLE001 - a torch without (working) TorchScript
                log.warning("segmenter: cannot trace the network for input %s (%s: %s); running it eager",
                            tuple(x.shape), type(err).__name__, err)
                return self.model
        return net
