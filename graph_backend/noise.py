"""Noise models for Pose3 factors.

GTSAM orders the 6-dof tangent space of :class:`gtsam.Pose3` **rotation first**:
``[rx, ry, rz, tx, ty, tz]`` (radians, then metres). Every Pose3 sigma vector in this project is
built by :func:`pose3_sigmas` so that the order cannot be mixed up at a call site.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import gtsam
import numpy as np

from graph_backend.errors import GraphBackendError

RobustKernel = Literal["none", "cauchy", "huber"]
"""Names accepted by :func:`robust_noise`. ``"none"`` gives a plain diagonal Gaussian."""

ROBUST_KERNELS: tuple[str, ...] = ("none", "cauchy", "huber")

DEFAULT_KERNEL_PARAM: float = 3.0
"""Default kernel ``k`` (whitened sigmas). On the 2-lap square test scenario, Cauchy k=1 let LM settle in
minima that down-weighted 4-7 of 16 *true* loops (whitened residuals up to 17) and iSAM2 differed from batch
LM by up to 0.2 m; k=3 kept all true loops (residuals <= 2.3) while a planted 2 m false loop still got
weight < 0.01 and a 56 m one < 2e-6."""


def _as3(value: float | Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(3, float(arr))
    if arr.shape != (3,):
        raise GraphBackendError(f"{name}: expected a float or 3 values, got shape {arr.shape}")
    return arr


def pose3_sigmas(
    *,
    rot_rad: float | Sequence[float] | np.ndarray,
    trans_m: float | Sequence[float] | np.ndarray,
) -> np.ndarray:
    """Standard deviations of a Pose3 measurement in GTSAM's rotation-first order.

    Args:
        rot_rad: rotation sigma in radians, one value for all axes or ``(rx, ry, rz)``.
        trans_m: translation sigma in metres, one value for all axes or ``(tx, ty, tz)``.

    Returns:
        ``(6,)`` float64 array ``[rx, ry, rz, tx, ty, tz]``.

    Raises:
        GraphBackendError: a value is not finite and strictly positive, or has the wrong length.
    """
    sig = np.concatenate([_as3(rot_rad, "rot_rad"), _as3(trans_m, "trans_m")])
    if not np.all(np.isfinite(sig)) or np.any(sig <= 0.0):
        raise GraphBackendError(f"pose3_sigmas: sigmas must be finite and > 0, got {sig.tolist()}")
    return sig


def check_sigmas(sigmas: np.ndarray | Sequence[float], name: str = "sigmas") -> np.ndarray:
    """Validate a rotation-first ``(6,)`` sigma vector (as made by :func:`pose3_sigmas`) and return it as float64."""
    sig = np.asarray(sigmas, dtype=np.float64)
    if sig.shape != (6,):
        raise GraphBackendError(
            f"{name}: expected 6 rotation-first sigmas [rx,ry,rz,tx,ty,tz] (use pose3_sigmas), got shape {sig.shape}"
        )
    if not np.all(np.isfinite(sig)) or np.any(sig <= 0.0):
        raise GraphBackendError(f"{name}: sigmas must be finite and > 0, got {sig.tolist()}")
    return sig


def diagonal_noise(sigmas: np.ndarray | Sequence[float]) -> gtsam.noiseModel.Diagonal:
    """Diagonal Gaussian Pose3 noise model from rotation-first ``(6,)`` sigmas."""
    return gtsam.noiseModel.Diagonal.Sigmas(check_sigmas(sigmas))


def robust_noise(
    sigmas: np.ndarray | Sequence[float],
    kernel: RobustKernel = "cauchy",
    kernel_param: float = DEFAULT_KERNEL_PARAM,
) -> gtsam.noiseModel.Base:
    """Pose3 noise model with an M-estimator on top of a diagonal Gaussian.

    Args:
        sigmas: rotation-first ``(6,)`` sigmas (see :func:`pose3_sigmas`).
        kernel: ``"cauchy"``, ``"huber"`` or ``"none"`` (plain diagonal Gaussian).
        kernel_param: the kernel's ``k``, in units of the *whitened* (Mahalanobis) error: a residual of
            ``k`` sigmas has Cauchy weight 0.5; Huber is quadratic up to ``k`` sigmas and linear beyond.

    Returns:
        ``gtsam.noiseModel.Robust`` (or ``Diagonal`` for ``kernel="none"``).
    """
    base = diagonal_noise(sigmas)
    if kernel == "none":
        return base
    if not (math.isfinite(kernel_param) and kernel_param > 0.0):
        raise GraphBackendError(f"robust_noise: kernel_param must be finite and > 0, got {kernel_param}")
    if kernel == "cauchy":
        est = gtsam.noiseModel.mEstimator.Cauchy.Create(float(kernel_param))
    elif kernel == "huber":
        est = gtsam.noiseModel.mEstimator.Huber.Create(float(kernel_param))
    else:
        raise GraphBackendError(f"robust_noise: unknown kernel {kernel!r}; use one of {', '.join(ROBUST_KERNELS)}")
    return gtsam.noiseModel.Robust.Create(est, base)
