"""Semantic instances (per-class Euclidean clusters), their kNN adjacency graph and GT correspondences.

Public entry points: :func:`extract_instances`, :func:`build_graph`, :func:`gt_correspondences`.
"""

from sgm_odometry.semantics.correspondences import gt_correspondences
from sgm_odometry.semantics.graph import build_graph
from sgm_odometry.semantics.instances import Extraction, extract_instances, extract_instances_with_assignment
from sgm_odometry.semantics.quality import Purity, class_purity, repeatability
from sgm_odometry.semantics.labels import INSTANCE_CLASSES, raw_to_class, raw_to_class_lut, train_to_class

__all__ = [
    "INSTANCE_CLASSES",
    "Extraction",
    "Purity",
    "class_purity",
    "repeatability",
    "build_graph",
    "extract_instances",
    "extract_instances_with_assignment",
    "gt_correspondences",
    "raw_to_class",
    "raw_to_class_lut",
    "train_to_class",
]
