import numpy as np
import pytest

from sgm_odometry.config import SemanticsConfig, config_from_dict
from sgm_odometry.errors import ConfigError, DataError
from sgm_odometry.semantics import extract_instances, extract_instances_with_assignment
from tests.semantics.synth import BUILDING, CAR, ROAD, box_surface, make_scan, street_parts

CFG = SemanticsConfig()


def names_of(inst):
    return [inst.class_names[c] for c in inst.class_ids]


def test_street_scene_instances():
    rng = np.random.default_rng(0)
    parts = street_parts(rng)
    scan = make_scan(parts, frame_index=5)
    ex = extract_instances_with_assignment(scan, CFG.model_copy(update={"centroid_voxel_m": None}))
    inst = ex.instances
    # 2 cars (moving-car points merged into car A), building, pole; road/person excluded, tiny car too small,
    # far car beyond max_range_m
    assert sorted(names_of(inst)) == ["building", "car", "car", "pole"]
    assert inst.frame_index == 5
    assert inst.class_names == tuple(CFG.classes)
    cars = np.flatnonzero(inst.class_ids == 0)
    car_a = np.concatenate([parts[0][0], parts[1][0]])
    ia = cars[np.argmin(np.abs(inst.centroids_m[cars, 1] - 3.0))]
    assert inst.point_counts[ia] == 600
    np.testing.assert_allclose(inst.centroids_m[ia], car_a.astype(np.float64).mean(0), atol=1e-5)
    np.testing.assert_allclose(inst.extents_m[ia], car_a.max(0) - car_a.min(0), atol=1e-5)
    assert inst.gt_instance_ids[ia] == 7
    assert inst.gt_instance_ids[names_of(inst).index("building")] == -1  # stuff: no instance id
    assert inst.fps_points_m.shape == (4, CFG.fps_points, 3) and inst.fps_points_m.dtype == np.float32
    # FPS points of each instance are points of that instance
    for i in range(len(inst)):
        members = scan.xyz[ex.point_instance == i]
        d = np.abs(inst.fps_points_m[i][:, None, :] - members[None, :, :]).max(-1).min(1)
        assert d.max() == 0.0
    assert np.bincount(ex.point_instance[ex.point_instance >= 0]).tolist() == inst.point_counts.tolist()
    one_hot = inst.one_hot
    assert one_hot.shape == (4, 12) and one_hot.sum() == 4
    # instances are ordered by class index
    assert np.all(np.diff(inst.class_ids) >= 0)


def test_min_points_and_range_come_from_config():
    parts = street_parts(np.random.default_rng(0))
    scan = make_scan(parts)
    cfg = config_from_dict(
        {"semantics": {"max_range_m": 80.0, "classes": {"car": {"tolerance_m": 0.5, "min_points": 10}}}}
    ).semantics
    inst = extract_instances(scan, cfg)
    assert inst.class_names == ("car",)
    assert len(inst) == 4  # two cars + tiny fragment + far car
    assert sorted(inst.point_counts.tolist()) == [20, 300, 500, 600]


def test_majority_instance_id():
    rng = np.random.default_rng(3)
    blob = box_surface(rng, (8, 0, -1), (4, 1.8, 1.4), 400)
    scan = make_scan([(blob[:250], CAR, 21), (blob[250:350], CAR, 22), (blob[350:], CAR, 0)])
    inst = extract_instances(scan, CFG)
    assert len(inst) == 1 and inst.gt_instance_ids[0] == 21
    scan0 = make_scan([(blob[:100], CAR, 21), (blob[100:], CAR, 0)])
    assert extract_instances(scan0, CFG).gt_instance_ids[0] == -1  # mostly unlabelled instance


def test_deterministic():
    scan = make_scan(street_parts(np.random.default_rng(4)))
    a, b = extract_instances(scan, CFG), extract_instances(scan, CFG)
    np.testing.assert_array_equal(a.centroids_m, b.centroids_m)
    np.testing.assert_array_equal(a.fps_points_m, b.fps_points_m)


@pytest.mark.parametrize("method", ["radius", "voxel"])
def test_bad_inputs_give_valid_possibly_empty_instances(method):
    cfg = config_from_dict({"semantics": {"cluster_method": method}}).semantics
    rng = np.random.default_rng(5)
    empty = extract_instances(make_scan([]), cfg)
    assert len(empty) == 0 and empty.fps_points_m.shape == (0, 128, 3) and empty.one_hot.shape == (0, 12)
    road_only = extract_instances(make_scan([(box_surface(rng, (0, 0, -1.7), (20, 20, 0.1), 5000), ROAD, 0)]), cfg)
    assert len(road_only) == 0
    one_class = extract_instances(make_scan([(box_surface(rng, (0, 0, 0), (30, 30, 5), 20000), BUILDING, 0)]), cfg)
    assert names_of(one_class) == ["building"] and one_class.point_counts[0] == 20000
    dup = extract_instances(make_scan([(np.full((1000, 3), 3.0, np.float32), CAR, 1)]), cfg)
    assert len(dup) == 1 and np.all(dup.fps_points_m == 3.0) and np.all(dup.extents_m == 0.0)
    huge_pts = np.array([[1e30, 1e30, 0.0], [np.inf, 0, 0], [-3e38, 5, 5]] * 200, dtype=np.float32)
    huge = extract_instances(make_scan([(huge_pts, CAR, 1), (box_surface(rng, (5, 5, 0), (2, 2, 1), 300), CAR, 2)]), cfg)
    assert len(huge) == 1 and huge.point_counts[0] == 300 and np.all(np.isfinite(huge.centroids_m))


def test_scan_without_labels_raises_actionable_data_error():
    scan = make_scan(street_parts(np.random.default_rng(0)), frame_index=12, with_labels=False)
    with pytest.raises(DataError, match=r"000012.*no semantic labels.*labels_dir"):
        extract_instances(scan, CFG)


def test_config_is_strict():
    with pytest.raises(ConfigError, match="cluster_method"):
        config_from_dict({"semantics": {"cluster_method": "dbscan"}})
    with pytest.raises(ConfigError, match="unknown class"):
        config_from_dict({"semantics": {"classes": {"person-ish": {"tolerance_m": 0.5, "min_points": 10}}}})
    cfg = config_from_dict(
        {"semantics": {"max_range_m": 1e6, "classes": {"pole": {"tolerance_m": 0.01, "min_points": 10}}}}
    ).semantics
    with pytest.raises(ConfigError, match="max_range_m"):
        extract_instances(make_scan(street_parts(np.random.default_rng(0))), cfg)


def test_full_uint32_labels_are_accepted_as_semantic_ids():
    from dataclasses import replace

    scan = make_scan(street_parts(np.random.default_rng(0)))
    full = replace(scan, semantic_raw=(scan.instance_id.astype(np.uint32) << 16) | scan.semantic_raw)
    a, b = extract_instances(scan, CFG), extract_instances(full, CFG)
    np.testing.assert_array_equal(a.centroids_m, b.centroids_m)


def test_voxel_mean_centroid_counts_surface_not_returns():
    """A wall sampled densely near the sensor and sparsely far away: the mean of the points leans to the near end,
    the voxel-mean centroid sits at the wall's middle."""
    rng = np.random.default_rng(1)
    x = np.r_[rng.uniform(0.0, 2.0, 4000), rng.uniform(2.0, 10.0, 800)]  # 10 m wall, 5x denser on its first 2 m
    wall = np.c_[x, np.full(x.size, 8.0), rng.uniform(0.0, 3.0, x.size)].astype(np.float32)
    scan = make_scan([(wall, 50, 0)], frame_index=0)
    by_points = extract_instances_with_assignment(scan, CFG.model_copy(update={"centroid_voxel_m": None})).instances
    by_voxels = extract_instances_with_assignment(scan, CFG.model_copy(update={"centroid_voxel_m": 0.25})).instances
    assert len(by_points) == len(by_voxels) == 1
    assert by_points.centroids_m[0, 0] < 3.5  # (4000 * 1 + 800 * 6) / 4800 = 1.83
    assert abs(by_voxels.centroids_m[0, 0] - 5.0) < 0.3
    np.testing.assert_array_equal(by_points.point_counts, by_voxels.point_counts)
