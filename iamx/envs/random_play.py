"""Masked uniform random play: an independent draw per action component among its valid entries.

Used by `iamx bench env` and by the tests that compare the batched engine with the reference
simulator on random trajectories. A compiled sampler, so that the benchmark measures the game
rather than numpy's overhead on (N, sum(nvec)) arrays.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _seed(seed: int) -> None:
    np.random.seed(seed)


@njit(cache=True)
def _sample(masks: np.ndarray, nvec: np.ndarray, out: np.ndarray) -> None:
    for e in range(masks.shape[0]):
        offset = 0
        for k in range(nvec.shape[0]):
            n = nvec[k]
            valid = 0
            for j in range(n):
                if masks[e, offset + j]:
                    valid += 1
            if valid == 0:
                out[e, k] = np.random.randint(n)  # an all-zero component: any entry
            else:
                pick = np.random.randint(valid)
                for j in range(n):
                    if masks[e, offset + j]:
                        if pick == 0:
                            out[e, k] = j
                            break
                        pick -= 1
            offset += n


class MaskedRandomPolicy:
    """Samples actions (N, 8) int64 uniformly among each component's valid entries."""

    def __init__(self, nvec: np.ndarray, seed: int = 0) -> None:
        self.nvec = np.asarray(nvec, np.int64)
        _seed(seed)

    def __call__(self, masks: np.ndarray) -> np.ndarray:
        """masks: (N, sum(nvec)) bool -> actions (N, 8) int64."""
        out = np.empty((masks.shape[0], self.nvec.shape[0]), np.int64)
        _sample(masks, self.nvec, out)
        return out
