import numpy as np
import pytest

from graph_backend import CHI2_6DOF_999_SQRT, GraphBackendError, LoopHandle, PoseGraph, pose3_sigmas
from tests.graph_backend.sim import (
    FALSE_I,
    FALSE_J,
    LOOP_SIGMAS,
    ODOM_SIGMAS,
    build_graph,
    make_scenario,
    position_rmse_m,
)


@pytest.fixture(scope="module")
def scenario():
    return make_scenario(ODOM_SIGMAS, LOOP_SIGMAS, seed=0)


def test_false_loop_is_far_apart(scenario) -> None:
    d = np.linalg.norm(scenario.gt[FALSE_I, :3, 3] - scenario.gt[FALSE_J, :3, 3])
    assert d > 50.0


@pytest.mark.parametrize("seed", [0, 1])
def test_true_loops_reduce_ate(seed: int) -> None:
    sc = make_scenario(ODOM_SIGMAS, LOOP_SIGMAS, seed=seed)
    g, _ = build_graph(sc, true_loops=True)
    dead_reckoning = position_rmse_m(g.poses(), sc.gt)  # nothing optimised yet: initial guesses
    est = g.optimize_batch()
    closed = position_rmse_m(est, sc.gt)
    assert dead_reckoning > 1.0, "scenario too easy to show an effect"
    assert closed < 0.25 * dead_reckoning, (dead_reckoning, closed)
    res = g.loop_residuals()
    assert len(res) == 16 and not any(r.is_outlier for r in res)


def test_cauchy_rejects_planted_false_loop(scenario) -> None:
    g_true, _ = build_graph(scenario)
    ref = position_rmse_m(g_true.optimize_batch(), scenario.gt)

    g, false_h = build_graph(scenario, false_loop=(FALSE_I, FALSE_J), kernel="cauchy")
    est = g.optimize_batch()
    assert position_rmse_m(est, scenario.gt) < 1.1 * ref + 0.02
    res = {r.handle: r for r in g.loop_residuals()}
    bad = res[false_h]
    assert bad.is_outlier and bad.whitened_error > 100 * CHI2_6DOF_999_SQRT
    assert bad.weight < 1e-3
    assert bad.trans_err_m > 50.0  # the optimised graph keeps the frames ~56 m apart
    true_res = [r for h, r in res.items() if h != false_h]
    assert not any(r.is_outlier for r in true_res)
    assert min(r.weight for r in true_res) > 0.3

    # prune flags exactly the false loop; the re-optimised trajectory matches the true-loops-only one
    assert g.prune_outlier_loops() == [false_h]
    est2 = g.optimize_batch()
    np.testing.assert_allclose(est2[:, :3, 3], g_true.poses()[:, :3, 3], atol=0.02)
    assert not g.loop_residual(false_h).active


def test_same_false_loop_without_kernel_wrecks_trajectory(scenario) -> None:
    """Control: the planted loop is harmful, so the robust test above can fail."""
    g, _ = build_graph(scenario, false_loop=(FALSE_I, FALSE_J), kernel="none")
    assert position_rmse_m(g.optimize_batch(), scenario.gt) > 10.0


def test_false_loop_alone_is_rejected(scenario) -> None:
    g_dr, _ = build_graph(scenario, true_loops=False)
    dr = position_rmse_m(g_dr.poses(), scenario.gt)
    g, false_h = build_graph(scenario, true_loops=False, false_loop=(FALSE_I, FALSE_J))
    est = g.optimize_batch()
    assert abs(position_rmse_m(est, scenario.gt) - dr) < 0.1 * dr
    assert g.loop_residual(false_h).is_outlier


def _max_gaps(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    cos = (np.einsum("nij,nij->n", a[:, :3, :3], b[:, :3, :3]) - 1.0) / 2.0
    return float(np.abs(a[:, :3, 3] - b[:, :3, 3]).max()), float(np.arccos(np.clip(cos, -1, 1)).max())


@pytest.mark.parametrize(
    ("graph_kwargs", "max_pos_m", "max_rot_rad"),
    [
        ({}, 0.1, 4e-3),  # defaults: relinearize_threshold 0.05 bounds the lag behind the optimum
        ({"relinearize_threshold": 0.01, "relinearize_skip": 1}, 0.02, 5e-4),
    ],
)
def test_isam2_matches_batch(scenario, graph_kwargs: dict, max_pos_m: float, max_rot_rad: float) -> None:
    g, false_h = build_graph(scenario, false_loop=(FALSE_I, FALSE_J), incremental=True, **graph_kwargs)
    inc = g.update()
    assert inc.shape == (len(scenario.gt), 4, 4) and inc.dtype == np.float64
    assert g.loop_residual(false_h).is_outlier
    batch = g.optimize_batch(from_initial=True)
    pos_gap, rot_gap = _max_gaps(inc, batch)
    assert pos_gap < max_pos_m and rot_gap < max_rot_rad, (pos_gap, rot_gap)
    dead_reckoning = build_graph(scenario, true_loops=False)[0].poses()
    ate_inc, ate_batch = position_rmse_m(inc, scenario.gt), position_rmse_m(batch, scenario.gt)
    assert ate_inc < 0.25 * position_rmse_m(dead_reckoning, scenario.gt)
    assert abs(ate_inc - ate_batch) < 0.1 * ate_batch


def test_isam2_loop_removal(scenario) -> None:
    g_true, _ = build_graph(scenario, incremental=True)
    ref = g_true.update()
    g, false_h = build_graph(scenario, false_loop=(FALSE_I, FALSE_J), kernel="none", incremental=True)
    wrecked = g.update()
    assert np.abs(wrecked[:, :3, 3] - ref[:, :3, 3]).max() > 10.0
    g.remove_loop(false_h)
    for _ in range(3):
        fixed = g.update()
    assert np.abs(fixed[:, :3, 3] - ref[:, :3, 3]).max() < 0.05
    assert len(g.loops) == 17 and not g.loop_residual(false_h).active


def test_first_pose_fixed_sparse_keys_and_frames() -> None:
    T0 = np.eye(4)
    T0[:3, :3] = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    T0[:3, 3] = [10.0, -5.0, 2.0]
    step = np.eye(4)
    step[0, 3] = 2.0  # 2 m forward along the frame's x axis
    sig = pose3_sigmas(rot_rad=0.01, trans_m=0.05)
    g = PoseGraph()
    g.add_first_pose(100, T0)
    for a, b in [(100, 105), (105, 110), (110, 120)]:
        g.add_odometry(a, b, step, sig)
    # T_i_j maps j into i: frame 120 is 6 m ahead of frame 100 along frame 100's x
    loop = np.eye(4)
    loop[0, 3] = -6.5
    h = g.add_loop(120, 100, loop, sig, kernel="none")
    assert isinstance(h, LoopHandle) and (h.i, h.j) == (120, 100)
    P = g.update()
    np.testing.assert_array_equal(g.keys(), [100, 105, 110, 120])
    np.testing.assert_allclose(P[0], T0, atol=1e-6)
    np.testing.assert_allclose(g.pose(100), T0, atol=1e-6)
    # world heading of frame 100 is +y: the chain moves along world +y, shortened by the loop
    assert P[3, 1, 3] - T0[1, 3] == pytest.approx(6.0 + 0.5 * 3 / 4, abs=0.05)
    assert abs(P[3, 0, 3] - T0[0, 3]) < 1e-6
    r = g.loop_residual(h)
    assert r.weight == 1.0 and r.trans_err_m > 0.0


def test_first_odometry_anchors_identity_and_poses_before_update() -> None:
    g = PoseGraph()
    assert g.update().shape == (0, 4, 4)
    step = np.eye(4)
    step[1, 3] = 1.0
    sig = pose3_sigmas(rot_rad=0.01, trans_m=0.05)
    g.add_odometry(0, 1, step, sig)
    g.add_odometry(1, 2, step, sig)
    P = g.poses()  # before any update: dead-reckoning guesses
    np.testing.assert_allclose(P[:, 1, 3], [0.0, 1.0, 2.0])
    assert g.update(return_poses=False) is None
    np.testing.assert_allclose(g.pose(2)[:3, 3], [0.0, 2.0, 0.0], atol=1e-9)
    assert g.num_poses == 3 and g.total_error() < 1e-12


def test_bad_input_raises() -> None:
    sig = pose3_sigmas(rot_rad=0.01, trans_m=0.05)
    g = PoseGraph()
    g.add_first_pose(0)
    with pytest.raises(GraphBackendError, match="frame 3 is not in the graph"):
        g.add_odometry(3, 4, np.eye(4), sig)
    with pytest.raises(GraphBackendError, match="frame 7 is not in the graph"):
        g.add_loop(0, 7, np.eye(4), sig)
    with pytest.raises(GraphBackendError, match=r"\(4,4\)"):
        g.add_odometry(0, 1, np.eye(3), sig)
    with pytest.raises(GraphBackendError, match="not a rotation"):
        g.add_odometry(0, 1, np.diag([2.0, 1.0, 1.0, 1.0]), sig)
    with pytest.raises(GraphBackendError, match="rotation-first"):
        g.add_odometry(0, 1, np.eye(4), sig[:3])
    with pytest.raises(GraphBackendError, match="already has a first pose"):
        g.add_first_pose(5)
    with pytest.raises(GraphBackendError, match="non-negative integer"):
        g.add_odometry(0, -1, np.eye(4), sig)
    with pytest.raises(GraphBackendError, match="unknown loop handle"):
        g.remove_loop(LoopHandle(0, 0, 1))
