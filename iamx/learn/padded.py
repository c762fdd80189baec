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
    """Index arrays that gather the flat (B, sum(nvec)) layout into (B, K, max n_k)."""

    def __init__(self, nvec: Sequence[int] | np.ndarray, device: torch.device | str = "cpu"):
        self.nvec = tuple(int(n) for n in nvec)
        total, width = sum(self.nvec), max(self.nvec)
        index = np.full((len(self.nvec), width), total, np.int64)  # `total` = the pad column
        start = 0
        for k, n in enumerate(self.nvec):
            index[k, :n] = np.arange(start, start + n)
            start += n
        self.index = torch.as_tensor(index, device=device)
        self.real = self.index < total  # (K, W) True on real entries
        self.total = total

    def gather(self, flat: Tensor, pad: float | bool) -> Tensor:
        """(B, total) -> (B, K, W), padding entries set to `pad`."""
        pad_col = torch.full((flat.shape[0], 1), pad, dtype=flat.dtype, device=flat.device)
        return torch.cat([flat, pad_col], dim=1)[:, self.index]


def padded_log_probs(
    layout: PaddedLayout, logits: Tensor, mask: Tensor | None, form: MaskForm | str
) -> tuple[Tensor, Tensor]:
    """Log-probabilities (B, K, W) of π (mask None) or π^ϖ, and empty rows (K, B) bool.

    Empty rows follow `EmptyRowPolicy.FORM`: LOGIT -> uniform over the row's real entries;
    ACTION_PAPER and ACTION -> the unmasked π_k.
    """
    x = layout.gather(logits, float("-inf"))
    if mask is None:
        empty = torch.zeros(
            len(layout.nvec), logits.shape[0], dtype=torch.bool, device=logits.device
        )
        return torch.log_softmax(x, dim=-1), empty
    m = layout.gather(mask, False)
    empty = ~m.any(dim=-1)  # (B, K)
    form = MaskForm(form)
    if form is MaskForm.ACTION_PAPER:
        # invalid entries x 1e-38 then renormalise == add log(1e-38) to their logits
        x = x + torch.where(m, 0.0, LOG_PAPER_SCALE)
    elif form is MaskForm.LOGIT:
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
    """Per-component entropy (K, B) of padded log-probabilities, over the entries that count:
    every real entry unmasked; the valid entries masked (on an empty row: none in the paper
    form, as the study's `where(mask, p log p, 0)`; the row's whole distribution otherwise)."""
    if mask is None:
        support = layout.real.expand_as(log_p)
    else:
        m = layout.gather(mask, False)
        support = m if MaskForm(form) is MaskForm.ACTION_PAPER else m | ~m.any(-1, keepdim=True)
        support = support & layout.real
    # double where: 0 * (-inf) would be NaN forwards and backwards
    safe = torch.where(support, log_p, 0.0)
    return -(safe.exp() * safe * support).sum(-1).T
