"""The rollout's padded sampler against the reference MaskedMultiCategorical."""

import numpy as np
import pytest
import torch

from iamx.learn.distributions import MaskedMultiCategorical, MaskForm
from iamx.learn.padded import PaddedLayout, gumbel_sample, padded_log_probs, take
from iamx.learn.variants import get_variant, sample_actions

NVEC = [6, 3, 4, 2]


def _batch(seed, empty_rows=True):
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(5, sum(NVEC), generator=g) * 2
    mask = torch.rand(5, sum(NVEC), generator=g) > 0.4
    if empty_rows:
        mask[0, :6] = False  # component 0 of sample 0: an all-zero row
        mask[3, 9:13] = False
    return logits, mask


@pytest.mark.parametrize("form", [MaskForm.ACTION_PAPER, MaskForm.LOGIT, MaskForm.ACTION])
@pytest.mark.parametrize("masked", [True, False])
def test_log_probs_equal_the_reference(form, masked):
    logits, mask = _batch(0)
    mask = mask if masked else None
    layout = PaddedLayout(NVEC)
    log_p, empty = padded_log_probs(layout, logits, mask, form)
    ref = MaskedMultiCategorical(logits, NVEC, mask, form=form)
    for k, ref_k in enumerate(ref.log_probs):
        n = NVEC[k]
        valid = torch.isfinite(ref_k) & (ref_k > -1e30)
        torch.testing.assert_close(log_p[:, k, :n][valid], ref_k[valid], rtol=1e-5, atol=1e-5)
        assert (log_p[:, k, n:].exp() == 0).all(), "padding must never be sampled"
    np.testing.assert_array_equal(empty.numpy(), ref.empty_rows.numpy())


def test_gumbel_sampling_matches_the_probabilities():
    logits, mask = _batch(1, empty_rows=False)
    layout = PaddedLayout(NVEC)
    log_p, _ = padded_log_probs(
        layout, logits[:1].repeat(40_000, 1), mask[:1].repeat(40_000, 1), MaskForm.ACTION_PAPER
    )
    actions = gumbel_sample(log_p, torch.Generator().manual_seed(2))
    ref = MaskedMultiCategorical(logits[:1], NVEC, mask[:1], form=MaskForm.ACTION_PAPER)
    for k, n in enumerate(NVEC):
        freq = torch.bincount(actions[:, k], minlength=n).float() / len(actions)
        p = ref.probs[k][0]
        # 40k draws: a standard error below 0.0025; 5 sigma
        assert (freq - p).abs().max() < 0.0125, (k, freq, p)
        assert (freq[p < 1e-20] == 0).all(), "invalid entries are (almost surely) never drawn"


@pytest.mark.parametrize("name", ["on-piam", "off-piam", "co-iam", "penalty-0.1", "none"])
def test_fast_sample_actions_stores_the_reference_log_prob(name):
    variant = get_variant(name)
    logits, mask = _batch(3)
    fast = sample_actions(variant, logits, NVEC, mask, form="action-paper", fast=True)
    kind = variant.stored_logprob.value
    ref = MaskedMultiCategorical(
        logits, NVEC, mask if kind == "masked" else None, form="action-paper"
    )
    torch.testing.assert_close(fast.logprob, ref.log_prob(fast.actions), rtol=1e-5, atol=1e-5)
    if variant.sample_masked:  # sampled from π^ϖ: every non-empty component is valid
        valid = (
            ref.is_valid(fast.actions)
            if kind == "masked"
            else MaskedMultiCategorical(logits, NVEC, mask, form="action-paper").is_valid(
                fast.actions
            )
        )
        empty = MaskedMultiCategorical(logits, NVEC, mask, form="action-paper").empty_rows
        assert (valid | empty).all()


def test_take_picks_each_components_entry():
    log_p = torch.log_softmax(torch.randn(2, 3, 4), -1)
    actions = torch.tensor([[0, 1, 2], [3, 3, 0]])
    out = take(log_p, actions)
    assert out.shape == (3, 2)
    assert out[1, 0] == log_p[0, 1, 1] and out[0, 1] == log_p[1, 0, 3]


@pytest.mark.parametrize("form", ["action-paper", "logit", "action"])
@pytest.mark.parametrize("ratio_mode", ["component", "joint"])
@pytest.mark.parametrize("name", ["on-piam", "off-piam", "co-iam", "penalty-0.1"])
def test_fast_policy_terms_equal_the_reference_with_gradients(name, ratio_mode, form):
    from iamx.learn.variants import policy_terms

    variant = get_variant(name)
    base, mask = _batch(4)
    actions = sample_actions(variant, base, NVEC, mask, form=form).actions
    old = torch.randn(len(NVEC), base.shape[0]) * 0.1 - 1.0
    out = {}
    for fast in (True, False):
        logits = base.clone().requires_grad_(True)
        terms = policy_terms(
            variant, logits, NVEC, actions, old, mask, form=form, ratio_mode=ratio_mode, fast=fast
        )
        (terms.ratio.sum() + terms.entropy.sum()).backward()
        out[fast] = (terms, logits.grad)
    (fast_terms, fast_grad), (ref_terms, ref_grad) = out[True], out[False]
    for field in ("ratio", "logratio", "entropy", "new_logprob"):
        torch.testing.assert_close(
            getattr(fast_terms, field), getattr(ref_terms, field), rtol=1e-5, atol=1e-5
        )
    torch.testing.assert_close(fast_grad, ref_grad, rtol=1e-4, atol=1e-5)


def test_grouped_layouts_group_by_size_and_restore_component_order():
    from iamx.learn.padded import grouped_layouts

    nvec = [100, 6, 4, 4, 4, 4, 7, 49]  # 10x10's action components
    layouts, order = grouped_layouts(nvec)
    assert [layout.components for layout in layouts] == [(0,), (7,), (1, 2, 3, 4, 5, 6)]
    flat = [k for layout in layouts for k in layout.components]
    assert [flat[i] for i in order.tolist()] == list(range(8))
    # A group of one component needs no padding; the small ones pad 4-6 entries to 7.
    assert [tuple(layout.index.shape) for layout in layouts] == [(1, 100), (1, 49), (6, 7)]
    x = torch.arange(2 * 178, dtype=torch.float32).reshape(2, 178)
    block = layouts[0].gather(x, float("-inf"))
    assert block.data_ptr() == x.data_ptr(), "a dense group is a view, not a copy"


@pytest.mark.parametrize("name", ["on-piam", "off-piam", "co-iam"])
def test_fast_policy_terms_on_a_study_sized_action_space(name):
    """10x10's components (one of 100, one of 49, six small): every group kind at once."""
    from iamx.learn.variants import policy_terms

    nvec = [100, 6, 4, 4, 4, 4, 7, 49]
    g = torch.Generator().manual_seed(7)
    base = torch.randn(64, sum(nvec), generator=g) * 3
    mask = torch.rand(64, sum(nvec), generator=g) > 0.5
    mask[0, 100:106] = False  # an empty row
    variant = get_variant(name)
    actions = sample_actions(variant, base, nvec, mask, form="action-paper").actions
    old = torch.randn(len(nvec), 64, generator=g) * 0.1 - 1.0
    out = {}
    for fast in (True, False):
        logits = base.clone().requires_grad_(True)
        terms = policy_terms(
            variant, logits, nvec, actions, old, mask, form="action-paper", fast=fast
        )
        (terms.ratio.sum() + terms.entropy.sum()).backward()
        out[fast] = (terms, logits.grad)
    (fast_terms, fast_grad), (ref_terms, ref_grad) = out[True], out[False]
    for field in ("ratio", "entropy", "new_logprob"):
        torch.testing.assert_close(
            getattr(fast_terms, field), getattr(ref_terms, field), rtol=1e-5, atol=1e-5
        )
    torch.testing.assert_close(fast_grad, ref_grad, rtol=1e-4, atol=1e-5)
    assert torch.equal(fast_terms.empty_rows, ref_terms.empty_rows)
