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

With ``smooth=True`` (``simulation.smooth_intensity_texture``, session 15) the patch texture is a smooth field
fixed in the world (3-D value noise, :func:`smooth_field`, at a scale per class) instead of 1 m cells, and most of
the spread sits in it rather than in the per-return speckle (``SMOOTH_LOG_SIGMA``, ``SMOOTH_SCALE_M``,
``SMOOTH_SPECKLE_LOG_SIGMA``). Real intensities vary smoothly along a ring inside one surface: the log intensity of
neighbouring pixels along a ring correlates 0.74 / 0.70 / 0.68 / 0.68 on road / sidewalk / building / car (bench
sim-realism), and after each row's mean is taken out the correlation of road and facade pixels 8 columns
(2.8 deg) apart is still 0.37 / 0.45. The session-14 simulator, whose spread was per return, read 0.16 / 0.21 /
0.27 / 0.54 and 0.03 / 0.05; the smooth model reads 0.74 / 0.70 / 0.69 / 0.64 (12 demo scans). Rough surfaces
(vegetation, terrain, fences) keep most of their spread per return, as on real scans (0.33-0.42 along a ring).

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
    TRUNK, VEGETATION, class_lut, hash01, hash_start,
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

#: smooth model: log-normal sigma of the world-fixed field, per raw semantic id (0.12 for other ids)
SMOOTH_LOG_SIGMA: dict[int, float] = {
    ROAD: 0.22, PARKING: 0.22, SIDEWALK: 0.10, OTHER_GROUND: 0.10, TERRAIN: 0.08, BUILDING: 0.25, FENCE: 0.14,
    OTHER_STRUCTURE: 0.18, VEGETATION: 0.16, TRUNK: 0.2, POLE: 0.12, SIGN: 0.03, CAR: 0.62, TRUCK: 0.4, PERSON: 0.1,
}
#: smooth model: correlation length of the field [m], per raw semantic id (0.5 m for other ids)
SMOOTH_SCALE_M: dict[int, float] = {
    ROAD: 1.5, PARKING: 1.5, SIDEWALK: 1.2, OTHER_GROUND: 1.2, TERRAIN: 1.0, BUILDING: 4.0, FENCE: 3.0,
    OTHER_STRUCTURE: 2.0, VEGETATION: 2.5, TRUNK: 1.0, POLE: 0.5, CAR: 0.2, TRUCK: 0.3, PERSON: 0.3,
}
#: smooth model: log-normal sigma of the per-return factor, per raw semantic id (0.12 for other ids)
SMOOTH_SPECKLE_LOG_SIGMA: dict[int, float] = {
    ROAD: 0.22, PARKING: 0.22, SIDEWALK: 0.16, OTHER_GROUND: 0.16, TERRAIN: 0.26, BUILDING: 0.17, FENCE: 0.24,
    OTHER_STRUCTURE: 0.18, VEGETATION: 0.24, TRUNK: 0.18, POLE: 0.2, SIGN: 0.05, CAR: 0.14, TRUCK: 0.15, PERSON: 0.15,
}
#: smooth model: sigma of the additive noise of a reading (the session-14 model: 0.05)
SMOOTH_READING_NOISE = 0.02
#: standard deviation of :func:`smooth_field` before normalisation (two octaves of trilinear value noise with
#: smoothstep weights over uniform lattice values of unit variance; measured on 10^6 random points)
_FIELD_SD = 0.6403
_SMOOTH_LAYER = 91
#: lattice step of a laser's gain drift over a sweep [deg] (real facades: the along-ring correlation of the log
#: intensity, less each row's mean, falls from 0.65 at 0.35 deg to 0.45 at 2.8 deg)
LASER_DRIFT_STEP_DEG = 4.0
#: correlation length [m] and field share of the clustered dark returns (``simulation.dark_return_patches``)
DARK_PATCH_SCALE_M = 1.5
DARK_PATCH_COHERENCE = 0.99
#: correlation of consecutive firings of one laser in its dark-return runs (``simulation.dark_return_runs``)
DARK_RUN_STEP_CORR = 0.98


@functools.cache
def _smooth_luts() -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
    """Field sigma, field scale [m] and speckle sigma of the smooth model per raw semantic id (65536,) each."""
    return (class_lut(SMOOTH_LOG_SIGMA, 0.12), class_lut(SMOOTH_SCALE_M, 0.5),
            class_lut(SMOOTH_SPECKLE_LOG_SIGMA, 0.12))


def _value_noise3(g: NDArray[np.float64], key: NDArray[np.integer], seed: int, layer: int) -> NDArray[np.float64]:
    """(N,) trilinear value noise with smoothstep weights over lattice values of unit variance and zero mean at
    (N, 3) lattice coordinates ``g``, one independent lattice per ``key`` (N,): ``hash01(seed, layer, key, ix, iy,
    iz)`` at the lattice points (compiled, ``_texture_kernel.value_noise3``)."""
    from sgm_odometry.simulation._texture_kernel import value_noise3

    return value_noise3(np.ascontiguousarray(g, dtype=np.float64), np.ascontiguousarray(key, dtype=np.int64),
                        hash_start(seed, layer))


def smooth_field(points_world_m: NDArray[np.float64], scale_m: NDArray[np.floating], key: NDArray[np.integer],
                 seed: int) -> NDArray[np.float64]:
    """(N,) a smooth random field of about unit variance fixed in the world: value noise at ``scale_m`` plus a
    weaker octave at a quarter of it, an independent field per ``key`` (a class id).

    Args:
        points_world_m: (N, 3) points in the world frame [m].
        scale_m: (N,) correlation length at each point [m].
        key: (N,) integer key of the field (points of another key see another field).
        seed: world seed.
    """
    g = points_world_m / np.asarray(scale_m, dtype=np.float64)[:, None]
    coarse = _value_noise3(g, key, seed, _SMOOTH_LAYER)
    fine = _value_noise3(g * 4.0 + 0.5, key, seed, _SMOOTH_LAYER + 1)
    return (0.85 * coarse + 0.5268 * fine) / _FIELD_SD  # weights: 0.85^2 + 0.5268^2 = 1


def clustered_uniform(semantic_raw: NDArray[np.uint16], points_world_m: NDArray[np.float64] | None, seed: int,
                      rng: np.random.Generator, scale_m: float = DARK_PATCH_SCALE_M,
                      coherence: float = DARK_PATCH_COHERENCE, layer: int = 0,
                      laser_run: NDArray[np.floating] | None = None, run_share: float = 0.0) -> NDArray[np.float32]:
    """(N,) numbers uniform in [0, 1) that are alike for returns close together on one surface: the normal CDF of
    ``coherence`` x a smooth world-fixed field (:func:`smooth_field`, ``scale_m``, one per class) plus
    ``sqrt(1 - coherence^2)`` x per-return noise. Thresholded at a class's dark-return probability they keep
    that share of dark returns but put them in patches, as on real car paint (P(0) 0.53, and 0.87 next to a 0).
    ``layer`` picks an independent set of fields (one per cause of dark returns). With ``coherence`` 0 there is no
    field and ``points_world_m`` (N, 3) may be None.

    ``laser_run`` (N,), unit normal per return (:func:`laser_run_normal`), takes ``run_share`` of the variance
    (the surface part the rest): dark returns then also come in runs along a laser's sweep.
    """
    from scipy.special import ndtr

    n = semantic_raw.shape[0]
    z = np.sqrt(1.0 - coherence ** 2) * rng.standard_normal(n)
    if coherence > 0:
        key = semantic_raw.astype(np.int64) + ((1 + layer) << 16)
        z = coherence * smooth_field(points_world_m, np.full(n, scale_m), key, seed) + z
    if laser_run is not None and run_share > 0:
        z = np.sqrt(1.0 - run_share) * z + np.sqrt(run_share) * np.asarray(laser_run, dtype=np.float64)
    return np.minimum(ndtr(z), np.nextafter(1.0, 0.0)).astype(np.float32)


def laser_run_normal(ring: NDArray[np.integer], column: NDArray[np.integer], n_rings: int, n_columns: int,
                     step_corr: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """(N,) a unit normal process per laser along its sweep, new in every frame: an AR(1) series over the firing
    columns with correlation ``step_corr`` between consecutive firings, read at each return's (ring, column).

    Real dark returns come in runs along a ring more than across rings on the same surface (building: P(0) 0.05,
    0.71 next to a 0 along the ring, 0.43 next to a 0 across; road 0.08 / 0.75 / 0.39): part of them belongs to
    the laser's firing sequence, not to the surface.

    Args:
        ring, column: (N,) laser and firing column of each return.
        n_rings, n_columns: the sensor's lasers and firings per sweep.
        step_corr: correlation of consecutive firings, in [0, 1).
        rng: the frame's generator.
    """
    from scipy.signal import lfilter

    a = float(step_corr)
    if not 0.0 <= a < 1.0:
        raise ValueError(f"step_corr must be in [0, 1), got {a}")
    white = rng.standard_normal((n_rings, n_columns))
    white[:, 0] /= np.sqrt(1.0 - a * a)  # the series starts in its stationary state
    series = lfilter([np.sqrt(1.0 - a * a)], [1.0, -a], white, axis=1)
    return series[np.asarray(ring, dtype=np.int64), np.asarray(column, dtype=np.int64)]


def laser_drift_gain(ring: NDArray[np.integer], azimuth_deg: NDArray[np.floating], n_rings: int, log_sigma: float,
                     rng: np.random.Generator, step_deg: float = LASER_DRIFT_STEP_DEG) -> NDArray[np.float32]:
    """(N,) each laser's slowly drifting gain over one sweep: per ring, a log-normal factor that varies smoothly
    with azimuth (value noise with a lattice every ``step_deg``, periodic over 360 deg), new in every frame.

    Real intensities of one facade correlate 0.68 between neighbours along a ring but 0.37 between neighbours
    across rings, 7 cm apart on the wall (bench sim-realism, int. corr along / across): part of the variation
    belongs to the laser, not to the surface. Row medians average it out, so the ring intensity step stays.

    Args:
        ring: (N,) laser index of each return (0 .. n_rings - 1).
        azimuth_deg: (N,) azimuth of each return [deg], any range.
        n_rings: number of lasers.
        log_sigma: log-normal sigma of the factor.
        rng: the frame's generator.
        step_deg: lattice step [deg].
    """
    k = max(int(round(360.0 / step_deg)), 2)
    lattice = rng.standard_normal((n_rings, k))
    g = np.mod(np.asarray(azimuth_deg, dtype=np.float64), 360.0) * (k / 360.0)
    i = np.floor(g).astype(np.int64)
    f = g - i
    f = f * f * (3.0 - 2.0 * f)
    ring = np.asarray(ring, dtype=np.int64)
    v = lattice[ring, i % k] * (1.0 - f) + lattice[ring, (i + 1) % k] * f
    v /= np.sqrt((1.0 - f) ** 2 + f ** 2)  # unit variance at every azimuth (the weights sum to 1, not their squares)
    return np.exp(log_sigma * v).astype(np.float32)


@functools.cache
def _luts() -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
    """Speckle sigma, patch sigma and gain per raw semantic id (65536,) each."""
    return class_lut(SPECKLE_LOG_SIGMA, 0.15), class_lut(PATCH_LOG_SIGMA, 0.08), class_lut(INTENSITY_GAIN, 1.0)


def intensity_gain(semantic_raw: NDArray[np.uint16], points_world_m: NDArray[np.float64], seed: int,
                   rng: np.random.Generator, smooth: bool = False) -> NDArray[np.float32]:
    """(N,) multipliers of the intensity reading of N returns: class gain x patch texture x speckle.

    Args:
        semantic_raw: (N,) raw SemanticKITTI ids of the hit surfaces.
        points_world_m: (N, 3) hit points in the world frame [m] (the patch texture is fixed in the world).
        seed: world seed (the texture differs per world).
        rng: the frame's generator (speckle differs per return and frame).
        smooth: the smooth model (a smooth field, little speckle) instead of 1 m cells and more speckle.
    """
    n = semantic_raw.shape[0]
    if n == 0:
        return np.ones(0, dtype=np.float32)
    if smooth:
        field_sigma, scale_m, speckle = _smooth_luts()
        field = smooth_field(points_world_m, scale_m[semantic_raw], semantic_raw, seed)
        log_gain = field_sigma[semantic_raw] * field + speckle[semantic_raw] * rng.standard_normal(n)
        return (_luts()[2][semantic_raw] * np.exp(log_gain)).astype(np.float32)
    cell = np.floor(points_world_m / PATCH_SIZE_M).astype(np.int64)
    u = hash01(seed, _HASH_LAYER, semantic_raw, cell[:, 0], cell[:, 1], cell[:, 2])
    patch = (u - 0.5) * np.sqrt(12.0)  # unit variance
    speckle_sigma, patch_sigma, gain = _luts()
    log_gain = patch_sigma[semantic_raw] * patch + speckle_sigma[semantic_raw] * rng.standard_normal(n)
    return (gain[semantic_raw] * np.exp(log_gain)).astype(np.float32)
