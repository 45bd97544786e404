"""The shipped segmenter weights: they load, and they label real SemanticKITTI frames better than chance.

The real-frame test uses ../shared/data/real (skips when absent). Its floor is far below the measured figure
(see sgm_odometry/segmentation/weights/MODEL_CARD.md); it catches a broken projection, normalisation or label
mapping, which drop accuracy to a few percent.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.io.pointcloud import read_bin, read_label
from sgm_odometry.labelmap import semantic_kitti
from sgm_odometry.segmentation.segmenter import SHIPPED_WEIGHTS, load_weights, make_segmenter, weights_intensity_reference

REAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "real"


def test_shipped_weights_load_and_are_small() -> None:
    if not SHIPPED_WEIGHTS.is_file():
        pytest.fail(f"{SHIPPED_WEIGHTS} is missing (ship the trained weights)")
    model, meta = load_weights(SHIPPED_WEIGHTS)
    assert SHIPPED_WEIGHTS.stat().st_size < 3_000_000
    assert meta["projection"]["height"] == 64 and len(meta["channel_mean"]) == 5
    assert "val" in meta["extra"] and meta["extra"]["data"]["kind"] == "simulate"
    # trained on histogram-matched intensities: the reference quantiles travel with the weights
    ref, _bins = weights_intensity_reference(meta, SHIPPED_WEIGHTS)
    assert meta["intensity_normalisation"]["mode"] == "quantile" and ref is not None and ref.shape == (101,)
    assert 0.1 < float(ref[50]) < 0.5  # the simulator's median reflectance (0.28)


def test_shipped_weights_on_a_real_frame() -> None:
    scan = REAL / "segnet4d" / "demo_data" / "velodyne" / "000000.bin"
    if not scan.is_file():
        pytest.skip(f"real SemanticKITTI frames not found at {REAL.resolve()} (needs ../shared/data/real beside the repo)")
    pts = read_bin(scan)
    gt = semantic_kitti().to_train(read_label(REAL / "segnet4d" / "demo_data" / "labels" / "000000.label") & 0xFFFF)
    pred = semantic_kitti().to_train(make_segmenter(None).predict(pts))
    keep = gt > 0
    acc = float(np.mean(pred[keep] == gt[keep]))
    assert acc > ACC_FLOOR, acc


ACC_FLOOR = 0.15  # measured 0.434 with the shipped weights v5 (07/000000; v4 ~0.36, 0.278 before the intensity matching); a broken input path gives ~0.03
