"""The finite-size analyses (pipeline.analysis.finite_size) on synthetic data with known finite-size corrections."""

import math

import numpy as np
import pytest
import xarray as xr

from pipeline.analysis.collapse import Curve
from pipeline.analysis.finite_size import (
    QUANTITIES,
    Extrapolation,
    dex_deviation,
    extrapolate,
    finite_size_collapse,
    plain_answer,
    size_exponents,
)
from pipeline.analysis.stats import Estimate
from pipeline.errors import AnalysisError
from tests.synthetic import LAM, MU, make_gstar

SIZES = (256, 1024, 4096, 16384)
PRESSURES = np.logspace(-6, -2, 9)


def gln_data(rng, *, sizes=SIZES, packings=8, amplitude=None, noise=0.05, c0=2.0):
    """Per size a gstar.nc-like dataset whose Delta z = z - z_iso obeys GLN's N Delta z = F(p N^2).

    ``F(x) = sqrt(c0^2 + x)``: a plateau c0 for p N^2 << c0^2, slope 1/2 above
    (local slope 0.5 x / (c0^2 + x): 0.48 at x = 100). ``amplitude(N)``
    multiplies Delta z (a size-dependent factor that breaks the collapse).
    Stored is z - 4 = Delta z - 2/N' (N' = n_particles = N, z_iso = 4 - 2/N'),
    with a per-packing relative noise ``noise``; packing 0 of the lowest
    pressure of every size is a failed task (NaN).
    """
    out = {}
    for n in sizes:
        amp = 1.0 if amplitude is None else amplitude(n)
        true = amp * np.sqrt(c0**2 + PRESSURES * n**2) / n
        dz = true[:, None] * (1 + noise * rng.standard_normal((PRESSURES.size, packings))) - 2.0 / n
        dz[0, 0] = np.nan
        out[n] = xr.Dataset(coords={"pressure": PRESSURES, "packing": np.arange(packings),
                                    "delta_z": (("pressure", "packing"), dz),
                                    "n_particles": (("pressure", "packing"), np.full(dz.shape, float(n)))})
    return out


# ----------------------------------------------------------------------------- N Delta z against p N^2

def test_gln_scaling_data_collapse_and_give_slope_one_half():
    fss = finite_size_collapse(gln_data(np.random.default_rng(1)), n_bootstrap=40, seed=2)
    assert fss.sizes == SIZES and fss.failed == {}
    assert fss.collapses and fss.dex_spread < 0.01 and fss.quality < 3
    assert fss.raw_dex_spread > 10 * fss.dex_spread        # unscaled, the sizes differ at fixed p
    s = fss.slope
    assert 0 < s.error_statistical < 0.02 and math.isfinite(s.error_systematic)
    assert abs(s.value - 0.5) < 2 * s.error and s.error < 0.03
    assert fss.n_slope_points >= 10 and fss.slope_window[0] == 100.0
    np.testing.assert_allclose(fss.table["N_delta_z"].sel(size=256).values[-1],   # highest p, z - z_iso
                               np.sqrt(4 + 1e-2 * 256**2), rtol=0.05)


def test_sizes_that_do_not_collapse_are_said_not_to():
    data = gln_data(np.random.default_rng(3), amplitude=lambda n: 1 + 0.3 * math.log10(n / 256))
    fss = finite_size_collapse(data, n_bootstrap=0)
    assert not fss.collapses and fss.dex_spread > 2 * fss.tolerance and fss.quality > 30


def test_the_dex_spread_does_not_grow_with_the_sample_size_but_the_houdayer_hartmann_s_does():
    """An imperfect collapse (2 % offsets between sizes): S grows with the packings, the spread in decades not."""
    def fss(packings, noise=0.03):
        data = gln_data(np.random.default_rng(4), packings=packings, noise=noise,
                        amplitude=lambda n: 1 + 0.02 * SIZES.index(n))
        return finite_size_collapse(data, n_bootstrap=0, relative_error_floor=1e-4)   # errors: the SEMs

    few, many, exact = fss(4), fss(100), fss(2, noise=0.0)
    assert many.quality > 5 * few.quality
    assert abs(many.dex_spread / few.dex_spread - 1) < 0.3
    assert abs(many.dex_spread / exact.dex_spread - 1) < 0.1      # tends to the true deviation
    assert 0.5 * math.log10(1.02) < exact.dex_spread < 3 * math.log10(1.02)


def test_dex_deviation_by_hand():
    x = np.linspace(0.0, 1.0, 5)
    a, b = Curve(x, 2 * x, np.ones(5)), Curve(x, 2 * x + 0.1, np.ones(5))
    assert dex_deviation([a, b]) == pytest.approx(0.1)
    assert math.isnan(dex_deviation([a, Curve(x + 5, x, np.ones(5))]))   # no overlap


def test_a_missing_size_is_reported_not_dropped():
    data = gln_data(np.random.default_rng(5))
    data[1024] = None
    data[4096] = data[4096].drop_vars("delta_z")
    fss = finite_size_collapse(data, n_bootstrap=0)
    assert fss.sizes == (256, 16384)
    assert "missing" in fss.failed[1024] and "delta_z" in fss.failed[4096]
    with pytest.raises(AnalysisError, match="two sizes.*N = 1024"):
        finite_size_collapse({256: data[256], 1024: None}, n_bootstrap=0)


# ----------------------------------------------------------------------------- N -> infinity

def _drifting(rng, x_inf, a, omega, err, sizes=SIZES):
    return {n: Estimate(x_inf + a * n**-omega + err * rng.standard_normal(), err) for n in sizes}


def test_extrapolation_recovers_the_limit_within_its_error():
    ex = extrapolate("lambda", _drifting(np.random.default_rng(6), 2.0, -60.0, 1.0, 0.01))
    assert ex.decided and ex.reason == "" and ex.sizes == SIZES
    assert abs(ex.value.value - 2.0) < 2 * ex.value.error and ex.value.error < 0.05
    assert ex.drifts and ex.drift.value < 0                     # lambda(N) rises to its limit
    assert ex.value.error_systematic > 0 and "N^-1" in ex.method and "0.5" in ex.method


def test_extrapolation_errors_cover_the_limit():
    """Over many realisations the total error covers the true limit at least as often as one sigma should."""
    rng = np.random.default_rng(7)
    z = []
    for _ in range(300):
        ex = extrapolate("mu", _drifting(rng, 1.0, 5.0, 1.0, 0.02))
        z.append(abs(ex.value.value - 1.0) / ex.value.error)
    z = np.array(z)
    assert np.mean(z <= 1) >= 0.68 and np.mean(z <= 2) >= 0.95
    stat_only = []
    for _ in range(300):   # the statistical part alone is the error of a correct model: about 68 %
        ex = extrapolate("mu", _drifting(rng, 1.0, 5.0, 1.0, 0.02))
        stat_only.append(abs(ex.value.value - 1.0) <= ex.forms[0].limit.error)
    assert 0.55 < np.mean(stat_only) < 0.85


def test_an_extrapolation_whose_form_is_wrong_is_not_decided():
    """Corrections in N^-1/2 with small errors: the 1/N form fits badly and the forms disagree."""
    ex = extrapolate("lambda", _drifting(np.random.default_rng(8), 2.0, -3.0, 0.5, 0.002))
    assert not ex.decided and "bad" in ex.reason and "disagree" in ex.reason
    ans = plain_answer(ex, 2.0)
    assert ans.answer == "not decided" and "chi2" in ans.statement


def test_failed_sizes_are_excluded_with_their_reason():
    est = _drifting(np.random.default_rng(9), 2.0, -60.0, 1.0, 0.01)
    est[16384] = Estimate(float("nan"), float("nan"))
    ex = extrapolate("lambda", est, reasons={16384: "collapse: CollapseError: G* does not collapse"})
    assert ex.sizes == (256, 1024, 4096) and "CollapseError" in ex.excluded[16384]
    ex2 = extrapolate("lambda", {256: est[256], 1024: est[1024], 4096: Estimate(1.9, float("nan"))})
    assert not ex2.decided and "only 2 sizes" in ex2.reason and ex2.excluded == {4096: "no error bar"}
    # a size without a bootstrap has only the variants' spread as error (here ~0): it would dominate the fit
    est[16384] = Estimate(1.5, 1e-9, float("nan"), 1e-9)
    ex3 = extrapolate("lambda", est)
    assert ex3.sizes == (256, 1024, 4096) and "no statistical error" in ex3.excluded[16384]
    ex1 = extrapolate("lambda", {256: est[256]})
    assert math.isnan(ex1.value.value) and "fewer than two" in ex1.reason


@pytest.mark.parametrize("value, error, decided, answer", [
    (1.99, 0.02, True, "yes"), (1.80, 0.03, True, "no"), (1.95, 0.2, True, "not decided"),
    (2.0, 0.01, False, "not decided")])
def test_plain_answers(value, error, decided, answer):
    ex = Extrapolation("lambda", Estimate(value, error), (), SIZES, (), {}, decided,
                       "" if decided else "the forms disagree", "")
    a = plain_answer(ex, 2.0)
    assert a.answer == answer and a.statement.startswith(answer)
    assert f"{value:.3f}" in a.statement


@pytest.mark.parametrize("value, statistical, systematic, answer", [
    (1.97, 0.012, 0.012, "yes"),          # 1.8 total errors off; 2.5 of either part alone: "no"
    (1.97, 0.004, 0.030, "yes"),          # the statistical part alone puts it 7.5 errors off
    (1.97, 0.030, 0.004, "yes"),          # the systematic part alone puts it 7.5 errors off
    (2.00, 0.040, 0.040, "not decided"),  # total 0.057 > resolution 0.05; either part alone would say "yes"
    (1.85, 0.030, 0.040, "no"),           # 3.0 total errors off
])
def test_plain_answers_use_both_parts_of_the_error(value, statistical, systematic, answer):
    """The answer weighs the total error (statistical and systematic in quadrature), not one of the parts."""
    total = math.hypot(statistical, systematic)
    ex = Extrapolation("lambda", Estimate(value, total, statistical, systematic), (), SIZES, (), {}, True, "", "")
    a = plain_answer(ex, 2.0)
    assert a.answer == answer, a.statement
    assert a.z == pytest.approx(abs(value - 2.0) / total)
    assert f"± {total:.2g}" in a.statement


# ----------------------------------------------------------------------------- one size

@pytest.mark.slow  # 99-110 s in results/benchmarks/tests.txt
def test_size_exponents_recovers_the_collapse_and_reports_what_failed():
    gstar = make_gstar(np.random.default_rng(10), n_packings=5)
    res = size_exponents(gstar, None, n_particles=256, omega_max=(0.3, 0.1), delta_z=("z-4",),
                         pressures=("all", "drop_highest"), n_bootstrap=5, seed=1)
    mu, lam = res.estimate("mu"), res.estimate("lambda")
    assert abs(mu.value - MU) < 0.1 and abs(lam.value - LAM) < 0.2
    assert mu.error_statistical > 0 and mu.error_systematic >= 0 and mu.error >= mu.error_statistical
    assert math.isfinite(res.estimate("delta_z_pressure_exponent").value)
    assert math.isfinite(res.estimate("lambda_sqrtp").value)
    for name in ("Delta_prime", "lambda_prime", "lambda_prime_sqrtp"):
        assert math.isnan(res.estimate(name).value) and "missing dos.nc" in res.reason(name)
    assert set(res.results) == {"delta_z", "collapse", "collapse_sqrtp", "dos", "dos_sqrtp", "collapse_storage",
                                "collapse_loss"}
    # 5 packings per pressure: the jackknife ran beside the bootstrap and the larger is the statistical error
    boot, jack = res.jackknife["mu"]
    assert jack > 0 and res.estimate("mu").error_statistical == max(boot, jack)
    assert set(QUANTITIES) >= {"mu", "lambda", "Delta_prime"}
    one = size_exponents(gstar.isel(pressure=[2]), None, n_particles=256, n_bootstrap=0)
    assert one.results["collapse"] is None and "AnalysisError" in one.reason("mu")
    none = size_exponents(None, None, n_particles=4096)
    assert "missing gstar.nc of N = 4096" in none.reason("lambda")
    only = size_exponents(None, None, n_particles=256, analyses=("delta_z",))
    assert only.reason("lambda") == "collapse: not run" and "missing" in only.reason("delta_z_pressure_exponent")
