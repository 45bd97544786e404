"""Kabsch/Umeyama alignment: exact recovery, weights, reflections, degenerate inputs."""

from __future__ import annotations

import numpy as np
import pytest

from sgm_odometry.geometry.umeyama import (
    DegenerateAlignmentError,
    align_poses,
    alignment_rank,
    apply_alignment,
    kabsch_umeyama,
    similarity_matrix,
)


def _rot(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_rigid_transform_exactly(seed: int) -> None:
    rng = np.random.default_rng(seed)
    R, t = _rot(rng), rng.normal(size=3) * 10
    src = rng.normal(size=(50, 3)) * 5
    dst = src @ R.T + t
    T, s = kabsch_umeyama(src, dst)
    assert s == 1.0
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], t, atol=1e-10)
    np.testing.assert_allclose(T[3], [0, 0, 0, 1])
    np.testing.assert_allclose(apply_alignment(T, s, src), dst, atol=1e-10)


def test_recovers_similarity_with_scale() -> None:
    rng = np.random.default_rng(3)
    R, t, scale = _rot(rng), rng.normal(size=3), 2.5
    src = rng.normal(size=(30, 3))
    dst = scale * src @ R.T + t
    T, s = kabsch_umeyama(src, dst, with_scale=True)
    assert s == pytest.approx(scale, rel=1e-12)
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(similarity_matrix(T, s)[:3, :3], scale * R, atol=1e-12)
    # without scale the rotation is still right but the fit is not exact
    T2, s2 = kabsch_umeyama(src, dst)
    assert s2 == 1.0
    np.testing.assert_allclose(T2[:3, :3], R, atol=1e-12)


def test_least_squares_optimality_under_noise() -> None:
    rng = np.random.default_rng(4)
    R, t = _rot(rng), rng.normal(size=3)
    src = rng.normal(size=(200, 3)) * 3
    dst = src @ R.T + t + rng.normal(size=(200, 3)) * 0.05
    T, s = kabsch_umeyama(src, dst)
    cost = np.sum((apply_alignment(T, s, src) - dst) ** 2)
    for _ in range(20):  # small perturbations of the optimum never do better
        d = rng.normal(size=3) * 1e-3
        K = np.array([[0, -d[2], d[1]], [d[2], 0, -d[0]], [-d[1], d[0], 0]])
        Rp = T[:3, :3] @ (np.eye(3) + K + K @ K / 2)
        tp = T[:3, 3] + rng.normal(size=3) * 1e-3
        assert np.sum((src @ Rp.T + tp - dst) ** 2) >= cost


def test_weights_ignore_zero_weight_outliers_and_match_duplication() -> None:
    rng = np.random.default_rng(5)
    R, t = _rot(rng), rng.normal(size=3)
    src = rng.normal(size=(20, 3))
    dst = src @ R.T + t
    dst[:5] += rng.normal(size=(5, 3)) * 10  # gross outliers
    w = np.ones(20)
    w[:5] = 0.0
    T, _ = kabsch_umeyama(src, dst, weights=w)
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-10)
    T_bad, _ = kabsch_umeyama(src, dst)
    assert np.abs(T_bad[:3, :3] - R).max() > 1e-3
    # integer weights == duplicated rows
    wi = rng.integers(1, 4, size=20)
    Tw, sw = kabsch_umeyama(src, dst, weights=wi, with_scale=True)
    Td, sd = kabsch_umeyama(np.repeat(src, wi, axis=0), np.repeat(dst, wi, axis=0), with_scale=True)
    np.testing.assert_allclose(Tw, Td, atol=1e-12)
    assert sw == pytest.approx(sd, rel=1e-12)


def test_reflection_is_corrected_to_a_proper_rotation() -> None:
    rng = np.random.default_rng(6)
    src = rng.normal(size=(10, 3))
    dst = src * np.array([1.0, 1.0, -1.0])  # a mirror image: best orthogonal map would be a reflection
    T, _ = kabsch_umeyama(src, dst)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)


def test_planar_points_are_enough() -> None:
    rng = np.random.default_rng(7)
    R, t = _rot(rng), rng.normal(size=3)
    src = np.c_[rng.normal(size=(8, 2)), np.zeros(8)]
    T, _ = kabsch_umeyama(src, src @ R.T + t)
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-10)
    assert alignment_rank(src) == 2


def test_collinear_points_give_a_valid_fit_and_rank_one() -> None:
    src = np.outer(np.arange(5.0), [1.0, 2.0, 0.5])
    dst = src + np.array([1.0, 0.0, 0.0])
    T, _ = kabsch_umeyama(src, dst)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    np.testing.assert_allclose(apply_alignment(T, 1.0, src), dst, atol=1e-10)
    assert alignment_rank(src) == 1
    assert alignment_rank(np.ones((4, 3))) == 0
    assert alignment_rank(np.random.default_rng(0).normal(size=(5, 3))) == 3


def test_align_poses_keeps_rigid_rotations() -> None:
    rng = np.random.default_rng(8)
    R = _rot(rng)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [1.0, 2.0, 3.0]
    P = np.tile(np.eye(4), (3, 1, 1))
    P[:, :3, 3] = rng.normal(size=(3, 3))
    A = align_poses(T, 2.0, P)
    np.testing.assert_allclose(A[:, :3, :3], np.broadcast_to(R, (3, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(A[:, :3, 3], 2.0 * P[:, :3, 3] @ R.T + T[:3, 3], atol=1e-12)


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match=r"\(N,3\)"):
        kabsch_umeyama(np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"\(N,3\)"):
        kabsch_umeyama(np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(DegenerateAlignmentError):
        kabsch_umeyama(np.zeros((0, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="NaN"):
        kabsch_umeyama(np.full((3, 3), np.nan), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="non-negative"):
        kabsch_umeyama(np.eye(3), np.eye(3), weights=[1.0, -1.0, 1.0])
    with pytest.raises(DegenerateAlignmentError, match="weights are zero"):
        kabsch_umeyama(np.eye(3), np.eye(3), weights=np.zeros(3))
    with pytest.raises(DegenerateAlignmentError, match="coincide"):
        kabsch_umeyama(np.ones((3, 3)), np.eye(3), with_scale=True)
    # a single point: translation only, identity rotation
    T, _ = kabsch_umeyama([[1.0, 2.0, 3.0]], [[2.0, 2.0, 3.0]])
    np.testing.assert_allclose(T[:3, 3] + T[:3, :3] @ [1.0, 2.0, 3.0], [2.0, 2.0, 3.0], atol=1e-12)
