"""Collate :class:`Instances` + :class:`InstanceGraph` into padded torch tensors with masks.

A batch holds B scenes padded to M = the largest instance count in the batch. Padded instances have
``mask`` False, zero features and no neighbours; padded neighbour slots are -1. Ground-truth
:class:`Matches` become index targets over the padded (M+1, N+1) assignment matrix whose dustbin is the
last row / column (see :mod:`sgm_odometry.matching.optimal_transport`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from sgm_odometry.errors import ModelError
from sgm_odometry.types import InstanceGraph, Instances, Matches


@dataclass(frozen=True)
class InstanceBatch:
    """B padded scenes, M instances max, C classes, K shape points, k neighbours max.

    Attributes:
        centroids_m: (B, M, 3) float instance centroids [m], each scene in its own LiDAR frame.
        one_hot: (B, M, C) float one-hot classes.
        points_m: (B, M, K, 3) float FPS points [m], absolute, LiDAR frame.
        neighbors: (B, M, k) int64 neighbour indices within the same scene, -1 = no neighbour.
        mask: (B, M) bool, True for real instances.
    """

    centroids_m: Tensor
    one_hot: Tensor
    points_m: Tensor
    neighbors: Tensor
    mask: Tensor

    @property
    def counts(self) -> Tensor:
        """(B,) int64 number of real instances per scene."""
        return self.mask.sum(1)

    @property
    def batch_size(self) -> int:
        return int(self.mask.shape[0])

    @property
    def max_instances(self) -> int:
        return int(self.mask.shape[1])

    def to(self, device: torch.device | str) -> "InstanceBatch":
        return InstanceBatch(*(t.to(device) for t in (self.centroids_m, self.one_hot, self.points_m, self.neighbors, self.mask)))


@dataclass(frozen=True)
class MatchTargets:
    """Ground truth over a padded (B, M+1, N+1) assignment; the dustbin is index M (rows) / N (columns).

    Attributes:
        col_of_x: (B, M) int64 target column of each row of X: j in [0, N) for a match, N for the dustbin,
            -1 where unknown / padded (ignored by the loss).
        y_to_dustbin: (B, N) bool, True where instance j of Y has no match (target row M).
    """

    col_of_x: Tensor
    y_to_dustbin: Tensor

    def to(self, device: torch.device | str) -> "MatchTargets":
        return MatchTargets(self.col_of_x.to(device), self.y_to_dustbin.to(device))


def _check_scene(inst: Instances, graph: InstanceGraph, where: str) -> None:
    m = len(inst)
    nb = graph.neighbors
    if nb.ndim != 2 or nb.shape[0] != m:
        raise ModelError(
            f"{where}: graph has {nb.shape[0] if nb.ndim else 0} rows for {m} instances; "
            "build the graph from the same Instances"
        )
    if nb.size and (nb.min() < -1 or nb.max() >= m):
        raise ModelError(f"{where}: graph neighbour index out of range [0, {m}); rebuild the graph")
    if inst.fps_points_m.ndim != 3 or inst.fps_points_m.shape[0] != m or inst.fps_points_m.shape[2] != 3:
        raise ModelError(f"{where}: fps_points_m must be (M, K, 3), got {inst.fps_points_m.shape}")


def collate_instances(
    instances: Sequence[Instances],
    graphs: Sequence[InstanceGraph],
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
    min_slots: int = 0,
) -> InstanceBatch:
    """Pad B scenes into one :class:`InstanceBatch`.

    Args:
        instances: B instance sets (all with the same class_names and the same K).
        graphs: B kNN graphs, ``graphs[b]`` built over ``instances[b]`` (k may differ per scene).
        device: target device (default CPU).
        dtype: floating dtype of the features.
        min_slots: pad to at least this many instances (tests use it to check padding invariance).

    Raises:
        ModelError: inconsistent inputs (lengths, class names, K, graph indices).
    """
    if len(instances) != len(graphs) or not instances:
        raise ModelError(f"collate_instances: need as many graphs as instance sets (got {len(instances)}, {len(graphs)})")
    names = instances[0].class_names
    k_pts = instances[0].fps_points_m.shape[1]
    for b, (inst, graph) in enumerate(zip(instances, graphs)):
        _check_scene(inst, graph, f"scene {b} (frame {inst.frame_index})")
        if inst.class_names != names:
            raise ModelError(f"scene {b}: class_names {inst.class_names} differ from scene 0 {names}")
        if inst.fps_points_m.shape[1] != k_pts:
            raise ModelError(f"scene {b}: {inst.fps_points_m.shape[1]} FPS points per instance, scene 0 has {k_pts}")
    bsz = len(instances)
    m_max = max(max(len(i) for i in instances), min_slots)
    k_max = max((g.neighbors.shape[1] if g.neighbors.ndim == 2 else 0) for g in graphs)
    n_cls = len(names)
    cen = np.zeros((bsz, m_max, 3), dtype=np.float32)
    hot = np.zeros((bsz, m_max, n_cls), dtype=np.float32)
    pts = np.zeros((bsz, m_max, k_pts, 3), dtype=np.float32)
    nbr = np.full((bsz, m_max, k_max), -1, dtype=np.int64)
    mask = np.zeros((bsz, m_max), dtype=bool)
    for b, (inst, graph) in enumerate(zip(instances, graphs)):
        m = len(inst)
        cen[b, :m] = inst.centroids_m
        hot[b, :m] = inst.one_hot
        pts[b, :m] = inst.fps_points_m
        if m and graph.neighbors.shape[1]:
            nbr[b, :m, : graph.neighbors.shape[1]] = graph.neighbors
        mask[b, :m] = True
    dev = torch.device(device) if device is not None else torch.device("cpu")
    return InstanceBatch(
        centroids_m=torch.from_numpy(cen).to(device=dev, dtype=dtype),
        one_hot=torch.from_numpy(hot).to(device=dev, dtype=dtype),
        points_m=torch.from_numpy(pts).to(device=dev, dtype=dtype),
        neighbors=torch.from_numpy(nbr).to(dev),
        mask=torch.from_numpy(mask).to(dev),
    )


def collate_matches(matches: Sequence[Matches], batch_x: InstanceBatch, batch_y: InstanceBatch) -> MatchTargets:
    """Turn B ground-truth :class:`Matches` (X rows, Y columns) into :class:`MatchTargets`.

    Instances of X or Y that appear neither in ``pairs`` nor in ``unmatched_*`` are ignored by the loss.

    Raises:
        ModelError: an index outside its scene, or an instance matched twice.
    """
    bsz = batch_x.batch_size
    if len(matches) != bsz or batch_y.batch_size != bsz:
        raise ModelError(f"collate_matches: {len(matches)} match sets for batches of {bsz} and {batch_y.batch_size}")
    m_max, n_max = batch_x.max_instances, batch_y.max_instances
    col = np.full((bsz, m_max), -1, dtype=np.int64)
    ydust = np.zeros((bsz, n_max), dtype=bool)
    mx = batch_x.counts.cpu().numpy()
    ny = batch_y.counts.cpu().numpy()
    for b, mt in enumerate(matches):
        pairs = np.asarray(mt.pairs, dtype=np.int64).reshape(-1, 2)
        ux = np.asarray(mt.unmatched_x, dtype=np.int64).reshape(-1)
        uy = np.asarray(mt.unmatched_y, dtype=np.int64).reshape(-1)
        if (pairs.size and (pairs[:, 0].min() < 0 or pairs[:, 0].max() >= mx[b] or pairs[:, 1].min() < 0
                            or pairs[:, 1].max() >= ny[b])) or (ux.size and (ux.min() < 0 or ux.max() >= mx[b])) \
                or (uy.size and (uy.min() < 0 or uy.max() >= ny[b])):
            raise ModelError(f"match set {b}: index outside the scenes ({mx[b]} x {ny[b]} instances)")
        xs = np.concatenate([pairs[:, 0], ux])
        ys = np.concatenate([pairs[:, 1], uy])
        if np.unique(xs).size != xs.size or np.unique(ys).size != ys.size:
            raise ModelError(f"match set {b}: an instance is matched twice or both matched and unmatched")
        col[b, pairs[:, 0]] = pairs[:, 1]
        col[b, ux] = n_max
        ydust[b, uy] = True
    dev = batch_x.mask.device
    return MatchTargets(torch.from_numpy(col).to(dev), torch.from_numpy(ydust).to(dev))
