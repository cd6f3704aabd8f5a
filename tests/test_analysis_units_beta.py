"""The beta crossover, eta_n ~ s_n^kappa and G_r(t) in the natural units of a non-harmonic contact law (issue 26).

Each synthetic ensemble obeys its law in the units k_eff and tau_eff = tau0 k / k_eff
(pipeline.analysis.units): the stored rates are s tau0 = s tau_eff (k_eff / k),
the moduli G / k = (G / k_eff)(k_eff / k), the viscosities are the natural ones
(eta / (k_eff tau_eff) = eta / (k tau0)). k_eff / k is small (0.01 - 0.1, as for
Hertzian disks near jamming), so that a window placed in tau0 instead of tau_eff
lands in another regime: the analyses must recover the law, and the same data
read as harmonic (no contact_exponent attribute; what the analyses did before)
must not. Where k_eff is one number for every packing, the analysis of the
Hertzian data must also equal the harmonic analysis of the same ensemble written
in natural units.
"""

import math

import numpy as np
import pytest
import xarray as xr

from pipeline.analysis.crossover import beta_crossover
from pipeline.analysis.mode_viscosity import median_viscosity_loss_slope, viscosity_rate_exponent
from pipeline.analysis.relaxation import prony_series, relaxation_analysis
from pipeline.errors import AnalysisError, CollapseError
from tests.synthetic import make_gstar, make_modes, sample_rates


def _as_harmonic(ds):
    """The same dataset read as harmonic: what the analyses saw before they used k_eff."""
    out = ds.drop_vars("contact_stiffness")
    out.attrs = {}
    return out


def _hertzian(ds, k_eff):
    """``ds`` labelled as a dataset of alpha = 2.5 with k_eff / k = k_eff(delta_z) per packing."""
    stiffness = np.vectorize(k_eff)(ds["delta_z"].values)
    return ds.assign_coords(contact_stiffness=(("pressure", "packing"), stiffness)).assign_attrs(contact_exponent=2.5)


# --------------------------------------------------------------------------- the beta crossover (sec. V)
BETAS = (1e-6, 1e-5, 1e-4, 1e-2, 1e-1, 1.0, 10.0)
SWEEP_DZ = np.array([0.063, 0.2])


def _sweep_stiffness(dz):
    return 0.16 * dz   # k_eff / k = 0.01 at the sweep's Delta z = 0.063


def _hertzian_beta_sweep(rng):
    """The beta sweep of tests/test_analysis_crossover.py in the units k_eff, tau_eff.

    eta0 ~ beta and eta_inf ~ beta^(1/2) above beta_c = 0.3 Delta z^2 (viscosities: no rescaling);
    G' / k_eff = Dz ((1 + w tau) / (1 + w))^(1/2) with w = omega tau_eff and tau = beta / Dz^2, so the
    shear-thinning window runs from omega tau* ~ 1 to omega tau_eff ~ 1; eigenrates s tau_eff: slow
    modes with D / beta a function of beta s (eq. dos) and a band at s tau_eff in [0.5, 2] that does
    not move with beta (sec. V: the band at s tau0 ~ 1 of harmonic disks).
    """
    omega = np.logspace(-6, 2, 41)
    gstar = make_gstar(rng, dz_means=SWEEP_DZ, betas=BETAS, omega=omega, noise=0.01, k_eff=_sweep_stiffness)
    betas = np.array(BETAS)
    k = gstar["contact_stiffness"].values
    for a, dz in enumerate(SWEEP_DZ):
        bc = 0.3 * dz**2
        gstar["eta0"][a] = (5.0 * (betas**4 + bc**4) ** 0.25)[None, :] * (1 + 0.01 * rng.standard_normal((6, 7)))
        gstar["eta_inf"][a] = (2.0 * (betas**2 + bc**2) ** 0.25)[None, :] * (1 + 0.01 * rng.standard_normal((6, 7)))
        tau = betas / dz**2
        w = omega[None, :] / k[a][:, None]                        # (packing, omega): omega tau_eff
        gp = k[a][:, None, None] * dz * np.sqrt((1 + w[:, None, :] * tau[None, :, None]) / (1 + w[:, None, :]))
        gstar["storage_modulus"][a] = gp * (1 + 0.001 * rng.standard_normal((6, 7, omega.size)))
    gstar["eta0"][0, -1] = np.nan

    def modes_of(a, k, b, dz, m):
        slow = sample_rates(rng, m - m // 4, dz**2, 0.5, band=0.0) / BETAS[b]
        return {"eigenrate": np.concatenate([slow, rng.uniform(0.5, 2.0, m // 4)])}

    modes = make_modes(rng, dz_means=SWEEP_DZ, n_packings=4, betas=BETAS, n_modes=1000, modes_of=modes_of,
                       k_eff=_sweep_stiffness)
    return gstar, modes


def test_beta_crossover_in_effective_units_recovers_the_collapse_and_the_thinning_window():
    gstar, modes = _hertzian_beta_sweep(np.random.default_rng(14))
    res = beta_crossover(gstar, modes, 0.063)
    kbar = float(np.nanmean(gstar["contact_stiffness"].values[0]))
    assert res.contact_stiffness == pytest.approx(kbar, rel=1e-12) and kbar == pytest.approx(0.01, rel=0.05)
    # D / (beta tau_eff) against beta s tau_eff for s tau_eff <= 0.1: the band is left out, the curves collapse
    assert {1e-1, 1.0, 10.0} <= set(res.collapse_betas) and res.collapse_quality < 3
    assert np.allclose(res.dos["contact_stiffness"].values, float(np.nanmean(modes["contact_stiffness"][0])))
    # the viscosities need no rescaling: the paper's exponents in beta, and the weak-damping plateau
    assert abs(res.eta0_exponent.value - 1) < 0.02 and abs(res.eta_inf_exponent.value - 0.5) < 0.02
    assert abs(res.eta0_weak_exponent.value) < 0.05 and abs(res.eta_inf_weak_exponent.value) < 0.05
    # the shear-thinning window of G' / k_eff: from omega tau* ~ 1 to omega tau_eff ~ 1, narrowing with beta
    th = res.thinning
    assert th.attrs["omega_units"] == "1/tau_eff"
    width = th["width_decades"].values
    assert np.all(np.diff(width) >= -1e-9) and width[0] == 0
    assert abs(width[-1] - math.log10(10 / res.delta_z**2)) < 1.5
    assert 0.1 < th["omega_upper"].values[-1] < 10
    tau_star = BETAS[-1] / res.delta_z**2                        # in tau_eff
    assert 0.1 < th["omega_lower"].values[-1] * tau_star < 10
    # read as harmonic, s tau0 <= 0.1 is s tau_eff <= 10: the band is in, and D/beta does not collapse
    with pytest.raises(CollapseError, match="D/beta"):
        beta_crossover(_as_harmonic(gstar), _as_harmonic(modes), 0.063)
    old = beta_crossover(_as_harmonic(gstar), None, 0.063)
    assert old.thinning["omega_upper"].values[-1] < 0.1         # the window's end in tau0: k_eff / k of the above
    assert old.eta0_exponent == res.eta0_exponent               # viscosities: the same numbers in both units


def test_beta_crossover_refuses_a_non_harmonic_sweep_without_k_eff():
    gstar, modes = _hertzian_beta_sweep(np.random.default_rng(15))
    with pytest.raises(AnalysisError, match="needs the per-packing contact_stiffness"):
        beta_crossover(gstar.drop_vars("contact_stiffness"), modes, 0.063)
    with pytest.raises(AnalysisError, match="needs the per-packing contact_stiffness"):
        beta_crossover(gstar, modes.drop_vars("contact_stiffness"), 0.063)
    with pytest.raises(AnalysisError, match="different contact laws"):
        beta_crossover(gstar, _as_harmonic(modes), 0.063)


# --------------------------------------------------------------------------- eta_n ~ s_n^kappa (mode_viscosity)
VISC_DZ = np.array([0.05, 0.1, 0.2])
KAPPA = 0.2


def _visc_stiffness(dz):
    return 0.5 * dz   # k_eff / k = 0.025 ... 0.1 over the pressures


def _viscosity_data(seed, k_eff=_visc_stiffness, kappa=KAPPA, eta0=None, s_break=0.1):
    """Modes with eta_n ~ (s tau_eff)^kappa in the critical range s tau_eff < s_break and ~ 1/s above it.

    ``gstar``: G0 / k_eff = 1 and eta0 = 1 / Dz^2 per packing, so s* tau_eff = Dz^2 (the
    crossover of the D(s)); ``eta0`` overrides it with one value. Volume 1.
    """
    rng = np.random.default_rng(seed)

    def modes_of(a, k, b, dz, m):
        s = sample_rates(rng, m, dz**2, 0.5, s_min=1e-7)
        eta = np.where(s < s_break, s**kappa, s_break**kappa * s_break / s) * np.exp(0.4 * rng.standard_normal(m))
        return {"eigenrate": s, "mode_viscosity": eta}

    modes = make_modes(rng, dz_means=VISC_DZ, n_packings=6, modes_of=modes_of, n_modes=2000, k_eff=k_eff)
    shape = modes["delta_z"].shape
    stiffness = modes["contact_stiffness"].values if k_eff is not None else np.ones(shape)
    dz = modes["delta_z"].values
    visc = 1.0 / dz**2 if eta0 is None else np.full(shape, float(eta0))
    gstar = xr.Dataset({"G0": (("pressure", "packing", "beta"), stiffness[..., None]),
                        "eta0": (("pressure", "packing", "beta"), visc[..., None])},
                       coords={"pressure": modes["pressure"], "packing": modes["packing"], "beta": [1.0]})
    if k_eff is not None:
        gstar = _hertzian(gstar.assign_coords(delta_z=modes["delta_z"]), k_eff)
    return modes.assign_coords(volume=(("pressure", "packing"), np.ones(shape))), gstar


def test_kappa_in_effective_units_is_fitted_in_the_critical_range_s_tau_eff_below_s_max():
    modes, gstar = _viscosity_data(5)
    r = viscosity_rate_exponent(modes, gstar, n_bootstrap=10, seed=1)
    assert abs(r.kappa.value - KAPPA) < 0.05 and abs(r.kappa.value - KAPPA) < 4 * r.kappa.error + 0.01
    kbar = np.nanmean(modes["contact_stiffness"].values, axis=1)
    per = r.per_pressure
    np.testing.assert_allclose(per["contact_stiffness"].values, kbar, rtol=1e-12)
    # s* stays in s tau0: kbar <G0/k_eff> / <eta0> = kbar Dz^2; the medians lie in s tau0 < 0.1 kbar
    np.testing.assert_allclose(per["s_star"].values, kbar / np.nanmean(gstar["eta0"].isel(beta=0).values, axis=1),
                               rtol=1e-12)
    top = np.nanmax(r.medians["log10_s"].values, axis=1)
    assert np.all(top < np.log10(0.1 * kbar))
    # read as harmonic the window s tau0 < 0.1 reaches s tau_eff ~ 1 - 4, where eta_n ~ 1/s: kappa comes out wrong
    wrong = viscosity_rate_exponent(_as_harmonic(modes), _as_harmonic(gstar), n_bootstrap=0)
    assert wrong.kappa.value < KAPPA - 0.15


def test_median_viscosity_loss_slope_in_effective_units_equals_the_natural_harmonic_analysis():
    """k_eff / k = 0.01 for every packing: the Hertzian analysis is the harmonic one of the natural-unit ensemble."""
    hertz, g_hertz = _viscosity_data(7, k_eff=lambda dz: 0.01, kappa=0.3, eta0=1e4, s_break=np.inf)
    natural, g_natural = _viscosity_data(7, k_eff=None, kappa=0.3, eta0=1e4, s_break=np.inf)   # the same draws
    r = median_viscosity_loss_slope(hertz, g_hertz, n_bootstrap=5, seed=1)
    ref = median_viscosity_loss_slope(natural, g_natural, n_bootstrap=5, seed=1)
    assert r.contact_stiffness == pytest.approx(0.01, rel=1e-12) and ref.contact_stiffness == 1.0
    assert r.tau_star * r.contact_stiffness == pytest.approx(1e4, rel=1e-12)      # tau* / tau_eff = 1e4
    np.testing.assert_allclose(r.window, 0.01 * np.array([1e4 ** -0.75, 1e4 ** -0.25]), rtol=1e-12)
    for a, b in ((r.slope, ref.slope), (r.slope_median_eta, ref.slope_median_eta), (r.difference, ref.difference)):
        assert a.value == pytest.approx(b.value, abs=1e-9)
    assert r.difference.value > max(0.05, 5 * r.difference.error)   # eta_n ~ s^0.3 steepens G''
    # read as harmonic the window is omega tau_eff in 100 (1e4 / 0.01)^-[3/4, 1/4] = [0.003, 3]: into the band
    old = median_viscosity_loss_slope(_as_harmonic(hertz), _as_harmonic(g_hertz), n_bootstrap=0)
    assert abs(old.slope.value - ref.slope.value) > 0.05


def test_the_critical_regime_needs_tau_star_over_100_tau_eff():
    hertz, g_hertz = _viscosity_data(8, k_eff=lambda dz: 0.05, eta0=50.0)   # tau* = 50 tau_eff = 1000 tau0
    with pytest.raises(AnalysisError, match="tau\\* = 50 tau_eff leaves no critical regime"):
        median_viscosity_loss_slope(hertz, g_hertz, n_bootstrap=0)
    assert median_viscosity_loss_slope(_as_harmonic(hertz), _as_harmonic(g_hertz), n_bootstrap=0).tau_star > 100
    # modes and gstar of one study: both in k_eff, tau_eff, or both harmonic
    for analysis in (median_viscosity_loss_slope, viscosity_rate_exponent, relaxation_analysis):
        with pytest.raises(AnalysisError, match="different contact laws"):
            analysis(hertz, _as_harmonic(g_hertz), n_bootstrap=0)


# --------------------------------------------------------------------------- G_r(t) (relaxation)
RELAX_DZ = np.array([0.003, 0.01])
RELAX_STIFFNESS = 0.001


def _relaxation_data(seed, k_eff):
    """Modes with D(s) ~ s^-1/2 above s* tau_eff = Dz^2 and a band at s tau_eff in [0.5, 2]; gstar from them.

    G0, eta0 and eta_inf of each packing are those of its modes (eq. J, volume 1): the Prony
    series' G_e and eta_inf, and eta0 = G0^2 sum 1/(eta_n s_n^2), in the units of the data.
    """
    rng = np.random.default_rng(seed)

    def modes_of(a, k, b, dz, m):
        return {"eigenrate": sample_rates(rng, m, dz**2, 0.5, band=0.3, s_min=1e-9),
                "mode_viscosity": np.exp(0.5 * rng.standard_normal(m))}

    modes = make_modes(rng, dz_means=RELAX_DZ, n_packings=3, n_modes=800, modes_of=modes_of, k_eff=k_eff)
    s, eta = modes["eigenrate"].values[:, :, 0], modes["mode_viscosity"].values[:, :, 0]
    scal = {name: np.full(s.shape[:2] + (1,), np.nan) for name in ("G0", "eta0", "eta_inf")}
    for a, k in np.ndindex(*s.shape[:2]):
        ok = np.isfinite(s[a, k])
        if ok.any():
            pr = prony_series(s[a, k][ok], eta[a, k][ok], volume=1.0)
            scal["G0"][a, k, 0], scal["eta_inf"][a, k, 0] = pr.G_e, pr.eta_inf
            scal["eta0"][a, k, 0] = pr.G_e**2 * np.sum(1.0 / (eta[a, k][ok] * s[a, k][ok] ** 2))
    coords = {"pressure": modes["pressure"], "packing": modes["packing"], "beta": [1.0], "delta_z": modes["delta_z"]}
    gstar = xr.Dataset({n: (("pressure", "packing", "beta"), v) for n, v in scal.items()}, coords=coords)
    if k_eff is not None:
        gstar = _hertzian(gstar, k_eff)
    return modes, gstar


def test_relaxation_in_effective_units_fits_t_minus_half_between_tau_eff_and_tau_star():
    hertz, g_hertz = _relaxation_data(18, lambda dz: RELAX_STIFFNESS)
    natural, g_natural = _relaxation_data(18, None)                 # the same ensemble in k_eff, tau_eff
    # eta0 is the same in both units, G0 is k_eff G0 / k_eff: the data are those of one ensemble
    np.testing.assert_allclose(g_hertz["eta0"].values, g_natural["eta0"].values, rtol=1e-9)
    r = relaxation_analysis(hertz, g_hertz, n_bootstrap=10, seed=1)
    ref = relaxation_analysis(natural, g_natural, n_bootstrap=10, seed=1)
    assert r.contact_stiffness == pytest.approx(RELAX_STIFFNESS, rel=1e-12)
    assert r.tau_star * r.contact_stiffness == pytest.approx(ref.tau_star, rel=1e-9)   # tau* / tau_eff
    np.testing.assert_allclose(np.array(r.window) * RELAX_STIFFNESS, ref.window, rtol=1e-9)
    assert r.critical.attrs["units"] == "k_eff"
    # G_r - G0 ~ t^(-1/2) for tau_eff << t << tau*: recovered, as from the natural-unit ensemble
    assert abs(r.critical_exponent.value + 0.5) < 0.05
    assert r.critical_exponent.value == pytest.approx(ref.critical_exponent.value, abs=0.01)
    assert r.exponent.value == pytest.approx(ref.exponent.value, abs=0.01)
    np.testing.assert_allclose(r.critical_slopes, ref.critical_slopes, atol=0.01)   # every window variant
    # read as harmonic the windows start at t / tau_eff = (k_eff / k) (tau*/tau0)^a, (k_eff/k)^(3/4) = 1/180 of
    # the above: the early half (a, b) = (1/4, 1/2) reaches the plateau of the band at t ~ tau_eff
    old = relaxation_analysis(_as_harmonic(hertz), _as_harmonic(g_hertz), n_bootstrap=0)
    assert abs(old.critical_exponent.value - r.critical_exponent.value) > 0.05
    assert old.critical_slopes[2] > r.critical_slopes[2] + 0.2
