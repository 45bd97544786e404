from __future__ import annotations

import numpy as np
import pytest

from sgm_odometry.segmentation.postprocess import KnnParams, knn_labels


def _scene() -> tuple[np.ndarray, np.ndarray]:
    h, w = 8, 16
    rng_img = np.full((h, w), 20.0, dtype=np.float32)  # a wall at 20 m labelled 3
    lab = np.full((h, w), 3)
    rng_img[:, 5] = 5.0  # a pole at 5 m in column 5 labelled 7
    lab[:, 5] = 7
    return rng_img, lab


def test_hidden_point_behind_an_occluder_takes_the_label_of_its_surface() -> None:
    r_img, lab = _scene()
    rows = np.array([4, 4, 4])
    cols = np.array([5, 5, 9])
    ranges = np.array([20.1, 5.05, 20.0], dtype=np.float32)  # wall point hidden by the pole, a pole point, a wall point
    for all_points in (False, True):
        out = knn_labels(r_img, lab, rows, cols, ranges, 10, KnnParams(window=5, k=5, cutoff_m=1.0, all_points=all_points))
        np.testing.assert_array_equal(out, [3, 7, 3])


def test_without_close_neighbours_the_pixel_label_stays_and_columns_wrap() -> None:
    r_img, lab = _scene()
    lab[:, 0] = 2
    lab[:, 15] = 2
    r_img[:, 15] = 40.0
    # a point at 40 m in column 0 only finds range-consistent neighbours across the wrap (column 15)
    out = knn_labels(r_img, lab, np.array([3, 3]), np.array([0, 1]), np.array([40.0, 60.0], np.float32), 10,
                     KnnParams(window=3, k=3, cutoff_m=1.0))
    assert out[0] == 2
    assert out[1] == 3  # nothing within 1 m of 60 m: keeps its own pixel's label


def test_empty_pixels_do_not_vote() -> None:
    r_img, lab = _scene()
    r_img[:, 8:12] = 0.0
    lab[:, 8:12] = 9
    out = knn_labels(r_img, lab, np.array([4]), np.array([10]), np.array([0.3], np.float32), 10, KnnParams())
    assert out[0] == 9  # no voter within the cutoff: own (empty) pixel's network label


def _two_objects(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) points of two boxes 3 m apart plus a wall point; (N,) labels: box A mostly truck (4) with an
    other-vehicle (5) patch, box B all car (1), the wall building (13)."""
    a = rng.uniform([0, 0, 0], [6, 2.5, 3], (600, 3))
    b = rng.uniform([9, 0, 0], [13, 1.8, 1.5], (300, 3))
    xyz = np.concatenate([a, b, [[30.0, 0, 0]]])
    lab = np.concatenate([np.where(a[:, 0] > 4.5, 5, 4), np.full(300, 1), [13]])
    return xyz.astype(np.float32), lab


def test_object_vote_gives_each_vehicle_cluster_one_class_and_leaves_the_rest() -> None:
    from sgm_odometry.segmentation.postprocess import ObjectVoteParams, object_vote

    xyz, lab = _two_objects(np.random.default_rng(0))
    params = ObjectVoteParams(classes=(1, 4, 5), tolerance_m=0.6)
    sel = np.isin(lab, params.classes)
    probs = np.eye(3)[np.searchsorted(params.classes, lab[sel])] * 0.8 + 0.05  # (M, 3): sure of its own label
    out = object_vote(xyz, lab, probs, params)
    np.testing.assert_array_equal(out[:600], 4)  # the truck's other-vehicle patch joins the truck
    np.testing.assert_array_equal(out[600:900], 1)
    assert out[900] == 13
    # the vote sums probabilities: a confident minority outvotes an unsure majority
    probs2 = probs.copy()
    probs2[lab[sel] == 4] = [0.0, 0.34, 0.33]
    probs2[lab[sel] == 5] = [0.0, 0.0, 1.0]
    assert np.all(object_vote(xyz, lab, probs2, params)[:600] == 5)
    # no vote with fewer than two classes, and a clear error on a wrong shape
    np.testing.assert_array_equal(object_vote(xyz, lab, probs[:, :1], ObjectVoteParams((1,), 0.6)), lab)
    with pytest.raises(ValueError, match="class_probs"):
        object_vote(xyz, lab, probs[:10], params)


def test_the_segmenter_applies_the_object_vote_from_the_config(tiny_weights) -> None:  # type: ignore[no-untyped-def]
    from sgm_odometry.config import load_config
    from sgm_odometry.errors import ConfigError
    from sgm_odometry.segmentation.segmenter import make_segmenter

    from .conftest import ring_scan

    pts = ring_scan(np.random.default_rng(0))
    seg = make_segmenter(load_config(None), weights_path=tiny_weights)
    assert seg.object_vote is not None and seg.object_vote.classes == (1, 4, 5)
    assert seg.predict(pts).shape == (pts.shape[0],) and "vote" in seg.last_timing_s
    off = make_segmenter(load_config(None, {"segmentation": {"object_vote_classes": []}}), weights_path=tiny_weights)
    assert off.object_vote is None
    assert off.predict(pts).shape == (pts.shape[0],)
    with pytest.raises(ConfigError, match="lorry"):
        load_config(None, {"segmentation": {"object_vote_classes": ["lorry"]}})


FENCE, TERRAIN, CAR = 14, 17, 1


def _railing_row(ranges_m: list[float], labels: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One ring: ranges, labels, and logits that rank terrain first after the label's own class."""
    r = np.asarray([ranges_m], dtype=np.float32)
    lab = np.asarray([labels])
    logits = np.zeros((20, 1, r.shape[1]), dtype=np.float32)
    logits[TERRAIN] = 1.0
    logits[CAR] = 0.5
    logits[0] = 5.0  # unlabelled is never the answer
    return r, lab, logits


def test_a_return_seen_through_a_railing_takes_its_best_other_class() -> None:
    from sgm_odometry.segmentation.postprocess import SeeThroughParams, see_through

    # railing at 5.8 m, lawn at 8 m through its gaps; all called fence
    r, lab, logits = _railing_row([5.8, 8.0, 5.8, 5.8, 8.0, 8.1, 5.8, 5.9], [FENCE] * 8)
    out = see_through(r, lab, logits, SeeThroughParams((FENCE,), gap_m=1.0, columns=3))
    assert out[0].tolist() == [FENCE, TERRAIN, FENCE, FENCE, TERRAIN, TERRAIN, FENCE, FENCE]
    # the logits of the see-through class itself are ignored even when highest
    logits[FENCE] = 9.0
    assert see_through(r, lab, logits, SeeThroughParams((FENCE,)))[0, 1] == TERRAIN
    # no fix without classes, or with a gap larger than the jump
    np.testing.assert_array_equal(see_through(r, lab, logits, SeeThroughParams(())), lab)
    np.testing.assert_array_equal(see_through(r, lab, logits, SeeThroughParams((FENCE,), gap_m=3.0)), lab)


def test_grazing_fences_one_sided_jumps_and_other_classes_stay() -> None:
    from sgm_odometry.segmentation.postprocess import SeeThroughParams, see_through

    params = SeeThroughParams((FENCE,), gap_m=1.0, columns=2)
    # a fence seen at grazing incidence: range rises 1.5 m per column (empty pixels, 0, on both ends)
    r, lab, logits = _railing_row([0.0, 0.0, 4.0, 5.5, 7.0, 8.5, 10.0, 11.5, 0.0, 0.0], [FENCE] * 10)
    np.testing.assert_array_equal(see_through(r, lab, logits, params), lab)
    # a far fence pixel with a fence in front on one side only, an empty pixel (0) on the other
    r, lab, logits = _railing_row([5.0, 9.0, 0.0, 0.0, 9.0, 9.0], [FENCE] * 6)
    np.testing.assert_array_equal(see_through(r, lab, logits, params), lab)
    # the near pixels are a car, not a fence: the far pixel is a fence beside a car
    r, lab, logits = _railing_row([5.0, 9.0, 5.0, 9.0, 9.0, 9.0], [CAR, FENCE, CAR, FENCE, FENCE, FENCE])
    np.testing.assert_array_equal(see_through(r, lab, logits, params), lab)


def test_see_through_wraps_around_the_azimuth() -> None:
    from sgm_odometry.segmentation.postprocess import SeeThroughParams, see_through

    r, lab, logits = _railing_row([8.0, 5.0, 9.0, 9.0, 9.0, 5.0], [FENCE] * 6)
    out = see_through(r, lab, logits, SeeThroughParams((FENCE,), gap_m=1.0, columns=1))
    assert out[0].tolist() == [TERRAIN, FENCE, FENCE, FENCE, FENCE, FENCE]


def test_the_segmenter_applies_the_see_through_fix_from_the_config(tiny_weights) -> None:  # type: ignore[no-untyped-def]
    from sgm_odometry.config import load_config
    from sgm_odometry.errors import ConfigError
    from sgm_odometry.segmentation.segmenter import make_segmenter

    seg = make_segmenter(load_config(None), weights_path=tiny_weights)
    assert seg.see_through_fix is not None and seg.see_through_fix.classes == (FENCE,)
    cfg = load_config(None, {"segmentation": {"see_through_classes": ["fence", "vegetation"], "see_through_gap_m": 2.0,
                                              "see_through_columns": 4}})
    st = make_segmenter(cfg, weights_path=tiny_weights).see_through_fix
    assert st is not None and (st.classes, st.gap_m, st.columns) == ((FENCE, 15), 2.0, 4)
    off = make_segmenter(load_config(None, {"segmentation": {"see_through_classes": []}}), weights_path=tiny_weights)
    assert off.see_through_fix is None
    with pytest.raises(ConfigError, match="railing"):
        load_config(None, {"segmentation": {"see_through_classes": ["railing"]}})
