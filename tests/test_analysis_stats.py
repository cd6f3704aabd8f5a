"""The statistics toolkit (pipeline.analysis.stats): honest error bars."""

import math

import numpy as np
import pytest
from scipy.stats import spearmanr

from pipeline.analysis.stats import (
    as_generator,
    bootstrap_estimate,
    fit_power_law,
    mean_sem,
    resample_packings,
    spearman,
)


def test_fit_power_law_error_bar_is_honest():
    rng = np.random.default_rng(8)
    x = np.logspace(-3, 0, 12)
    hits = 0
    for _ in range(200):
        y = 2 * x**0.7 * (1 + 0.05 * rng.standard_normal(x.size))
        fit = fit_power_law(x, y, 0.05 * 2 * x**0.7)
        hits += abs(fit.exponent.value - 0.7) < fit.exponent.error
    assert 0.55 < hits / 200 < 0.85      # ~68 % coverage of a one-sigma error


def test_spearman_matches_scipy_and_bootstrap_estimate_drops_nan():
    rng = np.random.default_rng(3)
    x, y = rng.standard_normal(50), rng.standard_normal(50)
    y[::3] = y[0]                                                       # ties
    assert spearman(x, y) == pytest.approx(spearmanr(x, y).statistic, rel=1e-12)
    est = bootstrap_estimate(2.0, [1.0, 3.0, np.nan, np.inf])
    assert est.value == 2.0 and est.error == pytest.approx(np.sqrt(2.0))
    assert math.isnan(bootstrap_estimate(2.0, [1.0]).error)


def test_resample_packings_and_mean_sem():
    valid = np.array([[True, False, True, True], [False, False, False, False]])
    all_valid = resample_packings(valid, None)
    assert [list(i) for i in all_valid] == [[0, 2, 3], []]
    gen = np.random.default_rng(0)
    assert as_generator(gen) is gen
    picks = resample_packings(valid, as_generator(1))
    assert picks[0].size == 3 and set(picks[0]) <= {0, 2, 3} and picks[1].size == 0
    values = np.array([[1.0, 2.0], [3.0, np.nan], [5.0, 4.0]])
    mean, sem = mean_sem(values, np.array([0, 1, 2]))
    assert np.allclose(mean, [3.0, 3.0]) and np.allclose(sem, [2.0 / np.sqrt(3), np.sqrt(2) / np.sqrt(2)])
    mean, sem = mean_sem(values, np.array([0]))
    assert np.allclose(mean, [1.0, 2.0]) and np.isnan(sem).all()


def test_a_resample_of_one_packing_has_an_unknown_error_and_the_fit_stays_weighted():
    # three copies of one packing (a bootstrap draw): sd is round-off (~1e-17 * mean), not an error
    row = np.array([0.1, 0.2, 0.3])
    values = np.vstack([row, row * (1 + 2e-16), row])
    mean, sem = mean_sem(values, np.array([0, 1, 2]))
    assert np.isnan(sem).all() and np.allclose(mean, row)
    # a power law with one point whose error is unknown: the others' largest relative error is used,
    # so the fit is the weighted fit with that error (not an unweighted one, not a singular one)
    x = np.logspace(-3, 0, 8)
    rng = np.random.default_rng(5)
    rel = 0.02 + 0.08 * rng.random(x.size)
    y = 3 * x**0.5 * (1 + rel * rng.standard_normal(x.size))
    dy = rel * y
    dy_missing = dy.copy()
    dy_missing[3] = np.nan
    fit = fit_power_law(x, y, dy_missing)
    dy_filled = dy.copy()
    dy_filled[3] = np.delete(rel, 3).max() * y[3]
    expect = fit_power_law(x, y, dy_filled)
    assert fit.exponent.value == pytest.approx(expect.exponent.value, rel=1e-12)
    assert fit.exponent.error == pytest.approx(expect.exponent.error, rel=1e-12)
    unweighted = fit_power_law(x, y)
    assert abs(fit.exponent.value - unweighted.exponent.value) > 1e-6
