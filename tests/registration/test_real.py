"""Registration on real KITTI frames (seq 07 consecutive, seq 00 loop pair); skipped without ../shared."""

from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.config import KissIcpConfig
from sgm_odometry.geometry.se3 import rotation_angle_rad, se3_inverse
from sgm_odometry.io import read_bin, read_calib, read_kitti_poses

from .synth import se3

REAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real"
SEQ07 = REAL / "segnet4d" / "demo_data" / "velodyne"
LOOP = REAL / "sglc" / "demo_data" / "positive"
KITTI = REAL / "mdgat_kitti" / "KITTI"

pytestmark = [
    pytest.mark.real,
    pytest.mark.skipif(
        not (SEQ07 / "000003.bin").is_file() or not (KITTI / "poses" / "07.txt").is_file(),
        reason=f"real KITTI frames not found under {REAL} (clone the shared data beside the repo)",
    ),
]


def _lidar_gt(seq: str, frames: list[int]) -> np.ndarray:
    calib = read_calib(KITTI / "calib" / "sequences" / seq / "calib.txt")
    cam = read_kitti_poses(KITTI / "poses" / f"{seq}.txt")
    return calib.lidar_poses_from_camera(cam.poses[frames])


def _err(T, T_gt):
    E = se3_inverse(T_gt) @ T
    return 100 * np.linalg.norm(E[:3, 3]), np.degrees(rotation_angle_rad(E[:3, :3]))


@pytest.fixture(scope="module")
def seq07():
    scans = [read_bin(SEQ07 / f"{i:06d}.bin") for i in range(4)]
    return scans, _lidar_gt("07", [0, 1, 2, 3])


def test_point_to_plane_icp_from_identity_on_seq07(seq07):
    from sgm_odometry.registration.pipeline import register_pair

    scans, P = seq07
    for i in range(3):
        gt = se3_inverse(P[i]) @ P[i + 1]  # T_i_{i+1}
        res = register_pair(scans[i + 1], scans[i], T_target_source_init=np.eye(4))
        rte_cm, rre_deg = _err(res.T_target_source, gt)
        assert rte_cm < 1.5 and rre_deg < 0.05, (i, rte_cm, rre_deg)
        assert res.accepted, res.reason


def test_kiss_icp_on_seq07(seq07):
    from sgm_odometry.registration.kiss import KissOdometry

    scans, P = seq07
    odo = KissOdometry(KissIcpConfig(max_threads=1))
    T = np.stack([odo.register(s) for s in scans])
    for i in range(3):
        rte_cm, rre_deg = _err(se3_inverse(T[i]) @ T[i + 1], se3_inverse(P[i]) @ P[i + 1])
        # the issue quotes 1.5-4.5 cm for KISS-ICP on these pairs
        assert rte_cm < 6.0 and rre_deg < 0.2, (i, rte_cm, rre_deg)


def test_real_pair_without_overlap_is_rejected():
    from sgm_odometry.registration.pipeline import register_pair

    other = REAL / "patchworkpp" / "data" / "000000.bin"  # seq 00: another town
    if not other.is_file():
        pytest.skip(f"{other} not found")
    from sgm_odometry.registration.fine import prepare_cloud

    a = prepare_cloud(read_bin(SEQ07 / "000000.bin"))
    b = prepare_cloud(read_bin(other))
    for yaw in (0.0, 180.0):
        res = register_pair(a, b, T_target_source_init=se3(yaw_deg=yaw))
        assert not res.accepted, (yaw, res.fine)


def test_real_loop_pair_is_accepted_near_gt():
    from sgm_odometry.registration.pipeline import register_pair

    if not (LOOP / "004501.bin").is_file() or not (KITTI / "poses" / "00.txt").is_file():
        pytest.skip(f"loop pair not found under {LOOP}")
    P = _lidar_gt("00", [52, 4501])
    gt = se3_inverse(P[0]) @ P[1]
    res = register_pair(read_bin(LOOP / "004501.bin"), read_bin(LOOP / "000052.bin"), T_target_source_init=np.eye(4))
    assert res.accepted, res.reason
    rte_cm, rre_deg = _err(res.T_target_source, gt)
    assert rte_cm < 40 and rre_deg < 1.0  # KITTI GT is ~0.26 m off in height for this pair


@pytest.mark.parametrize("yaw_deg", [0.0, 180.0])
def test_real_loop_pair_from_instances_with_outliers(yaw_deg):
    """Seq 00 000052/004501 with GT labels: instance centroids, GT correspondences + 40 % wrong matches.
    The source scan is also turned by 180 deg (a reverse-direction revisit), where ICP alone fails."""
    from sgm_odometry.config import Config
    from sgm_odometry.io import decode_labels, read_label
    from sgm_odometry.registration.pipeline import register_pair
    from sgm_odometry.semantics import extract_instances, gt_correspondences
    from sgm_odometry.types import Matches, Scan

    if not (LOOP / "004501.label").is_file() or not (KITTI / "poses" / "00.txt").is_file():
        pytest.skip(f"loop pair with labels not found under {LOOP}")

    def scan(i, T=None):
        pts = read_bin(LOOP / f"{i:06d}.bin")
        if T is not None:
            pts[:, :3] = (pts[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
        sem, ins = decode_labels(read_label(LOOP / f"{i:06d}.label"))
        return Scan(i, pts, sem, ins)

    R_yaw = se3(yaw_deg=yaw_deg)
    P = _lidar_gt("00", [52, 4501])
    gt = se3_inverse(P[0]) @ P[1] @ se3_inverse(R_yaw)  # T_52_src, src = 4501 turned by yaw
    tgt, src = scan(52), scan(4501, R_yaw)
    cfg = Config()
    inst_t, inst_s = extract_instances(tgt, cfg.semantics), extract_instances(src, cfg.semantics)
    m = gt_correspondences(inst_s, inst_t, se3_inverse(gt), 1.0)
    assert len(m) >= 10
    rng = np.random.default_rng(0)
    n_out = int(round(len(m) * 0.4 / 0.6))
    wrong = np.column_stack([rng.integers(0, len(inst_s), n_out), rng.integers(0, len(inst_t), n_out)])
    matches = Matches(np.vstack([m.pairs, wrong]), np.concatenate([np.ones(len(m)), np.full(n_out, 0.8)]),
                      m.unmatched_x, m.unmatched_y)
    res = register_pair(src.points, tgt.points, source_instances=inst_s, target_instances=inst_t, matches=matches)
    assert res.coarse.success and res.method == "instances+icp"
    c_cm, c_deg = _err(res.coarse.T_target_source, gt)
    assert c_cm < 200 and c_deg < 5  # instance step alone: within 2 m / 5 deg of GT
    ref = register_pair(src.points, tgt.points, T_target_source_init=gt)  # ICP from GT (GT is ~0.26 m off)
    f_cm, f_deg = _err(res.T_target_source, ref.T_target_source)
    assert f_cm < 5 and f_deg < 0.1
    assert res.accepted, res.reason
    plain = register_pair(src.points, tgt.points, T_target_source_init=np.eye(4))
    if yaw_deg == 180.0:
        assert not plain.accepted and _err(plain.T_target_source, gt)[0] > 100
