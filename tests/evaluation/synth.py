"""Small generated trajectories for evaluation tests (camera-frame convention: x right, y down, z forward)."""

from __future__ import annotations

import numpy as np


def rot_y(a: float | np.ndarray) -> np.ndarray:
    """Rotation(s) about the camera y axis (yaw in the KITTI camera frame)."""
    a = np.atleast_1d(np.asarray(a, dtype=np.float64))
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((a.size, 3, 3))
    R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1.0, -s, c
    return R


def straight(n: int, step_m: float = 1.0) -> np.ndarray:
    """(n,4,4) poses moving ``step_m`` along +z per frame."""
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, 2, 3] = np.arange(n) * step_m
    return P


def drive(n: int, seed: int = 0, step_m: float = 1.0) -> np.ndarray:
    """(n,4,4) smooth random drive: yaw random walk, forward steps of ~step_m, small height changes."""
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(0.0, 0.02, size=n))
    R = rot_y(yaw)
    fwd = R[:, :, 2] * (step_m * (1.0 + 0.1 * rng.random(n)))[:, None]
    fwd[:, 1] += rng.normal(0.0, 0.01, size=n)
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, :3, :3] = R
    P[1:, :3, 3] = np.cumsum(fwd[:-1], axis=0)
    return P


def perturb(P: np.ndarray, seed: int = 1, sigma_t: float = 0.02, sigma_r: float = 0.002) -> np.ndarray:
    """Integrate noisy relative motions of ``P`` (drifting odometry)."""
    rng = np.random.default_rng(seed)
    rel = np.linalg.inv(P[:-1]) @ P[1:]
    rel[:, :3, 3] += rng.normal(0.0, sigma_t, size=(len(rel), 3))
    rel[:, :3, :3] = rot_y(rng.normal(0.0, sigma_r, size=len(rel))) @ rel[:, :3, :3]
    out = [P[0]]
    for M in rel:
        out.append(out[-1] @ M)
    return np.stack(out)


def write_kitti(path, P: np.ndarray, indices: np.ndarray | None = None, digits: int = 12) -> None:  # type: ignore[no-untyped-def]
    flat = P[:, :3, :4].reshape(-1, 12)
    with open(path, "w") as fh:
        for k, row in enumerate(flat):
            pre = f"{int(indices[k])} " if indices is not None else ""
            fh.write(pre + " ".join(f"{v:.{digits}e}" for v in row) + "\n")
