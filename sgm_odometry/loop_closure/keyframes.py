"""Keyframe selection and the keyframe database of loop closure.

A keyframe is taken when the odometry has moved at least ``keyframe_distance_m`` or turned at least
``keyframe_rotation_deg`` since the last keyframe (the first frame is always one). Each :class:`Keyframe`
keeps what loop verification needs, and nothing per frame in between, so memory grows with the number of
keyframes only:

* pose ``T_world_lidar`` at insertion (odometry estimate; the database also holds the current, possibly
  optimised pose of every keyframe, see :meth:`KeyframeDatabase.update_poses`),
* the :class:`~sgm_odometry.types.Instances` (optionally without their FPS points) and
  :class:`~sgm_odometry.types.InstanceGraph`, optional matcher features,
* the scan, voxel-downsampled (float32, ``scan_voxel_m``, cropped at ``scan_max_range_m``),
* the retrieval descriptor (:mod:`sgm_odometry.loop_closure.descriptor`).

Typical size on a real KITTI scan with the defaults (0.5 m voxels within 60 m, ~35 instances with 128 FPS
points): about 0.2 MB scan + 55 KB FPS points + 10 KB descriptors + a few KB instances/graph; see
:attr:`Keyframe.nbytes` and :meth:`KeyframeDatabase.nbytes` for the exact figure of a run.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.geometry.se3 import rotation_angle_rad, se3_inverse
from sgm_odometry.loop_closure.descriptor import DescriptorParams, GraphDescriptor, compute_descriptor
from sgm_odometry.types import InstanceGraph, Instances

log = logging.getLogger(__name__)

Array = NDArray[np.float64]


def _arrays_nbytes(obj: object) -> int:
    """Bytes of the numpy arrays held as attributes of a dataclass instance."""
    if obj is None:
        return 0
    total = 0
    for v in vars(obj).values():
        if isinstance(v, np.ndarray):
            total += int(v.nbytes)
    return total


def _crop(points: NDArray[np.floating], max_range_m: float | None) -> NDArray[np.float32]:
    """(P, 3) float32 finite points of (P, 3+) ``points`` within ``max_range_m`` of the sensor (None: all)."""
    xyz = np.asarray(points, dtype=np.float32)
    xyz = xyz.reshape(-1, xyz.shape[-1])[:, :3] if xyz.size else np.zeros((0, 3), dtype=np.float32)
    keep = np.isfinite(xyz).all(axis=1)
    if max_range_m is not None:
        keep &= np.einsum("ij,ij->i", xyz, xyz) <= max_range_m**2
    return np.ascontiguousarray(xyz[keep])


def downsample_scan(points: NDArray[np.floating], voxel_m: float, max_range_m: float | None = None) -> NDArray[np.float32]:
    """Voxel-grid downsampling: one point per occupied voxel (the first one, KISS-ICP's C++ voxelisation;
    voxels are ``floor(p / voxel_m)``).

    Args:
        points: (N, 3+) scan points [m] in the LiDAR frame (extra columns ignored).
        voxel_m: voxel edge [m] (> 0).
        max_range_m: points farther from the sensor are dropped first (None: keep all).

    Returns:
        (P, 3) float32 points [m] in the same frame (deterministic for a given input order).
    """
    from kiss_icp.pybind import kiss_icp_pybind

    if voxel_m <= 0:
        raise ValueError(f"voxel_m must be > 0, got {voxel_m}")
    xyz = np.asarray(_crop(points, max_range_m), dtype=np.float64)
    if xyz.shape[0] == 0:
        return np.zeros((0, 3), dtype=np.float32)
    out = kiss_icp_pybind._voxel_down_sample(kiss_icp_pybind._Vector3dVector(xyz), float(voxel_m))
    return np.asarray(out, dtype=np.float32).reshape(-1, 3)


@dataclass(frozen=True)
class Keyframe:
    """One keyframe (see the module docstring). M instances, P stored scan points.

    Attributes:
        frame_index: index of the frame in its sequence.
        T_world_lidar: (4, 4) float64 odometry pose of the LiDAR frame at insertion.
        instances: the scan's instances, centroids in this keyframe's LiDAR frame.
        graph: the instance graph, or None.
        scan_xyz_m: (P, 3) float32 voxel-downsampled scan [m], LiDAR frame.
        descriptor: global + local retrieval descriptors.
        matcher_features: optional (M, F) float32 per-instance matcher features (None when not stored).
        keyframe_id: position in the :class:`KeyframeDatabase` (-1 before insertion).
        timestamp_s: scan time [s] or None.
    """

    frame_index: int
    T_world_lidar: Array
    instances: Instances
    graph: InstanceGraph | None
    scan_xyz_m: NDArray[np.float32]
    descriptor: GraphDescriptor
    matcher_features: NDArray[np.float32] | None = None
    keyframe_id: int = -1
    timestamp_s: float | None = None

    @property
    def nbytes(self) -> int:
        """Bytes of array data this keyframe holds (scan, instances, graph, descriptors, features, pose)."""
        return (
            int(self.scan_xyz_m.nbytes)
            + _arrays_nbytes(self.instances)
            + _arrays_nbytes(self.graph)
            + self.descriptor.nbytes
            + (int(self.matcher_features.nbytes) if self.matcher_features is not None else 0)
            + int(np.asarray(self.T_world_lidar).nbytes)
        )


def make_keyframe(
    frame_index: int,
    T_world_lidar: Array,
    instances: Instances,
    scan_points: NDArray[np.floating],
    *,
    graph: InstanceGraph | None = None,
    matcher_features: NDArray[np.floating] | None = None,
    scan_voxel_m: float = 0.5,
    scan_max_range_m: float | None = 60.0,
    keep_fps_points: bool = True,
    descriptor_params: DescriptorParams | None = None,
    timestamp_s: float | None = None,
    scan_downsampled_m: NDArray[np.floating] | None = None,
) -> Keyframe:
    """Build a :class:`Keyframe`: downsample the scan, compute the descriptor, optionally drop FPS points.

    Args:
        frame_index: the frame's index in its sequence.
        T_world_lidar: (4, 4) odometry pose of the scan.
        instances: the scan's instances (LiDAR frame).
        scan_points: (N, 3+) raw scan points [m], LiDAR frame.
        graph: the instance graph (stored as given).
        matcher_features: (M, F) per-instance matcher features to store (float32), or None.
        scan_voxel_m, scan_max_range_m: downsampling of the stored scan.
        keep_fps_points: False stores the instances with (M, 0, 3) FPS points (saves M * K * 12 bytes; a
            matcher then needs ``matcher_features``).
        descriptor_params: descriptor parameters (defaults when None).
        scan_downsampled_m: (P, 3+) the scan already voxel-downsampled at ``scan_voxel_m`` [m], LiDAR frame
            (KISS-ICP's ``frame_downsample``, one point per voxel like :func:`downsample_scan`): stored,
            cropped at ``scan_max_range_m``, instead of downsampling ``scan_points`` again. None: downsample.
    """
    T = np.asarray(T_world_lidar, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_world_lidar must be (4,4), got {T.shape}")
    desc = compute_descriptor(instances, descriptor_params)
    inst = instances
    if not keep_fps_points:
        inst = replace(instances, fps_points_m=np.zeros((len(instances), 0, 3), dtype=np.float32))
    feats = None if matcher_features is None else np.ascontiguousarray(matcher_features, dtype=np.float32)
    if feats is not None and feats.shape[0] != len(instances):
        raise ValueError(f"matcher_features has {feats.shape[0]} rows for {len(instances)} instances")
    return Keyframe(
        frame_index=int(frame_index),
        T_world_lidar=T.copy(),
        instances=inst,
        graph=graph,
        scan_xyz_m=(
            downsample_scan(scan_points, scan_voxel_m, scan_max_range_m)
            if scan_downsampled_m is None
            else _crop(scan_downsampled_m, scan_max_range_m)
        ),
        descriptor=desc,
        matcher_features=feats,
        timestamp_s=timestamp_s,
    )


class KeyframeSelector:
    """Decides which frames become keyframes, by travelled distance and rotation since the last keyframe.

    Args:
        distance_m: a frame at least this far from the last keyframe (odometry positions) is a keyframe.
        rotation_deg: a frame rotated at least this much (geodesic angle) from the last keyframe is one.
        max_frame_gap: a frame at least this many frames after the last keyframe is one (0: no limit).
    """

    def __init__(self, distance_m: float, rotation_deg: float, max_frame_gap: int = 0) -> None:
        if distance_m <= 0 or rotation_deg <= 0 or max_frame_gap < 0:
            raise ValueError("distance_m and rotation_deg must be > 0, max_frame_gap >= 0")
        self.distance_m = float(distance_m)
        self.rotation_deg = float(rotation_deg)
        self.max_frame_gap = int(max_frame_gap)
        self._last_T: Array | None = None
        self._last_frame: int | None = None

    def reset(self) -> None:
        self._last_T = None
        self._last_frame = None

    @property
    def last_frame(self) -> int | None:
        return self._last_frame

    def is_keyframe(self, frame_index: int, T_world_lidar: Array) -> bool:
        """Whether the frame with odometry pose ``T_world_lidar`` should be a keyframe (does not record it)."""
        if self._last_T is None or self._last_frame is None:
            return True
        delta = se3_inverse(self._last_T) @ np.asarray(T_world_lidar, dtype=np.float64)
        if np.linalg.norm(delta[:3, 3]) >= self.distance_m:
            return True
        if np.degrees(float(rotation_angle_rad(delta[:3, :3]))) >= self.rotation_deg:
            return True
        return self.max_frame_gap > 0 and frame_index - self._last_frame >= self.max_frame_gap

    def mark(self, frame_index: int, T_world_lidar: Array) -> None:
        """Record that the frame became a keyframe."""
        self._last_T = np.asarray(T_world_lidar, dtype=np.float64).copy()
        self._last_frame = int(frame_index)

    def update(self, frame_index: int, T_world_lidar: Array, force: bool = False) -> bool:
        """:meth:`is_keyframe` (or ``force``: a keyframe anyway, e.g. a run's last frame), and :meth:`mark` when
        it is one. Returns the decision."""
        take = force or self.is_keyframe(frame_index, T_world_lidar)
        if take:
            self.mark(frame_index, T_world_lidar)
        return take


class KeyframeDatabase:
    """All keyframes of a run, with their global descriptors stacked for retrieval by one matrix product.

    Memory: the sum of :attr:`Keyframe.nbytes` plus 4 * D bytes (descriptor matrix) and 144 bytes (current
    pose, frame index, path length) per keyframe; nothing else grows with the sequence.
    """

    def __init__(self) -> None:
        self._keyframes: list[Keyframe] = []
        self._desc = np.zeros((0, 0), dtype=np.float32)
        self._poses = np.zeros((0, 4, 4))
        self._frames = np.zeros(0, dtype=np.int64)
        self._path = np.zeros(0)
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, keyframe_id: int) -> Keyframe:
        return self._keyframes[keyframe_id]

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(self._keyframes)

    def _grow(self, dim: int) -> None:
        cap = max(16, 2 * self._desc.shape[0])
        desc = np.zeros((cap, dim), dtype=np.float32)
        poses = np.tile(np.eye(4), (cap, 1, 1))
        frames = np.full(cap, -1, dtype=np.int64)
        path = np.zeros(cap)
        if self._n:
            desc[: self._n] = self._desc[: self._n]
            poses[: self._n] = self._poses[: self._n]
            frames[: self._n] = self._frames[: self._n]
            path[: self._n] = self._path[: self._n]
        self._desc, self._poses, self._frames, self._path = desc, poses, frames, path

    def add(self, keyframe: Keyframe) -> Keyframe:
        """Insert a keyframe; returns it with its ``keyframe_id`` set. Frame indices must increase."""
        dim = int(keyframe.descriptor.global_vec.shape[0])
        if self._n and dim != self._desc.shape[1]:
            raise ValueError(f"descriptor dimension {dim} differs from the database's {self._desc.shape[1]}")
        if self._n and keyframe.frame_index <= self._frames[self._n - 1]:
            raise ValueError(
                f"keyframe frame_index {keyframe.frame_index} is not after the last one {self._frames[self._n - 1]}"
            )
        if self._n == self._desc.shape[0]:
            self._grow(dim)
        kf = replace(keyframe, keyframe_id=self._n)
        self._keyframes.append(kf)
        self._desc[self._n] = kf.descriptor.global_vec
        self._poses[self._n] = kf.T_world_lidar
        self._frames[self._n] = kf.frame_index
        self._path[self._n] = self.path_length_to(kf.T_world_lidar)
        self._n += 1
        return kf

    @property
    def descriptors(self) -> NDArray[np.float32]:
        """(N, D) float32 global descriptors (a view)."""
        return self._desc[: self._n]

    @property
    def frame_indices(self) -> NDArray[np.int64]:
        """(N,) frame index of each keyframe (a view)."""
        return self._frames[: self._n]

    @property
    def poses(self) -> Array:
        """(N, 4, 4) current pose estimate ``T_world_lidar`` of each keyframe (a view)."""
        return self._poses[: self._n]

    @property
    def path_lengths_m(self) -> NDArray[np.float64]:
        """(N,) odometry path length [m] from the first keyframe to each keyframe (insertion poses, a view)."""
        return self._path[: self._n]

    def path_length_to(self, T_world_lidar: Array) -> float:
        """Path length [m] of the first keyframe to a new pose via the last keyframe (insertion poses)."""
        if self._n == 0:
            return 0.0
        last = self._keyframes[self._n - 1].T_world_lidar
        step = float(np.linalg.norm(np.asarray(T_world_lidar, dtype=np.float64)[:3, 3] - last[:3, 3]))
        return float(self._path[self._n - 1]) + step

    def update_poses(self, T_world_lidar: Array, keyframe_ids: NDArray[np.int64] | None = None) -> None:
        """Replace the current pose of keyframes (e.g. after pose-graph optimisation).

        Args:
            T_world_lidar: (K, 4, 4) poses.
            keyframe_ids: (K,) ids; None means all keyframes in order (K = N).
        """
        P = np.asarray(T_world_lidar, dtype=np.float64).reshape(-1, 4, 4)
        ids = np.arange(self._n) if keyframe_ids is None else np.asarray(keyframe_ids, dtype=np.int64)
        if P.shape[0] != ids.shape[0] or (ids.size and (ids.min() < 0 or ids.max() >= self._n)):
            raise ValueError(f"{P.shape[0]} poses for {ids.shape[0]} keyframe ids (database has {self._n})")
        self._poses[ids] = P

    def similarities(self, global_vec: NDArray[np.float32]) -> NDArray[np.float32]:
        """(N,) global similarity of a descriptor to every keyframe (one matrix-vector product)."""
        if self._n == 0:
            return np.zeros(0, dtype=np.float32)
        return self.descriptors @ np.asarray(global_vec, dtype=np.float32)

    def nbytes(self) -> int:
        """Bytes held: keyframe arrays plus the stacked descriptor/pose/frame buffers (allocated capacity)."""
        return sum(k.nbytes for k in self._keyframes) + int(
            self._desc.nbytes + self._poses.nbytes + self._frames.nbytes + self._path.nbytes
        )

    def bytes_per_keyframe(self) -> float:
        """Mean bytes per keyframe (0 when empty)."""
        return self.nbytes() / self._n if self._n else 0.0
