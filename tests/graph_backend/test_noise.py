import gtsam
import numpy as np
import pytest

from graph_backend import GraphBackendError, diagonal_noise, pose3_sigmas, robust_noise


def test_pose3_sigmas_rotation_first() -> None:
    s = pose3_sigmas(rot_rad=[0.1, 0.2, 0.3], trans_m=[1.0, 2.0, 3.0])
    np.testing.assert_array_equal(s, [0.1, 0.2, 0.3, 1.0, 2.0, 3.0])
    assert s.dtype == np.float64
    np.testing.assert_array_equal(pose3_sigmas(rot_rad=0.01, trans_m=0.5), [0.01] * 3 + [0.5] * 3)


def test_sigma_order_matches_gtsam_tangent() -> None:
    """A 1 m translation error must be whitened by the translation sigma, a 0.1 rad one by the rotation sigma."""
    noise = diagonal_noise(pose3_sigmas(rot_rad=0.01, trans_m=0.5))
    f = gtsam.BetweenFactorPose3(0, 1, gtsam.Pose3(), noise)
    vals = gtsam.Values()
    vals.insert(0, gtsam.Pose3())
    vals.insert(1, gtsam.Pose3(gtsam.Rot3(), np.array([1.0, 0.0, 0.0])))
    np.testing.assert_allclose(f.whitenedError(vals), [0, 0, 0, 2.0, 0, 0], atol=1e-9)
    vals.update(1, gtsam.Pose3(gtsam.Rot3.Rz(0.1), np.zeros(3)))
    np.testing.assert_allclose(f.whitenedError(vals), [0, 0, 10.0, 0, 0, 0], atol=1e-6)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"rot_rad": 0.0, "trans_m": 1.0},
        {"rot_rad": 0.1, "trans_m": -1.0},
        {"rot_rad": [0.1, 0.1], "trans_m": 1.0},
        {"rot_rad": 0.1, "trans_m": float("nan")},
    ],
)
def test_pose3_sigmas_rejects_bad_values(kwargs: dict) -> None:
    with pytest.raises(GraphBackendError):
        pose3_sigmas(**kwargs)


def test_pose3_sigmas_is_keyword_only() -> None:
    with pytest.raises(TypeError):
        pose3_sigmas(0.1, 1.0)  # type: ignore[misc]


def test_robust_kernels_weights() -> None:
    s = pose3_sigmas(rot_rad=0.01, trans_m=0.1)
    cauchy = robust_noise(s, kernel="cauchy", kernel_param=2.0)
    huber = robust_noise(s, kernel="huber", kernel_param=2.0)
    assert isinstance(cauchy, gtsam.noiseModel.Robust)
    np.testing.assert_allclose(cauchy.noise().sigmas(), s)
    assert cauchy.robust().weight(2.0) == pytest.approx(0.5)  # Cauchy: k^2 / (k^2 + e^2)
    assert cauchy.robust().weight(20.0) == pytest.approx(4.0 / 404.0)
    assert huber.robust().weight(1.0) == pytest.approx(1.0)
    assert huber.robust().weight(8.0) == pytest.approx(0.25)  # Huber: k / |e| beyond k
    plain = robust_noise(s, kernel="none")
    assert not isinstance(plain, gtsam.noiseModel.Robust)
    with pytest.raises(GraphBackendError, match="unknown kernel"):
        robust_noise(s, kernel="tukey")  # type: ignore[arg-type]
    with pytest.raises(GraphBackendError, match="kernel_param"):
        robust_noise(s, kernel="cauchy", kernel_param=0.0)
    with pytest.raises(GraphBackendError, match="6 rotation-first sigmas"):
        diagonal_noise([0.1, 0.1, 0.1])
