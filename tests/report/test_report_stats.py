"""IQM, quantiles and the stratified bootstrap against direct computations and scipy."""

import math

import numpy as np
import pytest
from scipy import stats as scipy_stats

from iamx.report.stats import (
    iqm,
    iqm_ci,
    linear_quantile,
    mean_std,
    stratified_bootstrap,
)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 7, 8, 16, 33])
def test_iqm_matches_scipy_trim_mean(n):
    x = np.random.default_rng(n).normal(size=n) * 10
    assert iqm(x) == pytest.approx(scipy_stats.trim_mean(x, 0.25), rel=1e-12)


def test_iqm_known_cases_and_axis():
    assert iqm([4, 1, 3, 2]) == 2.5  # trims 1 and 4
    assert iqm([1, 2, 3]) == 2.0  # int(0.75) = 0: nothing trimmed
    assert iqm([0, 0, 1, 2, 3, 4, 100, 100]) == 2.5  # trims two from each end
    m = np.random.default_rng(0).normal(size=(5, 12))
    np.testing.assert_allclose(iqm(m, axis=-1), scipy_stats.trim_mean(m, 0.25, axis=-1))
    np.testing.assert_allclose(iqm(m, axis=0), scipy_stats.trim_mean(m, 0.25, axis=0))
    with pytest.raises(ValueError):
        iqm([])


def test_iqm_with_never_as_infinity():
    assert iqm([1, 2, 3, math.inf]) == 2.5  # the unreached run is trimmed away
    assert iqm([1, 2, math.inf, math.inf]) == math.inf  # it reaches the middle 50%


def test_linear_quantile_matches_numpy_and_handles_inf():
    x = np.sort(np.random.default_rng(1).normal(size=101))
    for q in (0.0, 0.025, 0.3, 0.5, 0.975, 1.0):
        assert linear_quantile(x, q) == pytest.approx(np.quantile(x, q), rel=1e-12, abs=1e-15)
    s = np.array([1.0, 2.0, math.inf, math.inf])
    assert linear_quantile(s, 0.5) == math.inf  # numpy: inf
    assert linear_quantile(s, 0.9) == math.inf  # numpy: nan (inf - inf)
    assert linear_quantile(s, 0.0) == 1.0


def test_mean_std_uses_sample_std():
    values = [10.0, 20.0, 36.0, 45.0]
    mean, std = mean_std(values)
    assert mean == 27.75
    assert std == pytest.approx(np.std(values, ddof=1))
    assert mean_std([3.0]) == (3.0, None)


def test_stratified_bootstrap_equals_direct_loop():
    strata = [[1.0, 2.0, 3.0, 10.0], [5.0, 6.0], [0.0, 7.0, 8.0]]
    reps = 50
    got = stratified_bootstrap(strata, reps=reps, seed=7)
    # Direct computation: the same draws, stratum by stratum, then one IQM per replicate.
    rng = np.random.default_rng(7)
    draws = [np.asarray(s)[rng.integers(0, len(s), size=(reps, len(s)))] for s in strata]
    expected = [
        scipy_stats.trim_mean(np.concatenate([d[i] for d in draws]), 0.25) for i in range(reps)
    ]
    np.testing.assert_allclose(got, expected, rtol=1e-12)


def test_stratified_bootstrap_resamples_within_strata_only():
    # Each stratum's values are constant, so every replicate keeps the strata's weights: the
    # pooled mean is always (3 * 0 + 2 * 10) / 5. Resampling the pool would vary it.
    replicates = stratified_bootstrap([[0.0, 0.0, 0.0], [10.0, 10.0]], np.mean, reps=200)
    np.testing.assert_array_equal(replicates, np.full(200, 4.0))


def test_iqm_ci_is_deterministic_and_contains_the_iqm():
    rng = np.random.default_rng(3)
    strata = [rng.normal(30, 5, size=4), rng.normal(20, 5, size=4), rng.normal(10, 3, size=4)]
    a = iqm_ci(strata)
    b = iqm_ci(strata)
    assert a == b
    assert a.point == pytest.approx(scipy_stats.trim_mean(np.concatenate(strata), 0.25))
    assert a.low <= a.point <= a.high
    assert a.low < a.high
    assert a.n == 12
    assert iqm_ci(strata, seed=1) != a  # the seed is what fixes the draws
    # Percentile interval of the replicates, computed directly.
    replicates = stratified_bootstrap(strata)
    assert a.low == pytest.approx(np.percentile(replicates, 2.5))
    assert a.high == pytest.approx(np.percentile(replicates, 97.5))


def test_iqm_ci_of_constant_runs_is_a_point():
    ci = iqm_ci([[2.0, 2.0], [2.0]])
    assert (ci.point, ci.low, ci.high) == (2.0, 2.0, 2.0)
    with pytest.raises(ValueError):
        iqm_ci([[], []])
    with pytest.raises(ValueError):
        iqm_ci([[1.0]], confidence=1.5)
