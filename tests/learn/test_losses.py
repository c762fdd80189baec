"""PPO losses: the per-component broadcast and clipping, by hand."""

import math

import pytest
import torch

from iamx.learn.losses import policy_loss, value_loss
from iamx.learn.variants import PolicyTerms


def terms(ratio, entropy):
    ratio = torch.tensor(ratio, dtype=torch.float64)
    return PolicyTerms(
        ratio=ratio,
        logratio=ratio.log(),
        entropy=torch.tensor(entropy, dtype=torch.float64),
        new_logprob=torch.zeros(2, 2, dtype=torch.float64),
        empty_rows=torch.zeros(2, 2, dtype=torch.bool),
    )


def test_per_component_policy_loss_by_hand():
    # K = 2 components, B = 2 samples; advantages shared by both components of a sample.
    tm = terms([[1.5, 0.5], [1.1, 0.9]], [[1.0, 2.0], [3.0, 4.0]])
    adv = torch.tensor([2.0, -1.0], dtype=torch.float64)
    out = policy_loss(tm, adv, clip_coef=0.2, ent_coef=0.01)
    # min(r·A, clip(r)·A) for (r, A):
    # (1.5, 2) -> 2.4; (0.5, -1) -> -0.8; (1.1, 2) -> 2.2; (0.9, -1) -> -0.9
    surrogate = [2.4, -0.8, 2.2, -0.9]
    pg = -sum(surrogate) / 4
    assert out.pg_loss.item() == pytest.approx(pg, rel=1e-12)
    assert out.entropy.item() == pytest.approx(2.5, rel=1e-12)  # mean over components and batch
    assert out.loss.item() == pytest.approx(pg - 0.01 * 2.5, rel=1e-12)
    assert out.clipfrac.item() == pytest.approx(0.5)  # 1.5 and 0.5 are outside [0.8, 1.2]
    kl = -(math.log(1.5) + math.log(0.5) + math.log(1.1) + math.log(0.9)) / 4
    assert out.approx_kl.item() == pytest.approx(kl, rel=1e-12)


def test_advantage_shape_is_checked():
    with pytest.raises(ValueError, match=r"advantages \(B,\) = \(2,\)"):
        policy_loss(terms([[1.0, 1.0]] * 2, [[0.0, 0.0]] * 2), torch.zeros(3), 0.2, 0.0)


def test_clipped_value_loss_by_hand():
    new = torch.tensor([1.0, 0.0])
    old = torch.tensor([0.5, 0.5])
    ret = torch.tensor([2.0, 0.4])
    # unclipped: (1-2)² = 1, (0-0.4)² = 0.16; clipped: v = 0.7 -> 1.69, v = 0.3 -> 0.01
    assert value_loss(new, old, ret, 0.2).item() == pytest.approx(0.5 * (1.69 + 0.16) / 2)
    assert value_loss(new, old, ret, None).item() == pytest.approx(0.5 * (1 + 0.16) / 2)
