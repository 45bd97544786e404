"""Compiled (numba) inner loops of :mod:`sgm_odometry.registration.planar`: a voxel hash map of world points
(open addressing on packed voxel keys) and scan-to-map point-to-plane Gauss-Newton.

Voxel storage is compact: voxel ``v`` holds ``counts[v]`` points in ``points[v, :counts[v]]`` [m, world frame];
``keys[v]`` is its packed key. The hash table maps keys to voxel ids (-1: empty slot); its size is a power of
two at least twice the voxel count, so linear probing stays short.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from sgm_odometry.numba_threads import choose_threading_layer

choose_threading_layer()  # before the first parallel launch below

_OFF = 1 << 20  # voxel coordinates are offset into [0, 2^21) per axis and packed into one int64
_EMPTY = -1


@njit(cache=True, inline="always")
def _pack(ix: int, iy: int, iz: int) -> int:
    return ((ix + _OFF) << 42) | ((iy + _OFF) << 21) | (iz + _OFF)


@njit(cache=True, inline="always")
def _slot(key: int, mask: int) -> int:
    h = (key * 0x9E3779B97F4A7C15) & 0x7FFFFFFFFFFFFFFF
    return (h >> 17) & mask


@njit(cache=True, nogil=True)
def lookup(table_keys: np.ndarray, table_vals: np.ndarray, key: int) -> int:
    mask = table_keys.shape[0] - 1
    s = _slot(key, mask)
    while True:
        k = table_keys[s]
        if k == key:
            return table_vals[s]
        if table_vals[s] == _EMPTY:
            return _EMPTY
        s = (s + 1) & mask


@njit(cache=True, nogil=True)
def _insert(table_keys: np.ndarray, table_vals: np.ndarray, key: int, value: int) -> None:
    mask = table_keys.shape[0] - 1
    s = _slot(key, mask)
    while table_vals[s] != _EMPTY:
        s = (s + 1) & mask
    table_keys[s] = key
    table_vals[s] = value


@njit(cache=True, nogil=True)
def rebuild_table(keys: np.ndarray, n_voxels: int, table_keys: np.ndarray, table_vals: np.ndarray) -> None:
    table_vals[:] = _EMPTY
    for v in range(n_voxels):
        _insert(table_keys, table_vals, keys[v], v)


@njit(cache=True, nogil=True)
def add_points(
    pts_world: np.ndarray, inv_voxel: float, min_dist2: float, max_per_voxel: int,
    keys: np.ndarray, points: np.ndarray, counts: np.ndarray, n_voxels: int,
    table_keys: np.ndarray, table_vals: np.ndarray,
) -> int:
    """Insert (N, 3) world points: a new voxel takes the point; an existing one takes it while it holds fewer
    than ``max_per_voxel`` points and none closer than sqrt(min_dist2). Returns the new voxel count (the
    caller sized ``keys``/``points``/the table for n_voxels + N)."""
    for i in range(pts_world.shape[0]):
        x, y, z = pts_world[i, 0], pts_world[i, 1], pts_world[i, 2]
        key = _pack(int(np.floor(x * inv_voxel)), int(np.floor(y * inv_voxel)), int(np.floor(z * inv_voxel)))
        v = lookup(table_keys, table_vals, key)
        if v == _EMPTY:
            v = n_voxels
            n_voxels += 1
            keys[v] = key
            counts[v] = 0
            _insert(table_keys, table_vals, key, v)
        c = counts[v]
        if c >= max_per_voxel:
            continue
        ok = True
        for j in range(c):
            dx, dy, dz = points[v, j, 0] - x, points[v, j, 1] - y, points[v, j, 2] - z
            if dx * dx + dy * dy + dz * dz < min_dist2:
                ok = False
                break
        if ok:
            points[v, c, 0], points[v, c, 1], points[v, c, 2] = x, y, z
            counts[v] = c + 1
    return n_voxels


@njit(cache=True, nogil=True)
def remove_far(origin: np.ndarray, max_dist2: float, keys: np.ndarray, points: np.ndarray, counts: np.ndarray,
               n_voxels: int) -> int:
    """Drop voxels whose first point is farther than sqrt(max_dist2) from ``origin`` (compacting the arrays,
    order kept); returns the new voxel count. The caller rebuilds the table."""
    w = 0
    for v in range(n_voxels):
        dx, dy, dz = points[v, 0, 0] - origin[0], points[v, 0, 1] - origin[1], points[v, 0, 2] - origin[2]
        if dx * dx + dy * dy + dz * dz <= max_dist2:
            if w != v:
                keys[w] = keys[v]
                counts[w] = counts[v]
                points[w] = points[v]
            w += 1
    return w


@njit(cache=True, inline="always")
def _smallest_eigenvector(c00: float, c01: float, c02: float, c11: float, c12: float, c22: float) -> tuple:
    """Unit eigenvector of the smallest eigenvalue of a symmetric 3x3 matrix (closed form; trigonometric
    eigenvalues, then the largest cross product of two rows of C - lambda I)."""
    p1 = c01 * c01 + c02 * c02 + c12 * c12
    q = (c00 + c11 + c22) / 3.0
    p2 = (c00 - q) ** 2 + (c11 - q) ** 2 + (c22 - q) ** 2 + 2.0 * p1
    p = np.sqrt(p2 / 6.0)
    if p < 1e-15:
        return 0.0, 0.0, 1.0
    b00, b11, b22 = (c00 - q) / p, (c11 - q) / p, (c22 - q) / p
    b01, b02, b12 = c01 / p, c02 / p, c12 / p
    r = 0.5 * (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02))
    r = min(1.0, max(-1.0, r))
    phi = np.arccos(r) / 3.0
    lam = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)  # the smallest eigenvalue
    a00, a11, a22 = c00 - lam, c11 - lam, c22 - lam
    # rows of A = C - lam I: (a00, c01, c02), (c01, a11, c12), (c02, c12, a22)
    x0, y0, z0 = c01 * c12 - c02 * a11, c02 * c01 - a00 * c12, a00 * a11 - c01 * c01
    x1, y1, z1 = c01 * a22 - c02 * c12, c02 * c02 - a00 * a22, a00 * c12 - c01 * c02
    x2, y2, z2 = a11 * a22 - c12 * c12, c12 * c02 - c01 * a22, c01 * c12 - a11 * c02
    n0, n1, n2 = x0 * x0 + y0 * y0 + z0 * z0, x1 * x1 + y1 * y1 + z1 * z1, x2 * x2 + y2 * y2 + z2 * z2
    if n0 >= n1 and n0 >= n2:
        s = np.sqrt(n0)
        return x0 / s, y0 / s, z0 / s
    if n1 >= n2:
        s = np.sqrt(n1)
        return x1 / s, y1 / s, z1 / s
    if n2 < 1e-30:
        return 0.0, 0.0, 1.0
    s = np.sqrt(n2)
    return x2 / s, y2 / s, z2 / s


@njit(cache=True, parallel=True, nogil=True)
def linear_system(
    src: np.ndarray, R: np.ndarray, t: np.ndarray, inv_voxel: float, max_dist: float, kernel: float, knn: int,
    points: np.ndarray, counts: np.ndarray, table_keys: np.ndarray, table_vals: np.ndarray, n_chunks: int,
) -> tuple:
    """Point-to-plane normal equations for the source points (S, 3) at pose (R, t): each transformed point's
    ``knn`` nearest map points in the 27 surrounding voxels (all within ``max_dist``, else no correspondence)
    give a plane (their mean and the normal of their covariance); residual r = n . (q - mean), Jacobian
    [n, q x n] (left perturbation), Geman-McClure weight kernel^2 / (kernel + r^2)^2 as KISS-ICP.

    Returns (H (6, 6), g (6,), number of correspondences).
    """
    S = src.shape[0]
    Hs = np.zeros((n_chunks, 6, 6))
    gs = np.zeros((n_chunks, 6))
    ns = np.zeros(n_chunks, dtype=np.int64)
    chunk = (S + n_chunks - 1) // n_chunks
    md2 = max_dist * max_dist
    for c in prange(n_chunks):
        best_d = np.empty(knn)
        best_i = np.empty((knn, 3))
        for i in range(c * chunk, min(S, (c + 1) * chunk)):
            qx = R[0, 0] * src[i, 0] + R[0, 1] * src[i, 1] + R[0, 2] * src[i, 2] + t[0]
            qy = R[1, 0] * src[i, 0] + R[1, 1] * src[i, 1] + R[1, 2] * src[i, 2] + t[1]
            qz = R[2, 0] * src[i, 0] + R[2, 1] * src[i, 1] + R[2, 2] * src[i, 2] + t[2]
            fx, fy, fz = qx * inv_voxel, qy * inv_voxel, qz * inv_voxel
            vx, vy, vz = int(np.floor(fx)), int(np.floor(fy)), int(np.floor(fz))
            fx, fy, fz = fx - vx, fy - vy, fz - vz  # position inside the voxel, [0, 1)
            found = 0
            for o in range(27):  # the point's own voxel first (o = 13 is offset 0, 0, 0)
                oo = 13 if o == 0 else (o - 1 if o <= 13 else o)
                ox, oy, oz = oo // 9 - 1, (oo // 3) % 3 - 1, oo % 3 - 1
                # squared distance from the point to that voxel's box [voxels^2 -> m^2]: skip voxels that cannot
                # hold a point closer than the k-th best (or than max_dist)
                bx = fx if ox < 0 else (1.0 - fx if ox > 0 else 0.0)
                by = fy if oy < 0 else (1.0 - fy if oy > 0 else 0.0)
                bz = fz if oz < 0 else (1.0 - fz if oz > 0 else 0.0)
                box2 = (bx * bx + by * by + bz * bz) / (inv_voxel * inv_voxel)
                if box2 > md2 or (found == knn and box2 > best_d[knn - 1]):
                    continue
                v = lookup(table_keys, table_vals, _pack(vx + ox, vy + oy, vz + oz))
                if v < 0:
                    continue
                for j in range(counts[v]):
                    dx, dy, dz = points[v, j, 0] - qx, points[v, j, 1] - qy, points[v, j, 2] - qz
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 > md2:
                        continue
                    if found < knn:
                        pos = found
                        found += 1
                    elif d2 < best_d[knn - 1]:
                        pos = knn - 1
                    else:
                        continue
                    while pos > 0 and best_d[pos - 1] > d2:  # insertion into the sorted k best
                        best_d[pos] = best_d[pos - 1]
                        best_i[pos] = best_i[pos - 1]
                        pos -= 1
                    best_d[pos] = d2
                    best_i[pos, 0], best_i[pos, 1], best_i[pos, 2] = points[v, j, 0], points[v, j, 1], points[v, j, 2]
            if found < knn:
                continue
            mx, my, mz = 0.0, 0.0, 0.0
            for a in range(knn):
                mx += best_i[a, 0]
                my += best_i[a, 1]
                mz += best_i[a, 2]
            mx, my, mz = mx / knn, my / knn, mz / knn
            c00 = c01 = c02 = c11 = c12 = c22 = 0.0
            for a in range(knn):
                ax, ay, az = best_i[a, 0] - mx, best_i[a, 1] - my, best_i[a, 2] - mz
                c00 += ax * ax
                c01 += ax * ay
                c02 += ax * az
                c11 += ay * ay
                c12 += ay * az
                c22 += az * az
            nx, ny, nz = _smallest_eigenvector(c00, c01, c02, c11, c12, c22)
            r = nx * (qx - mx) + ny * (qy - my) + nz * (qz - mz)
            w = kernel * kernel / ((kernel + r * r) ** 2)
            J0, J1, J2 = nx, ny, nz
            J3, J4, J5 = qy * nz - qz * ny, qz * nx - qx * nz, qx * ny - qy * nx
            J = (J0, J1, J2, J3, J4, J5)
            for a in range(6):
                gs[c, a] += w * J[a] * r
                for b in range(a, 6):
                    Hs[c, a, b] += w * J[a] * J[b]
            ns[c] += 1
    H = np.zeros((6, 6))
    g = np.zeros(6)
    n = 0
    for c in range(n_chunks):
        H += Hs[c]
        g += gs[c]
        n += ns[c]
    for a in range(6):
        for b in range(a):
            H[a, b] = H[b, a]
    return H, g, n
