"""Data sources behind one protocol, with an explicit lazy registry (no import side effects)."""

from __future__ import annotations

import importlib
from typing import Any

from sgm_odometry.datasets.base import Dataset

# name -> "module:Class"; modules are imported only when the dataset is made.
_REGISTRY: dict[str, str] = {
    "kitti": "sgm_odometry.datasets.kitti:KittiDataset",
    "synthetic": "sgm_odometry.datasets.synthetic:SyntheticDataset",
}


def available() -> list[str]:
    """Names accepted by :func:`make_dataset`."""
    return sorted(_REGISTRY)


def register(name: str, target: str) -> None:
    """Register a dataset class given as ``"module:Class"`` under ``name``."""
    _REGISTRY[name] = target


def make_dataset(name: str, **kwargs: Any) -> Dataset:
    """Instantiate the dataset registered as ``name`` with ``kwargs``."""
    from sgm_odometry.errors import DataError

    if name not in _REGISTRY:
        raise DataError(f"unknown dataset {name!r}; available: {', '.join(available())}")
    module, cls = _REGISTRY[name].split(":")
    return getattr(importlib.import_module(module), cls)(**kwargs)


__all__ = ["Dataset", "available", "make_dataset", "register"]
