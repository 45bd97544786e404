"""``sgm-odometry bench instances`` on a small generated KITTI-layout sequence."""

import json

import numpy as np

from sgm_odometry.cli.app import main
from sgm_odometry.io.pointcloud import write_bin, write_label
from tests.semantics.synth import make_scan, street_parts

CALIB = "P0: " + " ".join(["0"] * 12) + "\nTr: 1 0 0 0 0 1 0 0 0 0 1 0\n"


def write_sequence(root, n_frames=3, step_m=0.5, labels=True):
    seq = root / "sequences" / "00"
    (seq / "velodyne").mkdir(parents=True)
    if labels:
        (seq / "labels").mkdir()
    (seq / "calib.txt").write_text(CALIB)
    base = make_scan(street_parts(np.random.default_rng(0)))
    poses = []
    for f in range(n_frames):
        # the sensor moves +x by step_m per frame: the static scene moves -x in the sensor frame
        pts = base.points.copy()
        pts[:, 0] -= f * step_m
        write_bin(seq / "velodyne" / f"{f:06d}.bin", pts)
        if labels:
            write_label(seq / "labels" / f"{f:06d}.label", base.semantic_raw, base.instance_id)
        T = np.eye(4)
        T[0, 3] = f * step_m
        poses.append(" ".join(f"{v:.9f}" for v in T[:3].ravel()))
    (root / "poses").mkdir()
    (root / "poses" / "00.txt").write_text("\n".join(poses) + "\n")
    return root


def test_bench_instances_json_and_png(tmp_path, capsys):
    root = write_sequence(tmp_path / "data")
    out_json, out_png = tmp_path / "b.json", tmp_path / "b.png"
    rc = main(["bench", "instances", "--data", str(root), "--sequence", "00", "--json", str(out_json),
               "--png", str(out_png), "--repeats", "1", "--min-points", "100"])
    assert rc == 0
    res = json.loads(out_json.read_text())
    for key in ("extract_ms_median", "graph_ms_median", "instances_per_scan_mean", "repeatability", "car_purity"):
        assert key in res
    assert res["frames"] == [0, 1, 2]
    assert res["instances_per_scan_mean"] == 4.0
    assert res["repeatability"] == 1.0 and len(res["repeatability_pairs"]) == 2
    assert res["car_purity"] == 1.0
    assert res["class_counts"]["car"]["total"] == 6
    assert out_png.stat().st_size > 10_000 and out_png.read_bytes()[:4] == b"\x89PNG"
    assert "repeatability" in capsys.readouterr().out


def test_bench_instances_wrong_gt_lowers_repeatability(tmp_path):
    root = write_sequence(tmp_path / "data")
    lines = (root / "poses" / "00.txt").read_text().splitlines()
    T = np.eye(4)
    T[1, 3] = 5.0  # frame 1 "GT" 5 m off: no instance of frame 0 finds its counterpart
    lines[1] = " ".join(f"{v:.9f}" for v in T[:3].ravel())
    (root / "poses" / "00.txt").write_text("\n".join(lines) + "\n")
    out_json = tmp_path / "b.json"
    assert main(["bench", "instances", "--data", str(root), "--sequence", "00", "--json", str(out_json),
                 "--repeats", "1", "--min-points", "100"]) == 0
    pairs = json.loads(out_json.read_text())["repeatability_pairs"]
    assert pairs[0]["repeatability"] == 0.0


def test_bench_instances_without_labels_is_a_clear_error(tmp_path, capsys):
    root = write_sequence(tmp_path / "data", labels=False)
    assert main(["bench", "instances", "--data", str(root), "--sequence", "00"]) == 2
    err = capsys.readouterr().err
    assert "no NNNNNN.label files" in err and "labels_dir" in err


def test_bench_instances_frame_selection_and_speed_keys(tmp_path, capsys):
    root = write_sequence(tmp_path / "data", n_frames=5)
    out_json = tmp_path / "b.json"
    assert main(["bench", "instances", "--data", str(root), "--sequence", "00", "--json", str(out_json),
                 "--repeats", "2", "--every", "2", "--max-frames", "2", "--threads", "1"]) == 0
    res = json.loads(out_json.read_text())
    assert res["frames"] == [0, 2] and res["threads"] == 1 and res["repeats"] == 2
    for key in ("load_ms_median", "load_ms_mean", "extract_ms_mean", "graph_ms_mean", "instances_ms_median",
                "instances_ms_mean", "first_call_ms"):
        assert res[key] > 0.0, key
    assert res["instances_ms_median"] >= res["graph_ms_median"]
    assert "extract+graph median" in capsys.readouterr().out
