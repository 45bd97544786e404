"""DeepSGM instance matching (paper §III-B..III-E) in torch.

Modules (import them directly; this package itself imports nothing heavy):
  model              DeepSGM network: EdgeConv GCNs, PointNet + T-Net, self/cross attention, affinity, dustbin
  optimal_transport  dustbin-augmented log-domain Sinkhorn
  batching           collate Instances + InstanceGraph into padded tensors with masks; GT match targets
  loss               -sum log P over GT matches and dustbins
  matcher            DeepSGMMatcher facade, weights file format, hard mutual matches
  augment            rigid / yaw augmentation of instance sets (numpy)
  synthetic          synthetic instance sets and pairs for tests and benchmarks (numpy)
  metrics            precision / recall / F1 of hard matches against ground truth (numpy)

:func:`make_matcher` (torch imported on call) returns a loaded ``DeepSGMMatcher`` or None without weights.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sgm_odometry.config import Config
    from sgm_odometry.matching.matcher import DeepSGMMatcher


def make_matcher(config: "Config", device: Any = "cpu") -> "DeepSGMMatcher | None":
    """See :func:`sgm_odometry.matching.matcher.make_matcher`."""
    from sgm_odometry.matching.matcher import make_matcher as _make

    return _make(config, device)
