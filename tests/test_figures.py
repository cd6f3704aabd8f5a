"""Tests of pipeline.figures on small synthetic datasets (the schema of pipeline.datasets)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr
from matplotlib.axes import Axes

from pipeline import analysis as an
from pipeline import figures as fg
from pipeline.datasets import density_of_states
from pipeline.errors import AnalysisError

PRESSURES = np.array([1e-2, 1e-3, 1e-4])
DZ = np.array([0.25, 0.1, 0.03])
BETAS = np.array([0.0, 0.1, 1.0, 10.0])
N_PACK, N_MODE = 2, 60


def _kv_series(omega, s, eta):
    """G* of a series of Kelvin-Voigt elements (eq. J with volume 1)."""
    J = (1.0 / eta[None, :] / (s[None, :] + 1j * omega[:, None])).sum(axis=1)
    return 1.0 / J


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(7)
    omega = np.logspace(-5, 2, 22)
    shape = (PRESSURES.size, N_PACK, BETAS.size)
    gp = np.full(shape + (omega.size,), np.nan)
    gpp = np.full_like(gp, np.nan)
    s = np.full(shape + (N_MODE,), np.nan)
    eta = np.full_like(s, np.nan)
    gam = np.full_like(s, np.nan)
    scal = {n: np.full(shape, np.nan) for n in ("G0", "eta0", "G_inf", "eta_inf")}
    for a, (p, dz) in enumerate(zip(PRESSURES, DZ)):
        for j in range(N_PACK):
            for b, beta in enumerate(BETAS):
                if beta != 1.0 and a != 1:
                    continue  # the beta sweep lives at one pressure, like a study's
                rates = np.sort(np.concatenate([dz**2 * np.exp(rng.uniform(0, np.log(1 / dz**2), N_MODE - 1)),
                                                [1.0]])) * max(beta, 1e-3) ** 0.5
                visc = np.exp(rng.normal(0.0, 0.5, N_MODE))
                g = _kv_series(omega, rates, visc)
                gp[a, j, b], gpp[a, j, b] = g.real, g.imag
                s[a, j, b], eta[a, j, b] = rates, visc
                gam[a, j, b] = 1.0 / np.sqrt(p * (1.0 + rates / p))
                pr = an.prony_series(rates, visc, volume=1.0)
                scal["G0"][a, j, b] = pr.G_e
                scal["eta0"][a, j, b] = float(np.sum(1.0 / (visc * rates**2)) / np.sum(1.0 / (visc * rates)) ** 2)
                scal["G_inf"][a, j, b] = pr.G_inf
                scal["eta_inf"][a, j, b] = pr.eta_inf
    dims4 = ("pressure", "packing", "beta", "omega")
    coords = {"pressure": PRESSURES, "packing": np.arange(N_PACK), "beta": BETAS,
              "delta_z": (("pressure", "packing"), np.repeat(DZ[:, None], N_PACK, axis=1))}
    gstar = xr.Dataset({"storage_modulus": (dims4, gp), "loss_modulus": (dims4, gpp),
                        **{n: (("pressure", "packing", "beta"), v) for n, v in scal.items()}},
                       coords={**coords, "omega": omega})
    dimsm = ("pressure", "packing", "beta", "mode")
    modes = xr.Dataset({"eigenrate": (dimsm, s), "mode_viscosity": (dimsm, eta), "nonaffinity": (dimsm, gam)},
                       coords={**coords, "mode": np.arange(N_MODE)})
    dos = density_of_states(modes["eigenrate"], 20, 1e-5, 10.0)
    return gstar, modes, dos


def _n_lines(ax):
    assert isinstance(ax, Axes)
    return len(ax.lines)


def test_regimes_six_lines_and_asymptotes(data):
    gstar, _, _ = data
    ax = fg.plot_regimes(gstar)
    assert _n_lines(ax) == 6
    # the quasistatic asymptote is G0 of the packing closest to jamming (smallest Delta z)
    g0_line = ax.lines[2].get_ydata()
    assert np.allclose(g0_line, float(gstar["G0"].isel(pressure=2, packing=0).sel(beta=1.0)))
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"


def test_gstar_and_collapse_line_counts(data):
    gstar, _, _ = data
    ax = fg.plot_gstar(gstar)
    assert _n_lines(ax) == 2 * PRESSURES.size + 1
    # what is drawn: the ensemble means of G' and G'' against omega, largest Delta z (pressure 0) first
    g = gstar.sel(beta=1.0)
    for line, name in zip(ax.lines[:2], ("storage_modulus", "loss_modulus")):
        np.testing.assert_array_equal(line.get_xdata(), gstar["omega"].values)
        np.testing.assert_allclose(line.get_ydata(), np.mean(g[name].values[0], axis=0), rtol=1e-14)
    ax = fg.plot_gstar_collapse(gstar, 1.0, 2.0)
    assert _n_lines(ax) == 2 * PRESSURES.size + 2
    # the rescaled abscissa is omega / Delta z^lambda, restricted to omega < 0.3
    x = ax.lines[0].get_xdata()
    assert x.max() < 0.3 / DZ.max() ** 2 * (1 + 1e-12)


def test_dos_plots(data):
    _, _, dos = data
    ax = fg.plot_dos(dos)
    assert _n_lines(ax) == PRESSURES.size + 1
    # the first line is D(s) of the largest Delta z (pressure 0) at beta = 1, bins with modes only
    d = dos.sel(beta=1.0).isel(pressure=0)
    drawn = np.asarray(ax.lines[0].get_ydata(), float)
    np.testing.assert_array_equal(ax.lines[0].get_xdata(), d["s"].values)
    have = d["mode_count"].values >= 1
    np.testing.assert_allclose(drawn[have], d["dos"].values[have], rtol=1e-14)
    assert np.all(np.isnan(drawn[~have]))
    ax = fg.plot_dos_collapse(dos, 0.5, 2.0, s_max=0.1)
    assert _n_lines(ax) == PRESSURES.size
    # first line: the largest Delta z, x = s / Delta z^2, y = s^(1/2) D(s), only s <= 0.1
    x, y = ax.lines[0].get_xdata(), ax.lines[0].get_ydata()
    s = x * DZ[0] ** 2
    d = dos["dos"].sel(beta=1.0).isel(pressure=0).values
    ok = np.isfinite(y)
    assert ok.any() and s[ok].max() <= 0.1
    assert np.allclose(y[ok], np.sqrt(s[ok]) * d[ok])


def test_nonaffinity_plots(data):
    _, modes, _ = data
    ax = fg.plot_nonaffinity(modes, rescaled=False)
    assert _n_lines(ax) == PRESSURES.size
    ax = fg.plot_nonaffinity(modes, s_max=0.1)
    assert _n_lines(ax) == PRESSURES.size + 1  # + slope-one guide
    fit = an.nonaffinity_collapse(modes, n_bootstrap=3, min_per_bin=2, n_bins=8)
    ax = fg.plot_nonaffinity(modes, s_max=0.1, fit=fit)
    assert _n_lines(ax) == PRESSURES.size + 2
    # rescaled data follow 1/(Gamma^2 p) = 1 + s/p exactly here
    x, y = ax.lines[0].get_xdata(), ax.lines[0].get_ydata()
    assert np.allclose(y, 1 + x)


def test_mode_viscosities(data):
    _, modes, _ = data
    assert _n_lines(fg.plot_mode_viscosities(modes)) == PRESSURES.size


def test_beta_sweep_plots(data):
    gstar, modes, _ = data
    bc = an.beta_crossover(gstar, modes, min_count=1, s_max=1.0, n_bins=15, max_quality=np.inf)
    n_b = BETAS.size
    assert _n_lines(fg.plot_beta_dos(bc)) == n_b + 1
    assert _n_lines(fg.plot_beta_dos(bc, rescaled=True)) == n_b - 1  # beta = 0 has no D/beta
    assert _n_lines(fg.plot_beta_gstar(gstar, pressure=bc.pressure)) == 2 * n_b
    ax = fg.plot_beta_viscosities(bc)
    assert _n_lines(ax) == 2 + 2  # eta0, eta_inf and their fits


def test_relaxation_modulus(data):
    _, modes, _ = data
    gr = an.relaxation_modulus(modes, np.logspace(-1, 5, 30), volume=1.0, beta=1.0)
    ax = fg.plot_relaxation_modulus(gr, delta_z=xr.DataArray(DZ, dims="pressure", coords={"pressure": PRESSURES}))
    assert _n_lines(ax) == PRESSURES.size + 1
    assert "Delta z" in ax.lines[0].get_label()


def test_ax_is_respected(data):
    gstar, modes, dos = data
    a1, a2 = fg.new_axes(2)
    assert fg.plot_gstar(gstar, ax=a2) is a2
    assert fg.plot_dos(dos, ax=a1) is a1
    assert len(a1.figure.axes) == 2 and a1.figure is a2.figure
    assert len(a2.lines) == 2 * PRESSURES.size + 1 and len(a1.lines) == PRESSURES.size + 1


def test_missing_beta_raises(data):
    gstar, _, _ = data
    with pytest.raises(AnalysisError, match="beta = 0.5"):
        fg.plot_gstar(gstar, beta=0.5)


RESPONSE_JSON = {"meta": {}, "gstar": [
    {"N": 256, "pressure": 1e-3, "beta": 1.0, "results": [
        {"method": "direct", "time": 0.2, "max_rel_error": 0.0, "status": "ok"},
        {"method": "amg", "time": 0.9, "max_rel_error": 3e-9, "status": "ok"},
        {"method": "spsolve", "time": 5.0, "status": "skipped", "reason": "budget", "extrapolated": True},
        {"method": "krylov", "status": "failed", "reason": "SolverError: no convergence"}]},
    {"N": 1024, "pressure": 1e-3, "beta": 1.0, "results": [
        {"method": "direct", "time": 1.1, "max_rel_error": 0.0, "status": "ok"},
        {"method": "amg", "time": 2.0, "max_rel_error": 1e-8, "status": "ok"}]},
    {"N": 16384, "pressure": 1e-5, "status": "failed", "reason": "packing: UnjammedError"}]}
MODES_JSON = {"cases": [{"n": 256, "pressure": 1e-3, "beta": 1.0, "methods": {
    "dense": {"time": 0.3, "n_modes": 500}, "lobpcg": {"time": 0.8, "worst_relerr": 2e-9},
    "shift-invert": {"failed": "ConvergenceError: no"}}}]}


def test_benchmark_points_and_chart(tmp_path):
    path = tmp_path / "response.json"
    path.write_text(json.dumps(RESPONSE_JSON))
    pts = fg.benchmark_points([path, MODES_JSON])
    assert len(pts) == 6 + 1 + 3
    ok = {(p["source"], p["method"], p["N"]) for p in pts if p["ok"]}
    assert ("response", "amg", 1024) in ok and ("modes", "dense", 256) in ok
    bad = [p for p in pts if not p["ok"]]
    assert {p["method"] for p in bad} == {"spsolve", "krylov", "packing", "shift-invert"}
    assert all(p["reason"] for p in bad)
    ax = fg.plot_benchmark(path, source="response")
    # direct and amg (successes, one marker line each) + one line of timed failures (spsolve)
    assert _n_lines(ax) == 3
    texts = " ".join(t.get_text() for t in ax.texts)
    assert "krylov" in texts and "no convergence" in texts
    ax2 = fg.new_axes()
    assert fg.plot_benchmark(MODES_JSON, ax=ax2) is ax2 and _n_lines(ax2) == 2
    assert fg.save_figure(ax, tmp_path / "bench.png").stat().st_size > 1000


def test_a_redrawn_figure_has_the_same_bytes_and_no_version_metadata(tmp_path):
    from pipeline.figures import new_axes, pareto_front, save_figure

    def draw():
        ax = new_axes()
        ax.loglog([1, 10, 100], [1, 3, 9], "o-")
        return ax
    a, b = save_figure(draw(), tmp_path / "a.png"), save_figure(draw(), tmp_path / "b.png")
    assert a.read_bytes() == b.read_bytes()
    assert b"Software" not in a.read_bytes() and b"matplotlib" not in a.read_bytes().lower()
    pts = [{"time": 1.0, "error": 1e-6}, {"time": 2.0, "error": 1e-3}, {"time": 3.0, "error": 0.0}]
    assert [p["time"] for p in pareto_front(pts)] == [1.0, 3.0]


def test_dos_plots_of_a_dos_nc_with_per_packing_counts(data):
    """A dos.nc made from dos tasks also holds (pressure, packing, beta, s) counts: the figures draw D(s) alone."""
    _, _, dos = data
    counts = xr.DataArray(np.ones((PRESSURES.size, N_PACK) + dos["mode_count"].sel(beta=1.0).shape[1:]),
                          dims=("pressure", "packing", "s"))
    with_packings = dos.assign(packing_mode_count=counts.expand_dims(beta=dos["beta"].values, axis=2))
    ax = fg.plot_dos(with_packings)
    assert _n_lines(ax) == PRESSURES.size + 1
    np.testing.assert_array_equal(ax.lines[0].get_ydata(), fg.plot_dos(dos).lines[0].get_ydata())
    assert _n_lines(fg.plot_dos_collapse(with_packings, 0.5, 2.0, s_max=0.1)) == PRESSURES.size


def _hertzian(ds, stiffness):
    """``ds`` labelled as a dataset of alpha = 2.5 with k_eff / k = ``stiffness[a]`` at pressure a (issue 26)."""
    k = np.repeat(np.asarray(stiffness, float)[:, None], ds.sizes["packing"], axis=1)
    return ds.assign_coords(contact_stiffness=(("pressure", "packing"), k)).assign_attrs(contact_exponent=2.5)


def test_nonaffinity_plot_is_drawn_in_the_units_of_the_fit(data):
    """Issue 26: for a non-harmonic law, 1/(Gamma^2 p/k_eff) against s tau_eff/(p/k_eff), cut at s tau_eff."""
    _, modes, _ = data
    stiffness = np.array([0.8, 0.5, 0.2])
    hertz = _hertzian(modes, stiffness)
    ax = fg.plot_nonaffinity(hertz, s_max=0.1)
    assert ax.get_ylabel() == r"$1/(\Gamma^2 p/k_{\rm eff})$" and "tau_{\\rm eff}" in ax.get_xlabel()
    # per pressure: y = (k_eff/k) / (Gamma^2 p/k) = (k_eff/k)(1 + x), the modes with s tau_eff <= 0.1
    drawn = 0
    for a, p in enumerate(PRESSURES):
        rates = modes["eigenrate"].sel(beta=1.0).isel(pressure=a, packing=0).values
        lines = [ln for ln in ax.lines if ln.get_label().startswith(f"p/k = {p:.2g} ")]
        assert len(lines) == (np.sum(rates / stiffness[a] <= 0.1) > 0)
        for ln in lines:
            x, y = ln.get_xdata(), ln.get_ydata()
            assert np.allclose(y, stiffness[a] * (1 + x)) and x.size == np.sum(rates / stiffness[a] <= 0.1)
            drawn += 1
    assert drawn == PRESSURES.size
    # harmonic: the same axes as before
    ax = fg.plot_nonaffinity(modes, s_max=0.1)
    assert ax.get_ylabel() == r"$1/(\Gamma^2 p/k)$"
    assert np.allclose(ax.lines[0].get_ydata(), 1 + ax.lines[0].get_xdata())
    assert fg.plot_nonaffinity(hertz, rescaled=False).get_xlabel() == r"$s\tau_0$"   # raw: the stored rates


def test_critical_relaxation_is_labelled_by_the_units_of_its_fit(data):
    """Issue 26: G_r and G_r - G0 in k, or both in k_eff when the fit was of (G_r - G0)/k_eff."""
    import dataclasses

    gstar, modes, _ = data
    r = an.relaxation_analysis(modes, gstar, n_bootstrap=0)
    ax = fg.plot_critical_relaxation(r)
    assert ax.get_ylabel() == "$G/k$"
    mean = r.gr.sel(pressure=r.pressure).isel(beta=0).mean("packing", skipna=True).values
    np.testing.assert_array_equal(ax.lines[0].get_ydata(), mean)
    # a result in the natural units of another contact law (k_eff / k = 0.01): both data lines in k_eff
    crit = r.critical.copy(data=r.critical.values / 0.01)
    crit.attrs = {"units": "k_eff", "long_name": "ensemble mean (G_r(t) - G0) / k_eff"}
    hertz = dataclasses.replace(r, critical=crit, contact_stiffness=0.01)
    ax = fg.plot_critical_relaxation(hertz)
    assert ax.get_ylabel() == r"$G/k_{\rm eff}$"
    np.testing.assert_allclose(ax.lines[0].get_ydata(), mean / 0.01, rtol=1e-12)
    np.testing.assert_array_equal(ax.lines[1].get_ydata(), crit.values)
