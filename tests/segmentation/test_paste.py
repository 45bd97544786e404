"""Range-image object paste (segmentation/dataset.py: paste_object) and its use in training."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sgm_odometry.config import load_config
from sgm_odometry.errors import ConfigError
from sgm_odometry.segmentation.dataset import CachedSequence, paste_object, rare_class_index
from sgm_odometry.segmentation.projection import ProjectionParams, pixel_coordinates, project, project_labels
from sgm_odometry.segmentation.training import TrainSettings, _with_pasted_objects, train_segmenter

PARAMS = ProjectionParams(width=256)
OV = 5  # other-vehicle train id


def _box(centre_xy: tuple[float, float], size_m: float = 2.0, z0: float = -1.2, z1: float = 0.0,
         n: int = 4000, seed: int = 0) -> np.ndarray:
    """(n, 4) points of a box's volume (dense enough that every pixel it covers shows one of them)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(centre_xy[0] - size_m / 2, centre_xy[0] + size_m / 2, n)
    y = rng.uniform(centre_xy[1] - size_m / 2, centre_xy[1] + size_m / 2, n)
    z = rng.uniform(z0, z1, n)
    return np.stack([x, y, z, rng.uniform(0.1, 0.9, n)], 1).astype(np.float32)


def _donor(extra_speck: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A donor image holding one box of other-vehicle 12 m ahead (and a 1-point speck of it far to the left)."""
    pts = _box((12.0, 0.0))
    sem = np.zeros(len(pts), np.int64) + OV
    if extra_speck:
        pts = np.concatenate([pts, np.array([[0.0, 30.0, -0.5, 0.5]], np.float32)])
        sem = np.concatenate([sem, [OV]])
    rimg = project(pts, PARAMS)
    return rimg.image, project_labels(sem, rimg)


def _wall(radius_m: float, open_cols: slice | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A target image whose every pixel shows a wall at ``radius_m`` (building, id 13), except ``open_cols``."""
    h, w = PARAMS.height, PARAMS.width
    rows, cols = np.mgrid[0:h, 0:w]
    el = np.deg2rad(PARAMS.fov_up_deg - (rows + 0.5) / h * (PARAMS.fov_up_deg - PARAMS.fov_down_deg))
    az = np.pi * (1.0 - 2.0 * (cols + 0.5) / w)
    img = np.stack([np.full((h, w), radius_m), radius_m * np.cos(el) * np.cos(az), radius_m * np.cos(el) * np.sin(az),
                    radius_m * np.sin(el), np.full((h, w), 0.3)]).astype(np.float32)
    lab = np.full((h, w), 13, np.int64)
    if open_cols is not None:
        img[:, :, open_cols] = 0.0
        lab[:, open_cols] = 0
    return img, lab


def test_a_pasted_object_keeps_its_rows_ranges_and_lands_where_its_points_project() -> None:
    donor_img, donor_lab = _donor()
    n_region = int((donor_lab == OV).sum())
    img = np.zeros_like(donor_img)
    lab = np.zeros(donor_lab.shape, np.int64)
    n = paste_object(img, lab, donor_img, donor_lab, OV, np.random.default_rng(3))
    assert n == n_region > 50
    rows, cols = np.nonzero(lab == OV)
    assert sorted(rows.tolist()) == sorted(np.nonzero(donor_lab == OV)[0].tolist())  # same elevations
    np.testing.assert_allclose(np.sort(img[0, rows, cols]), np.sort(donor_img[0][donor_lab == OV]), rtol=1e-6)
    np.testing.assert_allclose(np.sort(img[3, rows, cols]), np.sort(donor_img[3][donor_lab == OV]), rtol=1e-6)
    # turned about z: the pasted x, y, z project back into the pixels they were written to
    prow, pcol, prange = pixel_coordinates(img[1:4, rows, cols].T, PARAMS)
    np.testing.assert_array_equal(prow, rows)
    dc = (pcol - cols + PARAMS.width // 2) % PARAMS.width - PARAMS.width // 2
    assert np.abs(dc).max() <= 1  # column quantisation
    np.testing.assert_allclose(prange, img[0, rows, cols], rtol=1e-5)
    assert not np.array_equal(np.sort(cols), np.sort(np.nonzero(donor_lab == OV)[1]))  # it moved


def test_a_pasted_object_hides_what_is_behind_it_and_is_hidden_by_what_is_in_front() -> None:
    donor_img, donor_lab = _donor()
    near_img, near_lab = _wall(5.0)  # the box (11-13 m) is behind this wall at every azimuth
    before = near_img.copy()
    assert paste_object(near_img, near_lab, donor_img, donor_lab, OV, np.random.default_rng(0)) == 0
    np.testing.assert_array_equal(near_img, before)
    assert not (near_lab == OV).any()
    far_img, far_lab = _wall(40.0)
    n = paste_object(far_img, far_lab, donor_img, donor_lab, OV, np.random.default_rng(0))
    assert n == int((donor_lab == OV).sum())
    assert (far_img[0][far_lab == OV] < 14.0).all() and (far_img[0][far_lab == 13] == 40.0).all()


def test_regions_below_the_size_floor_are_never_drawn() -> None:
    donor_img, donor_lab = _donor(extra_speck=True)
    n_box = int((donor_lab == OV).sum()) - 1
    for seed in range(10):
        img = np.zeros_like(donor_img)
        lab = np.zeros(donor_lab.shape, np.int64)
        assert paste_object(img, lab, donor_img, donor_lab, OV, np.random.default_rng(seed)) == n_box
    assert paste_object(img, lab, donor_img, donor_lab, 1, np.random.default_rng(0)) == 0  # no car in the donor


def test_the_azimuth_is_drawn_where_the_object_can_be_seen() -> None:
    donor_img, donor_lab = _donor()
    n_region = int((donor_lab == OV).sum())
    half = slice(0, PARAMS.width // 2)  # the wall is open behind the sensor's left half only
    shown = []
    for seed in range(10):
        img, lab = _wall(5.0, open_cols=half)
        shown.append(paste_object(img, lab, donor_img, donor_lab, OV, np.random.default_rng(seed)))
        assert (np.nonzero(lab == OV)[1] < PARAMS.width // 2).all()
    assert min(shown) * 2 >= n_region
    one_try = [paste_object(*_wall(5.0, open_cols=half), donor_img, donor_lab, OV, np.random.default_rng(s), tries=1)
               for s in range(20)]
    assert sum(n == 0 for n in one_try) >= 4  # one azimuth: often behind the wall


def test_training_with_object_paste_runs_and_the_classes_are_checked(tmp_path: Path) -> None:
    from tests.segmentation.test_training import _toy_run

    train, val, spec, st = _toy_run(tmp_path, epochs=1, steps_per_epoch=4)
    st = TrainSettings(**{**st.__dict__, "paste_crops": 1.0, "paste_classes": ("building",)})
    res = train_segmenter(train, val, tmp_path / "paste", ProjectionParams(width=64), ["building"], spec, st)
    assert res.epochs_done == 1 and res.history[0]["train_loss"] > 0
    cfg = load_config(None, {"segmentation": {"training": {"paste_crops": 0.5, "paste_classes": ["truck"]}}})
    assert cfg.segmentation.training.paste_classes == ["truck"]
    with pytest.raises(ConfigError, match="lorry"):
        load_config(None, {"segmentation": {"training": {"paste_classes": ["lorry"]}}})


def test_a_training_crop_gets_objects_from_other_frames_and_the_cache_is_left_alone() -> None:
    donor_img, donor_lab = _donor()
    empty = np.zeros((1, *donor_img.shape), np.float16)
    seqs = [CachedSequence("target", empty, np.zeros((1, *donor_lab.shape), np.uint8), np.arange(1)),
            CachedSequence("donor", donor_img[None].astype(np.float16), donor_lab[None].astype(np.uint8), np.arange(1))]
    index = rare_class_index(seqs, [OV])
    assert index is not None
    image, label, shown = _with_pasted_objects(seqs, [None, None], 0, 0, index, 3, None, np.random.default_rng(0))
    assert shown == OV and (label == OV).sum() >= (donor_lab == OV).sum()
    assert (image[0][label == OV] > 0).all() and image.dtype == np.float32
    assert not seqs[0].images.any() and not seqs[0].labels.any()  # the cached frame is copied, not written
