"""ATE (none/SE(3)/Sim(3)), RPE per frame and distance, and the pair metrics RTE/RRE/RR/IP/IR."""

from __future__ import annotations

import numpy as np
import pytest

from sgm_odometry.errors import EvaluationError
from sgm_odometry.evaluation.ate import ate, ate_all
from sgm_odometry.evaluation.pairs import (
    euler_xyz_rad,
    inlier_precision,
    inlier_recall,
    pair_metrics,
    registration_recall,
    rotation_angle_robust_rad,
    rre_euler_sum_deg,
    rre_geodesic_deg,
    rte_m,
)
from sgm_odometry.evaluation.rpe import rpe_distance, rpe_frames
from tests.evaluation.synth import drive, perturb, rot_y


def _rigid(yaw: float, t: list[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rot_y(yaw)[0]
    T[:3, 3] = t
    return T


def test_ate_alignments() -> None:
    G = drive(300, seed=2)
    T = _rigid(0.3, [5.0, -1.0, 2.0])
    E = T @ G  # same trajectory in another world frame
    res = ate_all(G[:, :3, 3], E[:, :3, 3])
    assert res["none"].rmse_m > 1.0
    assert res["se3"].rmse_m < 1e-9 and res["sim3"].rmse_m < 1e-9
    np.testing.assert_allclose(res["se3"].aligned(E), G, atol=1e-9)
    Es = E.copy()
    Es[:, :3, 3] *= 0.5  # and a scale
    res = ate_all(G[:, :3, 3], Es[:, :3, 3])
    assert res["se3"].rmse_m > 1.0
    assert res["sim3"].rmse_m < 1e-9 and res["sim3"].scale == pytest.approx(2.0)


def test_ate_statistics_and_errors() -> None:
    g = np.zeros((4, 3))
    e = np.array([[1.0, 0, 0], [0, 2.0, 0], [0, 0, 2.0], [0, 0, 0]])
    r = ate(g, e, "none")
    assert r.rmse_m == pytest.approx(np.sqrt(9 / 4)) and r.max_m == 2.0 and r.mean_m == pytest.approx(1.25)
    with pytest.raises(EvaluationError, match="alignment"):
        ate(g, e, "affine")  # type: ignore[arg-type]
    with pytest.raises(EvaluationError, match=r"\(N,3\)"):
        ate(g, e[:3])


def test_rpe_frames_is_rigid_invariant_and_measures_noise() -> None:
    G = drive(200, seed=3)
    E = perturb(G, seed=4, sigma_t=0.05, sigma_r=0.01)
    r = rpe_frames(G, E)
    assert len(r) == 199 and 0.02 < float(np.mean(r.trans_m)) < 0.2
    r2 = rpe_frames(G, _rigid(1.0, [3.0, 4.0, 5.0]) @ E)
    np.testing.assert_allclose(r2.trans_m, r.trans_m, atol=1e-9)
    np.testing.assert_allclose(r2.rot_deg, r.rot_deg, atol=1e-7)
    assert len(rpe_frames(G, E, delta=10)) == 190
    assert rpe_frames(G, G).stats()["trans_m_max"] < 1e-12


def test_rpe_distance_uses_devkit_segments() -> None:
    G = drive(400, seed=5)
    E = perturb(G, seed=6)
    by_d = rpe_distance(G, E, distances_m=(100.0, 200.0))
    assert set(by_d) == {100.0, 200.0}
    assert len(by_d[100.0]) > len(by_d[200.0]) > 0
    assert np.mean(by_d[200.0].trans_m) > np.mean(by_d[100.0].trans_m)  # drift grows with distance


def test_robust_angle_matches_acos_and_handles_small_angles() -> None:
    R = rot_y(np.array([0.0, 1e-6, 0.1, 1.0, 3.0]))
    np.testing.assert_allclose(rotation_angle_robust_rad(R), [0.0, 1e-6, 0.1, 1.0, 3.0], atol=1e-12)
    noisy = R[1] + 1e-9  # acos((tr-1)/2) would be off by ~50 %
    assert rotation_angle_robust_rad(noisy) == pytest.approx(1e-6, rel=1e-2)


def test_rre_rte_rr() -> None:
    T_gt = np.stack([np.eye(4)] * 3)
    T_est = np.stack([_rigid(np.radians(3.0), [1.0, 0.0, 0.0]), _rigid(np.radians(6.0), [0.0, 0.0, 0.0]),
                      _rigid(0.0, [0.0, 3.0, 0.0])])
    np.testing.assert_allclose(rte_m(T_gt, T_est), [1.0, 0.0, 3.0])
    np.testing.assert_allclose(rre_geodesic_deg(T_gt, T_est), [3.0, 6.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(rre_euler_sum_deg(T_gt, T_est), [3.0, 6.0, 0.0], atol=1e-9)  # single-axis: same
    assert registration_recall(T_gt, T_est) == pytest.approx(1 / 3)
    m = pair_metrics(T_gt, T_est)
    np.testing.assert_array_equal(m["success"], [True, False, False])
    assert np.isnan(registration_recall(np.zeros((0, 4, 4)), np.zeros((0, 4, 4))))


def test_euler_sum_exceeds_geodesic_for_mixed_rotation() -> None:
    a = np.radians(2.0)
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = Rz @ Rx
    np.testing.assert_allclose(np.degrees(euler_xyz_rad(T[:3, :3])), [2.0, 0.0, 2.0], atol=1e-9)
    s = rre_euler_sum_deg(np.eye(4), T)[0]
    g = rre_geodesic_deg(np.eye(4), T)[0]
    assert s == pytest.approx(4.0) and 2.0 < g < s


def test_inlier_precision_and_recall() -> None:
    rng = np.random.default_rng(0)
    T = _rigid(0.5, [2.0, 0.0, 1.0])
    src = rng.normal(size=(10, 3)) * 10
    tgt = src @ T[:3, :3].T + T[:3, 3]
    tgt[:3] += np.array([0.0, 0.0, 1.5])  # 3 of 10 off by 1.5 m > beta
    tgt[3] += np.array([0.0, 0.0, 0.9])  # within beta
    assert inlier_precision(src, tgt, T) == pytest.approx(0.7)
    assert inlier_precision(src, tgt, T, beta_m=2.0) == pytest.approx(1.0)
    assert np.isnan(inlier_precision(np.zeros((0, 3)), np.zeros((0, 3)), T))
    gt_pairs = np.array([[0, 0], [1, 1], [2, 2], [3, 3]])
    assert inlier_recall(np.array([[0, 0], [1, 2], [3, 3], [9, 9]]), gt_pairs) == pytest.approx(0.5)
    assert inlier_recall(np.zeros((0, 2)), gt_pairs) == 0.0
    assert np.isnan(inlier_recall(gt_pairs, np.zeros((0, 2))))


def test_evaluate_poses_in_memory() -> None:
    from sgm_odometry.evaluation import evaluate_poses

    G = drive(400, seed=7)
    s = evaluate_poses(G, perturb(G, seed=8), name="run")
    assert s["segments"] > 0 and s["t_err_pct"] > 0 and set(s["ate_m"]) == {"none", "se3", "sim3"}
    short = evaluate_poses(G[:50], G[:50])
    assert short["t_err_pct"] is None and short["ate_m"]["se3"] < 1e-9
    with pytest.raises(EvaluationError, match="49 poses but GT has 50"):
        evaluate_poses(G[:50], G[:49])


def test_motion_statistics_tell_white_noise_from_smooth_motion() -> None:
    from scipy.spatial.transform import Rotation

    from sgm_odometry.evaluation.motion import motion_statistics

    n = 400
    rng = np.random.default_rng(0)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = 0.8 * np.arange(n)  # 8 m/s along x
    smooth = np.radians(0.2) * np.sin(2 * np.pi * 0.9 * 0.1 * np.arange(n))
    T[:, :3, :3] = Rotation.from_euler("x", smooth[:, None]).as_matrix()  # roll only
    s = motion_statistics(T)
    assert s.frames == n - 2 and s.step_m == pytest.approx(0.8)
    assert s.cv_pitch_deg < 1e-9 and s.cv_yaw_deg < 1e-9 and s.cv_translation_m < 1e-9
    # second difference of a 0.9 Hz sine at 10 Hz: 4 sin^2(pi 0.09) x amplitude at most
    assert 0.0 < s.cv_roll_deg <= 4 * np.sin(np.pi * 0.09) ** 2 * 0.2 + 1e-9
    T[:, :3, :3] = Rotation.from_euler("x", np.radians(0.2) * rng.standard_normal((n, 1))).as_matrix()
    assert motion_statistics(T).cv_roll_deg > 3 * s.cv_roll_deg
    T[:, 0, 3] = 0.0  # standing still everywhere
    with pytest.raises(ValueError, match="no frame moves"):
        motion_statistics(T)
    with pytest.raises(ValueError, match="N >= 3"):
        motion_statistics(T[:2])
