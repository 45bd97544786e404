"""KISS-ICP 1.3 adapter whose local map and motion model can follow an externally chosen pose.

``KissICP.register_frame`` predicts ``last_pose @ last_delta``, aligns the voxelised scan to its local map,
then updates (in this order) the adaptive threshold with the model deviation, the local map with the scan
at the new pose, ``last_delta`` and ``last_pose``. :class:`KissOdometry` splits that into *estimate* (no
state change) and *commit* (the update step, at any pose), so a SLAM front end can let another method pick
the pose of a frame and KISS-ICP continues from it, with its map built at the chosen poses.

Usage per frame::

    T_kiss = odo.register(points)          # KISS-ICP estimate of T_world_lidar (frame kept pending)
    T = choose(T_kiss, T_other)            # front end decides
    odo.correct(T)                         # commit the pending frame at T (skip to keep KISS's own pose)

A frame that is not registered with KISS-ICP at all can still be added at its pose with
``odo.correct(T, points)``. Frames: ``T_world_lidar`` maps LiDAR points of the current scan into the world
(odometry) frame, whose origin is ``T_world_lidar_initial`` (identity by default).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.config import KissIcpConfig
from sgm_odometry.errors import RegistrationError
from sgm_odometry.geometry.se3 import is_se3, se3_inverse, se3_orthonormalized, se3_power

log = logging.getLogger(__name__)

Array = NDArray[np.float64]


def make_kiss_config(config: KissIcpConfig | None = None):  # -> kiss_icp.config.KISSConfig
    """kiss-icp's own config: ``load_config(None)`` (sets voxel_size) then our fields on top."""
    from kiss_icp.config import load_config

    cfg = config or KissIcpConfig()
    k = load_config(None)
    k.out_dir = "."
    k.data.max_range = float(cfg.max_range_m)
    k.data.min_range = float(cfg.min_range_m)
    k.data.deskew = bool(cfg.deskew)
    k.mapping.voxel_size = float(cfg.voxel_size_m) if cfg.voxel_size_m is not None else cfg.max_range_m / 100.0
    k.mapping.max_points_per_voxel = int(cfg.max_points_per_voxel)
    k.registration.max_num_iterations = int(cfg.max_iterations)
    k.registration.convergence_criterion = float(cfg.convergence_criterion)
    k.registration.max_num_threads = int(cfg.max_threads)
    k.adaptive_threshold.initial_threshold = float(cfg.initial_threshold_m)
    k.adaptive_threshold.min_motion_th = float(cfg.min_motion_m)
    k.adaptive_threshold.fixed_threshold = (
        float(cfg.fixed_threshold_m) if cfg.fixed_threshold_m is not None else None
    )
    return k


@dataclass(frozen=True)
class KissEstimate:
    """One frame prepared (and possibly registered) by KISS-ICP, not yet committed.

    Attributes:
        T_world_lidar: (4, 4) KISS-ICP's estimate (the prediction when ``registered`` is False).
        T_prediction: (4, 4) constant-velocity prediction ``last_pose @ last_delta`` (the motion model; the
            adaptive threshold is updated with ``inv(T_prediction) @ T`` at commit, as in KISS-ICP).
        T_initial_guess: (4, 4) where ICP started: ``T_prediction`` unless the caller gave another guess.
        frame_downsample: (K, 3) float64 deskewed scan at voxel_size/2, LiDAR frame (what enters the map).
        source: (S, 3) float64 points used for registration (voxel_size*1.5), LiDAR frame.
        threshold_m: adaptive correspondence threshold sigma at this frame [m].
        registered: whether ICP against the local map ran.
    """

    T_world_lidar: Array
    T_prediction: Array
    T_initial_guess: Array
    frame_downsample: Array
    source: Array
    threshold_m: float
    registered: bool


RESIDUALS = ("point_to_point", "point_to_plane")


class KissOdometry:
    """KISS-ICP odometry with an externally correctable pose (see module docstring).

    Args:
        config: KISS-ICP settings (``odometry.kiss_icp``).
        T_world_lidar_initial: (4, 4) pose of the first frame (identity by default).
        residual: ``"point_to_point"``: KISS-ICP itself; ``"point_to_plane"``: the same pipeline (preprocessing,
            voxelisation, adaptive threshold, motion model, map policy) with a point-to-plane residual on our own
            voxel map (:mod:`sgm_odometry.registration.planar`).
        plane_knn: map points per plane fit (point_to_plane only).
    """

    def __init__(
        self,
        config: KissIcpConfig | None = None,
        T_world_lidar_initial: Array | None = None,
        residual: str = "point_to_point",
        plane_knn: int = 8,
    ) -> None:
        from kiss_icp.kiss_icp import KissICP

        if residual not in RESIDUALS:
            raise RegistrationError(f"unknown ICP residual {residual!r}; use one of {', '.join(RESIDUALS)}")
        self.config = config or KissIcpConfig()
        self.residual = residual
        self.plane_knn = int(plane_knn)
        self._kiss = KissICP(make_kiss_config(self.config))
        self._planar = self._make_planar_map()
        if T_world_lidar_initial is not None:
            self._kiss.last_pose = np.asarray(T_world_lidar_initial, dtype=np.float64).copy()
        self._pending: KissEstimate | None = None
        self._n_frames = 0
        self._registrations: dict[int, object] = {}
        self._correct_kitti = None
        if self.config.correct_kitti_scan is True:  # "auto" is decided per dataset (config.resolve_for_dataset)
            from kiss_icp.pybind import kiss_icp_pybind

            self._correct_kitti = lambda p: np.asarray(
                kiss_icp_pybind._correct_kitti_scan(kiss_icp_pybind._Vector3dVector(p))
            )

    # ---------------------------------------------------------------- state
    @property
    def frame_voxel_m(self) -> float:
        """Voxel size of :attr:`KissEstimate.frame_downsample` [m]: KISS-ICP's map voxel size / 2."""
        return 0.5 * float(self._kiss.config.mapping.voxel_size)

    @property
    def n_frames(self) -> int:
        """Frames committed to the map so far (plus one when a frame is pending)."""
        return self._n_frames + (1 if self._pending is not None else 0)

    @property
    def T_world_lidar(self) -> Array:
        """(4, 4) pose of the latest frame (the pending one if any)."""
        if self._pending is not None:
            return self._pending.T_world_lidar.copy()
        return np.array(self._kiss.last_pose, dtype=np.float64)

    @property
    def has_pending(self) -> bool:
        return self._pending is not None

    def predict(self) -> Array:
        """(4, 4) constant-velocity prediction of the next frame's ``T_world_lidar`` (:meth:`prediction` of 1 step)."""
        return self.prediction()

    def last_delta(self) -> Array:
        """(4, 4) motion of the latest committed frame ``T_prev_curr`` (the motion model)."""
        self.flush()
        return np.array(self._kiss.last_delta, dtype=np.float64)

    def local_map_points(self) -> Array:
        """(P, 3) points of the local map [m] in the world frame (commits a pending frame first)."""
        self.flush()
        if self._planar is not None:
            return self._planar.point_cloud()
        return np.asarray(self._kiss.local_map.point_cloud(), dtype=np.float64).reshape(-1, 3)

    def _make_planar_map(self):  # -> PlanarVoxelMap | None
        if self.residual != "point_to_plane":
            return None
        from sgm_odometry.registration.planar import PlanarVoxelMap

        m = self._kiss.config.mapping
        return PlanarVoxelMap(m.voxel_size, self._kiss.config.data.max_range, m.max_points_per_voxel)

    # ---------------------------------------------------------------- steps
    def _frame(self, points: NDArray[np.floating], timestamps: NDArray[np.floating] | None):
        pts = np.asarray(points)
        if pts.ndim != 2 or pts.shape[1] < 3:
            raise RegistrationError(f"KISS-ICP needs (N, 3+) points, got shape {pts.shape}")
        xyz = np.ascontiguousarray(pts[:, :3], dtype=np.float64)
        keep: NDArray[np.bool_] | slice = slice(None)  # a clean scan (the usual case) is not copied again
        if not np.isfinite(xyz).all():
            keep = np.isfinite(xyz).all(axis=1)
            xyz = xyz[keep]
        if self._correct_kitti is not None and xyz.shape[0]:
            xyz = self._correct_kitti(xyz)
        ts = np.zeros(0, dtype=np.float64)
        if timestamps is not None and self.config.deskew:
            t = np.asarray(timestamps, dtype=np.float64).reshape(-1)
            if t.shape[0] != pts.shape[0]:
                log.warning("KISS-ICP: %d timestamps for %d points; deskew skipped", t.shape[0], pts.shape[0])
            else:
                t = t[keep]
                if t.size and np.isfinite(t).all() and np.ptp(t) > 0:
                    ts = t
                else:
                    # constant timestamps with deskew on abort inside kiss-icp: never pass them
                    log.warning("KISS-ICP: per-point timestamps are constant or non-finite; deskew skipped")
        return xyz, ts

    def _registration(self, max_iterations: int | None):
        """KISS-ICP's own Registration, or one that stops after ``max_iterations`` (built once, cached)."""
        k = self._kiss
        if max_iterations is None or max_iterations >= k.config.registration.max_num_iterations:
            return k.registration
        reg = self._registrations.get(max_iterations)
        if reg is None:
            from kiss_icp.registration import Registration

            r = k.config.registration
            reg = Registration(int(max_iterations), r.convergence_criterion, r.max_num_threads)
            self._registrations[max_iterations] = reg
        return reg

    def _prepare(
        self,
        points,
        timestamps,
        run_icp: bool,
        initial_guess: Array | None = None,
        max_iterations: int | None = None,
        steps: int = 1,
    ) -> KissEstimate:
        k = self._kiss
        xyz, ts = self._frame(points, timestamps)
        pred = self._predict(steps)
        guess = pred
        if initial_guess is not None:
            guess = np.asarray(initial_guess, dtype=np.float64)
            if guess.shape != (4, 4) or not np.isfinite(guess).all():
                raise RegistrationError(f"KISS-ICP initial_guess must be a finite (4, 4) transform, got {guess.shape}")
        sigma = float(k.adaptive_threshold.get_threshold())
        if xyz.shape[0] == 0:
            empty = np.zeros((0, 3))
            return KissEstimate(guess, pred, guess, empty, empty, sigma, False)
        frame = k.preprocessor.preprocess(xyz, ts, k.last_delta)
        source, frame_downsample = k.voxelize(frame)
        source = np.asarray(source, dtype=np.float64).reshape(-1, 3)
        frame_downsample = np.asarray(frame_downsample, dtype=np.float64).reshape(-1, 3)
        T = guess
        registered = False
        if run_icp and source.shape[0] > 0 and self._planar is not None:
            from sgm_odometry.registration.planar import align_point_to_plane

            r = k.config.registration
            T, _ = align_point_to_plane(
                source, self._planar, guess, 3 * sigma, sigma / 3,
                max_iterations=int(max_iterations or r.max_num_iterations), convergence_criterion=r.convergence_criterion,
                knn=self.plane_knn, n_chunks=max(1, int(r.max_num_threads) or 2),
            )
            registered = True
        elif run_icp and source.shape[0] > 0:
            T = np.asarray(
                self._registration(max_iterations).align_points_to_map(
                    points=source,
                    voxel_map=k.local_map,
                    initial_guess=guess,
                    max_correspondance_distance=3 * sigma,
                    kernel=sigma,
                ),
                dtype=np.float64,
            )
            registered = True
        return KissEstimate(T, pred, guess, frame_downsample, source, sigma, registered)

    def _predict(self, steps: int) -> Array:
        k = self._kiss
        delta = np.asarray(k.last_delta, dtype=np.float64)
        if steps > 1:
            delta = np.linalg.matrix_power(delta, int(steps))
        return np.asarray(k.last_pose @ delta, dtype=np.float64)

    def prediction(self, steps: int = 1) -> Array:
        """(4, 4) constant-velocity prediction ``last_pose @ last_delta ** steps`` of ``T_world_lidar``
        ``steps`` frames after the last committed one (steps > 1: frames in between were skipped; a pending
        frame is committed first)."""
        self.flush()
        return self._predict(max(1, int(steps)))

    def estimate(
        self,
        points: NDArray[np.floating],
        timestamps: NDArray[np.floating] | None = None,
        initial_guess: Array | None = None,
        max_iterations: int | None = None,
        steps: int = 1,
    ) -> KissEstimate:
        """KISS-ICP's estimate for a new scan without changing any state (a pending frame is committed first).

        Args:
            points: (N, 3+) scan [m] in its LiDAR frame.
            timestamps: (N,) per-point times (used only with ``deskew``; constant ones are ignored).
            initial_guess: (4, 4) ``T_world_lidar`` to start scan-to-map ICP from (e.g. the previous pose times
                an instance-based ``T_prev_curr``); default the constant-velocity prediction. The
                correspondence threshold stays KISS-ICP's adaptive one.
            max_iterations: stop ICP after this many Gauss-Newton iterations (default: KISS-ICP's
                ``max_iterations``, i.e. run to its convergence criterion). Meant for a good initial guess.
            steps: frames since the last committed one (> 1 after skipped scans): the motion-model prediction
                covers that many frames.
        """
        self.flush()
        return self._prepare(points, timestamps, run_icp=True, initial_guess=initial_guess,
                             max_iterations=max_iterations, steps=max(1, int(steps)))

    def commit(self, estimate: KissEstimate, T_world_lidar: Array | None = None, steps: int = 1) -> None:
        """Run KISS-ICP's update step for ``estimate`` at ``T_world_lidar`` (default: the estimate's own pose).

        Updates the adaptive threshold with ``inv(prediction) @ T``, inserts the scan into the local map at
        ``T`` (and drops voxels beyond max range), and sets ``last_delta``/``last_pose`` so the next
        prediction continues from ``T``. ``steps`` > 1 (frames skipped since the last commit): ``last_delta``
        is the per-frame motion, ``(inv(last_pose) @ T) ** (1 / steps)``, not the whole gap's.
        """
        if self._pending is not None and estimate is not self._pending:
            self.flush()
        self._pending = None
        k = self._kiss
        T = estimate.T_world_lidar if T_world_lidar is None else np.asarray(T_world_lidar, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all() or not bool(is_se3(T)):
            raise RegistrationError("KISS-ICP correction: T_world_lidar must be a finite (4, 4) rigid transform")
        T = se3_orthonormalized(T)  # kiss-icp's Sophus aborts the process on rotations off by ~1e-11
        k.adaptive_threshold.update_model_deviation(se3_inverse(estimate.T_prediction) @ T)
        if estimate.frame_downsample.shape[0]:
            if self._planar is not None:
                self._planar.update(estimate.frame_downsample, T)
            else:
                k.local_map.update(estimate.frame_downsample, T)
        k.last_delta = se3_orthonormalized(se3_inverse(k.last_pose) @ T)
        if steps > 1:
            k.last_delta = se3_power(k.last_delta, 1.0 / int(steps))
        k.last_pose = T.copy()
        self._n_frames += 1

    def flush(self) -> None:
        """Commit a pending frame at KISS-ICP's own estimate (no-op without one)."""
        if self._pending is not None:
            pending, self._pending = self._pending, None
            self.commit(pending)

    def register(
        self,
        points: NDArray[np.floating],
        timestamps: NDArray[np.floating] | None = None,
        initial_guess: Array | None = None,
    ) -> Array:
        """Plain KISS-ICP step: estimate ``T_world_lidar`` of a new scan; the frame stays pending.

        The pending frame is committed at this estimate on the next :meth:`register` / :meth:`flush` (same
        result as ``KissICP.register_frame``), or at another pose by :meth:`correct`. ``initial_guess`` as in
        :meth:`estimate`.

        Returns:
            (4, 4) float64 ``T_world_lidar`` of the scan.
        """
        self.flush()
        self._pending = self._prepare(points, timestamps, run_icp=True, initial_guess=initial_guess)
        return self._pending.T_world_lidar.copy()

    def correct(
        self,
        T_world_lidar_chosen: Array,
        points: NDArray[np.floating] | None = None,
        timestamps: NDArray[np.floating] | None = None,
    ) -> None:
        """Set the pose of the latest frame to an externally chosen one and update map and motion model.

        Args:
            T_world_lidar_chosen: (4, 4) pose the front end chose for the frame.
            points: the frame's scan when it was NOT passed to :meth:`register` (it is then voxelised and
                inserted at the chosen pose without running ICP). Ignored when a frame is pending.
            timestamps: per-point times for ``points`` (deskew only).

        Raises:
            RegistrationError: when there is neither a pending frame nor ``points``, or the pose is not SE(3).
        """
        if self._pending is not None:
            self.commit(self._pending, T_world_lidar_chosen)
            return
        if points is None:
            raise RegistrationError(
                "KISS-ICP correction: no pending frame; call register(points) first or pass the frame's points"
            )
        self.commit(self._prepare(points, timestamps, run_icp=False), T_world_lidar_chosen)

    def reset(self, T_world_lidar: Array | None = None) -> None:
        """Clear the local map and motion model; the next frame starts at ``T_world_lidar`` (identity)."""
        from kiss_icp.kiss_icp import KissICP

        self._kiss = KissICP(self._kiss.config)
        self._planar = self._make_planar_map()
        if T_world_lidar is not None:
            self._kiss.last_pose = np.asarray(T_world_lidar, dtype=np.float64).copy()
        self._pending = None
        self._n_frames = 0
