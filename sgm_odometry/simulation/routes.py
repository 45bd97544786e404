"""Routes the simulated car drives: built-in ones and any KITTI pose file.

A :class:`Route` holds LiDAR poses ``T_world_lidar`` (N,4,4) at 10 Hz. The world frame is the LiDAR frame
of frame 0 for KITTI files (``inv(Tr) @ T_world_cam @ Tr``) and a z-up local frame for the built-in routes.
Camera-frame poses for the KITTI files are ``Tr @ T_world_lidar @ inv(Tr)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.errors import SimulationError
from sgm_odometry.geometry.se3 import se3_from_rt
from sgm_odometry.io.calib import Calib

# KITTI odometry seq 00 calibration (calib.txt of data_odometry_calib): Tr maps velodyne -> camera 0.
KITTI00_TR = np.array([
    [4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02],
    [-7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02],
    [9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01],
    [0.0, 0.0, 0.0, 1.0],
])
KITTI00_P = {
    "P0": np.array([[718.856, 0.0, 607.1928, 0.0], [0.0, 718.856, 185.2157, 0.0], [0.0, 0.0, 1.0, 0.0]]),
    "P1": np.array([[718.856, 0.0, 607.1928, -386.1448], [0.0, 718.856, 185.2157, 0.0], [0.0, 0.0, 1.0, 0.0]]),
    "P2": np.array([[718.856, 0.0, 607.1928, 45.38225], [0.0, 718.856, 185.2157, -0.1130887],
                    [0.0, 0.0, 1.0, 0.003779761]]),
    "P3": np.array([[718.856, 0.0, 607.1928, -337.2877], [0.0, 718.856, 185.2157, 2.369057],
                    [0.0, 0.0, 1.0, 0.004915215]]),
}


def kitti00_calib() -> Calib:
    """The KITTI seq-00 calibration (P0..P3 and Tr), written into simulated sequences."""
    return Calib(T_cam_lidar=KITTI00_TR.copy(), projections={k: v.copy() for k, v in KITTI00_P.items()})


FRAME_DT_S = 0.1  # KITTI scans at 10 Hz

# Built-in street layouts: waypoints of street centrelines [m] (z-up local frame). The car drives 1.75 m to
# the right of the centreline, so opposite-direction passes are one lane (3.5 m) apart.
#   demo: a 280 m x 180 m block driven counter-clockwise (920 m), then east again along its south street (same
#   direction revisit), north through a middle street, and clockwise round the east half of the block back to
#   the start (opposite-direction revisits of the east, south and part of the north street). Closed, ~1.84 km.
_LAYOUTS: dict[str, tuple[list[tuple[float, float]], float]] = {
    "demo": ([(0, 0), (280, 0), (280, 180), (0, 180), (0, 0), (140, 0), (140, 180), (280, 180), (280, 0),
              (0, 0)], 8.0),
    "test": ([(0, 0), (40, 0), (70, 12)], 8.0),
}

BUILTIN_ROUTES = ("demo", "test")


@dataclass(frozen=True)
class Route:
    """A drive: ``T_world_lidar`` (N,4,4) float64 at 10 Hz, the calibration, and where it came from."""

    name: str
    T_world_lidar: NDArray[np.float64]
    calib: Calib

    def __len__(self) -> int:
        return int(self.T_world_lidar.shape[0])

    @property
    def timestamps_s(self) -> NDArray[np.float64]:
        """(N,) 10 Hz timestamps [s] from 0."""
        return np.arange(len(self)) * FRAME_DT_S

    def camera_poses(self) -> NDArray[np.float64]:
        """(N,4,4) ``T_world_cam`` in KITTI's convention (world = camera frame of frame 0 for KITTI files)."""
        return self.calib.camera_poses_from_lidar(self.T_world_lidar)


def _smooth_path(way: NDArray[np.float64], lateral_m: float, spacing_m: float = 0.5) -> NDArray[np.float64]:
    """Densify a waypoint polyline, offset it to the right by ``lateral_m`` and round its corners."""
    seg = np.diff(way, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    pts, nrm = [], []
    for a, d, length in zip(way[:-1], seg, seg_len):
        n = max(int(np.ceil(length / spacing_m)), 1)
        t = np.arange(n)[:, None] / n
        u = d / length
        pts.append(a + t * d)
        nrm.append(np.repeat(np.array([[u[1], -u[0]]]), n, axis=0))  # right-hand normal
    p = np.concatenate(pts + [way[-1:]])
    n_ = np.concatenate(nrm + [nrm[-1][-1:]])
    # round corners: moving average over ~14 m of path (Gaussian), edges padded by reflection
    sigma = 7.0 / spacing_m
    k = np.arange(-int(3 * sigma), int(3 * sigma) + 1)
    w = np.exp(-0.5 * (k / sigma) ** 2)
    w /= w.sum()
    pad = len(k) // 2
    pp = np.pad(p, ((pad, pad), (0, 0)), mode="edge")
    nn = np.pad(n_, ((pad, pad), (0, 0)), mode="edge")
    ps = np.stack([np.convolve(pp[:, i], w, mode="valid") for i in range(2)], axis=1)
    ns = np.stack([np.convolve(nn[:, i], w, mode="valid") for i in range(2)], axis=1)
    ns /= np.maximum(np.linalg.norm(ns, axis=1, keepdims=True), 1e-9)
    return ps + lateral_m * ns


# Body motion of the built-in routes: white road excitation through a damped resonator (a car body on its
# suspension, ~0.9 Hz). Calibrated on KITTI's GT poses 00-10: there the constant-velocity model's rotation
# error per frame has median 0.046-0.091 deg about the pitch axis, 0.038-0.089 deg roll and 0.010-0.035 deg
# yaw; these settings give ~0.065 / 0.065 / 0.03 deg (``motion_statistics``; ``bench sim-realism`` prints
# both). Per-frame white noise of 0.15 deg (sessions 1-7) gave 0.25 deg: 3-4x KITTI's, which inflated
# KISS-ICP's adaptive threshold and ICP iterations on the demo route.
BODY_FREQUENCY_HZ = 0.9
BODY_DAMPING_RATIO = 0.25
BODY_PITCH_ROLL_STD_DEG = 0.2
BODY_YAW_STD_DEG = 0.075
BODY_SURGE_STD_M = 0.025  # along the path: KITTI's translation error per frame has median 6-12 mm, this ~9 mm


def body_oscillation(
    n: int, rng: np.random.Generator, std_deg: float, frequency_hz: float = BODY_FREQUENCY_HZ,
    damping_ratio: float = BODY_DAMPING_RATIO, dt_s: float = FRAME_DT_S,
) -> NDArray[np.float64]:
    """(n,) angle [rad] of a damped oscillator driven by white noise (AR(2) at ``dt_s``), standard deviation
    ``std_deg`` [deg] (the stationary one: the series starts settled)."""
    if n <= 0:
        return np.zeros(0)
    w = 2.0 * np.pi * frequency_hz
    r = np.exp(-damping_ratio * w * dt_s)
    a1, a2 = 2.0 * r * np.cos(w * np.sqrt(1.0 - damping_ratio**2) * dt_s), -r * r
    warm = 200  # frames to forget the zero start (r ** 200 ~ 1e-12)
    e = rng.standard_normal(n + warm)
    x = np.zeros(n + warm)
    for k in range(2, n + warm):
        x[k] = a1 * x[k - 1] + a2 * x[k - 2] + e[k]
    # stationary variance of the AR(2) process with unit innovations
    var = (1.0 - a2) / ((1.0 + a2) * ((1.0 - a2) ** 2 - a1**2))
    return np.deg2rad(std_deg) * x[warm:] / np.sqrt(var)


def builtin_route(name: str, seed: int = 0) -> Route:
    """A built-in route (``demo``: closed ~1.84 km with revisits; ``test``: ~75 m) as 10 Hz LiDAR poses."""
    if name not in _LAYOUTS:
        raise SimulationError(f"unknown route {name!r}; built-in routes: {', '.join(BUILTIN_ROUTES)} (or use --poses FILE)")
    way, speed = _LAYOUTS[name]
    path = _smooth_path(np.asarray(way, dtype=np.float64), lateral_m=1.75)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
    rng = np.random.default_rng([seed, 11])
    # speed varies smoothly around the nominal one (7-9 m/s), slower in curves
    n_est = int(s[-1] / (speed * FRAME_DT_S)) + 2
    heading = np.unwrap(np.arctan2(np.gradient(path[:, 1]), np.gradient(path[:, 0])))
    curv = np.abs(np.gradient(heading, s, edge_order=1))
    phase = rng.uniform(0, 2 * np.pi)
    t_s, pos = [0.0], [0.0]
    while pos[-1] < s[-1] and len(pos) < 4 * n_est:
        c = float(np.interp(pos[-1], s, curv))
        v = speed * (1.0 + 0.12 * np.sin(0.07 * t_s[-1] * 2 * np.pi / 10 + phase)) / (1.0 + 8.0 * c)
        pos.append(pos[-1] + max(v, 2.0) * FRAME_DT_S)
        t_s.append(t_s[-1] + FRAME_DT_S)
    sf = np.asarray(pos[:-1] if pos[-1] > s[-1] else pos)
    # throttle and brake: the car runs a little ahead of and behind the smooth speed profile
    sf = np.clip(sf + BODY_SURGE_STD_M * np.rad2deg(body_oscillation(len(sf), rng, 1.0)), 0, s[-1])
    x = np.interp(sf, s, path[:, 0])
    y = np.interp(sf, s, path[:, 1])
    yaw = np.interp(sf, s, heading)
    # gentle hills (a few metres over the route) and the body's motion on its suspension (pitch, roll) and
    # small steering corrections (yaw): smooth over frames, as a car's are
    z_ground = 2.0 * np.sin(x / 180.0 + 0.3) + 1.5 * np.cos(y / 140.0)
    slope = np.gradient(z_ground, sf, edge_order=1) if len(sf) > 2 else np.zeros_like(sf)
    pitch = -np.arctan(slope) + body_oscillation(len(sf), rng, BODY_PITCH_ROLL_STD_DEG)
    roll = body_oscillation(len(sf), rng, BODY_PITCH_ROLL_STD_DEG)
    yaw = yaw + body_oscillation(len(sf), rng, BODY_YAW_STD_DEG)
    R = _rpy_to_matrix(roll, pitch, yaw)
    t = np.stack([x, y, z_ground + 1.73], axis=1)
    T = se3_from_rt(R, t)
    T0_inv = np.linalg.inv(T[0])  # world = LiDAR frame of frame 0, as with KITTI files
    T = T0_inv @ T
    return Route(name=name, T_world_lidar=T, calib=kitti00_calib())


def _rpy_to_matrix(roll: NDArray[np.float64], pitch: NDArray[np.float64], yaw: NDArray[np.float64]) -> NDArray[np.float64]:
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    R = np.empty(roll.shape + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def level_revisits(T_world_lidar: NDArray[np.float64], radius_m: float = 5.0, min_gap_m: float = 100.0,
                   smooth_weight: float = 300.0, mount_height_m: float = 1.73) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The poses with their heights corrected so that where the route passes the same place twice, both passes
    stand on the same ground; and the (N,) corrections [m].

    KITTI's GPS/INS poses drift in height between passes of one place: 09 ends 3.5 m above its start, 08 passes
    its first streets again 6.6 m off, 02 4.6 m, 00 1.7 m. The simulated world has one ground height per place
    (the road network interpolates the heights of the route's own poses), so on a later pass the road around the
    car stood up to metres above or below it: in held-out scan 09/1590, 70 000 road points within 4 m of the
    sensor at its own height. Here the height drift is spread along the route like a pose graph spreads a loop
    closure: minimise the mismatch of ground heights between frames of different passes that are closer than
    ``radius_m`` in the plane (more than ``min_gap_m`` apart along the route, the other pass's height taken along
    its own slope) plus ``smooth_weight`` times the squared slope of the correction integrated along the route
    (so it spreads over the kilometres between the passes, not over a few frames); the first frame anchors it.
    A route without revisits comes back unchanged. Rotations are kept: on KITTI 00-10 the correction changes by
    at most 3.5 cm per frame (about a metre of route), except over the first 100 frames of 08 (up to 14 cm),
    whose poses climb 7.5 m over 12.8 m.

    Args:
        T_world_lidar: (N, 4, 4) poses, z up.
        radius_m: planar distance [m] under which two frames of different passes see the same ground.
        min_gap_m: frames closer than this along the route [m] are one pass (a stop at a light is not a revisit).
        smooth_weight: weight of the correction's squared slope [per m of route] against the squared height
            mismatches [m^2] of the pairs.
        mount_height_m: sensor height above the ground [m].
    """
    from scipy.sparse import coo_matrix, vstack
    from scipy.sparse.linalg import spsolve
    from scipy.spatial import cKDTree

    n = T_world_lidar.shape[0]
    ground = T_world_lidar[:, :3, 3] - mount_height_m * T_world_lidar[:, :3, 2]
    none = (T_world_lidar.copy(), np.zeros(n))
    ds = np.linalg.norm(np.diff(ground[:, :2], axis=0), axis=1)
    s_m = np.concatenate([[0.0], np.cumsum(ds)])
    pairs = cKDTree(ground[:, :2]).query_pairs(radius_m, output_type="ndarray") if n > 1 else np.zeros((0, 2), int)
    if pairs.size:
        pairs = pairs[np.abs(s_m[pairs[:, 1]] - s_m[pairs[:, 0]]) > min_gap_m]  # another pass, not a stop
    if pairs.size == 0:
        return none
    i, j = pairs[:, 0], pairs[:, 1]
    # the other pass's ground at frame i's place: frame j's height plus its slope times the along-track offset
    nxt, prv = np.minimum(j + 1, n - 1), np.maximum(j - 1, 0)
    step = ground[nxt] - ground[prv]
    run = np.linalg.norm(step[:, :2], axis=1)
    slope = np.where(run > 0.05, step[:, 2] / np.maximum(run, 0.05), 0.0)
    along = np.einsum("kd,kd->k", ground[i, :2] - ground[j, :2], step[:, :2]) / np.maximum(run, 0.05)
    target = ground[j, 2] + slope * along - ground[i, 2]  # c_i - c_j should be this
    m = len(i)
    pair_a = coo_matrix((np.tile([1.0, -1.0], m), (np.repeat(np.arange(m), 2), np.c_[i, j].ravel())), shape=(m, n))
    # the correction's slope [m per m of route], weighted by each step's length (a stop adds nothing)
    k = np.arange(n - 1)
    w = np.sqrt(smooth_weight / np.maximum(ds, 0.05))
    smooth = coo_matrix((np.c_[-w, w].ravel(), (np.repeat(k, 2), np.c_[k, k + 1].ravel())), shape=(n - 1, n))
    anchor = coo_matrix(([1.0], ([0], [0])), shape=(1, n))
    a = vstack([pair_a, smooth, anchor]).tocsc()
    b = np.concatenate([target, np.zeros(n - 1), [0.0]])
    c = spsolve((a.T @ a).tocsc(), a.T @ b)
    out = T_world_lidar.copy()
    out[:, 2, 3] += c
    return out, c


def route_from_pose_file(path: Path | str, calib: Calib | None = None, level: bool = True) -> Route:
    """A route following a KITTI pose file (camera-frame ``T_world_cam``, 12 columns, one line per frame).

    ``calib`` gives Tr (default: KITTI seq 00's). With ``level`` the heights are corrected where the route
    passes one place twice (:func:`level_revisits`; the simulated scans' poses are then these, not the file's).
    Raises PoseFileError for malformed files.
    """
    from sgm_odometry.io.poses import read_kitti_poses

    path = Path(path)
    if path.is_dir():
        raise SimulationError(f"{path}: is a directory; --poses expects a KITTI pose file (12 numbers per line)")
    traj = read_kitti_poses(path, frame="camera")
    if traj.metadata.get("format") != "kitti12":
        raise SimulationError(f"{path}: 13-column pose files (with frame gaps) cannot be driven; use a 12-column file")
    calib = calib or kitti00_calib()
    T = calib.lidar_poses_from_camera(traj.poses)
    if level:
        T = level_revisits(T)[0]
    return Route(name=path.stem, T_world_lidar=T, calib=calib)


def truncate(route: Route, n_frames: int) -> Route:
    """The first ``n_frames`` frames of ``route``; SimulationError when n_frames <= 0 or too large."""
    if n_frames <= 0:
        raise SimulationError(f"frames must be positive, got {n_frames}")
    if n_frames > len(route):
        raise SimulationError(f"route {route.name!r} has {len(route)} frames; asked for {n_frames}")
    return Route(name=route.name, T_world_lidar=route.T_world_lidar[:n_frames], calib=route.calib)
