"""Windows in building facades, applied per return by the sensor model (the walls stay plain boxes).

Real facades are not flat. Windows are recessed 10-25 cm, and their glass returns little: rays pass through it
and come back from what is behind (blinds, furniture, the far wall: static, the same in every frame), or not
at all. SemanticKITTI labels such
returns building. Without them every simulated wall is a smooth plane, and a network learns that anything
irregular and vertical is a fence or vegetation (real lower facades at 5-7 m were called fence).

Each building instance gets its own window grid (floor height, window size, spacing, phase) from a hash of its
id. The grid runs along each wall face, on the horizontal tangent of the face's normal, and up the wall in
world height.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.simulation.world import hash01

#: share of buildings whose facades have windows
WINDOWED_SHARE = 0.85
#: share of the returns on a window that are lost (glass), drawn per ray
WINDOW_LOST = 0.35
#: what a window shows, fixed per window: drawn blinds (a surface 3 cm behind the glass), reflecting glass (the
#: glass itself), else the room: a back surface 1-5 m behind the facade (furniture, the far wall)
WINDOW_BLIND = 0.3
WINDOW_GLASS = 0.2
ROOM_DEPTH_M = (1.0, 5.0)


def window_mask(p_world: NDArray[np.float64], normal: NDArray[np.float32], instance: NDArray[np.integer],
                seed: int) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Which wall hits fall on a window, and how deep behind the facade that window returns.

    The depth is a property of the window (static scene: the same window returns from the same depth in every
    frame): its recess (0.10-0.25 m per building) plus what lies behind the glass (``WINDOW_BLIND``,
    ``WINDOW_GLASS``, else a room surface ``ROOM_DEPTH_M`` deep).

    Args:
        p_world: (K, 3) hit points [m] in the world frame, all on buildings.
        normal: (K, 3) unit surface normals at the hits (walls: nearly horizontal).
        instance: (K,) building instance ids (they pick each building's window grid).
        seed: world seed.

    Returns:
        (K,) bool, True on a window; (K,) depth [m] behind the facade, normal to it, of the window's returns.
    """
    n = np.asarray(normal, dtype=np.float64)
    wall = np.abs(n[:, 2]) < 0.3
    # per building (a frame sees a few dozen), then spread to its hits
    ids, of_hit = np.unique(np.asarray(instance).astype(np.int64), return_inverse=True)
    h = [hash01(seed, 60 + k, ids)[of_hit] for k in range(8)]
    inst = ids[of_hit]
    floor_m = 2.8 + 0.6 * h[0]
    width_m = 0.8 + 0.9 * h[1]
    pitch_m = width_m + 0.6 + 1.6 * h[2]
    height_m = 1.1 + 0.6 * h[3]
    sill_m = 0.7 + 0.3 * h[4]
    recess_m = 0.10 + 0.15 * h[5]
    nh = np.hypot(n[:, 0], n[:, 1])
    along = (-n[:, 1] * p_world[:, 0] + n[:, 0] * p_world[:, 1]) / np.maximum(nh, 1e-9) + h[6] * pitch_m
    up = p_world[:, 2] + h[7] * floor_m
    u = np.mod(along, pitch_m)
    v = np.mod(up, floor_m)
    on = wall & (hash01(seed, 68, ids) < WINDOWED_SHARE)[of_hit] & (u < width_m) & (v > sill_m) & (v < sill_m + height_m)
    iu = np.floor(along / pitch_m).astype(np.int64)
    iv = np.floor(up / floor_m).astype(np.int64)
    kind = hash01(seed, 69, inst, iu, iv)
    room = ROOM_DEPTH_M[0] + (ROOM_DEPTH_M[1] - ROOM_DEPTH_M[0]) * hash01(seed, 70, inst, iu, iv)
    behind = np.where(kind < WINDOW_BLIND, 0.03, np.where(kind < WINDOW_BLIND + WINDOW_GLASS, 0.0, room))
    return on, recess_m + behind


def window_extra_range(on_window: NDArray[np.bool_], depth_m: NDArray[np.float64], cos_incidence: NDArray[np.float32],
                       rng: np.random.Generator) -> NDArray[np.float32]:
    """(K,) extra range [m] of each hit: 0 off windows; on a window inf (lost, ``WINDOW_LOST`` of the rays) or
    the window's depth behind the facade along the ray (``depth_m / cos``, cos clipped at 0.2)."""
    k = on_window.shape[0]
    extra = np.zeros(k, dtype=np.float32)
    w = np.flatnonzero(on_window)
    if w.size == 0:
        return extra
    along_ray = depth_m[w] / np.maximum(np.asarray(cos_incidence, dtype=np.float64)[w], 0.2)
    extra[w] = np.where(rng.random(w.size) < WINDOW_LOST, np.inf, along_ray).astype(np.float32)
    return extra
