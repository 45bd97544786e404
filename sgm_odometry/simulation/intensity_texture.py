"""Intensity texture: how much a material's intensity readings vary over its surface and from return to return.

A material in the simulator has one reflectivity (``world.REFLECTIVITY``, jittered +-15 % per object). Real
HDL-64E intensities of one class spread much wider. On the 9 labelled SemanticKITTI frames, clustered into
single facades and hedges (DBSCAN 0.5 m), one building's intensities span q10/q50/q90 = 0.31/0.41/0.58
(simulated: 0.28/0.38/0.46 over all buildings) with a right skew, and the medians of its 1 m patches differ by a
standard deviation of 0.04-0.11. Ground classes spread less (sidewalk 0.19/0.31/0.38).

A network trained on the narrow simulated bands learns "building = intensity 0.38 +- 0.05", and on real scans
it calls most bright or dark facade points something else: on the real frames, the shipped v6 segmenter scores
building IoU 0.46 with the real intensities and 0.79 with every intensity replaced by one constant.

Two multiplicative factors widen the bands, each log-normal with median 1 (the class medians stay):

- per-return speckle (``SPECKLE_LOG_SIGMA``): surface roughness and the receiver's noise;
- per-patch texture (``PATCH_LOG_SIGMA``): a value hashed from the 1 m cell of the hit in world coordinates,
  fixed over time, so one facade shows brighter and darker panels in every scan.

``INTENSITY_GAIN`` calibrates the class medians of the intensity reading (not the reflectivity used for
detection): grazing ground reads darker through the incidence term, and simulated road, sidewalk, terrain and
fence medians were 15-25 % below the real ones (road 0.22 vs 0.25-0.29, terrain 0.28 vs 0.34), which made
terrain much darker than vegetation in the simulator but not on real scans.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.simulation.world import (
    BUILDING, CAR, FENCE, OTHER_GROUND, OTHER_STRUCTURE, PARKING, PERSON, POLE, ROAD, SIDEWALK, SIGN, TERRAIN, TRUCK,
    TRUNK, VEGETATION, class_lut, hash01,
)

#: log-normal sigma of the per-return factor, per raw semantic id (0.15 for other ids)
SPECKLE_LOG_SIGMA: dict[int, float] = {
    ROAD: 0.12, PARKING: 0.12, SIDEWALK: 0.12, OTHER_GROUND: 0.12, TERRAIN: 0.22, BUILDING: 0.25, FENCE: 0.25,
    OTHER_STRUCTURE: 0.25, VEGETATION: 0.22, TRUNK: 0.25, POLE: 0.25, SIGN: 0.08, CAR: 0.2, TRUCK: 0.2, PERSON: 0.2,
}
#: log-normal sigma of the per-1 m-patch factor, per raw semantic id (0.08 for other ids)
PATCH_LOG_SIGMA: dict[int, float] = {
    ROAD: 0.06, PARKING: 0.06, SIDEWALK: 0.06, OTHER_GROUND: 0.06, TERRAIN: 0.12, BUILDING: 0.15, FENCE: 0.15,
    OTHER_STRUCTURE: 0.15, VEGETATION: 0.10, TRUNK: 0.10, POLE: 0.10, SIGN: 0.03,
}
#: multiplier of the intensity reading per raw semantic id (1 for other ids)
INTENSITY_GAIN: dict[int, float] = {
    ROAD: 1.25, PARKING: 1.15, SIDEWALK: 1.15, OTHER_GROUND: 1.15, TERRAIN: 1.13,
}
PATCH_SIZE_M = 1.0
_HASH_LAYER = 90


@functools.cache
def _luts() -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
    """Speckle sigma, patch sigma and gain per raw semantic id (65536,) each."""
    return class_lut(SPECKLE_LOG_SIGMA, 0.15), class_lut(PATCH_LOG_SIGMA, 0.08), class_lut(INTENSITY_GAIN, 1.0)


def intensity_gain(semantic_raw: NDArray[np.uint16], points_world_m: NDArray[np.float64], seed: int,
                   rng: np.random.Generator) -> NDArray[np.float32]:
    """(N,) multipliers of the intensity reading of N returns: class gain x patch texture x speckle.

    Args:
        semantic_raw: (N,) raw SemanticKITTI ids of the hit surfaces.
        points_world_m: (N, 3) hit points in the world frame [m] (the patch texture is fixed in the world).
        seed: world seed (the texture differs per world).
        rng: the frame's generator (speckle differs per return and frame).
    """
    n = semantic_raw.shape[0]
    if n == 0:
        return np.ones(0, dtype=np.float32)
    cell = np.floor(points_world_m / PATCH_SIZE_M).astype(np.int64)
    u = hash01(seed, _HASH_LAYER, semantic_raw, cell[:, 0], cell[:, 1], cell[:, 2])
    patch = (u - 0.5) * np.sqrt(12.0)  # unit variance
    speckle_sigma, patch_sigma, gain = _luts()
    log_gain = patch_sigma[semantic_raw] * patch + speckle_sigma[semantic_raw] * rng.standard_normal(n)
    return (gain[semantic_raw] * np.exp(log_gain)).astype(np.float32)
