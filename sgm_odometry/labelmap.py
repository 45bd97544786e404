"""SemanticKITTI class definitions loaded from the packaged ``resources/semantic-kitti.yaml``.

Source of the yaml: PRBonn/semantic-kitti-api ``config/semantic-kitti.yaml`` (MIT), copied verbatim with
its provenance header. This module turns it into lookup tables indexed by the raw 16-bit semantic id.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib import resources

import numpy as np
import yaml
from numpy.typing import NDArray

N_RAW_IDS = 1 << 16


@dataclass(frozen=True)
class LabelMap:
    """SemanticKITTI label definitions.

    Attributes:
        raw_names: raw id -> class name (e.g. 10 -> "car", 252 -> "moving-car").
        train_names: train id (0..19) -> name of the train class (0 = "unlabeled").
        learning_lut: (65536,) uint8: raw id -> train id; unknown raw ids -> 0.
        raw_colors_rgb: raw id -> (r, g, b) uint8 colour (the yaml stores BGR; converted here).
        content: raw id -> fraction of all SemanticKITTI points with that id.
    """

    raw_names: dict[int, str]
    train_names: dict[int, str]
    learning_lut: NDArray[np.uint8]
    raw_colors_rgb: dict[int, tuple[int, int, int]]
    content: dict[int, float]

    def to_train(self, semantic_raw: NDArray[np.integer]) -> NDArray[np.uint8]:
        """Map raw ids (N,) to train ids (N,) uint8 through ``learning_map``."""
        return self.learning_lut[np.asarray(semantic_raw, dtype=np.int64) & 0xFFFF]

    def raw_id(self, name: str) -> int:
        """Raw id of a class name; raises KeyError for an unknown name."""
        for k, v in self.raw_names.items():
            if v == name:
                return k
        raise KeyError(f"unknown SemanticKITTI class name {name!r}")


@cache
def semantic_kitti() -> LabelMap:
    """The packaged SemanticKITTI label map (parsed once per process; immutable)."""
    text = resources.files("sgm_odometry.resources").joinpath("semantic-kitti.yaml").read_text()
    cfg = yaml.safe_load(text)
    lut = np.zeros(N_RAW_IDS, dtype=np.uint8)
    for raw, train in cfg["learning_map"].items():
        lut[int(raw)] = int(train)
    raw_names = {int(k): str(v) for k, v in cfg["labels"].items()}
    train_names = {int(t): raw_names[int(r)] for t, r in cfg["learning_map_inv"].items()}
    train_names[0] = "unlabeled"
    colors = {int(k): (int(v[2]), int(v[1]), int(v[0])) for k, v in cfg["color_map"].items()}
    content = {int(k): float(v) for k, v in cfg["content"].items()}
    return LabelMap(raw_names, train_names, lut, colors, content)
