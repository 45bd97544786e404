from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from sgm_odometry.config import config_from_dict
from sgm_odometry.datasets.predicted import PredictedLabelsDataset
from sgm_odometry.errors import ConfigError, ModelError
from sgm_odometry.labelmap import semantic_kitti
from sgm_odometry.segmentation.model import RangeSegNet, SegNetSpec
from sgm_odometry.segmentation.segmenter import load_weights, make_segmenter, network_input, row_curvature, train_to_raw_lut
from sgm_odometry.types import Scan
from tests.segmentation.conftest import TINY_SPEC, ring_scan


@pytest.mark.parametrize("stride", [1, 2])
def test_model_keeps_the_image_size(stride: int) -> None:
    m = RangeSegNet(SegNetSpec(widths=(4, 8, 8), blocks=(1, 0), stem_stride_w=stride, n_classes=20)).eval()
    with torch.no_grad():
        out = m(torch.zeros(2, 6, 16, 64))
    assert out.shape == (2, 20, 16, 64)


def test_spec_round_trip_and_block_count_check() -> None:
    s = SegNetSpec(widths=(8, 16, 24), blocks=(1, 2), stem_stride_w=2)
    assert SegNetSpec.from_dict(s.to_dict()) == s
    with pytest.raises(ValueError):
        RangeSegNet(SegNetSpec(widths=(8, 16), blocks=(1, 1)))


def test_network_input_masks_empty_pixels() -> None:
    img = np.ones((5, 4, 8), np.float32) * 3
    mask = np.zeros((4, 8), bool)
    mask[1, 2] = True
    x = network_input(img, mask, np.full(5, 1.0), np.full(5, 2.0))
    assert x.shape == (6, 4, 8)
    assert np.allclose(x[:5, 1, 2], 1.0) and x[5, 1, 2] == 1.0
    assert np.count_nonzero(x) == 6


def test_row_curvature_reads_relief_along_rows_only() -> None:
    r = np.full((3, 8), 10.0, np.float32)
    r[0, 4] += 0.05  # a 5 cm bump in row 0
    r[1] += np.arange(8, dtype=np.float32) * 0.3  # a plane seen at an angle: linear in the row, no curvature
    r[2, 3] = 30.0  # a depth jump: clipped
    mask = np.ones((3, 8), bool)
    mask[2, 6] = False
    c = row_curvature(r, mask)
    np.testing.assert_allclose(c[0], [0, 0, 0, -0.5, 1.0, -0.5, 0, 0], atol=1e-4)
    np.testing.assert_allclose(c[1], 0.0, atol=1e-4)
    assert c[2, 3] == 4.0 and c[2, 2] == -4.0 and c[2, 5] == 0 and c[2, 6] == 0 and c[2, 7] == 0  # clipped; empty neighbours
    x = network_input(np.stack([r, r, r, r, r]), mask, np.zeros(5), np.ones(5), in_channels=7)
    assert x.shape == (7, 3, 8)
    np.testing.assert_array_equal(x[6], c)
    np.testing.assert_array_equal(network_input(np.stack([r] * 5)[None], mask[None], np.zeros(5), np.ones(5), 7)[0], x)
    with pytest.raises(ValueError):
        network_input(np.stack([r] * 5), mask, np.zeros(5), np.ones(5), in_channels=8)


def test_train_to_raw_lut_inverts_the_learning_map() -> None:
    lm = semantic_kitti()
    lut = train_to_raw_lut()
    assert lut[0] == 0
    np.testing.assert_array_equal(lm.to_train(lut[1:]), np.arange(1, 20))


def test_weights_round_trip_and_predict_gives_raw_ids(tiny_weights: Path) -> None:
    model, meta = load_weights(tiny_weights)
    assert meta["spec"]["widths"] == list(TINY_SPEC.widths)
    seg = make_segmenter(None, weights_path=tiny_weights)
    pts = ring_scan(np.random.default_rng(0))
    lab = seg.predict(pts)
    assert lab.shape == (pts.shape[0],) and lab.dtype == np.uint32
    train = semantic_kitti().to_train(lab)
    assert (train >= 1).all()  # never 'unlabelled', always a raw id of a train class
    assert set(seg.last_timing_s) == {"project", "intensity", "network", "knn", "vote"}
    # same weights, same answer
    np.testing.assert_array_equal(make_segmenter(None, weights_path=tiny_weights).predict(pts), lab)


def test_config_selects_weights_and_missing_or_corrupt_files_are_model_errors(tmp_path: Path, tiny_weights: Path) -> None:
    cfg = config_from_dict({"segmentation": {"weights_path": str(tiny_weights), "knn_k": 3}}, "test")
    seg = make_segmenter(cfg)
    assert seg.knn.k == 3
    with pytest.raises(ModelError, match="not found"):
        make_segmenter(config_from_dict({"segmentation": {"weights_path": str(tmp_path / "nope.pt")}}, "test"))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(ModelError, match="cannot load"):
        load_weights(bad)
    torch.save({"metadata": {"format": "other"}, "state_dict": {}}, tmp_path / "other.pt")
    with pytest.raises(ModelError, match="not a segmenter"):
        load_weights(tmp_path / "other.pt")


class _ListDataset:
    sequence = "42"

    def __init__(self, scans: list[Scan]) -> None:
        self._scans = scans

    @property
    def frame_indices(self) -> np.ndarray:
        return np.arange(len(self._scans), dtype=np.int64)

    @property
    def calib(self):  # type: ignore[no-untyped-def]
        return "calib"

    def scan(self, i: int) -> Scan:
        return self._scans[i]

    def gt_poses_lidar(self) -> np.ndarray:
        return np.tile(np.eye(4), (len(self._scans), 1, 1))

    def timestamps_s(self) -> None:
        return None

    def __len__(self) -> int:
        return len(self._scans)

    def gt_poses_camera(self) -> str:
        return "passed through"


def test_predicted_labels_dataset_replaces_labels(tiny_weights: Path) -> None:
    pts = ring_scan(np.random.default_rng(1))
    gt = np.full(pts.shape[0], 40, np.uint16)
    base = _ListDataset([Scan(0, pts, gt, np.full(pts.shape[0], 7, np.uint16)), Scan(1, pts[:100])])
    seg = make_segmenter(None, weights_path=tiny_weights)
    ds = PredictedLabelsDataset(base, seg)
    s0, s1 = list(ds)
    np.testing.assert_array_equal(s0.semantic_raw, seg.predict(pts) & 0xFFFF)
    assert s0.instance_id is not None and not s0.instance_id.any()
    assert s1.has_labels and s1.semantic_raw.shape == (100,)
    assert len(ds.predict_seconds) == 2 and ds.has_labels and ds.sequence == "42"
    assert ds.gt_poses_lidar().shape == (2, 4, 4) and ds.gt_poses_camera() == "passed through"


def test_fused_batchnorm_gives_the_same_logits() -> None:
    from sgm_odometry.segmentation.model import fuse_batchnorm

    torch.manual_seed(0)
    m = RangeSegNet(SegNetSpec(widths=(4, 8, 8), blocks=(1, 1), stem_stride_w=2))
    m.train()
    with torch.no_grad():  # give the BN layers non-trivial running statistics
        for _ in range(3):
            m(torch.randn(2, 6, 16, 64) * 3 + 1)
    m.eval()
    x = torch.randn(1, 6, 16, 64)
    f = fuse_batchnorm(m)
    assert not any(isinstance(k, torch.nn.BatchNorm2d) for k in f.modules())
    assert any(isinstance(k, torch.nn.BatchNorm2d) for k in m.modules())
    with torch.no_grad():
        torch.testing.assert_close(f(x), m(x), atol=1e-4, rtol=1e-4)


def test_grown_network_starts_as_the_source_and_then_trains_its_new_blocks() -> None:
    from sgm_odometry.segmentation.model import grow_from

    torch.manual_seed(1)
    src = RangeSegNet(SegNetSpec(widths=(4, 8, 8), blocks=(0, 1), stem_stride_w=2))
    src.train()
    with torch.no_grad():
        for _ in range(3):
            src(torch.randn(2, 6, 16, 64) * 3 + 1)
    src.eval()
    x = torch.randn(1, 6, 16, 64)
    deeper = grow_from(src, SegNetSpec(widths=(4, 8, 8), blocks=(2, 1), stem_stride_w=2)).eval()
    assert len(deeper.down[0]) == 3 and len(src.down[0]) == 1
    with torch.no_grad():
        torch.testing.assert_close(deeper(x), src(x))
    # the stem stride changes the function, not the parameters
    finer = grow_from(src, SegNetSpec(widths=(4, 8, 8), blocks=(0, 1), stem_stride_w=1)).eval()
    assert all(torch.equal(a, b) for a, b in zip(finer.state_dict().values(), src.state_dict().values()))
    # a gradient step moves the added blocks away from the identity
    deeper.train()
    loss = deeper(torch.randn(2, 6, 16, 64)).square().mean()
    loss.backward()
    assert float(deeper.down[0][1].b[1].weight.grad.abs().sum()) > 0
    # an added input channel starts with zero weights: the same function of the old channels
    wider = grow_from(src, SegNetSpec(in_channels=7, widths=(4, 8, 8), blocks=(0, 1), stem_stride_w=2)).eval()
    with torch.no_grad():
        torch.testing.assert_close(wider(torch.cat([x, torch.randn(1, 1, 16, 64)], 1)), src(x))
    for bad in (SegNetSpec(widths=(4, 8, 16), blocks=(0, 1)), SegNetSpec(widths=(4, 8, 8), blocks=(0, 0)),
                SegNetSpec(in_channels=5, widths=(4, 8, 8), blocks=(0, 1))):
        with pytest.raises(ValueError):
            grow_from(src, bad)


def test_inference_precision_from_the_config_and_bfloat16_logits_follow_float32(tiny_weights: Path) -> None:
    from sgm_odometry.segmentation.projection import project
    from sgm_odometry.segmentation.segmenter import cpu_has_native_bfloat16, resolve_precision

    assert resolve_precision("float32") == "float32" and resolve_precision("bfloat16") == "bfloat16"
    assert resolve_precision("auto") == ("bfloat16" if cpu_has_native_bfloat16() else "float32")
    with pytest.raises(ValueError, match="float16"):
        resolve_precision("float16")
    with pytest.raises(ConfigError, match="inference_precision"):
        config_from_dict({"segmentation": {"inference_precision": "float16"}})

    def seg(precision: str):  # type: ignore[no-untyped-def]
        cfg = config_from_dict({"segmentation": {"inference_precision": precision}})
        return make_segmenter(cfg, weights_path=tiny_weights)

    s32, s16 = seg("float32"), seg("bfloat16")
    assert (s32.precision, s16.precision) == ("float32", "bfloat16")
    assert next(s16.model.parameters()).dtype == torch.bfloat16
    rimg = project(ring_scan(np.random.default_rng(2)), s32.projection)
    l32, l16 = s32.pixel_logits(rimg), s16.pixel_logits(rimg)
    assert l16.dtype == np.float32 and l16.shape == l32.shape
    assert not np.array_equal(l16, l32)  # really another arithmetic
    np.testing.assert_allclose(l16, l32, atol=0.05 * float(np.abs(l32).max()))  # bfloat16 keeps 8 bits of mantissa


def test_test_time_flip_averages_the_mirror_image_and_is_mirror_equivariant(tiny_weights: Path) -> None:
    from dataclasses import replace

    from sgm_odometry.segmentation.projection import project
    from sgm_odometry.segmentation.segmenter import mirrored_input

    with pytest.raises(ConfigError, match="test_time_flip"):
        config_from_dict({"segmentation": {"test_time_flip": "twice"}})

    def seg(flip: bool):  # type: ignore[no-untyped-def]
        cfg = config_from_dict({"segmentation": {"inference_precision": "float32", "test_time_flip": flip}})
        s = make_segmenter(cfg, weights_path=tiny_weights)
        s.mean = s.mean.copy()
        s.mean[2] = 0.3  # a y offset, which the mirrored input must respect
        return s

    flip, plain = seg(True), seg(False)
    assert flip.test_time_flip and not plain.test_time_flip
    rng = np.random.default_rng(3)
    pts = ring_scan(rng)
    pts[:, 3] = rng.uniform(0.0, 1.0, len(pts))  # content that is not mirror-symmetric
    rimg = project(pts, flip.projection)
    img = rimg.image[:, :, ::-1].copy()
    img[2] = -img[2]
    mirror = replace(rimg, image=img, mask=rimg.mask[:, ::-1].copy())

    c = flip.model.spec.in_channels
    x = torch.from_numpy(network_input(rimg.image, rimg.mask, flip.mean, flip.std, c)[None])
    np.testing.assert_allclose(mirrored_input(x, float(flip.mean[2]), float(flip.std[2]))[0].numpy(),
                               network_input(mirror.image, mirror.mask, flip.mean, flip.std, c), atol=1e-5)
    p, p_mirror = plain.pixel_logits(rimg), plain.pixel_logits(mirror)
    assert not np.allclose(p_mirror, p[:, :, ::-1], atol=1e-3)  # one network pass is not mirror-equivariant
    f, f_mirror = flip.pixel_logits(rimg), flip.pixel_logits(mirror)
    np.testing.assert_allclose(f, 0.5 * (p + p_mirror[:, :, ::-1]), atol=1e-4)
    np.testing.assert_allclose(f_mirror, f[:, :, ::-1], atol=1e-4)  # the average is
    assert flip.predict(pts).shape == (len(pts),)
