"""Which rays return from a see-through fence: slats of picket fences and railings, or the wires of a mesh.

Real see-through fences read as a regular pattern along a ring: on KITTI 07 frame 0, the rays of one laser alternate
between a railing 5.8 m away and the lawn 8 m behind it (two or three returns from the fence, then one or two from
the lawn, about 40 % through). A picket fence is a row of slats at a fixed pitch, so whether a ray returns is a pure
function of where it meets the fence: the position along the fence modulo the pitch. The pattern is fixed in the world,
so consecutive scans see the same slats. Mesh fences (wire, chain link) are finer than a laser's footprint and are
drawn per ray (``sensor.MESH_FENCE_RETURN_PROB`` per face).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.simulation.world import hash01

#: share of see-through fences that are slats (picket fences, railings); the others are wire mesh
PICKET_SHARE = 0.6
#: slat pitch [m] and the share of the pitch that is solid, drawn per fence from these ranges
PICKET_PITCH_M = (0.08, 0.22)
PICKET_SOLID_SHARE = (0.3, 0.7)


def picket_returns(p_world: NDArray[np.floating], normal_world: NDArray[np.floating], instance: NDArray[np.integer],
                   seed: int) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Slat pattern of see-through fence hits.

    Args:
        p_world: (K, 3) hit points [m], world frame.
        normal_world: (K, 3) face normals of the hits, world frame.
        instance: (K,) fence instance ids (the pattern's parameters are drawn per id).
        seed: world seed.

    Returns:
        ``picket`` (K,): the hit is on a slatted fence's side (not its top rail, not a wire mesh), and ``solid`` (K,):
        the ray meets a slat there (it returns). ``solid`` is only meaningful where ``picket`` is true.
    """
    n = np.asarray(normal_world, dtype=np.float64)
    inst = np.asarray(instance, dtype=np.int64)
    side = np.abs(n[:, 2]) < 0.7  # the top of the fence (a rail) returns like a wall
    picket = side & (hash01(seed, 83, inst, 0) < PICKET_SHARE)
    # the along-fence axis, with one sign for both faces so front and back see the same slats
    ax, ay = -n[:, 1], n[:, 0]
    flip = (ax < 0) | ((ax == 0) & (ay < 0))
    ax, ay = np.where(flip, -ax, ax), np.where(flip, -ay, ay)
    norm = np.maximum(np.hypot(ax, ay), 1e-9)
    s_m = (np.asarray(p_world[:, 0], np.float64) * ax + np.asarray(p_world[:, 1], np.float64) * ay) / norm
    pitch = PICKET_PITCH_M[0] + (PICKET_PITCH_M[1] - PICKET_PITCH_M[0]) * hash01(seed, 83, inst, 1)
    share = PICKET_SOLID_SHARE[0] + (PICKET_SOLID_SHARE[1] - PICKET_SOLID_SHARE[0]) * hash01(seed, 83, inst, 2)
    phase = np.mod(s_m / pitch + hash01(seed, 83, inst, 3), 1.0)
    return picket, phase < share
