"""The non-affinity collapse, the eta_n-s_n correlation and G'' of gstar.nc in the units k_eff, tau_eff (issue 26).

Each synthetic ensemble obeys its law in the natural units of a non-harmonic
contact law (pipeline.analysis.units): the stored rates are s tau0 = s tau_eff (k_eff / k),
the moduli G / k = (G / k_eff)(k_eff / k); Gamma_n (eq. Gamma) is a ratio of
displacements and eta_n a viscosity, the same numbers in every unit. k_eff / k
differs between pressures by decades, as it does for Hertzian contacts near
jamming, so that the same data read as harmonic (what the analyses did before
they used k_eff) must fail to show the law. Where k_eff is one number per
pressure, the analysis must equal the harmonic analysis of the same ensemble
written in natural units (its twin).
"""

import numpy as np
import pytest
import xarray as xr

from pipeline.analysis.gstar import critical_loss_slope
from pipeline.analysis.relaxation import complex_modulus_from_modes, prony_series
from pipeline.analysis.spectrum import mode_viscosity_statistics, nonaffinity_collapse
from pipeline.errors import AnalysisError, CollapseError
from tests.synthetic import make_modes, sample_rates

HERTZ = 2.5


def _as_harmonic(ds):
    """The same dataset read as harmonic: what the analyses saw before they used k_eff."""
    out = ds.drop_vars("contact_stiffness")
    out.attrs = {}
    return out


def _stored(natural, stiffness):
    """The natural-unit ensemble ``natural`` (rates in 1/tau_eff) stored as a Hertzian modes.nc with k_eff / k."""
    out = natural.assign(eigenrate=natural["eigenrate"] * xr.DataArray(stiffness, dims=("pressure", "packing")))
    return out.assign_coords(contact_stiffness=(("pressure", "packing"), stiffness)).assign_attrs(
        contact_exponent=HERTZ)


# --------------------------------------------------------------------------- non-affinity (eq. Gamma, eq. nonaff)
PRESSURES = np.array([1e-4, 1e-3, 1e-2])   # p / k
C_NONAFF = 0.5


def _nonaffinity_data(seed, spread=0.05, n_packings=5):
    """Modes obeying eq. nonaff in natural units, 1/(Gamma^2 p/k_eff) = 0.5 + s tau_eff / (p/k_eff), and a band.

    k_eff / k = 2 (p/k)^(1/3) (Hertzian: k_eff ~ k delta^(1/2), p ~ k delta^(3/2)): 0.09 - 0.43, with a
    per-packing scatter ``spread``. Slow modes s tau_eff in [10^-5.5, 0.1] with 0.3 (natural log) scatter
    of y; a band at s tau_eff in [0.5, 2] (a quarter of the modes) with Gamma = 1, which does not scale.
    Returns the Hertzian dataset and k_eff / k (pressure, packing).
    """
    rng = np.random.default_rng(seed)
    stiffness = 2 * PRESSURES[:, None] ** (1 / 3) * (1 + spread * rng.standard_normal((PRESSURES.size, n_packings)))

    def modes_of(a, k, b, dz, m):
        p_nat = PRESSURES[a] / stiffness[a, k]                      # p / k_eff of this packing
        slow = 10 ** rng.uniform(-5.5, -1, m - m // 4)
        y = (C_NONAFF + slow / p_nat) * np.exp(0.3 * rng.standard_normal(slow.size))
        band = rng.uniform(0.5, 2.0, m // 4)
        return {"eigenrate": np.concatenate([slow, band]),
                "nonaffinity": np.concatenate([1 / np.sqrt(y * p_nat), np.ones(band.size)])}

    natural = make_modes(rng, dz_means=2 * np.sqrt(PRESSURES), n_packings=n_packings, n_modes=300,
                         modes_of=modes_of).assign_coords(pressure=PRESSURES)
    stiffness[0, -1] = np.nan   # make_modes' failed packing: no task file, no k_eff
    return natural, _stored(natural, stiffness), stiffness


def test_nonaffinity_collapse_in_effective_units_recovers_eq_nonaff():
    _, hertz, stiffness = _nonaffinity_data(21)
    res = nonaffinity_collapse(hertz, n_bootstrap=8, seed=2)
    # y = 1/(Gamma^2 p/k_eff) against x = s tau_eff/(p/k_eff) = s tau0/(p/k), for s tau_eff <= 0.1
    assert abs(res.constant.value / C_NONAFF - 1) < 0.15 and res.constant_resolved
    assert abs(res.slope.value - 1) < 0.05 and abs(res.amplitude.value - 1) < 0.2
    assert res.collapse_quality < 3 and res.dex_spread < 0.05
    np.testing.assert_allclose(res.contact_stiffness.values, np.nanmean(stiffness, axis=1), rtol=1e-12)
    assert "p/k_eff" in res.binned.attrs["long_name"]
    assert res.n_packings == int(np.isfinite(stiffness).sum())
    # read as harmonic: y = 1/(Gamma^2 p/k) is off by k_eff / k, a different amount at each pressure (0.7
    # decades over the three), and s tau0 <= 0.1 takes in the band of the two lowest pressures
    with pytest.raises(CollapseError, match=r"1/\(Gamma\^2 p\) against s/p does not collapse"):
        nonaffinity_collapse(_as_harmonic(hertz), n_bootstrap=0)


def test_nonaffinity_collapse_in_effective_units_equals_the_natural_harmonic_analysis():
    """One k_eff per pressure: the Hertzian collapse is the harmonic one of the twin at pressure p/k_eff."""
    natural, hertz, stiffness = _nonaffinity_data(22, spread=0.0)
    kbar = stiffness[:, 0]
    twin = natural.assign_coords(pressure=PRESSURES / kbar)       # p / k_eff, rates s tau_eff
    r = nonaffinity_collapse(hertz, n_bootstrap=5, seed=3)
    ref = nonaffinity_collapse(twin, n_bootstrap=5, seed=3)
    for a, b in ((r.constant, ref.constant), (r.amplitude, ref.amplitude), (r.slope, ref.slope)):
        assert a.value == pytest.approx(b.value, rel=1e-9) and a.error == pytest.approx(b.error, rel=1e-6)
    assert r.collapse_quality == pytest.approx(ref.collapse_quality, rel=1e-9)
    np.testing.assert_allclose(r.binned["log10_y"].values, ref.binned["log10_y"].values, rtol=1e-12)
    np.testing.assert_array_equal(r.plateau_modes.values, ref.plateau_modes.values)   # x < 1 in both units
    # the slow-mode cut is s tau_eff <= s_max: below the slowest band mode of every pressure nothing changes
    assert nonaffinity_collapse(hertz, s_max=0.3, n_bootstrap=0).slope.value == pytest.approx(r.slope.value)
    with pytest.raises(AnalysisError, match="needs the per-packing contact_stiffness"):
        nonaffinity_collapse(hertz.drop_vars("contact_stiffness"), n_bootstrap=0)


# --------------------------------------------------------------------------- the eta_n - s_n correlation
CORR_STIFFNESS = np.array([1e-4, 3e-3, 1e-1])   # k_eff / k of the three pressures


def _correlated_modes(seed, exponent):
    """eta_n = (s_n tau_eff)^exponent with a decade of scatter, s tau_eff log-uniform on [1e-3, 1] at every pressure."""
    rng = np.random.default_rng(seed)

    def modes_of(a, k, b, dz, m):
        s = 10 ** rng.uniform(-3, 0, m)
        return {"eigenrate": s, "mode_viscosity": s**exponent * np.exp(rng.standard_normal(m))}

    natural = make_modes(rng, dz_means=np.array([0.03, 0.1, 0.3]), n_packings=4, n_modes=300, modes_of=modes_of)
    stiffness = CORR_STIFFNESS[:, None] * (1 + 0.05 * rng.standard_normal((3, 4)))
    stiffness[0, -1] = np.nan
    return _stored(natural, stiffness)


def test_mode_viscosity_correlation_is_pooled_in_s_tau_eff():
    hertz = _correlated_modes(23, 0.3)
    st = mode_viscosity_statistics(hertz, n_bootstrap=20, n_permutations=50, seed=0)
    rho = st.spearman.values
    # one law eta_n(s tau_eff) at every pressure: pooling the pressures keeps the correlation of each
    assert np.all(rho > 0.3)
    assert st.spearman_pooled.value == pytest.approx(np.mean(rho), abs=0.03)
    assert 0 < st.spearman_pooled.error < 0.05
    # read as harmonic, s tau0 = s tau_eff k_eff/k ranks the modes of the stiff pressure as fast: the
    # pooled rho is diluted by the spread of log k_eff (1.5 decades^2 against 0.75 of log s tau_eff)
    old = mode_viscosity_statistics(_as_harmonic(hertz), n_bootstrap=0, n_permutations=0)
    assert old.spearman_pooled.value < st.spearman_pooled.value - 0.1
    np.testing.assert_allclose(old.spearman.values, rho, atol=0.03)   # within a pressure k_eff barely varies
    # eta_n independent of s_n: negligible in both
    null = mode_viscosity_statistics(_correlated_modes(24, 0.0), n_bootstrap=20, n_permutations=0, seed=0)
    assert null.uncorrelated


# --------------------------------------------------------------------------- G'' of gstar.nc (critical_loss_slope)
LOSS_DZ = np.array([0.003, 0.01])
LOSS_STIFFNESS = 0.001
OMEGA = np.logspace(-9, 2, 56)   # omega tau_eff


def _loss_data(seed, k_eff):
    """gstar.nc with G'' of eq. J from modes with D(s) ~ s^-1/2 above s* tau_eff = Dz^2 and a band.

    ``k_eff``: one k_eff / k for every packing (None: the natural-unit twin, harmonic). The stored
    frequencies are omega tau0 = omega tau_eff k_eff / k; G0, eta0, eta_inf those of the modes (eq. J,
    volume 1). Returns gstar.nc and the stored modes.nc.
    """
    rng = np.random.default_rng(seed)

    def modes_of(a, k, b, dz, m):
        return {"eigenrate": sample_rates(rng, m, dz**2, 0.5, band=0.3, s_min=1e-9),
                "mode_viscosity": np.exp(0.5 * rng.standard_normal(m))}

    modes = make_modes(rng, dz_means=LOSS_DZ, n_packings=3, n_modes=800, modes_of=modes_of)
    scale = 1.0 if k_eff is None else k_eff
    omega = OMEGA * scale
    s = modes["eigenrate"].values[:, :, 0] * scale
    eta = modes["mode_viscosity"].values[:, :, 0]
    loss = np.full(s.shape[:2] + (1, omega.size), np.nan)
    scal = {name: np.full(s.shape[:2] + (1,), np.nan) for name in ("G0", "eta0", "eta_inf")}
    for a, k in np.ndindex(*s.shape[:2]):
        ok = np.isfinite(s[a, k])
        if ok.any():
            loss[a, k, 0] = complex_modulus_from_modes(s[a, k][ok], eta[a, k][ok], omega, volume=1.0).imag
            pr = prony_series(s[a, k][ok], eta[a, k][ok], volume=1.0)
            g0 = scal["G0"][a, k, 0] = pr.G_e
            scal["eta_inf"][a, k, 0] = pr.eta_inf
            scal["eta0"][a, k, 0] = g0**2 * np.sum(1.0 / (eta[a, k][ok] * s[a, k][ok] ** 2))
    dims = ("pressure", "packing", "beta")
    gstar = xr.Dataset({"loss_modulus": (dims + ("omega",), loss), **{n: (dims, v) for n, v in scal.items()}},
                       coords={"pressure": modes["pressure"], "packing": modes["packing"], "beta": [1.0],
                               "omega": omega, "delta_z": modes["delta_z"]})
    if k_eff is None:
        return gstar, modes
    stiffness = np.full(modes["delta_z"].shape, k_eff)
    return (gstar.assign_coords(contact_stiffness=(("pressure", "packing"), stiffness)).assign_attrs(
        contact_exponent=HERTZ), _stored(modes, stiffness))


def test_critical_loss_slope_in_effective_units_equals_the_natural_harmonic_analysis():
    (hertz, _), (natural, _) = _loss_data(18, LOSS_STIFFNESS), _loss_data(18, None)   # one ensemble, two units
    np.testing.assert_allclose(hertz["eta0"].values, natural["eta0"].values, rtol=1e-9)   # viscosities: unchanged
    r = critical_loss_slope(hertz, n_bootstrap=10, seed=1)
    ref = critical_loss_slope(natural, n_bootstrap=10, seed=1)
    assert r.contact_stiffness == pytest.approx(LOSS_STIFFNESS, rel=1e-12) and ref.contact_stiffness == 1.0
    # tau* / tau_eff = <eta0> / <G0 / k_eff>, reported in tau0
    assert r.tau_star * r.contact_stiffness == pytest.approx(ref.tau_star, rel=1e-9) and ref.tau_star > 1e3
    assert r.exponent.value == pytest.approx(ref.exponent.value, abs=1e-6)
    np.testing.assert_allclose(r.slopes, ref.slopes, atol=1e-6)     # every window variant
    assert abs(r.exponent.value - 0.5) < 0.1                          # G'' ~ omega^(1/2) between 1/tau* and 1/tau_eff
    # read as harmonic tau* / tau0 is (k / k_eff) tau* / tau_eff and the windows (tau*/tau0)^-[b, a] in omega tau0
    # lie at omega tau_eff = (k/k_eff)^(1 - a) (tau*/tau_eff)^-a ...: 180 times higher at the upper end, in the band
    old = critical_loss_slope(_as_harmonic(hertz), n_bootstrap=0)
    assert old.tau_star == pytest.approx(r.tau_star, rel=1e-9)
    assert abs(old.exponent.value - r.exponent.value) > 0.05


def test_critical_loss_slope_needs_tau_star_over_100_tau_eff():
    hertz, _ = _loss_data(19, 0.05)
    low = hertz.isel(pressure=0, beta=0)                              # the pressure closest to jamming
    tau = float(np.nanmean(low["eta0"].values) / np.nanmean(low["G0"].values / 0.05))   # tau* / tau_eff
    short = hertz.assign(eta0=hertz["eta0"] * (50.0 / tau))          # tau* = 50 tau_eff = 1000 tau0
    with pytest.raises(AnalysisError, match=r"tau\* = 50 tau_eff leaves no critical regime"):
        critical_loss_slope(short, n_bootstrap=0)
    with pytest.raises(AnalysisError, match="needs the per-packing contact_stiffness"):
        critical_loss_slope(hertz.drop_vars("contact_stiffness"), n_bootstrap=0)


# --------------------------------------------------------------------------- the report's texts


def _outcomes(hertzian):
    """Outcomes of five analyses on the Hertzian ensembles above, or on harmonic ones (natural-unit twins)."""
    from pipeline import report as rp
    from pipeline.analyses import run_order
    from pipeline.analysis.mode_viscosity import viscosity_rate_exponent
    from pipeline.analysis.relaxation import relaxation_analysis

    corr = _correlated_modes(23, 0.3)
    g_corr = xr.Dataset({"G0": (("pressure", "packing", "beta"), corr["contact_stiffness"].values[..., None]),
                         "eta0": (("pressure", "packing", "beta"), 1 / corr["delta_z"].values[..., None] ** 2)},
                        coords={"pressure": corr["pressure"], "packing": corr["packing"], "beta": [1.0],
                                "contact_stiffness": corr["contact_stiffness"]}, attrs=corr.attrs)
    if hertzian:
        gstar, modes = _loss_data(18, LOSS_STIFFNESS)
        nonaff = _nonaffinity_data(21)[1]
    else:
        gstar, modes = _loss_data(18, None)
        natural, _, stiffness = _nonaffinity_data(22, spread=0.0)
        nonaff = natural.assign_coords(pressure=PRESSURES / stiffness[:, 0])
        corr, g_corr = _as_harmonic(corr), _as_harmonic(g_corr)
    run = {"nonaffinity": nonaffinity_collapse(nonaff, n_bootstrap=4, seed=2),
           "mode_viscosity": mode_viscosity_statistics(corr, n_bootstrap=5, n_permutations=0),
           "loss_slope": critical_loss_slope(gstar, n_bootstrap=5, seed=1),
           "relaxation": relaxation_analysis(modes, gstar, n_bootstrap=5, seed=1),
           "mode_rate": viscosity_rate_exponent(corr, g_corr, n_bootstrap=5, seed=1)}
    out = {sp.name: rp.AnalysisOutcome(sp.name, "not run", reason="not in this test") for sp in run_order()}
    out.update({name: rp.AnalysisOutcome(name, "ok", result) for name, result in run.items()})
    return out, rp.summary_dict(out)


def test_texts_name_the_units_of_the_mode_analyses():
    from pipeline import report_text as tx

    o, summ = _outcomes(True)
    table = "\n".join(row[0] for row in tx.table_rows(o, summ, HERTZ))
    assert "slope of 1/(Gamma^2 p/k_eff) against s/p" in table and "plateau of 1/(Gamma^2 p/k_eff)" in table
    d = {name: tx.details(o[name], HERTZ) for name in ("nonaffinity", "mode_viscosity", "loss_slope", "relaxation")}
    assert "modes with s tau_eff < p/k_eff per packing" in d["nonaffinity"]
    assert "Spearman(eta_n, s_n tau_eff) per pressure" in d["mode_viscosity"]
    ls, rr = o["loss_slope"].result, o["relaxation"].result
    assert f"({ls.tau_star * ls.contact_stiffness:.3g} tau_eff)" in d["loss_slope"]
    assert "G''/k_eff over omega tau_eff in (tau*/tau_eff)^-[b, a]" in d["loss_slope"]
    assert f"({rr.tau_star * rr.contact_stiffness:.3g} tau_eff)" in d["relaxation"]
    assert "t/tau_eff in (tau*/tau_eff)^[a, b]" in d["relaxation"]
    rate = "\n".join(tx.mode_rate_section(o, summ))
    assert "over s* < s tau_eff < 0.1" in rate and "modes in s* < s tau_eff < 0.1" in rate
    # harmonic ensembles: the harmonic wording, no k_eff or tau_eff anywhere
    o, summ = _outcomes(False)
    texts = ["\n".join(row[0] for row in tx.table_rows(o, summ)), "\n".join(tx.mode_rate_section(o, summ)),
             *(tx.details(v) for v in o.values())]
    assert not any("k_eff" in t or "tau_eff" in t for t in texts)
    assert "over s* < s tau0 < 0.1" in texts[1] and "slope of 1/(Gamma^2 p) against s/p" in texts[0]
