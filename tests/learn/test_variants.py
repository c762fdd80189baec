"""Each variant's stored log-prob, ratio and entropy against values computed by hand."""

import dataclasses
import math

import pytest
import torch

from iamx.learn.distributions import MaskError, MaskForm, valid_mass
from iamx.learn.networks import Arch
from iamx.learn.variants import (
    CO_IAM,
    NONE,
    OFF_PIAM,
    ON_PIAM,
    STUDY_VARIANTS,
    PolicyKind,
    RatioMode,
    UnknownVariantError,
    get_variant,
    networks_for,
    policy_terms,
    sample_actions,
    stored_logprob,
)

ln = math.log

# A tiny batch: nvec (3, 2), B = 2. Logits are logs of the unnormalised probabilities below.
#   component 0, row 0: π = (1, 2, 3)/6        mask (T, F, T)  ->  π^ϖ = (1/4, 0, 3/4)
#   component 0, row 1: π = (4, 1, 5)/10       mask (F, T, T)  ->  π^ϖ = (0, 1/6, 5/6)
#   component 1, row 0: π = (1, 1)/2           mask (T, T)     ->  π^ϖ = (1/2, 1/2)
#   component 1, row 1: π = (1, 3)/4           mask (F, T)     ->  π^ϖ = (0, 1)
# Actions: row 0 = (2, 0), row 1 = (1, 1).
NVEC = (3, 2)
LOGITS = torch.tensor(
    [[ln(1), ln(2), ln(3), ln(1), ln(1)], [ln(4), ln(1), ln(5), ln(1), ln(3)]],
    dtype=torch.float64,
)
MASK = torch.tensor([[True, False, True, True, True], [False, True, True, False, True]])
ACTIONS = torch.tensor([[2, 0], [1, 1]])
# Stored (old) log-probs, shape (K, B): inputs, as if recorded under an older policy.
OLD = torch.tensor([[ln(0.6), ln(0.2)], [ln(0.4), ln(0.5)]], dtype=torch.float64)

# Log-probs of the actions under the new logits, (K, B).
UNMASKED_LOGP = [[ln(3 / 6), ln(1 / 10)], [ln(1 / 2), ln(3 / 4)]]
MASKED_LOGP = [[ln(3 / 4), ln(1 / 6)], [ln(1 / 2), ln(1.0)]]


def h(*ps):
    return -sum(p * ln(p) for p in ps)


UNMASKED_H = [[h(1 / 6, 2 / 6, 3 / 6), h(0.4, 0.1, 0.5)], [h(0.5, 0.5), h(0.25, 0.75)]]
MASKED_H = [[h(1 / 4, 3 / 4), h(1 / 6, 5 / 6)], [h(0.5, 0.5), 0.0]]

# Per-component ratios written out: new probability of the action / exp(old).
RATIO_MASKED = [[0.75 / 0.6, (1 / 6) / 0.2], [0.5 / 0.4, 1.0 / 0.5]]
RATIO_UNMASKED = [[0.5 / 0.6, 0.1 / 0.2], [0.5 / 0.4, 0.75 / 0.5]]
# Joint ratios: products over components.
JOINT_MASKED = [(0.75 * 0.5) / (0.6 * 0.4), ((1 / 6) * 1.0) / (0.2 * 0.5)]
JOINT_UNMASKED = [(0.5 * 0.5) / (0.6 * 0.4), (0.1 * 0.75) / (0.2 * 0.5)]

EXPECTED = {
    # variant: (stored log-prob, per-component ratio, joint ratio, entropy)
    "on-piam": (MASKED_LOGP, RATIO_MASKED, JOINT_MASKED, MASKED_H),
    "off-piam": (MASKED_LOGP, RATIO_UNMASKED, JOINT_UNMASKED, MASKED_H),
    "co-iam": (UNMASKED_LOGP, RATIO_UNMASKED, JOINT_UNMASKED, MASKED_H),
    "penalty-0.01": (UNMASKED_LOGP, RATIO_UNMASKED, JOINT_UNMASKED, UNMASKED_H),
    "none": (UNMASKED_LOGP, RATIO_UNMASKED, JOINT_UNMASKED, UNMASKED_H),
}
FORMS = list(MaskForm)


def t(x):
    return torch.tensor(x, dtype=torch.float64)


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("name", list(EXPECTED))
def test_stored_logprob_by_hand(name, form):
    stored, *_ = EXPECTED[name]
    got = stored_logprob(get_variant(name), LOGITS, NVEC, ACTIONS, MASK, form=form)
    torch.testing.assert_close(got, t(stored), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("form", FORMS)
@pytest.mark.parametrize("name", list(EXPECTED))
def test_per_component_ratio_and_entropy_by_hand(name, form):
    _, ratio, _, entropy = EXPECTED[name]
    terms = policy_terms(get_variant(name), LOGITS, NVEC, ACTIONS, OLD, MASK, form=form)
    torch.testing.assert_close(terms.ratio, t(ratio), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(terms.logratio, t(ratio).log(), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(terms.entropy, t(entropy), rtol=1e-12, atol=1e-12)
    assert terms.ratio.shape == (2, 2)


@pytest.mark.parametrize("name", list(EXPECTED))
def test_joint_ratio_and_summed_entropy_by_hand(name):
    _, _, joint, entropy = EXPECTED[name]
    terms = policy_terms(
        get_variant(name), LOGITS, NVEC, ACTIONS, OLD, MASK, form="logit", ratio_mode="joint"
    )
    torch.testing.assert_close(terms.ratio, t(joint), rtol=1e-12, atol=1e-12)
    summed = [entropy[0][b] + entropy[1][b] for b in range(2)]
    torch.testing.assert_close(terms.entropy, t(summed), rtol=1e-12, atol=1e-12)
    assert terms.ratio.shape == (2,) and terms.new_logprob.shape == (2, 2)


# Valid mass I_k(s) of the fixture: the unmasked probability of the allowed entries.
VALID_MASS = [[4 / 6, 6 / 10], [1.0, 3 / 4]]


def test_valid_mass_by_hand_and_zero_on_an_empty_row():
    torch.testing.assert_close(valid_mass(LOGITS, NVEC, MASK), t(VALID_MASS), rtol=1e-12, atol=0)
    empty = MASK.clone()
    empty[1, 3:] = False  # component 1 of row 1: nothing allowed
    assert valid_mass(LOGITS, NVEC, empty)[1, 1] == 0
    with pytest.raises(ValueError, match=r"shape \(B, 5\)"):
        valid_mass(LOGITS, NVEC, MASK[:, :4])


def test_joint_valid_mass_multiplies_the_non_empty_rows():
    from iamx.learn.distributions import joint_valid_mass

    mass = valid_mass(LOGITS, NVEC, MASK)
    nonempty = torch.ones_like(mass, dtype=torch.bool)
    expected = [VALID_MASS[0][0] * VALID_MASS[1][0], VALID_MASS[0][1] * VALID_MASS[1][1]]
    torch.testing.assert_close(joint_valid_mass(mass, nonempty), t(expected), rtol=1e-12, atol=0)
    nonempty[1, 1] = False  # component 1 of row 1 allows nothing: it leaves the product
    torch.testing.assert_close(joint_valid_mass(mass, nonempty)[1], t(VALID_MASS[0][1]))
    with pytest.raises(ValueError, match="one shape"):
        joint_valid_mass(mass, nonempty[:1])


@pytest.mark.parametrize("form", FORMS)
def test_off_piam_ratio_starts_each_update_at_the_valid_mass(form):
    """Before the first step of an update the numerator is π_old(a), the stored denominator
    π^ϖ_old(a) = π_old(a) / I(s): the ratio is I(s), whatever action was sampled."""
    old = stored_logprob(OFF_PIAM, LOGITS, NVEC, ACTIONS, MASK, form=form)
    terms = policy_terms(OFF_PIAM, LOGITS, NVEC, ACTIONS, old, MASK, form=form)
    torch.testing.assert_close(terms.ratio, t(VALID_MASS), rtol=1e-12, atol=0)


def test_ratio_keeps_the_graph_to_the_logits():
    logits = LOGITS.clone().requires_grad_(True)
    for v in (ON_PIAM, OFF_PIAM):
        terms = policy_terms(v, logits, NVEC, ACTIONS, OLD, MASK, form=MaskForm.ACTION_PAPER)
        (g,) = torch.autograd.grad(terms.ratio.sum() + terms.entropy.sum(), logits)
        assert torch.isfinite(g).all() and g.abs().sum() > 0


def test_masked_sampling_variants_never_sample_invalid_actions_and_store_their_kind():
    torch.manual_seed(0)
    logits = torch.zeros(500, 5, dtype=torch.float64)
    logits[:, 1] = 10.0  # the invalid entry of row-0-like masks is by far the most likely
    mask = MASK[0:1].expand(500, -1)
    gen = torch.Generator().manual_seed(0)
    for v in (ON_PIAM, OFF_PIAM, CO_IAM):
        out = sample_actions(v, logits, NVEC, mask, form="logit", generator=gen)
        assert out.actions.shape == (500, 2) and out.logprob.shape == (2, 500)
        assert not torch.any(out.actions[:, 0] == 1)
        expected = stored_logprob(v, logits, NVEC, out.actions, mask, form="logit")
        torch.testing.assert_close(out.logprob, expected)
    for v in (get_variant("penalty-0.1"), NONE):
        out = sample_actions(v, logits, NVEC, mask, form="logit", generator=gen)
        assert (out.actions[:, 0] == 1).float().mean() > 0.9  # unmasked: the invalid entry
        assert out.empty_rows.shape == (2, 500) and not out.empty_rows.any()


def test_masked_variants_require_masks_and_unmasked_ones_ignore_them():
    for v in (ON_PIAM, OFF_PIAM, CO_IAM):
        with pytest.raises(MaskError, match=rf"masks for variant '{v.name}'.*actual None"):
            policy_terms(v, LOGITS, NVEC, ACTIONS, OLD, None, form="logit")
    with_mask = policy_terms(NONE, LOGITS, NVEC, ACTIONS, OLD, MASK, form="logit")
    without = policy_terms(NONE, LOGITS, NVEC, ACTIONS, OLD, None, form="logit")
    torch.testing.assert_close(with_mask.ratio, without.ratio)


def test_stored_log_probs_must_be_per_component():
    with pytest.raises(ValueError, match=r"\(K, B\) = \(2, 2\), actual \(2,\)"):
        policy_terms(ON_PIAM, LOGITS, NVEC, ACTIONS, OLD.sum(0), MASK, form="logit")


def test_empty_rows_are_reported_by_policy_terms():
    mask = MASK.clone()
    mask[1, 3:] = False  # component 1 of row 1 becomes all-False
    terms = policy_terms(ON_PIAM, LOGITS, NVEC, ACTIONS, OLD, mask, form="action-paper")
    assert terms.empty_rows.tolist() == [[False, False], [False, True]]
    # Paper form: the empty row gives back π, so its ratio is π(a)/old = 0.75 / 0.5.
    assert terms.ratio[1, 1].item() == pytest.approx(0.75 / 0.5, rel=1e-12)


# -- the table ------------------------------------------------------------------------------------


def test_variant_table_matches_the_spec():
    paper = (0.01, 0.015, 0.02, 0.03)
    rows = {
        # name: (samples masked, stored, numerator, entropy, MR eval, arch, ent_coef)
        "on-piam": (True, "masked", "masked", "masked", True, "paper-masked", paper),
        "off-piam": (True, "masked", "unmasked", "masked", True, "paper-masked", paper),
        "co-iam": (True, "unmasked", "unmasked", "masked", True, "paper-masked", (0.0,) * 4),
        "penalty-0.01": (False, "unmasked", "unmasked", "unmasked", False, "paper-penalty", paper),
        "none": (False, "unmasked", "unmasked", "unmasked", False, "paper-penalty", paper),
    }
    for name, (masked, stored, num, ent, mr, arch, coefs) in rows.items():
        v = get_variant(name)
        assert v.name == name
        assert v.sample_masked is masked
        assert v.stored_logprob == PolicyKind(stored) == v.ratio_denominator
        assert v.ratio_numerator == PolicyKind(num)
        assert v.entropy == PolicyKind(ent)
        assert v.mr_eval is mr
        assert v.paper_arch == Arch(arch)
        assert tuple(v.ent_coef(m) for m in ("4x4", "10x10", "16x16", "24x24")) == coefs
    assert get_variant("penalty-0.01").penalty == 0.01
    assert get_variant("none").penalty == 0.0 == ON_PIAM.penalty
    assert [ON_PIAM.uses_mask, CO_IAM.uses_mask, NONE.uses_mask] == [True, True, False]


def test_penalty_names_parse_any_non_negative_r():
    assert get_variant("penalty-0.1").penalty == 0.1
    assert get_variant("penalty-1").penalty == 1.0
    assert get_variant("penalty-0.010").name == "penalty-0.01"  # canonical spelling
    assert get_variant("penalty-1e-3").penalty == 0.001
    for bad in ("penalty-", "penalty-x", "penalty--0.1", "penalty-inf", "penalty-nan"):
        with pytest.raises(UnknownVariantError, match="penalty-<r>"):
            get_variant(bad)


def test_unknown_variant_lists_valid_names_and_a_close_match():
    with pytest.raises(UnknownVariantError) as err:
        get_variant("onpiam")
    msg = str(err.value)
    for name in ("on-piam", "off-piam", "co-iam", "penalty-<r>", "none"):
        assert name in msg
    assert "did you mean 'on-piam'" in msg
    with pytest.raises(UnknownVariantError, match="did you mean 'co-iam'"):
        get_variant("coiam")


def test_study_variants_parse_and_variants_are_frozen():
    assert [get_variant(n).name for n in STUDY_VARIANTS] == list(STUDY_VARIANTS)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ON_PIAM.penalty = 1.0  # type: ignore[misc]


def test_ent_coef_outside_the_study_maps_follows_the_size_class_of_the_networks():
    from iamx.learn.networks import select_trunk

    # 12x12 (the walled golden map) trains as 10x10 does, 8x8 as 10x10, 6x6 as 4x4, 32x32 as 24x24
    for hw, study in (((12, 12), "10x10"), ((8, 8), "10x10"), ((6, 6), "4x4"), ((32, 32), "24x24")):
        assert ON_PIAM.ent_coef(hw) == ON_PIAM.ent_coef(study)
        assert select_trunk(hw) == select_trunk(study)
    assert ON_PIAM.ent_coef((12, 12)) == 0.015 and ON_PIAM.ent_coef((32, 32)) == 0.03


def test_ratio_mode_enum_values():
    # The strings of the training config's ``ratio`` field.
    assert RatioMode("component") is RatioMode.PER_COMPONENT
    assert RatioMode("joint") is RatioMode.JOINT


def test_networks_for_applies_the_16x16_quirk_only_under_the_paper_setting():
    on, pen = get_variant("on-piam"), get_variant("penalty-0.1")
    assert networks_for(on, "16x16").trunk_name == "conv3-conv3"
    assert networks_for(pen, "16x16").trunk_name == "conv3-pool2-conv3"
    for setting in ("paper-masked", "paper-penalty"):
        assert (
            networks_for(on, "16x16", setting).trunk_name
            == networks_for(pen, "16x16", setting).trunk_name
        )
    shared = networks_for(pen, "16x16", "shared")
    assert shared.shared and shared.trunk_name == "conv3-pool2-conv3"
    with pytest.raises(ValueError, match="did you mean 'shared'"):
        networks_for(on, "4x4", "shard")


def test_a_named_trunk_replaces_the_one_each_setting_picks_for_every_variant():
    # 16x16 with the 24x24 trunk: 16 -> conv3 14 -> pool 7 -> conv2 6 -> pool 3, 32·3·3
    for algo in ("on-piam", "penalty-0.1"):
        for setting in ("paper", "paper-masked", "shared"):
            nets = networks_for(get_variant(algo), "16x16", setting, "conv3-pool2-conv2-pool2")
            assert nets.trunk_name == "conv3-pool2-conv2-pool2", (algo, setting)
            assert nets.shared == (setting == "shared")
    nets = networks_for(get_variant("on-piam"), "16x16", "paper", "conv3-pool2-conv2-pool2")
    assert nets.policy_net.trunk.out_features == 32 * 3 * 3
    with pytest.raises(ValueError, match="large enough"):  # pools 4x4 away
        networks_for(get_variant("on-piam"), "4x4", "paper", "conv3-pool2-conv2-pool2")
