"""Quality measures of instance extraction against ground truth (used by ``bench instances`` and tests)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sgm_odometry.semantics.correspondences import gt_correspondences
from sgm_odometry.types import Instances


@dataclass(frozen=True)
class Purity:
    """Agreement of the instances of one class with SemanticKITTI instance ids.

    Attributes:
        points_majority: sum over instances of the point count of its most frequent GT id (id 0 = "no
            instance" counts as an id of its own).
        points_total: sum of the point counts of the instances.
        n_instances: number of instances of the class.
    """

    points_majority: int
    points_total: int
    n_instances: int

    @property
    def purity(self) -> float:
        """Point-weighted purity in [0, 1]; NaN without instances."""
        return self.points_majority / self.points_total if self.points_total else float("nan")


def class_purity(
    instances: Instances, point_instance: NDArray[np.integer], gt_instance_id: NDArray[np.integer], class_name: str
) -> Purity:
    """Purity of the instances of ``class_name`` w.r.t. per-point GT instance ids.

    Args:
        instances: M instances of the scan.
        point_instance: (N,) instance index per scan point, -1 for none (``Extraction.point_instance``).
        gt_instance_id: (N,) SemanticKITTI instance id per scan point (``Scan.instance_id``).
        class_name: one of ``instances.class_names``.
    """
    if class_name not in instances.class_names:
        return Purity(0, 0, 0)
    sel = np.flatnonzero(instances.class_ids == instances.class_names.index(class_name))
    if sel.size == 0:
        return Purity(0, 0, 0)
    pi = np.asarray(point_instance, dtype=np.int64)
    member = np.isin(pi, sel)
    inst = pi[member]
    gid = np.asarray(gt_instance_id, dtype=np.int64)[member]
    key = inst * 65536 + gid
    uk, uc = np.unique(key, return_counts=True)
    best = np.zeros(len(instances), dtype=np.int64)
    np.maximum.at(best, uk // 65536, uc)
    return Purity(int(best[sel].sum()), int(inst.size), int(sel.size))


def repeatability(
    inst_a: Instances, inst_b: Instances, T_a_b: NDArray[np.floating], radius_m: float = 1.0, min_points: int = 300
) -> tuple[int, int]:
    """How many instances of A with at least ``min_points`` points have a GT counterpart in B.

    Counterparts are :func:`gt_correspondences` (same class, within ``radius_m`` after mapping B into A with
    ``T_a_b``, instance ids first, then mutual nearest centroids). Returns (n_found, n_eligible).
    """
    eligible = inst_a.point_counts >= min_points
    matches = gt_correspondences(inst_a, inst_b, T_a_b, radius_m)
    found = np.zeros(len(inst_a), dtype=bool)
    found[matches.pairs[:, 0]] = True
    return int(np.count_nonzero(found & eligible)), int(np.count_nonzero(eligible))
