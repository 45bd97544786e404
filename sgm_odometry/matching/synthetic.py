"""Synthetic instance sets and pairs for matcher tests, speed benchmarks and smoke training. numpy only.

Not a world simulator (that is ``sgm_odometry.simulation``): instances are random boxes of class-dependent
size scattered on a plane, each sampled as K surface points. A pair is a scene X and a copy Y seen from
another pose (``T_y_x``) with some instances dropped, new ones added, the order shuffled, centroid jitter
and freshly sampled surface points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.matching.augment import random_yaw_transform
from sgm_odometry.types import InstanceGraph, Instances, Matches

DEFAULT_CLASSES: tuple[str, ...] = (
    "car", "truck", "other-vehicle", "sidewalk", "other-ground", "building",
    "fence", "vegetation", "trunk", "terrain", "pole", "traffic-sign",
)  # fmt: skip


def knn_graph(centroids_m: NDArray[np.float64], k: int) -> InstanceGraph:
    """kNN graph over (M, 3) centroids (k = min(k, M - 1)), brute force; nearest first."""
    m = centroids_m.shape[0]
    kk = max(min(k, m - 1), 0)
    if kk == 0:
        return InstanceGraph(np.zeros((m, 0), dtype=np.int64), np.zeros((0, 2), dtype=np.int64))
    d = np.linalg.norm(centroids_m[:, None, :] - centroids_m[None, :, :], axis=-1)
    np.fill_diagonal(d, np.inf)
    nb = np.argsort(d, axis=1, kind="stable")[:, :kk].astype(np.int64)
    a = np.repeat(np.arange(m), kk)
    e = np.stack([np.minimum(a, nb.ravel()), np.maximum(a, nb.ravel())], 1)
    return InstanceGraph(nb, np.unique(e, axis=0))


def _box_surface_points(rng: np.random.Generator, dims: NDArray[np.float64], yaw: NDArray[np.float64], k: int) -> NDArray[np.float64]:
    """(M, k, 3) points on the surfaces of boxes (M, 3) centred at 0 with yaw (M,)."""
    m = dims.shape[0]
    u = rng.uniform(-0.5, 0.5, size=(m, k, 3))
    face = rng.integers(0, 3, size=(m, k))
    sign = rng.choice([-0.5, 0.5], size=(m, k))
    np.put_along_axis(u, face[..., None], sign[..., None], axis=2)
    p = u * dims[:, None, :]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = c * p[..., 0] - s * p[..., 1]
    y = s * p[..., 0] + c * p[..., 1]
    return np.stack([x, y, p[..., 2]], -1)


@dataclass(frozen=True)
class _Layout:
    centroids: NDArray[np.float64]
    class_ids: NDArray[np.int64]
    dims: NDArray[np.float64]
    yaw: NDArray[np.float64]


def _class_dims(n_classes: int) -> NDArray[np.float64]:
    g = np.random.default_rng(1234)  # fixed per-class prototypes
    return g.uniform([0.3, 0.3, 0.5], [6.0, 4.0, 4.0], size=(n_classes, 3))


def _random_layout(rng: np.random.Generator, n: int, n_classes: int, half_size_m: float) -> _Layout:
    cls = rng.integers(0, n_classes, size=n).astype(np.int64)
    proto = _class_dims(n_classes)
    dims = proto[cls] * rng.uniform(0.7, 1.3, size=(n, 3))
    xy = rng.uniform(-half_size_m, half_size_m, size=(n, 2))
    z = dims[:, 2] / 2 - 1.73 + rng.normal(0, 0.1, size=n)
    return _Layout(np.column_stack([xy, z]), cls, dims, rng.uniform(-np.pi, np.pi, size=n))


def _instances_from(rng: np.random.Generator, lay: _Layout, class_names: tuple[str, ...], k: int, frame_index: int,
                    gt_ids: NDArray[np.int64]) -> Instances:
    m = lay.centroids.shape[0]
    local = _box_surface_points(rng, lay.dims, lay.yaw, k)
    pts = (local + lay.centroids[:, None, :]).astype(np.float32)
    c, s = np.abs(np.cos(lay.yaw)), np.abs(np.sin(lay.yaw))
    ext = np.column_stack([c * lay.dims[:, 0] + s * lay.dims[:, 1], s * lay.dims[:, 0] + c * lay.dims[:, 1], lay.dims[:, 2]])
    return Instances(
        centroids_m=lay.centroids.astype(np.float64),
        class_ids=lay.class_ids.astype(np.int64),
        class_names=class_names,
        point_counts=rng.integers(50, 2000, size=m).astype(np.int64),
        extents_m=ext,
        fps_points_m=pts,
        gt_instance_ids=gt_ids.astype(np.int64),
        frame_index=frame_index,
    )


def synthetic_scene(
    rng: np.random.Generator,
    n_instances: int,
    class_names: tuple[str, ...] = DEFAULT_CLASSES,
    fps_points: int = 128,
    half_size_m: float = 40.0,
) -> Instances:
    """A random instance set (M = n_instances) in a square of side 2*half_size_m around the sensor."""
    lay = _random_layout(rng, n_instances, len(class_names), half_size_m)
    return _instances_from(rng, lay, class_names, fps_points, 0, np.arange(n_instances))


@dataclass(frozen=True)
class SyntheticPair:
    """Scene X, scene Y, ground-truth matches (X rows, Y columns) and T_y_x (maps X's frame into Y's)."""

    x: Instances
    y: Instances
    graph_x: InstanceGraph
    graph_y: InstanceGraph
    matches: Matches
    T_y_x: NDArray[np.float64]


def synthetic_pair(
    rng: np.random.Generator,
    n_instances: int,
    class_names: tuple[str, ...] = DEFAULT_CLASSES,
    fps_points: int = 128,
    knn: int = 10,
    drop_fraction: float = 0.2,
    extra_fraction: float = 0.2,
    max_yaw_rad: float = np.pi,
    max_translation_m: float = 10.0,
    centroid_noise_m: float = 0.1,
    half_size_m: float = 40.0,
) -> SyntheticPair:
    """A pair: X has ``n_instances``; Y keeps X's instances except a ``drop_fraction`` share, seen from
    ``T_y_x`` (random yaw and translation), plus ``extra_fraction * n_instances`` new ones, shuffled."""
    n_cls = len(class_names)
    lay = _random_layout(rng, n_instances, n_cls, half_size_m)
    x = _instances_from(rng, lay, class_names, fps_points, 0, np.arange(n_instances))
    T = random_yaw_transform(rng, max_yaw_rad, max_translation_m)
    keep = np.sort(rng.choice(n_instances, size=n_instances - int(round(drop_fraction * n_instances)), replace=False))
    n_extra = int(round(extra_fraction * n_instances))
    extra = _random_layout(rng, n_extra, n_cls, half_size_m)
    yaw_t = np.arctan2(T[1, 0], T[0, 0])
    cen = lay.centroids[keep] @ T[:3, :3].T + T[:3, 3] + rng.normal(0, centroid_noise_m, size=(keep.size, 3))
    lay_y = _Layout(
        np.concatenate([cen, extra.centroids]),
        np.concatenate([lay.class_ids[keep], extra.class_ids]),
        np.concatenate([lay.dims[keep], extra.dims]),
        np.concatenate([lay.yaw[keep] + yaw_t, extra.yaw]),
    )
    src = np.concatenate([keep, -np.ones(n_extra, dtype=np.int64)])
    perm = rng.permutation(src.size)
    src = src[perm]
    lay_y = _Layout(lay_y.centroids[perm], lay_y.class_ids[perm], lay_y.dims[perm], lay_y.yaw[perm])
    gt_y = np.where(src >= 0, src, n_instances + np.arange(src.size))
    y = _instances_from(rng, lay_y, class_names, fps_points, 1, gt_y)
    j = np.flatnonzero(src >= 0)
    pairs = np.column_stack([src[j], j]).astype(np.int64)
    pairs = pairs[np.argsort(pairs[:, 0])]
    matches = Matches(
        pairs=pairs,
        scores=np.ones(pairs.shape[0]),
        unmatched_x=np.setdiff1d(np.arange(n_instances), keep).astype(np.int64),
        unmatched_y=np.flatnonzero(src < 0).astype(np.int64),
    )
    return SyntheticPair(x, y, knn_graph(x.centroids_m, knn), knn_graph(y.centroids_m, knn), matches, T)
