"""Optimal matching layer (paper §III-C): dustbin-augmented entropic optimal transport solved by Sinkhorn.

Written from the mathematics (Cuturi 2013, "Sinkhorn distances"; Peyré & Cuturi, "Computational Optimal
Transport", §4.4 log-domain iterations and absorption; the dustbin augmentation and its marginals as
described in Sarlin et al. 2020, §3.3). No third-party implementation is used.

Problem, per batch element with m real rows and n real columns:
    augmented scores  Z = [[S, z 1_n], [z 1_m^T, z]]                     (m+1, n+1)
    marginals         mu = [1_m, n] / (m+n),   nu = [1_n, m] / (m+n)
    find P = diag(u) exp(Z) diag(v) with P 1 = mu and P^T 1 = nu; return log P + log(m+n), so that every real
    row and every real column sums to 1 (its probabilities over the other side's instances plus the dustbin).

Batching: the dustbin is always the LAST row / column of the padded (M+1, N+1) matrix; padded rows and
columns (mask False) get zero marginal mass, hence log-potential -inf, so they carry exactly zero mass and
never influence real entries; in the output they are -inf.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor


def augment_with_dustbin(scores: Tensor, dustbin_score: Tensor) -> Tensor:
    """(B, M, N) scores -> (B, M+1, N+1) with the scalar ``dustbin_score`` in the last row and column."""
    b, m, n = scores.shape
    z = dustbin_score.to(scores.dtype).reshape(1, 1, 1)
    col = z.expand(b, m, 1)
    row = z.expand(b, 1, n + 1)
    return torch.cat([torch.cat([scores, col], dim=2), row], dim=1)


def _log_marginals(mask_x: Tensor, mask_y: Tensor, dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor]:
    """Log marginals (B, M+1), (B, N+1) of the augmented problem, normalised to total mass 1, and log(m+n)."""
    m = mask_x.sum(1).to(dtype)  # (B,)
    n = mask_y.sum(1).to(dtype)
    log_total = torch.log(m + n)  # (B,)
    neg_inf = torch.tensor(float("-inf"), dtype=dtype, device=mask_x.device)
    real_x = torch.where(mask_x, -log_total[:, None], neg_inf)
    real_y = torch.where(mask_y, -log_total[:, None], neg_inf)
    log_mu = torch.cat([real_x, (torch.log(n) - log_total)[:, None]], dim=1)
    log_nu = torch.cat([real_y, (torch.log(m) - log_total)[:, None]], dim=1)
    return log_mu, log_nu, log_total


_LOG2_E = 1.0 / math.log(2.0)
_LN_2 = math.log(2.0)


def _logsumexp_finite(x: Tensor, dim: int) -> Tensor:
    """logsumexp of a finite tensor (no -inf / NaN), consumed in place: max-shifted, with exp2 (torch's float32
    exp2 is ~4x faster than its exp on CPU; the extra rounding of x log2 e is far below float32 Sinkhorn's)."""
    m = x.amax(dim, keepdim=True)
    s = x.sub_(m).mul_(_LOG2_E).exp2_().sum(dim)
    return s.log2_().mul_(_LN_2).add_(m.squeeze(dim))


def _log_step(z: Tensor, log_mu: Tensor, log_nu: Tensor, g: Tensor, finite: bool = False) -> tuple[Tensor, Tensor]:
    """One exact log-domain Sinkhorn iteration: row then column normalisation. ``finite``: no padding and
    no autograd (inference), so the cheaper :func:`_logsumexp_finite` applies."""
    if finite:
        f = log_mu - _logsumexp_finite(z + g[:, None, :], 2)
        return f, log_nu - _logsumexp_finite(z + f[:, :, None], 1)
    f = log_mu - torch.logsumexp(z + g[:, None, :], dim=2)
    g = log_nu - torch.logsumexp(z + f[:, :, None], dim=1)
    return f, g


def _scaling_iterations_numpy(kernel: Tensor, mu: Tensor, nu: Tensor, n_iters: int) -> tuple[Tensor, Tensor]:
    """The scaling loop of :func:`_scaling_block` for one CPU problem without autograd, in numpy: the same
    float32 matrix-vector products and divisions (a = mu / (tiny + K b), b = nu / (tiny + K^T a)), at a
    fraction of torch's per-call overhead (these are ~40 tiny calls per block). Returns a (1, R), b (1, C)."""
    k = kernel.numpy()
    k_t = np.ascontiguousarray(k.T)
    mu_n, nu_n = mu.numpy(), nu.numpy()
    tiny = np.finfo(k.dtype).tiny
    a = np.ones_like(mu_n)
    b = np.ones_like(nu_n)
    tmp_r, tmp_c = np.empty_like(mu_n), np.empty_like(nu_n)
    for _ in range(n_iters):
        np.matmul(k, b, out=tmp_r)
        tmp_r += tiny
        np.divide(mu_n, tmp_r, out=a)
        np.matmul(k_t, a, out=tmp_c)
        tmp_c += tiny
        np.divide(nu_n, tmp_c, out=b)
    return torch.from_numpy(a)[None], torch.from_numpy(b)[None]


def _scaling_block(
    z: Tensor, log_mu: Tensor, log_nu: Tensor, f: Tensor, g: Tensor, n_iters: int, full: bool = False
) -> tuple[Tensor, Tensor] | None:
    """``n_iters`` iterations in the scaling (exp) domain around the current potentials, then absorbed.

    The kernel exp(Z + f + g) is bounded by 1 after an exact log step, so it cannot overflow; if any real
    scaling factor underflows or overflows (extreme scores), returns None and the caller repeats the block in
    the log domain. ``full``: no padded row or column.
    """
    if full and not torch.is_grad_enabled():  # exp(x) = 2^(x log2 e), see _logsumexp_finite
        kernel = (z + f[:, :, None]).add_(g[:, None, :]).mul_(_LOG2_E).exp2_()
    else:
        kernel = torch.exp(z + f[:, :, None] + g[:, None, :])  # (B, R, C), padded rows/cols exactly 0
    kernel_t = kernel.transpose(1, 2)
    mu = torch.exp(log_mu)[:, :, None]  # (B, R, 1)
    nu = torch.exp(log_nu)[:, :, None]  # (B, C, 1)
    if kernel.shape[0] == 1 and kernel.device.type == "cpu" and not torch.is_grad_enabled():
        a, b = _scaling_iterations_numpy(kernel[0], mu[0, :, 0], nu[0, :, 0], n_iters)
    else:
        # tiny + K b in one op: padded rows (mu = 0, K row = 0) give 0 / tiny = 0 instead of NaN
        tiny = torch.full((1, 1, 1), torch.finfo(z.dtype).tiny, dtype=z.dtype, device=z.device)
        a = torch.ones_like(mu)
        b = torch.ones_like(nu)
        for _ in range(n_iters):
            a = mu / torch.baddbmm(tiny, kernel, b)
            b = nu / torch.baddbmm(tiny, kernel_t, a)
        a, b = a[:, :, 0], b[:, :, 0]
    if full:  # every row / column real: one check that all scalings are positive and finite
        inf = float("inf")
        ok = bool(torch.logical_and(a > 0, a < inf).all() & torch.logical_and(b > 0, b < inf).all())
    else:
        real_r = torch.isfinite(log_mu)
        real_c = torch.isfinite(log_nu)
        ok = (
            bool(torch.isfinite(a).all())
            and bool(torch.isfinite(b).all())
            and bool((a[real_r] > 0).all())
            and bool((b[real_c] > 0).all())
        )
    if not ok:
        return None
    return f + torch.log(a), g + torch.log(b)


def log_sinkhorn(
    scores: Tensor,
    dustbin_score: Tensor,
    mask_x: Tensor,
    mask_y: Tensor,
    iterations: int,
    fast: bool = False,
    exact_every: int = 20,
) -> Tensor:
    """Log assignment matrix of the dustbin-augmented optimal transport problem.

    Args:
        scores: (B, M, N) affinity scores A_ij between padded instance sets X (rows) and Y (columns).
        dustbin_score: scalar tensor z (learned), the score of assigning any instance to a dustbin.
        mask_x: (B, M) bool, True for real instances of X; mask_y: (B, N) likewise for Y.
        iterations: number of Sinkhorn iterations (one row plus one column normalisation each).
        fast: run most iterations in the scaling domain (matrix-vector products) with an exact log-domain
            iteration every ``exact_every`` (absorption; same fixed point). For inference; differentiable
            but meant for ``torch.no_grad``. Falls back to the log domain when scalings leave float range.
        exact_every: iterations per block in fast mode.

    Returns:
        (B, M+1, N+1) log P̄ with the dustbin in the last row and column: for every real row i,
        sum_j exp(out[i, j]) over real j plus the dustbin is 1 (likewise for real columns), the dustbin
        row sums to n and the dustbin column to m. Padded entries are -inf.
    """
    if scores.ndim != 3:
        raise ValueError(f"scores must be (B, M, N), got {tuple(scores.shape)}")
    bsz, m, n = scores.shape
    if mask_x.shape != (bsz, m) or mask_y.shape != (bsz, n):
        raise ValueError("masks must be (B, M) and (B, N) matching scores")
    z = augment_with_dustbin(scores, dustbin_score)
    # without padding (inference on single scenes) the masking steps are skipped
    full = not torch.is_grad_enabled() and bool(mask_x.all()) and bool(mask_y.all())
    valid: Tensor | None = None
    if not full:
        # real entries keep their score; padded ones are irrelevant (zero mass) but must stay finite
        valid = torch.cat([mask_x, mask_x.new_ones(bsz, 1)], 1)[:, :, None] & torch.cat(
            [mask_y, mask_y.new_ones(bsz, 1)], 1
        )[:, None, :]
        z = torch.where(valid, z, torch.zeros((), dtype=z.dtype, device=z.device))
    log_mu, log_nu, log_total = _log_marginals(mask_x, mask_y, z.dtype)
    # padded columns start (and stay) at -inf so that they carry no mass from the first row update on
    g = torch.where(torch.isfinite(log_nu), torch.zeros_like(log_nu), log_nu)
    f = torch.zeros_like(log_mu)
    done = 0
    while done < iterations:
        f, g = _log_step(z, log_mu, log_nu, g, full)
        done += 1
        # the last iteration is always exact, so columns meet their marginals to rounding
        block = min(exact_every - 1, iterations - done - 1) if fast else 0
        if block > 0:
            out = _scaling_block(z, log_mu, log_nu, f, g, block, full)
            if out is None:
                for _ in range(block):
                    f, g = _log_step(z, log_mu, log_nu, g, full)
            else:
                f, g = out
            done += block
    log_p = z + f[:, :, None] + g[:, None, :] + log_total[:, None, None]
    return log_p if valid is None else log_p.masked_fill(~valid, float("-inf"))
