"""Windows in building facades, applied per return by the sensor model (the walls stay plain boxes).

Real facades are not flat. Windows are recessed 10-25 cm, and their glass returns little: rays pass through it
and come back from the room behind (curtains, furniture, the far wall), or not at all. SemanticKITTI labels such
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
#: of the returns that fall on a window: share lost (glass), share from the recessed frame or glass
WINDOW_LOST = 0.35
WINDOW_RECESS = 0.25
#: mean depth [m] behind the window of the returns from inside the room (exponential)
ROOM_DEPTH_M = 2.0


def window_mask(p_world: NDArray[np.float64], normal: NDArray[np.float32], instance: NDArray[np.integer],
                seed: int) -> tuple[NDArray[np.bool_], NDArray[np.float64]]:
    """Which wall hits fall on a window, and the window's recess depth.

    Args:
        p_world: (K, 3) hit points [m] in the world frame, all on buildings.
        normal: (K, 3) unit surface normals at the hits (walls: nearly horizontal).
        instance: (K,) building instance ids (they pick each building's window grid).
        seed: world seed.

    Returns:
        (K,) bool, True on a window; (K,) recess depth [m] of its building (0.10-0.25).
    """
    n = np.asarray(normal, dtype=np.float64)
    wall = np.abs(n[:, 2]) < 0.3
    inst = np.asarray(instance).astype(np.int64)
    h = [hash01(seed, 60 + k, inst) for k in range(8)]
    floor_m = 2.8 + 0.6 * h[0]
    width_m = 0.8 + 0.9 * h[1]
    pitch_m = width_m + 0.6 + 1.6 * h[2]
    height_m = 1.1 + 0.6 * h[3]
    sill_m = 0.7 + 0.3 * h[4]
    recess_m = 0.10 + 0.15 * h[5]
    nh = np.hypot(n[:, 0], n[:, 1])
    along = (-n[:, 1] * p_world[:, 0] + n[:, 0] * p_world[:, 1]) / np.maximum(nh, 1e-9)
    u = np.mod(along + h[6] * pitch_m, pitch_m)
    v = np.mod(p_world[:, 2] + h[7] * floor_m, floor_m)
    on = wall & (hash01(seed, 68, inst) < WINDOWED_SHARE) & (u < width_m) & (v > sill_m) & (v < sill_m + height_m)
    return on, recess_m


def window_extra_range(on_window: NDArray[np.bool_], recess_m: NDArray[np.float64], cos_incidence: NDArray[np.float32],
                       rng: np.random.Generator) -> NDArray[np.float32]:
    """(K,) extra range [m] of each hit: 0 off windows; on a window inf (lost), the recess along the ray, or
    the recess plus an exponential room depth (``ROOM_DEPTH_M``)."""
    k = on_window.shape[0]
    extra = np.zeros(k, dtype=np.float32)
    w = np.flatnonzero(on_window)
    if w.size == 0:
        return extra
    draw = rng.random(w.size)
    along_ray = recess_m[w] / np.maximum(np.asarray(cos_incidence, dtype=np.float64)[w], 0.2)
    room = rng.exponential(ROOM_DEPTH_M, w.size)
    extra[w] = np.where(draw < WINDOW_LOST, np.inf,
                        np.where(draw < WINDOW_LOST + WINDOW_RECESS, along_ray, along_ray + room)).astype(np.float32)
    return extra
