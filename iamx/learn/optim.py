"""The one optimiser every iamx learner uses: Adam, stepped by torch's multi-tensor loop.

On CPU torch's Adam defaults to its per-tensor loop (``foreach`` is picked by default only when
every parameter is on CUDA). The multi-tensor loop does the same arithmetic on the same values
in the same order, so a run's weights are bit-identical either way
(``tests/learn/test_optim.py`` trains a run both ways); it makes 3 to 6 kernel calls a step
instead of that many per parameter tensor, ~3x less optimiser time on this machine's CPU.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import torch

__all__ = ["adam", "load_adam_state"]


def adam(params: Iterable[torch.nn.Parameter], lr: float, eps: float = 1e-8) -> torch.optim.Adam:
    """Adam at ``lr`` and ``eps`` (torch's other defaults), multi-tensor step."""
    return torch.optim.Adam(params, lr=lr, eps=eps, foreach=True)


def load_adam_state(opt: torch.optim.Optimizer, state: dict[str, Any]) -> None:
    """Load a checkpointed state into `opt`, keeping its multi-tensor step: torch restores
    every saved group setting, ``foreach`` included, and checkpoints from before this module
    saved ``foreach=False`` (the same numbers either way, so only the speed would differ)."""
    opt.load_state_dict(state)
    for group in opt.param_groups:
        group["foreach"] = True
