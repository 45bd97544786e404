from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from sgm_odometry.errors import ModelError
from sgm_odometry.segmentation.dataset import (
    AugmentSettings, CachedSequence, augment, build_cache, load_cache, rare_class_index, select_frames, simulation_seed,
)
from sgm_odometry.segmentation.model import SegNetSpec
from sgm_odometry.segmentation.projection import ProjectionParams
from sgm_odometry.segmentation.segmenter import load_weights
from sgm_odometry.segmentation.training import (
    TrainSettings, class_weights, confusion, iou_from_confusion, lovasz_softmax, miou, miou_interval, train_segmenter,
)
from sgm_odometry.types import Scan


def test_class_weights_inverse_sqrt_frequency() -> None:
    counts = np.zeros(20, np.int64)
    counts[0] = 10**6  # unlabelled: ignored
    counts[1], counts[2] = 400, 100
    w = class_weights(counts)
    assert w[0] == 0 and (w[3:] == 0).all()
    assert np.isclose(w[2] / w[1], 2.0) and np.isclose(w[1:3].mean(), 1.0)


def test_lovasz_of_hard_predictions_is_one_minus_mean_iou() -> None:
    rng = np.random.default_rng(0)
    gt = rng.integers(1, 4, 500)
    pred = np.where(rng.random(500) < 0.7, gt, rng.integers(1, 4, 500))
    probs = torch.nn.functional.one_hot(torch.from_numpy(pred), 4).float()
    loss = float(lovasz_softmax(probs, torch.from_numpy(gt)))
    iou = iou_from_confusion(confusion(pred, gt, 4))
    assert np.isclose(loss, 1.0 - np.nanmean(iou[1:]), atol=1e-5)
    # ignored pixels do not count
    gt_ign = gt.copy()
    gt_ign[:250] = 0
    iou2 = iou_from_confusion(confusion(pred[250:], gt[250:], 4))
    assert np.isclose(float(lovasz_softmax(probs, torch.from_numpy(gt_ign))), 1.0 - np.nanmean(iou2[1:]), atol=1e-5)


def test_iou_and_miou_over_present_classes() -> None:
    gt = np.array([0, 1, 1, 2, 2, 2])
    pred = np.array([5, 1, 2, 2, 2, 2])
    cm = confusion(pred, gt, 6)
    assert cm.sum() == 5  # gt 0 left out
    iou = iou_from_confusion(cm)
    assert np.isclose(iou[1], 0.5) and np.isclose(iou[2], 0.75) and np.isnan(iou[3]) and np.isnan(iou[0])
    assert np.isclose(miou(iou, [1, 2, 3], cm.sum(1)), 0.625)


def test_miou_interval_resamples_the_scans() -> None:
    good = confusion(np.array([1, 1, 2, 2]), np.array([1, 1, 2, 2]), 4)  # mIoU 1
    bad = confusion(np.array([2, 2, 1, 1]), np.array([1, 1, 2, 2]), 4)  # mIoU 0
    assert miou_interval(np.stack([good] * 5), [1, 2]) == (1.0, 1.0)  # identical scans: no spread
    lo, hi = miou_interval(np.stack([good] * 10 + [bad] * 10), [1, 2])
    point = miou(iou_from_confusion(sum([good] * 10 + [bad] * 10)), [1, 2], (good * 20).sum(1))
    assert 0.0 < lo < point < hi < 1.0
    lo_many, hi_many = miou_interval(np.stack([good] * 100 + [bad] * 100), [1, 2])
    assert hi_many - lo_many < hi - lo  # more scans, narrower interval
    assert np.isnan(miou_interval(np.zeros((0, 4, 4)), [1, 2])[0])


def test_select_frames_and_seeds() -> None:
    np.testing.assert_array_equal(select_frames(np.arange(100), 10, 5), np.arange(5, 100, 10))
    assert select_frames(np.arange(100), 1, 0, 4).tolist() == [0, 33, 66, 99]
    assert simulation_seed(0, "07") == 7 and simulation_seed(2, "07") == 2007


def _toy_sequence(tmp: Path, name: str, n: int, seed: int) -> CachedSequence:
    """Scans whose label follows the height: ground (road) below -1.2 m, building above."""
    rng = np.random.default_rng(seed)
    scans = []
    for i in range(n):
        az = rng.uniform(-np.pi, np.pi, 3000)
        el = np.deg2rad(rng.uniform(-24, 2, 3000))
        r = np.where(el < np.deg2rad(-6), 1.73 / np.maximum(np.sin(-el), 0.05), rng.uniform(8, 15, 3000))
        pts = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el), np.full_like(r, 0.2)], 1)
        sem = np.where(pts[:, 2] < -1.2, 40, 50).astype(np.uint16)  # road, building
        scans.append(Scan(i, pts.astype(np.float32), sem, np.zeros(3000, np.uint16)))
    return build_cache(iter(scans), n, tmp / name, ProjectionParams(width=64), {"sequence": name, "toy": seed})


def test_cache_is_reused_and_rebuilt_when_the_request_changes(tmp_path: Path) -> None:
    a = _toy_sequence(tmp_path, "t", 2, 0)
    assert a.images.shape == (2, 5, 64, 64) and a.labels.max() == 13  # building train id
    meta = json.loads((tmp_path / "t" / "meta.json").read_text())
    assert sum(meta["pixel_counts"]) == int((np.asarray(a.labels) > 0).sum())
    b = load_cache(tmp_path / "t")
    np.testing.assert_array_equal(np.asarray(a.labels), np.asarray(b.labels))
    c = _toy_sequence(tmp_path, "t", 3, 0)
    assert len(c) == 3


def _toy_run(tmp_path: Path, epochs: int, steps_per_epoch: int) -> tuple[list, list, SegNetSpec, TrainSettings]:
    """Training and validation toy sequences, a tiny network spec and settings for a run of a few seconds."""
    train = [_toy_sequence(tmp_path, "tr", 4, 0)]
    val = [_toy_sequence(tmp_path, "va", 2, 1)]
    spec = SegNetSpec(widths=(8, 8, 8), blocks=(0, 1), stem_stride_w=1)
    st = TrainSettings(epochs=epochs, steps_per_epoch=steps_per_epoch, batch_size=2, lr=1e-2, warmup_steps=2, seed=0,
                       augment=AugmentSettings(crop_width=32))
    return train, val, spec, st


def test_training_learns_a_toy_task_and_resumes(tmp_path: Path) -> None:
    train, val, spec, st = _toy_run(tmp_path, epochs=3, steps_per_epoch=12)
    out = tmp_path / "run"
    res = train_segmenter(train, val, out, ProjectionParams(width=64), ["building"], spec, st)
    assert res.epochs_done == 3 and (out / "checkpoint.pt").is_file() and (out / "curves.png").is_file()
    assert res.history[-1]["val_iou"]["building"] > 0.8  # untrained: ~0.4 (half the pixels)
    model, meta = load_weights(res.weights_path)
    assert meta["extra"]["epoch"] == res.best_epoch
    # resume to epoch 4 continues the history instead of starting over
    st4 = TrainSettings(**{**st.__dict__, "epochs": 4})
    res2 = train_segmenter(train, val, out, ProjectionParams(width=64), ["building"], spec, st4, resume=True)
    assert [r["epoch"] for r in res2.history] == [1, 2, 3, 4]
    assert res2.history[:3] == res.history
    (out / "checkpoint.pt").write_bytes(b"junk")
    with pytest.raises(ModelError, match="cannot resume"):
        train_segmenter(train, val, out, ProjectionParams(width=64), ["building"], spec, st4, resume=True)


def test_fine_tuning_into_a_grown_network(tmp_path: Path) -> None:
    train, val, spec, st = _toy_run(tmp_path, epochs=1, steps_per_epoch=4)
    src = train_segmenter(train, val, tmp_path / "src", ProjectionParams(width=64), ["building"], spec, st)
    grown_spec = SegNetSpec(widths=(8, 8, 8), blocks=(1, 2), stem_stride_w=1)
    res = train_segmenter(train, val, tmp_path / "grown", ProjectionParams(width=64), ["building"], grown_spec, st,
                          init_weights=src.weights_path)
    model, _ = load_weights(res.weights_path)
    assert model.spec == grown_spec
    src_model, _ = load_weights(src.weights_path)
    assert not torch.equal(model.head.weight, src_model.head.weight)  # trained on after growing
    with pytest.raises(ModelError, match="cannot grow"):
        train_segmenter(train, val, tmp_path / "bad", ProjectionParams(width=64), ["building"],
                        SegNetSpec(widths=(8, 8, 16), blocks=(0, 1), stem_stride_w=1), st, init_weights=src.weights_path)


def _rare_sequences() -> list[CachedSequence]:
    """Two sequences of 64 x 256 label images: road everywhere, a pole (train id 18, 2 columns) in frame 1 of the
    second sequence only, a car (id 1, 40 columns) in every frame of the first."""
    seqs = []
    for k in range(2):
        lab = np.full((3, 64, 256), 9, np.uint8)
        if k == 0:
            lab[:, 40:, 100:140] = 1
        else:
            lab[1, 20:40, 200:202] = 18
        img = np.ones((3, 5, 64, 256), np.float16)
        seqs.append(CachedSequence(f"s{k}", img, lab, np.arange(3)))
    return seqs


def test_rare_class_crops_find_and_hold_the_rare_class() -> None:
    seqs = _rare_sequences()
    idx = rare_class_index(seqs, [1, 18, 15])  # vegetation (15) is absent: not drawable
    assert idx is not None and idx.classes.tolist() == [1, 18]
    assert idx.probs[1] > idx.probs[0] and abs(idx.probs.sum() - 1.0) < 1e-9  # rarer = drawn more often
    assert idx.frames[1].tolist() == [[1, 1]] and idx.frames[0].shape == (3, 2)
    rng = np.random.default_rng(0)
    draws = [idx.draw(rng) for _ in range(200)]
    assert all(d == (18, 1, 1) for d in draws if d[0] == 18) and 100 < sum(d[0] == 18 for d in draws) < 200
    aug = AugmentSettings(crop_width=32, max_dropout=0.0)
    held = [bool((augment(seqs[1].images[1], seqs[1].labels[1], rng, aug, centre_class=18)[1] == 18).any()) for _ in range(50)]
    assert all(held)  # the centred crop always holds the pole, wherever yaw and flips put it
    anywhere = [bool((augment(seqs[1].images[1], seqs[1].labels[1], rng, aug)[1] == 18).any()) for _ in range(200)]
    assert np.mean(anywhere) < 0.4  # a random 32-column crop of 256 rarely does
    assert rare_class_index(seqs, [15]) is None


def test_training_with_rare_class_crops_runs(tmp_path: Path) -> None:
    train, val, spec, st = _toy_run(tmp_path, epochs=1, steps_per_epoch=4)
    st = TrainSettings(**{**st.__dict__, "rare_class_crops": 1.0})
    res = train_segmenter(train, val, tmp_path / "rare", ProjectionParams(width=64), ["building"], spec, st)
    assert res.epochs_done == 1
    _, meta = load_weights(res.weights_path)
    assert meta["extra"]["train_settings"]["rare_class_crops"] == 1.0


def test_training_in_bfloat16_learns_keeps_float32_weights_and_checks_the_precision(tmp_path: Path) -> None:
    train, val, spec, st = _toy_run(tmp_path, epochs=3, steps_per_epoch=12)
    st16 = TrainSettings(**{**st.__dict__, "precision": "bfloat16"})
    res = train_segmenter(train, val, tmp_path / "bf16", ProjectionParams(width=64), ["building"], spec, st16)
    assert res.history[-1]["val_iou"]["building"] > 0.8
    model, meta = load_weights(res.weights_path)
    assert meta["extra"]["train_settings"]["precision"] == "bfloat16"
    assert all(p.dtype == torch.float32 for p in model.parameters())  # autocast: float32 master weights
    with pytest.raises(ModelError, match="precision"):
        train_segmenter(train, val, tmp_path / "bad", ProjectionParams(width=64), ["building"], spec,
                        TrainSettings(**{**st.__dict__, "precision": "auto"}))
