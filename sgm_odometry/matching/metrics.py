"""Match quality against ground truth (numpy only): precision / recall / F1 of hard instance matches."""

from __future__ import annotations

import numpy as np

from sgm_odometry.types import Matches


def match_precision_recall(pred: Matches, gt: Matches) -> dict[str, float]:
    """Compare predicted pairs with ground-truth pairs (both (i in X, j in Y)).

    Returns ``precision`` (correct / predicted; 1.0 with no prediction), ``recall`` (correct / GT pairs;
    1.0 with no GT pair), ``f1``, and the counts ``n_pred``, ``n_gt``, ``n_correct``.
    """
    p = np.asarray(pred.pairs, dtype=np.int64).reshape(-1, 2)
    g = np.asarray(gt.pairs, dtype=np.int64).reshape(-1, 2)
    base = int(max(p.max(initial=0), g.max(initial=0))) + 1
    correct = int(np.intersect1d(p[:, 0] * base + p[:, 1], g[:, 0] * base + g[:, 1]).size)
    prec = correct / len(p) if len(p) else 1.0
    rec = correct / len(g) if len(g) else 1.0
    f1 = 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0
    return {"precision": prec, "recall": rec, "f1": f1, "n_pred": float(len(p)), "n_gt": float(len(g)), "n_correct": float(correct)}
