import math

import numpy as np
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


def test_model_overfits_a_small_synthetic_problem() -> None:
    """Rotated (any yaw) + translated copies with 20 % dropped and 20 % new instances: the loss falls and
    the assignment becomes right. Held-out pairs improve too, so this is learning, not only memory."""
    torch.manual_seed(0)
    train = pairs(10, (20, 24, 28, 22))
    held = pairs(11, (24, 26))
    bx, by, t = batch(train)
    hx, hy, ht = batch(held)
    model = small_model(seed=1)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    model.eval()
    with torch.no_grad():
        loss0 = float(matching_loss(model(bx, by), t))
        held_acc0 = float(match_accuracy(model(hx, hy), ht))
    model.train()
    for _ in range(40):
        loss = matching_loss(model(bx, by), t)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        out = model(bx, by)
        loss1 = float(matching_loss(out, t))
        acc = float(match_accuracy(out, t))
        held_acc = float(match_accuracy(model(hx, hy), ht))
    assert loss1 < 0.3 * loss0, (loss0, loss1)
    assert acc >= 0.95, acc
    # 4 training pairs do not make a matcher, but what is learnt must carry over to unseen pairs
    assert held_acc >= held_acc0 + 0.05, (held_acc0, held_acc)
