"""What the N -> infinity column is (issue 23 item 3): weights, the largest-size rule, the jackknife, GLN's b."""

import math

import numpy as np
import xarray as xr

from pipeline.analysis.finite_size import (
    best_collapse_exponent,
    delta_z_size_dependence,
    extrapolate,
    jackknife_stratified,
    without_packing,
)
from pipeline.analysis.stats import Estimate

SIZES = (256, 1024, 4096, 16384)


def test_weights_sum_to_one_and_the_largest_size_rule_triggers():
    # the largest size the most precise (as where it self-averages): it decides x_inf alone
    est = {n: Estimate(2.0 - 30.0 / n, 0.01 * (256 / n) ** 0.5) for n in SIZES}
    ex = extrapolate("x", est, variant_omegas=())
    w = ex.weights
    assert math.isclose(sum(w.values()), 1.0, abs_tol=1e-12)
    # x_inf is the weighted sum of the sizes' values
    assert math.isclose(sum(w[n] * est[n].value for n in SIZES), ex.value.value, rel_tol=0, abs_tol=1e-12)
    assert w[16384] > 0.5 and ex.largest_size_value and not ex.decided
    assert "carries" in ex.reason and ex.label.startswith("the N = 16384 value")


def test_a_resolved_drift_with_shared_weight_is_a_limit():
    # two sizes at the top share the weight; a drift 100 times its error
    sizes = (64, 128, 16000, 16384)
    est = {n: Estimate(2.0 - 10.0 / n, 1e-4) for n in sizes}
    ex = extrapolate("x", est, variant_omegas=())
    assert max(ex.weights.values()) < 0.5 and ex.drifts
    assert ex.decided and ex.label == "N -> infinity limit"
    # no drift: the largest-size label although its weight is shared
    flat = extrapolate("x", {n: Estimate(2.0, 1e-2) for n in sizes}, variant_omegas=())
    assert not flat.decided and "no drift" in flat.reason


def test_stratified_jackknife_equals_the_textbook_formula():
    rng = np.random.default_rng(0)
    x = rng.normal(size=6)
    loo = [(x.sum() - xi) / (x.size - 1) for xi in x]
    textbook = math.sqrt((x.size - 1) / x.size * sum((t - np.mean(loo)) ** 2 for t in loo))
    assert math.isclose(jackknife_stratified({0: loo}), textbook, rel_tol=1e-12)
    assert math.isclose(textbook, x.std(ddof=1) / math.sqrt(x.size), rel_tol=1e-12)   # the SEM of the mean
    # two strata add in quadrature; a failed refit (NaN) is dropped
    y = rng.normal(size=4)
    loo_y = [(y.sum() - yi) / 3 for yi in y]
    both = jackknife_stratified({0: loo, 1: loo_y + [float("nan")]})
    assert math.isclose(both, math.hypot(textbook, y.std(ddof=1) / 2), rel_tol=1e-12)


def _gln(b, noise=0.01, seed=1, packings=6):
    """Per size: delta_z with N Delta z = 1 + 0.4 (p N^b)^(1/2) exactly, times noise."""
    rng = np.random.default_rng(seed)
    p = np.logspace(-2, -6, 9)
    out = {}
    for n in SIZES:
        dz = (1.0 + 0.4 * np.sqrt(p * float(n) ** b)) / n
        vals = dz[:, None] * (1 + noise * rng.standard_normal((p.size, packings)))
        out[n] = xr.Dataset(coords={"pressure": p, "packing": np.arange(packings),
                                    "delta_z": (("pressure", "packing"), vals)})
    return out


def test_best_collapse_exponent_recovers_b():
    for b_true in (2.0, 1.7):
        r = best_collapse_exponent(_gln(b_true), definition="z-4", n_bootstrap=3, seed=2)
        assert abs(r.b.value - b_true) < 0.05 and r.b.error < 0.05
        assert r.quality < 3


def test_delta_z_size_dependence_finds_the_one_over_n_term():
    data = _gln(2.0, noise=0.002)
    r = delta_z_size_dependence(data, definition="z-4")
    # Delta z = 0.4 p^(1/2) + 1/N exactly: a = 1 at every pressure
    for p, ex in r.per_pressure.items():
        assert abs(ex.drift.value - 1.0) < 5 * ex.drift.error + 0.02
        assert abs(ex.value.value - 0.4 * math.sqrt(p)) < 5 * ex.value.error + 1e-4
    assert set(r.groups) == {"low", "high"} and r.groups["low"]["dof"] > 0


def test_without_packing_blanks_exactly_one_packing():
    ds = _gln(2.0)[256]
    out = without_packing(ds, 2, 3)
    v = out["delta_z"].values
    assert np.isnan(v[2, 3]) and np.isfinite(np.delete(v.ravel(), 2 * v.shape[1] + 3)).all()
    assert np.isfinite(ds["delta_z"].values).all()   # the input is untouched
