"""Analyses of a study's datasets: the paper's exponents, with error bars.

Every function takes the merged datasets of :mod:`pipeline.datasets`
(``gstar.nc``, ``modes.nc``, ``dos.nc``; read that module's docstring for the
schema) and returns small frozen dataclasses holding :class:`Estimate` numbers
(value and error) and xarray objects for the figures. Nothing here plots.

Conventions
-----------
* Units: k = tau0 = 1; ``omega`` and eigenrates ``s`` in 1/tau0, moduli in k,
  viscosities in k tau0; the ``pressure`` coordinate is p/k.
* Ensemble averages are over the packings of one pressure; packings whose
  entries are all NaN (failed tasks, padding) are ignored.
* Error bars of fitted exponents come from a bootstrap over packings:
  packings are resampled with replacement *within each pressure* with an
  explicit :class:`numpy.random.Generator` (``seed``), the ensemble averages
  recomputed and the fit redone; the error is the standard deviation of the
  replicates. Power-law fits of ensemble means use weighted least squares
  (errors: standard error of the mean) with the covariance scaled by the
  reduced chi-square when it exceeds one.
* Failure style: every fit raises. Too few points or missing data raise
  :class:`~pipeline.collapse.AnalysisError`; a best collapse whose
  Houdayer-Hartmann quality S exceeds ``max_quality`` raises
  :class:`~pipeline.collapse.CollapseError` (both are
  :class:`~pipeline.errors.JamrheoError`). Collapse measure: see
  :mod:`pipeline.collapse` (Houdayer & Hartmann, PRB 70, 014418 (2004)).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import xarray as xr
from scipy.optimize import least_squares
from scipy.stats import rankdata

from pipeline.errors import AnalysisError, CollapseError
from pipeline.collapse import (OVERLAP_PENALTY, Curve, Terms,
                               houdayer_hartmann_terms, minimise_collapse, objective_value)
from pipeline.datasets import density_of_states

logger = logging.getLogger(__name__)

__all__ = [
    "AnalysisError", "CollapseError", "Estimate", "PowerLawFit", "fit_power_law", "local_log_slope", "slope_window",
    "CollapseResult", "collapse_exponents", "rescale_gstar", "QuasistaticScaling", "quasistatic_scaling",
    "DosCollapse", "dos_collapse", "NonaffinityCollapse", "nonaffinity_collapse",
    "ModeViscosityStatistics", "mode_viscosity_statistics", "BetaCrossover", "beta_crossover",
    "BetaZeroCheck", "beta_zero_check", "PronySeries", "prony_series", "complex_modulus_from_modes",
    "relaxation_modulus", "cell_volume_from_gstar", "summary",
]

LN10 = math.log(10.0)


# --------------------------------------------------------------------------- small helpers

@dataclass(frozen=True)
class Estimate:
    """A number with its (one standard deviation) error."""

    value: float
    error: float

    def as_dict(self) -> dict:
        return {"value": float(self.value), "error": float(self.error)}

    def __format__(self, spec):
        return f"{format(self.value, spec)} +- {format(self.error, spec)}"


NAN_ESTIMATE = Estimate(float("nan"), float("nan"))


def _bootstrap_estimate(value, replicates) -> Estimate:
    replicates = np.asarray(replicates, dtype=float)
    replicates = replicates[np.isfinite(replicates)]
    err = float(np.std(replicates, ddof=1)) if replicates.size > 1 else float("nan")
    return Estimate(float(value), err)


@dataclass(frozen=True)
class PowerLawFit:
    """``y = amplitude * x**exponent`` fitted in log-log; ``window`` is the x range used."""

    exponent: Estimate
    amplitude: Estimate
    chi2_reduced: float
    n_points: int
    window: tuple


def fit_power_law(x, y, dy=None, *, window=(0.0, np.inf), min_points=3) -> PowerLawFit:
    """Weighted least-squares fit of ``log y = log A + b log x`` over ``window[0] <= x <= window[1]``.

    Parameters
    ----------
    x, y : array_like
        Positive data (non-positive or non-finite points are dropped).
    dy : array_like, optional
        Absolute errors of ``y`` (relative error ``dy / y`` is the error of
        ``ln y``); unit weights without them.
    min_points : int
        Raise :class:`AnalysisError` with fewer usable points.

    Returns
    -------
    PowerLawFit
        Error of the exponent from the weighted-LSQ covariance, scaled by
        ``sqrt(chi2_reduced)`` when that exceeds one (and always without ``dy``).

    Examples
    --------
    >>> x = np.logspace(-2, 0, 10)
    >>> fit = fit_power_law(x, 3 * x ** 0.5, 0.01 * 3 * x ** 0.5)
    >>> round(fit.exponent.value, 6), round(fit.amplitude.value, 6)
    (0.5, 3.0)
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    dy = np.full_like(y, np.nan) if dy is None else np.asarray(dy, float)
    keep = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0) & (x >= window[0]) & (x <= window[1])
    have_errors = bool(np.all(np.isfinite(dy[keep]) & (dy[keep] > 0))) and keep.any()
    if keep.sum() < min_points:
        raise AnalysisError(f"power-law fit needs at least {min_points} positive points in the window "
                            f"[{window[0]:g}, {window[1]:g}], got {int(keep.sum())}")
    lx, ly = np.log(x[keep]), np.log(y[keep])
    sig = dy[keep] / y[keep] if have_errors else np.ones(lx.size)
    w = 1.0 / sig**2
    A = np.stack([np.ones_like(lx), lx], axis=1)
    cov = np.linalg.inv(A.T @ (A * w[:, None]))
    coef = cov @ (A.T @ (w * ly))
    resid = ly - A @ coef
    dof = lx.size - 2
    chi2 = float(np.sum(w * resid**2) / dof) if dof > 0 else float("nan")
    if have_errors:
        scale = max(1.0, chi2) if dof > 0 else 1.0
    else:
        scale = chi2 if dof > 0 else float("nan")
    err = np.sqrt(np.diag(cov) * scale)
    amp = math.exp(coef[0])
    return PowerLawFit(Estimate(float(coef[1]), float(err[1])), Estimate(amp, amp * float(err[0])),
                       chi2, int(lx.size), (float(window[0]), float(window[1])))


def local_log_slope(y, x=None, dim=None):
    """Local logarithmic slope ``d ln y / d ln x`` by centred differences on the (log) grid.

    Parameters
    ----------
    y : DataArray or array_like
        Positive values. For a DataArray give ``dim``; ``x`` defaults to that
        coordinate.
    x : array_like, optional
        Abscissae (needed for a plain array).

    Non-positive values give NaN slopes next to them.

    Examples
    --------
    >>> t = np.logspace(0, 3, 31)
    >>> np.allclose(local_log_slope(t ** -0.5, t), -0.5)
    True
    """
    if isinstance(y, xr.DataArray):
        if dim is None:
            if y.ndim != 1:
                raise AnalysisError("local_log_slope of a multi-dimensional DataArray needs dim")
            dim = y.dims[0]
        xs = np.asarray(y[dim].values if x is None else x, float)
        out = xr.apply_ufunc(lambda v: np.gradient(_safe_log(v), np.log(xs), axis=-1), y,
                             input_core_dims=[[dim]], output_core_dims=[[dim]])
        out.attrs = {"units": "1", "long_name": f"local slope d ln y / d ln {dim}"}
        return out
    y = np.asarray(y, float)
    if x is None:
        raise AnalysisError("local_log_slope of a plain array needs x")
    return np.gradient(_safe_log(y), np.log(np.asarray(x, float)), axis=-1)


def _safe_log(v):
    """ln v with NaN (not a warning) where v <= 0."""
    v = np.asarray(v, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(v > 0, np.log(np.where(v > 0, v, 1.0)), np.nan)


def _select_beta(ds, beta, keep_dim=False):
    """The slice of ``ds`` at damping ratio ``beta`` (exact match required)."""
    if "beta" not in ds.dims:
        return ds
    betas = ds["beta"].values.astype(float)
    hit = np.flatnonzero(np.isclose(betas, beta, rtol=1e-9, atol=1e-12))
    if hit.size == 0:
        raise AnalysisError(f"beta = {beta:g} is not in the dataset (betas: {', '.join(f'{b:g}' for b in betas)})")
    return ds.isel(beta=[int(hit[0])] if keep_dim else int(hit[0]))


def _require(ds, names, what):
    missing = [n for n in names if n not in ds.variables]
    if missing:
        raise AnalysisError(f"{what} needs the variables {', '.join(missing)}, missing from the dataset")


def _valid_packings(arr):
    """Boolean (pressure, packing): packings with at least one finite entry in trailing dims."""
    arr = np.asarray(arr, float)
    return np.isfinite(arr.reshape(arr.shape[0], arr.shape[1], -1)).any(axis=2)


def _resample(valid, rng):
    """Per pressure, packing indices: all valid ones (rng None) or a bootstrap resample."""
    out = []
    for row in valid:
        idx = np.flatnonzero(row)
        if rng is not None and idx.size:
            idx = rng.choice(idx, size=idx.size, replace=True)
        out.append(idx)
    return out


def _mean_sem(values, idx):
    """Ensemble mean and standard error over packings ``idx`` (axis 0 of ``values``)."""
    v = values[idx]
    n = np.sum(np.isfinite(v), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.nanmean(v, axis=0) if v.size else np.full(values.shape[1:], np.nan)
        sd = np.nanstd(v, axis=0, ddof=1) if v.shape[0] > 1 else np.full(values.shape[1:], np.nan)
        sem = np.where(n > 1, sd / np.sqrt(np.maximum(n, 1)), np.nan)
    return mean, sem


def _delta_z(ds):
    if "delta_z" not in ds.coords and "delta_z" not in ds.variables:
        raise AnalysisError("the dataset has no delta_z coordinate (per-packing excess coordination)")
    dz = np.asarray(ds["delta_z"].values, float)
    return dz


def _rng(seed):
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _log_error(mean, sem, floor):
    """Error of log10(mean): sem / (mean ln 10), at least ``floor`` / ln 10 (relative floor)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.abs(sem / mean)
    rel = np.where(np.isfinite(rel), np.maximum(rel, floor), floor)
    return rel / LN10


# --------------------------------------------------------------------------- G* collapse (sec. III B)

@dataclass(frozen=True)
class CollapseResult:
    """Critical collapse of G*(omega) (sec. III B).

    ``quality`` is the Houdayer-Hartmann S at the optimum (G' and G'' jointly);
    ``bootstrap`` holds the (mu, lambda) replicates.
    """

    mu: Estimate
    lambda_: Estimate
    Delta: Estimate
    quality: float
    n_terms: int
    n_points: int
    beta: float
    omega_max: float
    delta_z: xr.DataArray
    bootstrap: np.ndarray = field(repr=False)
    n_failed_replicates: int = 0


def _bootstrap_collapse(refit, n_bootstrap, rng, max_quality, grids, what):
    """Bootstrap replicates ``refit(rng) -> Minimum``; failed ones (quality above
    ``max_quality`` or optimum outside the grid) are dropped and counted, and
    more than half failing raises :class:`CollapseError`."""
    reps, failed = [], 0
    for _ in range(n_bootstrap):
        m = refit(rng)
        inside = all(g[0] <= v <= g[-1] for v, g in zip(m.params, grids))
        if m.quality > max_quality or not inside:
            failed += 1
            continue
        reps.append(m.params)
    if n_bootstrap and failed > n_bootstrap // 2:
        raise CollapseError(f"{what} collapse fails in {failed} of {n_bootstrap} bootstrap replicates")
    return np.array(reps).reshape(-1, len(grids)), failed


def _gstar_curves(omega, dz, mean_gp, mean_gpp, err_gp, err_gpp, mu, lam):
    """Rescaled (log10) curves of G' and G'' per pressure."""
    curves_p, curves_pp = [], []
    lw = np.log10(omega)
    for a in range(dz.size):
        if not np.isfinite(dz[a]) or dz[a] <= 0:
            continue
        ldz = math.log10(dz[a])
        x = lw - lam * ldz
        with np.errstate(invalid="ignore", divide="ignore"):
            curves_p.append(Curve.clean(x, np.log10(mean_gp[a]) - mu * ldz, err_gp[a]))
            curves_pp.append(Curve.clean(x, np.log10(mean_gpp[a]) - mu * ldz, err_gpp[a]))
    return curves_p, curves_pp


def _gstar_ensemble(gp, gpp, dz, idx, floor):
    n_p = gp.shape[0]
    mgp, mgpp, egp, egpp, mdz = [], [], [], [], np.full(n_p, np.nan)
    for a in range(n_p):
        m1, s1 = _mean_sem(gp[a], idx[a])
        m2, s2 = _mean_sem(gpp[a], idx[a])
        mgp.append(m1), mgpp.append(m2)
        egp.append(_log_error(m1, s1, floor)), egpp.append(_log_error(m2, s2, floor))
        if idx[a].size:
            mdz[a] = np.nanmean(dz[a][idx[a]])
    return mdz, np.array(mgp), np.array(mgpp), np.array(egp), np.array(egpp)


def collapse_exponents(gstar: xr.Dataset, *, omega_max=0.3, beta=1.0, n_bootstrap=100, seed=0,
                       mu_grid=None, lambda_grid=None, relative_error_floor=0.01, min_overlap=0.5,
                       max_quality=10.0, min_points_per_curve=3, regrid=True) -> CollapseResult:
    """Fit mu and lambda of the critical scaling ansatz of G*(omega) (sec. III B).

    The ansatz ``G*/k = Delta z^mu  G*(omega tau0 / Delta z^lambda)`` is tested by
    plotting ``log10[(G'/k)/Delta z^mu]`` and ``log10[(G''/k)/Delta z^mu]``
    against ``log10[omega tau0 / Delta z^lambda]``, one curve per pressure
    (ensemble means over packings, ``Delta z`` the ensemble mean), for
    ``0 < omega tau0 < omega_max``. The objective is the Houdayer-Hartmann
    quality S (:mod:`pipeline.collapse`) of the G' and G'' families together
    (their residual terms are pooled). Errors of the log ordinates are the
    standard errors of the ensemble means, at least ``relative_error_floor``.
    The minimum is located on the grid ``mu_grid x lambda_grid`` and refined by
    Nelder-Mead; bootstrap replicates (packings resampled within each
    pressure) repeat the grid search (``regrid=True``; with ``False`` they
    restart from the optimum, faster but the objective is piecewise smooth
    and such errors can come out too small). Paper: mu = 1.05(5),
    lambda = 1.95(5), Delta = mu / lambda = 0.54.

    Parameters
    ----------
    gstar : Dataset
        ``gstar.nc`` (``storage_modulus``, ``loss_modulus``, coord ``delta_z``).
    omega_max : float
        Upper end of the fit window (excludes the affine regime).
    n_bootstrap : int
        Bootstrap replicates (0: no errors).
    seed : int or numpy Generator
        Seed of the bootstrap's Generator.
    max_quality : float
        Raise :class:`CollapseError` when the best S exceeds it (S ~ 1 is a
        collapse within error bars).
    min_overlap : float
        Fraction of points that must overlap another curve.

    Returns
    -------
    CollapseResult
        ``Delta = mu / lambda``: value from the optimum, error from the
        bootstrap replicates of the ratio.

    Raises
    ------
    AnalysisError
        Fewer than two pressures with ``min_points_per_curve`` points.
    CollapseError
        Best S above ``max_quality``.
    """
    _require(gstar, ("storage_modulus", "loss_modulus"), "collapse_exponents")
    ds = _select_beta(gstar, beta).transpose("pressure", "packing", "omega")
    omega = ds["omega"].values.astype(float)
    win = (omega > 0) & (omega < omega_max)
    if win.sum() < min_points_per_curve:
        raise AnalysisError(f"collapse_exponents: only {int(win.sum())} frequencies in 0 < omega < {omega_max}")
    omega = omega[win]
    gp = ds["storage_modulus"].values[..., win]
    gpp = ds["loss_modulus"].values[..., win]
    dz = _delta_z(ds)
    valid = _valid_packings(gp) & _valid_packings(gpp) & np.isfinite(dz)
    mu_grid = np.linspace(0.2, 2.6, 13) if mu_grid is None else np.asarray(mu_grid, float)
    lambda_grid = np.linspace(0.6, 4.0, 18) if lambda_grid is None else np.asarray(lambda_grid, float)

    def fit(idx, start):
        mdz, m1, m2, e1, e2 = _gstar_ensemble(gp, gpp, dz, idx, relative_error_floor)

        def terms_of(p):
            c1, c2 = _gstar_curves(omega, mdz, m1, m2, e1, e2, p[0], p[1])
            return houdayer_hartmann_terms(c1) + houdayer_hartmann_terms(c2)

        return mdz, minimise_collapse(terms_of, (mu_grid, lambda_grid), min_overlap=min_overlap, start=start)

    idx0 = _resample(valid, None)
    mdz, m1, m2, _, _ = _gstar_ensemble(gp, gpp, dz, idx0, relative_error_floor)
    usable = [a for a in range(len(idx0)) if np.isfinite(mdz[a]) and mdz[a] > 0
              and min(np.isfinite(np.log10(np.where(m1[a] > 0, m1[a], np.nan))).sum(),
                      np.isfinite(np.log10(np.where(m2[a] > 0, m2[a], np.nan))).sum()) >= min_points_per_curve]
    if len(usable) < 2:
        raise AnalysisError(f"collapse_exponents needs at least two pressures with {min_points_per_curve} "
                            f"points at beta = {beta:g}, omega < {omega_max}; got {len(usable)}")
    mdz, best = fit(idx0, None)
    _check_inside(best.params, (mu_grid, lambda_grid), ("mu", "lambda"), "G*")
    if best.quality > max_quality:
        raise CollapseError(f"G* does not collapse: best Houdayer-Hartmann quality S = {best.quality:.3g} "
                            f"> {max_quality:g} at mu = {best.params[0]:.3g}, lambda = {best.params[1]:.3g}")
    reps, failed = _bootstrap_collapse(lambda rng: fit(_resample(valid, rng), None if regrid else best.params)[1],
                                       n_bootstrap, _rng(seed), max_quality, (mu_grid, lambda_grid), "G*")
    mu, lam = best.params
    res = CollapseResult(
        mu=_bootstrap_estimate(mu, reps[:, 0]), lambda_=_bootstrap_estimate(lam, reps[:, 1]),
        Delta=_bootstrap_estimate(mu / lam, reps[:, 0] / reps[:, 1]), quality=best.quality,
        n_terms=best.terms.n_terms, n_points=best.terms.n_points, beta=float(beta), omega_max=float(omega_max),
        delta_z=xr.DataArray(mdz, dims="pressure", coords={"pressure": ds["pressure"].values},
                             attrs={"units": "1", "long_name": "ensemble mean Delta z"}),
        bootstrap=reps, n_failed_replicates=failed)
    logger.info("G* collapse: mu = %s, lambda = %s, Delta = %s, S = %.3g", res.mu, res.lambda_, res.Delta,
                res.quality)
    return res


def rescale_gstar(gstar: xr.Dataset, mu: float, lambda_: float, *, beta=1.0) -> xr.Dataset:
    """Ensemble-mean G', G'' rescaled by the ansatz of sec. III B (for Fig. 4b).

    Returns a Dataset over (pressure, omega) with ``x = omega / Delta z^lambda``,
    ``storage_scaled = G' / Delta z^mu``, ``loss_scaled = G'' / Delta z^mu``.
    """
    ds = _select_beta(gstar, beta)
    dz = ds["delta_z"].mean("packing")
    out = xr.Dataset({
        "x": (ds["omega"] / dz**lambda_).assign_attrs(units="1", long_name="omega tau0 / Delta z^lambda"),
        "storage_scaled": (ds["storage_modulus"].mean("packing") / dz**mu).assign_attrs(
            units="1", long_name="(G'/k) / Delta z^mu"),
        "loss_scaled": (ds["loss_modulus"].mean("packing") / dz**mu).assign_attrs(
            units="1", long_name="(G''/k) / Delta z^mu"),
    })
    return out.assign_coords(delta_z=dz)


# --------------------------------------------------------------------------- quasistatic scaling (eq. G0, eta0)

@dataclass(frozen=True)
class QuasistaticScaling:
    """Direct fits of eq. G0 (G0 ~ Delta z^mu) and eq. eta0 (eta0 ~ Delta z^-(lambda - mu))."""

    mu: Estimate
    lambda_minus_mu: Estimate
    lambda_: Estimate
    G0_fit: PowerLawFit
    eta0_fit: PowerLawFit
    table: xr.Dataset


def quasistatic_scaling(gstar: xr.Dataset, *, beta=1.0, min_points=3) -> QuasistaticScaling:
    """Fit G0 ~ Delta z^mu (eq. G0) and eta0 ~ Delta z^-(lambda - mu) (eq. eta0) directly.

    Ensemble means of ``G0`` and ``eta0`` per pressure (errors: standard errors
    of the mean) against the ensemble mean Delta z, weighted least squares in
    log-log (:func:`fit_power_law`). ``lambda = mu + (lambda - mu)`` with the
    two errors added in quadrature (an approximation: the fits share Delta z).
    Paper: mu = 1, lambda - mu = 1.
    """
    _require(gstar, ("G0", "eta0"), "quasistatic_scaling")
    ds = _select_beta(gstar, beta)
    dz = ds["delta_z"].transpose("pressure", "packing").values.astype(float)
    table = {}
    for name in ("G0", "eta0"):
        v = np.where(np.isfinite(dz), ds[name].transpose("pressure", "packing").values.astype(float), np.nan)
        idx = _resample(np.isfinite(v), None)
        stats = [_mean_sem(v[a], idx[a]) for a in range(v.shape[0])]
        table[name] = np.array([s[0] for s in stats], float)
        table[name + "_error"] = np.array([s[1] for s in stats], float)
    mdz = np.array([np.nanmean(row) if np.isfinite(row).any() else np.nan for row in dz])
    g0 = fit_power_law(mdz, table["G0"], table["G0_error"], min_points=min_points)
    eta = fit_power_law(mdz, table["eta0"], table["eta0_error"], min_points=min_points)
    lmm = Estimate(-eta.exponent.value, eta.exponent.error)
    lam = Estimate(g0.exponent.value + lmm.value, math.hypot(g0.exponent.error, lmm.error))
    tab = xr.Dataset({k: ("pressure", v) for k, v in table.items()},
                     coords={"pressure": ds["pressure"].values, "delta_z": ("pressure", mdz)})
    return QuasistaticScaling(g0.exponent, lmm, lam, g0, eta, tab)


# --------------------------------------------------------------------------- D(s) collapse (sec. IV B)

@dataclass(frozen=True)
class DosCollapse:
    """Collapse of s^Delta' D(s) against s / Delta z^lambda' (sec. IV B, Fig. 5b)."""

    Delta_prime: Estimate
    lambda_prime: Estimate
    quality: float
    collapse_quality: float
    flatness: float
    n_plateau_points: int
    beta: float
    s_max: float
    plateau_x_min: float
    dos: xr.Dataset
    delta_z: xr.DataArray
    bootstrap: np.ndarray = field(repr=False)
    n_failed_replicates: int = 0


def _check_inside(params, grids, names, what):
    """CollapseError when the optimum left the search range (no genuine minimum)."""
    for v, g, n in zip(params, grids, names):
        if not (g[0] <= v <= g[-1]):
            raise CollapseError(f"{what} does not collapse: the best {n} = {v:.3g} lies outside the search "
                                f"range [{g[0]:g}, {g[-1]:g}]")


def _eigenrates(modes, beta):
    _require(modes, ("eigenrate",), "the D(s) analysis")
    ds = _select_beta(modes, beta).transpose("pressure", "packing", "mode")
    s = ds["eigenrate"].values.astype(float)
    s = np.where(np.isfinite(s) & (s > 0), s, np.nan)
    return ds, s


def _bin_edges(s, n_bins, s_range):
    if s_range is None:
        finite = s[np.isfinite(s)]
        if finite.size == 0:
            raise AnalysisError("no positive finite eigenrates in the modes dataset")
        s_range = (finite.min() / 1.001, finite.max() * 1.001)
    return float(s_range[0]), float(s_range[1]), int(n_bins)


def _dos_of(s, idx, pressures, dz, edges):
    """density_of_states of the packings idx[a] of each pressure a (NaN-padded to equal counts)."""
    n_max = max(1, max(i.size for i in idx))
    arr = np.full((s.shape[0], n_max, 1, s.shape[2]), np.nan)
    dzm = np.full(s.shape[0], np.nan)
    for a, i in enumerate(idx):
        arr[a, : i.size, 0] = s[a, i]
        if i.size:
            dzm[a] = np.nanmean(dz[a, i])
    rates = xr.DataArray(arr, dims=("pressure", "packing", "beta", "mode"),
                         coords={"pressure": pressures, "beta": [0.0]})
    # rates outside the range are dropped from the histogram deliberately by the caller's choice of range
    s_lo, s_hi, n_bins = edges
    arr_in = np.where((arr >= s_lo) & (arr <= s_hi), arr, np.nan)
    out = density_of_states(rates.copy(data=arr_in), n_bins, s_lo, s_hi).isel(beta=0, drop=True)
    return out.assign_coords(delta_z=("pressure", dzm))


def _dos_curves(dos, dzm, dprime, lprime, s_max, min_count, plateau_x_min):
    s = dos["s"].values
    D = dos["dos"].values
    cnt = dos["mode_count"].values
    curves, plateau = [], []
    ls = np.log10(s)
    for a in range(D.shape[0]):
        if not np.isfinite(dzm[a]) or dzm[a] <= 0:
            continue
        ok = (cnt[a] >= min_count) & (s <= s_max) & (D[a] > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            x = ls - lprime * math.log10(dzm[a])
            y = dprime * ls + np.log10(D[a])
            dy = 1.0 / (np.sqrt(cnt[a]) * LN10)
        c = Curve.clean(x[ok], y[ok], dy[ok])
        curves.append(c)
        pl = c.x >= math.log10(plateau_x_min)
        plateau.append((c.y[pl], c.dy[pl]))
    return curves, plateau


def _flatness_terms(plateau) -> Terms:
    y = np.concatenate([p[0] for p in plateau]) if plateau else np.empty(0)
    dy = np.concatenate([p[1] for p in plateau]) if plateau else np.empty(0)
    if y.size < 2:
        return Terms(0.0, 0, 0)
    w = 1.0 / dy**2
    ybar = np.sum(w * y) / np.sum(w)
    return Terms(float(np.sum(w * (y - ybar) ** 2) * y.size / (y.size - 1)), int(y.size), int(y.size))


def dos_collapse(modes: xr.Dataset, *, beta=1.0, n_bins=40, s_range=None, s_max=0.1, plateau_x_min=10.0,
                 min_count=5, n_bootstrap=100, seed=0, Delta_grid=None, lambda_grid=None, min_overlap=0.3,
                 max_quality=10.0, min_plateau_points=3, regrid=True) -> DosCollapse:
    """Fit Delta' and lambda' of the relaxational density of states (sec. IV B, eq. dos).

    D(s) per pressure is re-binned from the eigenrates of ``modes.nc`` with
    :func:`pipeline.datasets.density_of_states` on ``n_bins`` log bins over
    ``s_range`` (default: the range of all eigenrates). Rescaled curves:
    ``y = log10[s^Delta' D(s)]`` against ``x = log10[s / Delta z^lambda']``,
    using bins with at least ``min_count`` modes and ``s tau0 <= s_max`` (the
    band at s tau0 ~ 1 does not scale); errors are Poisson,
    ``dy = 1 / (sqrt(count) ln 10)``.

    Objective: the pooled normalised squared residuals of

    * collapse: the Houdayer-Hartmann terms of the rescaled curves (fixes
      lambda' through the low-s crossovers, and Delta' through the offsets);
    * plateau flatness: the points above the crossover
      (``s / Delta z^lambda' >= plateau_x_min``) of all curves against their
      weighted mean (the paper chooses Delta' "so that D(s) approaches a
      plateau"),

    divided by the number of terms (so the measure is ~1 for a flat plateau
    and a collapse within errors). Parameters leaving fewer than
    ``min_plateau_points`` plateau points are inadmissible (penalty), so the
    minimiser cannot dodge the flatness condition. Grid search then Nelder-Mead; bootstrap
    over packings within each pressure, each replicate repeating the grid
    search when ``regrid`` (default; restarting from the optimum instead gave
    errors about 1.5 times too small on synthetic data). Paper: Delta' = 0.47(5), lambda' = 1.9(1).

    ``modes`` may instead be a ``dos.nc`` dataset (binned, ``mode_count``,
    ``delta_z``): then no bootstrap is possible and the errors are NaN.

    Raises
    ------
    AnalysisError
        Fewer than two pressures with points, or fewer than
        ``min_plateau_points`` plateau points at the optimum.
    CollapseError
        Best objective above ``max_quality``.
    """
    from_dos = "eigenrate" not in modes.variables and "dos" in modes.variables
    if from_dos:  # an already binned dos.nc: no packings to resample
        _require(modes, ("mode_count", "delta_z"), "dos_collapse of a dos.nc dataset")
        dos0 = _select_beta(modes, beta).transpose("pressure", "s")
        pressures = dos0["pressure"].values
        n_bootstrap = 0
    else:
        ds, s = _eigenrates(modes, beta)
        dz = _delta_z(ds)
        valid = np.isfinite(s).any(axis=2) & np.isfinite(dz)
        edges = _bin_edges(np.where(valid[..., None], s, np.nan), n_bins, s_range)
        pressures = ds["pressure"].values
        dos0 = _dos_of(s, _resample(valid, None), pressures, dz, edges)
    Delta_grid = np.linspace(0.0, 1.0, 11) if Delta_grid is None else np.asarray(Delta_grid, float)
    lambda_grid = np.linspace(0.6, 4.0, 18) if lambda_grid is None else np.asarray(lambda_grid, float)

    def terms_for(dos, dzm):
        def terms_of(p):
            curves, plateau = _dos_curves(dos, dzm, p[0], p[1], s_max, min_count, plateau_x_min)
            hh, flat = houdayer_hartmann_terms(curves), _flatness_terms(plateau)
            if flat.n_terms < min_plateau_points:  # no plateau: not an admissible collapse
                return Terms(OVERLAP_PENALTY * (hh.n_terms + 1), hh.n_terms + 1, hh.n_terms + 1)
            return hh + flat
        return terms_of

    dzm = dos0["delta_z"].values
    curves, _ = _dos_curves(dos0, dzm, 0.5, 2.0, s_max, min_count, plateau_x_min)
    if sum(c.x.size >= 3 for c in curves) < 2:
        raise AnalysisError(f"dos_collapse needs at least two pressures with 3 bins of >= {min_count} modes "
                            f"below s = {s_max:g} at beta = {beta:g}")
    best = minimise_collapse(terms_for(dos0, dzm), (Delta_grid, lambda_grid), min_overlap=min_overlap)
    curves, plateau = _dos_curves(dos0, dzm, *best.params, s_max, min_count, plateau_x_min)
    hh = houdayer_hartmann_terms(curves)
    flat = _flatness_terms(plateau)
    _check_inside(best.params, (Delta_grid, lambda_grid), ("Delta'", "lambda'"), "D(s)")
    if flat.n_terms < min_plateau_points:
        raise AnalysisError(f"dos_collapse: only {flat.n_terms} plateau points (s / Delta z^lambda' >= "
                            f"{plateau_x_min:g}, s <= {s_max:g}); need {min_plateau_points}")
    if best.quality > max_quality:
        raise CollapseError(f"D(s) does not collapse: best objective {best.quality:.3g} > {max_quality:g} "
                            f"(Delta' = {best.params[0]:.3g}, lambda' = {best.params[1]:.3g})")
    def refit(rng):
        d = _dos_of(s, _resample(valid, rng), pressures, dz, edges)
        return minimise_collapse(terms_for(d, d["delta_z"].values), (Delta_grid, lambda_grid),
                                 min_overlap=min_overlap, start=None if regrid else best.params)

    reps, failed = _bootstrap_collapse(refit, n_bootstrap, _rng(seed), max_quality, (Delta_grid, lambda_grid),
                                       "D(s)")
    res = DosCollapse(
        Delta_prime=_bootstrap_estimate(best.params[0], reps[:, 0]),
        lambda_prime=_bootstrap_estimate(best.params[1], reps[:, 1]), quality=best.quality,
        collapse_quality=hh.chi2 / hh.n_terms if hh.n_terms else float("nan"),
        flatness=flat.chi2 / flat.n_terms, n_plateau_points=flat.n_terms, beta=float(beta), s_max=float(s_max),
        plateau_x_min=float(plateau_x_min), dos=dos0,
        delta_z=xr.DataArray(dzm, dims="pressure", coords={"pressure": pressures}),
        bootstrap=reps, n_failed_replicates=failed)
    logger.info("D(s) collapse: Delta' = %s, lambda' = %s, objective %.3g", res.Delta_prime, res.lambda_prime,
                res.quality)
    return res


# --------------------------------------------------------------------------- non-affinity (eq. Gamma, eq. nonaff)

@dataclass(frozen=True)
class NonaffinityCollapse:
    """Fit of eq. nonaff: ``1/(Gamma^2 p/k) = c + A (s tau0 / (p/k))^slope``.

    ``constant_resolved`` is False when the fitted ``c`` is below a tenth of
    the smallest binned ``y`` (the data do not reach the plateau x < c, e.g.
    without the pre-stress term, which is what produces c): the constant's
    error is then NaN and its value only an upper bound of order that ``y``.
    """

    constant: Estimate
    amplitude: Estimate
    slope: Estimate
    collapse_quality: float
    beta: float
    s_max: float
    constant_resolved: bool
    binned: xr.Dataset
    bootstrap: np.ndarray = field(repr=False)


def _nonaff_points(ds, idx_per_p, pressures, s_max):
    xs, ys, ps = [], [], []
    s = ds["eigenrate"].values
    g = ds["nonaffinity"].values
    for a, idx in enumerate(idx_per_p):
        p = float(pressures[a])
        sa, ga = s[a, idx].ravel(), g[a, idx].ravel()
        ok = np.isfinite(sa) & np.isfinite(ga) & (sa > 0) & (ga > 0) & (sa <= s_max)
        xs.append(sa[ok] / p)
        ys.append(1.0 / (ga[ok] ** 2 * p))
        ps.append(np.full(ok.sum(), a))
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(ps)


def _binned_log_mean(x, y, edges, min_per_bin):
    """Per log bin of x: mean of log10 y and its standard error (bins with >= min_per_bin points)."""
    lx, ly = np.log10(x), np.log10(y)
    b = np.digitize(lx, edges) - 1
    nb = edges.size - 1
    n = np.bincount(b[(b >= 0) & (b < nb)], minlength=nb).astype(float)
    keep = (b >= 0) & (b < nb)
    s1 = np.bincount(b[keep], ly[keep], minlength=nb)
    s2 = np.bincount(b[keep], ly[keep] ** 2, minlength=nb)
    sx = np.bincount(b[keep], lx[keep], minlength=nb)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / n
        var = (s2 - n * mean**2) / (n - 1)
        sem = np.sqrt(np.maximum(var, 0) / n)
        xm = sx / n
    ok = n >= min_per_bin
    return np.where(ok, xm, np.nan), np.where(ok, mean, np.nan), np.where(ok, sem, np.nan), n


def _fit_nonaff(lx, ly, dly, start):
    ok = np.isfinite(lx) & np.isfinite(ly) & np.isfinite(dly) & (dly > 0)
    if ok.sum() < 4:
        raise AnalysisError(f"nonaffinity fit needs at least 4 populated bins, got {int(ok.sum())}")
    lx, ly, dly = lx[ok], ly[ok], dly[ok]

    def resid(p):  # p = (log10 c, log10 A, slope)
        return (np.log10(10 ** p[0] + 10 ** (p[1] + p[2] * lx)) - ly) / dly

    return least_squares(resid, start, method="lm").x


def nonaffinity_collapse(modes: xr.Dataset, *, beta=1.0, s_max=0.1, n_bins=24, min_per_bin=5, n_bootstrap=100,
                         seed=0, max_quality=10.0) -> NonaffinityCollapse:
    """Collapse of the non-affinity Gamma_n (eq. Gamma) according to eq. nonaff (sec. IV B, Fig. 6).

    Each mode gives ``x = s_n tau0 / (p/k)`` and ``y = 1 / (Gamma_n^2 p/k)``, ``p``
    the pressure coordinate, for the slow modes ``s_n tau0 <= s_max`` (eq. nonaff
    is the small-s limit of eq. dispersion00; the band at s tau0 ~ 1 does not
    scale with p). ``log10 y`` is averaged on common log bins of x
    (geometric mean; error: standard error), per pressure for the collapse
    quality (Houdayer-Hartmann S across pressures, :class:`CollapseError`
    above ``max_quality``) and pooled over pressures for the fit of
    ``y = c + A x^slope`` (weighted least squares in log10 y; paper: slope one,
    ``c`` of order one). Errors: bootstrap over packings within each pressure.
    """
    _require(modes, ("eigenrate", "nonaffinity"), "nonaffinity_collapse")
    ds = _select_beta(modes, beta).transpose("pressure", "packing", "mode")
    pressures = ds["pressure"].values.astype(float)
    valid = np.isfinite(ds["eigenrate"].values).any(axis=2) & np.isfinite(ds["nonaffinity"].values).any(axis=2)
    idx0 = _resample(valid, None)
    x, y, pa = _nonaff_points(ds, idx0, pressures, s_max)
    if x.size < 4 * min_per_bin:
        raise AnalysisError(f"nonaffinity_collapse: only {x.size} modes with finite positive Gamma and "
                            f"0 < s <= {s_max:g}")
    lx = np.log10(x)
    edges = np.linspace(lx.min(), lx.max() + 1e-9, n_bins + 1)
    curves = []
    for a in range(pressures.size):
        m = pa == a
        if m.sum() >= min_per_bin:
            xm, ym, em, _ = _binned_log_mean(x[m], y[m], edges, min_per_bin)
            curves.append(Curve.clean(xm, ym, em))
    if sum(c.x.size >= 2 for c in curves) < 2:
        raise AnalysisError("nonaffinity_collapse needs at least two pressures with two populated bins")
    quality = objective_value(houdayer_hartmann_terms(curves), 0.0)
    if quality > max_quality:
        raise CollapseError(f"1/(Gamma^2 p) against s/p does not collapse: Houdayer-Hartmann S = {quality:.3g} "
                            f"> {max_quality:g}")
    xm, ym, em, n = _binned_log_mean(x, y, edges, min_per_bin)
    start = np.array([np.nanmin(ym), 0.0, 1.0])
    p0 = _fit_nonaff(xm, ym, em, start)
    rng = _rng(seed)
    reps = []
    for _ in range(n_bootstrap):
        xb, yb, _ = _nonaff_points(ds, _resample(valid, rng), pressures, s_max)
        b = _binned_log_mean(xb, yb, edges, min_per_bin)
        try:
            reps.append(_fit_nonaff(b[0], b[1], b[2], p0))
        except AnalysisError:
            continue
    reps = np.array(reps).reshape(-1, 3)
    c = _bootstrap_estimate(10 ** p0[0], 10 ** reps[:, 0])
    resolved = bool(10 ** p0[0] > 0.1 * 10 ** np.nanmin(ym))
    if not resolved:
        logger.warning("nonaffinity_collapse: the constant c = %.3g is not resolved (smallest binned y = %.3g)",
                       c.value, 10 ** np.nanmin(ym))
        c = Estimate(c.value, float("nan"))
    A = _bootstrap_estimate(10 ** p0[1], 10 ** reps[:, 1])
    binned = xr.Dataset({"log10_y": ("bin", ym), "log10_y_error": ("bin", em), "count": ("bin", n)},
                        coords={"log10_x": ("bin", xm)},
                        attrs={"long_name": "binned log10[1/(Gamma^2 p/k)] against log10[s tau0/(p/k)]"})
    return NonaffinityCollapse(c, A, _bootstrap_estimate(p0[2], reps[:, 2]), quality, float(beta), float(s_max),
                               resolved, binned, reps)


# --------------------------------------------------------------------------- mode viscosities (text after eq. J)

@dataclass(frozen=True)
class ModeViscosityStatistics:
    """Distribution of eta_n and its rank correlation with s_n (per pressure and pooled)."""

    histogram: xr.DataArray
    median: xr.DataArray
    log10_spread: xr.DataArray
    spearman: xr.DataArray
    spearman_error: xr.DataArray
    permutation_p: xr.DataArray
    spearman_pooled: Estimate


def _spearman(x, y):
    rx, ry = rankdata(x), rankdata(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    return float(np.sum(rx * ry) / math.sqrt(np.sum(rx * rx) * np.sum(ry * ry)))


def mode_viscosity_statistics(modes: xr.Dataset, *, beta=1.0, n_bins=30, n_bootstrap=100, n_permutations=200,
                              seed=0) -> ModeViscosityStatistics:
    """Distribution of the mode viscosities eta_n and their (lack of) correlation with s_n.

    The paper assumes (text after eq. J) that eta_n is random, independent of
    s_n, with a typical value k tau0. Per pressure: the histogram of
    ``log10 eta_n`` (probability density per decade on common bins), the median
    and the standard deviation of ``log10 eta_n``, and the Spearman rank
    correlation between eta_n and s_n with a bootstrap error (packings
    resampled) and a two-sided permutation p-value (eta_n shuffled). Modes with
    non-finite or non-positive eta_n (modes not coupling to shear) are dropped.
    """
    _require(modes, ("eigenrate", "mode_viscosity"), "mode_viscosity_statistics")
    ds = _select_beta(modes, beta).transpose("pressure", "packing", "mode")
    s = ds["eigenrate"].values.astype(float)
    eta = ds["mode_viscosity"].values.astype(float)
    ok = np.isfinite(s) & np.isfinite(eta) & (s > 0) & (eta > 0)
    if ok.sum() < 10:
        raise AnalysisError(f"mode_viscosity_statistics: only {int(ok.sum())} modes with finite positive eta_n")
    le_all = np.log10(eta[ok])
    edges = np.linspace(le_all.min(), le_all.max() + 1e-9, n_bins + 1)
    rng = _rng(seed)
    n_p = s.shape[0]
    hist = np.full((n_p, n_bins), np.nan)
    med, spread, rho, rho_err, pval = (np.full(n_p, np.nan) for _ in range(5))
    for a in range(n_p):
        m = ok[a]
        if m.sum() < 3:
            continue
        le, sa = np.log10(eta[a][m]), s[a][m]
        hist[a] = np.histogram(le, bins=edges, density=True)[0]
        med[a], spread[a] = 10 ** np.median(le), np.std(le, ddof=1)
        rho[a] = _spearman(sa, le)
        packs = np.flatnonzero(m.any(axis=1))
        reps = []
        for _ in range(n_bootstrap):
            pick = rng.choice(packs, size=packs.size, replace=True)
            mb = m[pick]
            reps.append(_spearman(s[a][pick][mb], eta[a][pick][mb]))
        rho_err[a] = np.std(reps, ddof=1) if len(reps) > 1 else np.nan
        rs, re = rankdata(sa), rankdata(le)
        rs, re = rs - rs.mean(), re - re.mean()
        norm = math.sqrt(np.sum(rs * rs) * np.sum(re * re))
        perm = np.array([np.sum(rs * rng.permutation(re)) / norm for _ in range(n_permutations)])
        pval[a] = (1 + np.sum(np.abs(perm) >= abs(rho[a]))) / (1 + n_permutations) if n_permutations else np.nan
    pooled = _spearman(s[ok], eta[ok])
    packs_ok = np.argwhere(ok.any(axis=2))
    reps = []
    for _ in range(n_bootstrap):
        pick = packs_ok[rng.integers(0, len(packs_ok), len(packs_ok))]
        mb = ok[pick[:, 0], pick[:, 1]]
        reps.append(_spearman(s[pick[:, 0], pick[:, 1]][mb], eta[pick[:, 0], pick[:, 1]][mb]))
    coords = {"pressure": ds["pressure"].values}
    centres = 0.5 * (edges[1:] + edges[:-1])

    def da(v, name, units):
        return xr.DataArray(v, dims="pressure", coords=coords, attrs={"units": units, "long_name": name})

    return ModeViscosityStatistics(
        histogram=xr.DataArray(hist, dims=("pressure", "log10_eta"), coords={**coords, "log10_eta": centres},
                               attrs={"units": "1/decade", "long_name": "probability density of log10 eta_n"}),
        median=da(med, "median mode viscosity", "k tau0"),
        log10_spread=da(spread, "standard deviation of log10 eta_n", "1"),
        spearman=da(rho, "Spearman rank correlation of eta_n and s_n", "1"),
        spearman_error=da(rho_err, "bootstrap error of the Spearman correlation", "1"),
        permutation_p=da(pval, "two-sided permutation p-value of the Spearman correlation", "1"),
        spearman_pooled=_bootstrap_estimate(pooled, reps))


# --------------------------------------------------------------------------- beta crossover (sec. V)

@dataclass(frozen=True)
class BetaCrossover:
    """The beta sweep of sec. V at one pressure (Fig. 7).

    ``strong_window`` / ``weak_window`` are the beta ranges of the fits
    (``beta > strong_factor Delta z^2``, ``0 < beta < weak_factor Delta z^2``);
    ``thinning`` holds, per beta, the shear-thinning window: the longest
    frequency interval where the local slope d ln G' / d ln omega of the
    ensemble-mean G' lies in ``slope_band`` (ends interpolated),
    ``omega_lower``, ``omega_upper`` and ``width_decades = log10(upper/lower)``
    (0 when the slope never enters the band).
    """

    pressure: float
    delta_z: float
    dos: xr.Dataset
    collapse_quality: float
    collapse_betas: tuple
    viscosities: xr.Dataset
    eta0_exponent: Estimate
    eta_inf_exponent: Estimate
    eta0_weak_exponent: Estimate
    eta_inf_weak_exponent: Estimate
    strong_window: tuple
    weak_window: tuple
    thinning: xr.Dataset
    slope_band: tuple


def slope_window(x, y, band):
    """Longest interval of x where the local slope ``d ln y / d ln x`` lies in ``band``.

    The slope is :func:`local_log_slope` on the grid; the ends of the longest
    contiguous in-band run are interpolated (linearly in log x) to where the
    slope crosses the band edge. Used for the shear-thinning window of G'
    (band [0.3, 0.7]) and the ``G_r ~ t^(-1/2)`` regime (e.g. band
    [-0.6, -0.4]).

    Returns
    -------
    (x_lower, x_upper, decades)
        ``decades = log10(x_upper / x_lower)``; ``(nan, nan, 0.0)`` when the
        slope never enters the band, ``(nan, nan, nan)`` with fewer than three
        positive points.

    Examples
    --------
    >>> w = np.logspace(-6, 2, 81)
    >>> lo, hi, dec = slope_window(w, np.sqrt((1 + 1e4 * w) / (1 + w)), (0.3, 0.7))
    >>> 2.5 < dec < 4.5 and lo < 1e-2 < hi < 10
    True
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(y) & (y > 0) & (x > 0)
    if ok.sum() < 3:
        return np.nan, np.nan, np.nan
    lx = np.log10(x[ok])
    slope = local_log_slope(y[ok], x[ok])
    inside = (slope >= band[0]) & (slope <= band[1])
    if not inside.any():
        return np.nan, np.nan, 0.0
    best, start, run = (0, 0), None, 0
    for i, v in enumerate(np.append(inside, False)):
        if v and start is None:
            start = i
        if not v and start is not None:
            if i - start > run:
                run, best = i - start, (start, i - 1)
            start = None
    i0, i1 = best

    def cross(i_in, i_out):
        if i_out < 0 or i_out >= lx.size:
            return lx[i_in]
        edge = band[0] if slope[i_out] < band[0] else band[1]
        f = (edge - slope[i_in]) / (slope[i_out] - slope[i_in])
        return lx[i_in] + f * (lx[i_out] - lx[i_in])

    lo, hi = cross(i0, i0 - 1), cross(i1, i1 + 1)
    return float(10**lo), float(10**hi), float(hi - lo)


def beta_crossover(gstar: xr.Dataset, modes: xr.Dataset, delta_z=None, *, strong_factor=1.0, weak_factor=0.1,
                   beta_max=np.inf, s_max=0.1, n_bins=40, s_range=None, min_count=5, slope_band=(0.3, 0.7),
                   max_quality=10.0, min_points=3) -> BetaCrossover:
    """The crossover from strong to weak tangential damping (sec. V, eq. dos, Fig. 7).

    Parameters
    ----------
    delta_z : float, optional
        Among the pressures carrying the beta sweep (those with eta0 at the
        largest number of betas), analyse the one whose ensemble-mean Delta z
        is closest to this (paper: 0.063); default the smallest Delta z.
    strong_factor, weak_factor, beta_max : float
        Fit windows: strong damping ``strong_factor Delta z^2 < beta <= beta_max``,
        weak damping ``0 < beta < weak_factor Delta z^2``.
    s_max : float
        Slow modes used in the D(s) collapse: ``s tau0 < s_max`` (paper 0.1).

    Notes
    -----
    * D(s) per beta: :func:`pipeline.datasets.density_of_states` of this
      pressure's eigenrates (common log bins).
    * Collapse of ``D / (beta tau0)`` against ``beta s tau0`` for the betas of
      the strong window and bins with ``s <= s_max`` and ``min_count`` modes
      (eq. dos): no free parameter, its Houdayer-Hartmann S is returned and
      :class:`CollapseError` raised above ``max_quality``.
    * ``eta0(beta)``, ``eta_inf(beta)``: ensemble means (standard errors) of
      ``gstar.nc``'s ``eta0``/``eta_inf``, power laws fitted by
      :func:`fit_power_law` in each window (paper: exponents 1 and 1/2 under
      strong damping, 0 under weak damping). A window with fewer than
      ``min_points`` betas gives a NaN estimate for the weak window and raises
      :class:`AnalysisError` for the strong one.
    """
    _require(gstar, ("storage_modulus", "eta0", "eta_inf"), "beta_crossover")
    _require(modes, ("eigenrate",), "beta_crossover")
    _delta_z(gstar)
    dzm = np.nanmean(gstar["delta_z"].transpose("pressure", "packing").values.astype(float), axis=1)
    # pressures carrying the sweep: the most betas with a finite eta0
    n_betas = np.isfinite(gstar["eta0"].transpose("pressure", "beta", "packing").values).any(axis=2).sum(axis=1)
    cand = np.flatnonzero((n_betas == n_betas.max()) & np.isfinite(dzm))
    if n_betas.max() < 2 or cand.size == 0:
        raise AnalysisError("beta_crossover: no pressure has eta0 for two or more betas (no beta sweep)")
    if delta_z is None:
        a = int(cand[np.argmin(dzm[cand])])
    else:
        a = int(cand[np.argmin(np.abs(dzm[cand] - delta_z))])
    pressure = float(gstar["pressure"].values[a])
    dz = float(dzm[a])
    g = gstar.isel(pressure=a)
    m = modes.sel(pressure=pressure, method="nearest")
    betas = g["beta"].values.astype(float)
    lo_strong, lo_weak = strong_factor * dz**2, weak_factor * dz**2
    strong = (betas > lo_strong) & (betas <= beta_max)
    weak = (betas > 0) & (betas < lo_weak)

    # D(s) per beta
    s = m["eigenrate"].transpose("beta", "packing", "mode").values.astype(float)
    s = np.where(np.isfinite(s) & (s > 0), s, np.nan)
    s_lo, s_hi, nb = _bin_edges(s, n_bins, s_range)
    rates = xr.DataArray(np.where((s >= s_lo) & (s <= s_hi), s, np.nan)[None].transpose(0, 2, 1, 3),
                         dims=("pressure", "packing", "beta", "mode"),
                         coords={"pressure": [pressure], "beta": m["beta"].values})
    dos = density_of_states(rates, nb, s_lo, s_hi).isel(pressure=0, drop=True)
    curves, used = [], []
    for b in np.flatnonzero(np.isin(m["beta"].values, betas[strong])):
        beta = float(m["beta"].values[b])
        D, cnt, sc = dos["dos"].values[b], dos["mode_count"].values[b], dos["s"].values
        ok = (cnt >= min_count) & (sc <= s_max) & (D > 0)
        if ok.sum() >= 2:
            curves.append(Curve.clean(np.log10(beta * sc[ok]), np.log10(D[ok] / beta),
                                      1.0 / (np.sqrt(cnt[ok]) * LN10)))
            used.append(beta)
    if len(curves) < 2:
        raise AnalysisError(f"beta_crossover: the D(s) collapse needs two betas > {lo_strong:.3g} with slow "
                            f"modes (s <= {s_max:g}); got {len(curves)}")
    quality = objective_value(houdayer_hartmann_terms(curves), 0.0)
    if quality > max_quality:
        raise CollapseError(f"D/beta against beta s does not collapse at Delta z = {dz:.3g}: "
                            f"Houdayer-Hartmann S = {quality:.3g} > {max_quality:g}")

    # viscosities
    visc = {}
    for name in ("eta0", "eta_inf"):
        v = g[name].transpose("beta", "packing").values.astype(float)
        idx = _resample(np.isfinite(v), None)
        st = [_mean_sem(v[i], idx[i]) for i in range(v.shape[0])]
        visc[name] = np.array([x[0] for x in st])
        visc[name + "_error"] = np.array([x[1] for x in st])

    def fit(name, mask, required):
        try:
            return fit_power_law(betas[mask], visc[name][mask], visc[name + "_error"][mask],
                                 min_points=min_points).exponent
        except AnalysisError as exc:
            if required:
                raise AnalysisError(f"beta_crossover: {name}(beta) in the strong-damping window "
                                    f"beta > {lo_strong:.3g}: {exc}") from exc
            return NAN_ESTIMATE

    # shear-thinning window
    omega = g["omega"].values.astype(float)
    gp = g["storage_modulus"].transpose("beta", "packing", "omega").values.astype(float)
    th = np.array([slope_window(omega, np.nanmean(gp[i], axis=0) if np.isfinite(gp[i]).any()
                                    else np.full(omega.size, np.nan), slope_band) for i in range(betas.size)])
    cb = {"beta": betas}
    return BetaCrossover(
        pressure=pressure, delta_z=dz, dos=dos, collapse_quality=quality, collapse_betas=tuple(used),
        viscosities=xr.Dataset({k: ("beta", v) for k, v in visc.items()}, coords=cb),
        eta0_exponent=fit("eta0", strong, True), eta_inf_exponent=fit("eta_inf", strong, True),
        eta0_weak_exponent=fit("eta0", weak, False), eta_inf_weak_exponent=fit("eta_inf", weak, False),
        strong_window=(lo_strong, float(beta_max)), weak_window=(0.0, lo_weak),
        thinning=xr.Dataset({"omega_lower": ("beta", th[:, 0]), "omega_upper": ("beta", th[:, 1]),
                             "width_decades": ("beta", th[:, 2])}, coords=cb),
        slope_band=tuple(slope_band))


# --------------------------------------------------------------------------- beta = 0 (eq. beta0)

@dataclass(frozen=True)
class BetaZeroCheck:
    """Relative deviation of G* from G0 (1 + i omega tau0) at beta = 0 (eq. beta0)."""

    max_relative_deviation: float
    deviation: xr.DataArray
    n_packings: int


def beta_zero_check(gstar: xr.Dataset) -> BetaZeroCheck:
    """Check eq. beta0, ``G*(omega) = G0 (1 + i omega tau0)``, on every beta = 0 packing.

    The deviation per packing is ``max_omega |G* - G0 (1 + i omega)| / |G0 (1 + i omega)|``
    with ``G0`` the dataset's quasistatic modulus. Exact only without the
    pre-stress term (then B = tau0 K); with pre-stress it is approximate.

    Raises
    ------
    AnalysisError
        No beta = 0 entry with finite G*.
    """
    _require(gstar, ("storage_modulus", "loss_modulus", "G0"), "beta_zero_check")
    ds = _select_beta(gstar, 0.0)
    w = ds["omega"]
    g0 = ds["G0"]
    ref = np.abs(g0 * (1 + 1j * w))
    dev = (np.abs((ds["storage_modulus"] + 1j * ds["loss_modulus"]) - g0 * (1 + 1j * w)) / ref).max(
        "omega", skipna=True)
    n = int(np.isfinite(dev.values).sum())
    if n == 0:
        raise AnalysisError("beta_zero_check: no packing with finite G* and G0 at beta = 0")
    dev.attrs = {"units": "1", "long_name": "max relative deviation of G* from G0 (1 + i omega tau0)"}
    return BetaZeroCheck(float(np.nanmax(dev.values)), dev, n)


# --------------------------------------------------------------------------- G_r(t) from the modes (eq. J)

@dataclass(frozen=True)
class PronySeries:
    """Generalized Maxwell form of a packing's modulus (exact inverse of the series circuit).

    ``G*(omega) = G_e + sum_k g_k i omega / (z_k + i omega) + i omega eta_inf`` and
    ``G_r(t) = G_e + sum_k g_k exp(-z_k t)`` for t > 0 (plus ``eta_inf delta(t)``).
    """

    G_e: float
    eta_inf: float
    moduli: np.ndarray
    rates: np.ndarray

    @property
    def G_inf(self) -> float:
        """Instantaneous modulus ``G_r(0+) = G_e + sum g_k``."""
        return float(self.G_e + self.moduli.sum())

    def relaxation_modulus(self, t):
        t = np.asarray(t, float)
        return self.G_e + np.exp(-np.multiply.outer(t, self.rates)) @ self.moduli

    def complex_modulus(self, omega):
        w = np.asarray(omega, float)
        iw = 1j * w[..., None]
        return self.G_e + (self.moduli * iw / (self.rates + iw)).sum(-1) + 1j * w * self.eta_inf


def _coefficients(eigenrate, mode_viscosity, volume):
    s = np.asarray(eigenrate, float).ravel()
    eta = np.asarray(mode_viscosity, float).ravel()
    ok = np.isfinite(s) & np.isfinite(eta) & (s > 0) & (eta > 0)
    if not ok.any():
        raise AnalysisError("no mode with finite positive eigenrate and mode viscosity")
    s, a = s[ok], 1.0 / (float(volume) * eta[ok])
    order = np.argsort(s)
    s, a = s[order], a[order]
    # merge (numerically) degenerate rates: their poles coincide
    new = np.concatenate([[True], np.diff(s) > 1e-12 * s[1:]])
    grp = np.cumsum(new) - 1
    a = np.bincount(grp, a)
    s = s[new]
    return s, a


def complex_modulus_from_modes(eigenrate, mode_viscosity, omega, *, volume):
    """G*(omega) = 1/J*(omega) with J* of eq. J (series Kelvin-Voigt circuit).

    ``J*(omega) = sum_n a_n / (s_n + i omega)`` with ``a_n = 1 / (volume * eta_n)``
    (eq. J: ``J' = (1/Omega) sum (1/eta_n) s_n/(omega^2+s_n^2)``, ``J''`` likewise).

    Examples
    --------
    >>> g = complex_modulus_from_modes([2.0], [0.5], [0.0, 1.0], volume=1.0)
    >>> np.allclose(g, [1.0, 1.0 + 0.5j])   # one Kelvin-Voigt element: G_n + i eta_n omega
    True
    """
    s, a = _coefficients(eigenrate, mode_viscosity, volume)
    w = np.asarray(omega, float)
    J = (a / (s + 1j * w[..., None])).sum(-1)
    return 1.0 / J


def prony_series(eigenrate, mode_viscosity, *, volume, tol=4e-16) -> PronySeries:
    """Invert the series Kelvin-Voigt circuit (eq. J) of one packing into a Prony series.

    In Laplace variable p the compliance kernel is ``H(p) = sum_n a_n/(p + s_n)``,
    ``a_n = 1/(volume eta_n) > 0``. The modulus kernel ``1/H(p)`` is rational;
    its poles are the zeros ``-z_k`` of ``H``, one in each interval
    ``(s_k, s_{k+1})`` between consecutive eigenrates (H decreases
    monotonically from +inf to -inf there), found by vectorised bisection, so no
    polynomial root finding is needed. Residues give
    ``g_k = 1 / (z_k |H'(-z_k)|) > 0``; ``G_e = 1/H(0) = (sum 1/G_n)^-1 = G0``
    and ``eta_inf = 1 / sum a_n``. Hence
    ``G_r(t) = G_e + sum_k g_k exp(-z_k t)`` decreases monotonically from
    ``G_r(0+) = sum a_n s_n / (sum a_n)^2`` to G0.

    Parameters
    ----------
    eigenrate, mode_viscosity : array_like
        ``s_n`` and ``eta_n`` of one packing (NaN and non-positive entries,
        e.g. trivial or non-coupling modes, are dropped).
    volume : float
        The Omega of eq. J. Pass the cell volume if ``mode_viscosity`` is the
        paper's ``eta_n = k <s_n|B|s_n> / |<s_n|sigma>|^2``; pass 1 if it already
        includes the 1/Omega (i.e. ``J* = sum 1/(eta_n (s_n + i omega))``).

    Examples
    --------
    >>> pr = prony_series([1.0, 3.0], [1.0, 1.0], volume=1.0)
    >>> round(pr.G_e, 12), np.round(pr.rates, 12)   # 1/H(0) = 3/4; zero of H at p = -2
    (0.75, array([2.]))
    """
    s, a = _coefficients(eigenrate, mode_viscosity, volume)
    A = a.sum()
    G_e = 1.0 / np.sum(a / s)
    if s.size == 1:
        return PronySeries(G_e, 1.0 / A, np.empty(0), np.empty(0))
    lo, hi = s[:-1].copy(), s[1:].copy()

    def H(z):  # H(-z) = sum a_n / (s_n - z), chunked over roots
        out = np.empty_like(z)
        for c in range(0, z.size, 256):
            zc = z[c:c + 256]
            out[c:c + 256] = (a / (s - zc[:, None])).sum(axis=1)
        return out

    for _ in range(200):
        mid = 0.5 * (lo + hi)
        h = H(mid)
        # on (s_k, s_k+1), H(-z) runs from -inf (z -> s_k+) to +inf (z -> s_k+1-)
        neg = h < 0
        lo = np.where(neg, mid, lo)
        hi = np.where(neg, hi, mid)
        if np.all(hi - lo <= tol * hi):
            break
    z = 0.5 * (lo + hi)
    dH = np.empty_like(z)
    for c in range(0, z.size, 256):
        zc = z[c:c + 256]
        dH[c:c + 256] = (a / (s - zc[:, None]) ** 2).sum(axis=1)
    g = 1.0 / (z * dH)
    return PronySeries(float(G_e), float(1.0 / A), g, z)


def relaxation_modulus(modes: xr.Dataset, t, *, volume, beta=None) -> xr.DataArray:
    """Stress relaxation modulus G_r(t) of every packing from its modes (sec. IV D, Hatano's t^-1/2).

    Each packing's ``(eigenrate, mode_viscosity)`` is turned into an exact
    Prony series by :func:`prony_series` (the generalized-Maxwell inverse of
    the series Kelvin-Voigt circuit of eq. J) and evaluated at ``t`` (t > 0;
    the ``eta_inf delta(t)`` term is omitted). Use :func:`local_log_slope` on
    the ensemble mean to see the ``G_r ~ t^(-Delta)``, Delta = 1/2, regime, and
    :func:`slope_window` for its extent.

    Parameters
    ----------
    t : array_like
        Times in tau0.
    volume : float or DataArray over (pressure, packing)
        Normalisation Omega of eq. J, see :func:`prony_series`. ``modes.nc``
        holds the paper's eta_n, so this is the cell volume; without it at
        hand use ``cell_volume_from_gstar(modes, gstar).volume``.
    beta : float, optional
        Only this damping ratio (default: all).

    Returns
    -------
    DataArray ``G_r(pressure, packing, beta, t)`` in units of k (NaN for
    packings without modes).
    """
    _require(modes, ("eigenrate", "mode_viscosity"), "relaxation_modulus")
    ds = modes if beta is None else _select_beta(modes, beta, keep_dim=True)
    ds = ds.transpose("pressure", "packing", "beta", "mode")
    t = np.asarray(t, float)
    vol = xr.DataArray(volume) if not isinstance(volume, xr.DataArray) else volume
    vol = vol.broadcast_like(ds["eigenrate"].isel(beta=0, mode=0, drop=True)).transpose("pressure", "packing")
    s, eta = ds["eigenrate"].values, ds["mode_viscosity"].values
    out = np.full(s.shape[:3] + (t.size,), np.nan)
    for i, j, b in np.ndindex(*s.shape[:3]):
        ok = np.isfinite(s[i, j, b]) & np.isfinite(eta[i, j, b]) & (s[i, j, b] > 0) & (eta[i, j, b] > 0)
        if ok.any():
            out[i, j, b] = prony_series(s[i, j, b], eta[i, j, b],
                                        volume=float(vol.values[i, j])).relaxation_modulus(t)
    coords = {k: ds[k] for k in ("pressure", "packing", "beta") if k in ds.coords}
    coords["t"] = ("t", t, {"units": "tau0", "long_name": "time after the step strain"})
    return xr.DataArray(out, dims=("pressure", "packing", "beta", "t"), coords=coords,
                        attrs={"units": "k", "long_name": "stress relaxation modulus G_r(t)"})


def cell_volume_from_gstar(modes: xr.Dataset, gstar: xr.Dataset, *, beta=1.0) -> xr.Dataset:
    """The Omega of eq. J per packing, from the response's G0 and eta_inf and the modes.

    ``modes.nc`` stores the paper's ``eta_n`` (without 1/Omega) but not the cell
    volume. With *all* modes of a packing (``dense`` method), eq. J gives
    ``1/G0 = (1/Omega) sum_n 1/(eta_n s_n)`` and
    ``eta_inf = Omega / sum_n (1/eta_n)``, hence two independent estimates
    ``volume = G0 sum 1/(eta_n s_n)`` and ``volume_from_eta_inf = eta_inf sum 1/eta_n``.
    Their relative difference ``mismatch`` is a check that the mode set is
    complete and consistent with the direct solve (with a partial set of slow
    modes the second is wrong and the first slightly off).

    Returns
    -------
    Dataset over (pressure, packing) with ``volume``, ``volume_from_eta_inf``,
    ``mismatch``; pass ``volume`` to :func:`relaxation_modulus`.
    """
    _require(modes, ("eigenrate", "mode_viscosity"), "cell_volume_from_gstar")
    _require(gstar, ("G0", "eta_inf"), "cell_volume_from_gstar")
    m = _select_beta(modes, beta).transpose("pressure", "packing", "mode")
    g = _select_beta(gstar, beta)
    g0 = g["G0"].transpose("pressure", "packing").values
    eta_inf = g["eta_inf"].transpose("pressure", "packing").values
    s, eta = m["eigenrate"].values, m["mode_viscosity"].values
    ok = np.isfinite(s) & np.isfinite(eta) & (s > 0) & (eta > 0)
    inv_eta_s = np.where(ok, 1.0 / np.where(ok, eta * s, 1.0), 0.0).sum(axis=2)
    inv_eta = np.where(ok, 1.0 / np.where(ok, eta, 1.0), 0.0).sum(axis=2)
    have = ok.any(axis=2)
    v1 = np.where(have, g0 * inv_eta_s, np.nan)
    v2 = np.where(have, eta_inf * inv_eta, np.nan)
    dims = ("pressure", "packing")
    return xr.Dataset({
        "volume": (dims, v1, {"units": "rho^2", "long_name": "cell volume Omega = G0 sum 1/(eta_n s_n)"}),
        "volume_from_eta_inf": (dims, v2, {"units": "rho^2", "long_name": "Omega = eta_inf sum 1/eta_n"}),
        "mismatch": (dims, np.abs(v2 / v1 - 1), {"units": "1", "long_name": "relative difference"}),
    }, coords={"pressure": m["pressure"].values, "packing": m["packing"].values})


# --------------------------------------------------------------------------- summary.json

def summary(*, collapse=None, quasistatic=None, dos=None, nonaffinity=None, crossover=None, viscosity=None,
            beta_zero=None) -> dict:
    """``{name: {"value": v, "error": e}}`` of the headline numbers (for ``summary.json``).

    Always has ``mu``, ``lambda``, ``Delta``, ``Delta_prime``, ``lambda_prime``,
    ``eta0_beta_exponent``, ``eta_inf_beta_exponent`` (NaN when the analysis
    was not given), plus the other numbers of the results passed.

    Examples
    --------
    >>> sorted(summary())[:3]
    ['Delta', 'Delta_prime', 'eta0_beta_exponent']
    """
    out = {k: NAN_ESTIMATE for k in ("mu", "lambda", "Delta", "Delta_prime", "lambda_prime",
                                     "eta0_beta_exponent", "eta_inf_beta_exponent")}
    if collapse is not None:
        out.update(mu=collapse.mu, Delta=collapse.Delta, collapse_quality=Estimate(collapse.quality, float("nan")))
        out["lambda"] = collapse.lambda_
    if quasistatic is not None:
        out.update(mu_quasistatic=quasistatic.mu, lambda_minus_mu_quasistatic=quasistatic.lambda_minus_mu,
                   lambda_quasistatic=quasistatic.lambda_)
    if dos is not None:
        out.update(Delta_prime=dos.Delta_prime, lambda_prime=dos.lambda_prime,
                   dos_collapse_quality=Estimate(dos.quality, float("nan")))
    if nonaffinity is not None:
        out.update(nonaffinity_constant=nonaffinity.constant, nonaffinity_slope=nonaffinity.slope)
    if crossover is not None:
        out.update(eta0_beta_exponent=crossover.eta0_exponent, eta_inf_beta_exponent=crossover.eta_inf_exponent,
                   eta0_weak_beta_exponent=crossover.eta0_weak_exponent,
                   eta_inf_weak_beta_exponent=crossover.eta_inf_weak_exponent,
                   beta_dos_collapse_quality=Estimate(crossover.collapse_quality, float("nan")))
    if viscosity is not None:
        out["eta_s_spearman"] = viscosity.spearman_pooled
    if beta_zero is not None:
        out["beta0_max_relative_deviation"] = Estimate(beta_zero.max_relative_deviation, float("nan"))
    return {k: v.as_dict() for k, v in out.items()}
