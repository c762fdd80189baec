"""Aggregate statistics of the report: mean ± std over seeds, IQM, stratified bootstrap CIs.

The aggregate over maps follows Agarwal et al. 2021, "Deep RL at the edge of the statistical
precipice" (the `rliable` library): the interquartile mean (IQM, the mean of the middle 50% of all
runs pooled over tasks) with a 95% percentile confidence interval from a *stratified* bootstrap,
which resamples runs with replacement within each task (here: map), so every bootstrap sample has
each map's number of runs and the maps' weights never change. Implemented with numpy only, because
scipy is a development dependency of iamx, not a runtime one; the tests compare with scipy.

Values may be +inf ("never reached", for t_solve / t_first aggregates): the IQM is then +inf when
an unreached run falls in the middle 50%, and the CI bounds are computed by a linear quantile that
returns +inf rather than NaN next to an infinite sample (numpy's gives NaN for inf - inf).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

IQM_CUT = 0.25
"""Fraction trimmed from each end for the IQM (as `scipy.stats.trim_mean(x, 0.25)`)."""

BOOTSTRAP_REPS = 2000
"""Bootstrap resamples. rliable's default is 50,000; 2,000 keeps a report of a 100-run grid fast
while the 2.5% / 97.5% percentiles move by well under the reported precision between seeds."""

BOOTSTRAP_SEED = 0
"""RNG seed of the bootstrap, fixed so that a report is a deterministic function of its logs."""


def mean_std(values: Sequence[float], ddof: int = 1) -> tuple[float, float | None]:
    """Mean and standard deviation (ddof=1: sample std, Bessel-corrected) of `values`.

    The std is None when it is undefined (fewer than ddof + 1 values). Raises ValueError for an
    empty sequence.
    """
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        raise ValueError("mean_std of an empty sequence")
    std = float(np.std(a, ddof=ddof)) if a.size > ddof else None
    return float(np.mean(a)), std


def iqm(x: ArrayLike, axis: int = -1) -> np.ndarray | float:
    """Interquartile mean along `axis`: the mean after trimming 25% of values from each end.

    Trims int(0.25 * n) values from each end, exactly as `scipy.stats.trim_mean(x, 0.25)` (and
    rliable); for n < 4 nothing is trimmed, so it is the plain mean. Returns a float for 1-D input.
    """
    a = np.sort(np.asarray(x, dtype=np.float64), axis=axis)
    n = a.shape[axis]
    if n == 0:
        raise ValueError("iqm of an empty sample")
    cut = int(IQM_CUT * n)
    middle = np.take(a, np.arange(cut, n - cut), axis=axis)
    result = np.mean(middle, axis=axis)
    return float(result) if np.ndim(result) == 0 else result


def linear_quantile(sorted_values: np.ndarray, q: float) -> float:
    """The q-quantile of ascending `sorted_values` by linear interpolation (numpy's default).

    Unlike `np.quantile`, safe with +inf samples: between a finite and an infinite order
    statistic it gives +inf, between two infinite ones +inf (numpy gives NaN there).
    """
    n = len(sorted_values)
    if n == 0:
        raise ValueError("quantile of an empty sample")
    h = (n - 1) * q
    lo = math.floor(h)
    hi = min(lo + 1, n - 1)
    frac = h - lo
    a, b = float(sorted_values[lo]), float(sorted_values[hi])
    if frac == 0.0 or a == b:
        return a
    return a + (b - a) * frac


def stratified_bootstrap(
    strata: Sequence[ArrayLike],
    statistic: Callable[..., np.ndarray | float] = iqm,
    *,
    reps: int = BOOTSTRAP_REPS,
    seed: int = BOOTSTRAP_SEED,
) -> np.ndarray:
    """`reps` bootstrap replicates of `statistic` over runs pooled across strata, shape (reps,).

    Each replicate draws, for every stratum in the given order, as many runs as it has, with
    replacement from that stratum only, pools the draws of all strata and applies `statistic`
    (called as statistic(samples, axis=-1) on a (reps, n_total) array). Empty strata are ignored.
    Deterministic for a given `seed` and stratum order.
    """
    rng = np.random.default_rng(seed)
    parts = []
    for stratum in strata:
        values = np.asarray(stratum, dtype=np.float64).ravel()
        if values.size:
            parts.append(values[rng.integers(0, values.size, size=(reps, values.size))])
    if not parts:
        raise ValueError("stratified_bootstrap needs at least one non-empty stratum")
    return np.asarray(statistic(np.concatenate(parts, axis=1), axis=-1), dtype=np.float64)


@dataclass(frozen=True)
class Interval:
    """A point estimate with a confidence interval.

    Attributes:
        point: the statistic on the observed runs.
        low, high: the percentile bootstrap interval's bounds.
        n: the number of runs pooled over all strata.
    """

    point: float
    low: float
    high: float
    n: int


def iqm_ci(
    strata: Sequence[ArrayLike],
    *,
    confidence: float = 0.95,
    reps: int = BOOTSTRAP_REPS,
    seed: int = BOOTSTRAP_SEED,
) -> Interval:
    """IQM of all runs pooled over `strata` with its stratified-bootstrap percentile interval."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"expected a confidence in (0, 1), got {confidence!r}")
    pooled = np.concatenate([np.asarray(s, dtype=np.float64).ravel() for s in strata] or [[]])
    if pooled.size == 0:
        raise ValueError("iqm_ci needs at least one run")
    replicates = np.sort(stratified_bootstrap(strata, iqm, reps=reps, seed=seed))
    alpha = 1.0 - confidence
    return Interval(
        point=float(iqm(pooled)),
        low=linear_quantile(replicates, alpha / 2),
        high=linear_quantile(replicates, 1.0 - alpha / 2),
        n=int(pooled.size),
    )
