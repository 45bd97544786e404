import math

import pytest
import torch

from sgm_odometry.matching.batching import MatchTargets
from sgm_odometry.matching.loss import match_accuracy, matching_loss
from sgm_odometry.matching.optimal_transport import log_sinkhorn

from .helpers import batch, pairs, small_model


def test_loss_is_mean_negative_log_probability_over_matches_and_dustbins() -> None:
    # B=1, M=3 (+1 padded), N=2 (+1 padded); dustbin last
    lp = torch.full((1, 5, 4), -math.inf)
    real = torch.log(torch.tensor([[0.7, 0.1, 0.2], [0.2, 0.5, 0.3], [0.1, 0.1, 0.8]]))
    lp[0, :3, :2] = real[:, :2]
    lp[0, :3, -1] = real[:, 2]
    lp[0, -1, :2] = torch.log(torch.tensor([0.3, 0.6]))
    lp[0, -1, -1] = 0.0
    t = MatchTargets(col_of_x=torch.tensor([[0, -1, 3, -1]]), y_to_dustbin=torch.tensor([[False, True, False]]))
    # terms: x0->y0 (0.7), x2->dustbin (0.8), dustbin<-y1 (0.6); x1 unknown, padding ignored
    expect = -(math.log(0.7) + math.log(0.8) + math.log(0.6)) / 3
    loss = matching_loss(lp, t)
    assert float(loss) == pytest.approx(expect, rel=1e-6)
    assert float(match_accuracy(lp, t)) == pytest.approx(1.0)


def test_loss_gradient_is_finite_with_padding() -> None:
    bx, by, t = batch(pairs(0, (8, 15)))
    s = torch.randn(2, bx.max_instances, by.max_instances, requires_grad=True)
    loss = matching_loss(log_sinkhorn(s, torch.tensor(1.0), bx.mask, by.mask, 20), t)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(s.grad).all()


def _train(model: torch.nn.Module, batches, steps: int, lr: float = 3e-3) -> None:
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    model.train()
    for it in range(steps):
        bx, by, t = batches(it)
        loss = matching_loss(model(bx, by), t)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()


def _evaluate(model: torch.nn.Module, bx, by, t) -> tuple[float, float]:
    model.eval()
    with torch.no_grad():
        out = model(bx, by)
    return float(matching_loss(out, t)), float(match_accuracy(out, t))


def test_model_overfits_a_small_synthetic_problem() -> None:
    """Rotated (any yaw) + translated copies with 20 % dropped and 20 % new instances."""
    train = batch(pairs(10, (20, 24, 28, 22)))
    model = small_model(seed=1)
    loss0, _ = _evaluate(model, *train)
    _train(model, lambda it: train, 40)
    loss1, acc = _evaluate(model, *train)
    assert loss1 < 0.3 * loss0, (loss0, loss1)
    assert acc >= 0.95, acc


def test_model_learns_matching_that_carries_over_to_unseen_pairs() -> None:
    """Fresh random pairs every step; the loss and accuracy on held-out pairs show learning, not memory."""
    held = batch(pairs(11, (24, 26, 22, 25)))
    model = small_model(seed=1)
    loss0, acc0 = _evaluate(model, *held)
    _train(model, lambda it: batch(pairs(100 + it, (20, 24, 28, 22))), 50)
    loss1, acc1 = _evaluate(model, *held)
    assert loss1 < 0.25 * loss0, (loss0, loss1)
    assert acc1 >= max(0.8, acc0 + 0.05), (acc0, acc1)


def test_distillation_loss_is_smallest_at_the_teacher_and_ignores_padding() -> None:
    from sgm_odometry.matching.loss import distillation_loss

    bx, by, _ = batch(pairs(3, (9, 14)))
    g = torch.Generator().manual_seed(0)
    s_t = torch.randn(2, bx.max_instances, by.max_instances, generator=g)
    s_o = torch.randn(2, bx.max_instances, by.max_instances, generator=g)
    lt = log_sinkhorn(s_t, torch.tensor(1.0), bx.mask, by.mask, 50)
    lo = log_sinkhorn(s_o, torch.tensor(1.0), bx.mask, by.mask, 50)
    at_teacher, other = float(distillation_loss(lt, lt)), float(distillation_loss(lo, lt))
    assert math.isfinite(at_teacher) and other > at_teacher + 0.1  # cross-entropy >= entropy, = only at the teacher
    s = s_o.clone().requires_grad_(True)
    distillation_loss(log_sinkhorn(s, torch.tensor(1.0), bx.mask, by.mask, 50), lt).backward()
    assert torch.isfinite(s.grad).all() and float(s.grad.abs().sum()) > 0
    pad_x = ~bx.mask
    assert float(s.grad[pad_x].abs().sum()) == 0.0  # padded rows get no gradient
    with pytest.raises(ValueError, match="shape"):
        distillation_loss(lt[:, :-1], lt)
