"""Matcher training: instance cache, pair sampling/augmentation, tiny training runs, resume, CLI, shipped weights."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.config import Config, config_from_dict
from sgm_odometry.io.calib import Calib, write_calib
from sgm_odometry.io.pointcloud import write_bin, write_label
from sgm_odometry.io.poses import write_kitti_poses
from sgm_odometry.matching.augment import transform_instances
from sgm_odometry.matching.pair_dataset import (
    AugmentSettings,
    CachedFrame,
    CachedSequence,
    PairSampler,
    build_sequence_cache,
    load_frame,
    make_pair,
    save_frame,
    select_frames,
)
from sgm_odometry.matching.synthetic import synthetic_scene
from sgm_odometry.semantics import gt_correspondences
from sgm_odometry.types import Scan

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "sgm_odometry" / "matching" / "weights" / "deepsgm.pt"
CLASSES = tuple(Config().semantics.classes)


def _yaw(T: np.ndarray, yaw: float, t: tuple[float, float, float] = (0, 0, 0)) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.eye(4)
    R[:2, :2] = [[c, -s], [s, c]]
    R[:3, 3] = t
    return T @ R


def instance_sequence(seed: int, n_frames: int, step_m: float = 1.5, n_world: int = 120, fps: int = 16) -> CachedSequence:
    """A static world of random instances seen from poses along a curve: each frame holds the instances
    within 35 m, in its LiDAR frame, with world ids as GT instance ids (no simulator, milliseconds)."""
    rng = np.random.default_rng(seed)
    world = synthetic_scene(rng, n_world, class_names=CLASSES, fps_points=fps, half_size_m=70.0)
    frames = []
    for i in range(n_frames):
        T = _yaw(np.eye(4), 0.02 * i, (i * step_m - 20.0, 0.3 * i, 0.0))
        local = transform_instances(world, np.linalg.inv(T))
        keep = np.flatnonzero(np.linalg.norm(local.centroids_m[:, :2], axis=1) < 35.0)
        keep = keep[rng.random(keep.size) > 0.1]  # a few missed detections per frame
        inst = replace(local, centroids_m=local.centroids_m[keep], class_ids=local.class_ids[keep],
                       point_counts=local.point_counts[keep], extents_m=local.extents_m[keep],
                       fps_points_m=local.fps_points_m[keep], gt_instance_ids=world.gt_instance_ids[keep], frame_index=i)
        frames.append(CachedFrame(inst, T))
    return CachedSequence(f"s{seed}", frames)


def tiny_config(**training: object) -> Config:
    tc = {"pairs_per_epoch": 16, "val_pairs": 8, "batch_size": 8, "threads": 1, "max_minutes": 0,
          "pair_bin_edges_m": [0.0, 4.0, 15.0], "pair_bin_weights": [0.5, 0.5], **training}
    return config_from_dict({"training": tc, "matching": {"gcn_dims": [16, 16, 32], "attention_dim": None, "shape_mlp_dims": [8, 16],
                                                          "tnet_dims": [8], "sinkhorn_iterations": 20}})


# -- cache ----------------------------------------------------------------------------------------


def test_select_frames_strides_and_adds_consecutive() -> None:
    idx = np.arange(20)
    assert select_frames(idx, 5).tolist() == [0, 5, 10, 15]
    assert select_frames(idx, 5, consecutive_every=2).tolist() == [0, 1, 5, 10, 11, 15]
    assert select_frames(idx, 5, consecutive_every=1, max_frames=3).tolist() == [0, 1, 5]
    with pytest.raises(ValueError):
        select_frames(idx, 0)


def test_cached_frame_round_trip(tmp_path: Path) -> None:
    f = instance_sequence(0, 1).frames[0]
    save_frame(tmp_path / "a" / "000000.npz", f.instances, f.T_world_lidar)
    g = load_frame(tmp_path / "a" / "000000.npz")
    assert g.instances.class_names == f.instances.class_names
    for name in ("centroids_m", "class_ids", "fps_points_m", "gt_instance_ids", "extents_m", "point_counts"):
        np.testing.assert_array_equal(getattr(g.instances, name), getattr(f.instances, name))
    np.testing.assert_array_equal(g.T_world_lidar, f.T_world_lidar)
    assert list((tmp_path / "a").iterdir()) == [tmp_path / "a" / "000000.npz"]  # no temporary left


class BlobSource:
    """Labelled scans of three car blobs and one building blob; counts scan() calls."""

    def __init__(self, n: int) -> None:
        self.frame_indices = np.arange(n, dtype=np.int64)
        self.calls = 0

    def scan(self, i: int) -> Scan:
        self.calls += 1
        rng = np.random.default_rng(i)
        centres = np.array([[8.0, 0, -1], [0, 9, -1], [-10, -3, -1], [15, 15, 2]])
        sizes = np.array([1.5, 1.5, 1.5, 4.0])
        pts = np.concatenate([c + rng.uniform(-s / 2, s / 2, (500, 3)) for c, s in zip(centres, sizes)])
        sem = np.repeat(np.array([10, 10, 10, 50], np.uint16), 500)
        ids = np.repeat(np.array([1, 2, 3, 0], np.uint16), 500)
        return Scan(int(i), np.column_stack([pts, np.zeros(len(pts))]).astype(np.float32), sem, ids)

    def gt_poses_lidar(self) -> np.ndarray:
        return np.stack([_yaw(np.eye(4), 0.0, (0.1 * i, 0, 0)) for i in self.frame_indices])


def test_build_cache_extracts_then_reuses(tmp_path: Path) -> None:
    src = BlobSource(6)
    cfg = Config().semantics
    seq = build_sequence_cache(src, np.array([0, 2, 4]), tmp_path, cfg, "blob", progress=False)
    assert src.calls == 3 and len(seq) == 3
    assert [len(f.instances) for f in seq.frames] == [4, 4, 4]
    np.testing.assert_allclose(seq.positions_m[:, 0], [0.0, 0.2, 0.4])
    again = build_sequence_cache(src, np.array([0, 2, 4, 5]), tmp_path, cfg, "blob", progress=False)
    assert src.calls == 4  # only frame 5 is new
    np.testing.assert_array_equal(again.frames[1].instances.centroids_m, seq.frames[1].instances.centroids_m)


# -- pairs ----------------------------------------------------------------------------------------


def test_pair_sampler_respects_distance_bins() -> None:
    seq = instance_sequence(1, 30)
    sampler = PairSampler([seq], [0.0, 3.0, 10.0, 30.0], [1.0, 0.0, 1.0])
    specs = sampler.sample(np.random.default_rng(0), 200)
    d = np.array([s.distance_m for s in specs])
    assert np.all((d < 3.0) | ((d >= 10.0) & (d < 30.0)))
    assert 0.3 < np.mean(d < 3.0) < 0.7
    # the stored distance is the GT distance of the two frames
    s = specs[0]
    assert np.isclose(np.linalg.norm(seq.positions_m[s.a] - seq.positions_m[s.b]), s.distance_m)


def test_make_pair_gt_survives_augmentation() -> None:
    seq = instance_sequence(2, 12)
    fx, fy = seq.frames[2], seq.frames[9]
    plain = make_pair(fx, fy, np.random.default_rng(0), AugmentSettings.none(), 10, 1.0)
    ref = gt_correspondences(fx.instances, fy.instances, np.linalg.inv(fx.T_world_lidar) @ fy.T_world_lidar, 1.0)
    # without augmentation only the order changes: the same id pairs are found
    ids = lambda p, m: {(int(p.x.gt_instance_ids[i]), int(p.y.gt_instance_ids[j])) for i, j in m.pairs}  # noqa: E731
    ref_ids = {(int(fx.instances.gt_instance_ids[i]), int(fy.instances.gt_instance_ids[j])) for i, j in ref.pairs}
    assert ids(plain, plain.matches) == ref_ids and len(ref_ids) >= 10
    aug = AugmentSettings(max_yaw_deg=180.0, translation_jitter_m=2.0, z_jitter_m=0.2, max_dropout=0.3, max_centroid_noise_m=0.05)
    yaws = []
    for k in range(20):
        p = make_pair(fx, fy, np.random.default_rng(k), aug, 10, 1.0)
        i, j = p.matches.pairs.T
        cy = p.y.centroids_m[j] @ p.T_x_y[:3, :3].T + p.T_x_y[:3, 3]
        assert np.all(np.linalg.norm(cy - p.x.centroids_m[i], axis=1) < 1.0 + 0.5)
        assert ids(p, p.matches) <= ref_ids  # dropout removes, never invents correspondences
        assert len(p.matches.unmatched_x) + len(p.matches.pairs) == len(p.x)
        assert p.graph_x.neighbors.shape[0] == len(p.x)
        yaws.append(np.arctan2(p.T_x_y[1, 0], p.T_x_y[0, 0]))
    assert np.ptp(yaws) > np.pi  # rotations over (most of) the circle


# -- training ---------------------------------------------------------------------------------------


def test_tiny_training_reduces_loss_and_writes_checkpoint(tmp_path: Path) -> None:
    from sgm_odometry.matching.matcher import DeepSGMMatcher
    from sgm_odometry.matching.training import load_checkpoint, train_matcher

    cfg = tiny_config(learning_rate=3e-3)
    train = [instance_sequence(3, 16), instance_sequence(4, 16)]
    val = [instance_sequence(5, 10)]
    res = train_matcher(cfg, train, val, tmp_path, epochs=5, seed=0, progress=False)
    losses = [r["train_loss"] for r in res.history]
    assert res.epochs_done == 5 and len(losses) == 5
    assert losses[-1] < 0.8 * losses[0], losses
    assert res.history[-1]["val_loss"] < res.history[0]["val_loss"]
    blob = load_checkpoint(tmp_path / "checkpoint.pt")
    assert blob["epoch"] == 5
    assert (tmp_path / "curves.png").stat().st_size > 1000
    assert len(json.loads((tmp_path / "history.json").read_text())) == 5
    m = DeepSGMMatcher(cfg, weights_path=res.weights_path)
    meta = m.load_weights()
    assert meta["extra"]["epoch"] == res.best_epoch and meta["extra"]["seed"] == 0


def _same(a: list[dict[str, float]], b: list[dict[str, float]]) -> bool:
    """Equal epoch records (NaN equals NaN), timings ignored."""
    if len(a) != len(b):
        return False
    for ra, rb in zip(a, b):
        keys = {k for k in ra if not k.endswith("_s")}
        if keys != {k for k in rb if not k.endswith("_s")}:
            return False
        if not all(ra[k] == rb[k] or (ra[k] != ra[k] and rb[k] != rb[k]) for k in keys):
            return False
    return True


def test_resume_continues_and_equals_an_uninterrupted_run(tmp_path: Path) -> None:
    from sgm_odometry.errors import ModelError
    from sgm_odometry.matching.training import train_matcher

    cfg = tiny_config()
    train, val = [instance_sequence(6, 14)], [instance_sequence(7, 8)]
    with pytest.raises(ModelError):
        train_matcher(cfg, train, val, tmp_path / "a", epochs=2, resume=True, progress=False)
    first = train_matcher(cfg, train, val, tmp_path / "a", epochs=2, seed=1, progress=False)
    assert first.epochs_done == 2
    resumed = train_matcher(cfg, train, val, tmp_path / "a", epochs=3, seed=1, resume=True, progress=False)
    assert [r["epoch"] for r in resumed.history] == [1, 2, 3]
    assert _same(resumed.history[:2], first.history)
    straight = train_matcher(cfg, train, val, tmp_path / "b", epochs=3, seed=1, progress=False)
    assert resumed.history[2]["train_loss"] == pytest.approx(straight.history[2]["train_loss"], rel=1e-5)
    assert resumed.history[2]["val_loss"] == pytest.approx(straight.history[2]["val_loss"], rel=1e-5)
    other = config_from_dict({**cfg.model_dump(mode="python"), "matching": {"gcn_dims": [16, 16, 64]}})
    with pytest.raises(ModelError, match="architecture"):
        train_matcher(other, train, val, tmp_path / "a", epochs=4, resume=True, progress=False)


# -- CLI ------------------------------------------------------------------------------------------


def _write_blob_kitti(root: Path, seq: str, n: int) -> None:
    src = BlobSource(n)
    d = root / "sequences" / seq
    (d / "velodyne").mkdir(parents=True)
    (d / "labels").mkdir()
    calib = Calib(np.eye(4), {"P0": np.hstack([np.eye(3), np.zeros((3, 1))])})
    write_calib(d / "calib.txt", calib)
    (root / "poses").mkdir(exist_ok=True)
    write_kitti_poses(root / "poses" / f"{seq}.txt", src.gt_poses_lidar())
    for i in range(n):
        s = src.scan(i)
        write_bin(d / "velodyne" / f"{i:06d}.bin", s.points)
        write_label(d / "labels" / f"{i:06d}.label", s.semantic_raw, s.instance_id)


def _tiny_cli_setup(tmp_path: Path) -> Path:
    """Blob KITTI sequences 00 and 06 under tmp_path/data and a tiny-network config; returns the config path."""
    for seq in ("00", "06"):
        _write_blob_kitti(tmp_path / "data", seq, 6)
    cfg = tmp_path / "c.yaml"
    cfg.write_text("training:\n  threads: 1\n  batch_size: 4\n  min_gt_matches: 2\n"
                   "matching:\n  gcn_dims: [8, 8, 16]\n  shape_mlp_dims: [8]\n  tnet: false\n  attention_heads: 2\n")
    return cfg


def test_cli_trains_on_kitti_layout(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sgm_odometry.cli.app import main

    cfg = _tiny_cli_setup(tmp_path)
    out = tmp_path / "run"
    rc = main(["train", "--data", str(tmp_path / "data"), "--out", str(out), "--epochs", "1", "--train-sequences", "00",
               "--val-sequences", "06", "--frame-stride", "1", "--pairs-per-epoch", "4", "--val-pairs", "2",
               "--cache", str(tmp_path / "cache"), "--config", str(cfg), "--json", str(out / "t.json"),
               "--export", str(tmp_path / "exported.pt")])
    assert rc == 0
    js = json.loads((out / "t.json").read_text())
    assert js["epochs_done"] == 1 and js["data"]["train_frames"] == 6 and (tmp_path / "exported.pt").is_file()
    assert {"val_loss", "val_ip_pct", "val_ir_pct", "val_registered_pct"} <= set(js["history"][0])
    assert "best epoch 1" in capsys.readouterr().out


# -- shipped weights --------------------------------------------------------------------------------


@pytest.mark.skipif(not SHIPPED.is_file(), reason="no shipped weights in sgm_odometry/matching/weights/ yet")
def test_shipped_weights_match_a_simulated_consecutive_pair() -> None:
    from sgm_odometry.datasets.synthetic import SyntheticDataset
    from sgm_odometry.evaluation.pairs import inlier_precision
    from sgm_odometry.matching.matcher import DeepSGMMatcher
    from sgm_odometry.semantics import build_graph, extract_instances

    cfg = Config()
    ds = SyntheticDataset(route="test", frames=12, seed=3)
    poses = ds.gt_poses_lidar()
    i, j = 10, 11
    xs = extract_instances(ds.scan(i), cfg.semantics)
    ys = extract_instances(ds.scan(j), cfg.semantics)
    T_x_y = np.linalg.inv(poses[i]) @ poses[j]
    matcher = DeepSGMMatcher(cfg, weights_path=SHIPPED)
    matcher.load_weights()
    gt = gt_correspondences(xs, ys, T_x_y, 1.0)
    for yaw in (0.0, np.pi):  # as recorded, and the second scan turned around (reverse revisit)
        T_aug = _yaw(np.eye(4), yaw)
        yr = transform_instances(ys, T_aug)
        m = matcher.match(xs, build_graph(xs, cfg.semantics.graph_knn), yr, build_graph(yr, cfg.semantics.graph_knn))
        T = T_x_y @ np.linalg.inv(T_aug)
        ip = inlier_precision(yr.centroids_m[m.pairs[:, 1]], xs.centroids_m[m.pairs[:, 0]], T, 1.0)
        # most GT correspondences found, and most matches right (weights v3 trade ~0.5 point of IP on
        # consecutive pairs for recall on far ones: 24 of 27 right here, 25 GT correspondences)
        assert ip * len(m) >= 0.8 * len(gt) and ip >= 0.85, (yaw, len(m), len(gt), ip)


# -- fine-tuning from given weights ----------------------------------------------------------------


def _max_abs_diff(a: dict, b: dict) -> float:  # type: ignore[type-arg]
    """Largest parameter difference (BatchNorm running statistics move with any forward pass: left out)."""
    return max(float((a[k].double() - b[k].double()).abs().max()) for k in a
               if a[k].is_floating_point() and "running_" not in k)


def test_init_weights_starts_from_the_given_network_with_a_fresh_optimiser(tmp_path: Path) -> None:
    from sgm_odometry.matching.matcher import read_weights
    from sgm_odometry.matching.training import load_checkpoint, train_matcher

    train, val = [instance_sequence(8, 14)], [instance_sequence(9, 8)]
    src = train_matcher(tiny_config(learning_rate=3e-3), train, val, tmp_path / "src", epochs=2, seed=0, progress=False)
    _, w_src = read_weights(src.weights_path)
    # a negligible learning rate: the network after one epoch is (almost) where it started
    still = tiny_config(learning_rate=1e-9)
    ft = train_matcher(still, train, val, tmp_path / "ft", epochs=1, seed=5, progress=False, init_weights=src.weights_path)
    rnd = train_matcher(still, train, val, tmp_path / "rnd", epochs=1, seed=5, progress=False)
    _, w_ft = read_weights(ft.weights_path)
    _, w_rnd = read_weights(rnd.weights_path)
    assert _max_abs_diff(w_ft, w_src) < 1e-5
    assert _max_abs_diff(w_rnd, w_src) > 1e-2  # a random init (same seed) is elsewhere
    assert ft.history[0]["val_loss"] != pytest.approx(rnd.history[0]["val_loss"], rel=1e-3)
    # fresh optimiser and schedule: epochs count from 1, the lr is the config's, Adam has one epoch of steps
    blob = load_checkpoint(tmp_path / "ft" / "checkpoint.pt")
    assert blob["epoch"] == 1 and ft.history[0]["lr"] == pytest.approx(1e-9)
    assert blob["scheduler"]["last_epoch"] == 1
    steps = {int(s["step"]) for s in blob["optimizer"]["state"].values()}
    assert steps == {2}  # 16 pairs / batch 8 in this run only, not the source run's 4 steps
    init = json.loads(blob["init_json"])
    assert init["path"] == str(src.weights_path) and init["source_epoch"] == src.best_epoch
    meta, _ = read_weights(ft.weights_path)
    assert meta["extra"]["init_weights"]["sha256"] == init["sha256"] and "fresh" in init["optimizer"]
    assert ft.extra["init_weights"] == init and rnd.extra["init_weights"] is None
    # resume keeps the record (and ignores init_weights: the checkpoint holds the network)
    more = train_matcher(still, train, val, tmp_path / "ft", epochs=2, seed=5, resume=True, progress=False,
                         init_weights=tmp_path / "nonexistent.pt")
    assert more.epochs_done == 2 and more.extra["init_weights"] == init


def test_init_weights_of_another_architecture_is_a_clear_error(tmp_path: Path) -> None:
    from sgm_odometry.errors import ModelError
    from sgm_odometry.matching.training import train_matcher

    train, val = [instance_sequence(10, 10)], [instance_sequence(11, 6)]
    src = train_matcher(tiny_config(), train, val, tmp_path / "src", epochs=1, seed=0, progress=False)
    other = config_from_dict({**tiny_config().model_dump(mode="python"), "matching": {"gcn_dims": [16, 16, 64]}})
    with pytest.raises(ModelError, match="architecture .* differs"):
        train_matcher(other, train, val, tmp_path / "b", epochs=1, progress=False, init_weights=src.weights_path)
    with pytest.raises(ModelError, match="not found"):
        train_matcher(tiny_config(), train, val, tmp_path / "c", epochs=1, progress=False,
                      init_weights=tmp_path / "missing.pt")


def test_cli_init_weights_for_the_matcher(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sgm_odometry.cli.app import main

    cfg = _tiny_cli_setup(tmp_path)
    common = ["--data", str(tmp_path / "data"), "--epochs", "1", "--train-sequences", "00", "--val-sequences", "06",
              "--frame-stride", "1", "--pairs-per-epoch", "4", "--val-pairs", "2", "--cache", str(tmp_path / "cache"),
              "--config", str(cfg)]
    assert main(["train", *common, "--out", str(tmp_path / "a"), "--json", str(tmp_path / "a.json")]) == 0
    assert json.loads((tmp_path / "a.json").read_text())["init_weights"] is None
    w = tmp_path / "a" / "deepsgm.pt"
    assert main(["train", "matcher", *common, "--out", str(tmp_path / "b"), "--init-weights", str(w),
                 "--json", str(tmp_path / "b.json")]) == 0
    js = json.loads((tmp_path / "b.json").read_text())
    assert js["init_weights"]["path"] == str(w) and js["init_weights"]["source_epoch"] == 1
    capsys.readouterr()
    rc = main(["train", *common, "--out", str(tmp_path / "c"), "--init-weights", str(SHIPPED)])
    err = capsys.readouterr().err
    assert rc == 2 and "architecture" in err and "differs" in err and len(err.strip().splitlines()) == 1


def test_weight_average_is_validated_exported_and_resumed(tmp_path: Path) -> None:
    from sgm_odometry.errors import ModelError
    from sgm_odometry.matching.matcher import read_weights
    from sgm_odometry.matching.training import load_checkpoint, train_matcher

    train, val = [instance_sequence(10, 14)], [instance_sequence(11, 8)]
    plain = train_matcher(tiny_config(learning_rate=3e-3), train, val, tmp_path / "plain", epochs=2, seed=2, progress=False)
    cfg = tiny_config(learning_rate=3e-3, ema_decay=0.5)
    avg = train_matcher(cfg, train, val, tmp_path / "ema", epochs=2, seed=2, progress=False)
    # same steps (the average does not touch the optimised network), another network validated and exported
    assert avg.history[0]["train_loss"] == pytest.approx(plain.history[0]["train_loss"], rel=1e-6)
    assert avg.history[1]["val_loss"] != pytest.approx(plain.history[1]["val_loss"], rel=1e-4)
    blob = load_checkpoint(tmp_path / "ema" / "checkpoint.pt")
    assert int(blob["ema"]["n_averaged"]) == 4  # 16 pairs / batch 8 x 2 epochs
    avg_w = {k.removeprefix("module."): v for k, v in blob["ema"].items() if k != "n_averaged"}
    assert _max_abs_diff(avg_w, blob["model"]) > 1e-4
    if avg.best_epoch == 2:
        _, exported = read_weights(avg.weights_path)
        assert _max_abs_diff(exported, avg_w) == 0.0
    # resume carries the average on; a config without it cannot resume that checkpoint, nor the reverse
    more = train_matcher(cfg, train, val, tmp_path / "ema", epochs=3, seed=2, resume=True, progress=False)
    straight = train_matcher(cfg, train, val, tmp_path / "ema3", epochs=3, seed=2, progress=False)
    assert more.history[2]["val_loss"] == pytest.approx(straight.history[2]["val_loss"], rel=1e-5)
    with pytest.raises(ModelError, match="weight average"):
        train_matcher(tiny_config(learning_rate=3e-3), train, val, tmp_path / "ema", epochs=4, resume=True, progress=False)
    with pytest.raises(ModelError, match="weight average"):
        train_matcher(cfg, train, val, tmp_path / "plain", epochs=3, resume=True, progress=False)


def test_distillation_pulls_a_narrower_student_towards_its_teacher(tmp_path: Path) -> None:
    import torch

    from sgm_odometry.errors import ModelError
    from sgm_odometry.matching.loss import distillation_loss
    from sgm_odometry.matching.model import DeepSGM
    from sgm_odometry.matching.training import load_teacher, train_matcher

    from .helpers import batch, pairs

    train, val = [instance_sequence(12, 14)], [instance_sequence(13, 8)]
    teacher_run = train_matcher(tiny_config(learning_rate=3e-3), train, val, tmp_path / "t", epochs=2, seed=0, progress=False)
    base = tiny_config(learning_rate=3e-3, distill_from=str(teacher_run.weights_path), distill_weight=1.0).model_dump(mode="python")
    student_cfg = config_from_dict({**base, "matching": {**base["matching"], "attention_dim": 16, "attention_heads": 2}})
    names = tuple(student_cfg.semantics.classes)
    teacher = load_teacher(teacher_run.weights_path, names)
    assert teacher.cfg.attention_dim is None and not any(p.requires_grad for p in teacher.parameters())
    plain_cfg = config_from_dict({**base, "training": {**base["training"], "distill_weight": 0.0},
                                  "matching": {**base["matching"], "attention_dim": 16, "attention_heads": 2}})
    from sgm_odometry.matching.training import load_checkpoint

    def student(cfg: object, out: str) -> DeepSGM:
        res = train_matcher(cfg, train, val, tmp_path / out, epochs=6, seed=0, progress=False)  # type: ignore[arg-type]
        net = DeepSGM(student_cfg.matching, len(names)).eval()
        net.load_state_dict(load_checkpoint(res.checkpoint_path)["model"])  # the last epoch (not the best by F1)
        return net

    distilled, plain = student(student_cfg, "s"), student(plain_cfg, "p")  # same seed, pairs and steps
    bx, by, _ = batch(pairs(21, (12, 17)))
    with torch.no_grad():
        lt = teacher(bx, by)
        d_distilled, d_plain = float(distillation_loss(distilled(bx, by), lt)), float(distillation_loss(plain(bx, by), lt))
    assert d_distilled < d_plain
    with pytest.raises(ModelError, match="classes"):
        load_teacher(teacher_run.weights_path, names[:-1])


def test_export_last_epoch_writes_the_checkpoint_network(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import torch

    from sgm_odometry.cli.app import main
    from sgm_odometry.errors import ModelError
    from sgm_odometry.matching.matcher import read_weights
    from sgm_odometry.matching.training import export_last_epoch, load_checkpoint, train_matcher

    train, val = [instance_sequence(14, 12)], [instance_sequence(15, 6)]
    cfg = tiny_config(learning_rate=3e-3)
    res = train_matcher(cfg, train, val, tmp_path / "r", epochs=3, seed=0, progress=False)
    out = export_last_epoch(cfg, res.checkpoint_path, tmp_path / "last.pt")
    meta, state = read_weights(out)
    blob = load_checkpoint(res.checkpoint_path)
    assert meta["extra"]["epoch"] == 3 and meta["extra"]["validation"]["val_loss"] == pytest.approx(res.history[-1]["val_loss"])
    assert all(torch.equal(state[k], blob["model"][k]) for k in state)
    other = config_from_dict({**cfg.model_dump(mode="python"), "matching": {"gcn_dims": [16, 16, 64]}})
    with pytest.raises(ModelError, match="architecture"):
        export_last_epoch(other, res.checkpoint_path, tmp_path / "x.pt")
    # CLI: on a finished run, --resume with the epochs done trains nothing and exports the last epoch
    cli_cfg = _tiny_cli_setup(tmp_path)
    common = ["--data", str(tmp_path / "data"), "--train-sequences", "00", "--val-sequences", "06", "--frame-stride", "1",
              "--pairs-per-epoch", "4", "--val-pairs", "2", "--cache", str(tmp_path / "cache"), "--config", str(cli_cfg),
              "--out", str(tmp_path / "cli")]
    assert main(["train", "matcher", *common, "--epochs", "2"]) == 0
    assert main(["train", "matcher", *common, "--epochs", "2", "--resume", "--export-last", str(tmp_path / "cli_last.pt")]) == 0
    assert read_weights(tmp_path / "cli_last.pt")[0]["extra"]["epoch"] == 2
    capsys.readouterr()
    rc = main(["train", "segmenter", "--out", str(tmp_path / "seg"), "--export-last", str(tmp_path / "s.pt")])
    assert rc == 2 and "--export-last" in capsys.readouterr().err
