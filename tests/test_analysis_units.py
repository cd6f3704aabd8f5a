"""The natural units k_eff, tau_eff of a contact law other than the harmonic one (pipeline.analysis.units).

A synthetic dataset obeys the harmonic scaling ansatz in the units k_eff and
tau_eff = tau0 k / k_eff, with k_eff / k = 5 Delta z (it varies tenfold over the
pressures): the analyses must recover the ansatz's exponents from it, and the
same data read as harmonic (no contact_exponent attribute) must not.
"""


import numpy as np
import pytest

from pipeline.analysis.critical import local_exponents
from pipeline.analysis.gstar import collapse_exponents, delta_z_scaling, quasistatic_scaling, rescale_gstar
from pipeline.analysis.selection import distance_to_jamming
from pipeline.analysis.spectrum import dos_collapse
from pipeline.analysis.units import effective_stiffness, ensemble_stiffness
from pipeline.datasets import dos_from_counts
from pipeline.errors import AnalysisError
from tests.synthetic import LAM, MU, count_files, make_gstar, make_modes, sample_rates


def _k_eff(dz):
    return 5.0 * dz


def _as_harmonic(ds):
    out = ds.drop_vars("contact_stiffness")
    out.attrs = {}
    return out


def test_collapse_in_effective_units_recovers_the_ansatz_and_harmonic_units_do_not():
    gstar = make_gstar(np.random.default_rng(2), k_eff=_k_eff)
    res = collapse_exponents(gstar, n_bootstrap=4, seed=3)
    for est, true in ((res.mu, MU), (res.lambda_, LAM)):
        assert abs(est.value - true) < 0.05 and abs(est.value - true) < 4 * est.error + 0.01
    assert res.quality < 5
    # read as harmonic, G ~ Dz^(mu + 1) and omega ~ Dz^(lambda + 1): a different (or no) collapse
    try:
        wrong = collapse_exponents(_as_harmonic(gstar), n_bootstrap=0, mu_grid=np.linspace(0.2, 3.0, 15),
                                   lambda_grid=np.linspace(0.6, 4.4, 20))
        assert abs(wrong.mu.value - MU) > 0.5
    except AnalysisError:  # CollapseError is one: no collapse at all in the wrong units
        pass
    scaled = rescale_gstar(gstar, MU, LAM)
    assert "k_eff" in scaled["storage_scaled"].attrs["long_name"]
    # the rescaled curves of the smallest and largest Delta z coincide where both are defined (one master curve)
    x = np.log10(scaled["x"].transpose("pressure", "omega").values)
    y = np.log10(scaled["storage_scaled"].transpose("pressure", "omega").values)
    lo, hi = x[-1], x[1]
    xs = np.linspace(max(lo.min(), hi.min()), min(lo.max(), hi.max()), 5)
    assert np.allclose(np.interp(xs, lo, y[-1]), np.interp(xs, hi, y[1]), atol=0.1)


def test_quasistatic_and_local_exponents_in_effective_units():
    gstar = make_gstar(np.random.default_rng(7), k_eff=_k_eff)
    res = quasistatic_scaling(gstar)
    assert abs(res.mu.value - MU) < 0.05 and abs(res.lambda_.value - LAM) < 0.07
    assert abs(quasistatic_scaling(_as_harmonic(gstar)).mu.value - (MU + 1)) < 0.05  # G0 ~ k_eff Dz^mu
    local = local_exponents(gstar, n_particles=1024, variants_delta_z=(), n_bootstrap=0).values
    # tau* / tau_eff ~ Dz^-lambda and G0 / k_eff ~ Dz^mu, with Delta z ~ p^(1/2) in this dataset
    assert np.nanmedian(local["G0"]) == pytest.approx(MU / 2, abs=0.05)
    assert np.nanmedian(local["tau_star"]) == pytest.approx(-LAM / 2, abs=0.05)


def test_sqrt_p_is_the_overlap_scale_p_over_k_eff():
    gstar = make_gstar(np.random.default_rng(1), k_eff=_k_eff)
    dist = distance_to_jamming(gstar.isel(beta=0), "sqrt_p")
    k = gstar["contact_stiffness"].values
    p = gstar["pressure"].values[:, None]
    expected = np.where(np.isfinite(gstar["delta_z"].values), np.sqrt(p / k), np.nan)
    np.testing.assert_allclose(dist, expected, rtol=1e-15)
    harmonic = distance_to_jamming(_as_harmonic(gstar).isel(beta=0), "sqrt_p")
    assert np.array_equal(harmonic, np.where(np.isfinite(expected), np.sqrt(p) + 0 * k, np.nan), equal_nan=True)


def test_harmonic_datasets_are_not_rescaled_and_missing_k_eff_is_refused():
    gstar = make_gstar(np.random.default_rng(3))
    assert effective_stiffness(gstar) is None and ensemble_stiffness(gstar) is None
    hertz = make_gstar(np.random.default_rng(3), k_eff=_k_eff)
    np.testing.assert_allclose(ensemble_stiffness(hertz), np.nanmean(hertz["contact_stiffness"].values, axis=1))
    with pytest.raises(AnalysisError, match="needs the per-packing contact_stiffness"):
        collapse_exponents(hertz.drop_vars("contact_stiffness"), n_bootstrap=0)
    mixed = hertz.assign_attrs(contact_exponent="2,2.5")
    with pytest.raises(AnalysisError, match="mixes contact laws"):
        quasistatic_scaling(mixed)
    bad = hertz.assign_coords(contact_stiffness=-hertz["contact_stiffness"])
    with pytest.raises(AnalysisError, match="must be positive"):
        quasistatic_scaling(bad)


def test_z_iso_distance_asks_the_dataset_dimension():
    gstar = make_gstar(np.random.default_rng(4))
    dz = gstar["delta_z"].values
    n = gstar["n_particles"].values
    np.testing.assert_allclose(distance_to_jamming(gstar, "z-z_iso"), dz + 2 / n, rtol=1e-14)
    spheres = gstar.assign_attrs(dim=3)   # z_c - z_iso = 2 (d - 1) / N' = 4 / N'
    np.testing.assert_allclose(distance_to_jamming(spheres, "z-z_iso"), dz + 4 / n, rtol=1e-14)
    with pytest.raises(AnalysisError, match="dim attribute"):
        distance_to_jamming(gstar.assign_attrs(dim=4), "z-z_iso")


def test_delta_z_against_p_over_k_eff():
    """In the synthetic ensemble Delta z = 2 p^(1/2) with p the overlap scale: p / k_eff restores exponent 1/2."""
    hertz = make_gstar(np.random.default_rng(8), k_eff=_k_eff)
    kbar = np.nanmean(hertz["contact_stiffness"].values, axis=1)
    lab = hertz.assign_coords(pressure=hertz["pressure"].values * kbar)   # p/k = (p/k_eff) k_eff/k
    res = delta_z_scaling(lab, n_bootstrap=0)
    assert res.exponent.value == pytest.approx(0.5, abs=0.01)
    np.testing.assert_allclose(res.table["p_over_k_eff"].values, hertz["pressure"].values, rtol=1e-12)
    # read as harmonic the same ensemble has Delta z ~ (p/k)^(1/3), since p/k ~ Delta z^3 here
    assert delta_z_scaling(_as_harmonic(lab), n_bootstrap=0).exponent.value == pytest.approx(1 / 3, abs=0.01)


# --------------------------------------------------------------------------- D(s) in (p / k_eff)^(1/2) (issue 26)
#: Delta z per pressure and the exponents of the synthetic D(s) (eq. dos: s* tau_eff ~ Delta z^lambda').
DOS_DZ = np.array([0.03, 0.06, 0.12, 0.24])
DOS_DP, DOS_LP = 0.47, 1.9
DOS_BINS = 30
DOS_FIT = {"s_max": 0.3, "plateau_x_min": 10.0}


def _hertzian_modes(seed):
    """Eigenrates of the 2D Hertzian scaling: k_eff / k = 5 Delta z and p / k_eff = (Delta z / 2)^2.

    So k_eff ~ p^(1/3) and (p / k_eff)^(1/2) ~ Delta z, as in Hertzian disks
    (k_eff ~ delta^(1/2), p ~ k_eff delta); the lab pressure p / k ~ Delta z^3.
    """
    rng = np.random.default_rng(seed)
    modes = make_modes(rng, dz_means=DOS_DZ, n_packings=8, n_modes=800, k_eff=_k_eff,
                       modes_of=lambda a, k, b, dz, m: {"eigenrate": sample_rates(rng, m, dz**DOS_LP, DOS_DP)})
    dz = modes["delta_z"].values.copy()
    dz[~np.isfinite(modes["eigenrate"].values).any(axis=(2, 3))] = np.nan   # the failed task
    return modes.assign_coords(delta_z=(("pressure", "packing"), dz),
                               pressure=_k_eff(DOS_DZ) * (DOS_DZ / 2) ** 2)


def _per_packing_counts(modes):
    """The dos.nc of per-packing bin counts that dos tasks of the same modes merge to (datasets.dos_from_counts)."""
    s = modes["eigenrate"].transpose("pressure", "packing", "beta", "mode").values
    lo, hi = np.nanmin(s) / 1.001, np.nanmax(s) * 1.001
    edges = np.logspace(np.log10(lo), np.log10(hi), DOS_BINS + 1)
    files, grid = count_files(modes, edges)
    out = dos_from_counts(files, grid, DOS_BINS, lo, hi, delta_z=modes["delta_z"].values,
                          n_particles=modes["n_particles"].values, contact_stiffness=modes["contact_stiffness"].values)
    return out.assign_attrs(modes.attrs).drop_vars(["dos", "mode_count"]), (lo, hi)


def test_dos_collapse_in_sqrt_p_over_k_eff_from_every_source_recovers_lambda_prime():
    """The D(s) lambda' in (p / k_eff)^(1/2) is lambda' in Delta z here, from eigenrates and per-packing counts.

    The Hertz study's D(s) comes from per-packing counts (spectrum slicing); in (p/k)^(1/2) ~ Delta z^(3/2)
    instead the same collapse gives lambda' / (3/2) (1.31 for the study's lambda' ~ 1.95).
    """
    modes = _hertzian_modes(seed=4)
    counts, s_range = _per_packing_counts(modes)
    p = modes["pressure"].values[:, None]
    k = modes["contact_stiffness"].values
    expected = np.nanmean(np.where(np.isfinite(modes["delta_z"].values), np.sqrt(p / k), np.nan), axis=1)
    np.testing.assert_allclose(expected, DOS_DZ / 2, rtol=0.03)   # (p / k_eff)^(1/2) ~ Delta z by construction
    kw = {"distance": "sqrt_p", "n_bootstrap": 4, "seed": 3, **DOS_FIT}
    a = dos_collapse(modes, n_bins=DOS_BINS, s_range=s_range, **kw)
    b = dos_collapse(counts, **kw)
    assert (a.source, b.source) == ("eigenrates", "packing counts")
    for res in (a, b):   # the distance each source puts on the binned D(s): the per-packing mean of (p/k_eff)^(1/2)
        np.testing.assert_allclose(res.dos["delta_z"].values, expected, rtol=1e-12)
    assert abs(a.lambda_prime.value - DOS_LP) < 0.3 and abs(a.Delta_prime.value - DOS_DP) < 0.05
    np.testing.assert_allclose([b.Delta_prime.value, b.lambda_prime.value],
                               [a.Delta_prime.value, a.lambda_prime.value], rtol=1e-9)
