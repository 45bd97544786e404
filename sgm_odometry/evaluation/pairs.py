"""Pair-registration metrics (DeepSGM paper §IV): RTE, RRE (Euler-sum and geodesic), RR, IP, IR.

All functions are pure numpy and vectorised over a leading pair axis. Transforms are ``T_tgt_src`` (4,4) or
(P,4,4): they map source-scan points into the target scan's frame. Units: metres and degrees.

- RTE = ``||t_gt - t_est||`` [m] (the paper's ``||T_g - T||_2``).
- RRE (paper) = ``sum_i |angle_i|`` of the Euler angles of ``inv(R_gt) @ R_est`` [deg]; the convention is
  extrinsic x-y-z (``R = Rz @ Ry @ Rx``, scipy's ``'xyz'``). Also the geodesic angle of the same matrix.
- RR = fraction of pairs with RRE < 5 deg and RTE < 2 m (the paper uses its Euler-sum RRE; ``rre`` picks).
- IP = fraction of predicted correspondences whose source point, moved by the GT transform, lies within
  ``beta_m`` (1 m) of its target point.
- IR = fraction of ground-truth correspondences that are among the predicted ones (index pairs). The paper's
  formula, read literally, evaluates the GT correspondences themselves; recall of the GT pairs is what its text
  describes ("the retrieving ability of ground-truth keypoints"), so that is what we compute.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

RR_MAX_RTE_M = 2.0
RR_MAX_RRE_DEG = 5.0
INLIER_BETA_M = 1.0


def _stack(T: ArrayLike) -> Array:
    A = np.asarray(T, dtype=np.float64)
    return A.reshape(-1, 4, 4) if A.shape[-2:] == (4, 4) else A


def rotation_angle_robust_rad(R: ArrayLike) -> Array:
    """Geodesic angle of (...,3,3) rotations [rad] by ``atan2(|vee(R - R^T)|/2, (tr - 1)/2)``.

    Unlike ``acos((tr-1)/2)`` this stays accurate for small angles when R carries rounding noise from a text
    file (it agrees with scipy's ``Rotation.from_matrix(R).magnitude()``, which evo uses, to ~1e-10 deg).
    """
    M = np.asarray(R, dtype=np.float64)
    v = np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]], axis=-1)
    s = 0.5 * np.linalg.norm(v, axis=-1)
    c = 0.5 * (np.trace(M, axis1=-2, axis2=-1) - 1.0)
    return np.arctan2(s, c)


def euler_xyz_rad(R: ArrayLike) -> Array:
    """Extrinsic x-y-z Euler angles (roll, pitch, yaw) of (...,3,3) rotations, ``R = Rz @ Ry @ Rx``: (...,3) [rad]."""
    M = np.asarray(R, dtype=np.float64)
    rx = np.arctan2(M[..., 2, 1], M[..., 2, 2])
    ry = np.arcsin(np.clip(-M[..., 2, 0], -1.0, 1.0))
    rz = np.arctan2(M[..., 1, 0], M[..., 0, 0])
    return np.stack([rx, ry, rz], axis=-1)


def rte_m(T_gt: ArrayLike, T_est: ArrayLike) -> Array:
    """(P,) relative translation error [m] of (P,4,4) estimates against (P,4,4) GT transforms."""
    G, E = _stack(T_gt), _stack(T_est)
    return np.linalg.norm(G[:, :3, 3] - E[:, :3, 3], axis=1)


def rre_euler_sum_deg(T_gt: ArrayLike, T_est: ArrayLike) -> Array:
    """(P,) the paper's RRE: sum of |Euler angles| of ``inv(R_gt) @ R_est`` [deg]."""
    G, E = _stack(T_gt), _stack(T_est)
    dR = np.swapaxes(G[:, :3, :3], 1, 2) @ E[:, :3, :3]
    return np.degrees(np.sum(np.abs(euler_xyz_rad(dR)), axis=1))


def rre_geodesic_deg(T_gt: ArrayLike, T_est: ArrayLike) -> Array:
    """(P,) geodesic rotation error angle of ``inv(R_gt) @ R_est`` [deg]."""
    G, E = _stack(T_gt), _stack(T_est)
    dR = np.swapaxes(G[:, :3, :3], 1, 2) @ E[:, :3, :3]
    return np.degrees(rotation_angle_robust_rad(dR))


def registration_success(
    rte: ArrayLike, rre_deg: ArrayLike, max_rte_m: float = RR_MAX_RTE_M, max_rre_deg: float = RR_MAX_RRE_DEG
) -> NDArray[np.bool_]:
    """(P,) True where RTE < max_rte_m and RRE < max_rre_deg."""
    return (np.asarray(rte) < max_rte_m) & (np.asarray(rre_deg) < max_rre_deg)


def registration_recall(
    T_gt: ArrayLike,
    T_est: ArrayLike,
    max_rte_m: float = RR_MAX_RTE_M,
    max_rre_deg: float = RR_MAX_RRE_DEG,
    rre: Literal["euler_sum", "geodesic"] = "euler_sum",
) -> float:
    """Fraction of pairs registered within the thresholds (paper: 2 m / 5 deg). NaN for no pairs."""
    G, E = _stack(T_gt), _stack(T_est)
    if G.shape[0] == 0:
        return float("nan")
    r = rre_euler_sum_deg(G, E) if rre == "euler_sum" else rre_geodesic_deg(G, E)
    return float(np.mean(registration_success(rte_m(G, E), r, max_rte_m, max_rre_deg)))


def inlier_mask(
    src_points_m: ArrayLike, tgt_points_m: ArrayLike, T_tgt_src_gt: ArrayLike, beta_m: float = INLIER_BETA_M
) -> NDArray[np.bool_]:
    """(K,) True where correspondence k satisfies ``||R_gt @ src_k + t_gt - tgt_k|| < beta_m``.

    ``src_points_m``/``tgt_points_m``: (K,3) matched positions (e.g. instance centroids) in their own frames.
    """
    s = np.asarray(src_points_m, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(tgt_points_m, dtype=np.float64).reshape(-1, 3)
    T = np.asarray(T_tgt_src_gt, dtype=np.float64)
    return np.linalg.norm(s @ T[:3, :3].T + T[:3, 3] - t, axis=1) < beta_m


def inlier_precision(
    src_points_m: ArrayLike, tgt_points_m: ArrayLike, T_tgt_src_gt: ArrayLike, beta_m: float = INLIER_BETA_M
) -> float:
    """IP: fraction of the K predicted correspondences that are inliers under the GT transform (NaN if K = 0)."""
    m = inlier_mask(src_points_m, tgt_points_m, T_tgt_src_gt, beta_m)
    return float(np.mean(m)) if m.size else float("nan")


def inlier_recall(pred_pairs: ArrayLike, gt_pairs: ArrayLike) -> float:
    """IR: fraction of GT correspondences (G,2) ``(src_index, tgt_index)`` found among the predicted (K,2) ones.

    NaN when there is no GT correspondence.
    """
    g = np.asarray(gt_pairs, dtype=np.int64).reshape(-1, 2)
    p = np.asarray(pred_pairs, dtype=np.int64).reshape(-1, 2)
    if g.shape[0] == 0:
        return float("nan")
    if p.shape[0] == 0:
        return 0.0
    width = int(max(g.max(), p.max())) + 1
    gk = np.unique(g[:, 0] * width + g[:, 1])
    pk = np.unique(p[:, 0] * width + p[:, 1])
    return float(np.isin(gk, pk).sum() / gk.size)


def pair_metrics(T_gt: ArrayLike, T_est: ArrayLike) -> dict[str, Array]:
    """Per-pair ``rte_m``, ``rre_deg`` (Euler sum), ``rre_geodesic_deg`` and ``success`` (RR criterion)."""
    G, E = _stack(T_gt), _stack(T_est)
    rte = rte_m(G, E)
    rre = rre_euler_sum_deg(G, E)
    return {
        "rte_m": rte,
        "rre_deg": rre,
        "rre_geodesic_deg": rre_geodesic_deg(G, E),
        "success": registration_success(rte, rre),
    }
