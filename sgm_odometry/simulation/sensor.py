"""Velodyne HDL-64E model: beam table, ray directions, ego-vehicle mask, range noise, dropouts, intensity.

Frames: rays are generated in the LiDAR frame (x forward, y left, z up, origin at the optical centre, 1.73 m
above the road) and moved into the world frame with ``T_world_lidar``.

The 64 beam elevations are the per-ring medians measured on real SemanticKITTI scans (seq 00 frames 0, 52,
4501 and seq 07 frame 0): +2.71 deg to -23.69 deg, about 0.34 deg apart in the upper block and 0.50 deg in
the lower one, with the alternating spacing of the real sensor. Scans are stored ring by ring (ring 0 = top),
each ring in increasing azimuth from 0 deg (forward), wrapping at 180 deg, like the KITTI ``.bin`` files.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

# per-ring median elevation [deg] measured on real KITTI HDL-64E scans, ring 0 = top
HDL64E_ELEVATIONS_DEG: tuple[float, ...] = (
    2.71, 2.35, 2.07, 1.63, 1.36, 0.95, 0.68, 0.32, -0.02, -0.43, -0.72, -1.06, -1.43, -1.76, -2.06, -2.41,
    -2.70, -3.09, -3.35, -3.76, -4.05, -4.42, -4.74, -5.07, -5.45, -5.78, -6.09, -6.36, -6.74, -7.10, -7.34,
    -7.72, -8.35, -8.86, -9.32, -9.71, -10.18, -10.79, -11.28, -11.71, -12.17, -12.59, -13.12, -13.64,
    -14.21, -14.64, -15.14, -15.51, -16.13, -16.66, -17.22, -17.67, -18.17, -18.59, -19.03, -19.59, -20.09,
    -20.73, -21.21, -21.62, -22.05, -22.69, -23.16, -23.69,
)


GLASS_RETURN_PROB = 0.35
#: see-through fences (wire mesh, railings): the share of rays that return from each face of the fence box,
#: the rest pass; with front and back face 1 - 0.5^2 = 75 % of the rays return from the fence (slatted fences with
#: ``picket_fences``: their slat pattern decides instead, ``fences.picket_returns``)
MESH_FENCE_RETURN_PROB = 0.5


@dataclass(frozen=True)
class HDL64E:
    """Sensor parameters (units in the names).

    Attributes:
        elevations_deg: (64,) beam elevations, ring 0 first (top).
        azimuth_step_deg: horizontal resolution (KITTI: 0.179 deg, 2011 columns).
        mount_height_m: height of the optical centre above the road.
        max_range_m: hard range limit.
        range_noise_sigma_m: Gaussian range noise.
        dropout_prob: probability that a return is lost at random (independent per ray).
        detection_range_m: range at which a surface of reflectivity 0.3 hit head-on is detected with
            probability 0.5 (detection falls with reflectivity * cos(incidence) / range^2).
        beam_jitter_deg: per-ray elevation jitter (the real rings are not perfectly flat).
        ego_mask: (sector_lo_deg, sector_hi_deg, max_elevation_deg) rows: rays inside the azimuth sector with
            an elevation below the bound hit the ego vehicle and return nothing (measured on real scans:
            the hood, the rear and a mast on the right side).
    """

    elevations_deg: tuple[float, ...] = HDL64E_ELEVATIONS_DEG
    azimuth_step_deg: float = 0.179
    mount_height_m: float = 1.73
    max_range_m: float = 120.0
    range_noise_sigma_m: float = 0.007
    dropout_prob: float = 0.005
    detection_range_m: float = 62.0
    beam_jitter_deg: float = 0.02
    ego_mask: tuple[tuple[float, float, float], ...] = field(
        default_factory=lambda: (
            (-180.0, -152.0, -17.9),
            (152.0, 180.0, -17.9),
            (-82.0, -62.0, -18.9),
            (-18.0, 18.0, -22.4),
            (-40.0, -30.0, -22.4),
        )
    )

    @property
    def n_rings(self) -> int:
        return len(self.elevations_deg)

    @property
    def n_columns(self) -> int:
        return int(round(360.0 / self.azimuth_step_deg))

    @property
    def n_rays(self) -> int:
        return self.n_rings * self.n_columns


def ray_grid(sensor: HDL64E) -> tuple[NDArray[np.float32], NDArray[np.bool_], NDArray[np.int16]]:
    """Unit ray directions of one sweep in the LiDAR frame, in storage order (ring-major).

    Returns:
        dirs: (R, 3) float32 unit directions, R = n_rings * n_columns.
        ego_blocked: (R,) bool, rays that hit the ego vehicle (never return).
        ring: (R,) int16 ring index per ray (0 = top).
    """
    el = np.deg2rad(np.asarray(sensor.elevations_deg, dtype=np.float64))[:, None]
    az_deg = np.arange(sensor.n_columns, dtype=np.float64) * (360.0 / sensor.n_columns)
    az_deg = np.where(az_deg >= 180.0, az_deg - 360.0, az_deg)[None, :]
    az = np.deg2rad(az_deg)
    dirs = np.stack(
        np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) + 0 * az), axis=-1
    ).reshape(-1, 3)
    el_deg = np.broadcast_to(np.asarray(sensor.elevations_deg)[:, None], (sensor.n_rings, sensor.n_columns))
    azb = np.broadcast_to(az_deg, el_deg.shape)
    blocked = np.zeros(el_deg.shape, dtype=bool)
    for lo, hi, max_el in sensor.ego_mask:
        blocked |= (azb >= lo) & (azb <= hi) & (el_deg < max_el)
    ring = np.broadcast_to(np.arange(sensor.n_rings, dtype=np.int16)[:, None], el_deg.shape)
    return dirs.astype(np.float32), blocked.reshape(-1), ring.reshape(-1).copy()


def jitter_directions(dirs: NDArray[np.float32], sigma_deg: float, rng: np.random.Generator) -> NDArray[np.float32]:
    """Perturb (R,3) unit directions by a small random elevation change (sigma in degrees)."""
    if sigma_deg <= 0:
        return dirs
    # first order in the (tiny) angle: z += d_el * cos(el); the length changes by O(d_el^2) only
    d_el = rng.standard_normal(dirs.shape[0], dtype=np.float32) * np.float32(np.deg2rad(sigma_deg))
    out = dirs.copy()
    out[:, 2] += d_el * np.sqrt(np.maximum(0.0, 1.0 - dirs[:, 2] ** 2))
    return out


def received_power(range_m: NDArray[np.float32], reflectivity: NDArray[np.float32], cos_incidence: NDArray[np.float32],
                   sensor: HDL64E, incidence_exponent: float = 0.25, min_cos: float = 0.3) -> NDArray[np.float32]:
    """(N,) received power of hits, 1 = reflectivity 0.3 head-on at ``detection_range_m``.

    Power ~ |reflectivity| * max(cos(incidence), min_cos)^incidence_exponent / range^2. For detection incidence
    matters little (the defaults: real KITTI asphalt returns at 2 deg grazing out to ~45 m); the intensity
    reading falls like a Lambertian surface's (exponent 1, no floor), see :func:`intensity_from_reflectivity`.
    """
    reflectivity = np.abs(reflectivity)
    power = (np.maximum(reflectivity, 0.02) / 0.3) * np.clip(cos_incidence, min_cos, 1.0) ** incidence_exponent
    return (power * (sensor.detection_range_m / np.maximum(range_m, 0.1)) ** 2).astype(np.float32)


def detection_mask(
    range_m: NDArray[np.float32],
    reflectivity: NDArray[np.float32],
    cos_incidence: NDArray[np.float32],
    sensor: HDL64E,
    rng: np.random.Generator,
) -> NDArray[np.bool_]:
    """Which hits return a point: random dropouts plus a soft detection threshold on received power.

    Received power (:func:`received_power`) is normalised so that reflectivity 0.3 head-on at
    ``detection_range_m`` is detected half of the time. Negative reflectivity marks glass (car
    windows), which returns only with probability GLASS_RETURN_PROB. All inputs (N,); returns (N,) bool.
    """
    glass = reflectivity < 0
    power = received_power(range_m, reflectivity, cos_incidence, sensor)
    p_detect = 1.0 / (1.0 + np.exp(-(np.log(power)) / 0.2))
    u = rng.random(range_m.shape[0], dtype=np.float32)
    p_detect = np.where(glass, p_detect * GLASS_RETURN_PROB, p_detect)
    keep = u < p_detect * (1.0 - sensor.dropout_prob)
    return keep & (range_m <= sensor.max_range_m) & (range_m > 0.9)


def intensity_from_reflectivity(
    reflectivity: NDArray[np.float32], cos_incidence: NDArray[np.float32], rng: np.random.Generator,
    dark_prob: NDArray[np.float32] | None = None, power: NDArray[np.float32] | None = None, floor_power: float = 0.0,
    noise_sigma: float = 0.05, dark_u: NDArray[np.float32] | None = None, floor_u: NDArray[np.float32] | None = None,
) -> NDArray[np.float32]:
    """KITTI-like intensity in [0, 1], quantised to 0.01: material reflectivity, mild incidence falloff, noise.

    Real HDL-64E returns often read intensity 0 although they are detected (on the labelled SemanticKITTI
    frames: 54 % of car points, ~20 % of trunk and pole points, ~5 % of building and road points close by,
    ~80 % of the road beyond 30 m). Two causes are modelled:

    - ``dark_prob`` (N,): per-hit probability of a dark return (specular car paint, dark bark and metal); the
      material's reflectivity is that of its other returns;
    - ``power`` (N,) with ``floor_power`` > 0: weak returns read 0 with probability
      ``1 / (1 + (power / floor_power)^4)`` (Lambertian received power, ``received_power(...,
      incidence_exponent=1, min_cos=0)``, below the intensity floor: far, grazing road).

    ``noise_sigma`` is the sigma of the additive noise of a reading. ``dark_u`` (N,), uniform in [0, 1): the
    numbers a dark return is drawn with (a return is dark where ``dark_u < dark_prob``; default: one per return
    from ``rng``), so that dark returns can come in patches; ``floor_u`` (N,) the same for the intensity floor.
    """
    n = reflectivity.shape[0]
    reflectivity = np.abs(reflectivity)
    dark = np.zeros(n, dtype=bool)
    if dark_prob is not None:
        dp = np.clip(np.asarray(dark_prob, dtype=np.float32), 0.0, 0.95)
        u = rng.random(n, dtype=np.float32) if dark_u is None else np.asarray(dark_u, dtype=np.float32)
        dark = u < dp
    noise = rng.standard_normal(n, dtype=np.float32) * np.float32(noise_sigma)
    val = reflectivity * (np.float32(0.85) + np.float32(0.25) * np.clip(cos_incidence, 0.0, 1.0)) + noise
    if power is not None and floor_power > 0:
        ratio = np.maximum(np.asarray(power, dtype=np.float32), np.float32(1e-6)) / np.float32(floor_power)
        uf = rng.random(n, dtype=np.float32) if floor_u is None else np.asarray(floor_u, dtype=np.float32)
        dark |= uf < np.float32(1.0) / (np.float32(1.0) + ratio ** 4)
    val[dark] = 0.0
    return np.round(np.clip(val, 0.0, 0.99), 2).astype(np.float32)


#: correlation of the foliage depth between consecutive firings of one laser (its share is SimSettings'
#: ``foliage_run_share``): real vegetation reads 3.8 cm of range relief along a ring and 8.5 cm across rings
FOLIAGE_RUN_STEP_CORR = 0.95


def foliage_depth(n: int, mean_m: float, rng: np.random.Generator) -> NDArray[np.float32]:
    """(n,) extra range [m] of returns from foliage: rays enter a crown or hedge before a leaf returns them.

    Exponential with mean ``mean_m`` (a homogeneous leaf volume), so vegetation is rough at the centimetre
    scale like real vegetation (local plane residual of real SemanticKITTI vegetation ~2x that of walls).
    """
    if mean_m <= 0 or n == 0:
        return np.zeros(n, dtype=np.float32)
    return rng.exponential(mean_m, n).astype(np.float32)


def foliage_depth_from_normal(z: NDArray[np.floating], mean_m: float) -> NDArray[np.float32]:
    """(N,) exponential foliage depth [m] of mean ``mean_m`` from (N,) unit normal draws ``z`` (through the normal
    CDF): correlated draws give correlated depths, each still exponential."""
    from scipy.special import ndtr

    u = np.minimum(ndtr(np.asarray(z, dtype=np.float64)), 1.0 - 1e-9)
    return (-float(mean_m) * np.log1p(-u)).astype(np.float32)
