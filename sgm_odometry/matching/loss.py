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


def distillation_loss(log_student: Tensor, log_teacher: Tensor) -> Tensor:
    """Cross-entropy of the student's assignment to the teacher's, both (B, M+1, N+1) log assignments of the
    same pairs (dustbin last, padding -inf): -sum_j P^t_ij log P^s_ij over each real row i of X and likewise over
    each real column j of Y (each sums to 1 over the other side plus its dustbin), averaged per pair, then
    over pairs. The teacher is a constant (no gradient)."""
    if log_student.shape != log_teacher.shape:
        raise ValueError(f"student {tuple(log_student.shape)} and teacher {tuple(log_teacher.shape)} assignments differ in shape")
    m, n = log_student.shape[1] - 1, log_student.shape[2] - 1
    lt = log_teacher.detach()
    pt = lt.exp()
    real = torch.isfinite(lt)
    zero = torch.zeros((), dtype=log_student.dtype, device=log_student.device)
    ce = torch.where(real, -pt * log_student, zero)  # 0 on padding (never 0 * -inf)
    rows_x = torch.isfinite(lt[:, :m, n])  # (B, M): real rows of X (their dustbin entry is finite)
    cols_y = torch.isfinite(lt[:, m, :n])  # (B, N)
    row_ce = ce[:, :m, :].sum(2)  # (B, M)
    col_ce = ce[:, :, :n].sum(1)  # (B, N)
    count = rows_x.sum(1) + cols_y.sum(1)
    total = torch.where(rows_x, row_ce, zero).sum(1) + torch.where(cols_y, col_ce, zero).sum(1)
    has = count > 0
    if not bool(has.any()):
        return log_student.sum() * 0.0
    return (total[has] / count[has].to(total.dtype)).mean()


def match_accuracy(log_assignment: Tensor, targets: MatchTargets) -> Tensor:
    """Fraction of known rows of X whose argmax (over Y and the dustbin) is their target column."""
    m = log_assignment.shape[1] - 1
    pred = log_assignment[:, :m, :].argmax(2)
    known = targets.col_of_x >= 0
    if not bool(known.any()):
        return torch.zeros((), device=log_assignment.device)
    return (pred[known] == targets.col_of_x[known]).float().mean()
