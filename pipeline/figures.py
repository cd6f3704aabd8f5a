"""The paper's figures, drawn from a study's datasets and analysis results.

Every ``plot_*`` function takes its data first, draws on ``ax`` (a new
figure with the Agg backend when ``ax`` is None) and returns the axes, so the
functions compose into multi-panel figures. Nothing here computes fits: the
numbers come from :mod:`pipeline.analysis`. Units are k = tau0 = 1 (moduli in
k, viscosities in k tau0, rates and frequencies in 1/tau0, times in tau0,
pressure p/k). Axes are logarithmic. Colours run with Delta z (or beta) on
the viridis map; dashed lines are the paper's guides.

Figures (paper numbering): :func:`plot_regimes` (Fig. 2c),
:func:`plot_gstar` and :func:`plot_gstar_collapse` (Fig. 4a, b),
:func:`plot_dos` and :func:`plot_dos_collapse` (Fig. 5a, b),
:func:`plot_nonaffinity` (Fig. 6), :func:`plot_beta_dos` (Fig. 7a),
:func:`plot_beta_gstar` and :func:`plot_beta_viscosities` (Fig. 7b and its
inset), :func:`plot_beta_local_slopes` (their local slopes, with the exact
beta -> infinity limit of eta_inf in :func:`plot_beta_viscosities`),
:func:`plot_delta_z_scaling` (the scaling variable Delta z against p),
:func:`plot_relaxation_modulus` (G_r(t), the t^(-1/2) regime),
:func:`plot_critical_relaxation` (G_r - G0 and its fit),
:func:`plot_mode_viscosities` (eta_n against s_n) and :func:`plot_benchmark`
(speed against accuracy of the solvers, from the benchmark JSON files). A
finite-size study adds :func:`plot_delta_z_sizes` (Delta z(p) per size),
:func:`plot_finite_size_collapse` (N Delta z against p N^2) and
:func:`plot_extrapolation` (an exponent against N^(-omega) and its limit).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from pipeline.analysis import rescale_gstar, select_beta
from pipeline.analysis.units import effective_stiffness
from pipeline.errors import AnalysisError
from pipeline.storage import atomic_path

logger = logging.getLogger(__name__)

__all__ = [
    "new_axes", "plot_regimes", "plot_gstar", "plot_gstar_collapse", "plot_dos", "plot_dos_collapse",
    "plot_nonaffinity", "plot_mode_viscosities", "plot_beta_dos", "plot_beta_gstar", "plot_beta_viscosities",
    "plot_beta_local_slopes", "plot_delta_z_scaling", "plot_relaxation_modulus", "plot_critical_relaxation",
    "benchmark_points", "plot_benchmark", "save_figure", "plot_delta_z_sizes", "plot_finite_size_collapse",
    "plot_extrapolation", "plot_collapse_landscape", "plot_exponents_against_paper", "plot_contact_thresholds",
    "plot_weak_contacts", "pareto_front", "plot_benchmark_sizes", "plot_local_exponent_sizes", "plot_tau_star_sizes",
    "PNG_METADATA",
]

#: Relative error plotted for exact references (error 0) on the log axis.
ERROR_FLOOR = 1e-16


# --------------------------------------------------------------------------- helpers

def new_axes(ncols=1, *, figsize=None):
    """A new Agg figure with ``ncols`` axes side by side (one Axes or a list)."""
    fig = Figure(figsize=figsize or (5.2 * ncols, 4.2), layout="constrained")
    FigureCanvasAgg(fig)  # draws without pyplot and without switching matplotlib's global backend
    axes = [fig.add_subplot(1, ncols, i + 1) for i in range(ncols)]
    return axes[0] if ncols == 1 else axes


def _axes(ax):
    return new_axes() if ax is None else ax


#: PNG metadata: none (matplotlib writes its version as "Software"; a date or version would make every
#: redrawn figure differ in bytes from the same data, issue 20).
PNG_METADATA = {"Software": None}


def save_figure(ax_or_fig, path, *, dpi=120) -> Path:
    """Write the figure of ``ax_or_fig`` to ``path`` (PNG) atomically; the same figure gives the same bytes.

    No metadata (:data:`PNG_METADATA`) and a fixed ``svg.hashsalt`` (the ids of an SVG), so a figure
    redrawn from unchanged data shows no diff in version control.
    """
    import matplotlib

    fig = ax_or_fig if isinstance(ax_or_fig, Figure) else ax_or_fig.figure
    path = Path(path)
    with matplotlib.rc_context({"svg.hashsalt": "jamrheo", "path.simplify": True}), atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, metadata=PNG_METADATA)
    return path


def _colours(n):
    cmap = colormaps["viridis"]
    return [cmap(v) for v in (np.linspace(0.0, 0.9, n) if n > 1 else [0.0])]


def _mean_dz(ds):
    dz = ds["delta_z"]
    return dz.mean("packing", skipna=True) if "packing" in dz.dims else dz


def _guide(ax, x0, y0, slope, decades, label, *, ls="--"):
    """Dashed power law ``y0 (x/x0)^slope`` over ``decades`` decades from x0."""
    x = np.array([x0, x0 * 10.0**decades])
    (line,) = ax.plot(x, y0 * (x / x0) ** slope, ls=ls, color="0.3", lw=1.0, label=label)
    return line


def _finite_positive(*arrays):
    ok = np.ones(np.shape(arrays[0]), bool)
    for a in arrays:
        a = np.asarray(a, float)
        ok &= np.isfinite(a) & (a > 0)
    return ok


def _log_axes(ax, xlabel, ylabel, *, legend=True, title=None):
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=9)
    if legend and ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, frameon=False)
    return ax


def _anchor(x, y, frac=0.25):
    """A point inside the data range (a fraction into the log range of x) for a guide."""
    ok = _finite_positive(x, y)
    x, y = np.asarray(x, float)[ok], np.asarray(y, float)[ok]
    if x.size == 0:
        return None
    lx = np.log10(x)
    i = int(np.argmin(np.abs(lx - (lx.min() + frac * (lx.max() - lx.min())))))
    return float(x[i]), float(y[i]), float(lx.max() - lx.min())


# --------------------------------------------------------------------------- Fig. 2c

def plot_regimes(gstar: xr.Dataset, *, pressure=None, packing=0, beta=1.0, ax=None):
    """Fig. 2c: G' and G'' of one packing with its quasistatic and affine asymptotes.

    Draws G' (open) and G'' (filled) against omega, and the four asymptotes
    ``G0``, ``eta0 omega`` (quasistatic regime, omega tau* << 1) and ``G_inf``,
    ``eta_inf omega`` (affine regime, omega tau0 >> 1) of the dataset: six
    lines. ``pressure`` defaults to the one with the smallest ensemble-mean
    Delta z (the paper's packing has z = 4.03).
    """
    ax = _axes(ax)
    g = select_beta(gstar, beta)
    if pressure is None:
        dz = _mean_dz(g).values
        if not np.isfinite(dz).any():
            raise AnalysisError("plot_regimes: no finite delta_z in the dataset")
        pressure = float(g["pressure"].values[int(np.nanargmin(dz))])
    one = g.sel(pressure=pressure, method="nearest").isel(packing=packing)
    w = one["omega"].values
    gp, gpp = one["storage_modulus"].values, one["loss_modulus"].values
    ax.plot(w, gp, "o-", mfc="none", color="C0", ms=4, label="G'")
    ax.plot(w, gpp, "o-", color="C3", ms=4, label="G''")
    g0, eta0, ginf, etainf = (float(one[n]) for n in ("G0", "eta0", "G_inf", "eta_inf"))
    ax.plot(w, np.full_like(w, g0), ":", color="C0", label=f"G0 = {g0:.3g}")
    ax.plot(w, eta0 * w, ":", color="C3", label=f"eta0 omega, eta0 = {eta0:.3g}")
    ax.plot(w, np.full_like(w, ginf), "-.", color="C0", label=f"G_inf = {ginf:.3g}")
    ax.plot(w, etainf * w, "-.", color="C3", label=f"eta_inf omega, eta_inf = {etainf:.3g}")
    data = np.concatenate([gp[_finite_positive(gp)], gpp[_finite_positive(gpp)]])
    if data.size:
        ax.set_ylim(data.min() / 3, data.max() * 3)
    if g0 > 0 and eta0 > 0:  # the regimes: quasistatic | critical | affine
        ax.axvspan(w.min(), g0 / eta0, color="0.9", zorder=0)
    if ginf > 0 and etainf > 0:
        ax.axvspan(ginf / etainf, w.max(), color="0.95", zorder=0)
    dz = float(one["delta_z"]) if "delta_z" in one.coords else float("nan")
    return _log_axes(ax, r"$\omega\tau_0$", r"$G'/k,\ G''/k$",
                     title=f"one packing, p/k = {pressure:g}, $\\Delta z$ = {dz:.3g}, $\\beta$ = {beta:g}")


# --------------------------------------------------------------------------- Fig. 4

def _ensemble_gstar(g):
    gp = g["storage_modulus"].mean("packing", skipna=True)
    gpp = g["loss_modulus"].mean("packing", skipna=True)
    return gp, gpp


def plot_gstar(gstar: xr.Dataset, *, beta=1.0, ax=None):
    """Fig. 4a: ensemble-mean G' (open) and G'' (filled) against omega, one colour per Delta z.

    Two lines per pressure with data plus a slope-1 guide.
    """
    ax = _axes(ax)
    g = select_beta(gstar, beta)
    gp, gpp = _ensemble_gstar(g)
    dz = _mean_dz(g).values
    w = g["omega"].values
    order = [a for a in np.argsort(-np.nan_to_num(dz, nan=-1)) if np.isfinite(gp.values[a]).any()]
    for c, a in zip(_colours(len(order)), order):
        ax.plot(w, gp.values[a], "o-", mfc="none", ms=3.5, color=c, lw=0.8, label=f"$\\Delta z$ = {dz[a]:.3g}")
        ax.plot(w, gpp.values[a], "o-", ms=3.5, color=c, lw=0.8)
    if order:
        a = order[-1]
        anc = _anchor(w, gpp.values[a], 0.05)
        if anc:
            _guide(ax, anc[0], anc[1] / 3, 1.0, min(3.0, anc[2] / 2), "slope 1")
    return _log_axes(ax, r"$\omega\tau_0$", r"$G'/k$ (open), $G''/k$ (filled)", title=f"$\\beta$ = {beta:g}")


def plot_gstar_collapse(gstar: xr.Dataset, mu, lambda_, *, beta=1.0, omega_max=0.3, ax=None):
    """Fig. 4b: the critical collapse ``(G*/k)/Delta z^mu`` against ``omega tau0/Delta z^lambda``.

    Uses :func:`pipeline.analysis.gstar.rescale_gstar` for ``omega tau0 < omega_max``
    (the fit window of sec. III B). Two lines per pressure plus the slope-1
    and slope-Delta (= mu/lambda) guides.
    """
    ax = _axes(ax)
    r = rescale_gstar(gstar, float(mu), float(lambda_), beta=beta)
    keep = r["omega"].values < omega_max
    r = r.isel(omega=keep).transpose("pressure", "omega")
    dz = r["delta_z"].values
    order = [a for a in np.argsort(-np.nan_to_num(dz, nan=-1))
             if np.isfinite(r["storage_scaled"].values[a]).any()]
    for c, a in zip(_colours(len(order)), order):
        x = r["x"].values[a]
        ax.plot(x, r["storage_scaled"].values[a], "o", mfc="none", ms=3.5, color=c, label=f"$\\Delta z$ = {dz[a]:.3g}")
        ax.plot(x, r["loss_scaled"].values[a], "o", ms=3.5, color=c)
    delta = float(mu) / float(lambda_)
    if order:
        xs = np.concatenate([r["x"].values[a] for a in order])
        ys = np.concatenate([r["loss_scaled"].values[a] for a in order])
        ok = _finite_positive(xs, ys)
        if ok.any():
            xs, ys = xs[ok], ys[ok]
            lo, hi = np.log10(xs.min()), np.log10(xs.max())
            x1 = 10 ** (lo + 0.1 * (hi - lo))
            y1 = float(np.interp(np.log10(x1), np.log10(np.sort(xs)), np.log10(ys[np.argsort(xs)])))
            _guide(ax, x1, 10**y1 / 3, 1.0, min(3.0, 0.4 * (hi - lo)), "slope 1", ls=(0, (2, 2)))
            x2 = 10 ** (lo + 0.6 * (hi - lo))
            y2 = float(np.interp(np.log10(x2), np.log10(np.sort(xs)), np.log10(ys[np.argsort(xs)])))
            _guide(ax, x2, 10**y2 * 2, delta, 0.35 * (hi - lo), f"slope $\\Delta$ = {delta:.2f}", ls=(0, (6, 3)))
    return _log_axes(ax, r"$\omega\tau_0/\Delta z^{\lambda}$", r"$(G^*/k)/\Delta z^{\mu}$",
                     title=f"$\\mu$ = {float(mu):.3g}, $\\lambda$ = {float(lambda_):.3g}, "
                           f"$\\omega\\tau_0$ < {omega_max:g}")


# --------------------------------------------------------------------------- Fig. 5

def _dos_slice(dos, beta):
    """D(s) over (pressure, s) at ``beta``; a dos.nc of dos tasks also holds per-packing counts, not drawn."""
    d = select_beta(dos, beta) if "beta" in dos.dims else dos
    return d.drop_dims("packing", errors="ignore").transpose("pressure", "s")


def plot_dos(dos: xr.Dataset, *, beta=1.0, min_count=1, ax=None):
    """Fig. 5a: ensemble-averaged D(s) per Delta z with a slope -1/2 guide (D ~ s^-Delta').

    ``dos`` is ``dos.nc`` or the ``dos`` of a :class:`~pipeline.analysis.spectrum.DosCollapse`;
    bins with fewer than ``min_count`` modes are not drawn. One line per
    pressure plus the guide.
    """
    ax = _axes(ax)
    d = _dos_slice(dos, beta)
    s = d["s"].values
    D = np.where(d["mode_count"].values >= min_count, d["dos"].values, np.nan)
    dz = d["delta_z"].values if "delta_z" in d.coords else np.full(D.shape[0], np.nan)
    order = [a for a in np.argsort(-np.nan_to_num(dz, nan=-1)) if _finite_positive(D[a]).any()]
    for c, a in zip(_colours(len(order)), order):
        ax.plot(s, D[a], "o-", ms=3, lw=0.8, color=c, label=f"$\\Delta z$ = {dz[a]:.3g}")
    if order:
        anc = _anchor(s, D[order[-1]], 0.35)
        if anc:
            _guide(ax, anc[0], anc[1] * 3, -0.5, min(3.0, anc[2] / 3), "slope -1/2")
    return _log_axes(ax, r"$s\tau_0$", r"$D(s)/\tau_0$", title=f"$\\beta$ = {beta:g}")


def plot_dos_collapse(dos: xr.Dataset, Delta_prime, lambda_prime, *, beta=1.0, s_max=None, min_count=1, ax=None):
    """Fig. 5b: ``s^Delta' D(s)`` against ``s / Delta z^lambda'`` (one line per pressure).

    ``s_max`` (e.g. the fit's 0.1) drops the fast band that does not scale.
    """
    ax = _axes(ax)
    d = _dos_slice(dos, beta)
    s = d["s"].values
    D = np.where(d["mode_count"].values >= min_count, d["dos"].values, np.nan)
    if s_max is not None:
        D = np.where(s[None, :] <= s_max, D, np.nan)
    dz = d["delta_z"].values
    order = [a for a in np.argsort(-np.nan_to_num(dz, nan=-1)) if _finite_positive(D[a]).any() and dz[a] > 0]
    for c, a in zip(_colours(len(order)), order):
        ax.plot(s / dz[a] ** float(lambda_prime), s ** float(Delta_prime) * D[a], "o-", ms=3, lw=0.8, color=c,
                label=f"$\\Delta z$ = {dz[a]:.3g}")
    return _log_axes(ax, r"$s\tau_0/\Delta z^{\lambda'}$", r"$(s\tau_0)^{\Delta'} D(s)/\tau_0$",
                     title=f"$\\Delta'$ = {float(Delta_prime):.3g}, $\\lambda'$ = {float(lambda_prime):.3g}")


# --------------------------------------------------------------------------- Fig. 6

def plot_nonaffinity(modes: xr.Dataset, *, beta=1.0, packing=0, s_max=None, rescaled=True, fit=None, ax=None):
    """Fig. 6: non-affinity of the modes of one packing per pressure (no ensemble averaging).

    ``rescaled=True`` (the paper's figure): ``1/(Gamma^2 p/k)`` against
    ``s tau0/(p/k)`` with a slope-one guide, and the fitted
    ``c + A x^slope`` of a :class:`~pipeline.analysis.spectrum.NonaffinityCollapse`
    passed as ``fit``; ``rescaled=False``: Gamma_n against s_n. One line
    (markers) per pressure, plus the guide and the fit. For a contact law
    other than the harmonic one the rescaled panel is drawn in the units the
    fit was made in (:mod:`pipeline.analysis.spectrum`): ``1/(Gamma^2 p/k_eff)``
    with the packing's k_eff against ``s tau_eff/(p/k_eff)`` (= ``s tau0/(p/k)``),
    and ``s_max`` cuts ``s tau_eff``; the raw panel stays in ``s tau0``.
    """
    ax = _axes(ax)
    m = select_beta(modes, beta)
    k_eff = effective_stiffness(m.transpose("pressure", "packing", ...)) if rescaled else None
    pressures = m["pressure"].values.astype(float)
    dz = _mean_dz(m).values if "delta_z" in m.coords else np.full(pressures.size, np.nan)
    order = list(np.argsort(-pressures))
    cols = _colours(len(order))
    xs_all, ys_all = [], []
    for c, a in zip(cols, order):
        one = m.isel(pressure=a, packing=packing)
        s, gam = one["eigenrate"].values, one["nonaffinity"].values
        ke = 1.0 if k_eff is None else float(k_eff[a, packing])   # k_eff / k of this packing
        ok = _finite_positive(s, gam) & bool(np.isfinite(ke))
        if s_max is not None:
            ok &= (s <= s_max) if k_eff is None else (s / ke <= s_max)
        if not ok.any():
            continue
        p = pressures[a]
        if rescaled and k_eff is not None:
            x, y = s[ok] / p, ke / (gam[ok] ** 2 * p)
        elif rescaled:
            x, y = s[ok] / p, 1.0 / (gam[ok] ** 2 * p)
        else:
            x, y = s[ok], gam[ok]
        ax.plot(x, y, ".", ms=2.5, color=c, label=f"p/k = {p:.2g} ($\\Delta z$ = {dz[a]:.3g})")
        xs_all.append(x), ys_all.append(y)
    if rescaled and xs_all:
        x, y = np.concatenate(xs_all), np.concatenate(ys_all)
        lo, hi = np.log10(x.min()), np.log10(x.max())
        x0 = 10 ** (lo + 0.5 * (hi - lo))
        y0 = 10 ** np.median(np.log10(y[np.abs(np.log10(x) - np.log10(x0)) < 0.25])) if \
            np.any(np.abs(np.log10(x) - np.log10(x0)) < 0.25) else float(np.median(y))
        _guide(ax, x0, y0 * 3, 1.0, min(2.0, 0.45 * (hi - lo)), "slope 1")
        if fit is not None:
            xf = np.logspace(lo, hi, 100)
            c_, A_, b_ = float(fit.constant.value), float(fit.amplitude.value), float(fit.slope.value)
            ax.plot(xf, c_ + A_ * xf**b_, "-", color="k", lw=1.0,
                    label=f"fit {c_:.2g} + {A_:.2g} x^{b_:.2f}")
        if k_eff is not None:
            return _log_axes(ax, r"$s\tau_{\rm eff}/(p/k_{\rm eff})$", r"$1/(\Gamma^2 p/k_{\rm eff})$",
                             title=f"$\\beta$ = {beta:g}, packing {packing}")
        return _log_axes(ax, r"$s\tau_0/(p/k)$", r"$1/(\Gamma^2 p/k)$", title=f"$\\beta$ = {beta:g}, packing {packing}")
    return _log_axes(ax, r"$s\tau_0$", r"$\Gamma = \Delta u^\perp/\Delta u^\parallel$",
                     title=f"$\\beta$ = {beta:g}, packing {packing}")


def plot_mode_viscosities(modes: xr.Dataset, *, beta=1.0, medians=None, max_points=60000, ax=None):
    """Mode viscosities eta_n against eigenrates s_n, all packings, one colour per pressure.

    The paper assumes eta_n random and of order k tau0, independent of s_n
    (text after eq. J). The points of all pressures are drawn in one random
    order (a fixed seed; at most ``max_points``), so that no pressure's colour
    hides the others; ``medians`` (the ``medians`` Dataset of
    :func:`pipeline.analysis.mode_viscosity.viscosity_rate_exponent`) adds the
    binned median of each pressure as a line with black-edged markers.
    """
    ax = _axes(ax)
    m = select_beta(modes, beta)
    pressures = m["pressure"].values.astype(float)
    dz = _mean_dz(m).values if "delta_z" in m.coords else np.full(pressures.size, np.nan)
    order = list(np.argsort(-pressures))
    colours = dict(zip(order, _colours(len(order))))
    xs, ys, cs = [], [], []
    for a in order:
        eta = m["mode_viscosity"].transpose("pressure", ...).values[a].ravel()
        s = m["eigenrate"].transpose("pressure", ...).values[a].ravel()
        ok = _finite_positive(s, eta)
        xs.append(s[ok])
        ys.append(eta[ok])
        cs.append(np.repeat(np.array(colours[a])[None], ok.sum(), axis=0))
        ax.plot([], [], "o", ms=3, color=colours[a], label=f"$\\Delta z$ = {dz[a]:.3g}")
    x, y, c = np.concatenate(xs), np.concatenate(ys), np.concatenate(cs)
    pick = np.random.default_rng(0).permutation(x.size)[:max_points]
    ax.scatter(x[pick], y[pick], s=1.5, c=c[pick], alpha=0.35, linewidths=0, rasterized=True)
    if medians is not None:
        for a in order:
            p = pressures[a]
            if p not in medians["pressure"].values:
                continue
            row = medians.sel(pressure=p)
            lx, ly = row["log10_s"].values, row["log10_median_eta"].values
            ok = np.isfinite(lx) & np.isfinite(ly)
            if ok.any():
                ax.plot(10 ** lx[ok], 10 ** ly[ok], "-o", color=colours[a], mec="k", mew=0.7, ms=4, lw=1.5)
    return _log_axes(ax, r"$s_n\tau_0$", r"$\eta_n/(k\tau_0)$",
                     title=f"mode viscosities, $\\beta$ = {beta:g}" + ("; lines: binned medians, s* < s < 0.1"
                                                                       if medians is not None else ""))


def plot_collapse_landscape(landscape: xr.DataArray, minima: dict, *, ax=None):
    """The collapse quality S(mu, lambda) (log10, contours) with the minima of ``minima`` ({label: (mu, lambda)})."""
    ax = _axes(ax)
    v = np.log10(np.clip(landscape.values, 1e-3, None))
    mu, lam = landscape["mu"].values, landscape["lambda"].values
    cs = ax.contourf(lam, mu, v, levels=20, cmap="viridis")
    ax.contour(lam, mu, v, levels=10, colors="k", linewidths=0.3)
    ax.figure.colorbar(cs, ax=ax, label=r"$\log_{10} S$ of the joint G', G'' collapse")
    markers = ["*", "o", "s", "D", "^"]
    for i, (label, (m_, l_)) in enumerate(minima.items()):
        if np.isfinite(m_) and np.isfinite(l_):
            ax.plot(l_, m_, markers[i % len(markers)], color=f"C{i + 1}", mec="w", ms=10, label=label)
    ax.set_xlabel(r"$\lambda$")
    ax.set_ylabel(r"$\mu$")
    ax.legend(fontsize=7, loc="best")
    return ax


def plot_exponents_against_paper(rows, *, ax=None):
    """Every measured exponent against the paper's: ``rows`` of (label, ours, our error, paper, paper error).

    Both error bars: ours (black) and the paper's quoted error or stated tolerance (grey band). The
    x axis is the difference ours - paper, so exponents of different size share one axis.
    """
    ax = _axes(ax)
    rows = [r for r in rows if np.isfinite(r[1])]
    for i, (label, v, e, pv, pe) in enumerate(rows):
        y = len(rows) - 1 - i
        ax.fill_betweenx([y - 0.3, y + 0.3], -pe, pe, color="0.85", lw=0)
        ax.errorbar([v - pv], [y], xerr=[e if np.isfinite(e) else 0.0], fmt="o", color="k", ms=4, capsize=3)
    ax.axvline(0.0, color="0.4", lw=0.8)
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([f"{r[0]} (paper {r[3]:g})" for r in reversed(rows)], fontsize=7)
    ax.set_xlabel("this run - paper (black: our error; grey: the paper's error or tolerance)")
    return ax


def plot_contact_thresholds(result, *, ax=None):
    """Delta z under each contact rule against p (:func:`~pipeline.analysis.contacts.contact_threshold_sensitivity`)."""
    ax = _axes(ax)
    t = result.table
    p = t["pressure"].values
    for i, rule in enumerate(result.rules):
        ax.plot(p, t["delta_z"].values[i], "o-", ms=3, color=f"C{i}", label=rule)
    return _log_axes(ax, "$p/k$", r"$\Delta z$ (one packing per pressure)", title="contact rules")


def plot_weak_contacts(result, *, ax=None):
    """The distribution of the smallest overlaps and gaps, P(delta / <delta>), per pressure."""
    ax = _axes(ax)
    ps = sorted(result.overlaps, reverse=True)
    for c, p in zip(_colours(len(ps)), ps):
        for values, ls in ((result.overlaps[p], "-"), (result.gaps[p], ":")):
            v = np.sort(np.asarray(values, float))
            v = v[v > 0]
            if v.size:
                ax.plot(v, np.arange(1, v.size + 1), ls, color=c, label=f"p/k = {p:g}" if ls == "-" else None)
    return _log_axes(ax, r"$\delta/\langle\delta\rangle$ (solid: overlaps; dotted: gaps)",
                     "number of contacts / gaps below (cumulative)", title="the weakest contacts and nearest gaps")


# --------------------------------------------------------------------------- Fig. 7

def plot_beta_dos(crossover, *, rescaled=False, min_count=1, ax=None):
    """Fig. 7a: D(s) of the beta sweep (one line per beta with modes).

    ``crossover`` is a :class:`~pipeline.analysis.crossover.BetaCrossover`.
    ``rescaled=True`` draws ``D/(beta tau0)`` against ``beta s tau0`` for
    beta > 0 (the collapse of eq. dos under strong damping); otherwise D(s)
    with a slope -1/2 guide.
    """
    ax = _axes(ax)
    d = crossover.dos.transpose("beta", "s")
    s = d["s"].values
    betas = d["beta"].values.astype(float)
    D = np.where(d["mode_count"].values >= min_count, d["dos"].values, np.nan)
    idx = [b for b in range(betas.size) if _finite_positive(D[b]).any() and (betas[b] > 0 or not rescaled)]
    for c, b in zip(_colours(len(idx)), idx):
        lab = f"$\\beta$ = {betas[b]:g}"
        if rescaled:
            ax.plot(betas[b] * s, D[b] / betas[b], "o-", ms=3, lw=0.8, color=c, label=lab)
        else:
            ax.plot(s, D[b], "o-", ms=3, lw=0.8, color=c, label=lab)
    title = f"p/k = {crossover.pressure:g}, $\\Delta z$ = {crossover.delta_z:.3g}"
    if rescaled:
        return _log_axes(ax, r"$\beta s\tau_0$", r"$D(s)/(\beta\tau_0)$", title=title)
    strong = [b for b in idx if betas[b] >= 1.0] or idx
    if strong:
        anc = _anchor(s, D[strong[0]], 0.3)
        if anc:
            _guide(ax, anc[0], anc[1] * 3, -0.5, min(2.5, anc[2] / 3), "slope -1/2")
    return _log_axes(ax, r"$s\tau_0$", r"$D(s)/\tau_0$", title=title)


def plot_beta_gstar(gstar: xr.Dataset, *, pressure, ax=None):
    """Fig. 7b: ensemble-mean G' (open) and G'' (filled) at one pressure for every beta of the sweep.

    Two lines per beta with data.
    """
    ax = _axes(ax)
    g = gstar.sel(pressure=pressure, method="nearest")
    betas = g["beta"].values.astype(float)
    gp = g["storage_modulus"].transpose("beta", "packing", "omega").values
    gpp = g["loss_modulus"].transpose("beta", "packing", "omega").values
    w = g["omega"].values
    idx = [b for b in range(betas.size) if np.isfinite(gp[b]).any()]
    for c, b in zip(_colours(len(idx)), idx):
        with np.errstate(invalid="ignore"):
            m1, m2 = np.nanmean(gp[b], axis=0), np.nanmean(gpp[b], axis=0)
        ax.plot(w, m1, "o-", mfc="none", ms=3, lw=0.8, color=c, label=f"$\\beta$ = {betas[b]:g}")
        ax.plot(w, m2, "o-", ms=3, lw=0.8, color=c)
    dz = float(np.nanmean(g["delta_z"].values)) if "delta_z" in g.coords else float("nan")
    return _log_axes(ax, r"$\omega\tau_0$", r"$G'/k$ (open), $G''/k$ (filled)",
                     title=f"beta sweep, p/k = {float(g['pressure']):g}, $\\Delta z$ = {dz:.3g}")


def plot_beta_viscosities(crossover, *, ax=None):
    """Fig. 7b inset: eta0 and eta_inf against beta (beta > 0) with the fitted power laws.

    Two data lines (standard errors as bars, no caps) and one fitted line per
    exponent that was fitted (strong-damping window shaded).
    """
    ax = _axes(ax)
    v = crossover.viscosities
    b = v["beta"].values.astype(float)
    pos = b > 0
    for name, colour, marker in (("eta0", "C0", "o"), ("eta_inf", "C3", "s")):
        y, e = v[name].values, v[name + "_error"].values
        ok = pos & _finite_positive(y)
        ax.errorbar(b[ok], y[ok], yerr=np.where(np.isfinite(e[ok]), e[ok], 0.0), fmt=marker, color=colour,
                    capsize=0, label=name.replace("eta_inf", r"$\eta_\infty$").replace("eta0", r"$\eta_0$"))
    lo, hi = crossover.strong_window
    bmax = float(b[pos].max()) if pos.any() else 1.0
    for name, est, colour in (("eta0", crossover.eta0_exponent, "C0"), ("eta_inf", crossover.eta_inf_exponent, "C3")):
        if not math.isfinite(est.value):
            continue
        y = v[name].values
        win = pos & (b > lo) & (b <= hi) & _finite_positive(y)
        if win.sum() < 2:
            continue
        bw = b[win]
        amp = math.exp(np.mean(np.log(y[win]) - est.value * np.log(bw)))
        xf = np.logspace(np.log10(bw.min()), np.log10(bw.max()), 20)
        ax.plot(xf, amp * xf**est.value, "--", color=colour, lw=1.0, label=f"slope {est.value:.2f}({est.error:.2f})")
    if pos.any():
        ax.axvspan(max(lo, b[pos].min()), min(hi, bmax), color="0.93", zorder=0)
    limit = getattr(crossover, "eta_inf_limit", None)
    if limit is not None and math.isfinite(limit.value):
        ax.axhline(limit.value, color="C3", ls=":", lw=1.0, label=r"exact $\beta\to\infty$ limit of $\eta_\infty$")
        ax.legend(fontsize=7, frameon=False)
    return _log_axes(ax, r"$\beta$", r"$\eta/(k\tau_0)$",
                     title=f"$\\Delta z$ = {crossover.delta_z:.3g}; shaded: fit window "
                           f"{lo:.2g} < $\\beta$ <= {hi:g}")


def plot_beta_local_slopes(crossover, *, ax=None):
    """Local slopes ``d ln eta / d ln beta`` of eta0 and eta_inf against beta, with the paper's 1 and 1/2.

    Two data lines (markers), the guides at 1 and 1/2 (dotted) and the
    strong-damping fit window (shaded); linear ordinate.
    """
    ax = _axes(ax)
    ls = crossover.local_slopes
    b = ls["beta"].values.astype(float)
    for name, colour, marker, guide in (("eta0", "C0", "o", 1.0), ("eta_inf", "C3", "s", 0.5)):
        y = ls[name].values
        ok = (b > 0) & np.isfinite(y)
        ax.plot(b[ok], y[ok], marker + "-", color=colour, ms=4, lw=0.8,
                label=name.replace("eta_inf", r"$\eta_\infty$").replace("eta0", r"$\eta_0$"))
        ax.axhline(guide, color=colour, ls=":", lw=0.8)
    lo, hi = crossover.strong_window
    pos = b > 0
    if pos.any():
        ax.axvspan(max(lo, b[pos].min()), min(hi, b[pos].max()), color="0.93", zorder=0)
    ax.axvline(crossover.delta_z**2, color="0.5", lw=0.8, ls="--", label=r"$\beta = \Delta z^2$")
    ax.set_xscale("log")
    ax.set_xlabel(r"$\beta$")
    ax.set_ylabel(r"local slope $d\ln\eta/d\ln\beta$")
    ax.set_title(f"$\\Delta z$ = {crossover.delta_z:.3g}; dotted: the paper's 1 and 1/2", fontsize=9)
    ax.legend(fontsize=7, frameon=False)
    return ax


def plot_delta_z_scaling(scaling, *, ax=None):
    """The ensemble's Delta z against p/k with the fitted power law and a p^(1/2) guide.

    ``scaling`` is a :class:`~pipeline.analysis.gstar.DeltaZScaling`. One data
    line (standard errors as bars), the fit and the guide.
    """
    ax = _axes(ax)
    t = scaling.table
    p, dz, e = t["pressure"].values, t["delta_z"].values, t["delta_z_error"].values
    ok = _finite_positive(p, dz)
    ax.errorbar(p[ok], dz[ok], yerr=np.where(np.isfinite(e[ok]), e[ok], 0.0), fmt="o", color="C0", capsize=0,
                label=f"$\\Delta z$ ({scaling.definition})")
    pf = np.logspace(np.log10(p[ok].min()), np.log10(p[ok].max()), 20)
    x = scaling.exponent.value
    ax.plot(pf, scaling.amplitude.value * pf**x, "-", color="k", lw=1.0, label=f"fit: slope {x:.3f}")
    anc = _anchor(p[ok], dz[ok], 0.0)
    if anc:
        _guide(ax, anc[0], anc[1] / 1.5, 0.5, anc[2], r"$p^{1/2}$")
    return _log_axes(ax, r"$p/k$", r"$\Delta z$", title="the scaling variable: excess coordination against pressure")


def plot_critical_relaxation(result, *, ax=None):
    """``G_r - G0`` (the critical part) and ``G_r`` at the pressure closest to jamming, with both fits.

    ``result`` is a :class:`~pipeline.analysis.relaxation.RelaxationResult`. Two data lines,
    the two fitted power laws over the fit window (shaded) and tau* (dotted).
    The moduli are drawn in the unit of ``result.critical`` (its ``units``
    attribute): k, or k_eff for a contact law other than the harmonic one,
    where the fit was of ``(G_r - G0) / k_eff`` and ``G_r`` is drawn as
    ``<G_r> / <k_eff>`` (``result.contact_stiffness``; the fit's
    ``<G_r / k_eff>`` up to the spread of k_eff between packings). Times stay
    in tau0 (the fit window and tau* are given in tau0).
    """
    ax = _axes(ax)
    crit = result.critical
    t = crit["t"].values
    one = result.gr.sel(pressure=result.pressure).mean("packing", skipna=True)
    one = one.isel(beta=0) if "beta" in one.dims else one
    natural = crit.attrs.get("units", "k") == "k_eff"
    if natural:   # G_r in the unit of the critical part
        one = one / result.contact_stiffness
    ax.plot(t, one.values, "-", color="C0", lw=1.2, label=r"$G_r$")
    ax.plot(t, crit.values, "-", color="C3", lw=1.2, label=r"$G_r - G_0$")
    lo, hi = result.window
    win = (t >= lo) & (t <= hi)
    for y, est, colour in ((one.values, result.exponent, "C0"), (crit.values, result.critical_exponent, "C3")):
        ok = win & _finite_positive(y)
        if ok.sum() >= 2 and math.isfinite(est.value):
            amp = math.exp(np.mean(np.log(y[ok]) - est.value * np.log(t[ok])))
            ax.plot(t[ok], amp * t[ok] ** est.value * 1.6, "--", color=colour, lw=1.0,
                    label=f"slope {est.value:.3f}")
    ax.axvspan(lo, hi, color="0.93", zorder=0)
    ax.axvline(result.tau_star, color="0.5", ls=":", lw=0.8, label=r"$\tau^*$")
    return _log_axes(ax, r"$t/\tau_0$", r"$G/k_{\rm eff}$" if natural else r"$G/k$",
                     title=f"critical relaxation at p/k = {result.pressure:g}")


# --------------------------------------------------------------------------- G_r(t)

def plot_relaxation_modulus(gr: xr.DataArray, *, delta_z=None, beta=1.0, ax=None):
    """Ensemble-mean stress relaxation modulus G_r(t) per pressure, with a t^(-1/2) guide.

    ``gr`` is :func:`pipeline.analysis.relaxation.relaxation_modulus` output;
    ``delta_z`` (per pressure, e.g. ``gstar.delta_z.mean("packing")``) labels
    the curves (else the pressure does). One line per pressure with data plus
    the guide, drawn from t = tau0 on the curve closest to jamming.
    """
    ax = _axes(ax)
    g = select_beta(gr, beta) if "beta" in gr.dims else gr
    mean = g.mean("packing", skipna=True).transpose("pressure", "t")
    t = mean["t"].values
    p = mean["pressure"].values.astype(float)
    if delta_z is None and "delta_z" in g.coords:
        delta_z = _mean_dz(g)
    dz = np.full(p.size, np.nan) if delta_z is None else np.asarray(
        delta_z.sel(pressure=mean["pressure"]).values if isinstance(delta_z, xr.DataArray) else delta_z, float)
    key = np.where(np.isfinite(dz), dz, p)
    order = [a for a in np.argsort(-key) if _finite_positive(mean.values[a]).any()]
    for c, a in zip(_colours(len(order)), order):
        lab = f"$\\Delta z$ = {dz[a]:.3g}" if np.isfinite(dz[a]) else f"p/k = {p[a]:.3g}"
        ax.plot(t, mean.values[a], "-", lw=1.2, color=c, label=lab)
    if order:
        y = mean.values[order[-1]]
        ok = _finite_positive(t, y) & (t >= 1.0)
        if ok.any():
            t0 = float(t[ok][0])
            _guide(ax, t0, float(y[ok][0]) * 1.5, -0.5, 2.0, r"$t^{-1/2}$")
    return _log_axes(ax, r"$t/\tau_0$", r"$G_r(t)/k$", title=f"stress relaxation modulus, $\\beta$ = {beta:g}")


# --------------------------------------------------------------------------- benchmarks

def _load_json(item):
    if isinstance(item, (str, Path)):
        return json.loads(Path(item).read_text())
    return item


def benchmark_points(data) -> list[dict]:
    """Flatten benchmark JSON(s) into points ``{source, method, N, pressure, beta, time, error, ok, reason}``.

    Understands ``results/benchmarks/response.json`` (``gstar`` rows with
    ``results`` lists; error ``max_rel_error`` against the direct solve) and
    ``modes.json`` (``cases`` with a ``methods`` map; error ``worst_relerr``;
    the dense reference has error 0). ``data`` is a loaded dict, a path, or a
    list of those. Failed or skipped runs have ``ok = False`` and their reason;
    their ``time`` is the projected or time-to-failure value when recorded.

    Examples
    --------
    >>> pts = benchmark_points({"gstar": [{"N": 256, "pressure": 1e-3, "beta": 1.0,
    ...     "results": [{"method": "direct", "time": 0.1, "max_rel_error": 0.0, "status": "ok"},
    ...                 {"method": "amg", "status": "failed", "reason": "no convergence"}]}]})
    >>> [(p["method"], p["ok"]) for p in pts]
    [('direct', True), ('amg', False)]
    """
    items = data if isinstance(data, (list, tuple)) else [data]
    out = []
    for item in items:
        d = _load_json(item)
        for row in d.get("gstar", []) or []:
            if "results" not in row:
                out.append({"source": "response", "method": "packing", "N": row.get("N"),
                            "pressure": row.get("pressure"), "beta": row.get("beta"), "time": None,
                            "error": None, "ok": False, "reason": row.get("reason", row.get("status", ""))})
                continue
            for rec in row["results"]:
                status = rec.get("status", "ok")
                ok = status == "ok" and rec.get("max_rel_error") is not None
                out.append({"source": "response", "method": rec.get("method"), "N": row.get("N"),
                            "pressure": row.get("pressure"), "beta": row.get("beta"), "time": rec.get("time"),
                            "error": rec.get("max_rel_error"), "ok": ok,
                            "reason": rec.get("reason", "" if ok else status)})
        for case in d.get("cases", []) or []:
            for method, e in (case.get("methods") or {}).items():
                if not isinstance(e, dict):
                    continue
                failed = "failed" in e
                err = e.get("worst_relerr", 0.0 if method == "dense" and not failed else None)
                out.append({"source": "modes", "method": method, "N": case.get("n", case.get("N")),
                            "pressure": case.get("pressure"), "beta": case.get("beta"),
                            "time": e.get("time", e.get("time_to_failure")), "error": err,
                            "ok": (not failed) and err is not None and e.get("time") is not None,
                            "reason": e.get("failed", e.get("why", ""))})
    return out


def plot_benchmark(data, *, source=None, ax=None):
    """Speed against accuracy: wall time against worst relative error, one point per method and size.

    ``data``: anything :func:`benchmark_points` accepts; ``source`` picks
    ``"response"`` or ``"modes"`` points (default all). One marker line per
    method with successful points (labelled with N); failed or skipped runs
    with a recorded time are drawn as red crosses at the top of the axes
    (one more line) and all failures are listed in the axes.
    """
    ax = _axes(ax)
    pts = [p for p in benchmark_points(data) if source is None or p["source"] == source]
    good = [p for p in pts if p["ok"] and p["time"] is not None]
    bad = [p for p in pts if not p["ok"]]
    markers = "osD^v<>*pXh"
    methods = sorted({p["method"] for p in good})
    for i, m in enumerate(methods):
        mp = [p for p in good if p["method"] == m]
        x = [p["time"] for p in mp]
        y = [max(float(p["error"]), ERROR_FLOOR) for p in mp]
        label = f"{mp[0]['source']}: {m}" if source is None else m
        ax.plot(x, y, markers[i % len(markers)], ls="none", color=f"C{i}", ms=6, mfc="none", label=label)
        for p, xi, yi in zip(mp, x, y):
            ax.annotate(str(p["N"]), (xi, yi), fontsize=6, xytext=(3, 2), textcoords="offset points")
    top = max([max(float(p["error"]), ERROR_FLOOR) for p in good] + [1e-8]) * 10
    timed_bad = [p for p in bad if p["time"] is not None]
    if timed_bad:
        ax.plot([p["time"] for p in timed_bad], [top] * len(timed_bad), "x", ls="none", color="red", ms=7,
                label="failed/skipped (time projected or to failure)")
    if bad:
        lines = [f"{p['method']} N={p['N']} p={p['pressure']} beta={p['beta']}: {str(p['reason'])[:60]}"
                 for p in bad[:8]]
        if len(bad) > 8:
            lines.append(f"... and {len(bad) - 8} more")
        ax.text(0.0, -0.14, "not ok:\n" + "\n".join(lines), transform=ax.transAxes, fontsize=5.5, va="top",
                color="red")
    if not pts:
        ax.text(0.5, 0.5, "no benchmark data", transform=ax.transAxes, ha="center")
    return _log_axes(ax, "wall time (s)", "worst relative error",
                     title="speed against accuracy" + (f" ({source})" if source else "")
                           + f"; exact references at {ERROR_FLOOR:g}")


def pareto_front(points):
    """The points not beaten in both time and error by another: sorted by time, the running minimum of error.

    Examples
    --------
    >>> [p["method"] for p in pareto_front([{"method": "a", "time": 1, "error": 1e-3},
    ...     {"method": "b", "time": 2, "error": 1e-2}, {"method": "c", "time": 3, "error": 1e-9}])]
    ['a', 'c']
    """
    front, best = [], math.inf
    for p in sorted(points, key=lambda q: (q["time"], max(float(q["error"]), ERROR_FLOOR))):
        e = max(float(p["error"]), ERROR_FLOOR)
        if e < best:
            front.append(p)
            best = e
    return front


def plot_benchmark_sizes(data, *, source, title=None):
    """Speed against accuracy, one panel per size N, the Pareto front of each drawn; returns the figure.

    Successful runs only: failures belong in a table with their reasons in full (the report writes it,
    :func:`benchmark_points`). One marker per method, the same in every panel.
    """
    pts = [p for p in benchmark_points(data) if p["source"] == source and p["ok"] and p["time"] is not None]
    sizes = sorted({int(p["N"]) for p in pts})
    if not sizes:
        ax = new_axes()
        ax.text(0.5, 0.5, f"no successful {source} benchmark runs", transform=ax.transAxes, ha="center")
        return ax.figure
    axes = new_axes(len(sizes), figsize=(3.6 * len(sizes) + 1.5, 3.8))
    axes = axes if isinstance(axes, list) else [axes]
    methods = sorted({p["method"] for p in pts})
    markers = dict(zip(methods, "osD^v<>*pXhP"))
    for ax, n in zip(axes, sizes):
        here = [p for p in pts if int(p["N"]) == n]
        for i, m in enumerate(methods):
            mp = [p for p in here if p["method"] == m]
            if mp:
                ax.plot([p["time"] for p in mp], [max(float(p["error"]), ERROR_FLOOR) for p in mp], markers[m],
                        ls="none", color=f"C{i % 10}", ms=6, mfc="none", label=m)
        front = pareto_front(here)
        ax.step([p["time"] for p in front], [max(float(p["error"]), ERROR_FLOOR) for p in front], where="post",
                color="0.3", lw=1.0, ls="--", label="Pareto front")
        _log_axes(ax, "wall time (s)", "worst relative error" if ax is axes[0] else "", legend=False,
                  title=f"N = {n}")
    handles, labels = axes[0].get_legend_handles_labels()
    for ax in axes[1:]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    axes[-1].legend(handles, labels, fontsize=7, frameon=False, loc="center left", bbox_to_anchor=(1.02, 0.5))
    if title:
        axes[0].figure.suptitle(title, fontsize=9)
    return axes[0].figure


# --------------------------------------------------------------------------- several sizes (finite-size study)

def plot_local_exponent_sizes(scalings: dict, *, ax=None):
    """The local exponent d ln Delta z / d ln p against p for each size (``{N: DeltaZScaling}``), in one panel."""
    ax = _axes(ax)
    sizes = sorted(scalings)
    for c, n in zip(_colours(len(sizes)), sizes):
        t = scalings[n].table
        p, le = t["pressure"].values, t["local_exponent"].values
        order = np.argsort(p)
        p, le = p[order], le[order]
        ok = np.isfinite(le)
        # the local exponent between p_i and p_i+1 sits at their geometric mean
        pm = np.sqrt(p[:-1] * p[1:])
        ax.plot(pm[ok[:-1]], le[:-1][ok[:-1]], "o-", color=c, ms=4, label=f"N = {n}")
    ax.axhline(0.5, color="0.4", ls="--", lw=0.8, label="1/2")
    ax.set_xscale("log")
    ax.set_xlabel("$p/k$")
    ax.set_ylabel(r"$d\ln\Delta z/d\ln p$")
    ax.legend(fontsize=7, frameon=False)
    return ax


def plot_tau_star_sizes(gstars: dict, *, beta=1.0):
    """tau* = eta0/G0 and G0 against p for every size (``{N: gstar Dataset}``); returns the figure (two panels)."""
    a1, a2 = new_axes(2)
    sizes = sorted(gstars)
    for c, n in zip(_colours(len(sizes)), sizes):
        g = select_beta(gstars[n], beta)
        p = g["pressure"].values.astype(float)
        g0 = g["G0"].mean("packing").values
        tau = g["eta0"].mean("packing").values / g0
        a1.plot(p, tau, "o-", color=c, ms=4, label=f"N = {n}")
        a2.plot(p, g0, "o-", color=c, ms=4, label=f"N = {n}")
    _log_axes(a1, "$p/k$", r"$\tau^*/\tau_0 = \langle\eta_0\rangle/\langle G_0\rangle$")
    _log_axes(a2, "$p/k$", r"$\langle G_0\rangle/k$")
    return a1.figure

def plot_delta_z_sizes(scalings: dict, *, ax=None):
    """Delta z against p/k for each size N, with each size's fitted power law and a p^(1/2) guide.

    ``scalings`` maps N to a :class:`~pipeline.analysis.gstar.DeltaZScaling`
    (None for a size whose fit failed: left out of the plot). One errorbar
    line and one fit line per size, colours running with N.
    """
    ax = _axes(ax)
    items = [(n, s) for n, s in sorted(scalings.items()) if s is not None]
    anc = None
    for c, (n, s) in zip(_colours(len(items)), items):
        t = s.table
        p, dz, e = t["pressure"].values, t["delta_z"].values, t["delta_z_error"].values
        ok = _finite_positive(p, dz)
        if not ok.any():
            continue
        ax.errorbar(p[ok], dz[ok], yerr=np.where(np.isfinite(e[ok]), e[ok], 0.0), fmt="o", ms=3.5, color=c,
                    capsize=0, label=f"N = {n}: slope {s.exponent.value:.3f}")
        pf = np.logspace(np.log10(p[ok].min()), np.log10(p[ok].max()), 20)
        ax.plot(pf, s.amplitude.value * pf ** s.exponent.value, "-", color=c, lw=0.8)
        anc = anc or _anchor(p[ok], dz[ok], 0.0)
    if anc:
        _guide(ax, anc[0], anc[1] / 2, 0.5, anc[2], r"$p^{1/2}$")
    definition = items[0][1].definition if items else "z-4"
    return _log_axes(ax, r"$p/k$", f"$\\Delta z$ ({definition})", title="excess coordination against pressure per size")


def plot_finite_size_collapse(collapse, *, ax=None):
    """N Delta z against p N^2 per size (Goodrich, Liu and Nagel 2012), with the fitted large-p N^2 slope.

    ``collapse`` is a :class:`~pipeline.analysis.finite_size.FiniteSizeCollapse`:
    one errorbar line per size, the pooled power-law fit over its window
    (solid) and a slope-1/2 guide (dashed).
    """
    ax = _axes(ax)
    t = collapse.table
    sizes = [int(n) for n in t["size"].values]
    xs, ys = [], []
    for c, n in zip(_colours(len(sizes)), sizes):
        row = t.sel(size=n)
        x, y, e = row["p_N2"].values, row["N_delta_z"].values, row["N_delta_z_error"].values
        ok = _finite_positive(x, y)
        ax.errorbar(x[ok], y[ok], yerr=np.where(np.isfinite(e[ok]), e[ok], 0.0), fmt="o", ms=3.5, color=c,
                    capsize=0, label=f"N = {n}")
        xs.append(x[ok])
        ys.append(y[ok])
    x, y = np.concatenate(xs), np.concatenate(ys)
    lo, hi = collapse.slope_window
    win = (x >= lo) & (x <= hi)
    if win.sum() >= 2 and math.isfinite(collapse.slope.value):
        b = collapse.slope.value
        amp = math.exp(np.mean(np.log(y[win]) - b * np.log(x[win])))
        xf = np.logspace(np.log10(x[win].min()), np.log10(x[win].max()), 20)
        ax.plot(xf, amp * xf**b, "-", color="k", lw=1.0, label=f"fit: slope {b:.3f} ± {collapse.slope.error:.2g}")
        _guide(ax, float(x[win].min()), amp * float(x[win].min()) ** b / 2, 0.5,
               math.log10(x[win].max() / x[win].min()), "slope 1/2")
        ax.axvline(lo, color="0.6", ls=":", lw=0.8)
    return _log_axes(ax, r"$p N^2/k$", f"$N \\Delta z$ ({collapse.definition})",
                     title=f"finite-size collapse: spread {collapse.dex_spread:.2g} decades, "
                           f"S = {collapse.quality:.3g}")


def plot_extrapolation(extrapolation, *, target=None, axis_omega=0.5, ax=None):
    """An exponent against N^(-axis_omega) with the extrapolation forms and the limit N -> infinity.

    ``extrapolation`` is a :class:`~pipeline.analysis.finite_size.Extrapolation`:
    the sizes' values with their total errors (labelled with N), each form
    ``x_inf + a N^(-omega)`` (solid: the main form, dashed: the others; a
    curve where omega differs from ``axis_omega``), the limit at
    N^(-axis_omega) = 0 with its total error, and ``target`` (dotted) if given.
    Linear axes; N^(-1/2) spreads four sizes from 256 to 16384 evenly enough.
    """
    ax = _axes(ax)
    ex = extrapolation
    n = np.array(ex.sizes, float)
    if n.size:
        ax.errorbar(n**-axis_omega, [v.value for v in ex.values], yerr=[v.error for v in ex.values], fmt="o",
                    color="C0", capsize=2, label="per size (total error)")
        for nn, v in zip(ex.sizes, ex.values):
            ax.annotate(f"N={nn}", (nn**-axis_omega, v.value), fontsize=6, xytext=(3, 3), textcoords="offset points")
    t = np.linspace(0.0, float(n.min() ** -axis_omega) * 1.05 if n.size else 1.0, 60)
    for i, f in enumerate(ex.forms):
        ax.plot(t, f.limit.value + f.amplitude.value * t ** (f.omega / axis_omega), "-" if i == 0 else "--",
                color=f"C{i + 1}", lw=1.0, label=f"$x_\\infty + a N^{{-{f.omega:g}}}$: {f.limit.value:.3f}")
    if math.isfinite(ex.value.value):
        ax.errorbar([0.0], [ex.value.value], yerr=[ex.value.error], fmt="s", color="k", capsize=3,
                    label=f"N -> inf: {ex.value.value:.3f} ± {ex.value.error:.2g}"
                          + ("" if ex.decided else " (not decided)"))
    if target is not None:
        ax.axhline(target, color="0.4", ls=":", lw=1.0, label=f"{target:g}")
    ax.set_xlabel(f"$N^{{-{axis_omega:g}}}$")
    ax.set_ylabel(ex.name)
    ax.set_title(f"{ex.name} against N", fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6.5, frameon=False)
    return ax


# --------------------------------------------------------------------------- the critical regime (issue 24)

def plot_critical_local_exponents(local: dict, asymptotic=None, *, ax=None):
    """x(p) = d ln Delta z / d ln p per size with errors, and the two fits of the bulk points.

    ``local`` maps N to a :class:`~pipeline.analysis.critical.LocalExponents`; filled markers are bulk
    pairs (p N^2 >= the bulk cut), open ones finite-size. ``asymptotic`` (a
    :class:`~pipeline.analysis.critical.DeltaZAsymptotic`, optional) adds the free exponent x (solid
    horizontal line) and the local exponent 1/2 + B w p^w / (1 + B p^w) of the corrections-to-scaling
    form (dash-dotted; not drawn when that fit failed); dashed: 1/2.
    """
    from matplotlib.ticker import LogFormatterSciNotation

    from pipeline.analysis.critical import correction_local_exponent

    ax = new_axes() if ax is None else ax
    sizes = sorted(local)
    p_all = []
    for c, n in zip(_colours(len(sizes)), sizes):
        le = local[n]
        x, e = le.values["delta_z"], le.error["delta_z"]
        for bulk, fill in ((True, c), (False, "none")):
            sel = (le.bulk == bulk) & np.isfinite(x)
            if sel.any():
                ax.errorbar(le.pressure[sel], x[sel], yerr=np.where(np.isfinite(e[sel]), e[sel], 0.0), fmt="o",
                            ms=4, color=c, mfc=fill, capsize=0,
                            label=f"N = {n}" + ("" if bulk else " (p N$^2$ < bulk cut)"))
        p_all.append(le.pressure)
    ax.axhline(0.5, color="0.4", ls="--", lw=0.8, label="1/2")
    if asymptotic is not None and p_all:
        p = np.concatenate(p_all)
        pf = np.logspace(np.log10(np.nanmin(p)), np.log10(np.nanmax(p)), 60)
        f = asymptotic.free
        if math.isfinite(f.x.value):
            ax.axhline(f.x.value, color="k", lw=1.0, label=f"free: x = {f.x.value:.3f} ± {f.x.error:.2g}")
        corr = asymptotic.correction
        if not corr.failed and math.isfinite(corr.w.value):
            ax.plot(pf, correction_local_exponent(pf, corr.B.value, corr.w.value), "-.", color="C3", lw=1.0,
                    label=f"$p^{{1/2}}(1 + B p^w)$: w = {corr.w.value:.2g}")
        ax.set_title(f"preferred: {asymptotic.preferred} (Delta AICc {asymptotic.delta_aicc:.3g})", fontsize=9)
    ax.set_xscale("log")
    # minor labels (2x10^-5, 3x10^-5, ...) collide below ~2 decades; over less than one keep some
    ax.xaxis.set_minor_formatter(LogFormatterSciNotation(minor_thresholds=(0.7, 0.3)))
    ax.set_xlabel("$p/k$")
    ax.set_ylabel(r"$x = d\ln\Delta z/d\ln p$")
    ax.legend(fontsize=7, frameon=False)
    return ax


def plot_window_exponents(windows: dict):
    """The window exponents lambda and mu against p_min, per size; returns the figure (two panels).

    ``windows`` maps N to a list of :class:`~pipeline.analysis.critical.WindowExponents`. Filled: in
    Delta z, open: in (p/k)^(1/2); small markers: windows with a point below the bulk cut. Dotted: the
    paper's lambda = 2 and mu = 1, for orientation, not fitted.
    """
    from matplotlib.ticker import LogFormatterSciNotation

    a1, a2 = new_axes(2)
    sizes = sorted(windows)
    for c, n in zip(_colours(len(sizes)), sizes):
        ws = windows[n]
        if not ws:
            continue
        pmin = np.array([w.p_min for w in ws])
        bulk = np.array([w.bulk for w in ws])
        for ax, names in ((a1, ("lambda_delta_z", "lambda_sqrtp")), (a2, ("mu_delta_z", "mu_sqrtp"))):
            for name, fill, tag in ((names[0], c, r"$\Delta z$"), (names[1], "none", r"$(p/k)^{1/2}$")):
                v = np.array([getattr(w, name).value for w in ws])
                e = np.array([getattr(w, name).error for w in ws])
                for b, ms in ((True, 5), (False, 3)):
                    sel = (bulk == b) & np.isfinite(v)
                    if sel.any():
                        ax.errorbar(pmin[sel], v[sel], yerr=np.where(np.isfinite(e[sel]), e[sel], 0.0), fmt="o-",
                                    ms=ms, lw=0.6, color=c, mfc=fill, capsize=0,
                                    label=f"N = {n}, {tag}" if b else None)
    for ax, target, label in ((a1, 2.0, r"$\lambda$"), (a2, 1.0, r"$\mu$")):
        ax.axhline(target, color="0.4", ls=":", lw=1.0)
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(LogFormatterSciNotation(minor_thresholds=(0.7, 0.3)))
        ax.set_xlabel(r"$p_{\min}/k$ of the one-decade window")
        ax.set_ylabel(label)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6.5, frameon=False)
    return a1.figure


def plot_dos_cutoff(dos: xr.Dataset, cutoff: xr.Dataset, *, beta=1.0, min_count=1, ax=None):
    """D(s) of the given pressures (Fig. 5a style) with each pressure's slowest-mode bin and the bin floor marked.

    ``cutoff`` is :func:`~pipeline.analysis.critical.slowest_mode_cutoff` of ``dos``: a dotted vertical
    line at the lower edge of the lowest non-empty bin of each pressure (its colour), a grey dashed one
    at the lowest bin edge (the floor of the counts).
    """
    # a merged dos.nc also holds the per-packing counts: keep the ensemble D(s) that plot_dos draws
    dos = dos[["dos", "mode_count"]]
    dos = dos.drop_dims([d for d in dos.dims if d not in ("pressure", "beta", "s")])
    ax = plot_dos(dos, beta=beta, min_count=min_count, ax=ax)
    d = _dos_slice(dos, beta)
    dz = d["delta_z"].values if "delta_z" in d.coords else np.full(d.sizes["pressure"], np.nan)
    order = [a for a in np.argsort(-np.nan_to_num(dz, nan=-1))]
    colours = dict(zip(order, _colours(len(order))))
    for a, p in enumerate(d["pressure"].values):
        s0 = float(cutoff["s_slowest_lower"].sel(pressure=p))
        if math.isfinite(s0):
            ax.axvline(s0, color=colours.get(a, "k"), ls=":", lw=1.0)
    ax.axvline(cutoff.attrs["s_floor"], color="0.5", ls="--", lw=0.8, label="bin floor")
    ax.legend(fontsize=7, frameon=False)
    return ax
