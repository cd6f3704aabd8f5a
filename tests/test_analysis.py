"""Analyses recover known exponents from synthetic datasets and fail loudly otherwise.

The synthetic datasets have the exact schema of ``gstar.nc`` / ``modes.nc``
(pipeline.datasets), NaN padding and a failed packing included, and are built
from known exponents with noise.
"""

import math

import numpy as np
import pytest
import xarray as xr

from pipeline import analysis as an
from pipeline.collapse import Curve, collapse_quality
from pipeline.errors import AnalysisError, CollapseError
from pipeline.errors import JamrheoError

MU, LAM = 1.05, 1.95
DZ = np.array([0.02, 0.04, 0.08, 0.16, 0.32])


def _per_packing_coords(dz):
    n_p, n_k = dz.shape
    return {
        "pressure": ("pressure", (dz.mean(axis=1) / 2) ** 2),
        "packing": ("packing", np.arange(n_k)),
        "delta_z": (("pressure", "packing"), dz),
        "phi": (("pressure", "packing"), 0.842 + 0 * dz),
        "n_particles": (("pressure", "packing"), np.full(dz.shape, 100.0)),
    }


def make_gstar(rng, *, dz_means=DZ, n_packings=6, betas=(1.0,), mu=MU, lam=LAM, master=None,
               noise=0.05, omega=np.logspace(-6, 1, 36)):
    """gstar.nc-like dataset: G* = A Dz^mu F(omega / Dz^lambda), F(x) = (1 + i x)^(mu/lambda).

    ``master(a) -> F`` may give a different master curve per pressure index a.
    The last packing of the first pressure is a failed task (all NaN).
    """
    n_p, n_k, n_b, n_w = len(dz_means), n_packings, len(betas), omega.size
    dz = dz_means[:, None] * (1 + 0.03 * rng.standard_normal((n_p, n_k)))
    gs = np.full((n_p, n_k, n_b, n_w), np.nan, complex)
    scal = {k: np.full((n_p, n_k, n_b), np.nan) for k in ("G0", "eta0", "G_inf", "eta_inf")}
    delta = mu / lam
    for a in range(n_p):
        F = (lambda x: (1 + 1j * x) ** delta) if master is None else master(a)
        for k in range(n_k):
            amp = 1 + noise * rng.standard_normal()
            x = omega / dz[a, k] ** lam
            g = amp * dz[a, k] ** mu * F(x) * (1 + noise * rng.standard_normal(n_w))
            gs[a, k, :] = g
            scal["G0"][a, k] = amp * dz[a, k] ** mu
            scal["eta0"][a, k] = amp * dz[a, k] ** (mu - lam) * delta
            scal["G_inf"][a, k], scal["eta_inf"][a, k] = 1.0, 1.0
    gs[0, -1] = np.nan
    for v in scal.values():
        v[0, -1] = np.nan
    dims4 = ("pressure", "packing", "beta", "omega")
    dims3 = dims4[:3]
    coords = _per_packing_coords(dz)
    coords.update(beta=("beta", np.array(betas, float)), omega=("omega", omega))
    data = {"storage_modulus": (dims4, gs.real), "loss_modulus": (dims4, gs.imag),
            "residual": (dims4, np.zeros(gs.shape))}
    data.update({k: (dims3, v) for k, v in scal.items()})
    return xr.Dataset(data, coords=coords)


def sample_rates(rng, n, s_star, dprime, *, band=0.3, s_min=1e-7):
    """Eigenrates of one packing with D(s) = A s^-Delta' x^2/(1+x^2), x = s/s*, on [s_min, 1].

    The amplitude A is independent of s* (exact scaling form of eq. dos), so
    the number of slow modes depends on s*; the remaining modes (a fraction
    ``band`` as s* -> 0) form a fast band on [0.5, 2].
    """
    grid = np.logspace(np.log10(s_min), 0, 4000)
    x = grid / s_star
    pdf = grid ** -dprime * x**2 / (1 + x**2)
    cdf = np.concatenate([[0], np.cumsum(0.5 * (pdf[1:] + pdf[:-1]) * np.diff(grid))])
    full = (1 - s_min ** (1 - dprime)) / (1 - dprime)       # the integral for s* -> 0
    n_slow = int(round(n * (1 - band) * cdf[-1] / full))
    slow = np.interp(rng.random(n_slow), cdf / cdf[-1], grid)
    fast = rng.uniform(0.5, 2.0, n - n_slow)
    return np.sort(np.concatenate([slow, fast]))


def make_modes(rng, *, dz_means, n_packings=8, betas=(1.0,), modes_of=None, n_modes=500):
    """modes.nc-like dataset; ``modes_of(a, k, b, dz) -> dict`` gives eigenrate etc. of one packing.

    Packings have different mode counts (NaN padding); the last packing of the
    first pressure failed.
    """
    n_p, n_k, n_b = len(dz_means), n_packings, len(betas)
    dz = dz_means[:, None] * (1 + 0.02 * rng.standard_normal((n_p, n_k)))
    m_max = n_modes + 20
    names = ("eigenrate", "mode_viscosity", "shear_coupling", "nonaffinity")
    arr = {nm: np.full((n_p, n_k, n_b, m_max), np.nan) for nm in names}
    for a, k, b in np.ndindex(n_p, n_k, n_b):
        if a == 0 and k == n_k - 1:
            continue
        m = n_modes + int(rng.integers(0, 20))
        vals = modes_of(a, k, b, dz[a, k], m)
        order = np.argsort(vals["eigenrate"])
        for nm in names:
            arr[nm][a, k, b, :m] = np.asarray(vals.get(nm, np.ones(m)))[order]
    coords = _per_packing_coords(dz)
    coords.update(beta=("beta", np.array(betas, float)), mode=("mode", np.arange(m_max)))
    dims = ("pressure", "packing", "beta", "mode")
    return xr.Dataset({nm: (dims, v) for nm, v in arr.items()}, coords=coords)


# ----------------------------------------------------------------------------- collapse measure

def test_houdayer_hartmann_quality_is_one_for_noise_and_large_for_offsets():
    rng = np.random.default_rng(1)
    x = np.linspace(0, 1, 200)
    curves = [Curve(x + 0.003 * j, np.sin(3 * (x + 0.003 * j)) + 0.01 * rng.standard_normal(200),
                    np.full(200, 0.01)) for j in range(4)]
    assert 0.6 < collapse_quality(curves) < 1.6
    shifted = [Curve(c.x, c.y + 0.1 * j, c.dy) for j, c in enumerate(curves)]
    assert collapse_quality(shifted) > 50


# ----------------------------------------------------------------------------- G* collapse

def test_collapse_exponents_recovers_mu_lambda():
    gstar = make_gstar(np.random.default_rng(2))
    res = an.collapse_exponents(gstar, n_bootstrap=4, seed=3)
    for est, true in ((res.mu, MU), (res.lambda_, LAM), (res.Delta, MU / LAM)):
        assert abs(est.value - true) < 0.05
        assert 0 < est.error < 0.1
        assert abs(est.value - true) < 4 * est.error + 0.01
    assert res.quality < 5
    assert res.bootstrap.shape == (4, 2)
    scaled = an.rescale_gstar(gstar, res.mu.value, res.lambda_.value)
    assert set(scaled.data_vars) == {"x", "storage_scaled", "loss_scaled"}


def test_collapse_exponents_bootstrap_is_reproducible_with_seed():
    gstar = make_gstar(np.random.default_rng(4), dz_means=DZ[1:])
    a = an.collapse_exponents(gstar, n_bootstrap=3, seed=11, regrid=False)
    b = an.collapse_exponents(gstar, n_bootstrap=3, seed=11, regrid=False)
    assert np.array_equal(a.bootstrap, b.bootstrap)


def test_collapse_exponents_raises_on_random_master_curves():
    deltas = [0.2, 0.8, 0.35, 0.65, 0.5]
    amps = [1.0, 3.0, 0.5, 2.0, 0.3]
    gstar = make_gstar(np.random.default_rng(5),
                       master=lambda a: (lambda x: amps[a] * (1 + 1j * x) ** deltas[a]))
    with pytest.raises(CollapseError, match="does not collapse"):
        an.collapse_exponents(gstar, n_bootstrap=0)


def test_collapse_exponents_raises_on_too_few_pressures_and_missing_beta():
    gstar = make_gstar(np.random.default_rng(6), dz_means=DZ[:1])
    with pytest.raises(AnalysisError, match="at least two pressures"):
        an.collapse_exponents(gstar, n_bootstrap=0)
    with pytest.raises(AnalysisError, match="beta = 0.5 is not in the dataset"):
        an.collapse_exponents(make_gstar(np.random.default_rng(6)), beta=0.5, n_bootstrap=0)
    assert issubclass(CollapseError, JamrheoError) and issubclass(AnalysisError, JamrheoError)


def test_quasistatic_scaling_recovers_exponents():
    res = an.quasistatic_scaling(make_gstar(np.random.default_rng(7)))
    assert abs(res.mu.value - MU) < 0.05 and abs(res.mu.value - MU) < 4 * res.mu.error
    assert abs(res.lambda_minus_mu.value - (LAM - MU)) < 0.05
    assert abs(res.lambda_.value - LAM) < 0.07
    with pytest.raises(AnalysisError, match="at least 3"):
        an.quasistatic_scaling(make_gstar(np.random.default_rng(7), dz_means=DZ[:2]))


def test_fit_power_law_error_bar_is_honest():
    rng = np.random.default_rng(8)
    x = np.logspace(-3, 0, 12)
    hits = 0
    for _ in range(200):
        y = 2 * x**0.7 * (1 + 0.05 * rng.standard_normal(x.size))
        fit = an.fit_power_law(x, y, 0.05 * 2 * x**0.7)
        hits += abs(fit.exponent.value - 0.7) < fit.exponent.error
    assert 0.55 < hits / 200 < 0.85      # ~68 % coverage of a one-sigma error


# ----------------------------------------------------------------------------- D(s)

DZ_DOS = np.array([0.03, 0.06, 0.12, 0.24])
DP, LP = 0.47, 1.9


def test_dos_collapse_recovers_delta_prime_lambda_prime():
    rng = np.random.default_rng(9)
    modes = make_modes(rng, dz_means=DZ_DOS, n_packings=10, n_modes=1000,
                       modes_of=lambda a, k, b, dz, m: {"eigenrate": sample_rates(rng, m, dz**LP, DP)})
    res = an.dos_collapse(modes, n_bootstrap=5, seed=1, s_max=0.3, plateau_x_min=10.0)
    assert abs(res.Delta_prime.value - DP) < 0.04
    assert abs(res.lambda_prime.value - LP) < 0.25
    assert 0 < res.Delta_prime.error < 0.05 and 0 < res.lambda_prime.error < 0.2
    assert abs(res.lambda_prime.value - LP) < 3 * res.lambda_prime.error + 0.02
    assert res.quality < 5 and res.n_plateau_points >= 3
    assert set(res.dos.data_vars) >= {"dos", "mode_count"}


def test_dos_collapse_raises_without_collapse_and_with_one_pressure():
    rng = np.random.default_rng(10)
    wrong = [0.1, 0.9, 0.2, 0.8]
    s_stars = [1e-3, 1e-2, 1e-4, 3e-2]
    modes = make_modes(rng, dz_means=DZ_DOS, modes_of=lambda a, k, b, dz, m: {
        "eigenrate": sample_rates(rng, m, s_stars[a], wrong[a])})
    with pytest.raises(CollapseError, match="does not collapse"):
        an.dos_collapse(modes, n_bootstrap=0, s_max=0.3)
    with pytest.raises(AnalysisError, match="two pressures"):
        an.dos_collapse(modes.isel(pressure=[1]), n_bootstrap=0)


# ----------------------------------------------------------------------------- non-affinity

def _nonaff_modes(rng, c, tilt=0.0):
    pressures = np.array([1e-4, 1e-3, 1e-2])

    def modes_of(a, k, b, dz, m):
        p = pressures[a]
        s = 10 ** rng.uniform(-5.5, 0, m)
        y = (c + s / p) * np.exp(0.3 * rng.standard_normal(m)) * (p / 1e-3) ** tilt
        return {"eigenrate": s, "nonaffinity": 1 / np.sqrt(y * p)}

    modes = make_modes(rng, dz_means=2 * np.sqrt(pressures), n_packings=4, n_modes=300, modes_of=modes_of)
    return modes.assign_coords(pressure=pressures)


def test_nonaffinity_collapse_recovers_constant_and_slope():
    res = an.nonaffinity_collapse(_nonaff_modes(np.random.default_rng(11), c=0.5), n_bootstrap=8, seed=2)
    assert abs(res.constant.value / 0.5 - 1) < 0.15
    assert abs(res.slope.value - 1) < 0.05 and abs(res.amplitude.value - 1) < 0.2
    assert 0 < res.slope.error < 0.05
    assert res.collapse_quality < 3 and res.constant_resolved
    # without the constant (no pre-stress) c is reported as unresolved
    zero = an.nonaffinity_collapse(_nonaff_modes(np.random.default_rng(11), c=0.0), n_bootstrap=3)
    assert not zero.constant_resolved and math.isnan(zero.constant.error)
    assert abs(zero.slope.value - 1) < 0.05


def test_nonaffinity_collapse_raises_on_pressure_offsets():
    with pytest.raises(CollapseError):
        an.nonaffinity_collapse(_nonaff_modes(np.random.default_rng(12), c=0.5, tilt=0.5), n_bootstrap=0)


# ----------------------------------------------------------------------------- mode viscosities

@pytest.mark.parametrize("exponent", [0.0, 0.3])
def test_mode_viscosity_statistics_detects_correlation(exponent):
    rng = np.random.default_rng(13)

    def modes_of(a, k, b, dz, m):
        s = 10 ** rng.uniform(-4, 0, m)
        return {"eigenrate": s, "mode_viscosity": s**exponent * np.exp(rng.standard_normal(m))}

    st = an.mode_viscosity_statistics(make_modes(rng, dz_means=DZ_DOS[:2], n_packings=4, n_modes=200,
                                                 modes_of=modes_of), n_bootstrap=20, n_permutations=100, seed=0)
    rho, err, p = st.spearman.values, st.spearman_error.values, st.permutation_p.values
    assert np.all(err > 0)
    if exponent == 0:
        assert np.all(np.abs(rho) < 4 * err) and np.all(p > 0.001)
        assert np.allclose(st.log10_spread, 1 / math.log(10), rtol=0.1)   # sigma of ln eta = 1
    else:
        assert np.all(rho > 0.3) and np.all(p < 0.02)
    dens = st.histogram.isel(pressure=0)
    assert float((dens * (dens.log10_eta[1] - dens.log10_eta[0])).sum()) == pytest.approx(1.0)


# ----------------------------------------------------------------------------- beta crossover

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
    res = an.beta_crossover(gstar, modes, 0.063)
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
        an.beta_crossover(gstar, modes, 0.063)


def test_beta_zero_check():
    rng = np.random.default_rng(16)
    gstar = make_gstar(rng, betas=(0.0, 1.0), noise=0.0)
    w = gstar["omega"]
    exact = gstar["G0"].sel(beta=0.0) * (1 + 1j * w)
    gstar["storage_modulus"].loc[{"beta": 0.0}] = exact.real
    gstar["loss_modulus"].loc[{"beta": 0.0}] = exact.imag * (1 + 1e-3 * (w > 1))
    chk = an.beta_zero_check(gstar)
    assert chk.max_relative_deviation == pytest.approx(1e-3, rel=0.01)
    assert chk.n_packings == gstar.sizes["pressure"] * gstar.sizes["packing"] - 1
    with pytest.raises(AnalysisError, match="beta = 0"):
        an.beta_zero_check(gstar.sel(beta=[1.0]))


# ----------------------------------------------------------------------------- G_r(t)

def test_prony_two_modes_closed_form():
    s1, s2, e1, e2 = 0.1, 2.0, 3.0, 0.5
    a1, a2 = 1 / e1, 1 / e2
    pr = an.prony_series([s2, s1], [e2, e1], volume=1.0)
    z = (a1 * s2 + a2 * s1) / (a1 + a2)
    G_e = 1 / (a1 / s1 + a2 / s2)
    G_inf = (a1 * s1 + a2 * s2) / (a1 + a2) ** 2
    assert pr.rates == pytest.approx([z], rel=1e-12)
    assert pr.G_e == pytest.approx(G_e, rel=1e-12)
    assert pr.moduli == pytest.approx([G_inf - G_e], rel=1e-10)
    t = np.array([0.0, 1.0, 10.0])
    assert pr.relaxation_modulus(t) == pytest.approx(G_e + (G_inf - G_e) * np.exp(-z * t), rel=1e-10)
    # one mode: a Kelvin-Voigt element, G_r = G_n (+ eta_n delta(t))
    one = an.prony_series([s1], [e1], volume=2.0)
    assert one.G_e == pytest.approx(2.0 * e1 * s1) and one.moduli.size == 0


def test_prony_series_matches_eq_J_and_is_monotone():
    rng = np.random.default_rng(17)
    s = 10 ** rng.uniform(-5, 0, 400)
    eta = np.exp(rng.standard_normal(400))
    pr = an.prony_series(s, eta, volume=3.0)
    omega = np.logspace(-7, 2, 50)
    direct = an.complex_modulus_from_modes(s, eta, omega, volume=3.0)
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
    gr = an.relaxation_modulus(modes, t, volume=1.0)
    assert gr.dims == ("pressure", "packing", "beta", "t")
    assert np.isnan(gr[0, -1]).all() and np.isfinite(gr[1]).all()
    mean = gr.isel(pressure=1, beta=0).mean("packing")
    slope = an.local_log_slope(mean, dim="t")
    mid = slope.sel(t=slice(1e1, 3e2))
    assert float(mid.max()) < -0.4 and float(mid.min()) > -0.6
    lo, hi, decades = an.slope_window(t, mean.values, (-0.6, -0.4))
    assert lo < 1e1 and hi > 3e2 and decades > 1.5
    assert abs(float(slope[-1])) < 0.05                        # plateau G0 at long times


def test_summary_has_required_names():
    gstar = make_gstar(np.random.default_rng(19))
    out = an.summary(collapse=an.collapse_exponents(gstar, n_bootstrap=2, regrid=False),
                     quasistatic=an.quasistatic_scaling(gstar))
    need = {"mu", "lambda", "Delta", "Delta_prime", "lambda_prime", "eta0_beta_exponent", "eta_inf_beta_exponent"}
    assert need <= set(out)
    assert all(set(v) == {"value", "error"} for v in out.values())
    assert math.isfinite(out["mu"]["value"]) and math.isnan(out["Delta_prime"]["value"])


def test_cell_volume_from_gstar_inverts_eq_J():
    rng = np.random.default_rng(20)
    vol = 37.0

    def modes_of(a, k, b, dz, m):
        return {"eigenrate": 10 ** rng.uniform(-3, 0, m), "mode_viscosity": np.exp(rng.standard_normal(m))}

    modes = make_modes(rng, dz_means=DZ[:2], n_packings=3, n_modes=50, modes_of=modes_of)
    gstar = make_gstar(rng, dz_means=DZ[:2], n_packings=3)
    for a, k in np.ndindex(2, 3):
        s, eta = modes.eigenrate.values[a, k, 0], modes.mode_viscosity.values[a, k, 0]
        ok = np.isfinite(s)
        pr = an.prony_series(s[ok], eta[ok], volume=vol) if ok.any() else None
        gstar["G0"][a, k, 0] = pr.G_e if pr else np.nan
        gstar["eta_inf"][a, k, 0] = pr.eta_inf if pr else np.nan
    v = an.cell_volume_from_gstar(modes, gstar)
    good = np.isfinite(v.volume.values)
    assert good.sum() == 5
    assert np.allclose(v.volume.values[good], vol) and np.all(v.mismatch.values[good] < 1e-12)
    gr = an.relaxation_modulus(modes, [1e6], volume=v.volume)
    assert np.allclose(gr.isel(t=-1, beta=0).values[good], gstar["G0"].isel(beta=0).values[good], rtol=1e-6)
