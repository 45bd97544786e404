"""Label maps: raw SemanticKITTI id -> train id (``learning_map``) -> index of a configured instance class.

Moving classes (``moving-car`` 252, ``moving-truck`` 258, ...) fold into their static class through
``learning_map`` itself (252 -> train 1 "car"), so a moving car becomes a ``car`` instance.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.labelmap import N_RAW_IDS, semantic_kitti

#: The 12 instance classes of the paper's lineage (SGPR's node set), in the default config order.
INSTANCE_CLASSES: tuple[str, ...] = (
    "car",
    "truck",
    "other-vehicle",
    "sidewalk",
    "other-ground",
    "building",
    "fence",
    "vegetation",
    "trunk",
    "terrain",
    "pole",
    "traffic-sign",
)

#: Classes whose SemanticKITTI labels carry instance ids ("things"); the others are "stuff".
THING_CLASSES: frozenset[str] = frozenset(
    {"car", "bicycle", "motorcycle", "truck", "other-vehicle", "person", "bicyclist", "motorcyclist"}
)


@lru_cache(maxsize=16)
def _train_to_class(class_names: tuple[str, ...]) -> NDArray[np.int16]:
    lm = semantic_kitti()
    name_to_train = {name: tid for tid, name in lm.train_names.items()}
    out = np.full(max(lm.train_names) + 1, -1, dtype=np.int16)
    for ci, name in enumerate(class_names):
        if name not in name_to_train or name == "unlabeled":
            raise KeyError(f"unknown instance class {name!r}; use SemanticKITTI train class names")
        out[name_to_train[name]] = ci
    return out


@lru_cache(maxsize=16)
def raw_to_class_lut(class_names: tuple[str, ...]) -> NDArray[np.int16]:
    """(65536,) int16 LUT: raw SemanticKITTI id -> index into ``class_names``, -1 for classes not kept.

    Built as ``train_to_class[learning_map[raw]]``; unknown raw ids map to train 0 and so to -1.
    The returned array is shared (cached): do not modify it.
    """
    lut = _train_to_class(class_names)[semantic_kitti().learning_lut]
    assert lut.shape == (N_RAW_IDS,)
    lut.setflags(write=False)
    return lut


def raw_to_class(semantic_raw: NDArray[np.integer], class_names: tuple[str, ...]) -> NDArray[np.int16]:
    """Map raw ids (N,) to instance-class indices (N,) int16 (-1 = not an instance class)."""
    return raw_to_class_lut(tuple(class_names))[np.asarray(semantic_raw, dtype=np.int64) & 0xFFFF]


def train_to_class(train_ids: NDArray[np.integer], class_names: tuple[str, ...]) -> NDArray[np.int16]:
    """Map train ids (N,) (0..19) to instance-class indices (N,) int16 (-1 = not an instance class)."""
    return _train_to_class(tuple(class_names))[np.asarray(train_ids, dtype=np.int64)]
