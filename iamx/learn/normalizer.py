"""Running observation normalisation of the study, as in gym/baselines' RunningMeanStd.

Statistics are per element of the observation (e.g. (H, W, 27)) in float64, initialised to mean 0,
var 1, count 1e-4 (the pseudo-count keeps the first normalisation finite). Each update combines
the running moments with the batch's by the parallel-variance formula (Chan et al.), which is
exact, so a batch update equals the same observations fed one at a time (up to rounding).

The study updates with every observation the environment returns (each step's, the terminal one
included, and each reset's, during MR evaluation too) *before* normalising it::

    normalizer.update(obs)          # or: x = normalizer(obs), which does both
    x = normalizer.normalize(obs)   # clip((obs − mean) / sqrt(var + 1e-8), ±10), float32

The rollout's two per-step calls, the update with one observation and the normalisation of an
image batch into the networks' (B, C, H, W) layout, run as compiled loops (`_update_one`,
`_normalize_channels_first`): the same float64 operations in the same order as the numpy
expressions, element by element, so the same bits (tested), at a fifth of their cost for one
10x10 game (numpy's per-call overhead dominated it).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from numba import njit

__all__ = ["ObsNormalizer"]


class ObsNormalizer:
    """Per-element running mean/variance with clipping (see the module docstring).

    Args:
        shape: shape of one observation, e.g. ``(H, W, 27)`` (the study normalises before moving
            the plane axis to the front).
        count_init: initial pseudo-count (the study: 1e-4), with mean 0 and var 1.
        clip: clip range of the normalised values (the study: 10).
        var_eps: added to the variance under the square root (the study: 1e-8).
    """

    def __init__(
        self,
        shape: tuple[int, ...],
        *,
        count_init: float = 1e-4,
        clip: float = 10.0,
        var_eps: float = 1e-8,
    ) -> None:
        self.shape = tuple(int(s) for s in shape)
        if not (count_init > 0 and math.isfinite(count_init)):
            raise ValueError(f"expected a positive finite count_init, actual {count_init!r}")
        self.clip = float(clip)
        self.var_eps = float(var_eps)
        self.mean = np.zeros(self.shape, dtype=np.float64)
        self.var = np.ones(self.shape, dtype=np.float64)
        self.count = float(count_init)

    def _as_batch(self, x: np.ndarray | torch.Tensor) -> np.ndarray:
        if isinstance(x, torch.Tensor):
            x = x.detach().cpu().numpy()
        x = np.asarray(x, dtype=np.float64)
        if x.shape == self.shape:
            return x[None]
        if x.ndim == len(self.shape) + 1 and x.shape[1:] == self.shape:
            return x
        dims = ", ".join(map(str, self.shape))
        raise ValueError(
            f"expected one observation {self.shape} or a batch (B, {dims}), actual {x.shape}"
        )

    def update(self, x: np.ndarray | torch.Tensor) -> None:
        """Fold one observation ``shape`` or a batch ``(B, *shape)`` into the statistics."""
        batch = self._as_batch(x)
        batch_count = batch.shape[0]
        if batch_count == 0:
            return
        total = self.count + batch_count
        if batch_count == 1:
            # The study's single game, every step: a batch of one has mean x and variance 0
            # exactly, so skipping the reductions gives the same bits; compiled, as it runs
            # at every step.
            mean, var = _update_one(
                batch[0].ravel(), self.mean.ravel(), self.var.ravel(), self.count, total
            )
            self.mean, self.var = mean.reshape(self.shape), var.reshape(self.shape)
        else:
            batch_mean = batch.mean(axis=0)
            batch_var = batch.var(axis=0)
            delta = batch_mean - self.mean
            m2 = (
                self.var * self.count
                + batch_var * batch_count
                + np.square(delta) * self.count * batch_count / total
            )
            self.mean = self.mean + delta * batch_count / total
            self.var = m2 / total
        self.count = total

    def normalize(self, x: np.ndarray | torch.Tensor) -> np.ndarray:
        """clip((x − mean) / sqrt(var + var_eps), ±clip) as float32, same shape as ``x``.

        Computed in float64 (like the study's numpy code), then cast for the network.
        """
        batch = self._as_batch(x)
        out = np.clip((batch - self.mean) / np.sqrt(self.var + self.var_eps), -self.clip, self.clip)
        out = out.astype(np.float32)
        return out[0] if np.shape(x) == self.shape else out

    def normalize_channels_first(self, x: np.ndarray) -> np.ndarray:
        """`normalize` of a batch of images (B, H, W, C) into the networks' layout (B, C, H, W),
        C-contiguous float32: the same values as ``np.moveaxis(normalize(x), -1, 1)``."""
        batch = np.asarray(x)
        if batch.ndim != 4 or batch.shape[1:] != self.shape:
            raise ValueError(f"expected a batch of images (B, {self.shape}), actual {batch.shape}")
        return _normalize_channels_first(batch, self.mean, self.var, self.var_eps, self.clip)

    def __call__(self, x: np.ndarray | torch.Tensor) -> np.ndarray:
        """Update with ``x``, then normalise it (the study's order)."""
        self.update(x)
        return self.normalize(x)

    def state_dict(self) -> dict[str, Any]:
        """Plain data for checkpoints: float64 tensors and Python numbers only, so that
        ``torch.load(..., weights_only=True)`` can read it back."""
        return {
            "mean": torch.from_numpy(self.mean.copy()),
            "var": torch.from_numpy(self.var.copy()),
            "count": float(self.count),
            "shape": list(self.shape),
            "clip": self.clip,
            "var_eps": self.var_eps,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore from :meth:`state_dict`; the observation shape must match."""
        shape = tuple(int(s) for s in state["shape"])
        if shape != self.shape:
            raise ValueError(
                f"expected normaliser state for observations {self.shape}, actual {shape} "
                "(a checkpoint from another map?)"
            )
        self.mean = _to_numpy(state["mean"], self.shape)
        self.var = _to_numpy(state["var"], self.shape)
        self.count = float(state["count"])
        self.clip = float(state["clip"])
        self.var_eps = float(state["var_eps"])


def _to_numpy(x: torch.Tensor | np.ndarray | list[Any], shape: tuple[int, ...]) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    arr = np.array(x, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"expected a saved statistic of shape {shape}, actual {arr.shape}")
    return arr


@njit(cache=True)
def _update_one(
    x: np.ndarray, mean: np.ndarray, var: np.ndarray, count: float, total: float
) -> tuple[np.ndarray, np.ndarray]:
    """New (mean, var), flat, after one observation `x` (flat): `ObsNormalizer.update`'s
    float64 operations for a batch of one, in its order (delta = x - mean; m2 = var * count +
    delta² * count * 1 / total; mean + delta * 1 / total; m2 / total)."""
    new_mean = np.empty_like(mean)
    new_var = np.empty_like(var)
    for i in range(x.size):
        delta = np.float64(x[i]) - mean[i]
        m2 = var[i] * count + delta * delta * count * 1.0 / total
        new_mean[i] = mean[i] + delta * 1.0 / total
        new_var[i] = m2 / total
    return new_mean, new_var


@njit(cache=True)
def _normalize_channels_first(
    x: np.ndarray, mean: np.ndarray, var: np.ndarray, var_eps: float, clip: float
) -> np.ndarray:
    """clip((x - mean) / sqrt(var + var_eps), ±clip) of images x (B, H, W, C), as float32 in
    (B, C, H, W): `ObsNormalizer.normalize`'s operations element by element."""
    b, h, w, c = x.shape
    # once per call, not per observation: a square root is correctly rounded, so these are the
    # bits normalize divides by, and a replay minibatch of 64 normalises ~2.8x faster
    std = np.sqrt(var + var_eps)
    out = np.empty((b, c, h, w), np.float32)
    for n in range(b):
        for i in range(h):
            for j in range(w):
                for k in range(c):
                    v = (np.float64(x[n, i, j, k]) - mean[i, j, k]) / std[i, j, k]
                    out[n, k, i, j] = min(max(v, -clip), clip)
    return out
