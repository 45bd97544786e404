"""Matching loss (paper §III-D): L = -sum log P_ij over ground-truth matches, including the dustbin.

Each instance of X with a match j contributes -log P_ij; each unmatched instance of X contributes
-log P_{i,dustbin}; each unmatched instance of Y contributes -log P_{dustbin,j}. Unknown instances (in
neither list) and padding are ignored. The sum is divided by the number of terms of its pair, then
averaged over the pairs of the batch (pairs without any term are left out).
"""

from __future__ import annotations

import torch
from torch import Tensor

from sgm_odometry.matching.batching import MatchTargets


def matching_loss(log_assignment: Tensor, targets: MatchTargets) -> Tensor:
    """Scalar loss from a (B, M+1, N+1) log assignment (dustbin last) and its :class:`MatchTargets`."""
    bsz, m1, n1 = log_assignment.shape
    m, n = m1 - 1, n1 - 1
    col = targets.col_of_x
    ydust = targets.y_to_dustbin
    if col.shape != (bsz, m) or ydust.shape != (bsz, n):
        raise ValueError(f"targets {tuple(col.shape)}, {tuple(ydust.shape)} do not fit assignment {tuple(log_assignment.shape)}")
    known_x = col >= 0
    # gather, never multiply: padded entries are -inf and 0 * -inf is NaN
    lp_x = torch.gather(log_assignment[:, :m, :], 2, col.clamp_min(0)[:, :, None])[:, :, 0]  # (B, M)
    lp_y = log_assignment[:, m, :n]  # (B, N) dustbin row
    zero = torch.zeros((), dtype=log_assignment.dtype, device=log_assignment.device)
    nll = -(torch.where(known_x, lp_x, zero).sum(1) + torch.where(ydust, lp_y, zero).sum(1))
    count = known_x.sum(1) + ydust.sum(1)
    has = count > 0
    if not bool(has.any()):
        return log_assignment.sum() * 0.0
    return (nll[has] / count[has].to(nll.dtype)).mean()


def match_accuracy(log_assignment: Tensor, targets: MatchTargets) -> Tensor:
    """Fraction of known rows of X whose argmax (over Y and the dustbin) is their target column."""
    m = log_assignment.shape[1] - 1
    pred = log_assignment[:, :m, :].argmax(2)
    known = targets.col_of_x >= 0
    if not bool(known.any()):
        return torch.zeros((), device=log_assignment.device)
    return (pred[known] == targets.col_of_x[known]).float().mean()
