"""Shared pytest fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

FIXTURES = Path(__file__).resolve().parent / "fixtures"


@pytest.fixture
def kitti_mini() -> Path:
    """Root of the small committed KITTI-layout tree (see tests/fixtures/README.md)."""
    return FIXTURES / "kitti_mini"
