"""Yaw invariance of the matcher on real SemanticKITTI instances (poles, trunks and other near-symmetric
shapes make the per-instance canonical frame ambiguous; the output must still not depend on the yaw)."""

import numpy as np
import pytest
import torch

from sgm_odometry.config import Config
from sgm_odometry.io import decode_labels, read_bin, read_label
from sgm_odometry.matching.augment import transform_instances, yaw_transform
from sgm_odometry.matching.matcher import DeepSGMMatcher
from sgm_odometry.matching.model import DeepSGM
from sgm_odometry.types import Scan

from ..real_data import require_real

pytestmark = pytest.mark.real


def _instances(frame: int, cfg: Config):
    from sgm_odometry.semantics import build_graph, extract_instances

    root = require_real() / "segnet4d" / "demo_data"
    pts = read_bin(root / "velodyne" / f"{frame:06d}.bin")
    sem, ins = decode_labels(read_label(root / "labels" / f"{frame:06d}.label", len(pts)))
    inst = extract_instances(Scan(frame, pts, sem, ins), cfg.semantics)
    return inst, build_graph(inst, cfg.semantics.graph_knn)


@pytest.mark.parametrize("yaw", [np.pi, 0.4 * np.pi])
def test_real_instances_assignment_does_not_depend_on_yaw(yaw: float) -> None:
    cfg = Config()
    ix, gx = _instances(0, cfg)
    iy, gy = _instances(1, cfg)
    assert len(ix) >= 10 and len(iy) >= 10
    torch.manual_seed(0)
    matcher = DeepSGMMatcher.from_model(DeepSGM(cfg.matching, len(cfg.semantics.classes)).eval(), cfg)
    ref = matcher.match_detailed(ix, gx, iy, gy)
    rot = matcher.match_detailed(ix, gx, transform_instances(iy, yaw_transform(yaw, (4.0, -3.0, 0.0))), gy)
    assert np.abs(ref.assignment - rot.assignment).max() < 1e-4
    assert np.array_equal(ref.matches.pairs, rot.matches.pairs)
