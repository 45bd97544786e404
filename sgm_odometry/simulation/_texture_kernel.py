"""Compiled (numba) inner loop of the smooth intensity texture: 3-D value noise over hashed lattice values.

The kernel computes what a numpy loop over the 8 lattice corners computes (``world.hash01`` of (key, ix, iy, iz)
as lattice values, smoothstep weights; the reference is in tests/simulation/test_smooth_intensity.py) in one pass
over the points, without the (N,) temporaries of 8 corners x 4 keys. Compiled on first use and cached next to this file (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

_JIT = {"cache": True, "nogil": True, "boundscheck": False}

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_OFFSET = np.uint64(0x632BE59BD9B4E019)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


@njit(**_JIT)
def _mix(h: np.uint64, k: np.int64) -> np.uint64:
    h = h ^ (np.uint64(k) + _OFFSET)
    h = (h ^ (h >> np.uint64(30))) * _M1
    h = (h ^ (h >> np.uint64(27))) * _M2
    return h ^ (h >> np.uint64(31))


@njit(**_JIT)
def value_noise3(g: np.ndarray, key: np.ndarray, h0: np.uint64) -> np.ndarray:
    """(N,) trilinear value noise with smoothstep weights at (N, 3) float64 lattice coordinates ``g``; the lattice
    value at (key, ix, iy, iz) is ``hash01`` of those keys - 0.5, times sqrt(12) (unit variance); ``h0`` is
    hash01's start value for its (seed, layer)."""
    n = g.shape[0]
    out = np.empty(n, dtype=np.float64)
    scale = np.sqrt(12.0) / float(1 << 53)
    for p in range(n):
        fx, fy, fz = np.floor(g[p, 0]), np.floor(g[p, 1]), np.floor(g[p, 2])
        ix, iy, iz = np.int64(fx), np.int64(fy), np.int64(fz)
        tx, ty, tz = g[p, 0] - fx, g[p, 1] - fy, g[p, 2] - fz
        tx = tx * tx * (3.0 - 2.0 * tx)
        ty = ty * ty * (3.0 - 2.0 * ty)
        tz = tz * tz * (3.0 - 2.0 * tz)
        hk = _mix(h0, key[p])
        acc = 0.0
        for dx in range(2):
            wx = tx if dx else 1.0 - tx
            hx = _mix(hk, ix + dx)
            for dy in range(2):
                wy = ty if dy else 1.0 - ty
                hy = _mix(hx, iy + dy)
                for dz in range(2):
                    wz = tz if dz else 1.0 - tz
                    h = _mix(hy, iz + dz)
                    u = float(h >> np.uint64(11)) * scale
                    acc += wx * wy * wz * (u - 0.5 * np.sqrt(12.0))
        out[p] = acc
    return out
