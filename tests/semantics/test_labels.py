import numpy as np
import pytest

from sgm_odometry.config import SemanticsConfig
from sgm_odometry.semantics import INSTANCE_CLASSES, raw_to_class, train_to_class


def test_default_config_classes_are_the_twelve_instance_classes():
    assert tuple(SemanticsConfig().classes) == INSTANCE_CLASSES
    assert len(INSTANCE_CLASSES) == 12


@pytest.mark.parametrize(
    ("raw", "name"),
    [
        (10, "car"),
        (252, "car"),  # moving-car folds into car
        (18, "truck"),
        (258, "truck"),  # moving-truck
        (20, "other-vehicle"),
        (259, "other-vehicle"),  # moving-other-vehicle
        (48, "sidewalk"),
        (49, "other-ground"),
        (50, "building"),
        (51, "fence"),
        (70, "vegetation"),
        (71, "trunk"),
        (72, "terrain"),
        (80, "pole"),
        (81, "traffic-sign"),
    ],
)
def test_raw_ids_map_to_instance_classes(raw, name):
    assert raw_to_class(np.array([raw]), INSTANCE_CLASSES)[0] == INSTANCE_CLASSES.index(name)


@pytest.mark.parametrize("raw", [0, 1, 30, 40, 44, 11, 15, 254, 99, 12345])
def test_other_raw_ids_are_not_instance_classes(raw):
    # unlabeled, outlier, person, road, parking, bicycle, motorcycle, moving-person, other-object, unknown id
    assert raw_to_class(np.array([raw]), INSTANCE_CLASSES)[0] == -1


def test_instance_bits_are_ignored_and_custom_class_order_is_respected():
    names = ("pole", "car")
    raw = np.array([(5 << 16) | 10, 80, 50], dtype=np.uint32)
    assert raw_to_class(raw, names).tolist() == [1, 0, -1]
    assert train_to_class(np.array([1, 18, 13]), names).tolist() == [1, 0, -1]
