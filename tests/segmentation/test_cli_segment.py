from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from sgm_odometry.cli import main
from sgm_odometry.cli.cmd_run import make_dataset_from_args
from sgm_odometry.config import config_from_dict
from sgm_odometry.datasets.predicted import PredictedLabelsDataset
from sgm_odometry.io.pointcloud import read_bin, read_label
from sgm_odometry.labelmap import semantic_kitti

KITTI_MINI = Path(__file__).resolve().parents[1] / "fixtures" / "kitti_mini"


def test_segment_writes_semantickitti_label_files(tmp_path: Path, tiny_weights: Path) -> None:
    out = tmp_path / "pred"
    js = tmp_path / "seg.json"
    assert main(["segment", "--data", str(KITTI_MINI), "--sequence", "07", "--out", str(out),
                 "--weights", str(tiny_weights), "--json", str(js)]) == 0
    files = sorted(out.glob("*.label"))
    assert [f.name for f in files] == ["000000.label", "000003.label"]
    for f in files:
        pts = read_bin(KITTI_MINI / "sequences" / "07" / "velodyne" / f.name.replace(".label", ".bin"))
        lab = read_label(f, n_points=pts.shape[0])
        assert (lab >> 16 == 0).all() and (semantic_kitti().to_train(lab & 0xFFFF) > 0).all()
    rep = json.loads(js.read_text())
    assert rep["written"] == 2 and abs(sum(rep["class_fractions"].values()) - 1.0) < 1e-6
    # existing files are skipped unless --overwrite
    assert main(["segment", "--data", str(KITTI_MINI), "--sequence", "07", "--out", str(out),
                 "--weights", str(tiny_weights), "--json", str(js)]) == 0
    assert json.loads(js.read_text())["skipped"] == 2


def test_segment_without_weights_is_a_one_line_error(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    code = main(["segment", "--data", str(KITTI_MINI), "--sequence", "07", "--out", str(tmp_path / "p"),
                 "--weights", str(tmp_path / "missing.pt")])
    assert code == 2
    err = capsys.readouterr().err
    assert "missing.pt" in err and "train segmenter" in err


def test_run_with_predicted_labels_wraps_the_dataset(tiny_weights: Path) -> None:
    cfg = config_from_dict({"data": {"labels": "predicted"}, "segmentation": {"weights_path": str(tiny_weights)}}, "test")
    args = argparse.Namespace(data=KITTI_MINI, sequence="07", labels_dir=None)
    ds = make_dataset_from_args(args, cfg)
    assert isinstance(ds, PredictedLabelsDataset)
    scan = ds.scan(3)
    assert scan.semantic_raw is not None and scan.semantic_raw.shape == (scan.points.shape[0],)
    assert ds.gt_poses_lidar() is not None


def test_train_segmenter_on_kitti_layout_data(tmp_path: Path) -> None:
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text("segmentation:\n  training:\n    image_width: 64\n    widths: [4, 4, 4]\n    blocks: [0, 1]\n"
                   "    steps_per_epoch: 2\n    batch_size: 2\n    crop_width: 32\n    frame_stride: 1\n"
                   "    val_frame_stride: 1\n")
    out = tmp_path / "run"
    js = tmp_path / "train.json"
    assert main(["train", "segmenter", "--data", str(KITTI_MINI), "--train-sequences", "07", "--val-sequences", "07",
                 "--out", str(out), "--epochs", "1", "--cache", str(tmp_path / "cache"), "--config", str(cfg),
                 "--export", str(tmp_path / "exported.pt"), "--json", str(js)]) == 0
    rep = json.loads(js.read_text())
    assert rep["target"] == "segmenter" and rep["epochs_done"] == 1 and rep["data"]["train_frames"] == 2
    assert (tmp_path / "exported.pt").is_file() and (out / "checkpoint.pt").is_file()
    assert np.isfinite(rep["history"][0]["train_loss"])
