"""Segmentation plots (evaluation/plots.py): per-class IoU bars and the row-normalised confusion matrix."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.errors import EvaluationError
from sgm_odometry.evaluation import plots
from sgm_odometry.evaluation.plots import plot_class_iou, plot_confusion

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
