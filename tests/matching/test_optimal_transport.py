import pytest
import torch

from sgm_odometry.matching.optimal_transport import log_sinkhorn


def _problem(seed: int, b: int, m: int, n: int, scale: float = 1.0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, m, n, generator=g) * scale, torch.tensor(0.5)


def _masks(counts_x: list[int], counts_y: list[int], m: int, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    mx = torch.arange(m)[None, :] < torch.tensor(counts_x)[:, None]
    my = torch.arange(n)[None, :] < torch.tensor(counts_y)[:, None]
    return mx, my


@pytest.mark.parametrize("fast", [False, True])
def test_real_rows_and_columns_sum_to_one_including_dustbin(fast: bool) -> None:
    s, z = _problem(0, 3, 7, 9, 3.0)
    mx, my = _masks([7, 4, 5], [9, 9, 3], 7, 9)
    p = log_sinkhorn(s, z, mx, my, iterations=200, fast=fast).exp()
    assert torch.isfinite(p).all()
    for b in range(3):
        m, n = int(mx[b].sum()), int(my[b].sum())
        rows = torch.cat([p[b, :m, :n], p[b, :m, -1:]], 1).sum(1)
        cols = torch.cat([p[b, :m, :n], p[b, -1:, :n]], 0).sum(0)
        assert torch.allclose(rows, torch.ones(m), atol=1e-3), rows
        assert torch.allclose(cols, torch.ones(n), atol=1e-4), cols
        # dustbin row holds n units of mass, dustbin column m units (SuperGlue marginals)
        assert float(p[b, -1, : n].sum() + p[b, -1, -1]) == pytest.approx(n, rel=1e-3)
        assert float(p[b, :m, -1].sum() + p[b, -1, -1]) == pytest.approx(m, rel=1e-3)
        # padding carries no mass at all
        assert float(p[b, m:-1].abs().sum()) == 0.0 and float(p[b, :, n:-1].abs().sum()) == 0.0


@pytest.mark.parametrize("fast", [False, True])
@pytest.mark.parametrize("big", [1e2, 1e5])
def test_extreme_scores_stay_finite_and_select_the_permutation(fast: bool, big: float) -> None:
    # exp(1e2) already overflows float32: a plain (exp-domain) Sinkhorn would return inf/NaN here.
    # With entries driven to exactly 0 Sinkhorn converges only like 1/iterations, hence the 0.98 bound.
    perm = torch.tensor([3, 0, 4, 1, 2])
    s = torch.full((1, 5, 5), -big)
    s[0, torch.arange(5), perm] = big
    ones = torch.ones(1, 5, dtype=torch.bool)
    lp = log_sinkhorn(s, torch.tensor(0.0), ones, ones, 50, fast=fast)
    p = lp.exp()[0]
    assert torch.isfinite(lp).all()
    assert torch.equal(p[:5].argmax(1), perm)
    assert (p[torch.arange(5), perm] > 0.98).all()
    assert torch.allclose(p[:, :5].sum(0), torch.ones(5), atol=1e-5)  # the last update is over columns
    assert (p[:5].sum(1) <= 1.0 + 1e-5).all()
    # random large scores: finite everywhere, columns normalised
    g = torch.Generator().manual_seed(3)
    s2 = torch.randn(2, 8, 6, generator=g) * 1e3
    lp2 = log_sinkhorn(s2, torch.tensor(1.0), torch.ones(2, 8, dtype=torch.bool), torch.ones(2, 6, dtype=torch.bool), 50, fast=fast)
    assert torch.isfinite(lp2).all()
    assert torch.allclose(lp2.exp()[:, :, :6].sum(1), torch.ones(2, 6), atol=1e-4)


def test_fast_mode_agrees_with_log_domain() -> None:
    s, z = _problem(1, 2, 30, 25, 5.0)
    mx, my = _masks([30, 17], [25, 20], 30, 25)
    exact = log_sinkhorn(s, z, mx, my, 50, fast=False).exp()
    fast = log_sinkhorn(s, z, mx, my, 50, fast=True).exp()
    assert torch.allclose(exact, fast, atol=1e-4)


def test_padding_does_not_change_real_entries_and_gradients_are_finite() -> None:
    s, z = _problem(2, 1, 6, 8)
    full = log_sinkhorn(s, z, torch.ones(1, 6, dtype=torch.bool), torch.ones(1, 8, dtype=torch.bool), 30)
    sp = torch.randn(1, 10, 12) * 100.0  # garbage in padded slots
    sp[:, :6, :8] = s
    sp.requires_grad_(True)
    mx, my = _masks([6], [8], 10, 12)
    zz = z.clone().requires_grad_(True)
    padded = log_sinkhorn(sp, zz, mx, my, 30)
    assert torch.allclose(padded[0, :6, :8], full[0, :6, :8], atol=1e-6)
    assert torch.allclose(padded[0, :6, -1], full[0, :6, -1], atol=1e-6)
    assert torch.allclose(padded[0, -1, :8], full[0, -1, :8], atol=1e-6)
    assert torch.isinf(padded[0, 6:-1]).all() and torch.isinf(padded[0, :, 8:-1]).all()
    loss = -(padded[0, :6, :8].diagonal().sum() + padded[0, -1, 6:8].sum())
    loss.backward()
    assert torch.isfinite(sp.grad).all() and torch.isfinite(zz.grad).all()
    assert float(sp.grad[0, 6:].abs().sum()) == 0.0
    assert float(zz.grad.abs()) > 0.0
