"""Intensity histogram matching (segmentation.intensity_normalisation) and its use in weights, inference, training."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from sgm_odometry.config import Config
from sgm_odometry.segmentation.dataset import AugmentSettings, augment
from sgm_odometry.segmentation.intensity import (
    RunningIntensityMatcher,
    map_through_quantiles,
    match_intensities,
    normalise_image_intensity,
    reference_quantiles,
    scan_quantiles,
    sequence_quantiles,
)
from sgm_odometry.segmentation.model import RangeSegNet
from sgm_odometry.segmentation.projection import project
from sgm_odometry.segmentation.segmenter import load_weights, make_segmenter, save_weights, weights_intensity_reference
from tests.segmentation.conftest import TINY_PROJ, TINY_SPEC, ring_scan

LEVELS = np.linspace(0.0, 1.0, 101)


def _ref() -> np.ndarray:
    # a "simulator" reference: narrow, centred at 0.28
    return reference_quantiles(np.random.default_rng(0).normal(0.28, 0.08, 200_000).clip(0, 1))


def test_match_is_monotone_and_maps_another_distribution_onto_the_reference() -> None:
    ref = _ref()
    rng = np.random.default_rng(1)
    real = (rng.gamma(2.0, 0.15, 60_000)).astype(np.float32)  # wide, skewed, another scale
    out = match_intensities(real, ref)
    order = np.argsort(real, kind="stable")
    assert np.all(np.diff(out[order]) >= 0)  # non-decreasing in the input
    q_out = np.quantile(out, LEVELS[5:96:10])
    np.testing.assert_allclose(q_out, ref[5:96:10], atol=0.01)
    # before matching the quantiles are far off (so the assertion above is not trivially true)
    assert np.abs(np.quantile(real, LEVELS[5:96:10]) - ref[5:96:10]).max() > 0.1


def test_match_is_identity_ish_on_a_reference_distributed_scan_and_affine_invariant() -> None:
    ref = _ref()
    scan = np.random.default_rng(2).normal(0.28, 0.08, 50_000).clip(0, 1).astype(np.float32)
    out = match_intensities(scan, ref)
    assert np.median(np.abs(out - scan)) < 0.005
    assert np.quantile(np.abs(out - scan), 0.98) < 0.01  # the extreme 1 % tails are coarse with 101 quantiles
    # 0..255-style sensors: the same up to float rounding at the 1024 bin edges
    np.testing.assert_allclose(match_intensities(3.0 * scan + 7.0, ref), out, atol=2e-3)


def test_ties_share_the_mid_rank_and_constant_scans_go_to_the_median() -> None:
    ref = np.linspace(0.0, 1.0, 101).astype(np.float32)  # uniform reference: output = CDF level
    v = np.array([0.0] * 50 + [1.0] * 50, dtype=np.float32)
    out = match_intensities(v, ref)
    np.testing.assert_allclose(out[:50], 0.25, atol=1e-6)
    np.testing.assert_allclose(out[50:], 0.75, atol=1e-6)
    np.testing.assert_allclose(match_intensities(np.full(10, 3.0), ref), 0.5)
    assert match_intensities(np.zeros(0), ref).shape == (0,)


def test_running_matcher_tracks_the_sensor_not_the_scene() -> None:
    ref = _ref()
    rng = np.random.default_rng(3)
    # a sensor whose intensities are 2x the reference's; scenes differ in make-up (shifted by +-0.04)
    scans = [2.0 * rng.normal(0.28 + d, 0.08, 30_000).clip(0, 1) for d in (-0.04, 0.04) * 10]
    m = RunningIntensityMatcher(ref, window=50)
    outs = [m(s) for s in scans]
    assert m.scans_seen == 20
    # after many scans the estimate is the sensor's: scene shifts survive the matching (per-scan matching removes them)
    assert np.median(outs[-1]) - np.median(outs[-2]) > 0.05
    assert abs(np.median(match_intensities(scans[-1], ref)) - np.median(match_intensities(scans[-2], ref))) < 0.01
    # ... and the sensor's scale is gone: mean of both scene kinds back at the reference median
    assert abs(0.5 * (np.median(outs[-1]) + np.median(outs[-2])) - ref[50]) < 0.02
    m.reset()
    assert m.scans_seen == 0 and m.quantiles is None
    first = np.abs(m(scans[0]) - match_intensities(scans[0], ref))  # first scan: matched on its own
    assert np.quantile(first, 0.95) < 0.01


def test_quantile_helpers() -> None:
    v = np.random.default_rng(4).uniform(0, 1, 100_000).astype(np.float32)
    np.testing.assert_allclose(scan_quantiles(v, 11), np.linspace(0, 1, 11), atol=0.01)
    src = np.array([0.0, 0.2, 0.2, 0.2, 1.0], np.float32)  # a run of equal quantiles at 0.2 (levels .25-.75)
    out = map_through_quantiles(np.array([0.2, 0.0, 1.0, 0.6], np.float32), src, np.linspace(0, 1, 5))
    np.testing.assert_allclose(out, [0.5, 0.0, 1.0, 0.875], atol=1e-6)
    imgs = np.zeros((2, 5, 4, 8), np.float32)
    imgs[:, 0] = 5.0
    imgs[:, 4] = v[:64].reshape(2, 4, 8)
    assert sequence_quantiles(imgs, 5).shape == (5,)


def test_image_normalisation_leaves_empty_pixels_and_none_is_a_no_op() -> None:
    img = np.zeros((5, 4, 6), np.float32)
    img[0, :2] = 10.0
    img[4, :2] = np.arange(12, dtype=np.float32).reshape(2, 6)
    img[4, 2:] = 7.0  # stale values in empty pixels must not count
    ref = np.linspace(0.0, 1.0, 101)
    out = normalise_image_intensity(img, ref)
    assert np.all(out[4, 2:] == 7.0) and out[4, :2].min() >= 0 and out[4, :2].max() <= 1
    assert np.all(np.diff(out[4, :2].ravel()) > 0)
    assert normalise_image_intensity(img, None) is img
    np.testing.assert_array_equal(out[:4], img[:4])


def test_weights_store_the_reference_and_old_files_load_as_none(tmp_path: Path, tiny_weights: Path) -> None:
    _, meta_old = load_weights(tiny_weights)
    assert "intensity_normalisation" in meta_old  # written by the current save_weights as mode none
    del meta_old["intensity_normalisation"]  # an older file lacks the key
    assert weights_intensity_reference(meta_old) == (None, 1024)
    blob = torch.load(tiny_weights, weights_only=True)
    del blob["metadata"]["intensity_normalisation"]
    old = tmp_path / "old.pt"
    torch.save(blob, old)
    seg = make_segmenter(Config(), weights_path=old)  # default config asks for quantile: falls back to raw
    assert seg.intensity_reference is None
    torch.manual_seed(0)
    ref = _ref()
    new = save_weights(tmp_path / "new.pt", RangeSegNet(TINY_SPEC), TINY_PROJ, np.zeros(5), np.full(5, 10.0),
                       intensity_reference=ref, intensity_mode="quantile_running")
    s_new = make_segmenter(Config(), weights_path=new)
    np.testing.assert_allclose(s_new.intensity_reference, ref)
    assert s_new.intensity_mode == "quantile"  # the config's mode
    cfg_run = Config.model_validate({"segmentation": {"intensity_normalisation": "quantile_running"}})
    assert make_segmenter(cfg_run, weights_path=new).intensity_mode == "quantile_running"
    cfg_none = Config.model_validate({"segmentation": {"intensity_normalisation": "none"}})
    assert make_segmenter(cfg_none, weights_path=new).intensity_reference is None


def test_segmenter_applies_the_matching_so_the_intensity_scale_does_not_matter(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = RangeSegNet(TINY_SPEC)
    w = save_weights(tmp_path / "q.pt", model, TINY_PROJ, np.zeros(5), np.full(5, 0.1), intensity_reference=_ref())
    pts = ring_scan(np.random.default_rng(5))
    pts[:, 3] = np.random.default_rng(6).uniform(0, 1, len(pts))
    scaled = pts.copy()
    scaled[:, 3] *= 0.5
    seg_q = make_segmenter(Config(), weights_path=w)
    a, b = seg_q.pixel_logits(_matched(seg_q, pts)), seg_q.pixel_logits(_matched(seg_q, scaled))
    np.testing.assert_allclose(a, b, atol=1e-3)  # float rounding may move a value into the next of 1024 bins
    assert np.mean(seg_q.predict_train(pts) == seg_q.predict_train(scaled)) > 0.99
    assert "intensity" in seg_q.last_timing_s
    seg_raw = make_segmenter(Config.model_validate({"segmentation": {"intensity_normalisation": "none"}}), weights_path=w)
    assert not np.allclose(seg_raw.pixel_logits(project(pts, TINY_PROJ)), seg_raw.pixel_logits(project(scaled, TINY_PROJ)))


def _matched(seg, pts):  # type: ignore[no-untyped-def]
    r = project(pts, TINY_PROJ)
    r.image[4][r.mask] = match_intensities(r.image[4][r.mask], seg.intensity_reference)
    return r


def test_augment_matches_before_the_intensity_noise() -> None:
    rng = np.random.default_rng(7)
    img = np.zeros((5, 8, 32), np.float32)
    img[0] = 10.0
    img[1] = 10.0
    img[4] = rng.uniform(0.6, 0.9, (8, 32))
    lab = np.ones((8, 32), np.int64)
    ref = _ref()
    aug = AugmentSettings(random_yaw=False, flip_y_prob=0.0, max_dropout=0.0, crop_width=32)
    out, _ = augment(img, lab, np.random.default_rng(0), aug, ref)
    assert abs(np.median(out[4]) - ref[50]) < 0.02  # matched onto the reference (raw median 0.75)
    out_raw, _ = augment(img, lab, np.random.default_rng(0), aug)
    np.testing.assert_array_equal(out_raw, img)


def test_geometric_augmentations() -> None:
    img = np.zeros((5, 16, 32), np.float32)
    img[1], img[3] = 10.0, -1.7
    img[0] = np.sqrt(100.0 + 1.7 ** 2)
    img[:, 3] = 0.0  # an empty row stays empty
    lab = np.ones((16, 32), np.int64)
    lab[3] = 0
    aug = AugmentSettings(random_yaw=False, flip_y_prob=0.0, max_dropout=0.0, crop_width=32, height_jitter_m=0.2,
                          ring_dropout=0.5, range_noise_m=0.1, pitch_jitter_deg=2.0)
    out, ol = augment(img, lab, np.random.default_rng(1), aug)
    valid = out[0] > 0
    assert np.all(out[:, 3] == 0) and np.all(out[:, ~valid] == 0) and np.all(ol[~valid] == 0)
    np.testing.assert_allclose(out[0][valid], np.linalg.norm(out[1:4][:, valid], axis=0), rtol=1e-5)
    dropped_rows = int(np.sum(~valid.any(axis=1)))
    assert 1 < dropped_rows < 16  # ring dropout blanked whole rows (not all of them)
    assert not np.allclose(out[3][valid], -1.7)  # height / pitch moved z
    assert np.abs(out[0][valid] - img[0][valid]).max() < 1.0


def test_config_rejects_unknown_modes() -> None:
    with pytest.raises(Exception, match="intensity_normalisation"):
        Config.model_validate({"segmentation": {"intensity_normalisation": "histogram"}})


def test_ring_bias_moves_whole_rows_along_their_rays() -> None:
    img = np.zeros((5, 16, 32), np.float32)
    img[1], img[2], img[3] = 10.0, np.linspace(-5, 5, 32, dtype=np.float32)[None, :], -1.7
    img[0] = np.linalg.norm(img[1:4], axis=0)
    lab = np.ones((16, 32), np.int64)
    aug = AugmentSettings(random_yaw=False, flip_y_prob=0.0, max_dropout=0.0, crop_width=32, ring_bias_m=0.2)
    out, _ = augment(img, lab, np.random.default_rng(3), aug)
    dr = out[0] - img[0]
    np.testing.assert_allclose(dr, dr[:, :1].repeat(32, axis=1), atol=1e-5)  # one offset per row
    assert np.std(dr[:, 0]) > 1e-3  # rows differ
    np.testing.assert_allclose(out[0], np.linalg.norm(out[1:4], axis=0), rtol=1e-5)  # along the rays
    unit_in, unit_out = img[1:4] / img[0], out[1:4] / out[0]
    np.testing.assert_allclose(unit_out, unit_in, atol=1e-5)


def test_ring_intensity_gain_scales_whole_rows_of_intensities() -> None:
    img = np.zeros((5, 16, 32), np.float32)
    img[0], img[1], img[3] = 10.0, 10.0, -1.7
    img[4] = np.random.default_rng(5).uniform(0.1, 0.4, (16, 32))
    img[:, 2, :8] = 0.0  # empty pixels stay empty
    lab = np.ones((16, 32), np.int64)
    aug = AugmentSettings(random_yaw=False, flip_y_prob=0.0, max_dropout=0.0, crop_width=32, ring_intensity_gain=0.2)
    out, _ = augment(img, lab, np.random.default_rng(4), aug)
    valid = img[0] > 0
    ratio = np.where(valid, out[4] / np.where(valid, img[4], 1.0), np.nan)
    for row in ratio:  # one gain per row
        np.testing.assert_allclose(row[np.isfinite(row)], np.nanmean(row), rtol=1e-5)
    assert np.nanstd(np.log(ratio[:, -1])) > 0.01  # rows differ
    assert np.all(out[4][~valid] == 0) and np.all(out[4] <= 1.0)
    np.testing.assert_array_equal(out[:4], img[:4])  # geometry untouched
    off, _ = augment(img, lab, np.random.default_rng(4), AugmentSettings(random_yaw=False, flip_y_prob=0.0, max_dropout=0.0,
                                                                          crop_width=32))
    np.testing.assert_array_equal(off, img)


def test_intensity_field_varies_smoothly_along_the_rows() -> None:
    img = np.zeros((5, 16, 256), np.float32)
    img[0], img[1], img[3] = 10.0, 10.0, -1.7
    img[4] = 0.3
    img[:, 5, :40] = 0.0
    lab = np.ones((16, 256), np.int64)
    aug = AugmentSettings(random_yaw=False, flip_y_prob=0.0, max_dropout=0.0, crop_width=256, intensity_field=0.8)
    out, _ = augment(img, lab, np.random.default_rng(2), aug)
    valid = img[0] > 0
    log_gain = np.log(out[4][valid] / 0.3)
    assert log_gain.std() > 0.02  # the field changes the intensities ...
    g = np.where(valid, np.log(np.maximum(out[4], 1e-6) / 0.3), np.nan)
    a, b = g[:, :-1], g[:, 1:]
    ok = np.isfinite(a) & np.isfinite(b)
    assert np.corrcoef(a[ok], b[ok])[0, 1] > 0.8  # ... smoothly along a row (unlike per-pixel noise)
    assert np.all(out[4][~valid] == 0)
    np.testing.assert_array_equal(out[:4], img[:4])


def test_smooth_field_wraps_around_the_azimuth() -> None:
    from sgm_odometry.segmentation.dataset import smooth_field

    f = smooth_field((8, 64), 2, 8, np.random.default_rng(0))
    assert f.shape == (8, 64) and f.dtype == np.float32
    assert np.abs(f[:, -1] - f[:, 0]).max() < np.abs(np.diff(f, axis=1)).max() + 1e-6
