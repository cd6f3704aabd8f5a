"""G_r(t) from the modes (pipeline.analysis.relaxation): Prony series, eq. J volume."""

import numpy as np
import pytest

from pipeline.analysis.relaxation import (
    cell_volume_from_gstar,
    complex_modulus_from_modes,
    prony_series,
    relaxation_analysis,
    relaxation_modulus,
)
from pipeline.analysis.stats import local_log_slope, slope_window
from pipeline.errors import AnalysisError
from tests.synthetic import DZ, make_gstar, make_modes, sample_rates


def test_prony_two_modes_closed_form():
    s1, s2, e1, e2 = 0.1, 2.0, 3.0, 0.5
    a1, a2 = 1 / e1, 1 / e2
    pr = prony_series([s2, s1], [e2, e1], volume=1.0)
    z = (a1 * s2 + a2 * s1) / (a1 + a2)
    G_e = 1 / (a1 / s1 + a2 / s2)
    G_inf = (a1 * s1 + a2 * s2) / (a1 + a2) ** 2
    assert pr.rates == pytest.approx([z], rel=1e-12)
    assert pr.G_e == pytest.approx(G_e, rel=1e-12)
    assert pr.moduli == pytest.approx([G_inf - G_e], rel=1e-10)
    t = np.array([0.0, 1.0, 10.0])
    assert pr.relaxation_modulus(t) == pytest.approx(G_e + (G_inf - G_e) * np.exp(-z * t), rel=1e-10)
    # one mode: a Kelvin-Voigt element, G_r = G_n (+ eta_n delta(t))
    one = prony_series([s1], [e1], volume=2.0)
    assert one.G_e == pytest.approx(2.0 * e1 * s1) and one.moduli.size == 0


def test_prony_series_matches_eq_j_and_is_monotone():
    rng = np.random.default_rng(17)
    s = 10 ** rng.uniform(-5, 0, 400)
    eta = np.exp(rng.standard_normal(400))
    pr = prony_series(s, eta, volume=3.0)
    omega = np.logspace(-7, 2, 50)
    direct = complex_modulus_from_modes(s, eta, omega, volume=3.0)
    assert np.max(np.abs(pr.complex_modulus(omega) / direct - 1)) < 1e-8
    t = np.logspace(-3, 8, 200)
    gr = pr.relaxation_modulus(t)
    assert np.all(np.diff(gr) <= 1e-14 * gr[:-1]) and np.all(pr.moduli > 0)
    G0 = 1 / np.sum(1 / (3.0 * eta * s))
    assert gr[-1] == pytest.approx(G0, rel=1e-8)
    assert pr.G_inf == pytest.approx(np.sum(s / (3 * eta)) / np.sum(1 / (3 * eta)) ** 2, rel=1e-8)
    assert np.all((pr.rates > s.min()) & (pr.rates < s.max()))


def test_relaxation_modulus_shows_t_minus_half_regime():
    rng = np.random.default_rng(18)

    def modes_of(a, k, b, dz, m):
        return {"eigenrate": sample_rates(rng, m, 1e-6, 0.5, band=0.0, s_min=1e-9),
                "mode_viscosity": np.exp(0.5 * rng.standard_normal(m))}

    modes = make_modes(rng, dz_means=np.array([0.003, 0.01]), n_packings=2, n_modes=1000, modes_of=modes_of)
    t = np.logspace(-1, 8, 46)
    gr = relaxation_modulus(modes, t, volume=1.0)
    assert gr.dims == ("pressure", "packing", "beta", "t")
    assert np.isnan(gr[0, -1]).all() and np.isfinite(gr[1]).all()
    mean = gr.isel(pressure=1, beta=0).mean("packing")
    slope = local_log_slope(mean, dim="t")
    mid = slope.sel(t=slice(1e1, 3e2))
    assert float(mid.max()) < -0.4 and float(mid.min()) > -0.6
    lo, hi, decades = slope_window(t, mean.values, (-0.6, -0.4))
    assert lo < 1e1 and hi > 3e2 and decades > 1.5
    assert abs(float(slope[-1])) < 0.05                        # plateau G0 at long times


def test_cell_volume_from_gstar_inverts_eq_j():
    rng = np.random.default_rng(20)
    vol = 37.0

    def modes_of(a, k, b, dz, m):
        return {"eigenrate": 10 ** rng.uniform(-3, 0, m), "mode_viscosity": np.exp(rng.standard_normal(m))}

    modes = make_modes(rng, dz_means=DZ[:2], n_packings=3, n_modes=50, modes_of=modes_of)
    gstar = make_gstar(rng, dz_means=DZ[:2], n_packings=3)
    for a, k in np.ndindex(2, 3):
        s, eta = modes.eigenrate.values[a, k, 0], modes.mode_viscosity.values[a, k, 0]
        ok = np.isfinite(s)
        pr = prony_series(s[ok], eta[ok], volume=vol) if ok.any() else None
        gstar["G0"][a, k, 0] = pr.G_e if pr else np.nan
        gstar["eta_inf"][a, k, 0] = pr.eta_inf if pr else np.nan
    v = cell_volume_from_gstar(modes, gstar)
    good = np.isfinite(v.volume.values)
    assert good.sum() == 5
    assert np.allclose(v.volume.values[good], vol) and np.all(v.mismatch.values[good] < 1e-12)
    gr = relaxation_modulus(modes, [1e6], volume=v.volume)
    assert np.allclose(gr.isel(t=-1, beta=0).values[good], gstar["G0"].isel(beta=0).values[good], rtol=1e-6)


def test_relaxation_analysis_needs_a_critical_regime():
    rng = np.random.default_rng(21)

    def modes_of(a, k, b, dz, m):
        return {"eigenrate": 10 ** rng.uniform(-3, 0, m), "mode_viscosity": np.exp(rng.standard_normal(m))}

    dz_means = DZ[-2:]                      # far from jamming: tau* = eta0/G0 ~ 20 tau0
    modes = make_modes(rng, dz_means=dz_means, n_packings=3, n_modes=50, modes_of=modes_of)
    gstar = make_gstar(rng, dz_means=dz_means, n_packings=3)
    with pytest.raises(AnalysisError, match="leaves no critical regime"):
        relaxation_analysis(modes, gstar, n_bootstrap=0)
    with pytest.raises(AnalysisError, match="beta = 0.5 is not in the dataset"):
        relaxation_analysis(modes, gstar, beta=0.5)
