"""Synthetic places for loop-closure tests: labelled objects (cars, poles, trunks, buildings, vegetation) on a
ground plane, observed from a sensor pose as (points, Instances) in the LiDAR frame. World frame in metres."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from sgm_odometry.config import SemanticsConfig
from sgm_odometry.types import Instances

CLASS_NAMES: tuple[str, ...] = tuple(SemanticsConfig().classes)
_CID = {n: i for i, n in enumerate(CLASS_NAMES)}
FPS_K = 8


def se3(yaw_deg: float = 0.0, t=(0.0, 0.0, 0.0)) -> NDArray[np.float64]:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    T[:3, 3] = t
    return T


@dataclass(frozen=True)
class Place:
    """A synthetic world: ``points`` (P, 3) world frame, ``owner`` (P,) object index or -1 (ground),
    ``obj_class`` (O,) class index per object."""

    points: NDArray[np.float64]
    owner: NDArray[np.int64]
    obj_class: NDArray[np.int64]


def _surface_box(rng, center, size, n):
    u = rng.uniform(-0.5, 0.5, (n, 3)) * size
    face = rng.integers(0, 5, n)  # 0..3 side faces, 4 top
    axis = np.where(face < 2, 0, np.where(face < 4, 1, 2))
    sign = np.where(face % 2 == 0, 0.5, -0.5)
    sign = np.where(face == 4, 0.5, sign)
    u[np.arange(n), axis] = sign * size[axis]
    return center + u


def _cylinder(rng, xy, r, h, n):
    a = rng.uniform(0, 2 * np.pi, n)
    return np.stack([xy[0] + r * np.cos(a), xy[1] + r * np.sin(a), rng.uniform(0, h, n) - 1.7], axis=1)


def make_place(seed: int, half_size_m: float = 60.0, n_objects: int = 70, ground_per_m2: float = 1.2) -> Place:
    """A random place of (2 * half_size_m)^2 with ``n_objects`` objects; ground at z = -1.7 (sensor height),
    ``ground_per_m2`` points per square metre (0 for instance-only tests)."""
    rng = np.random.default_rng(seed)
    H = half_size_m
    g = rng.uniform(-H, H, (int(ground_per_m2 * (2 * H) ** 2), 2))
    parts = [np.column_stack([g, np.full(len(g), -1.7)])]
    owners = [np.full(len(g), -1)]
    kinds = rng.choice(["car", "pole", "trunk", "building", "vegetation", "traffic-sign"], n_objects,
                       p=[0.3, 0.2, 0.15, 0.15, 0.15, 0.05])
    classes = []
    for o, kind in enumerate(kinds):
        xy = rng.uniform(-H + 2, H - 2, 2)
        if kind == "car":
            size = np.array([rng.uniform(3.8, 4.8), 1.8, 1.5])
            yaw = rng.uniform(0, np.pi)
            p = _surface_box(rng, np.array([0, 0, -1.7 + 0.75]), size, 400)
            p = p @ Rotation.from_euler("z", yaw).as_matrix().T + [xy[0], xy[1], 0]
        elif kind in ("pole", "traffic-sign"):
            p = _cylinder(rng, xy, 0.12, rng.uniform(4, 7), 150)
        elif kind == "trunk":
            p = _cylinder(rng, xy, 0.3, rng.uniform(2, 4), 150)
        elif kind == "building":
            size = np.array([rng.uniform(6, 15), rng.uniform(1, 6), rng.uniform(5, 10)])
            p = _surface_box(rng, np.array([xy[0], xy[1], -1.7 + size[2] / 2]), size, 2000)
        else:  # vegetation: a blob
            p = np.array([xy[0], xy[1], 0.0]) + rng.normal(0, 1.0, (300, 3))
        parts.append(p)
        owners.append(np.full(len(p), o))
        classes.append(_CID[str(kind)])
    return Place(np.concatenate(parts), np.concatenate(owners).astype(np.int64), np.asarray(classes, dtype=np.int64))


def observe(
    place: Place,
    T_world_lidar: NDArray[np.float64],
    *,
    seed: int,
    max_range_m: float = 50.0,
    keep: float = 0.7,
    noise_m: float = 0.02,
    drop_objects: float = 0.1,
    frame_index: int = 0,
) -> tuple[NDArray[np.float32], Instances]:
    """The place seen from ``T_world_lidar``: (N, 3) float32 LiDAR-frame points (thinned, jittered, range
    cropped) and the Instances of the objects in range (a fraction ``drop_objects`` randomly missed);
    ``gt_instance_ids`` are the object indices."""
    rng = np.random.default_rng(seed)
    T_lw = np.linalg.inv(T_world_lidar)
    p = place.points @ T_lw[:3, :3].T + T_lw[:3, 3]
    m = (np.linalg.norm(p[:, :2], axis=1) < max_range_m) & (rng.random(len(p)) < keep)
    p = p[m] + rng.normal(0, noise_m, (int(m.sum()), 3))
    own = place.owner[m]
    objs = np.unique(own[own >= 0])
    objs = objs[rng.random(objs.size) >= drop_objects]
    cents, exts, fps, counts = [], [], [], []
    for o in objs:
        q = p[own == o]
        cents.append(q.mean(axis=0))
        exts.append(q.max(axis=0) - q.min(axis=0))
        fps.append(q[np.arange(FPS_K) % len(q)])
        counts.append(len(q))
    n = len(objs)
    inst = Instances(
        centroids_m=np.asarray(cents, dtype=np.float64).reshape(n, 3),
        class_ids=place.obj_class[objs].astype(np.int64),
        class_names=CLASS_NAMES,
        point_counts=np.asarray(counts, dtype=np.int64),
        extents_m=np.asarray(exts, dtype=np.float64).reshape(n, 3),
        fps_points_m=np.asarray(fps, dtype=np.float32).reshape(n, FPS_K, 3),
        gt_instance_ids=objs.astype(np.int64),
        frame_index=frame_index,
    )
    return p.astype(np.float32), inst
