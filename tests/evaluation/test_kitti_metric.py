"""KITTI devkit metric: analytic cases, a literal loop transcription of evaluate_odometry.cpp, pooling, errors."""

from __future__ import annotations

import numpy as np
import pytest

from sgm_odometry.errors import EvaluationError
from sgm_odometry.evaluation.kitti_metric import (
    DEVKIT_LENGTHS_M,
    concat_segments,
    kitti_metric,
    kitti_segment_errors,
    summarize_segments,
    trajectory_distances_m,
)
from tests.evaluation.synth import drive, perturb, rot_y, straight


def _devkit_loops(G: np.ndarray, E: np.ndarray) -> tuple[float, float, int]:
    """calcSequenceErrors + saveStats written as the C++ loops (float64), as an independent reference."""
    dist = [0.0]
    for i in range(1, len(G)):
        dist.append(dist[-1] + float(np.linalg.norm(G[i - 1, :3, 3] - G[i, :3, 3])))
    t_sum = r_sum = 0.0
    n = 0
    for first in range(0, len(G), 10):
        for length in DEVKIT_LENGTHS_M:
            last = next((i for i in range(first, len(dist)) if dist[i] > dist[first] + length), -1)
            if last == -1:
                continue
            dG = np.linalg.inv(G[first]) @ G[last]
            dE = np.linalg.inv(E[first]) @ E[last]
            err = np.linalg.inv(dE) @ dG
            d = 0.5 * (err[0, 0] + err[1, 1] + err[2, 2] - 1.0)
            r_sum += np.arccos(max(min(d, 1.0), -1.0)) / length
            t_sum += np.linalg.norm(err[:3, 3]) / length
            n += 1
    return t_sum / n, r_sum / n, n


def test_perfect_estimate_has_zero_error() -> None:
    G = drive(600)
    m = kitti_metric(G, G.copy())
    assert m.segments > 0
    assert m.t_err_pct == pytest.approx(0.0, abs=1e-9)
    assert m.r_err_deg_per_100m == pytest.approx(0.0, abs=1e-5)


def test_straight_line_scale_error_is_analytic() -> None:
    G = straight(1000)  # 999 m, 1 m per frame
    E = G.copy()
    E[:, :3, 3] *= 1.02
    seg = kitti_segment_errors(G, E)
    # last frame = first with dist strictly > start + L  ->  L + 1 frames later; error 2 % of L + 1 metres
    np.testing.assert_array_equal(seg.last_frame - seg.first_frame, seg.length_m.astype(int) + 1)
    np.testing.assert_allclose(seg.t_err, 0.02 * (seg.length_m + 1) / seg.length_m, rtol=1e-9)
    # starts every 10th frame with first + L + 1 <= 999
    for L in DEVKIT_LENGTHS_M:
        assert int(np.sum(seg.length_m == L)) == len(range(0, int(999 - L - 1) + 1, 10))
    np.testing.assert_allclose(seg.r_err_rad_per_m, 0.0, atol=1e-12)


def test_constant_yaw_drift_gives_rotation_error() -> None:
    G = straight(500)
    E = G.copy()
    E[:, :3, :3] = rot_y(np.arange(500) * 1e-4)  # 1e-4 rad per frame
    seg = kitti_segment_errors(G, E)
    frames = seg.last_frame - seg.first_frame
    np.testing.assert_allclose(seg.r_err_rad_per_m, 1e-4 * frames / seg.length_m, rtol=1e-6)


def test_matches_literal_devkit_loops_on_a_random_drive() -> None:
    G = drive(1500, seed=3)
    E = perturb(G, seed=4)
    t_ref, r_ref, n_ref = _devkit_loops(G, E)
    seg = kitti_segment_errors(G, E)
    m = summarize_segments(seg)
    assert m.segments == n_ref
    assert m.t_err_pct / 100 == pytest.approx(t_ref, rel=1e-12)
    assert m.r_err_deg_per_100m / (18000 / np.pi) == pytest.approx(r_ref, rel=1e-12)
    # every 10th frame and devkit order (start-major)
    assert np.all(seg.first_frame % 10 == 0) and np.all(np.diff(seg.first_frame) >= 0)


def test_float32_mode_is_close_to_float64() -> None:
    G = drive(1500, seed=5)
    E = perturb(G, seed=6)
    a = kitti_metric(G, E)
    b = kitti_metric(G, E, float32_devkit=True)
    assert b.t_err_pct == pytest.approx(a.t_err_pct, rel=1e-3)
    assert b.r_err_deg_per_100m == pytest.approx(a.r_err_deg_per_100m, rel=1e-2)
    d32 = trajectory_distances_m(G[:, :3, 3], float32_devkit=True)
    assert d32.dtype == np.float32
    np.testing.assert_allclose(d32, trajectory_distances_m(G[:, :3, 3]), rtol=1e-5)


def test_pooling_is_mean_over_all_segments_not_mean_of_means() -> None:
    G1, G2 = drive(1200, seed=7), drive(400, seed=8)
    E1, E2 = perturb(G1, seed=9, sigma_t=0.01), perturb(G2, seed=10, sigma_t=0.2)
    s1, s2 = kitti_segment_errors(G1, E1), kitti_segment_errors(G2, E2)
    pooled = summarize_segments(concat_segments([s1, s2]))
    m1, m2 = summarize_segments(s1), summarize_segments(s2)
    expected = (m1.t_err_pct * m1.segments + m2.t_err_pct * m2.segments) / (m1.segments + m2.segments)
    assert pooled.segments == m1.segments + m2.segments
    assert pooled.t_err_pct == pytest.approx(expected, rel=1e-12)
    assert abs(pooled.t_err_pct - 0.5 * (m1.t_err_pct + m2.t_err_pct)) > 1e-3 * pooled.t_err_pct


def test_per_length_table() -> None:
    G = drive(700, seed=11)  # ~735 m: no 800 m segment
    m = kitti_metric(G, perturb(G, seed=12))
    assert [r["length_m"] for r in m.per_length] == list(DEVKIT_LENGTHS_M)
    assert sum(r["segments"] for r in m.per_length) == m.segments
    longest = [r for r in m.per_length if r["segments"] == 0]
    assert longest and all(np.isnan(r["t_err_pct"]) for r in longest)


def test_short_trajectory_is_a_clear_error() -> None:
    G = straight(80)
    with pytest.raises(EvaluationError, match=r"79\.0 m of GT path.*undefined.*shorter than 100 m"):
        kitti_metric(G, G, what="run.txt")


def test_gaps_start_on_frame_indices_divisible_by_10() -> None:
    G = straight(400)
    keep = np.ones(400, dtype=bool)
    keep[[3, 10, 57]] = False  # frame 10 missing: no segment starts there
    idx = np.flatnonzero(keep)
    seg = kitti_segment_errors(G[keep], G[keep], frame_indices=idx)
    starts = set(idx[seg.first_frame].tolist())
    assert 10 not in starts and 0 in starts and 20 in starts
    assert all(s % 10 == 0 for s in starts)


def test_shape_mismatch() -> None:
    with pytest.raises(EvaluationError, match="equal-length"):
        kitti_segment_errors(straight(10), straight(11))
