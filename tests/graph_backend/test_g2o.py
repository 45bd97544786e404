from pathlib import Path

import gtsam
import numpy as np
import pytest

from graph_backend import GraphBackendError, pose3_sigmas, read_g2o
from tests.graph_backend.sim import FALSE_I, FALSE_J, LOOP_SIGMAS, ODOM_SIGMAS, build_graph, make_scenario


def test_g2o_round_trip(tmp_path: Path) -> None:
    sc = make_scenario(ODOM_SIGMAS, LOOP_SIGMAS, seed=2)
    g, false_h = build_graph(sc, false_loop=(FALSE_I, FALSE_J))
    est = g.optimize_batch()
    g.remove_loop(false_h)  # removed loops are not exported
    path = tmp_path / "graph.g2o"
    g.export_g2o(path)

    r = read_g2o(path)
    n = len(sc.gt)
    np.testing.assert_array_equal(r.keys, np.arange(n))
    np.testing.assert_allclose(r.poses, est, atol=1e-12)  # full precision, not writeG2o's 6 digits
    assert r.edges.shape == (n - 1 + len(sc.loops), 2)
    np.testing.assert_array_equal(r.edges[: n - 1], np.stack([np.arange(n - 1), np.arange(1, n)], axis=1))
    np.testing.assert_allclose(r.T_i_j[: n - 1], sc.odom, atol=1e-12)
    loops_in_file = {tuple(e) for e in r.edges[n - 1 :].tolist()}
    assert loops_in_file == {(i, j) for i, j, _ in sc.loops}
    # information matrices: g2o stores translation first; sigmas come back rotation first
    np.testing.assert_allclose(r.sigmas[: n - 1], np.tile(ODOM_SIGMAS, (n - 1, 1)), rtol=1e-9)
    np.testing.assert_allclose(r.sigmas[n - 1 :], np.tile(LOOP_SIGMAS, (len(sc.loops), 1)), rtol=1e-9)


def test_g2o_translation_first_on_disk(tmp_path: Path) -> None:
    """The EDGE line must carry 1/trans_sigma^2 first (g2o order) although gtsam is rotation first."""
    from graph_backend import PoseGraph

    g = PoseGraph()
    step = np.eye(4)
    step[0, 3] = 1.0
    g.add_odometry(0, 1, step, pose3_sigmas(rot_rad=0.1, trans_m=0.5))
    g.export_g2o(tmp_path / "a.g2o")
    edge = [ln for ln in (tmp_path / "a.g2o").read_text().splitlines() if ln.startswith("EDGE_SE3:QUAT")]
    assert len(edge) == 1
    info = [float(x) for x in edge[0].split()[10:]]  # upper triangle of the 6x6 information
    assert len(info) == 21
    assert info[0] == pytest.approx(4.0) and info[15] == pytest.approx(100.0)  # (t,t) then (r,r)
    # and gtsam's own reader agrees
    graph, values = gtsam.readG2o(str(tmp_path / "a.g2o"), True)
    f = graph.at(0)
    np.testing.assert_allclose(np.sqrt(np.diag(f.noiseModel().covariance())), [0.1] * 3 + [0.5] * 3, rtol=1e-9)
    assert values.size() == 2


def test_g2o_errors(tmp_path: Path) -> None:
    from graph_backend import PoseGraph

    g = PoseGraph()
    g.add_first_pose(0)
    with pytest.raises(GraphBackendError, match="does not exist; create it first"):
        g.export_g2o(tmp_path / "missing" / "x.g2o")
    with pytest.raises(GraphBackendError, match="does not exist"):
        read_g2o(tmp_path / "nope.g2o")
