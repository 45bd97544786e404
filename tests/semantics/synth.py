"""Small generated labelled scans for the semantics tests (no files, deterministic)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.types import Scan

# raw SemanticKITTI ids
CAR, MOVING_CAR, TRUCK, ROAD, BUILDING, POLE, PERSON, VEGETATION = 10, 252, 18, 40, 50, 80, 30, 70


def box_surface(rng: np.random.Generator, center: tuple[float, float, float], size: tuple[float, float, float], n: int) -> NDArray[np.float32]:
    """n points uniformly inside an axis-aligned box (dense enough to be one cluster at 0.5 m)."""
    c = np.asarray(center, dtype=np.float64)
    s = np.asarray(size, dtype=np.float64)
    return (c + (rng.random((n, 3)) - 0.5) * s).astype(np.float32)


def make_scan(
    parts: list[tuple[NDArray[np.floating], int, int]], frame_index: int = 0, with_labels: bool = True
) -> Scan:
    """Scan from parts (points (n,3), raw semantic id, instance id)."""
    if parts:
        xyz = np.concatenate([p for p, _, _ in parts]).astype(np.float32)
        sem = np.concatenate([np.full(len(p), s, dtype=np.uint16) for p, s, _ in parts])
        ins = np.concatenate([np.full(len(p), i, dtype=np.uint16) for p, _, i in parts])
    else:
        xyz = np.zeros((0, 3), dtype=np.float32)
        sem = np.zeros(0, dtype=np.uint16)
        ins = np.zeros(0, dtype=np.uint16)
    pts = np.concatenate([xyz, np.full((len(xyz), 1), 0.5, dtype=np.float32)], axis=1)
    return Scan(
        frame_index=frame_index,
        points=pts,
        semantic_raw=sem if with_labels else None,
        instance_id=ins if with_labels else None,
    )


def street_parts(rng: np.random.Generator) -> list[tuple[NDArray[np.floating], int, int]]:
    """Two cars 3 m apart (one labelled moving-car for half its points), a building wall, a pole, road,
    a person, a tiny car fragment (below min_points), and a car beyond 50 m."""
    car_a = box_surface(rng, (10.0, 3.0, -1.0), (4.0, 1.8, 1.4), 600)
    car_b = box_surface(rng, (10.0, -3.0, -1.0), (4.0, 1.8, 1.4), 500)
    wall = box_surface(rng, (0.0, 12.0, 2.0), (20.0, 0.3, 6.0), 2000)
    pole = box_surface(rng, (5.0, 8.0, 1.0), (0.1, 0.1, 4.0), 150)
    road = box_surface(rng, (0.0, 0.0, -1.8), (30.0, 8.0, 0.05), 3000)
    person = box_surface(rng, (3.0, 0.0, -0.8), (0.4, 0.4, 1.7), 200)
    tiny = box_surface(rng, (-10.0, -6.0, -1.0), (0.5, 0.5, 0.5), 20)
    far = box_surface(rng, (60.0, 0.0, -1.0), (2.0, 1.0, 1.0), 300)
    half = len(car_a) // 2
    return [
        (car_a[:half], CAR, 7),
        (car_a[half:], MOVING_CAR, 7),
        (car_b, CAR, 9),
        (wall, BUILDING, 0),
        (pole, POLE, 0),
        (road, ROAD, 0),
        (person, PERSON, 3),
        (tiny, CAR, 11),
        (far, CAR, 12),
    ]
