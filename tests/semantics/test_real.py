"""Checks on the real SemanticKITTI frames in ../shared/data/real (skipped when absent)."""

import numpy as np
import pytest

from sgm_odometry.config import SemanticsConfig
from sgm_odometry.datasets.kitti import KittiDataset
from sgm_odometry.errors import DataError
from sgm_odometry.semantics import build_graph, class_purity, extract_instances, extract_instances_with_assignment, repeatability
from tests.real_data import kitti_tree

pytestmark = pytest.mark.real
CFG = SemanticsConfig()


@pytest.fixture(scope="module")
def seq07(tmp_path_factory):
    root = kitti_tree(tmp_path_factory.mktemp("k07"), "07")
    ds = KittiDataset(root, "07")
    scans = {f: ds.scan(int(f)) for f in ds.frame_indices}
    return ds, scans, {f: extract_instances_with_assignment(s, CFG) for f, s in scans.items()}


def test_seq07_repeatability_and_car_purity(seq07):
    ds, scans, ex = seq07
    poses = ds.gt_poses_lidar()
    found = eligible = 0
    for a in (0, 1, 2):
        T_a_b = np.linalg.inv(poses[a]) @ poses[a + 1]
        f, e = repeatability(ex[a].instances, ex[a + 1].instances, T_a_b, 1.0, 300)
        found, eligible = found + f, eligible + e
    assert eligible >= 20
    assert found / eligible >= 0.9
    major = total = 0
    for f, s in scans.items():
        p = class_purity(ex[f].instances, ex[f].point_instance, s.instance_id, "car")
        major, total = major + p.points_majority, total + p.points_total
        assert p.n_instances >= 5
    assert major / total >= 0.9


def test_seq07_instances_are_plausible(seq07):
    _, scans, ex = seq07
    inst = ex[0].instances
    assert 20 <= len(inst) <= 100
    assert np.all(np.linalg.norm(inst.centroids_m, axis=1) <= CFG.max_range_m)
    cars = inst.class_ids == inst.class_names.index("car")
    # car-sized extents and real instance ids on every car
    assert np.all(inst.extents_m[cars, :2].max(1) < 8.0)
    assert np.all(inst.gt_instance_ids[cars] > 0)
    g = build_graph(inst, CFG.graph_knn)
    assert g.neighbors.shape == (len(inst), 10)


def test_scans_without_labels_raise_data_error(tmp_path):
    root = kitti_tree(tmp_path, "07", with_labels=False, frames=[0])
    scan = KittiDataset(root, "07").scan(0)
    with pytest.raises(DataError, match="labels"):
        extract_instances(scan, CFG)
