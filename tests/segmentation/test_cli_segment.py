from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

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


_TINY_TRAIN = ("segmentation:\n  training:\n    image_width: 64\n    widths: [4, 4, 4]\n    blocks: [0, 1]\n"
               "    steps_per_epoch: 1\n    batch_size: 1\n    crop_width: 32\n    frame_stride: 1\n"
               "    val_frame_stride: 1\n")


def test_train_segmenter_on_several_simulated_worlds(tmp_path: Path) -> None:
    poses = tmp_path / "poses"
    poses.mkdir()
    real_poses = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real" / "mdgat_kitti" / "KITTI" / "poses"
    src = (real_poses / "07.txt").read_text().splitlines()[:5] if (real_poses / "07.txt").is_file() else \
        [" ".join(f"{v:.6f}" for v in np.eye(4)[:3].ravel() + np.r_[0, 0, 0, 0.8 * i, 0, 0, 0, 0, 0, 0, 0, 0]) for i in range(5)]
    (poses / "07.txt").write_text("\n".join(src) + "\n")
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(_TINY_TRAIN + "    train_world_seeds: [0, 5]\n    row_curvature: true\n")
    js = tmp_path / "train.json"
    assert main(["train", "segmenter", "--simulate", "--poses-dir", str(poses), "--train-sequences", "07",
                 "--val-sequences", "07", "--max-frames", "1", "--out", str(tmp_path / "run"), "--epochs", "1",
                 "--cache", str(tmp_path / "cache"), "--config", str(cfg), "--json", str(js)]) == 0
    data = json.loads(js.read_text())["data"]
    assert data["train_world_seeds"] == [0, 5] and data["train_frames"] == 2 and data["val_frames"] == 1
    seeds = sorted(json.loads(m.read_text())["source"]["seed"] for m in (tmp_path / "cache").glob("*/meta.json"))
    assert seeds == [7, 5007]  # world 0 (training and validation: the same frame here, one cache) and world 5
    # the 7-channel net (row curvature) loads and segments
    from sgm_odometry.segmentation.segmenter import make_segmenter

    seg = make_segmenter(weights_path=tmp_path / "run" / "segmenter.pt")
    assert seg.model.spec.in_channels == 7
    pts = read_bin(KITTI_MINI / "sequences" / "07" / "velodyne" / "000000.bin")
    assert seg.predict(pts).shape == (pts.shape[0],)


def test_train_world_seeds_with_kitti_data_is_a_one_line_error(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(_TINY_TRAIN + "    train_world_seeds: [0, 1]\n")
    rc = main(["train", "segmenter", "--data", str(KITTI_MINI), "--train-sequences", "07", "--val-sequences", "07",
               "--out", str(tmp_path / "run"), "--epochs", "1", "--cache", str(tmp_path / "cache"), "--config", str(cfg)])
    err = capsys.readouterr().err
    assert rc != 0 and "train_world_seeds" in err and "Traceback" not in err


@pytest.mark.parametrize("flip", [False, True])
def test_bench_segmentation_reports_objects_and_intervals(tmp_path: Path, tiny_weights: Path, flip: bool) -> None:
    poses = tmp_path / "poses"
    poses.mkdir()
    rows = [np.r_[1, 0, 0, 0.8 * i, 0, 1, 0, 0, 0, 0, 1, 0] for i in range(6)]
    (poses / "08.txt").write_text("\n".join(" ".join(f"{v:.6f}" for v in r) for r in rows) + "\n")
    (tmp_path / "cfg.yaml").write_text(f"segmentation:\n  test_time_flip: {str(flip).lower()}\n")
    js = tmp_path / "seg.json"
    assert main(["bench", "segmentation", "--weights", str(tiny_weights), "--poses-dir", str(poses), "--sequences", "08",
                 "--frames-per-sequence", "2", "--no-pipeline", "--real", str(tmp_path / "no_real"),
                 "--config", str(tmp_path / "cfg.yaml"), "--json", str(js), "--plots", str(tmp_path / "plots")]) == 0
    out = json.loads(js.read_text())
    assert out["test_time_flip"] is flip
    # no real frames: the IoU bars and the held-out confusion only
    assert sorted(Path(p).name for p in out["plots"]) == ["class_iou.png", "confusion_sim.png", "miou_by_range.png"]
    assert sum(r["points"] for r in out["held_out_sim"]["by_range"]) == out["held_out_sim"]["points"]
    assert all(Path(p).is_file() for p in out["plots"])
    sim = out["held_out_sim"]
    # the copies timed beside it: float32 where the network runs in bfloat16, one pass where the mirror is averaged
    assert ("ms_per_scan_median_2_threads_float32" in out) == (out["precision"] == "bfloat16")
    assert ("ms_per_scan_median_2_threads_one_pass" in out) == out["test_time_flip"]
    lo, hi = sim["miou_instance_95"]
    assert 0.0 <= lo <= sim["miou_instance"] + 1e-9 and sim["miou_instance"] - 1e-9 <= hi <= 1.0
    assert sim["gt_objects"] and all(n > 0 for n in sim["gt_objects"].values())
    assert set(sim["gt_objects"]) <= set(sim["iou"])
