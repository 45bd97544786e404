"""Post-processing of the network's pixel labels: see-through fix, kNN back-projection, object vote.

``see_through`` (on the pixels, before the back-projection): a pixel labelled as a see-through class (fence)
that lies more than ``gap_m`` behind pixels of that class on both sides along its ring is a return through a
gap (the lawn behind a garden railing) and takes its best other class.

Back-projection of range-image labels to every point with a kNN clean-up (as RangeNet++ does).

A range image shows one point per pixel; the other points of a pixel, and points on object boundaries where
the network's output is blurred, would inherit a wrong label. For each point the ``window`` x ``window``
pixel neighbourhood around its own pixel (wrapping around the azimuth) is searched for the ``k`` pixels whose
range is closest to the point's range; pixels farther than ``cutoff_m`` in range do not vote. The point takes
the majority label of the voters, or its own pixel's label when none is close enough.

``all_points=True`` (RangeNet++; the default) votes for every point: a point farther than ``cutoff_m``
in range from the point its pixel shows (a hidden point of another surface) with its own range, the others with
the range their pixel shows, one vote per pixel (the points of one surface in one pixel lie within centimetres).
``all_points=False`` (~3x cheaper) votes only for the former; the others keep the pixel's label.
Both skip the points of a valid pixel whose window holds one label (~60 % of a scan): the vote would give it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class SeeThroughParams:
    """See-through fix settings (:func:`see_through`).

    Attributes:
        classes: train ids of the see-through classes (fence); (): no fix.
        gap_m: a pixel this much farther [m] than a neighbour of its class is behind it.
        columns: neighbours searched on each side along the ring (the gaps of railings and picket fences are
            1-2 columns wide at 5-20 m).
    """

    classes: tuple[int, ...] = ()
    gap_m: float = 1.0
    columns: int = 3


def see_through(range_image: NDArray[np.floating], label_image: NDArray[np.integer], logits: NDArray[np.floating],
                params: SeeThroughParams) -> NDArray[np.int64]:
    """(H, W) pixel labels with the returns seen through a see-through class relabelled.

    A pixel labelled ``c`` in ``params.classes`` is seen through when, along its row (wrapping around the
    azimuth), some pixel labelled ``c`` within ``columns`` to its left and some within ``columns`` to its right
    are both more than ``gap_m`` nearer: the sensor looked through a gap of that fence, so the return is whatever
    stands behind it. Requiring both sides keeps a fence seen at grazing incidence (range rising steadily along
    the row) and a fence next to something in front of it. Such a pixel takes its highest-logit class other than
    ``unlabelled`` and the see-through classes.

    Args:
        range_image: (H, W) range [m] of the point each pixel shows, <= 0 where empty.
        label_image: (H, W) predicted train id per pixel.
        logits: (n_classes, H, W) network output (class 0: unlabelled).
        params: classes, gap and columns.
    """
    lab = np.asarray(label_image, dtype=np.int64)
    if not params.classes or lab.size == 0:
        return lab
    r = np.asarray(range_image, dtype=np.float32)
    r = np.where(r > 0, r, np.float32(np.inf))
    gap = np.float32(params.gap_m)
    out = lab.copy()
    for c in params.classes:
        is_c = lab == c
        if not np.any(is_c):
            continue
        r_c = np.where(is_c, r, np.float32(np.inf))  # ranges of the pixels labelled c
        near_left = np.full(lab.shape, np.inf, dtype=np.float32)
        near_right = np.full(lab.shape, np.inf, dtype=np.float32)
        for d in range(1, params.columns + 1):
            near_left = np.minimum(near_left, np.roll(r_c, d, axis=1))
            near_right = np.minimum(near_right, np.roll(r_c, -d, axis=1))
        hit = is_c & np.isfinite(r) & (near_left < r - gap) & (near_right < r - gap)
        if not np.any(hit):
            continue
        lg = np.asarray(logits, dtype=np.float32)[:, hit]  # (n_classes, M)
        lg[0] = -np.inf
        lg[list(params.classes)] = -np.inf
        out[hit] = lg.argmax(axis=0)
    return out


@dataclass(frozen=True)
class KnnParams:
    """kNN clean-up settings.

    Attributes:
        window: odd side of the pixel neighbourhood searched (RangeNet++: 5).
        k: voting neighbours (RangeNet++: 5).
        cutoff_m: neighbours farther than this in range do not vote (RangeNet++: 1.0).
        all_points: every point votes (RangeNet++; points within ``cutoff_m`` of their pixel's range with that
            range, once per pixel); False: only points farther than ``cutoff_m`` in range from the point their
            pixel shows.
    """

    window: int = 5
    k: int = 5
    cutoff_m: float = 1.0
    all_points: bool = True


def knn_labels(range_image: NDArray[np.floating], label_image: NDArray[np.integer], rows: NDArray[np.integer],
               cols: NDArray[np.integer], ranges_m: NDArray[np.floating], n_classes: int,
               params: KnnParams | None = None, pixel_point: NDArray[np.integer] | None = None) -> NDArray[np.int64]:
    """(N,) label per point.

    Args:
        range_image: (H, W) range [m] of the point each pixel shows, <= 0 where empty.
        label_image: (H, W) predicted label per pixel (0..n_classes-1).
        rows, cols: (N,) pixel of each point.
        ranges_m: (N,) range of each point [m].
        n_classes: number of labels.
        params: kNN settings.
        pixel_point: unused (kept for call compatibility).
    """
    p = params or KnnParams()
    if p.window % 2 != 1 or p.window < 1:
        raise ValueError("window must be a positive odd number")
    if p.k < 1:
        raise ValueError("k must be at least 1")
    from sgm_odometry.segmentation._kernels import knn_vote

    return knn_vote(np.asarray(range_image, dtype=np.float32), np.asarray(label_image, dtype=np.int64),
                    np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64),
                    np.asarray(ranges_m, dtype=np.float32), int(n_classes), int(p.window), int(p.k),
                    float(p.cutoff_m), bool(p.all_points))


@dataclass(frozen=True)
class ObjectVoteParams:
    """Object vote settings (:func:`object_vote`).

    Attributes:
        classes: train ids that vote together (vehicle classes: a truck's cab and box are one object).
        tolerance_m: Euclidean clustering tolerance [m] of the points predicted as any of ``classes``.
    """

    classes: tuple[int, ...] = ()
    tolerance_m: float = 0.5


def vote_members(labels: NDArray[np.integer], classes: tuple[int, ...]) -> NDArray[np.int64]:
    """(M,) indices of the points whose label (train id, (N,)) is one of ``classes``, in point order."""
    lab = np.asarray(labels, dtype=np.int64)
    if lab.size == 0 or not classes:
        return np.zeros(0, dtype=np.int64)
    lut = np.zeros(max(int(lab.max()), max(classes)) + 1, dtype=bool)
    lut[list(classes)] = True
    return np.flatnonzero(lut[lab])


def object_vote(xyz_m: NDArray[np.floating], labels: NDArray[np.integer], class_probs: NDArray[np.floating],
                params: ObjectVoteParams, members: NDArray[np.integer] | None = None) -> NDArray[np.int64]:
    """(N,) labels after an object vote: the points predicted as one of ``params.classes`` are clustered
    (Euclidean, ``tolerance_m``, all those classes together) and every cluster takes the class of ``classes``
    with the largest summed probability over its points.

    The network labels pixels, not objects: the cab of a truck reads truck and its box other-vehicle, a van is
    half car. One object, one class.

    Args:
        xyz_m: (N, 3) points [m] (LiDAR frame).
        labels: (N,) predicted train ids.
        class_probs: (M, len(classes)) probability of each voting class at the M points whose label is one of
            ``classes``, in point order.
        params: the classes and the tolerance.
        members: (M,) those points' indices when the caller has them (:func:`vote_members`).
    """
    from sgm_odometry.semantics.clustering import cluster_points

    lab = np.asarray(labels, dtype=np.int64).copy()
    cls = np.asarray(params.classes, dtype=np.int64)
    sel = vote_members(lab, params.classes) if members is None else np.asarray(members, dtype=np.int64)
    if sel.size == 0 or cls.size < 2:
        return lab
    probs = np.asarray(class_probs)
    if probs.shape != (sel.size, cls.size):
        raise ValueError(f"class_probs must be ({sel.size}, {cls.size}), got {probs.shape}")
    cluster = cluster_points(np.asarray(xyz_m, dtype=np.float32)[sel], np.zeros(sel.size, dtype=np.int64),
                             np.array([params.tolerance_m], dtype=np.float32))
    ok = cluster >= 0
    if not np.any(ok):
        return lab
    cl = cluster[ok]
    n_clusters = int(cl.max()) + 1
    score = np.stack([np.bincount(cl, weights=probs[ok, j], minlength=n_clusters) for j in range(cls.size)], axis=1)
    lab[sel[ok]] = cls[score.argmax(axis=1)][cl]
    return lab
