"""Small synthetic structured scenes for registration tests (ground, walls, boxes, poles), world frame [m]."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation


def se3(yaw_deg: float = 0.0, t=(0.0, 0.0, 0.0), roll_deg: float = 0.0, pitch_deg: float = 0.0) -> NDArray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [roll_deg, pitch_deg, yaw_deg], degrees=True).as_matrix()
    T[:3, 3] = t
    return T


def _plane(rng, origin, u, v, n, size_u, size_v):
    a = rng.uniform(0, size_u, n)
    b = rng.uniform(0, size_v, n)
    return np.asarray(origin) + a[:, None] * np.asarray(u) + b[:, None] * np.asarray(v)


def _box(rng, center, size, n):
    """Points on the 5 visible faces (no bottom) of an axis-aligned box."""
    cx, cy, cz = center
    sx, sy, sz = size
    x0, y0, z0 = cx - sx / 2, cy - sy / 2, cz - sz / 2
    k = n // 5
    faces = [
        _plane(rng, (x0, y0, z0 + sz), (1, 0, 0), (0, 1, 0), k, sx, sy),
        _plane(rng, (x0, y0, z0), (1, 0, 0), (0, 0, 1), k, sx, sz),
        _plane(rng, (x0, y0 + sy, z0), (1, 0, 0), (0, 0, 1), k, sx, sz),
        _plane(rng, (x0, y0, z0), (0, 1, 0), (0, 0, 1), k, sy, sz),
        _plane(rng, (x0 + sx, y0, z0), (0, 1, 0), (0, 0, 1), k, sy, sz),
    ]
    return np.concatenate(faces)


def _pole(rng, center_xy, radius, height, z0, n):
    ang = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(z0, z0 + height, n)
    return np.stack([center_xy[0] + radius * np.cos(ang), center_xy[1] + radius * np.sin(ang), z], axis=1)


def structured_scene(
    seed: int, length_m: float = 60.0, width_m: float = 30.0, n_boxes: int = 12, n_poles: int = 10, density: float = 1.0
) -> tuple[NDArray, NDArray]:
    """A street-like scene: ground z=0 on [-L/2, L/2] x [-W/2, W/2], two building walls with recesses,
    boxes (cars) and poles at random places.

    Returns:
        points: (P, 3) float64 surface samples in the world frame.
        object_centroids: (n_boxes + n_poles, 3) float64 centroids of the boxes and poles.
    """
    rng = np.random.default_rng(seed)
    L, W = length_m, width_m
    d = density
    parts = [_plane(rng, (-L / 2, -W / 2, 0), (1, 0, 0), (0, 1, 0), int(25000 * d), L, W)]
    # building facades on both sides with perpendicular recess walls (constrain x)
    for side in (-1, 1):
        y = side * W / 2
        parts.append(_plane(rng, (-L / 2, y, 0), (1, 0, 0), (0, 0, 1), int(8000 * d), L, 8.0))
        for xr in rng.uniform(-L / 2 + 5, L / 2 - 5, 3):
            parts.append(_plane(rng, (xr, y - side * 3.0, 0), (0, 1, 0), (0, 0, 1), int(800 * d), 3.0, 8.0))
    cents = []
    for _ in range(n_boxes):
        c = (rng.uniform(-L / 2 + 3, L / 2 - 3), rng.uniform(-W / 2 + 4, W / 2 - 4), 0.0)
        size = (rng.uniform(3.5, 5.0), rng.uniform(1.6, 2.0), rng.uniform(1.4, 2.0))
        center = (c[0], c[1], size[2] / 2)
        parts.append(_box(rng, center, size, int(1500 * d)))
        cents.append(center)
    for _ in range(n_poles):
        xy = (rng.uniform(-L / 2 + 2, L / 2 - 2), rng.choice([-1, 1]) * rng.uniform(W / 2 - 6, W / 2 - 4))
        h = rng.uniform(4.0, 8.0)
        parts.append(_pole(rng, xy, 0.15, h, 0.0, int(300 * d)))
        cents.append((xy[0], xy[1], h / 2))
    return np.concatenate(parts), np.asarray(cents, dtype=np.float64)


def observe(points_world: NDArray, T_world_lidar: NDArray, max_range_m: float, noise_m: float, seed: int,
            keep: float = 0.7) -> NDArray:
    """Points within ``max_range_m`` of the sensor, in the LiDAR frame, randomly thinned and jittered: (N, 3)."""
    rng = np.random.default_rng(seed)
    T_lw = np.linalg.inv(T_world_lidar)
    p = points_world @ T_lw[:3, :3].T + T_lw[:3, 3]
    m = (np.linalg.norm(p, axis=1) < max_range_m) & (rng.random(p.shape[0]) < keep)
    p = p[m]
    return p + rng.normal(0, noise_m, p.shape)
