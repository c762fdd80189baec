"""Curve smoothing and averaging over seeds against direct computations."""

import numpy as np
import pytest

from iamx.report.plots import Series, mean_std_over_seeds, moving_average, on_grid


def test_moving_average_is_a_trailing_window():
    x = np.random.default_rng(0).normal(size=25)
    expected = [x[max(0, i - 9) : i + 1].mean() for i in range(25)]
    np.testing.assert_allclose(moving_average(x, 10), expected, rtol=1e-12)
    with pytest.raises(ValueError):
        moving_average(x, 0)


def test_on_grid_never_extrapolates_and_collapses_equal_steps():
    # Two MR episodes at step 100 and two at 200: the curve takes the smoothed value after the
    # last episode of each step.
    series = Series(np.array([100, 100, 200, 200]), np.array([0.0, 2.0, 4.0, 6.0]))
    grid = np.array([50.0, 100.0, 150.0, 200.0, 250.0])
    got = on_grid(series, grid, window=2)
    assert np.isnan(got[0]) and np.isnan(got[-1])
    np.testing.assert_allclose(got[1:4], [1.0, 3.0, 5.0])  # MA(2) at idx 1 = 1, idx 3 = 5
    assert np.isnan(on_grid(Series(np.array([], np.int64), np.array([])), grid, 1)).all()


def test_mean_std_over_seeds_ignores_missing_seeds():
    curves = np.array([[1.0, 2.0, np.nan], [3.0, np.nan, np.nan], [5.0, 4.0, np.nan]])
    mean, std = mean_std_over_seeds(curves)
    np.testing.assert_allclose(mean[:2], [3.0, 3.0])
    assert np.isnan(mean[2])
    np.testing.assert_allclose(std[:2], [np.std([1, 3, 5], ddof=1), np.std([2, 4], ddof=1)])
    one = mean_std_over_seeds(np.array([[1.0, 2.0]]))
    np.testing.assert_array_equal(one[1], [0.0, 0.0])  # one seed: no shading
