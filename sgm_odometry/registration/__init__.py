"""Pair registration: RANSAC + weighted Kabsch on matched instances (coarse), point-to-plane ICP on the raw
scans (fine), an accept verdict without ground truth, and a correctable KISS-ICP adapter.

``coarse`` and ``pipeline`` are light; ``fine`` imports open3d and ``kiss`` imports kiss_icp, so they are
imported lazily by attribute access.
"""

from __future__ import annotations

from typing import Any

from sgm_odometry.registration.coarse import CoarseResult, ransac_kabsch, register_instances

_LAZY = {
    "FineResult": "fine",
    "PreparedCloud": "fine",
    "prepare_cloud": "fine",
    "refine_icp": "fine",
    "overlap_measures": "fine",
    "PairResult": "pipeline",
    "register_pair": "pipeline",
    "verdict": "pipeline",
    "KissOdometry": "kiss",
    "KissEstimate": "kiss",
    "make_kiss_config": "kiss",
}

__all__ = ["CoarseResult", "ransac_kabsch", "register_instances", *_LAZY]


def __getattr__(name: str) -> Any:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'sgm_odometry.registration' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f"sgm_odometry.registration.{mod}"), name)
