import numpy as np
import pytest

from sgm_odometry.config import RegistrationConfig
from sgm_odometry.geometry.se3 import rotation_angle_rad, se3_inverse, transform_points
from sgm_odometry.registration.fine import prepare_cloud, refine_icp
from sgm_odometry.registration.pipeline import register_pair
from sgm_odometry.types import Instances, Matches

from .synth import observe, se3, structured_scene

P_TARGET = se3(t=(0.0, 0.0, 1.7))  # T_world_lidar of the target scan


@pytest.fixture(scope="module")
def scene():
    return structured_scene(0)


@pytest.fixture(scope="module")
def other_scene():
    # a different street (other width, other objects), seen from the same sensor pose
    pts, cents = structured_scene(11, width_m=22.0, length_m=50.0)
    T = se3(yaw_deg=35.0)
    return transform_points(T, pts), transform_points(T, cents)


def _err(T_est, T_gt):
    E = se3_inverse(T_gt) @ T_est
    return 100 * np.linalg.norm(E[:3, 3]), np.degrees(rotation_angle_rad(E[:3, :3]))


@pytest.mark.parametrize(
    "delta", [se3(yaw_deg=2.0, t=(0.5, 0.3, 0.05), roll_deg=0.3), se3(yaw_deg=-4.0, t=(-0.8, 0.2, -0.05), pitch_deg=0.5)]
)
def test_icp_recovers_small_perturbation(scene, delta):
    pts, _ = scene
    tgt = observe(pts, P_TARGET, 40.0, 0.01, seed=1)
    src = observe(pts, P_TARGET @ delta, 40.0, 0.01, seed=2)  # T_target_source = delta
    res = refine_icp(src, tgt)
    assert res.ok
    rte_cm, rre_deg = _err(res.T_target_source, delta)
    assert rte_cm < 1.0
    assert rre_deg < 0.05
    assert res.fitness > 0.95 and res.structure_overlap > 0.95
    assert res.delta_translation_m == pytest.approx(np.linalg.norm(delta[:3, 3]), abs=0.02)


def test_icp_empty_cloud_is_reported_not_raised(scene):
    tgt = observe(scene[0], P_TARGET, 40.0, 0.01, seed=1)
    res = refine_icp(np.zeros((0, 3)), tgt)
    assert not res.ok and res.reason.startswith("empty_cloud")
    assert res.fitness == 0.0


def test_prepared_clouds_give_the_same_result(scene):
    pts, _ = scene
    delta = se3(yaw_deg=1.0, t=(0.3, 0.0, 0.0))
    tgt = observe(pts, P_TARGET, 40.0, 0.01, seed=1)
    src = observe(pts, P_TARGET @ delta, 40.0, 0.01, seed=2)
    a = refine_icp(src, tgt)
    b = refine_icp(prepare_cloud(src), prepare_cloud(tgt))
    np.testing.assert_allclose(a.T_target_source, b.T_target_source, atol=1e-9)


def _instances(cents):
    m = cents.shape[0]
    return Instances(
        centroids_m=cents,
        class_ids=np.zeros(m, dtype=np.int64),
        class_names=("car",),
        point_counts=np.full(m, 100, dtype=np.int64),
        extents_m=np.ones((m, 3)),
        fps_points_m=np.zeros((m, 8, 3), dtype=np.float32),
        gt_instance_ids=np.full(m, -1, dtype=np.int64),
    )


def _matches(pairs, scores):
    return Matches(np.asarray(pairs, np.int64), np.asarray(scores, float), np.zeros(0, np.int64), np.zeros(0, np.int64))


def test_register_pair_with_instances_accepts_overlapping_pair(scene):
    pts, cents = scene
    delta = se3(yaw_deg=25.0, t=(6.0, -1.0, 0.1))  # too far for ICP alone
    P_s = P_TARGET @ delta
    tgt = observe(pts, P_TARGET, 40.0, 0.01, seed=1)
    src = observe(pts, P_s, 40.0, 0.01, seed=2)
    rng = np.random.default_rng(0)
    c_t = transform_points(se3_inverse(P_TARGET), cents) + rng.normal(0, 0.2, cents.shape)
    c_s = transform_points(se3_inverse(P_s), cents) + rng.normal(0, 0.2, cents.shape)
    n = cents.shape[0]
    pairs = np.column_stack([np.arange(n), np.arange(n)])
    pairs[:6, 1] = rng.permutation(n)[:6]  # ~30 % wrong matches
    res = register_pair(src, tgt, source_instances=_instances(c_s), target_instances=_instances(c_t),
                        matches=_matches(pairs, np.full(n, 0.9)))
    assert res.method == "instances+icp"
    assert res.coarse.success
    assert res.accepted, res.reason
    rte_cm, rre_deg = _err(res.T_target_source, delta)
    assert rte_cm < 1.0 and rre_deg < 0.05
    c_cm, c_deg = _err(res.coarse.T_target_source, delta)
    assert c_cm < 50 and c_deg < 3  # the coarse step alone is already close
    # ICP alone from identity cannot do it (the instances carry this pair)
    plain = register_pair(src, tgt, T_target_source_init=np.eye(4))
    assert _err(plain.T_target_source, delta)[0] > 50


def test_no_overlap_pair_is_not_accepted(scene, other_scene):
    tgt = prepare_cloud(observe(scene[0], P_TARGET, 40.0, 0.01, seed=1))
    src = prepare_cloud(observe(other_scene[0], P_TARGET, 40.0, 0.01, seed=3))
    # from a prior (identity and a few yaws): ICP converges somewhere, the verdict must say no
    for yaw in (0.0, 180.0):
        res = register_pair(src, tgt, T_target_source_init=se3(yaw_deg=yaw))
        assert res.method == "prior+icp"
        assert not res.accepted, (yaw, res.fine)
        assert "structure_overlap" in res.reason
    # from confident but meaningless instance matches
    c_t = transform_points(se3_inverse(P_TARGET), scene[1])
    c_s = transform_points(se3_inverse(P_TARGET), other_scene[1])
    n = min(len(c_t), len(c_s))
    rng = np.random.default_rng(4)
    pairs = np.column_stack([np.arange(n), rng.permutation(n)])
    res = register_pair(src, tgt, source_instances=_instances(c_s), target_instances=_instances(c_t),
                        matches=_matches(pairs, np.full(n, 0.95)))
    assert not res.accepted
    assert res.reason


def test_register_pair_without_any_estimate_is_a_reported_failure(scene):
    tgt = observe(scene[0], P_TARGET, 40.0, 0.01, seed=1)
    res = register_pair(tgt, tgt)
    assert not res.accepted and res.method == "none" and res.fine is None
    two = _instances(np.zeros((2, 3)))
    res = register_pair(tgt, tgt, source_instances=two, target_instances=two,
                        matches=_matches([[0, 0], [1, 1]], [1.0, 1.0]), config=RegistrationConfig())
    assert not res.accepted and res.reason.startswith("too_few_matches")


def test_corridor_is_rejected_as_degenerate():
    # ground + two long walls only: translation along the corridor is unconstrained, ICP can slide
    rng = np.random.default_rng(0)
    g = np.column_stack([rng.uniform(-60, 60, 30000), rng.uniform(-10, 10, 30000), np.zeros(30000)])
    w = np.column_stack([rng.uniform(-60, 60, 12000), np.repeat([-10.0, 10.0], 6000), rng.uniform(0, 8, 12000)])
    pts = np.vstack([g, w])
    tgt = observe(pts, P_TARGET, 40.0, 0.01, seed=1)
    src = observe(pts, P_TARGET @ se3(t=(1.5, 0.0, 0.0)), 40.0, 0.01, seed=2)
    res = register_pair(src, tgt, T_target_source_init=np.eye(4))
    assert res.fine.fitness > 0.9  # it looks perfect by overlap alone
    assert res.fine.translation_constraint < 0.01
    assert not res.accepted and "translation_constraint" in res.reason


def test_icp_rejects_nonfinite_init_and_orthonormalises_init(scene):
    tgt = prepare_cloud(observe(scene[0], P_TARGET, 40.0, 0.01, seed=1))
    bad = np.full((4, 4), np.nan)
    res = refine_icp(tgt, tgt, bad)
    assert not res.ok and res.reason.startswith("bad_init")
    T = se3(yaw_deg=1.0)
    T[:3, :3] *= 1.0 + 1e-6  # slightly off SO(3), like KITTI GT LiDAR poses
    res = refine_icp(tgt, tgt, T)
    R = res.T_target_source[:3, :3]
    assert np.abs(R.T @ R - np.eye(3)).max() < 1e-12


def test_plane_rmse_measures_surface_agreement_not_sampling(scene):
    """Two independent samplings of the same surfaces: point-to-point RMSE is mostly sampling, point to plane
    is small; the same scans 0.3 m off perpendicular to the street's walls raise point to plane."""
    from sgm_odometry.registration.fine import overlap_measures

    pts, _ = scene
    cfg = RegistrationConfig().fine.model_copy(update={"voxel_sizes_m": [1.0, 0.5], "overlap_distance_m": 0.75})
    tgt = prepare_cloud(observe(pts, P_TARGET, 40.0, 0.01, seed=1), cfg)
    src = prepare_cloud(observe(pts, P_TARGET, 40.0, 0.01, seed=2), cfg)
    aligned = overlap_measures(src, tgt, np.eye(4), cfg)
    off = overlap_measures(src, tgt, se3(t=(0.0, 0.3, 0.0)), cfg)
    assert aligned["plane_rmse_m"] < 0.5 * aligned["inlier_rmse_m"]
    assert off["plane_rmse_m"] > aligned["plane_rmse_m"] + 0.05
    res = refine_icp(src, tgt, se3(t=(0.0, 0.3, 0.0)), cfg)
    assert res.plane_rmse_m == pytest.approx(overlap_measures(src, tgt, res.T_target_source, cfg)["plane_rmse_m"])
    assert res.plane_rmse_m < off["plane_rmse_m"]


def test_verdict_checks_plane_rmse_when_configured(scene):
    from dataclasses import replace

    from sgm_odometry.registration.pipeline import verdict

    pts, _ = scene
    tgt = observe(pts, P_TARGET, 40.0, 0.01, seed=1)
    src = observe(pts, P_TARGET @ se3(t=(0.2, 0.0, 0.0)), 40.0, 0.01, seed=2)
    res = refine_icp(src, tgt)
    base = RegistrationConfig(max_rmse_m=None)
    assert verdict(res, None, base)[0]
    bad = replace(res, plane_rmse_m=0.3)
    ok, _, why = verdict(bad, None, base.model_copy(update={"max_plane_rmse_m": 0.16}))
    assert not ok and "plane rmse 0.300 m > 0.16" in why
    assert verdict(bad, None, base)[0]  # off by default
