"""Rigid (yaw) augmentation of instance sets for matcher training. numpy only.

Loop closure must match scans under any yaw, including reverse revisits; with ``spatial_features: raw``
the network only learns that from augmentation, and even the yaw-invariant inputs benefit from it
(the T-Net, ``shape_frame: sensor``). Transforming an :class:`Instances` keeps its :class:`InstanceGraph`
valid: kNN relations are invariant under rigid motions.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.geometry.se3 import transform_points
from sgm_odometry.types import Instances


def yaw_transform(yaw_rad: float, translation_m: tuple[float, float, float] | NDArray[np.float64] = (0.0, 0.0, 0.0)) -> NDArray[np.float64]:
    """(4, 4) float64 rigid transform: rotation by ``yaw_rad`` about +z, then ``translation_m``."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = np.asarray(translation_m, dtype=np.float64)
    return T


def random_yaw_transform(
    rng: np.random.Generator,
    max_yaw_rad: float = np.pi,
    max_translation_m: float = 0.0,
    max_z_m: float = 0.0,
) -> NDArray[np.float64]:
    """(4, 4) transform with yaw uniform in [-max_yaw_rad, max_yaw_rad], horizontal translation uniform in a
    disc of radius ``max_translation_m`` and z offset uniform in [-max_z_m, max_z_m]."""
    yaw = rng.uniform(-max_yaw_rad, max_yaw_rad)
    r = max_translation_m * np.sqrt(rng.uniform())
    a = rng.uniform(0.0, 2.0 * np.pi)
    return yaw_transform(yaw, (r * np.cos(a), r * np.sin(a), rng.uniform(-max_z_m, max_z_m)))


def transform_instances(inst: Instances, T_new_old: NDArray[np.float64]) -> Instances:
    """The same instances expressed in a new frame: ``p_new = T_new_old @ p_old``.

    Centroids and FPS points are transformed exactly. ``extents_m`` (axis-aligned boxes) become the
    axis-aligned extents of the rotated boxes, |R| @ extent (an upper bound of the true new box).
    """
    T = np.asarray(T_new_old, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_new_old must be (4, 4), got {T.shape}")
    m, k = inst.fps_points_m.shape[:2]
    cen = transform_points(T, inst.centroids_m) if m else inst.centroids_m.copy()
    pts = inst.fps_points_m.reshape(-1, 3)
    pts_new = (pts.astype(np.float64) @ T[:3, :3].T + T[:3, 3]).astype(np.float32).reshape(m, k, 3)
    ext = inst.extents_m @ np.abs(T[:3, :3]).T
    return replace(inst, centroids_m=np.asarray(cen, dtype=np.float64), fps_points_m=pts_new, extents_m=ext)
