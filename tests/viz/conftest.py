"""Helpers for the viz tests: a small synthetic run logged through the FrameLogger verbs."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.semantics.labels import INSTANCE_CLASSES

#: raw SemanticKITTI ids used by the synthetic scans and the train ids learning_map gives them
RAW_IDS = np.array([10, 40, 48, 50, 70, 80, 252], dtype=np.uint16)
TRAIN_IDS = np.array([1, 9, 11, 13, 15, 18, 1], dtype=np.uint16)


def pose(frame: int) -> NDArray[np.float64]:
    """T_world_lidar of a synthetic drive: 2 m per frame along x, yawing 0.1 rad per frame."""
    T = np.eye(4)
    c, s = np.cos(0.1 * frame), np.sin(0.1 * frame)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = [2.0 * frame, 0.5 * frame, 0.0]
    return T


def log_synthetic_run(logger, n_frames: int = 5, n_points: int = 30000, seed: int = 0) -> None:  # type: ignore[no-untyped-def]
    """Log ``n_frames`` frames with every verb of the protocol (scans, instances, matches, loops, scalars)."""
    rng = np.random.default_rng(seed)
    for f in range(n_frames):
        pts = np.column_stack(
            [rng.uniform(-30, 30, n_points), rng.uniform(-30, 30, n_points), rng.uniform(-2, 3, n_points)]
        ).astype(np.float32)
        raw = RAW_IDS[rng.integers(0, len(RAW_IDS), n_points)]
        logger.log_frame(f, pose(f), pts, raw, timestamp_s=0.1 * f)
        cent = rng.uniform(-15, 15, (8, 3))
        cid = rng.integers(0, len(INSTANCE_CLASSES), 8)
        edges = np.array([[0, 1], [1, 2], [2, 3], [3, 7]])
        logger.log_instances(f, cent, cid, INSTANCE_CLASSES, edges=edges, extents_m=np.ones((8, 3)))
        if f > 0:
            src = cent[:4] @ pose(f)[:3, :3].T + pose(f)[:3, 3]
            logger.log_matches(f, src, src + 0.3, scores=np.linspace(0.0, 1.0, 4))
        logger.log_scalars(f, {"instances": 8, "matches": 4 if f else 0, "total_ms": 30.0 + f, "nan": float("nan")})
        logger.log_event(f, f"frame {f}: instance path")
    last = n_frames - 1
    logger.log_loop(last, 0, last, True, "fitness 0.81, overlap 0.62", pose(0)[:3, 3], pose(last)[:3, 3])
    logger.log_loop(last, 1, last, False, "structure overlap 0.12 < 0.40", pose(1)[:3, 3], pose(last)[:3, 3])
    poses = np.stack([pose(f) for f in range(n_frames)])
    logger.log_optimized_trajectory(last, poses)
    logger.log_reference_trajectory(poses, "ground_truth")
