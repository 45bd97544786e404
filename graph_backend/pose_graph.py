"""Pose graph on GTSAM: fixed first pose, Gaussian odometry edges, robust loop edges, iSAM2 + batch LM.

Frames and conventions
----------------------
* Nodes are keyed by non-negative integer frame indices (they may be sparse, e.g. keyframes only).
* A node's value is ``T_world_frame`` (4x4 float64): it maps points of that frame into the world
  frame, ``p_world = T_world_frame @ p_frame``. The world frame is the first pose's frame unless
  :meth:`PoseGraph.add_first_pose` is given another ``T_world_frame``.
* An edge ``(i, j, T_i_j)`` measures the pose of frame ``j`` in frame ``i``:
  ``T_i_j = inv(T_world_i) @ T_world_j`` (it maps points of ``j`` into ``i``), i.e. for odometry
  ``T_prev_curr``. It becomes ``gtsam.BetweenFactorPose3(i, j, Pose3(T_i_j), noise)``.
* Sigmas are ``(6,)`` rotation-first ``[rx, ry, rz, tx, ty, tz]`` (rad, m): build them with
  :func:`graph_backend.noise.pose3_sigmas`.

Numpy in, numpy out: gtsam types do not leave this module.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from typing import Literal

import gtsam
import numpy as np

from graph_backend.errors import GraphBackendError
from graph_backend.g2o import write_g2o
from graph_backend.noise import (
    DEFAULT_KERNEL_PARAM,
    RobustKernel,
    check_sigmas,
    diagonal_noise,
    pose3_sigmas,
    robust_noise,
)

log = logging.getLogger(__name__)

# sqrt of the 99.9 % quantile of chi-square with 6 dof (22.458): a Gaussian 6-dof residual exceeds this
# Mahalanobis norm with probability 0.1 %. Hard-coded so that graph_backend needs only gtsam + numpy.
CHI2_6DOF_999_SQRT: float = math.sqrt(22.458)


@dataclass(frozen=True)
class LoopHandle:
    """Identifies one loop edge of a :class:`PoseGraph` (returned by :meth:`PoseGraph.add_loop`)."""

    index: int
    i: int
    j: int


@dataclass(frozen=True)
class LoopResidual:
    """Residual of one loop edge ``T_i_j`` at the graph's current estimate.

    Attributes:
        handle: the loop.
        rot_err_rad: norm of the rotation part of ``Log(inv(T_i_j_measured) @ T_i_j_estimated)``.
        trans_err_m: norm of its translation part (tangent coordinates, about metres for small rotations).
        whitened_error: Mahalanobis norm of the residual under the loop's Gaussian sigmas (no kernel).
        weight: the robust kernel's IRLS weight at ``whitened_error`` (1 = fully trusted, ~0 = ignored;
            always 1 for ``kernel="none"``).
        is_outlier: ``whitened_error > max_whitened_error`` of the query (the kernel down-weighted it).
        active: False once the loop was removed with :meth:`PoseGraph.remove_loop`.
    """

    handle: LoopHandle
    rot_err_rad: float
    trans_err_m: float
    whitened_error: float
    weight: float
    is_outlier: bool
    active: bool


@dataclass
class _Loop:
    handle: LoopHandle
    factor: gtsam.BetweenFactorPose3
    base_noise: gtsam.noiseModel.Diagonal
    noise: gtsam.noiseModel.Base
    isam_index: int | None = None
    active: bool = True


def _as_pose3(T: np.ndarray, name: str) -> gtsam.Pose3:
    """Validate a (4,4) rigid transform and convert it (rotation re-orthonormalised when slightly off)."""
    M = np.asarray(T, dtype=np.float64)
    if M.shape != (4, 4):
        raise GraphBackendError(f"{name}: expected a (4,4) transform, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise GraphBackendError(f"{name}: transform contains NaN or inf")
    if not np.allclose(M[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise GraphBackendError(f"{name}: last row must be [0, 0, 0, 1], got {M[3].tolist()}")
    R = M[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-4 or np.linalg.det(R) <= 0.0:
        raise GraphBackendError(f"{name}: rotation block is not a rotation (R^T R != I or det <= 0)")
    U, _, Vt = np.linalg.svd(R)
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return gtsam.Pose3(gtsam.Rot3(R), M[:3, 3].copy())


def _values_to_array(values: gtsam.Values) -> np.ndarray:
    """All Pose3 values, in ascending key order, as (N,4,4) float64 (one C++ call, no per-pose loop)."""
    flat = np.asarray(gtsam.utilities.extractPose3(values), dtype=np.float64).reshape(-1, 12)
    out = np.zeros((len(flat), 4, 4), dtype=np.float64)
    out[:, :3, :3] = flat[:, :9].reshape(-1, 3, 3)  # rotation row-major, then translation
    out[:, :3, 3] = flat[:, 9:]
    out[:, 3, 3] = 1.0
    return out


def _first_line(exc: BaseException) -> str:
    """First non-empty lines of a (multi-line) gtsam exception message, joined into one line."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return " ".join(lines[:2]) if lines else type(exc).__name__


def _check_key(key: int, name: str) -> int:
    k = int(key)
    if k != key or k < 0:
        raise GraphBackendError(f"{name}: frame index must be a non-negative integer, got {key!r}")
    return k


class PoseGraph:
    """SE(3) pose graph with a fixed first pose, odometry and robust loop edges (see module docstring).

    Typical use (one call per frame, loops whenever verified)::

        g = PoseGraph()
        g.add_first_pose(0)                                   # T_world_0 = I, fixed
        g.add_odometry(0, 1, T_0_1, pose3_sigmas(rot_rad=1e-3, trans_m=0.02))
        g.update()                                            # iSAM2 step -> (N,4,4) estimate
        h = g.add_loop(1, 0, T_1_0, pose3_sigmas(rot_rad=5e-3, trans_m=0.1), kernel="cauchy")
        g.update()
        g.optimize_batch()                                    # final Levenberg-Marquardt pass
        for r in g.loop_residuals():                          # report / prune down-weighted loops
            ...

    Args:
        prior_sigmas: rotation-first sigmas of the prior that fixes the first pose (default 1e-6 rad / m).
        relinearize_threshold: iSAM2 relinearises a variable when its tangent-space delta exceeds this;
            it bounds how far the incremental estimate may lag the batch optimum. Measured on the square
            test scenario (320 frames, 16 loops): iSAM2 vs batch LM max position gap <= 0.062 m at 0.05
            (default), <= 0.01 m at 0.01 with ``relinearize_skip=1``; on KITTI 00 (4541 frames, 155 loops,
            2 shared cores under load) 12.6 vs 27.7 ms per update on average.
        relinearize_skip: iSAM2 checks for relinearisation every this many updates (loop updates always
            relinearise, see ``loop_iterations``).
        loop_iterations: extra iSAM2 iterations, with forced relinearisation, run by :meth:`update` when it
            adds or removes loops (a loop moves many poses at once; one iSAM2 step is one Gauss-Newton step).
        factorization: iSAM2 linear solver. ``"QR"`` (default) is slower but robust; ``"CHOLESKY"`` hit
            "indeterminant linear system" on a 4.5 km odometry-only chain near frame 1700.
    """

    def __init__(
        self,
        prior_sigmas: np.ndarray | None = None,
        relinearize_threshold: float = 0.05,
        relinearize_skip: int = 5,
        loop_iterations: int = 3,
        factorization: Literal["QR", "CHOLESKY"] = "QR",
    ) -> None:
        if prior_sigmas is None:
            self._prior_sigmas = pose3_sigmas(rot_rad=1e-6, trans_m=1e-6)
        else:
            self._prior_sigmas = check_sigmas(prior_sigmas, "prior_sigmas")
        if relinearize_skip < 1 or loop_iterations < 0 or not relinearize_threshold > 0.0:
            raise GraphBackendError(
                "PoseGraph: need relinearize_threshold > 0, relinearize_skip >= 1, loop_iterations >= 0"
            )
        self._relin_threshold = float(relinearize_threshold)
        self._relin_skip = int(relinearize_skip)
        self._loop_iterations = int(loop_iterations)
        if factorization not in ("QR", "CHOLESKY"):
            raise GraphBackendError(f"PoseGraph: factorization must be 'QR' or 'CHOLESKY', got {factorization!r}")
        self._factorization = factorization
        self._isam: gtsam.ISAM2 | None = None  # created on the first update() (no work in the constructor)
        self._first_key: int | None = None
        self._fixed: list[gtsam.NonlinearFactor] = []  # prior + odometry factors (never removed)
        self._loops: list[_Loop] = []
        self._pending: list[tuple[gtsam.NonlinearFactor, _Loop | None]] = []
        self._pending_values = gtsam.Values()
        self._pending_remove: list[int] = []
        self._initial = gtsam.Values()  # dead-reckoning guesses, as inserted
        self._estimate_vals = gtsam.Values()  # latest optimised values (iSAM2 or batch)
        self._isam_dirty = False  # iSAM2 has updated since _estimate_vals was computed
        self._keys: set[int] = set()

    # ------------------------------------------------------------------ building
    def _estimate(self) -> gtsam.Values:
        """Latest optimised values; iSAM2's full estimate is computed lazily (it costs O(N))."""
        if self._isam_dirty and self._isam is not None:
            self._estimate_vals = self._isam.calculateEstimate()
            self._isam_dirty = False
        return self._estimate_vals

    def _value(self, key: int) -> gtsam.Pose3:
        if self._isam_dirty and self._isam is not None and self._isam.valueExists(key):
            return self._isam.calculateEstimatePose3(key)  # one variable, no full estimate
        if self._estimate_vals.exists(key):
            return self._estimate_vals.atPose3(key)
        return self._pending_values.atPose3(key)

    def _insert(self, key: int, pose: gtsam.Pose3) -> None:
        self._pending_values.insert(key, pose)
        self._initial.insert(key, pose)
        self._keys.add(key)

    def add_first_pose(self, key: int, T_world_frame: np.ndarray | None = None) -> None:
        """Add the first node and fix it with a tight prior (``prior_sigmas``).

        Args:
            key: frame index of the first pose.
            T_world_frame: its pose (4,4); identity by default, which makes the world frame that frame.
        """
        k = _check_key(key, "add_first_pose key")
        if self._first_key is not None:
            raise GraphBackendError(f"add_first_pose: the graph already has a first pose (frame {self._first_key})")
        pose = gtsam.Pose3() if T_world_frame is None else _as_pose3(T_world_frame, "add_first_pose T_world_frame")
        factor = gtsam.PriorFactorPose3(k, pose, diagonal_noise(self._prior_sigmas))
        self._first_key = k
        self._insert(k, pose)
        self._fixed.append(factor)
        self._pending.append((factor, None))

    def add_odometry(
        self,
        i: int,
        j: int,
        T_i_j: np.ndarray,
        sigmas: np.ndarray,
        T_world_j_guess: np.ndarray | None = None,
    ) -> None:
        """Add a Gaussian odometry edge from frame ``i`` (known) to frame ``j`` (usually new).

        On an empty graph ``i`` first becomes the fixed first pose at identity. A new ``j`` is initialised
        at ``T_world_i @ T_i_j`` with ``T_world_i`` the current estimate, unless ``T_world_j_guess`` is given.

        Args:
            i, j: frame indices.
            T_i_j: (4,4) pose of ``j`` in ``i`` (maps points of ``j`` into ``i``), e.g. ``T_prev_curr``.
            sigmas: rotation-first (6,) sigmas (see :func:`pose3_sigmas`).
            T_world_j_guess: optional (4,4) initial value for a new ``j``.
        """
        ki, kj = _check_key(i, "add_odometry i"), _check_key(j, "add_odometry j")
        if ki == kj:
            raise GraphBackendError(f"add_odometry: i and j are both frame {ki}")
        if self._first_key is None:
            self.add_first_pose(ki)
        if ki not in self._keys:
            raise GraphBackendError(f"add_odometry: frame {ki} is not in the graph; add frames in order")
        meas = _as_pose3(T_i_j, "add_odometry T_i_j")
        factor = gtsam.BetweenFactorPose3(ki, kj, meas, diagonal_noise(check_sigmas(sigmas, "add_odometry sigmas")))
        if kj not in self._keys:
            guess = (
                self._value(ki).compose(meas)
                if T_world_j_guess is None
                else _as_pose3(T_world_j_guess, "add_odometry T_world_j_guess")
            )
            self._insert(kj, guess)
        self._fixed.append(factor)
        self._pending.append((factor, None))

    def add_loop(
        self,
        i: int,
        j: int,
        T_i_j: np.ndarray,
        sigmas: np.ndarray,
        kernel: RobustKernel = "cauchy",
        kernel_param: float = DEFAULT_KERNEL_PARAM,
    ) -> LoopHandle:
        """Add a loop edge between two frames already in the graph, with a robust kernel.

        Args:
            i, j: frame indices (both must exist).
            T_i_j: (4,4) measured pose of ``j`` in ``i`` (maps points of ``j`` into ``i``).
            sigmas: rotation-first (6,) sigmas of the measurement.
            kernel: ``"cauchy"`` (default), ``"huber"`` or ``"none"``.
            kernel_param: kernel ``k`` in sigmas of the whitened error (Cauchy weight 0.5 at ``k``).

        Returns:
            A :class:`LoopHandle` for :meth:`loop_residual` / :meth:`remove_loop`.
        """
        ki, kj = _check_key(i, "add_loop i"), _check_key(j, "add_loop j")
        for k in (ki, kj):
            if k not in self._keys:
                raise GraphBackendError(f"add_loop: frame {k} is not in the graph; add it by odometry first")
        if ki == kj:
            raise GraphBackendError(f"add_loop: i and j are both frame {ki}")
        sig = check_sigmas(sigmas, "add_loop sigmas")
        noise = robust_noise(sig, kernel=kernel, kernel_param=kernel_param)
        factor = gtsam.BetweenFactorPose3(ki, kj, _as_pose3(T_i_j, "add_loop T_i_j"), noise)
        loop = _Loop(LoopHandle(len(self._loops), ki, kj), factor, diagonal_noise(sig), noise)
        self._loops.append(loop)
        self._pending.append((factor, loop))
        return loop.handle

    def remove_loop(self, handle: LoopHandle) -> None:
        """Remove a loop edge (effective for iSAM2 at the next :meth:`update`, for batch at once)."""
        loop = self._loop(handle)
        if not loop.active:
            return
        loop.active = False
        if loop.isam_index is not None:
            self._pending_remove.append(loop.isam_index)
        else:
            self._pending = [(f, lp) for f, lp in self._pending if lp is not loop]

    def _loop(self, handle: LoopHandle) -> _Loop:
        if not (0 <= handle.index < len(self._loops)) or self._loops[handle.index].handle != handle:
            raise GraphBackendError(f"unknown loop handle {handle}")
        return self._loops[handle.index]

    # ------------------------------------------------------------------ optimisation
    def update(self, return_poses: bool = True) -> np.ndarray | None:
        """One incremental iSAM2 step with everything added since the last call.

        Runs ``loop_iterations`` extra iSAM2 iterations when loops were added or removed. After a
        :class:`GraphBackendError` from here the iSAM2 state is undefined: rebuild the graph.

        Args:
            return_poses: return the full estimate. Computing it costs O(N) (about 2 ms at 4500 poses);
                a per-frame caller can pass False and read :meth:`pose` for the newest frame (cheap).

        Returns:
            ``(N,4,4)`` float64 current estimate ``T_world_frame`` in :meth:`keys` order, or None.
        """
        if not self._pending and not self._pending_remove and self._isam is None:
            return self.poses() if return_poses else None
        if self._isam is None:
            params = gtsam.ISAM2Params()
            params.setRelinearizeThreshold(self._relin_threshold)
            params.relinearizeSkip = self._relin_skip
            params.setFactorization(self._factorization)
            self._isam = gtsam.ISAM2(params)
        graph = gtsam.NonlinearFactorGraph()
        for factor, _ in self._pending:
            graph.add(factor)
        loops_changed = any(lp is not None for _, lp in self._pending) or bool(self._pending_remove)
        try:
            result = self._isam.update(graph, self._pending_values, list(self._pending_remove))
            new_idx = list(result.getNewFactorsIndices())
            for (_, loop), idx in zip(self._pending, new_idx, strict=True):
                if loop is not None:
                    loop.isam_index = int(idx)
            self._pending, self._pending_values, self._pending_remove = [], gtsam.Values(), []
            if loops_changed:
                forced = gtsam.ISAM2UpdateParams()
                forced.force_relinearize = True  # ignore relinearize_skip: a loop moves many poses at once
                for _ in range(self._loop_iterations):
                    self._isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), forced)
            self._isam_dirty = True
        except RuntimeError as exc:  # gtsam raises IndeterminantLinearSystemException etc. as RuntimeError
            raise GraphBackendError(
                f"iSAM2 update failed ({_first_line(exc)}); check that every frame is connected to the first pose"
                " and that sigmas are not extreme"
            ) from exc
        return self.poses() if return_poses else None

    def _all_factors(self) -> gtsam.NonlinearFactorGraph:
        graph = gtsam.NonlinearFactorGraph()
        for factor in self._fixed:
            graph.add(factor)
        for loop in self._loops:
            if loop.active:
                graph.add(loop.factor)
        return graph

    def _current_values(self) -> gtsam.Values:
        """Latest estimate plus the initial guesses of nodes added since (a copy when those exist)."""
        if self._pending_values.empty():
            return self._estimate()
        vals = gtsam.Values(self._estimate())
        for k in self._pending_values.keys():
            if not vals.exists(k):
                vals.insert(k, self._pending_values.atPose3(k))
        return vals

    def optimize_batch(
        self,
        max_iterations: int = 100,
        from_initial: bool = False,
        relative_error_tol: float = 1e-6,
    ) -> np.ndarray:
        """Batch Levenberg-Marquardt over all factors (active loops only); the result becomes the estimate.

        Args:
            max_iterations: LM iteration cap.
            from_initial: start from the initial guesses as inserted (:meth:`initial_poses`) instead of
                the current estimate.
            relative_error_tol: LM relative error decrease at which it stops.

        Returns:
            ``(N,4,4)`` float64 optimised ``T_world_frame`` in :meth:`keys` order. A later :meth:`update`
            replaces it with iSAM2's estimate again (iSAM2 is not re-seeded from the batch result).
        """
        if not self._keys:
            return self.poses()
        initial = gtsam.Values(self._initial if from_initial else self._current_values())
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(int(max_iterations))
        params.setRelativeErrorTol(float(relative_error_tol))
        graph = self._all_factors()
        try:
            optimizer = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
            result = optimizer.optimize()
        except RuntimeError as exc:
            raise GraphBackendError(
                f"batch LM failed ({_first_line(exc)}); check that every frame is connected to the first pose"
            ) from exc
        log.info(
            "batch LM: %d iterations, error %.4g -> %.4g",
            optimizer.iterations(),
            graph.error(initial),
            graph.error(result),
        )
        self._estimate_vals, self._isam_dirty = result, False
        return self.poses()

    # ------------------------------------------------------------------ results
    def keys(self) -> np.ndarray:
        """``(N,)`` int64 frame indices of the nodes, sorted; the row order of :meth:`poses`."""
        return np.array(sorted(self._keys), dtype=np.int64)

    def poses(self) -> np.ndarray:
        """``(N,4,4)`` float64 ``T_world_frame`` of every node in :meth:`keys` order.

        Nodes added since the last :meth:`update` hold their initial guess.
        """
        return _values_to_array(self._current_values())

    def initial_poses(self) -> np.ndarray:
        """``(N,4,4)`` float64 initial guesses as inserted, in :meth:`keys` order.

        A new frame ``j`` is guessed as ``T_world_i @ T_i_j`` from the estimate of ``i`` *at insertion time*:
        pure dead reckoning only when no :meth:`update` / :meth:`optimize_batch` ran in between.
        """
        return _values_to_array(self._initial)

    def pose(self, key: int) -> np.ndarray:
        """(4,4) float64 current ``T_world_frame`` of one frame."""
        k = _check_key(key, "pose key")
        if k not in self._keys:
            raise GraphBackendError(f"pose: frame {k} is not in the graph")
        return np.asarray(self._value(k).matrix(), dtype=np.float64)

    @property
    def num_poses(self) -> int:
        return len(self._keys)

    @property
    def loops(self) -> list[LoopHandle]:
        """Handles of all loops ever added (removed ones included; see :attr:`LoopResidual.active`)."""
        return [lp.handle for lp in self._loops]

    def total_error(self) -> float:
        """Graph error ``sum(0.5 * robust_loss(whitened residual))`` of active factors at the current estimate."""
        return float(self._all_factors().error(self._current_values()))

    def loop_residual(self, handle: LoopHandle, max_whitened_error: float = CHI2_6DOF_999_SQRT) -> LoopResidual:
        """Residual of one loop at the current estimate (see :class:`LoopResidual`)."""
        loop = self._loop(handle)
        vals = self._current_values()
        err = np.asarray(loop.factor.unwhitenedError(vals), dtype=np.float64)  # rotation first
        white = float(np.linalg.norm(loop.base_noise.whiten(err)))
        if isinstance(loop.noise, gtsam.noiseModel.Robust):
            weight = float(loop.noise.robust().weight(white))
        else:
            weight = 1.0
        return LoopResidual(
            handle=loop.handle,
            rot_err_rad=float(np.linalg.norm(err[:3])),
            trans_err_m=float(np.linalg.norm(err[3:])),
            whitened_error=white,
            weight=weight,
            is_outlier=white > max_whitened_error,
            active=loop.active,
        )

    def loop_residuals(self, max_whitened_error: float = CHI2_6DOF_999_SQRT) -> list[LoopResidual]:
        """:meth:`loop_residual` for every loop, in the order they were added.

        Args:
            max_whitened_error: Mahalanobis norm above which a loop is flagged ``is_outlier``; the default
                is the chi-square 6-dof 99.9 % bound (about 4.74 sigmas).
        """
        return [self.loop_residual(lp.handle, max_whitened_error) for lp in self._loops]

    def prune_outlier_loops(self, max_whitened_error: float = CHI2_6DOF_999_SQRT) -> list[LoopHandle]:
        """Remove every active loop flagged ``is_outlier`` at the current estimate; returns their handles.

        Call after :meth:`optimize_batch` (or :meth:`update`), then optimise again.
        """
        removed = [r.handle for r in self.loop_residuals(max_whitened_error) if r.active and r.is_outlier]
        for h in removed:
            self.remove_loop(h)
        if removed:
            log.info("pruned %d outlier loop(s): %s", len(removed), [(h.i, h.j) for h in removed])
        return removed

    def export_g2o(self, path: str | os.PathLike[str]) -> None:
        """Write the graph (all odometry edges, active loops, current estimate) as a 3D g2o file.

        The file holds ``VERTEX_SE3:QUAT`` (frame index, T_world_frame) and ``EDGE_SE3:QUAT`` (T_i_j and
        the diagonal Gaussian information, translation first as g2o expects) at full precision; it reads
        back with ``gtsam.readG2o(path, True)`` / :func:`graph_backend.read_g2o`. The first-pose prior and
        the robust kernels are not representable in plain g2o and are not written (loops keep their
        Gaussian sigmas).
        """
        vals = self._current_values()
        edges, T, info = [], [], []
        factors: list[tuple[gtsam.BetweenFactorPose3, gtsam.noiseModel.Diagonal]] = [
            (f, f.noiseModel()) for f in self._fixed if isinstance(f, gtsam.BetweenFactorPose3)
        ]
        factors += [(lp.factor, lp.base_noise) for lp in self._loops if lp.active]
        for f, noise in factors:
            edges.append([int(k) for k in f.keys()])
            T.append(f.measured().matrix())
            info.append(np.diag(1.0 / np.asarray(noise.sigmas(), dtype=np.float64) ** 2))
        write_g2o(
            path,
            self.keys(),
            _values_to_array(vals),
            np.array(edges, dtype=np.int64).reshape(-1, 2),
            np.array(T, dtype=np.float64).reshape(-1, 4, 4),
            np.array(info, dtype=np.float64).reshape(-1, 6, 6),
        )
