"""Small synthetic inputs shared by the matching tests."""

from __future__ import annotations

import numpy as np
import torch

from sgm_odometry.config import MatchingConfig
from sgm_odometry.matching.batching import InstanceBatch, MatchTargets, collate_instances, collate_matches
from sgm_odometry.matching.model import DeepSGM
from sgm_odometry.matching.synthetic import DEFAULT_CLASSES, SyntheticPair, synthetic_pair

N_CLASSES = len(DEFAULT_CLASSES)
K_POINTS = 32


def pairs(seed: int, sizes: tuple[int, ...], **kw: object) -> list[SyntheticPair]:
    rng = np.random.default_rng(seed)
    return [synthetic_pair(rng, n, fps_points=K_POINTS, **kw) for n in sizes]  # type: ignore[arg-type]


def batch(ps: list[SyntheticPair], min_slots: int = 0) -> tuple[InstanceBatch, InstanceBatch, MatchTargets]:
    bx = collate_instances([p.x for p in ps], [p.graph_x for p in ps], min_slots=min_slots)
    by = collate_instances([p.y for p in ps], [p.graph_y for p in ps], min_slots=min_slots)
    return bx, by, collate_matches([p.matches for p in ps], bx, by)


def small_model(seed: int = 0, **overrides: object) -> DeepSGM:
    torch.manual_seed(seed)
    return DeepSGM(MatchingConfig(**overrides), N_CLASSES)  # type: ignore[arg-type]
