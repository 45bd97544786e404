"""Segmentation plots (evaluation/plots.py): per-class IoU bars and the row-normalised confusion matrix."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.errors import EvaluationError
from sgm_odometry.evaluation import plots
from sgm_odometry.evaluation.plots import plot_by_range, plot_class_iou, plot_confusion
from sgm_odometry.segmentation.training import confusion, confusion_by_range

NAMES = ["unlabeled", "car", "road", "pole"]


def test_confusion_rows_are_normalised_and_absent_classes_left_out(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    shown = {}

    def capture(fig, path):  # type: ignore[no-untyped-def]
        shown["image"] = fig.axes[0].images[0].get_array()
        shown["labels"] = [t.get_text() for t in fig.axes[0].get_yticklabels()]
        return path

    monkeypatch.setattr(plots, "_save", capture)
    cm = np.zeros((4, 4), np.int64)
    cm[1, 1], cm[1, 2] = 30, 10  # car: 3/4 right, 1/4 called road
    cm[2, 2] = 50
    cm[0, 1] = 99  # unlabelled points are not shown
    plot_confusion(cm, NAMES, tmp_path / "c.png")
    np.testing.assert_allclose(np.asarray(shown["image"]), [[0.75, 0.25], [0.0, 1.0]])
    assert shown["labels"] == ["car", "road"]  # pole: neither in the ground truth nor predicted


def test_segmentation_plots_write_pngs_and_refuse_empty_input(tmp_path: Path) -> None:
    cm = np.diag([5, 6, 7, 8]).astype(np.int64)
    p = plot_confusion(cm, NAMES, tmp_path / "c.png", "title")
    assert p.is_file() and p.read_bytes()[:4] == b"\x89PNG"
    q = plot_class_iou({"sim": {"road": 0.9, "car": 0.8}, "real": {"car": 0.5, "pole": 0.3}}, tmp_path / "i.png",
                       starred=["car"], order=NAMES[1:])
    assert q.is_file()
    with pytest.raises(EvaluationError, match="empty"):
        plot_confusion(np.zeros((4, 4), np.int64), NAMES, tmp_path / "e.png")
    with pytest.raises(EvaluationError, match="names"):
        plot_confusion(np.zeros((3, 3), np.int64), NAMES, tmp_path / "e.png")
    with pytest.raises(EvaluationError, match="no per-class IoU"):
        plot_class_iou({"sim": {}}, tmp_path / "e.png")
    r = plot_by_range({"sim": [0.8, None], "real": [0.4, 0.3]}, ["0-10 m", "10+ m"], tmp_path / "r.png")
    assert r.is_file()
    with pytest.raises(EvaluationError, match="2 range bins"):
        plot_by_range({"sim": [0.8]}, ["0-10 m", "10+ m"], tmp_path / "r.png")


def test_confusion_by_range_splits_the_points_by_their_range() -> None:
    gt = np.array([1, 1, 2, 2, 0, 2])
    pred = np.array([1, 2, 2, 2, 1, 1])
    rng_m = np.array([5.0, 15.0, 9.9, 10.0, 3.0, 250.0])
    cms = confusion_by_range(pred, gt, rng_m, [0.0, 10.0, 20.0], n=3)
    assert cms.shape == (2, 3, 3)
    assert cms[0, 1, 1] == 1 and cms[0, 2, 2] == 1 and cms[0].sum() == 2  # 5 m and 9.9 m; gt 0 left out
    assert cms[1, 1, 2] == 1 and cms[1, 2, 2] == 1 and cms[1].sum() == 2  # 10 m opens the second bin
    inside = rng_m < 20.0
    np.testing.assert_array_equal(cms.sum(0), confusion(pred[inside], gt[inside], n=3))  # 250 m: beyond the edges
    open_end = confusion_by_range(pred, gt, rng_m, [0.0, 10.0, np.inf], n=3)
    np.testing.assert_array_equal(open_end.sum(0), confusion(pred, gt, n=3))
