"""Vectorised triangle-mesh builders: many boxes / cylinders / ellipsoids at once, with per-triangle labels.

All coordinates are in the world frame (x, y horizontal, z up) [m]. Every builder takes M instances and
returns one :class:`MeshBatch` holding 8M / (2n+1)M / 42M vertices without Python loops over instances.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass
class MeshBatch:
    """Triangles with per-triangle attributes.

    Attributes:
        vertices: (V, 3) float32 world coordinates [m].
        triangles: (F, 3) int64 vertex indices.
        semantic: (F,) uint16 SemanticKITTI raw id per triangle (``GROUND`` = look up the ground raster).
        instance: (F,) uint16 instance id per triangle (0 = none).
        reflectivity: (F,) float32 material reflectivity in [0, 1]; a negative value marks glass (reflectivity
            ``-value``; such surfaces return a point only sometimes, see sensor.detection_mask).
    """

    vertices: NDArray[np.float32]
    triangles: NDArray[np.int64]
    semantic: NDArray[np.uint16]
    instance: NDArray[np.uint16]
    reflectivity: NDArray[np.float32]

    @staticmethod
    def empty() -> "MeshBatch":
        return MeshBatch(
            np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64), np.zeros(0, np.uint16),
            np.zeros(0, np.uint16), np.zeros(0, np.float32),
        )

    @property
    def n_triangles(self) -> int:
        return int(self.triangles.shape[0])

    @staticmethod
    def concat(parts: list["MeshBatch"]) -> "MeshBatch":
        parts = [p for p in parts if p.n_triangles]
        if not parts:
            return MeshBatch.empty()
        offsets = np.cumsum([0] + [p.vertices.shape[0] for p in parts[:-1]])
        return MeshBatch(
            np.concatenate([p.vertices for p in parts]),
            np.concatenate([p.triangles + o for p, o in zip(parts, offsets)]),
            np.concatenate([p.semantic for p in parts]),
            np.concatenate([p.instance for p in parts]),
            np.concatenate([p.reflectivity for p in parts]),
        )


def _place(template_v: NDArray[np.float64], template_f: NDArray[np.int64], scale: NDArray[np.float64],
           yaw_rad: NDArray[np.float64], origin: NDArray[np.float64], semantic: NDArray[np.integer] | int,
           instance: NDArray[np.integer] | int, reflectivity: NDArray[np.floating] | float) -> MeshBatch:
    """Scale (M,3), rotate about z by yaw (M,), translate to origin (M,3) a template (V,3)/(F,3)."""
    m = origin.shape[0]
    if m == 0:
        return MeshBatch.empty()
    v = template_v[None, :, :] * scale[:, None, :]
    c, s = np.cos(yaw_rad)[:, None], np.sin(yaw_rad)[:, None]
    x = c * v[..., 0] - s * v[..., 1]
    y = s * v[..., 0] + c * v[..., 1]
    verts = np.stack([x, y, v[..., 2]], axis=-1) + origin[:, None, :]
    nv, nf = template_v.shape[0], template_f.shape[0]
    tris = template_f[None, :, :] + (np.arange(m) * nv)[:, None, None]
    per_tri = lambda a, dt: np.repeat(np.broadcast_to(np.asarray(a), (m,)).astype(dt), nf)  # noqa: E731
    return MeshBatch(
        verts.reshape(-1, 3).astype(np.float32), tris.reshape(-1, 3),
        per_tri(semantic, np.uint16), per_tri(instance, np.uint16), per_tri(reflectivity, np.float32),
    )


# unit box: x, y in [-0.5, 0.5], z in [0, 1] (origin at the bottom centre)
_BOX_V = np.array([[x, y, z] for z in (0.0, 1.0) for y in (-0.5, 0.5) for x in (-0.5, 0.5)], dtype=np.float64)
_BOX_F = np.array([
    [0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
    [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5],
], dtype=np.int64)
#: (12,) bool, the triangles of a box's +x face (its front along yaw)
BOX_PLUS_X_FACE = np.all(_BOX_V[_BOX_F][:, :, 0] == 0.5, axis=1)


def boxes(bottom_center: NDArray[np.float64], size_lwh: NDArray[np.float64], yaw_rad: NDArray[np.float64],
          semantic: NDArray[np.integer] | int, instance: NDArray[np.integer] | int,
          reflectivity: NDArray[np.floating] | float) -> MeshBatch:
    """M oriented boxes: bottom centres (M,3), sizes (M,3) length (along yaw) x width x height, yaw (M,)."""
    return _place(_BOX_V, _BOX_F, size_lwh, yaw_rad, bottom_center, semantic, instance, reflectivity)


def _cylinder_template(n: int) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    a = np.arange(n) * 2 * np.pi / n
    ring = np.stack([np.cos(a), np.sin(a)], axis=1)
    v = np.concatenate([np.c_[ring, np.zeros(n)], np.c_[ring, np.ones(n)], [[0.0, 0.0, 1.0]]])
    i = np.arange(n)
    j = (i + 1) % n
    sides = np.concatenate([np.stack([i, j, i + n], 1), np.stack([j, j + n, i + n], 1)])
    cap = np.stack([i + n, j + n, np.full(n, 2 * n)], 1)
    return v, np.concatenate([sides, cap]).astype(np.int64)


_CYL8 = _cylinder_template(8)


def cylinders(bottom_center: NDArray[np.float64], radius_m: NDArray[np.float64], height_m: NDArray[np.float64],
              semantic: NDArray[np.integer] | int, instance: NDArray[np.integer] | int,
              reflectivity: NDArray[np.floating] | float) -> MeshBatch:
    """M vertical 8-sided cylinders (capped on top): bottom centres (M,3), radius (M,), height (M,)."""
    scale = np.stack([radius_m, radius_m, height_m], axis=1)
    return _place(*_CYL8, scale, np.zeros(len(radius_m)), bottom_center, semantic, instance, reflectivity)


def _icosphere() -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    t = (1 + 5**0.5) / 2
    v = [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
         [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]]
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
         [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5], [2, 4, 11],
         [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    verts = [np.array(p, float) / np.linalg.norm(p) for p in v]
    cache: dict[tuple[int, int], int] = {}

    def mid(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in cache:
            m = verts[a] + verts[b]
            verts.append(m / np.linalg.norm(m))
            cache[key] = len(verts) - 1
        return cache[key]

    faces = []
    for a, b, c in f:
        ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
        faces += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
    return np.array(verts), np.array(faces, dtype=np.int64)


_ICO = _icosphere()  # 42 vertices, 80 faces


def ellipsoids(center: NDArray[np.float64], radii: NDArray[np.float64], yaw_rad: NDArray[np.float64],
               semantic: NDArray[np.integer] | int, instance: NDArray[np.integer] | int,
               reflectivity: NDArray[np.floating] | float, rng: np.random.Generator,
               roughness: float = 0.15) -> MeshBatch:
    """M irregular ellipsoids (tree crowns, bushes): centres (M,3), radii (M,3), yaw (M,).

    Each vertex is pushed in or out by up to ``roughness`` (relative) so crowns are not perfect spheres.
    """
    m = center.shape[0]
    mb = _place(_ICO[0], _ICO[1], radii, yaw_rad, center, semantic, instance, reflectivity)
    if m and roughness > 0:
        nv = _ICO[0].shape[0]
        k = 1.0 + rng.uniform(-roughness, roughness, size=(m, nv, 1))
        v = mb.vertices.reshape(m, nv, 3).astype(np.float64)
        v = center[:, None, :] + (v - center[:, None, :]) * k
        mb.vertices = v.reshape(-1, 3).astype(np.float32)
    return mb


def hedges(bottom_center: NDArray[np.float64], size_lwh: NDArray[np.float64], yaw_rad: NDArray[np.float64],
           semantic: int, instance: NDArray[np.integer] | int, reflectivity: NDArray[np.floating] | float,
           rng: np.random.Generator, lump_m: float = 0.8, roughness: float = 0.25) -> MeshBatch:
    """M hedges as rows of overlapping irregular ellipsoids (lumps about ``lump_m`` long), not flat boxes.

    bottom_center (M,3), size_lwh (M,3) length along yaw x width x height [m], yaw (M,), instance and reflectivity
    scalars or (M,). Each lump's centre, radii and height vary by 10-20 %, so the sides and the top are uneven
    along the hedge (real hedges read 8-9 cm of range relief across rings, flat boxes half that) and the hedge
    narrows near the ground.
    """
    m = bottom_center.shape[0]
    if m == 0:
        return MeshBatch.empty()
    length, width, height = size_lwh[:, 0], size_lwh[:, 1], size_lwh[:, 2]
    n = np.maximum(2, np.ceil(length / lump_m)).astype(np.int64)
    owner = np.repeat(np.arange(m), n)
    k = np.arange(owner.size) - np.repeat(np.cumsum(n) - n, n)  # lump index within its hedge
    step = length[owner] / n[owner]
    t = (k + 0.5) * step - 0.5 * length[owner] + rng.uniform(-0.15, 0.15, owner.size) * step  # along the hedge
    off = rng.uniform(-0.08, 0.08, owner.size) * width[owner]  # across it
    c, s = np.cos(yaw_rad[owner]), np.sin(yaw_rad[owner])
    z_c = bottom_center[owner, 2] + height[owner] * rng.uniform(0.42, 0.52, owner.size)
    centre = np.c_[bottom_center[owner, 0] + c * t - s * off, bottom_center[owner, 1] + s * t + c * off, z_c]
    radii = np.c_[0.75 * step * rng.uniform(0.9, 1.25, owner.size),
                  0.5 * width[owner] * rng.uniform(0.85, 1.2, owner.size),
                  (bottom_center[owner, 2] + height[owner] - z_c) * rng.uniform(0.9, 1.1, owner.size)]
    pick = lambda a: np.broadcast_to(np.asarray(a), (m,))[owner]  # noqa: E731
    return ellipsoids(centre, radii, yaw_rad[owner], semantic, pick(instance), pick(reflectivity), rng,
                      roughness=roughness)


def grid(x0: float, y0: float, size_m: float, step_m: float, height_fn) -> MeshBatch:  # type: ignore[no-untyped-def]
    """A square height-field mesh from (x0, y0) with side ``size_m``; ``height_fn(xy (K,2)) -> z (K,)``."""
    n = int(round(size_m / step_m))
    xs = x0 + np.arange(n + 1) * step_m
    ys = y0 + np.arange(n + 1) * step_m
    gx, gy = np.meshgrid(xs, ys, indexing="xy")
    xy = np.stack([gx.ravel(), gy.ravel()], axis=1)
    z = height_fn(xy)
    verts = np.c_[xy, z].astype(np.float32)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="xy")
    a = (j * (n + 1) + i).ravel()
    b, c, d = a + 1, a + n + 1, a + n + 2
    tris = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int64)
    f = tris.shape[0]
    return MeshBatch(verts, tris, np.full(f, GROUND, np.uint16), np.zeros(f, np.uint16), np.zeros(f, np.float32))


GROUND = 65535  # sentinel semantic id of ground triangles: the class comes from the ground raster
