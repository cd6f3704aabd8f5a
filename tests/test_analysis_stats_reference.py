"""The statistics toolkit against values computed by hand: the power-law fit, the SEM, log slopes."""

import math

import numpy as np
import pytest

from pipeline.analysis.stats import fit_power_law, local_log_slope, mean_sem, slope_window
from pipeline.errors import AnalysisError

#: ln x = 0, 1, 2 and ln y = 0, 1, 3 (not on a line)
X = np.exp([0.0, 1.0, 2.0])
Y = np.exp([0.0, 1.0, 3.0])


def test_power_law_fit_by_hand():
    """Least squares of ln y = a + b ln x through (0, 0), (1, 1), (2, 3).

    Deviations from the means (1, 4/3): ln x (-1, 0, 1), ln y (-4/3, -1/3, 5/3);
    ``b = S_xy / S_xx = 3 / 2``, ``a = 4/3 - 3/2 = -1/6``; residuals (1/6, -1/3, 1/6),
    sum of squares 1/6, one degree of freedom. ``(A^T A)^-1 = [[5, -3], [-3, 3]] / 6``.

    * No errors: the covariance is scaled by chi2/dof = 1/6: ``err b = sqrt(3/6 / 6) = 1/sqrt(12)``,
      ``err a = sqrt(5/6 / 6) = sqrt(5)/6``, amplitude ``e^(-1/6)`` with error ``e^(-1/6) sqrt(5)/6``.
    * Relative errors 0.1 (weights 100): chi2/dof = 100/6 > 1 scales the covariance ``/100`` back:
      the same errors.
    * Relative errors 1 (weights 1): chi2/dof = 1/6 < 1 is not used to shrink them: ``err b = sqrt(1/2)``.
    """
    fit = fit_power_law(X, Y)
    assert fit.exponent.value == pytest.approx(1.5, rel=1e-12)
    assert fit.amplitude.value == pytest.approx(math.exp(-1 / 6), rel=1e-12)
    assert fit.chi2_reduced == pytest.approx(1 / 6, rel=1e-12) and fit.n_points == 3
    assert fit.exponent.error == pytest.approx(1 / math.sqrt(12), rel=1e-12)
    assert fit.amplitude.error == pytest.approx(math.exp(-1 / 6) * math.sqrt(5) / 6, rel=1e-12)
    tight = fit_power_law(X, Y, 0.1 * Y)
    assert tight.exponent.value == pytest.approx(1.5, rel=1e-12)
    assert tight.chi2_reduced == pytest.approx(100 / 6, rel=1e-12)
    assert tight.exponent.error == pytest.approx(1 / math.sqrt(12), rel=1e-12)
    loose = fit_power_law(X, Y, Y)
    assert loose.chi2_reduced == pytest.approx(1 / 6, rel=1e-12)
    assert loose.exponent.error == pytest.approx(math.sqrt(0.5), rel=1e-12)
    assert loose.amplitude.error == pytest.approx(math.exp(-1 / 6) * math.sqrt(5 / 6), rel=1e-12)


def test_power_law_window_is_closed_and_bad_points_are_dropped():
    x = np.r_[X, 0.0, -1.0, 5.0, 9.0]
    y = np.r_[Y, 1.0, 1.0, 0.0, np.nan]  # x <= 0, y <= 0 and non-finite points do not count
    fit = fit_power_law(x, y, window=(X[0], X[-1]))  # both ends included
    assert fit.n_points == 3 and fit.exponent.value == pytest.approx(1.5, rel=1e-12)
    assert fit.window == (X[0], X[-1])
    with pytest.raises(AnalysisError, match="at least 3 positive points in the window"):
        fit_power_law(x, y, window=(X[0] * 1.0001, X[-1]))


def test_mean_sem_with_two_packings_and_none():
    """Two packings (1, 2) and (3, 5): means (2, 3.5), sd (sqrt 2, sqrt 4.5), SEM = sd / sqrt 2 = (1, 1.5)."""
    values = np.array([[1.0, 2.0], [3.0, 5.0], [np.nan, np.nan]])
    mean, sem = mean_sem(values, np.array([0, 1]))
    np.testing.assert_allclose(mean, [2.0, 3.5], rtol=1e-14)
    np.testing.assert_allclose(sem, [1.0, 1.5], rtol=1e-14)
    mean, sem = mean_sem(values, np.array([0, 1, 2]))  # an all-NaN packing changes nothing
    np.testing.assert_allclose(sem, [1.0, 1.5], rtol=1e-14)
    mean, sem = mean_sem(values, np.array([], dtype=int))
    assert mean.shape == sem.shape == (2,) and np.isnan(mean).all() and np.isnan(sem).all()


def test_local_log_slope_and_slope_window_by_hand():
    """A kink from y = x^2 (x < 10) to x^0.5: the band [0.3, 0.7] starts where the slope crosses 0.7.

    On the grid x = 10^(k/4), centred differences give 2 below the kink, 1/2
    above, and (2/4 + 0.5/4) / (2/4) = 1.25 at x = 10 (one step each side).
    The slope falls from 1.25 (x = 10) to 0.5 (x = 10^1.25): it crosses 0.7 at
    log10 x = 1 + 0.25 (1.25 - 0.7) / (1.25 - 0.5) = 1.1833...; the band runs
    to the last point, x = 10^3.
    """
    lx = np.arange(0, 13) / 4
    x = 10**lx
    y = np.where(x < 10, x**2, 10 ** 1.5 * x**0.5)
    slope = local_log_slope(y, x)
    np.testing.assert_allclose(slope[1:4], 2.0, rtol=1e-12)
    assert slope[4] == pytest.approx(1.25, rel=1e-12)
    np.testing.assert_allclose(slope[5:-1], 0.5, rtol=1e-12)
    lo, hi, decades = slope_window(x, y, (0.3, 0.7))
    assert math.log10(lo) == pytest.approx(1 + 0.25 * 0.55 / 0.75, rel=1e-12)
    assert hi == pytest.approx(1e3, rel=1e-12)
    assert decades == pytest.approx(3 - math.log10(lo), rel=1e-12)
    assert slope_window(x, y, (3.0, 4.0)) == (pytest.approx(np.nan, nan_ok=True),) * 2 + (0.0,)
    nan3 = slope_window(x[:2], y[:2], (0.3, 0.7))
    assert all(math.isnan(v) for v in nan3)
    # non-positive values give NaN slopes next to them, not warnings
    s = local_log_slope(np.array([1.0, 0.0, 4.0, 8.0]), np.array([1.0, 2.0, 4.0, 8.0]))
    assert np.isnan(s[:3]).all() and s[3] == pytest.approx(1.0)


def test_slope_window_picks_the_longest_run_and_interpolates_both_edges():
    """Segment slopes 0 x4, 1/2 x4, 1 x4, 1/2 x2, 1 x2 on ln-uniform points (lx = k/4), y from 0.01.

    Centred differences at the points: 0 (k <= 3), 1/4, 1/2 (k = 5..7), 3/4, 1 (k = 9..11),
    3/4, 1/2 (k = 13), 3/4, 1, 1. In the band [0.3, 0.7]: k = 5..7 (the longest run) and k = 13.
    Lower edge: from 1/2 (k = 5) down to 1/4 (k = 4) through 0.3: lx = 1.25 - 0.25 (0.2 / 0.25) = 1.05;
    upper edge: from 1/2 (k = 7) up to 3/4 (k = 8) through 0.7: lx = 1.75 + 0.25 (0.2 / 0.25) = 1.95.
    """
    seg = np.array([0.0] * 4 + [0.5] * 4 + [1.0] * 4 + [0.5] * 2 + [1.0] * 2)
    lx = np.arange(seg.size + 1) / 4
    y = 0.01 * 10 ** np.concatenate([[0.0], np.cumsum(seg / 4)])
    x = 10**lx
    expected = [0, 0, 0, 0, 0.25, 0.5, 0.5, 0.5, 0.75, 1, 1, 1, 0.75, 0.5, 0.75, 1, 1]
    np.testing.assert_allclose(local_log_slope(y, x), expected, atol=1e-12)
    lo, hi, decades = slope_window(x, y, (0.3, 0.7))
    assert (math.log10(lo), math.log10(hi), decades) == (pytest.approx(1.05), pytest.approx(1.95), pytest.approx(0.9))
    # three positive points suffice (here none is in the band)
    assert slope_window(x[:3], y[:3], (0.3, 0.7))[2] == 0.0


def test_mean_sem_of_one_column():
    mean, sem = mean_sem(np.array([[1.0], [3.0]]), np.array([0, 1]))
    assert mean.tolist() == [2.0] and sem == pytest.approx([1.0])
