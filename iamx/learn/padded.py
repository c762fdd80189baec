"""The rollout's hot path: sample all 8 components at once from padded logits.

`MaskedMultiCategorical` (distributions.py) is the readable, fully-featured distribution and the
reference this module is tested against. It handles each component separately, which at batch
size 1 (the study's single game) costs ~40 small torch calls per step. Here the K components are
gathered into one (B, K, max n_k) tensor, padded with -inf, so a step costs a handful of calls:
one log-softmax, one Gumbel-max draw, one gather.

Same distribution as `MaskedMultiCategorical` for the forms it supports (the tests check the
log-probabilities and the sampling frequencies), but a different random stream: Gumbel-max
instead of `torch.multinomial`, so a seed gives other trajectories than the reference path would.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from iamx.learn.distributions import PAPER_INVALID_SCALE, MaskForm

LOG_PAPER_SCALE = math.log(PAPER_INVALID_SCALE)


class PaddedLayout:
    """Index arrays that gather the flat (B, sum(nvec)) layout into (B, K, max n_k).

    `components` restricts the layout to some of the K components (in that order), for
    :func:`grouped_layouts`; by default it covers all of them.
    """

    def __init__(
        self,
        nvec: Sequence[int] | np.ndarray,
        device: torch.device | str = "cpu",
        components: Sequence[int] | None = None,
    ):
        full = tuple(int(n) for n in nvec)
        comps = tuple(range(len(full))) if components is None else tuple(components)
        starts = np.concatenate([[0], np.cumsum(full)[:-1]]).astype(np.int64)
        self.components = comps
        self.nvec = tuple(full[k] for k in comps)
        total, width = sum(full), max(self.nvec)
        index = np.full((len(comps), width), total, np.int64)  # `total` = the pad column
        for row, k in enumerate(comps):
            index[row, : full[k]] = np.arange(starts[k], starts[k] + full[k])
        self.index = torch.as_tensor(index, device=device)
        self.real = self.index < total  # (K, W) True on real entries
        self.total = total
        # Consecutive components of one size need no padding: the block is a view.
        first = int(starts[comps[0]])
        dense = bool(self.real.all()) and np.array_equal(
            index.ravel(), np.arange(first, first + index.size)
        )
        self._span = (first, first + index.size) if dense else None
        self._flat_index = self.index.ravel()

    def gather(self, flat: Tensor, pad: float | bool) -> Tensor:
        """(B, total) -> (B, K, W), padding entries set to `pad`."""
        shape = (flat.shape[0], *self.index.shape)
        if self._span is not None:
            return flat[:, self._span[0] : self._span[1]].view(shape)
        pad_col = torch.full((flat.shape[0], 1), pad, dtype=flat.dtype, device=flat.device)
        # index_select rather than advanced indexing: ~1.5x faster forwards on the CPU
        return torch.cat([flat, pad_col], dim=1).index_select(1, self._flat_index).view(shape)


def grouped_layouts(
    nvec: Sequence[int] | np.ndarray, device: torch.device | str = "cpu"
) -> tuple[list[PaddedLayout], Tensor]:
    """Layouts over groups of similar-sized components, and the order that puts their
    concatenated (K, B) rows back in component order.

    One padded block costs K * max n_k entries per row: 800 for 10x10's 178 real ones (the
    source cell's 100 pads every small component to 100) and 4,608 for 24x24's 654. Grouping
    components within a factor 2 of the group's largest (10x10: [100], [49], the six of 4-7)
    keeps the padding small. Worth it in the update's minibatches, where elementwise work
    dominates; at the rollout's batch of 1 the extra calls cost more than they save.
    """
    sizes = [int(n) for n in nvec]
    groups: list[list[int]] = []
    for k in sorted(range(len(sizes)), key=lambda k: -sizes[k]):
        if groups and 2 * sizes[k] > sizes[groups[-1][0]]:
            groups[-1].append(k)
        else:
            groups.append([k])
    layouts = [PaddedLayout(sizes, device, sorted(g)) for g in groups]
    flat = [k for layout in layouts for k in layout.components]
    order = torch.as_tensor(np.argsort(flat), device=device)
    return layouts, order


def padded_log_probs(
    layout: PaddedLayout, logits: Tensor, mask: Tensor | None, form: MaskForm | str
) -> tuple[Tensor, Tensor]:
    """Log-probabilities (B, K, W) of π (mask None) or π^ϖ, and empty rows (K, B) bool.

    `mask` is (B, total), bool or 0/1 float (the update passes float, converted once).
    Empty rows follow `EmptyRowPolicy.FORM`: LOGIT -> uniform over the row's real entries;
    ACTION_PAPER and ACTION -> the unmasked π_k.

    Unmasked and paper-form log-probs are finite everywhere (pads at the dtype's minimum, so
    their probability is exactly 0), which lets `padded_entropy` multiply by its support
    where a `torch.where` on bool tensors would cost ~30x more on the CPU.
    """
    form = MaskForm(form)
    finite = mask is None or form is MaskForm.ACTION_PAPER
    x = layout.gather(logits, torch.finfo(logits.dtype).min if finite else float("-inf"))
    if mask is None:
        empty = torch.zeros(
            len(layout.nvec), logits.shape[0], dtype=torch.bool, device=logits.device
        )
        return torch.log_softmax(x, dim=-1), empty
    if form is MaskForm.ACTION_PAPER:
        # invalid entries x 1e-38 then renormalise == add log(1e-38) to their logits
        mf = layout.gather(mask.to(x.dtype), 0.0)
        empty = mf.amax(dim=-1) == 0  # (B, K)
        return torch.log_softmax(x + (1.0 - mf) * LOG_PAPER_SCALE, dim=-1), empty.T
    m = layout.gather(mask if mask.dtype == torch.bool else mask > 0, False)
    empty = m.view(torch.uint8).amax(dim=-1) == 0  # (B, K); ~4x faster than ~any() on the CPU
    if form is MaskForm.LOGIT:
        x = torch.where(m | ~layout.real, x, torch.finfo(x.dtype).min)
    else:  # ACTION: exact zeros, and an empty row takes the unmasked π_k
        x = torch.where(m | empty[..., None], x, float("-inf"))
    return torch.log_softmax(x, dim=-1), empty.T


def gumbel_sample(log_p: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """One draw per (B, K) row of log-probabilities (B, K, W) -> (B, K) int64 (Gumbel-max)."""
    u = torch.rand(log_p.shape, generator=generator, device=log_p.device, dtype=log_p.dtype)
    # -log(-log u) with u in (0, 1); clamp keeps u == 0 from giving inf
    gumbel = -torch.log(-torch.log(u.clamp_min(torch.finfo(u.dtype).tiny)))
    return torch.argmax(log_p + gumbel, dim=-1)


def take(log_p: Tensor, actions: Tensor) -> Tensor:
    """Per-component log-probability of actions (B, K) -> (K, B)."""
    return log_p.gather(2, actions[..., None]).squeeze(2).T


def padded_entropy(
    layout: PaddedLayout, log_p: Tensor, mask: Tensor | None, form: MaskForm | str
) -> Tensor:
    """Per-component entropy (K, B) of padded log-probabilities from `padded_log_probs` (same
    mask and form), over the entries that count: every real entry unmasked; the valid entries
    masked (on an empty row: none in the paper form, as the study's `where(mask, p log p, 0)`;
    the row's whole distribution otherwise)."""
    form = MaskForm(form)
    if mask is None or form is MaskForm.ACTION_PAPER:
        # log_p is finite here, so zeroing it off the 0/1 support is a product, not a where.
        # Zeroed first, then exp: exp of the invalid entries' ~-87.5 (log 1e-38) underflows,
        # and exp's underflowing inputs take a scalar path ~300x slower on the CPU.
        if mask is None:
            support = layout.real.to(log_p.dtype)
        else:
            support = layout.gather(mask.to(log_p.dtype), 0.0)
        safe = log_p * support
        return -(safe.exp() * safe).sum(-1).T
    m = layout.gather(mask if mask.dtype == torch.bool else mask > 0, False)
    support = (m | ~m.any(-1, keepdim=True)) & layout.real
    # double where: 0 * (-inf) would be NaN forwards and backwards
    safe = torch.where(support, log_p, 0.0)
    return -(safe.exp() * safe * support).sum(-1).T
