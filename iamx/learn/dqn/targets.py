"""The value-based computations, as pure functions of tensors: Q-values from the heads, the
(masked) greedy choice, ε-greedy, the BDQ target, the Huber TD loss, the floor term and
the validity head's loss.

Shapes: B states, K components, W = max n_k. Q-values are padded (B, K, W) through a
`PaddedLayout` (the PPO path's), pads at -inf so that no max or argmax can pick them;
``valid`` is (B, K, W) bool (False on pads) or None (unmasked). A component row with no valid
action counts as all-valid (`effective_valid`), everywhere a mask acts.

**Masks per chosen source** (μRTS's ``mask_mode = "full"``): the first component picks a
source, and the other components' valid actions are that source's own (a `Condition` maps the
chosen sources (B,) to the padded masks (B, K, W) they imply). Every choice is then made source
first: the source over its valid ones, the rest over the chosen source's; component 0's row is
the same either way, so the first argmax stands.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor

from iamx.learn.padded import PaddedLayout

__all__ = [
    "Condition",
    "DUELING_AGGS",
    "DUELING_MEANS",
    "behaviour_entropy",
    "bdq_target",
    "conditioned_valid",
    "effective_valid",
    "epsilon_greedy",
    "floor_loss",
    "validity_loss",
    "greedy_actions",
    "padded_valid",
    "q_values",
    "td_loss",
]

#: Where the dueling aggregation takes the advantages' mean: over all of a component's actions
#: (the default, Wang et al. 2016 and BDQ) or over its valid ones.
DUELING_MEANS = ("all", "valid")

#: How the dueling aggregation centres the advantages over that set: their mean (the default,
#: Wang et al. 2016's preferred form and BDQ's) or their max (Wang et al.'s first form: the
#: greedy action's Q is then exactly V(s)).
DUELING_AGGS = ("mean", "max")


#: The chosen sources (B,) int64 -> the padded masks (B, K, W) bool they imply.
Condition = Callable[[Tensor], Tensor]


def padded_valid(layout: PaddedLayout, mask: Tensor | None) -> Tensor | None:
    """(B, sum(nvec)) bool masks -> (B, K, W) bool, pads False; None stays None."""
    if mask is None:
        return None
    return layout.gather(mask.to(torch.bool), False)


def conditioned_valid(layout: PaddedLayout, mask: Tensor, rows: Tensor) -> Tensor:
    """(B, K, W) bool: component 0 from the flat masks `mask` (B, sum(nvec)), every other one
    from `rows` (B, sum(nvec[1:])), the chosen source's own legal actions in the same order."""
    n0 = int(layout.nvec[0])
    return layout.gather(torch.cat([mask[:, :n0].to(torch.bool), rows.to(torch.bool)], 1), False)


def effective_valid(layout: PaddedLayout, valid: Tensor | None, batch: int) -> Tensor:
    """The entries an argmax or a mean may take: the valid ones, or a row's real entries where
    it has no valid one (and everywhere for `valid` None)."""
    real = layout.real.unsqueeze(0).expand(batch, -1, -1)
    if valid is None:
        return real
    return torch.where(valid.any(dim=-1, keepdim=True), valid, real)


def q_values(
    layout: PaddedLayout,
    advantage: Tensor,
    value: Tensor | None,
    valid: Tensor | None = None,
    *,
    mean_over: str = "all",
    agg: str = "mean",
) -> Tensor:
    """Padded Q-values (B, K, W) from the network's heads (`BranchingQNet`).

    Dueling: ``Q_k(s, a) = V(s) + A_k(s, a) - agg_{b in S_k} A_k(s, b)`` with S_k every action
    of component k (`mean_over` "all") or its valid ones ("valid": needs `valid`), and agg the
    mean (`agg` "mean") or the max ("max"). Either subtracts one number per component, so no
    argmax within a component depends on them. Without a value head the advantages are the
    Q-values."""
    batch = advantage.shape[0]
    adv = layout.gather(advantage, 0.0)
    real = layout.real.unsqueeze(0)
    if value is not None:
        if mean_over == "valid":
            if valid is None:
                raise ValueError("dueling mean over valid actions needs the masks")
            over = effective_valid(layout, valid, batch)
        elif mean_over == "all":
            over = real.expand(batch, -1, -1)
        else:
            raise ValueError(f"mean_over: expected one of {DUELING_MEANS}, got {mean_over!r}")
        if agg == "mean":
            weights = over.to(adv.dtype)
            centre = (adv * weights).sum(-1, keepdim=True) / weights.sum(-1, keepdim=True)
        elif agg == "max":
            centre = adv.masked_fill(~over, float("-inf")).amax(dim=-1, keepdim=True)
        else:
            raise ValueError(f"agg: expected one of {DUELING_AGGS}, got {agg!r}")
        adv = value.reshape(batch, 1, 1) + adv - centre
    return adv.masked_fill(~real, float("-inf"))


def greedy_actions(
    layout: PaddedLayout, q: Tensor, valid: Tensor | None, condition: Condition | None = None
) -> Tensor:
    """(B, K) int64: each component's argmax over its valid actions (all with `valid` None);
    with `condition`, source first: the other components over the chosen source's."""
    if condition is not None:
        valid = condition(greedy_actions(layout, q, valid)[:, 0])
    if valid is None:
        return q.argmax(dim=-1)
    allowed = effective_valid(layout, valid, q.shape[0])
    return q.masked_fill(~allowed, float("-inf")).argmax(dim=-1)


def epsilon_greedy(
    layout: PaddedLayout,
    q: Tensor,
    valid: Tensor | None,
    epsilon: float,
    generator: torch.Generator | None = None,
    condition: Condition | None = None,
) -> Tensor:
    """(B, K) actions: per state, with probability ε a uniformly random action in every
    component (over its valid actions, or all with `valid` None), else `greedy_actions`.
    Draws two tensors from torch's RNG (or `generator`) whatever ε is, so that the random
    stream does not depend on the schedule. With `condition`, source first, exploring or not:
    the source is drawn (or taken greedily), then the rest range over its valid actions; the
    same two draws."""
    batch = q.shape[0]
    allowed = effective_valid(layout, valid, batch)
    explore = torch.rand(batch, generator=generator, device=q.device) < epsilon
    noise = torch.rand(allowed.shape, generator=generator, device=q.device)
    if condition is not None:
        random_source = noise[:, 0].masked_fill(~allowed[:, 0], -1.0).argmax(dim=-1)
        greedy_source = greedy_actions(layout, q, valid)[:, 0]
        valid = condition(torch.where(explore, random_source, greedy_source))
        allowed = effective_valid(layout, valid, batch)
    random = noise.masked_fill(~allowed, -1.0).argmax(dim=-1)  # uniform over allowed entries
    greedy = greedy_actions(layout, q, valid)
    return torch.where(explore.unsqueeze(-1), random, greedy)


def bdq_target(
    layout: PaddedLayout,
    returns: Tensor,
    discount: Tensor,
    q_next_online: Tensor,
    q_next_target: Tensor,
    valid_next: Tensor | None,
    condition_next: Condition | None = None,
) -> Tensor:
    """(B,) Double-DQN target of action branching, shared by the components:
    ``y = returns + discount * mean_k Q_k^target(s', argmax_a Q_k^online(s', a))``, the argmax
    over the valid actions of s' when `valid_next` is given (dqn-mask's target), over all of them
    otherwise (dqn-mask-select's and the unmasked variants'); with `condition_next`, source
    first (the other components over the valid actions of the source the online network picks
    in s'). `discount` is γ^n, 0 where the n-step window ended an episode. No gradient flows
    through it."""
    with torch.no_grad():
        best = greedy_actions(layout, q_next_online, valid_next, condition_next)
        q_best = q_next_target.gather(-1, best.unsqueeze(-1)).squeeze(-1)  # (B, K)
        return returns + discount * q_best.mean(dim=-1)


def td_loss(q: Tensor, actions: Tensor, target: Tensor, delta: float = 1.0) -> Tensor:
    """Huber loss between each component's Q(s, a_k) and the shared target, averaged over
    components and batch (BDQ's loss with Huber in place of the square)."""
    taken = q.gather(-1, actions.unsqueeze(-1)).squeeze(-1)  # (B, K)
    return F.huber_loss(taken, target.unsqueeze(-1).expand_as(taken), delta=delta)


def floor_loss(q: Tensor, valid: Tensor, real: Tensor, margin: float) -> Tensor:
    """dqn-mask-floor's term (the variant table documents it): over the (state, component)
    rows that have both valid and invalid actions, the mean over the row's invalid actions of
    ``relu(Q(s, a) - max_{valid b} Q(s, b) + margin)``, the max detached; then the mean over
    those rows. Zero exactly when every invalid Q-value is at least `margin` below its row's
    best valid one; 0 when no row qualifies."""
    invalid = real.unsqueeze(0) & ~valid
    rows = valid.any(dim=-1) & invalid.any(dim=-1)  # (B, K)
    if not bool(rows.any()):
        return q.new_zeros(())
    best_valid = q.masked_fill(~valid, float("-inf")).amax(dim=-1, keepdim=True).detach()
    excess = F.relu(q - best_valid + margin).masked_fill(~invalid, 0.0)
    per_row = excess.sum(-1) / invalid.sum(-1).clamp(min=1)
    return per_row[rows].mean()


def validity_loss(layout: PaddedLayout, logits: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """dqn-mask-elim's term: the binary cross-entropy of the validity head's logits (B,
    sum(nvec)) against the stored masks, padded (`padded_valid`, as the step already has them),
    a row with no valid action counted all-valid as everywhere else, averaged over the real
    entries; and the share of those entries the head gets wrong (logit > 0 for valid), for the
    log."""
    real = layout.real.unsqueeze(0).expand(logits.shape[0], -1, -1)
    target = effective_valid(layout, valid, logits.shape[0])
    z = layout.gather(logits, 0.0)[real]
    t = target[real]
    loss = F.binary_cross_entropy_with_logits(z, t.to(z.dtype))
    with torch.no_grad():
        error = ((z > 0) != t).float().mean()
    return loss, error


def behaviour_entropy(layout: PaddedLayout, valid: Tensor | None, epsilon: float) -> Tensor:
    """Mean entropy (nats) over states and components of ε-greedy: in a row of n allowed
    actions the greedy one has 1 - ε + ε/n, each other ε/n (the /update "entropy")."""
    allowed = effective_valid(layout, valid, valid.shape[0] if valid is not None else 1)
    n = allowed.sum(-1).to(torch.float64)
    p_other = epsilon / n
    p_best = 1.0 - epsilon + p_other
    h = -p_best * torch.log(p_best)
    if epsilon > 0:
        h = h - (n - 1) * p_other * torch.log(p_other)
    return h.mean().float() if math.isfinite(float(h.mean())) else h.new_zeros(()).float()
