import numpy as np



def test_se3_power_fractions_compose_back() -> None:
    from scipy.spatial.transform import Rotation

    from sgm_odometry.geometry.se3 import se3_from_rt, se3_power

    T = se3_from_rt(Rotation.from_euler("zyx", [40.0, 4.0, -2.0], degrees=True).as_matrix(), np.array([3.0, 0.4, -0.1]))
    third = se3_power(T, 1.0 / 3.0)
    np.testing.assert_allclose(third @ third @ third, T, atol=1e-12)
    np.testing.assert_allclose(se3_power(T, 2.0), T @ T, atol=1e-12)
    np.testing.assert_allclose(se3_power(np.eye(4), 0.5), np.eye(4), atol=1e-15)
    # a pure translation splits evenly; a screw motion is not a straight-line split
    P = se3_from_rt(np.eye(3), np.array([4.0, 0.0, 0.0]))
    np.testing.assert_allclose(se3_power(P, 0.25)[:3, 3], [1.0, 0.0, 0.0], atol=1e-12)
    assert not np.allclose(third[:3, 3], T[:3, 3] / 3.0, atol=1e-3)
