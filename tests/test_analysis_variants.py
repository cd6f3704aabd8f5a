"""Systematic errors from analysis variants (pipeline.analysis.variants, stats.combine_errors)."""

import functools
import math

import numpy as np
import pytest

from pipeline.analysis.gstar import collapse_exponents, delta_z_scaling
from pipeline.analysis.selection import distance_to_jamming, pressure_subset
from pipeline.analysis.stats import Estimate, combine_errors
from pipeline.analysis.variants import fit_with_systematics, run_variants, variant_grid
from pipeline.errors import AnalysisError
from tests.synthetic import DZ, LAM, MU, make_gstar

FIELDS = {"mu": "mu", "lambda": "lambda_"}


def _drifting_gstar(seed, n_prime=1000.0):
    """G* that scales exactly in Delta z_true = z - z_iso = delta_z + 2/N', while delta_z stores z - 4.

    The stored coordinate (the main analysis' distance) is then off by 2/N',
    a known systematic drift of the fitted exponents; the z - z_iso variant
    removes it. The collapse in the stored variable is still acceptable
    (S ~ 1): only the exponents drift.
    """
    rng = np.random.default_rng(seed)
    true = make_gstar(rng, dz_means=DZ, n_packings=8, noise=0.03)
    return true.assign_coords(delta_z=true["delta_z"] - 2.0 / n_prime,
                              n_particles=true["n_particles"] * 0 + n_prime)


def test_systematic_error_covers_a_known_drift_that_the_bootstrap_misses():
    gstar = _drifting_gstar(3)
    res = fit_with_systematics(functools.partial(collapse_exponents, gstar),
                               {"distance": ["z-4", "z-z_iso"], "pressures": ["all", "drop_lowest"]}, FIELDS,
                               n_bootstrap=6, seed=1)
    assert [o["distance"] for o in res.variants.options] == ["z-4", "z-4", "z-z_iso", "z-z_iso"]
    assert res.quality < 2
    iso = res.variants.values["mu"][2], res.variants.values["lambda"][2]
    assert abs(iso[0] - MU) < 0.03 and abs(iso[1] - LAM) < 0.06     # the right variable recovers the truth
    for est, true in ((res.mu, MU), (res.lambda_, LAM)):
        drift = abs(est.value - true)
        assert drift > 3 * est.error_statistical                    # the bootstrap alone does not cover it
        assert drift <= est.error_systematic + 2 * est.error_statistical
        assert drift <= 2 * est.error
        assert est.error == pytest.approx(math.hypot(est.error_statistical, est.error_systematic))


def test_combine_errors_and_failed_variants():
    e = combine_errors(Estimate(1.0, float("nan")), [1.3, float("nan")])
    assert e.error == pytest.approx(0.3) and math.isnan(e.error_statistical)
    assert combine_errors(Estimate(2.0, 0.1), []).error_systematic == 0.0

    def fit(x):
        if x < 0:
            raise AnalysisError("negative")
        return type("R", (), {"v": Estimate(float(x), 0.0)})()

    table = run_variants(fit, variant_grid(x=[1.0, -1.0, 4.0]), {"v": "v"})
    assert table.n_failed == 1 and "AnalysisError: negative" in table.reasons[1]
    assert table.spread("v") == (1.0, 4.0) and math.isnan(table.values["v"][1])


def test_delta_z_scaling_and_the_distance_definitions():
    rng = np.random.default_rng(4)
    gstar = make_gstar(rng, dz_means=DZ, n_packings=5, noise=0.01)
    p = gstar["pressure"].values                                   # synthetic: p = (Delta z / 2)^2
    res = delta_z_scaling(gstar, n_bootstrap=10, seed=0)
    assert res.exponent.value == pytest.approx(0.5, abs=0.01) and 0 < res.exponent.error < 0.01
    assert np.allclose(res.table["local_exponent"].values[:-1], 0.5, atol=0.03)
    sq = distance_to_jamming(gstar, "sqrt_p")
    assert np.allclose(sq[:, 0], np.sqrt(p))
    assert np.allclose(distance_to_jamming(gstar, "z-z_iso") - distance_to_jamming(gstar, "z-4"), 2 / 100.0)
    with pytest.raises(AnalysisError, match="unknown distance"):
        distance_to_jamming(gstar, "phi")
    assert pressure_subset(p, "all").all() and pressure_subset(p, "drop_highest").sum() == p.size - 1
    assert not pressure_subset(p, "drop_lowest")[np.argmin(p)]
