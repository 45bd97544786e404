"""SE(3) helpers on homogeneous matrices.

Convention: ``T_a_b`` maps points from frame b into frame a (``p_a = T_a_b @ p_b``). Pose stacks are
``(N, 4, 4)`` float64 arrays.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def se3_from_rt(R: Array, t: Array) -> Array:
    """Build (…,4,4) transforms from rotations (…,3,3) and translations (…,3)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    T = np.zeros(R.shape[:-2] + (4, 4), dtype=np.float64)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def se3_inverse(T: Array) -> Array:
    """Closed-form inverse of (4,4) or (N,4,4) rigid transforms."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return se3_from_rt(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def is_se3(T: Array, atol: float = 1e-4) -> NDArray[np.bool_]:
    """True per matrix where the rotation block is orthonormal with det +1 and the last row is [0,0,0,1].

    ``T``: (4,4) or (N,4,4). Returns a bool scalar or (N,) array. ``atol`` is loose by default because
    published KITTI pose files carry 9-10 significant digits.
    """
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    eye = np.eye(3)
    ortho = np.all(np.abs(np.einsum("...ji,...jk->...ik", R, R) - eye) < atol, axis=(-1, -2))
    det_ok = np.abs(np.linalg.det(R) - 1.0) < atol * 10
    last = np.all(np.abs(T[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])) < 1e-9, axis=-1)
    finite = np.all(np.isfinite(T), axis=(-1, -2))
    return ortho & det_ok & last & finite


def se3_orthonormalized(T: Array) -> Array:
    """(4, 4) copy of ``T`` with its rotation block replaced by the nearest rotation (SVD) and the last row exact;
    for poses composed over many frames, which libraries such as Sophus (KISS-ICP) check to ~1e-10."""
    T = np.array(T, dtype=np.float64)
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1.0
        R = U @ Vt
    T[:3, :3] = R
    T[3] = (0.0, 0.0, 0.0, 1.0)
    return T


def rotation_angle_rad(R: Array) -> NDArray[np.float64]:
    """Geodesic angle of rotation matrices (…,3,3) in radians, clamped acos((trace-1)/2)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R, axis1=-2, axis2=-1)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def relative_poses(T_world_frames: Array, step: int = 1) -> Array:
    """Relative motions ``T_i_{i+step} = inv(T_world_i) @ T_world_{i+step}``: (N-step,4,4)."""
    T = np.asarray(T_world_frames, dtype=np.float64)
    return se3_inverse(T[:-step]) @ T[step:]


def transform_points(T_a_b: Array, points_b: NDArray[np.floating]) -> NDArray[np.float64]:
    """Apply a (4,4) transform to (N,3) points given in frame b; returns (N,3) points in frame a."""
    pts = np.asarray(points_b, dtype=np.float64)[:, :3]
    return pts @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def _hat(w: Array) -> Array:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _left_jacobian(w: Array) -> Array:
    """SO(3) left Jacobian V of the rotation vector w: t = V u in exp of the twist (w, u)."""
    th = float(np.linalg.norm(w))
    W = _hat(w)
    if th < 1e-8:
        return np.eye(3) + 0.5 * W + W @ W / 6.0
    return np.eye(3) + (1.0 - np.cos(th)) / th**2 * W + (th - np.sin(th)) / th**3 * (W @ W)


def se3_power(T: Array, exponent: float) -> Array:
    """``T ** exponent`` on SE(3) (4, 4): exp(exponent * log(T)); e.g. 1/k of a motion made over k steps at
    constant velocity (screw motion). Rotations up to pi."""
    from scipy.spatial.transform import Rotation

    T = np.asarray(T, dtype=np.float64)
    w = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    u = np.linalg.solve(_left_jacobian(w), T[:3, 3])
    w2, u2 = exponent * w, exponent * u
    return se3_from_rt(Rotation.from_rotvec(w2).as_matrix(), _left_jacobian(w2) @ u2)
