"""The G* analyses (pipeline.analysis.gstar) on synthetic gstar.nc datasets of known exponents."""

import numpy as np
import pytest

from pipeline.analysis.gstar import beta_zero_check, collapse_exponents, quasistatic_scaling, rescale_gstar
from pipeline.errors import AnalysisError, CollapseError, JamrheoError
from tests.synthetic import DZ, LAM, MU, make_gstar


def test_collapse_exponents_recovers_mu_lambda():
    gstar = make_gstar(np.random.default_rng(2))
    res = collapse_exponents(gstar, n_bootstrap=4, seed=3)
    for est, true in ((res.mu, MU), (res.lambda_, LAM), (res.Delta, MU / LAM)):
        assert abs(est.value - true) < 0.05
        assert 0 < est.error < 0.1
        assert abs(est.value - true) < 4 * est.error + 0.01
    assert res.quality < 5
    assert res.bootstrap.shape == (4, 2)
    scaled = rescale_gstar(gstar, res.mu.value, res.lambda_.value)
    assert set(scaled.data_vars) == {"x", "storage_scaled", "loss_scaled"}


def test_collapse_exponents_bootstrap_is_reproducible_with_seed():
    gstar = make_gstar(np.random.default_rng(4), dz_means=DZ[1:])
    a = collapse_exponents(gstar, n_bootstrap=3, seed=11, regrid=False)
    b = collapse_exponents(gstar, n_bootstrap=3, seed=11, regrid=False)
    assert np.array_equal(a.bootstrap, b.bootstrap)


def test_collapse_exponents_raises_on_random_master_curves():
    deltas = [0.2, 0.8, 0.35, 0.65, 0.5]
    amps = [1.0, 3.0, 0.5, 2.0, 0.3]
    gstar = make_gstar(np.random.default_rng(5),
                       master=lambda a: (lambda x: amps[a] * (1 + 1j * x) ** deltas[a]))
    with pytest.raises(CollapseError, match="does not collapse"):
        collapse_exponents(gstar, n_bootstrap=0)


def test_collapse_exponents_raises_on_too_few_pressures_and_missing_beta():
    gstar = make_gstar(np.random.default_rng(6), dz_means=DZ[:1])
    with pytest.raises(AnalysisError, match="at least two pressures"):
        collapse_exponents(gstar, n_bootstrap=0)
    with pytest.raises(AnalysisError, match="beta = 0.5 is not in the dataset"):
        collapse_exponents(make_gstar(np.random.default_rng(6)), beta=0.5, n_bootstrap=0)
    assert issubclass(CollapseError, JamrheoError) and issubclass(AnalysisError, JamrheoError)


def test_quasistatic_scaling_recovers_exponents():
    res = quasistatic_scaling(make_gstar(np.random.default_rng(7)))
    assert abs(res.mu.value - MU) < 0.05 and abs(res.mu.value - MU) < 4 * res.mu.error
    assert abs(res.lambda_minus_mu.value - (LAM - MU)) < 0.05
    assert abs(res.lambda_.value - LAM) < 0.07
    with pytest.raises(AnalysisError, match="at least 3"):
        quasistatic_scaling(make_gstar(np.random.default_rng(7), dz_means=DZ[:2]))


def test_beta_zero_check():
    rng = np.random.default_rng(16)
    gstar = make_gstar(rng, betas=(0.0, 1.0), noise=0.0)
    w = gstar["omega"]
    exact = gstar["G0"].sel(beta=0.0) * (1 + 1j * w)
    gstar["storage_modulus"].loc[{"beta": 0.0}] = exact.real
    gstar["loss_modulus"].loc[{"beta": 0.0}] = exact.imag * (1 + 1e-3 * (w > 1))
    chk = beta_zero_check(gstar)
    assert chk.max_relative_deviation == pytest.approx(1e-3, rel=0.01)
    assert chk.n_packings == gstar.sizes["pressure"] * gstar.sizes["packing"] - 1
    with pytest.raises(AnalysisError, match="beta = 0"):
        beta_zero_check(gstar.sel(beta=[1.0]))
