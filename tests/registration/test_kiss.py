import numpy as np
import pytest

from sgm_odometry.config import KissIcpConfig
from sgm_odometry.errors import RegistrationError
from sgm_odometry.geometry.se3 import rotation_angle_rad, se3_inverse
from sgm_odometry.registration.kiss import KissOdometry, make_kiss_config

from .synth import observe, se3, structured_scene

CFG = KissIcpConfig(max_threads=1, max_range_m=50.0)


@pytest.fixture(scope="module")
def sequence():
    """12 scans along a street: 1 m/frame forward, slowly turning; T_world_lidar GT of frame 0 = start."""
    pts, _ = structured_scene(3, length_m=120.0, n_boxes=40, n_poles=30)
    poses = np.stack([se3(yaw_deg=0.5 * i, t=(-30.0 + 1.0 * i, 0.02 * i * i, 1.7)) for i in range(12)])
    scans = [observe(pts, P, 40.0, 0.01, seed=100 + i) for i, P in enumerate(poses)]
    gt_rel = se3_inverse(poses[0]) @ poses  # odometry frame = first scan
    return scans, gt_rel


def _err(T, T_gt):
    E = se3_inverse(T_gt) @ T
    return np.linalg.norm(E[:3, 3]), np.degrees(rotation_angle_rad(E[:3, :3]))


def test_config_comes_from_load_config():
    k = make_kiss_config(CFG)
    assert k.mapping.voxel_size == pytest.approx(0.5)  # max_range / 100 when unset
    assert k.data.deskew is False
    k2 = make_kiss_config(KissIcpConfig(voxel_size_m=0.8))
    assert k2.mapping.voxel_size == pytest.approx(0.8)


def test_tracks_sequence_and_equals_plain_kiss_icp(sequence):
    from kiss_icp.kiss_icp import KissICP

    scans, gt = sequence
    odo = KissOdometry(CFG)
    ref = KissICP(make_kiss_config(CFG))
    for i, s in enumerate(scans):
        T = odo.register(s)
        ref.register_frame(s, np.array([]))
        np.testing.assert_allclose(T, ref.last_pose, atol=1e-9)
        t_err, r_err = _err(T, gt[i])
        assert t_err < 0.05 and r_err < 0.2, (i, t_err, r_err)
    assert odo.n_frames == len(scans)


def test_correction_moves_map_and_motion_model(sequence):
    scans, gt = sequence
    # frames 0..5 are never registered by KISS-ICP: the front end supplies their poses (here: GT)
    odo = KissOdometry(CFG)
    for i in range(6):
        odo.correct(gt[i], scans[i])
    np.testing.assert_allclose(odo.T_world_lidar, gt[5], atol=1e-12)
    np.testing.assert_allclose(odo.last_delta(), se3_inverse(gt[4]) @ gt[5], atol=1e-12)
    np.testing.assert_allclose(odo.predict(), gt[5] @ se3_inverse(gt[4]) @ gt[5], atol=1e-12)
    # the next registration starts from the corrected pose and lands on the truth
    est = odo.estimate(scans[6])
    np.testing.assert_allclose(est.T_prediction, gt[5] @ se3_inverse(gt[4]) @ gt[5], atol=1e-12)
    assert _err(est.T_world_lidar, gt[6])[0] < 0.05


def test_register_then_correct_continues_from_the_chosen_pose(sequence):
    scans, gt = sequence
    odo = KissOdometry(CFG)
    for i in range(4):
        odo.register(scans[i])
    T3 = odo.T_world_lidar  # KISS pose of frame 3 (committed at the next register)
    T4_kiss = odo.register(scans[4])
    # the front end picks another pose for frame 4: shifted 0.4 m sideways and 2 deg in yaw
    T4_chosen = T4_kiss @ se3(yaw_deg=2.0, t=(0.0, 0.4, 0.0))
    odo.correct(T4_chosen)
    assert not odo.has_pending
    np.testing.assert_allclose(odo.T_world_lidar, T4_chosen, atol=1e-12)
    np.testing.assert_allclose(odo.last_delta(), se3_inverse(T3) @ T4_chosen, atol=1e-12)
    est = odo.estimate(scans[5])
    np.testing.assert_allclose(est.T_prediction, T4_chosen @ se3_inverse(T3) @ T4_chosen, atol=1e-12)
    # registration still converges onto the consistent part of the map (frames 0-3)
    assert _err(est.T_world_lidar, gt[5])[0] < 0.5


def test_correction_into_another_world_frame_is_seamless(sequence):
    """The front end's world frame differs from KISS's by a rigid offset: after correcting every frame into it,
    KISS-ICP's own registrations come out in that frame too (so switching back is seamless)."""
    scans, gt = sequence
    W = se3(yaw_deg=40.0, t=(100.0, -20.0, 3.0))  # T_frontend_kiss
    odo = KissOdometry(CFG)
    for i in range(4):
        T = odo.register(scans[i])
        odo.correct(W @ gt[i] if i else W)  # front end's pose of frame i
    for i in range(4, 8):
        T = odo.register(scans[i])  # no correction: KISS carries on alone
        t_err, r_err = _err(T, W @ gt[i])
        assert t_err < 0.05 and r_err < 0.2, (i, t_err, r_err)


def test_correct_without_pending_frame_or_points_raises():
    odo = KissOdometry(CFG)
    with pytest.raises(RegistrationError):
        odo.correct(np.eye(4))
    with pytest.raises(RegistrationError):
        odo.correct(np.full((4, 4), np.nan), np.zeros((10, 3)))


def test_constant_timestamps_with_deskew_do_not_abort(sequence):
    scans, _ = sequence
    odo = KissOdometry(KissIcpConfig(max_threads=1, max_range_m=50.0, deskew=True))
    s = scans[0]
    odo.register(s, timestamps=np.zeros(s.shape[0]))  # would abort inside kiss-icp if passed through
    T = odo.register(scans[1], timestamps=np.full(scans[1].shape[0], 0.5))
    assert np.isfinite(T).all()


def test_empty_scan_keeps_prediction(sequence):
    scans, _ = sequence
    odo = KissOdometry(CFG)
    odo.register(scans[0])
    odo.register(scans[1])
    pred = odo.predict()
    T = odo.register(np.zeros((0, 4), dtype=np.float32))
    np.testing.assert_allclose(T, pred)


def test_initial_guess_rescues_a_motion_model_break(sequence):
    """A sudden jump (here: a frame skipped, 2 m instead of 1 m, while turning) that the constant-velocity
    prediction misses by more than the adaptive threshold allows; an external guess close to the truth (e.g.
    from instances) lets scan-to-map ICP converge."""
    scans, gt = sequence
    odo = KissOdometry(KissIcpConfig(max_threads=1, max_range_m=50.0, max_iterations=60))
    for i in range(6):
        odo.register(scans[i])
    plain = odo.estimate(scans[9])  # from the motion model: stuck about 2.5 m off
    assert _err(plain.T_world_lidar, gt[9])[0] > 1.0
    guess = gt[9] @ se3(yaw_deg=0.5, t=(0.3, -0.2, 0.0))  # off by 0.36 m / 0.5 deg
    est = odo.estimate(scans[9], initial_guess=guess)
    np.testing.assert_allclose(est.T_initial_guess, guess)
    assert not np.allclose(est.T_prediction, guess)
    t_err, r_err = _err(est.T_world_lidar, gt[9])
    assert t_err < 0.05 and r_err < 0.2
    odo.commit(est)
    np.testing.assert_allclose(odo.T_world_lidar, est.T_world_lidar)
    with pytest.raises(RegistrationError):
        odo.estimate(scans[10], initial_guess=np.eye(3))


def test_max_iterations_bounds_icp_and_default_equals_kiss(sequence):
    """``estimate(max_iterations=k)`` stops early (a different, less converged pose from the same guess);
    ``None`` or a bound at/above KISS-ICP's own gives exactly KISS-ICP's result."""
    scans, gt = sequence
    odo = KissOdometry(CFG)
    for i in range(6):
        odo.register(scans[i])
    guess = gt[6] @ se3(yaw_deg=0.3, t=(0.25, -0.15, 0.0))
    full = odo.estimate(scans[6], initial_guess=guess)
    same = odo.estimate(scans[6], initial_guess=guess, max_iterations=CFG.max_iterations + 10)
    # same Registration object; TBB's parallel reductions may reorder sums, so not bit-equal in every run
    np.testing.assert_allclose(full.T_world_lidar, same.T_world_lidar, atol=1e-6)
    one = odo.estimate(scans[6], initial_guess=guess, max_iterations=1)
    assert _err(one.T_world_lidar, full.T_world_lidar)[0] > 1e-3  # one Gauss-Newton step is not converged
    assert _err(one.T_world_lidar, guess)[0] > 1e-3  # ... but it did move from the guess
    assert _err(full.T_world_lidar, gt[6])[0] < 0.05
    again = odo.estimate(scans[6], initial_guess=guess, max_iterations=1)  # cached Registration, same result
    np.testing.assert_allclose(one.T_world_lidar, again.T_world_lidar, atol=1e-6)


def test_non_finite_points_are_dropped_before_registration(sequence):
    scans, _ = sequence
    clean, dirty = KissOdometry(CFG), KissOdometry(CFG)
    for k, s in enumerate(scans[:4]):
        d = np.array(s, copy=True)
        d[::50, k % 3] = np.nan  # every 50th point has a NaN coordinate
        a, b = clean.estimate(s[np.isfinite(d).all(axis=1)]), dirty.estimate(d)
        assert len(b.frame_downsample) == len(a.frame_downsample) and np.isfinite(b.frame_downsample).all()
        np.testing.assert_allclose(b.T_world_lidar, a.T_world_lidar, atol=1e-9)
        clean.commit(a)
        dirty.commit(b)
