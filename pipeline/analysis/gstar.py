"""The critical scaling of G*(omega): the collapse of sec. III B, eqs. G0 and eta0, eq. beta0.

* :func:`collapse_exponents` fits mu and lambda of the scaling ansatz
  ``G*/k = Delta z^mu  G*(omega tau0 / Delta z^lambda)`` by the
  Houdayer-Hartmann collapse of G' and G'' (:mod:`pipeline.analysis.collapse`);
  :func:`rescale_gstar` gives the rescaled curves of Fig. 4b.
* :func:`quasistatic_scaling` fits eq. G0 (``G0 ~ Delta z^mu``) and eq. eta0
  (``eta0 ~ Delta z^-(lambda - mu)``) directly.
* :func:`beta_zero_check` checks eq. beta0, ``G* = G0 (1 + i omega tau0)`` at beta = 0.

Input: ``gstar.nc`` (:mod:`pipeline.datasets`); statistics conventions in
:mod:`pipeline.analysis.stats`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from pipeline.analysis.collapse import (
    Curve,
    bootstrap_collapse,
    check_inside_grid,
    houdayer_hartmann_terms,
    minimise_collapse,
)
from pipeline.analysis.selection import packing_delta_z, require_variables, select_beta
from pipeline.analysis.stats import (
    LN10,
    Estimate,
    PowerLawFit,
    as_generator,
    bootstrap_estimate,
    fit_power_law,
    mean_sem,
    resample_packings,
)
from pipeline.errors import AnalysisError, CollapseError

logger = logging.getLogger(__name__)

__all__ = [
    "CollapseResult", "collapse_exponents", "rescale_gstar", "QuasistaticScaling", "quasistatic_scaling",
    "BetaZeroCheck", "beta_zero_check",
]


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


def _valid_packings(arr):
    """Boolean (pressure, packing): packings with at least one finite entry in trailing dims."""
    arr = np.asarray(arr, float)
    return np.isfinite(arr.reshape(arr.shape[0], arr.shape[1], -1)).any(axis=2)


def _log_error(mean, sem, floor):
    """Error of log10(mean): sem / (mean ln 10), at least ``floor`` / ln 10 (relative floor)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.abs(sem / mean)
    rel = np.where(np.isfinite(rel), np.maximum(rel, floor), floor)
    return rel / LN10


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
        m1, s1 = mean_sem(gp[a], idx[a])
        m2, s2 = mean_sem(gpp[a], idx[a])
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
    quality S (:mod:`pipeline.analysis.collapse`) of the G' and G'' families together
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
    require_variables(gstar, ("storage_modulus", "loss_modulus"), "collapse_exponents")
    ds = select_beta(gstar, beta).transpose("pressure", "packing", "omega")
    omega = ds["omega"].values.astype(float)
    win = (omega > 0) & (omega < omega_max)
    if win.sum() < min_points_per_curve:
        raise AnalysisError(f"collapse_exponents: only {int(win.sum())} frequencies in 0 < omega < {omega_max}")
    omega = omega[win]
    gp = ds["storage_modulus"].values[..., win]
    gpp = ds["loss_modulus"].values[..., win]
    dz = packing_delta_z(ds)
    valid = _valid_packings(gp) & _valid_packings(gpp) & np.isfinite(dz)
    mu_grid = np.linspace(0.2, 2.6, 13) if mu_grid is None else np.asarray(mu_grid, float)
    lambda_grid = np.linspace(0.6, 4.0, 18) if lambda_grid is None else np.asarray(lambda_grid, float)

    def fit(idx, start):
        mdz, m1, m2, e1, e2 = _gstar_ensemble(gp, gpp, dz, idx, relative_error_floor)

        def terms_of(p):
            c1, c2 = _gstar_curves(omega, mdz, m1, m2, e1, e2, p[0], p[1])
            return houdayer_hartmann_terms(c1) + houdayer_hartmann_terms(c2)

        return mdz, minimise_collapse(terms_of, (mu_grid, lambda_grid), min_overlap=min_overlap, start=start)

    idx0 = resample_packings(valid, None)
    mdz, m1, m2, _, _ = _gstar_ensemble(gp, gpp, dz, idx0, relative_error_floor)
    usable = [a for a in range(len(idx0)) if np.isfinite(mdz[a]) and mdz[a] > 0
              and min(np.isfinite(np.log10(np.where(m1[a] > 0, m1[a], np.nan))).sum(),
                      np.isfinite(np.log10(np.where(m2[a] > 0, m2[a], np.nan))).sum()) >= min_points_per_curve]
    if len(usable) < 2:
        raise AnalysisError(f"collapse_exponents needs at least two pressures with {min_points_per_curve} "
                            f"points at beta = {beta:g}, omega < {omega_max}; got {len(usable)}")
    mdz, best = fit(idx0, None)
    check_inside_grid(best.params, (mu_grid, lambda_grid), ("mu", "lambda"), "G*")
    if best.quality > max_quality:
        raise CollapseError(f"G* does not collapse: best Houdayer-Hartmann quality S = {best.quality:.3g} "
                            f"> {max_quality:g} at mu = {best.params[0]:.3g}, lambda = {best.params[1]:.3g}")
    reps, failed = bootstrap_collapse(
        lambda rng: fit(resample_packings(valid, rng), None if regrid else best.params)[1],
        n_bootstrap, as_generator(seed), max_quality, (mu_grid, lambda_grid), "G*")
    mu, lam = best.params
    res = CollapseResult(
        mu=bootstrap_estimate(mu, reps[:, 0]), lambda_=bootstrap_estimate(lam, reps[:, 1]),
        Delta=bootstrap_estimate(mu / lam, reps[:, 0] / reps[:, 1]), quality=best.quality,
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
    ds = select_beta(gstar, beta)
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
    require_variables(gstar, ("G0", "eta0"), "quasistatic_scaling")
    ds = select_beta(gstar, beta)
    dz = ds["delta_z"].transpose("pressure", "packing").values.astype(float)
    table = {}
    for name in ("G0", "eta0"):
        v = np.where(np.isfinite(dz), ds[name].transpose("pressure", "packing").values.astype(float), np.nan)
        idx = resample_packings(np.isfinite(v), None)
        stats = [mean_sem(v[a], idx[a]) for a in range(v.shape[0])]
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
    require_variables(gstar, ("storage_modulus", "loss_modulus", "G0"), "beta_zero_check")
    ds = select_beta(gstar, 0.0)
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

