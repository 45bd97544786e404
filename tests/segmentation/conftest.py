"""Segmentation tests run torch on one thread and share a tiny (untrained) weights file."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from sgm_odometry.segmentation.model import RangeSegNet, SegNetSpec
from sgm_odometry.segmentation.projection import ProjectionParams
from sgm_odometry.segmentation.segmenter import save_weights

TINY_SPEC = SegNetSpec(widths=(4, 4, 8), blocks=(0, 1), stem_stride_w=2)
TINY_PROJ = ProjectionParams(width=64)


@pytest.fixture(autouse=True, scope="package")
def _one_torch_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def tiny_weights(tmp_path: Path) -> Path:
    torch.manual_seed(0)
    model = RangeSegNet(TINY_SPEC)
    return save_weights(tmp_path / "tiny.pt", model, TINY_PROJ, np.zeros(5), np.full(5, 10.0), {"summary": "tiny test"})


def ring_scan(rng: np.random.Generator, n_rings: int = 16, n_cols: int = 180) -> np.ndarray:
    """(N, 4) points on a cylinder of radius 10 m around the sensor plus a ground ring, intensity 0.5."""
    az = np.repeat(np.linspace(-np.pi, np.pi, n_cols, endpoint=False), n_rings)
    el = np.tile(np.deg2rad(np.linspace(2.0, -24.0, n_rings)), n_cols)
    r = 10.0 + rng.normal(0, 0.01, az.shape)
    pts = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el), np.full_like(az, 0.5)], 1)
    return pts.astype(np.float32)
