"""Training data for the matcher: a per-frame instance-set cache and seeded, augmented training pairs. numpy only.

Training needs instance sets, not scans. :func:`build_sequence_cache` runs :func:`extract_instances` on the
selected frames of a sequence (simulated or any KITTI-layout dataset with labels and poses) and stores one
small ``.npz`` per frame (the :class:`Instances` fields plus ``T_world_lidar``; ~40-100 KB) under

    <cache_root>/<key>/<sequence>/<frame:06d>.npz

where ``key`` fingerprints the source (pose file / dataset root, simulation seed, settings and simulator source
code) and the semantics config, so a changed config or simulator never reuses stale instances. Existing files are reused (resumable);
files are written atomically.

Pairs (:func:`sample_pairs`) are drawn among the cached frames of a sequence by the distance between their
GT positions, in configurable distance bins (consecutive frames up to tens of metres, revisits included).
:func:`make_pair` turns a pair into a training sample: instance dropout (+ shuffling), GT correspondences
(:func:`gt_correspondences`, beta radius, dustbin for the rest), a random rigid motion per side (yaw over the
full circle, horizontal / vertical jitter), centroid noise, and the kNN graphs.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.errors import DataError
from sgm_odometry.matching.augment import random_yaw_transform, transform_instances
from sgm_odometry.types import InstanceGraph, Instances, Matches, Scan

log = logging.getLogger(__name__)

CACHE_VERSION = 1
_INSTANCE_FIELDS = ("centroids_m", "class_ids", "point_counts", "extents_m", "fps_points_m", "gt_instance_ids")


class FrameSource(Protocol):
    """What the cache builder needs from a dataset (KittiDataset and SyntheticDataset qualify)."""

    @property
    def frame_indices(self) -> NDArray[np.int64]: ...

    def scan(self, frame_index: int) -> Scan: ...

    def gt_poses_lidar(self) -> NDArray[np.float64] | None: ...


# -- cache ----------------------------------------------------------------------------------------


def default_cache_root() -> Path:
    """``$XDG_CACHE_HOME/sgm-odometry/instances`` (default ``~/.cache/sgm-odometry/instances``)."""
    from sgm_odometry.cache_store import cache_home

    return cache_home() / "instances"


def cache_key(source: dict[str, Any], semantics: Any) -> str:
    """16-hex fingerprint of a source description (JSON-able dict) and a ``SemanticsConfig``."""
    blob = json.dumps({"v": CACHE_VERSION, "source": source, "semantics": semantics.model_dump(mode="json")},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def select_frames(frame_indices: NDArray[np.int64], stride: int, consecutive_every: int = 0,
                  max_frames: int | None = None) -> NDArray[np.int64]:
    """Every ``stride``-th frame (anchors) of ``frame_indices`` (sorted), plus the next frame of every
    ``consecutive_every``-th anchor (0: none) so that truly consecutive pairs exist; then the first
    ``max_frames`` of those (None: all). Returns sorted unique frame indices."""
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    idx = np.sort(np.asarray(frame_indices, dtype=np.int64))
    pos = np.arange(0, idx.size, stride)
    sel = [idx[pos]]
    if consecutive_every > 0 and stride > 1:
        nxt = pos[::consecutive_every] + 1
        sel.append(idx[nxt[nxt < idx.size]])
    out = np.unique(np.concatenate(sel))
    return out if max_frames is None else out[: int(max_frames)]


def save_frame(path: Path, inst: Instances, T_world_lidar: NDArray[np.float64]) -> None:
    """Write one cached frame atomically (``path`` is ``.npz``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + f".tmp{os.getpid()}.npz")
    arrays = {f: getattr(inst, f) for f in _INSTANCE_FIELDS}
    np.savez(tmp, **arrays, class_names=np.array(inst.class_names), frame_index=np.int64(inst.frame_index),
             T_world_lidar=np.asarray(T_world_lidar, dtype=np.float64), version=np.int64(CACHE_VERSION))
    os.replace(tmp, path)


@dataclass(frozen=True)
class CachedFrame:
    """Instances of one frame and its GT pose ``T_world_lidar`` (4, 4)."""

    instances: Instances
    T_world_lidar: NDArray[np.float64]


def load_frame(path: Path) -> CachedFrame:
    """Read a cached frame. Raises DataError for a missing or unreadable file."""
    try:
        with np.load(path, allow_pickle=False) as z:
            inst = Instances(
                centroids_m=z["centroids_m"].astype(np.float64),
                class_ids=z["class_ids"].astype(np.int64),
                class_names=tuple(str(s) for s in z["class_names"]),
                point_counts=z["point_counts"].astype(np.int64),
                extents_m=z["extents_m"].astype(np.float64),
                fps_points_m=z["fps_points_m"].astype(np.float32),
                gt_instance_ids=z["gt_instance_ids"].astype(np.int64),
                frame_index=int(z["frame_index"]),
            )
            T = z["T_world_lidar"].astype(np.float64)
    except (OSError, KeyError, ValueError) as err:
        raise DataError(f"{path}: unreadable instance cache file ({err}); delete it to regenerate") from None
    return CachedFrame(inst, T)


@dataclass(frozen=True)
class CachedSequence:
    """The cached frames of one sequence, in frame order.

    Attributes:
        name: sequence name (``"00"``).
        frames: cached frames.
        positions_m: (F, 3) GT positions of the frames in the sequence's world frame [m].
        frame_indices: (F,) int64 frame index of each cached frame.
    """

    name: str
    frames: list[CachedFrame]

    @property
    def positions_m(self) -> NDArray[np.float64]:
        return np.array([f.T_world_lidar[:3, 3] for f in self.frames]).reshape(-1, 3)

    @property
    def frame_indices(self) -> NDArray[np.int64]:
        return np.array([f.instances.frame_index for f in self.frames], dtype=np.int64)

    def __len__(self) -> int:
        return len(self.frames)


def build_sequence_cache(
    source: FrameSource,
    frames: NDArray[np.int64],
    cache_dir: Path,
    semantics: Any,
    name: str,
    progress: bool | None = None,
) -> CachedSequence:
    """Extract (or reuse) the instances of ``frames`` of ``source`` into ``cache_dir/<frame:06d>.npz``.

    Args:
        source: dataset with labels and GT poses (``gt_poses_lidar()`` indexed like ``frame_indices``).
        frames: frame indices to cache.
        cache_dir: the sequence's cache folder.
        semantics: ``SemanticsConfig`` for :func:`extract_instances`.
        name: sequence name (progress bar, errors).
        progress: tqdm progress bar (None: only on a terminal).

    Raises:
        DataError: the source has no GT poses, or a frame has no labels.
    """
    from tqdm import tqdm

    from sgm_odometry.semantics import extract_instances

    poses = source.gt_poses_lidar()
    if poses is None:
        raise DataError(f"sequence {name}: no GT poses; training needs poses/<seq>.txt (or sequences/<seq>/poses.txt)")
    pos_of = {int(f): k for k, f in enumerate(np.asarray(source.frame_indices))}
    out: list[CachedFrame] = []
    n_new = 0
    for f in tqdm(np.asarray(frames, dtype=np.int64), desc=f"instances {name}", unit="frame", disable=progress is False
                  if progress is not None else None, leave=False):
        path = cache_dir / f"{int(f):06d}.npz"
        if path.is_file():
            try:
                out.append(load_frame(path))
                continue
            except DataError:
                log.warning("%s: unreadable cache file, regenerating", path)
        if int(f) not in pos_of:
            raise DataError(f"sequence {name}: frame {int(f):06d} is not in the dataset")
        scan = source.scan(int(f))
        inst = extract_instances(scan, semantics)
        T = np.asarray(poses[pos_of[int(f)]], dtype=np.float64)
        save_frame(path, inst, T)
        out.append(CachedFrame(inst, T))
        n_new += 1
    log.info("sequence %s: %d frames cached (%d new) in %s", name, len(out), n_new, cache_dir)
    return CachedSequence(name, out)


# -- pairs ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PairSpec:
    """A training / validation pair: frames ``a`` (X) and ``b`` (Y) of sequence ``seq`` (indices into the
    list of :class:`CachedSequence` and into its frames), their GT distance and distance bin."""

    seq: int
    a: int
    b: int
    distance_m: float
    bin: int


def candidate_pairs(seq: CachedSequence, max_distance_m: float) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """All unordered frame pairs (P, 2) of ``seq`` whose GT positions are within ``max_distance_m``, and their
    distances (P,). Revisits (same place, other time) are included."""
    from scipy.spatial import cKDTree

    pos = seq.positions_m
    if pos.shape[0] < 2:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    pairs = cKDTree(pos).query_pairs(float(max_distance_m), output_type="ndarray").astype(np.int64)
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    d = np.linalg.norm(pos[pairs[:, 0]] - pos[pairs[:, 1]], axis=1)
    return pairs, d


class PairSampler:
    """Draws pairs among cached frames by distance bins.

    Args:
        sequences: cached sequences.
        bin_edges_m: increasing distance bin edges [m], e.g. ``[0, 3, 10, 20, 35]`` (a pair at distance d falls
            in bin k when edges[k] <= d < edges[k+1]).
        bin_weights: probability of each bin (normalised; bins without candidates are skipped).
    """

    def __init__(self, sequences: Sequence[CachedSequence], bin_edges_m: Sequence[float], bin_weights: Sequence[float]) -> None:
        edges = np.asarray(bin_edges_m, dtype=np.float64)
        if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
            raise ValueError(f"bin edges must increase, got {list(bin_edges_m)}")
        if len(bin_weights) != edges.size - 1:
            raise ValueError(f"{len(bin_weights)} bin weights for {edges.size - 1} bins")
        self.edges = edges
        seq_ids, ab, dist = [], [], []
        for s, seq in enumerate(sequences):
            p, d = candidate_pairs(seq, edges[-1])
            seq_ids.append(np.full(p.shape[0], s, np.int64))
            ab.append(p)
            dist.append(d)
        self.seq = np.concatenate(seq_ids) if seq_ids else np.zeros(0, np.int64)
        self.ab = np.concatenate(ab) if ab else np.zeros((0, 2), np.int64)
        self.dist = np.concatenate(dist) if dist else np.zeros(0)
        self.bin = np.searchsorted(edges, self.dist, side="right") - 1
        w = np.asarray(bin_weights, dtype=np.float64).copy()
        self.bin_members = [np.flatnonzero(self.bin == k) for k in range(w.size)]
        w[[m.size == 0 for m in self.bin_members]] = 0.0
        if w.sum() <= 0:
            raise DataError("no frame pairs within the distance bins; cache more frames (smaller frame stride)")
        self.weights = w / w.sum()

    def __len__(self) -> int:
        return int(self.ab.shape[0])

    def sample(self, rng: np.random.Generator, n: int) -> list[PairSpec]:
        """``n`` pairs: a bin by weight, then a candidate of that bin uniformly; X/Y order random."""
        bins = rng.choice(self.weights.size, size=n, p=self.weights)
        out = []
        for k in bins:
            r = int(self.bin_members[k][rng.integers(self.bin_members[k].size)])
            a, b = (int(v) for v in self.ab[r])
            if rng.uniform() < 0.5:
                a, b = b, a
            out.append(PairSpec(int(self.seq[r]), a, b, float(self.dist[r]), int(k)))
        return out


@dataclass(frozen=True)
class AugmentSettings:
    """Augmentation of one training pair (each side independently).

    Attributes:
        max_yaw_deg: yaw uniform in [-max, max] per side (180: any angle, reverse revisits included).
        translation_jitter_m: horizontal offset uniform in a disc of this radius per side.
        z_jitter_m: vertical offset uniform in [-z, z] per side.
        max_dropout: per side, a fraction uniform in [0, max_dropout] of the instances is dropped.
        max_centroid_noise_m: per pair, sigma uniform in [0, max]; Gaussian noise of that sigma on every centroid.
    """

    max_yaw_deg: float = 180.0
    translation_jitter_m: float = 1.0
    z_jitter_m: float = 0.1
    max_dropout: float = 0.2
    max_centroid_noise_m: float = 0.1

    @staticmethod
    def none() -> "AugmentSettings":
        return AugmentSettings(0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class TrainingPair:
    """One sample: X and Y instances with their graphs, GT matches (X rows, Y columns; the rest dustbin) and
    ``T_x_y`` (maps Y's frame into X's, after augmentation)."""

    x: Instances
    y: Instances
    graph_x: InstanceGraph
    graph_y: InstanceGraph
    matches: Matches
    T_x_y: NDArray[np.float64]
    distance_m: float
    bin: int


def subset_instances(inst: Instances, idx: NDArray[np.int64]) -> Instances:
    """The instances ``idx`` (in that order) of ``inst``."""
    idx = np.asarray(idx, dtype=np.int64)
    return replace(inst, **{f: getattr(inst, f)[idx] for f in _INSTANCE_FIELDS})


def _dropout_keep(rng: np.random.Generator, m: int, max_dropout: float, min_keep: int = 3) -> NDArray[np.int64]:
    perm = rng.permutation(m).astype(np.int64)
    if max_dropout <= 0 or m <= min_keep:
        return perm
    n_drop = int(np.floor(rng.uniform(0.0, max_dropout) * m))
    return perm[: max(m - n_drop, min_keep)]


def make_pair(
    fx: CachedFrame,
    fy: CachedFrame,
    rng: np.random.Generator,
    aug: AugmentSettings,
    knn: int,
    gt_radius_m: float,
    distance_m: float = float("nan"),
    bin_index: int = -1,
) -> TrainingPair:
    """Build an augmented training pair from two cached frames (see the module docstring for the steps).

    GT correspondences are computed on the clean instances with the GT relative pose, before the rigid
    augmentation and the centroid noise (which do not change which instances correspond).
    """
    from sgm_odometry.semantics import build_graph, gt_correspondences

    x = subset_instances(fx.instances, _dropout_keep(rng, len(fx.instances), aug.max_dropout))
    y = subset_instances(fy.instances, _dropout_keep(rng, len(fy.instances), aug.max_dropout))
    T_x_y = np.linalg.inv(fx.T_world_lidar) @ fy.T_world_lidar
    matches = gt_correspondences(x, y, T_x_y, radius_m=gt_radius_m)
    yaw = np.deg2rad(aug.max_yaw_deg)
    T_ax = random_yaw_transform(rng, yaw, aug.translation_jitter_m, aug.z_jitter_m)
    T_ay = random_yaw_transform(rng, yaw, aug.translation_jitter_m, aug.z_jitter_m)
    x = transform_instances(x, T_ax)
    y = transform_instances(y, T_ay)
    T_x_y = T_ax @ T_x_y @ np.linalg.inv(T_ay)
    if aug.max_centroid_noise_m > 0:
        sigma = rng.uniform(0.0, aug.max_centroid_noise_m)
        x = replace(x, centroids_m=x.centroids_m + rng.normal(0.0, sigma, size=x.centroids_m.shape))
        y = replace(y, centroids_m=y.centroids_m + rng.normal(0.0, sigma, size=y.centroids_m.shape))
    return TrainingPair(x, y, build_graph(x, knn), build_graph(y, knn), matches, T_x_y, distance_m, bin_index)


def make_pairs(
    sequences: Sequence[CachedSequence],
    specs: Sequence[PairSpec],
    rng: np.random.Generator,
    aug: AugmentSettings,
    knn: int,
    gt_radius_m: float,
) -> list[TrainingPair]:
    """:func:`make_pair` for each spec, in order, from one generator (deterministic per generator state)."""
    return [
        make_pair(sequences[s.seq].frames[s.a], sequences[s.seq].frames[s.b], rng, aug, knn, gt_radius_m, s.distance_m, s.bin)
        for s in specs
    ]
