import numpy as np
import pytest

from sgm_odometry.config import CoarseRegistrationConfig
from sgm_odometry.geometry.se3 import rotation_angle_rad, se3_inverse
from sgm_odometry.registration.coarse import ransac_kabsch, register_instances
from sgm_odometry.types import Instances, Matches

from .synth import se3


def _instances(centroids, class_ids, n_classes=3):
    m = centroids.shape[0]
    return Instances(
        centroids_m=np.asarray(centroids, dtype=np.float64),
        class_ids=np.asarray(class_ids, dtype=np.int64),
        class_names=tuple(f"c{i}" for i in range(n_classes)),
        point_counts=np.full(m, 100, dtype=np.int64),
        extents_m=np.ones((m, 3)),
        fps_points_m=np.zeros((m, 8, 3), dtype=np.float32),
        gt_instance_ids=np.full(m, -1, dtype=np.int64),
    )


def _noisy_matches(seed, n=40, outlier_frac=0.4, noise_m=0.05):
    rng = np.random.default_rng(seed)
    src = np.column_stack([rng.uniform(-40, 40, n), rng.uniform(-40, 40, n), rng.uniform(-1, 3, n)])
    T = se3(yaw_deg=rng.uniform(-180, 180), t=rng.uniform(-10, 10, 3), roll_deg=1.0, pitch_deg=-2.0)
    dst = src @ T[:3, :3].T + T[:3, 3] + rng.normal(0, noise_m, (n, 3))
    n_out = int(round(outlier_frac * n))
    out = rng.choice(n, n_out, replace=False)
    dst[out] = np.column_stack([rng.uniform(-40, 40, n_out), rng.uniform(-40, 40, n_out), rng.uniform(-1, 3, n_out)])
    # outliers far enough from their true position to be real outliers
    is_out = np.zeros(n, bool)
    is_out[out] = np.linalg.norm(dst[out] - (src[out] @ T[:3, :3].T + T[:3, 3]), axis=1) > 1.0
    return src, dst, T, is_out


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_recovers_transform_with_40pct_outliers(seed):
    src, dst, T, is_out = _noisy_matches(seed)
    scores = np.random.default_rng(seed).uniform(0.7, 1.0, src.shape[0])
    res = ransac_kabsch(src, dst, scores, CoarseRegistrationConfig(seed=seed))
    assert res.success, res.reason
    E = se3_inverse(T) @ res.T_target_source
    assert np.linalg.norm(E[:3, 3]) < 0.1
    assert np.degrees(rotation_angle_rad(E[:3, :3])) < 0.3
    inl = np.zeros(src.shape[0], bool)
    inl[res.inlier_indices] = True
    assert np.all(inl[~is_out]), "every true inlier is found"
    assert not np.any(inl & is_out), "no outlier is kept"
    assert res.n_inliers == int((~is_out).sum())
    assert res.inlier_ratio == pytest.approx(res.n_inliers / src.shape[0])
    assert 0.0 < res.rmse_m < 0.15
    assert res.reason is None


def test_irls_shrinks_the_pull_of_wrong_matches_inside_the_inlier_threshold():
    rng = np.random.default_rng(9)
    n = 12  # few matches, as between instance sets; two of them wrong by 0.7-0.9 m (inside the 1 m threshold)
    src = np.column_stack([rng.uniform(-30, 30, n), rng.uniform(-30, 30, n), rng.uniform(-1, 3, n)])
    T = se3(yaw_deg=35.0, t=[4.0, -2.0, 0.3])
    dst = src @ T[:3, :3].T + T[:3, 3] + rng.normal(0, 0.03, (n, 3))
    dst[[2, 7]] += np.array([[0.9, 0.0, 0.0], [0.0, -0.7, 0.0]])
    errs = {}
    for it in (0, 5):
        res = ransac_kabsch(src, dst, None, CoarseRegistrationConfig(irls_iterations=it, irls_scale_m=0.3))
        assert res.success and res.n_inliers == n  # the wrong matches stay inliers either way
        E = se3_inverse(T) @ res.T_target_source
        errs[it] = (np.linalg.norm(E[:3, 3]), np.degrees(rotation_angle_rad(E[:3, :3])))
    assert errs[5][0] < 0.5 * errs[0][0] and errs[5][1] < errs[0][1]


def test_is_deterministic_for_a_seed():
    src, dst, _, _ = _noisy_matches(7, n=80)
    a = ransac_kabsch(src, dst, None, CoarseRegistrationConfig(seed=3, ransac_hypotheses=200))
    b = ransac_kabsch(src, dst, None, CoarseRegistrationConfig(seed=3, ransac_hypotheses=200))
    np.testing.assert_array_equal(a.T_target_source, b.T_target_source)
    np.testing.assert_array_equal(a.inlier_indices, b.inlier_indices)


@pytest.mark.parametrize("n", [0, 1, 2])
def test_fewer_than_three_matches_is_a_reported_failure(n):
    rng = np.random.default_rng(0)
    res = ransac_kabsch(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))
    assert not res.success
    assert res.reason.startswith("too_few_matches")
    np.testing.assert_array_equal(res.T_target_source, np.eye(4))
    assert res.inlier_indices.size == 0


def test_collinear_centroids_are_a_reported_failure():
    rng = np.random.default_rng(1)
    s = rng.uniform(-30, 30, 12)
    src = np.column_stack([s, 0.5 * s, np.zeros_like(s)]) + rng.normal(0, 1e-3, (12, 3))
    T = se3(yaw_deg=20, t=(1, 2, 0))
    dst = src @ T[:3, :3].T + T[:3, 3]
    res = ransac_kabsch(src, dst)
    assert not res.success
    assert res.reason.startswith("degenerate_collinear")


def test_collinear_inlier_set_is_rejected():
    # 10 exact correspondences on a line + 4 scattered outliers: the full set is not collinear, but the only
    # consistent subset is, so no reliable transform exists
    rng = np.random.default_rng(2)
    s = np.linspace(-20, 20, 10)
    line = np.column_stack([s, np.zeros_like(s), np.zeros_like(s)])
    T = se3(yaw_deg=10, t=(3, 0, 0))
    src = np.vstack([line, rng.uniform(-20, 20, (4, 3))])
    dst = np.vstack([line @ T[:3, :3].T + T[:3, 3], rng.uniform(-20, 20, (4, 3))])
    res = ransac_kabsch(src, dst, None, CoarseRegistrationConfig(min_inliers=4))
    assert not res.success
    assert res.reason.split(":")[0] in {"degenerate_collinear", "no_valid_sample", "too_few_inliers"}


def test_line_plus_one_point_is_collinear():
    # 10 matches on a line and one exact match off it: the rotation about the line hinges on one match
    s = np.linspace(-20, 20, 10)
    src = np.vstack([np.column_stack([s, np.zeros_like(s), np.zeros_like(s)]), [[0.0, 6.0, 0.0]]])
    T = se3(yaw_deg=10, t=(3, 0, 0))
    dst = src @ T[:3, :3].T + T[:3, 3]
    res = ransac_kabsch(src, dst, None, CoarseRegistrationConfig(min_triangle_area_m2=0.0))
    assert not res.success
    assert res.reason.startswith("degenerate_collinear")


def test_random_matches_give_too_few_inliers():
    rng = np.random.default_rng(3)
    src = rng.uniform(-40, 40, (30, 3))
    dst = rng.uniform(-40, 40, (30, 3))
    res = ransac_kabsch(src, dst, None, CoarseRegistrationConfig(min_inliers=5))
    assert not res.success
    assert res.reason.split(":")[0] in {"too_few_inliers", "no_valid_sample"}


def test_nonfinite_input_is_reported():
    src = np.ones((5, 3))
    src[2, 1] = np.nan
    res = ransac_kabsch(src, np.ones((5, 3)))
    assert not res.success and res.reason.startswith("bad_input")


def test_register_instances_drops_cross_class_matches_and_indexes_match_rows():
    src, dst, T, is_out = _noisy_matches(5, n=30, outlier_frac=0.0, noise_m=0.02)
    cls = np.arange(30) % 3
    cls_dst = cls.copy()
    wrong = np.array([1, 4, 7])
    cls_dst[wrong] = (cls_dst[wrong] + 1) % 3  # same geometry, different class: must not be used
    dst[wrong] += 5.0  # and geometrically wrong, so keeping them would be visible
    # shuffle target order so match indices matter
    perm = np.random.default_rng(0).permutation(30)
    X = _instances(src, cls)
    Y = _instances(dst[perm], cls_dst[perm])
    inv = np.argsort(perm)
    pairs = np.column_stack([np.arange(30), inv])
    m = Matches(pairs=pairs, scores=np.ones(30), unmatched_x=np.zeros(0, np.int64), unmatched_y=np.zeros(0, np.int64))
    res = register_instances(X, Y, m, CoarseRegistrationConfig(require_same_class=True))
    assert res.success
    assert res.n_correspondences == 27
    assert not set(wrong.tolist()) & set(res.inlier_indices.tolist())
    assert res.n_inliers == 27
    E = se3_inverse(T) @ res.T_target_source
    assert np.linalg.norm(E[:3, 3]) < 0.05


def test_register_instances_reports_bad_indices():
    X = _instances(np.zeros((3, 3)), [0, 0, 0])
    m = Matches(pairs=np.array([[0, 5], [1, 1], [2, 2]]), scores=np.ones(3),
                unmatched_x=np.zeros(0, np.int64), unmatched_y=np.zeros(0, np.int64))
    res = register_instances(X, X, m)
    assert not res.success and res.reason.startswith("bad_input")
