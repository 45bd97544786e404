"""Scan-to-map point-to-plane ICP on a KISS-ICP-style voxel map (numba kernels in ``_planar_kernels``).

KISS-ICP registers a scan point-to-point. Where the scene constrains one direction only weakly (an open field:
ground, a road, a few far walls), point-to-point correspondences resist sliding along the surfaces, so
Gauss-Newton creeps: 40-100 iterations per frame on the demo route's fields, each moving the pose a fraction
of a millimetre. A plane residual does not resist tangential motion, and converges in ~5 iterations (the classic
result, Rusinkiewicz & Levoy 2001). Everything else is KISS-ICP's: the same voxel map policy (voxel size,
points per voxel, minimum spacing voxel/sqrt(points per voxel), voxels beyond max range dropped), the same
adaptive threshold (3 sigma correspondence distance, Geman-McClure kernel sigma / 3) and motion model
(:class:`~sgm_odometry.registration.kiss.KissOdometry` keeps those).

Planes: for each transformed source point, its ``knn`` nearest map points in the 27 surrounding voxels (all
within the correspondence distance) give the plane through their mean along the smallest-eigenvalue
direction of their covariance.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.geometry.se3 import rotation_angle_rad, se3_from_rt, se3_inverse, se3_orthonormalized
from sgm_odometry.registration import _planar_kernels as K

Array = NDArray[np.float64]


class PlanarVoxelMap:
    """Local map of world points [m] in voxels (KISS-ICP's policy, see module docstring).

    Args:
        voxel_size_m: voxel edge [m].
        max_distance_m: voxels whose first point is farther than this from the latest pose are dropped.
        max_points_per_voxel: points kept per voxel.
    """

    def __init__(self, voxel_size_m: float, max_distance_m: float, max_points_per_voxel: int) -> None:
        self.voxel_size_m = float(voxel_size_m)
        self.max_distance_m = float(max_distance_m)
        self.max_points_per_voxel = int(max_points_per_voxel)
        self._min_dist2 = (self.voxel_size_m / np.sqrt(self.max_points_per_voxel)) ** 2
        self.clear()

    def clear(self) -> None:
        self._keys = np.zeros(0, dtype=np.int64)
        self._points = np.zeros((0, self.max_points_per_voxel, 3))
        self._counts = np.zeros(0, dtype=np.int64)
        self._n = 0
        self._table_keys = np.zeros(16, dtype=np.int64)
        self._table_vals = np.full(16, -1, dtype=np.int64)

    @property
    def n_voxels(self) -> int:
        return self._n

    def empty(self) -> bool:
        return self._n == 0

    def _reserve(self, extra: int) -> None:
        need = self._n + extra
        if need > len(self._keys):
            cap = max(need, 2 * len(self._keys), 1024)
            keys = np.zeros(cap, dtype=np.int64)
            pts = np.zeros((cap, self.max_points_per_voxel, 3))
            cnt = np.zeros(cap, dtype=np.int64)
            keys[: self._n], pts[: self._n], cnt[: self._n] = self._keys[: self._n], self._points[: self._n], self._counts[: self._n]
            self._keys, self._points, self._counts = keys, pts, cnt
        size = len(self._table_keys)
        if 2 * need > size:
            while 2 * need > size:
                size *= 2
            self._table_keys = np.zeros(size, dtype=np.int64)
            self._table_vals = np.full(size, -1, dtype=np.int64)
            K.rebuild_table(self._keys, self._n, self._table_keys, self._table_vals)

    def add_points(self, points_world_m: Array) -> None:
        """Insert (N, 3) world points [m] under the voxel policy."""
        pts = np.ascontiguousarray(points_world_m, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            return
        self._reserve(len(pts))
        self._n = K.add_points(pts, 1.0 / self.voxel_size_m, self._min_dist2, self.max_points_per_voxel, self._keys,
                               self._points, self._counts, self._n, self._table_keys, self._table_vals)

    def remove_far_away(self, origin_m: Array) -> None:
        """Drop voxels whose first point is farther than ``max_distance_m`` from ``origin_m`` (3,)."""
        n = K.remove_far(np.asarray(origin_m, dtype=np.float64).reshape(3), self.max_distance_m**2, self._keys,
                         self._points, self._counts, self._n)
        if n != self._n:
            self._n = n
            K.rebuild_table(self._keys, self._n, self._table_keys, self._table_vals)

    def update(self, points_lidar_m: Array, T_world_lidar: Array) -> None:
        """KISS-ICP's map update: the (N, 3) scan at ``T_world_lidar`` in, then far voxels out."""
        T = np.asarray(T_world_lidar, dtype=np.float64)
        pts = np.asarray(points_lidar_m, dtype=np.float64).reshape(-1, 3)
        self.add_points(pts @ T[:3, :3].T + T[:3, 3])
        self.remove_far_away(T[:3, 3])

    def point_cloud(self) -> Array:
        """(P, 3) all map points [m], world frame."""
        n = self._n
        mask = np.arange(self.max_points_per_voxel)[None, :] < self._counts[:n, None]
        return self._points[:n][mask].reshape(-1, 3).copy()

    def linear_system(self, source_m: Array, T_world_lidar: Array, max_distance_m: float, kernel_m: float,
                      knn: int, n_chunks: int) -> tuple[Array, Array, int]:
        """Normal equations (H (6, 6), g (6,), correspondences) of the point-to-plane residuals of the (S, 3)
        source at ``T_world_lidar`` (left perturbation of the pose, translation first)."""
        T = np.asarray(T_world_lidar, dtype=np.float64)
        return K.linear_system(np.ascontiguousarray(source_m, dtype=np.float64), np.ascontiguousarray(T[:3, :3]),
                               np.ascontiguousarray(T[:3, 3]), 1.0 / self.voxel_size_m, float(max_distance_m),
                               float(kernel_m), int(knn), self._points, self._counts, self._table_keys, self._table_vals,
                               int(n_chunks))


def _exp_se3(dx: Array) -> Array:
    """(4, 4) transform of a (6,) increment (translation, rotation vector): rotation by the rotation vector,
    translation as is (KISS-ICP's update applies the increment the same way)."""
    from scipy.spatial.transform import Rotation

    return se3_from_rt(Rotation.from_rotvec(dx[3:]).as_matrix(), dx[:3])


def align_point_to_plane(
    source_m: Array,
    voxel_map: PlanarVoxelMap,
    T_initial_guess: Array,
    max_correspondence_distance_m: float,
    kernel_m: float,
    max_iterations: int = 500,
    convergence_criterion: float = 1e-4,
    knn: int = 8,
    n_chunks: int = 2,
) -> tuple[Array, int]:
    """Gauss-Newton on point-to-plane residuals of the (S, 3) LiDAR-frame source against the map.

    Returns ``(T_world_lidar (4, 4), iterations)``; stops when the increment's norm drops below
    ``convergence_criterion`` (as KISS-ICP), when the pose comes back within that distance of one of the last
    ``CYCLE_CHECK`` poses (a limit cycle: a few points switch between two plane fits; the cycle spans well under
    a millimetre), after ``max_iterations``, or when fewer than 6 correspondences remain or the system is
    singular (the pose reached so far is returned).
    """
    T = np.array(T_initial_guess, dtype=np.float64)
    if voxel_map.empty() or len(source_m) == 0:
        return T, 0
    source_m = np.ascontiguousarray(source_m, dtype=np.float64)  # once, not per iteration
    it = 0
    recent: list[Array] = []
    for it in range(1, int(max_iterations) + 1):
        H, g, n = voxel_map.linear_system(source_m, T, max_correspondence_distance_m, kernel_m, knn, n_chunks)
        if n < 6:
            break
        try:
            dx = np.linalg.solve(H, -g)
        except np.linalg.LinAlgError:
            break
        recent = (recent + [T])[-CYCLE_CHECK:]
        T = _exp_se3(dx) @ T
        if float(np.linalg.norm(dx)) < convergence_criterion:
            break
        if any(_pose_distance(T, P) < convergence_criterion for P in recent[:-1]):
            break
    return se3_orthonormalized(T), it


CYCLE_CHECK = 4  # poses remembered for the limit-cycle test


def _pose_distance(A: Array, B: Array) -> float:
    """sqrt(|dt|^2 + dtheta^2) between two poses [m, rad] (the increment norm's measure)."""
    D = se3_inverse(A) @ B
    return float(np.sqrt(float(D[:3, 3] @ D[:3, 3]) + float(rotation_angle_rad(D[:3, :3])) ** 2))
