"""The beta crossover (pipeline.analysis.crossover) on a synthetic beta sweep."""

import math

import numpy as np
import pytest

from pipeline.analysis.crossover import beta_crossover
from pipeline.errors import CollapseError
from tests.synthetic import make_gstar, make_modes, sample_rates

BETAS = (1e-6, 1e-5, 1e-4, 1e-2, 1e-1, 1.0, 10.0)


def _beta_sweep(rng, beta_scaling=True):
    dz_means = np.array([0.063, 0.2])
    omega = np.logspace(-6, 2, 41)
    gstar = make_gstar(rng, dz_means=dz_means, betas=BETAS, omega=omega, noise=0.01)
    betas = np.array(BETAS)
    for a, dz in enumerate(dz_means):
        bc = 0.3 * dz**2
        gstar["eta0"][a] = (5.0 * (betas**4 + bc**4) ** 0.25)[None, :] * (1 + 0.01 * rng.standard_normal((6, 7)))
        gstar["eta_inf"][a] = (2.0 * (betas**2 + bc**2) ** 0.25)[None, :] * (1 + 0.01 * rng.standard_normal((6, 7)))
        tau = betas / dz**2
        gp = dz * np.sqrt((1 + omega[None, :] * tau[:, None]) / (1 + omega[None, :]))
        gstar["storage_modulus"][a] = gp[None] * (1 + 0.001 * rng.standard_normal((6, 7, omega.size)))
    gstar["eta0"][0, -1] = np.nan

    def modes_of(a, k, b, dz, m):
        u = sample_rates(rng, m, dz**2, 0.5, band=0.0)
        return {"eigenrate": u / BETAS[b] if beta_scaling else u}

    modes = make_modes(rng, dz_means=dz_means, n_packings=4, betas=BETAS, n_modes=1000, modes_of=modes_of)
    return gstar, modes


def test_beta_crossover_recovers_viscosity_exponents_and_dos_collapse():
    gstar, modes = _beta_sweep(np.random.default_rng(14))
    res = beta_crossover(gstar, modes, 0.063)
    assert res.delta_z == pytest.approx(0.063, rel=0.05)
    assert res.strong_window[0] == pytest.approx(res.delta_z**2)
    assert {1e-1, 1.0, 10.0} <= set(res.collapse_betas) <= {1e-2, 1e-1, 1.0, 10.0}
    assert res.collapse_quality < 3
    assert abs(res.eta0_exponent.value - 1) < 0.02 and abs(res.eta_inf_exponent.value - 0.5) < 0.02
    assert abs(res.eta0_weak_exponent.value) < 0.05 and abs(res.eta_inf_weak_exponent.value) < 0.05
    width = res.thinning["width_decades"].values
    assert np.all(np.diff(width) >= -1e-9)                    # the window narrows as beta decreases
    assert abs(width[-1] - math.log10(10 / res.delta_z**2)) < 1.5
    assert width[0] == 0


def test_beta_crossover_raises_when_dos_does_not_scale_with_beta():
    gstar, modes = _beta_sweep(np.random.default_rng(15), beta_scaling=False)
    with pytest.raises(CollapseError, match="D/beta"):
        beta_crossover(gstar, modes, 0.063)
