"""Generalised advantage estimation over a (T, N) rollout, vectorised over the N environments.

Done convention (the study's): ``dones[t, i]`` is True when the transition taken at step t in
environment i ended its episode, so ``rewards[t]`` is the last reward of that episode and the value
at t + 1 (the next episode's first state, after the auto-reset) is not bootstrapped through::

    step t:     obs[t] -- action[t] --> reward[t], done[t]
    δ_t = r_t + γ·V_{t+1}·(1 − d_t) − V_t,        A_t = δ_t + γλ·(1 − d_t)·A_{t+1}

with V_T = ``last_value`` (the value of the observation after the last step), used only where the
rollout was cut mid-episode (``dones[T-1]`` False): "bootstrap only at a rollout cut".

The study treats the 200-step time limit as terminal: pass ``dones = terminated | truncated``.
(A principled alternative, not the paper's, is to pass ``dones = terminated | truncated`` and add
γ·V(final observation) to the reward of each truncated step before calling this.)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

__all__ = ["GAEResult", "compute_gae"]


@dataclass(frozen=True)
class GAEResult:
    """Output of :func:`compute_gae`."""

    advantages: Tensor
    """(T, N) GAE(γ, λ) advantages (not normalised)."""
    returns: Tensor
    """(T, N) value targets: advantages + values (as in the study)."""


def compute_gae(
    rewards: Tensor,
    values: Tensor,
    dones: Tensor,
    last_value: Tensor,
    gamma: float,
    gae_lambda: float,
) -> GAEResult:
    """GAE over a rollout (see the module docstring for the done convention).

    Args:
        rewards: (T, N) float, the training rewards (after any penalty).
        values: (T, N) float, V(obs[t]) recorded during the rollout.
        dones: (T, N) bool or 0/1 float, episode ended by the transition at step t.
        last_value: (N,) float, V(observation after step T − 1).
        gamma: discount γ (the study: 0.99). gae_lambda: λ (the study: 0.97).

    Returns:
        :class:`GAEResult` with (T, N) advantages and returns, in the dtype of ``values``.
    """
    if rewards.ndim != 2:
        raise ValueError(f"expected rewards (T, N), actual shape {tuple(rewards.shape)}")
    shape = tuple(rewards.shape)
    for label, x in (("values", values), ("dones", dones)):
        if tuple(x.shape) != shape:
            raise ValueError(
                f"expected {label} of shape {shape} like rewards, actual {tuple(x.shape)}"
            )
    if tuple(last_value.shape) != (shape[1],):
        raise ValueError(
            f"expected last_value (N,) = ({shape[1]},), actual {tuple(last_value.shape)}"
        )
    values = values.detach()
    dtype = values.dtype
    rewards = rewards.to(dtype)
    not_done = 1.0 - dones.to(dtype)
    next_values = torch.cat([values[1:], last_value.detach().to(dtype)[None]], dim=0)
    deltas = rewards + gamma * next_values * not_done - values
    advantages = torch.empty_like(values)
    running = torch.zeros_like(last_value, dtype=dtype)
    # The recursion is sequential in t but vectorised over the N environments.
    for t in range(shape[0] - 1, -1, -1):
        running = deltas[t] + gamma * gae_lambda * not_done[t] * running
        advantages[t] = running
    return GAEResult(advantages=advantages, returns=advantages + values)
