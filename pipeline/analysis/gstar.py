"""The critical scaling of G*(omega): the collapse of sec. III B, eqs. G0 and eta0, eq. beta0.

* :func:`collapse_exponents` fits mu and lambda of the scaling ansatz
  ``G*/k = Delta z^mu  G*(omega tau0 / Delta z^lambda)`` by the
  Houdayer-Hartmann collapse of G' and G'' (:mod:`pipeline.analysis.collapse`);
  :func:`rescale_gstar` gives the rescaled curves of Fig. 4b.
* :func:`quasistatic_scaling` fits eq. G0 (``G0 ~ Delta z^mu``) and eq. eta0
  (``eta0 ~ Delta z^-(lambda - mu)``) directly.
* :func:`delta_z_scaling` fits the ensemble's ``Delta z ~ (p/k)^x`` (the
  paper's scaling variable assumes x = 1/2);
* :func:`beta_zero_check` checks eq. beta0, ``G* = G0 (1 + i omega tau0)`` at beta = 0.

Every fit takes ``distance`` (how the distance to jamming is measured) and
``pressures`` (a pressure subset), the choices that
:mod:`pipeline.analysis.variants` varies for the systematic errors.

Input: ``gstar.nc`` (:mod:`pipeline.datasets`); statistics conventions in
:mod:`pipeline.analysis.stats`.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from pipeline.analysis.collapse import (
    ScalingFamily,
    Terms,
    bootstrap_collapse,
    check_inside_grid,
    minimise_batch,
    minimise_collapse,
    objective_value,
    replicate_minima,
)
from pipeline.analysis.selection import distance_to_jamming, pressure_subset, require_variables, select_beta
from pipeline.analysis.stats import (
    LN10,
    NAN_ESTIMATE,
    Estimate,
    PowerLawFit,
    as_generator,
    bootstrap_estimate,
    combine_errors,
    fit_power_law,
    mean_sem,
    resample_packings,
)
from pipeline.analysis.units import (
    CONTACT_STIFFNESS,
    critical_frequency_window,
    critical_time,
    effective_stiffness,
    ensemble_stiffness,
)
from pipeline.analysis.variants import VariantTable
from pipeline.errors import AnalysisError, CollapseError

logger = logging.getLogger(__name__)

__all__ = [
    "CollapseResult", "collapse_exponents", "rescale_gstar", "QuasistaticScaling", "quasistatic_scaling",
    "DeltaZScaling", "delta_z_scaling", "COMPONENTS", "paired_difference", "LossModulusSlope", "critical_loss_slope",
    "BetaZeroCheck",
    "beta_zero_check",
]


# --------------------------------------------------------------------------- G* collapse (sec. III B)

@dataclass(frozen=True)
class CollapseResult:
    """Critical collapse of G*(omega) (sec. III B).

    ``quality`` is the Houdayer-Hartmann S at the optimum (of G' and G''
    jointly, or of the one ``component``); ``bootstrap`` holds the (mu,
    lambda) replicates that succeeded, ``replicates`` all of them in the order
    of the resamples (NaN rows: failed), so that two components can be paired; ``distance`` says how the
    distance to jamming was measured (:data:`pipeline.analysis.selection.DISTANCES`:
    with ``"sqrt_p"`` the exponents are those of ``(p/k)^(1/2)``), ``pressures``
    the pressure subset; ``variants`` the analysis variants behind the
    systematic errors (:func:`pipeline.analysis.variants.with_systematics`), if any.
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
    distance: str = "z-4"
    pressures: str = "all"
    variants: VariantTable | None = field(default=None, repr=False)
    component: str = "both"
    replicates: np.ndarray | None = field(default=None, repr=False)
    landscape: xr.DataArray | None = field(default=None, repr=False)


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


def _log10_positive(v):
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(v > 0, np.log10(np.where(v > 0, v, 1.0)), np.nan)


def _ensemble_means(values, idx):
    """Per pressure a: mean and standard error over the packings idx[a] of values[a] (packing first)."""
    stats = [mean_sem(values[a], idx[a]) for a in range(values.shape[0])]
    return np.array([m for m, _ in stats]), np.array([e for _, e in stats])


#: The parts of G* a collapse can fit (:func:`collapse_exponents`): both, G' alone or G'' alone.
COMPONENTS = {"both": ("storage", "loss"), "storage": ("storage",), "loss": ("loss",)}


def _gstar_family(omega, parts, dist, idx, floor, k_eff=None):
    """The ensemble-mean curves (log10) of ``parts`` (G', G'' arrays) as one :class:`ScalingFamily`, mean distances.

    ``k_eff`` (pressure, packing), for a contact law other than the harmonic
    one: ``parts`` are then already G / k_eff, and each pressure's
    ``log10 omega tau0`` becomes ``log10 omega tau_eff`` with the mean k_eff of
    the packings ``idx`` (:mod:`pipeline.analysis.units`).
    """
    with warnings.catch_warnings():
        if k_eff is not None:  # a pressure's frequencies beyond its omega tau_eff window are all NaN by design
            warnings.filterwarnings("ignore", "Mean of empty slice|Degrees of freedom", RuntimeWarning)
        stats = [_ensemble_means(v, idx) for v in parts]
    mdist = np.array([np.nanmean(dist[a][i]) if i.size else np.nan for a, i in enumerate(idx)])
    lw = np.broadcast_to(np.log10(omega), stats[0][0].shape)
    if k_eff is not None:
        kbar = np.array([np.nanmean(k_eff[a][i]) if i.size else np.nan for a, i in enumerate(idx)])
        lw = lw - np.log10(kbar)[:, None]
    fam = ScalingFamily(np.stack([lw] * len(parts)), np.stack([_log10_positive(m) for m, _ in stats]),
                        np.stack([_log_error(m, e, floor) for m, e in stats]))
    return fam, mdist


def collapse_exponents(gstar: xr.Dataset, *, omega_max=0.3, beta=1.0, n_bootstrap=100, seed=0, distance="z-4",
                       pressures="all", mu_grid=None, lambda_grid=None, relative_error_floor=0.01, min_overlap=0.5,
                       max_quality=10.0, min_points_per_curve=3, regrid=True, grid_radius=3,
                       xatol=1e-4, component="both", landscape_grid=None) -> CollapseResult:
    """Fit mu and lambda of the critical scaling ansatz of G*(omega) (sec. III B).

    The ansatz ``G*/k = Delta z^mu  G*(omega tau0 / Delta z^lambda)`` is tested by
    plotting ``log10[(G'/k)/Delta z^mu]`` and ``log10[(G''/k)/Delta z^mu]``
    against ``log10[omega tau0 / Delta z^lambda]``, one curve per pressure
    (ensemble means over packings, ``Delta z`` the ensemble mean), for
    ``0 < omega tau0 < omega_max``. The objective is the Houdayer-Hartmann
    quality S (:mod:`pipeline.analysis.collapse`) of the G' and G'' families together
    (their residual terms are pooled), or of one of them (``component``). Errors of the log ordinates are the
    standard errors of the ensemble means, at least ``relative_error_floor``.
    The minimum is located on the grid ``mu_grid x lambda_grid`` (one batched
    evaluation) and refined by Nelder-Mead; bootstrap replicates (packings
    resampled within each pressure) repeat the grid search (``regrid=True``)
    on the grid points within ``grid_radius`` steps of the main optimum
    (``None``: the whole grid); with ``regrid=False`` they restart
    Nelder-Mead from the optimum, faster but the objective is piecewise
    smooth and such errors can come out too small. Paper:
    mu = 1.05(5), lambda = 1.95(5), Delta = mu / lambda = 0.54.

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
    distance : str
        The distance to jamming in the ansatz
        (:func:`pipeline.analysis.selection.distance_to_jamming`): ``"z-4"``
        (the paper's Delta z), ``"z-z_iso"`` or ``"sqrt_p"`` (then mu and lambda
        are the exponents of ``(p/k)^(1/2)``).
    pressures : str
        The pressure subset (:func:`pipeline.analysis.selection.pressure_subset`).
    max_quality : float
        Raise :class:`CollapseError` when the best S exceeds it (S ~ 1 is a
        collapse within error bars).
    min_overlap : float
        Fraction of points that must overlap another curve.
    xatol : float
        Nelder-Mead's tolerance in the exponents (bootstrap replicates use ten
        times it: their spread, not their last digit, is the error).
    component : {"both", "storage", "loss"}
        Collapse G' and G'' together (the paper's single (mu, lambda)), G'
        alone or G'' alone. The bootstrap resamples do not depend on it (the
        same packings are valid for every component), so replicate ``i`` of
        two components is the same resample (``replicates`` of :class:`CollapseResult`).
    landscape_grid : (mu values, lambda values), optional
        Also evaluate S on this grid (``landscape`` of :class:`CollapseResult`, for the figure of S(mu, lambda)).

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
    if component not in COMPONENTS:
        raise AnalysisError(f"collapse_exponents: component must be one of {', '.join(COMPONENTS)}, "
                            f"got {component!r}")
    ds, omega, parts, dist, valid, k_eff = _collapse_window(gstar, beta, pressures, omega_max,
                                                            min_points_per_curve, distance, component)
    mu_grid = np.linspace(0.2, 2.6, 13) if mu_grid is None else np.asarray(mu_grid, float)
    lambda_grid = np.linspace(0.6, 4.0, 18) if lambda_grid is None else np.asarray(lambda_grid, float)

    def prepared(idx):
        """The rescalable family of the ensemble idx and the log10 of its mean distances."""
        return _rescalable_family(omega, parts, dist, idx, relative_error_floor, k_eff)

    idx0 = resample_packings(valid, None)
    fam0, mdist0 = _gstar_family(omega, parts, dist, idx0, relative_error_floor, k_eff)   # for the checks
    per_curve = fam0.valid.sum(axis=-1).min(axis=0)          # points of the poorer component per pressure
    usable = np.isfinite(mdist0) & (mdist0 > 0) & (per_curve >= min_points_per_curve)
    if usable.sum() < 2:
        raise AnalysisError(f"collapse_exponents needs at least two pressures with {min_points_per_curve} "
                            f"points at beta = {beta:g}, omega < {omega_max}; got {int(usable.sum())}")
    fam0, ld0, mdist = prepared(idx0)

    def terms_of(p):
        chi2, n_terms, n_points = fam0.terms((p[:, 1:2] * ld0)[:, None, :], (p[:, 0:1] * ld0)[:, None, :])
        return Terms(chi2.sum(-1), n_terms.sum(-1), n_points.sum(-1))

    best = minimise_collapse(terms_of, (mu_grid, lambda_grid), min_overlap=min_overlap, xatol=xatol)
    landscape = None if landscape_grid is None else _quality_landscape(terms_of, landscape_grid, min_overlap,
                                                                       component)
    what = {"both": "G*", "storage": "G'", "loss": "G''"}[component]
    check_inside_grid(best.params, (mu_grid, lambda_grid), ("mu", "lambda"), what)
    if best.quality > max_quality:
        raise CollapseError(f"{what} does not collapse: best Houdayer-Hartmann quality S = {best.quality:.3g} "
                            f"> {max_quality:g} at mu = {best.params[0]:.3g}, lambda = {best.params[1]:.3g}")
    # bootstrap: all replicates minimised together (a local grid around the optimum, then compass search)
    rng = as_generator(seed)
    reps_in = [prepared(resample_packings(valid, rng)) for _ in range(n_bootstrap)]
    minima, replicates = _replicate_minima(reps_in, best.params, (mu_grid, lambda_grid), n_bootstrap, min_overlap,
                                           grid_radius if regrid else 0, 10 * xatol, max_quality)
    reps, failed = bootstrap_collapse(lambda _rng: next(minima), n_bootstrap, rng, max_quality,
                                      (mu_grid, lambda_grid), what)
    mu, lam = best.params
    res = CollapseResult(
        mu=bootstrap_estimate(mu, reps[:, 0]), lambda_=bootstrap_estimate(lam, reps[:, 1]),
        Delta=bootstrap_estimate(mu / lam, reps[:, 0] / reps[:, 1]), quality=best.quality,
        n_terms=best.terms.n_terms, n_points=best.terms.n_points, beta=float(beta), omega_max=float(omega_max),
        delta_z=xr.DataArray(mdist, dims="pressure", coords={"pressure": ds["pressure"].values},
                             attrs={"units": "1", "long_name": f"ensemble mean distance to jamming ({distance})"}),
        bootstrap=reps, n_failed_replicates=failed, distance=distance, pressures=pressures, component=component,
        replicates=replicates, landscape=landscape)
    logger.info("%s collapse (%s, %s, omega < %g): mu = %s, lambda = %s, Delta = %s, S = %.3g", what, distance,
                pressures, omega_max, res.mu, res.lambda_, res.Delta, res.quality)
    return res


def _collapse_window(gstar, beta, pressures, omega_max, min_points_per_curve, distance, component):
    """The data of a collapse: G', G'' in the fit window 0 < omega tau0 < omega_max, distances, valid packings.

    For a contact law other than the harmonic one the moduli are G / k_eff and
    the window is ``0 < omega tau_eff < omega_max`` at each pressure (the mean
    k_eff of its packings; :mod:`pipeline.analysis.units`); the last value
    returned is k_eff (pressure, packing), None for harmonic contacts.
    """
    ds = select_beta(gstar, beta).transpose("pressure", "packing", "omega")
    ds = ds.isel(pressure=np.flatnonzero(pressure_subset(ds["pressure"].values, pressures)))
    omega = ds["omega"].values.astype(float)
    k_eff = effective_stiffness(ds)
    kbar = None if k_eff is None else ensemble_stiffness(ds)
    top = omega_max if kbar is None else omega_max * np.nanmax(kbar)   # omega tau_eff = omega tau0 / (k_eff / k)
    win = (omega > 0) & (omega < top)
    if win.sum() < min_points_per_curve:
        raise AnalysisError(f"collapse_exponents: only {int(win.sum())} frequencies in 0 < omega < {omega_max}")
    omega = omega[win]
    gp = ds["storage_modulus"].values[..., win]
    gpp = ds["loss_modulus"].values[..., win]
    if k_eff is not None:
        outside = omega[None, :] >= omega_max * kbar[:, None]   # (pressure, omega): beyond this pressure's window
        gp, gpp = (np.where(outside[:, None, :], np.nan, g / k_eff[..., None]) for g in (gp, gpp))
    dist = distance_to_jamming(ds, distance)
    valid = _valid_packings(gp) & _valid_packings(gpp) & np.isfinite(dist)
    parts = [{"storage": gp, "loss": gpp}[c] for c in COMPONENTS[component]]
    return ds, omega, parts, dist, valid, k_eff


def _rescalable_family(omega, parts, dist, idx, floor, k_eff=None):
    """The rescalable family of the ensemble idx, the log10 of its mean distances (0 where not finite), the means."""
    fam, mdist = _gstar_family(omega, parts, dist, idx, floor, k_eff)
    with np.errstate(invalid="ignore", divide="ignore"):
        ld = np.where(mdist > 0, np.log10(np.where(mdist > 0, mdist, 1.0)), np.nan)
    keep = np.isfinite(ld)
    fam.valid = fam.valid & np.broadcast_to(keep[None, :, None], fam.valid.shape)
    return fam, np.where(keep, ld, 0.0), mdist


def _collapse_quality(fam, ld, p, min_overlap):
    """S at parameter points p (..., P, 2) = (mu, lambda): x = log w - lambda log d, y = log G - mu log d."""
    chi2, n_terms, n_points = fam.terms((p[..., 1:2] * ld)[..., None, :], (p[..., 0:1] * ld)[..., None, :])
    return objective_value(Terms(chi2.sum(-1), n_terms.sum(-1), n_points.sum(-1)), min_overlap)


def _quality_landscape(terms_of, landscape_grid, min_overlap, component):
    """The Houdayer-Hartmann S of the main ensemble on the grid ``landscape_grid`` (mu values, lambda values)."""
    lm, ll = (np.asarray(g, float) for g in landscape_grid)
    mesh = np.stack([m.ravel() for m in np.meshgrid(lm, ll, indexing="ij")], axis=1)
    vals = np.concatenate([np.asarray(objective_value(terms_of(mesh[c:c + 64]), min_overlap), float).reshape(-1)
                           for c in range(0, len(mesh), 64)])
    return xr.DataArray(vals.reshape(lm.size, ll.size), dims=("mu", "lambda"), coords={"mu": lm, "lambda": ll},
                        attrs={"long_name": f"Houdayer-Hartmann S of the {component} collapse", "units": "1"})


def _replicate_minima(reps_in, start, grids, n_bootstrap, min_overlap, radius, min_step, max_quality):
    """The bootstrap replicates' minima of S, minimised together from ``start``: an iterator, and the kept (mu, lambda).

    The kept parameters (NaN where a replicate's minimum left the grid or exceeds ``max_quality``:
    :func:`~pipeline.analysis.collapse.bootstrap_collapse`'s rule) are in the order of the resamples.
    """
    mu_grid, lambda_grid = grids
    minima = iter(())
    replicates = np.full((n_bootstrap, 2), np.nan)
    if reps_in:
        stack = ScalingFamily.stack([r[0] for r in reps_in])
        lds = np.stack([r[1] for r in reps_in])

        def batch(rows, points):
            return _collapse_quality(stack.take(rows, new_axis=True), lds[rows][:, None, :], points, min_overlap)

        params, values = minimise_batch(batch, grids, np.tile(start, (n_bootstrap, 1)), radius=radius,
                                        min_step=min_step)
        minima = replicate_minima(params, values)
        inside = np.all((params >= [mu_grid[0], lambda_grid[0]]) & (params <= [mu_grid[-1], lambda_grid[-1]]), axis=1)
        kept = inside & (values <= max_quality)
        replicates[kept] = params[kept]
    return minima, replicates


def paired_difference(a: CollapseResult, b: CollapseResult, index=1) -> Estimate:
    """``a - b`` of one exponent (``index`` 0: mu, 1: lambda) of two collapses of the same resamples.

    The error is the standard deviation of the replicate differences over the
    resamples that succeeded in both (``replicates`` of :class:`CollapseResult`): the
    two fits share the packings, so their errors are correlated and a
    quadrature sum would be wrong.

    Examples
    --------
    >>> import dataclasses
    >>> r = CollapseResult(*(Estimate(1.0, 0.1),) * 3, 1.0, 1, 1, 1.0, 0.3, None, np.zeros((0, 2)))
    >>> a = dataclasses.replace(r, lambda_=Estimate(2.0, 0.1), replicates=np.array([[1, 2.1], [1, 1.9], [1, np.nan]]))
    >>> b = dataclasses.replace(r, lambda_=Estimate(1.5, 0.1), replicates=np.array([[1, 1.6], [1, 1.5], [1, 1.5]]))
    >>> e = paired_difference(a, b); round(e.value, 12), round(e.error, 12)
    (0.5, 0.070710678119)
    """
    va = (a.mu, a.lambda_)[index].value
    vb = (b.mu, b.lambda_)[index].value
    if a.replicates is None or b.replicates is None or a.replicates.shape != b.replicates.shape:
        return Estimate(va - vb, float("nan"))
    return bootstrap_estimate(va - vb, a.replicates[:, index] - b.replicates[:, index])


def rescale_gstar(gstar: xr.Dataset, mu: float, lambda_: float, *, beta=1.0) -> xr.Dataset:
    """Ensemble-mean G', G'' rescaled by the ansatz of sec. III B (for Fig. 4b).

    Returns a Dataset over (pressure, omega) with ``x = omega / Delta z^lambda``,
    ``storage_scaled = G' / Delta z^mu``, ``loss_scaled = G'' / Delta z^mu``;
    in the units k_eff, tau_eff of a contact law other than the harmonic one
    (:mod:`pipeline.analysis.units`), as :func:`collapse_exponents` fits them.
    """
    ds = select_beta(gstar, beta)
    dz = ds["delta_z"].mean("packing")
    gp, gpp, omega = ds["storage_modulus"], ds["loss_modulus"], ds["omega"]
    k, t = "k", "tau0"
    if effective_stiffness(ds) is not None:
        k_eff = ds[CONTACT_STIFFNESS]
        gp, gpp = gp / k_eff, gpp / k_eff
        omega = omega / k_eff.mean("packing")
        k, t = "k_eff", "tau_eff"
    out = xr.Dataset({
        "x": (omega / dz**lambda_).assign_attrs(units="1", long_name=f"omega {t} / Delta z^lambda"),
        "storage_scaled": (gp.mean("packing") / dz**mu).assign_attrs(
            units="1", long_name=f"(G'/{k}) / Delta z^mu"),
        "loss_scaled": (gpp.mean("packing") / dz**mu).assign_attrs(
            units="1", long_name=f"(G''/{k}) / Delta z^mu"),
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
    distance: str = "z-4"
    pressures: str = "all"
    variants: VariantTable | None = field(default=None, repr=False)


def _per_pressure(ds, name, dist, scale=None):
    """Ensemble means and standard errors per pressure of ``ds[name]`` (divided by ``scale`` per packing, if given)."""
    v = np.where(np.isfinite(dist), ds[name].transpose("pressure", "packing").values.astype(float), np.nan)
    if scale is not None:
        v = v / scale
    return _ensemble_means(v, resample_packings(np.isfinite(v), None))


def quasistatic_scaling(gstar: xr.Dataset, *, beta=1.0, distance="z-4", pressures="all",
                        min_points=3) -> QuasistaticScaling:
    """Fit G0 ~ Delta z^mu (eq. G0) and eta0 ~ Delta z^-(lambda - mu) (eq. eta0) directly.

    Ensemble means of ``G0`` and ``eta0`` per pressure (errors: standard errors
    of the mean) against the ensemble mean distance to jamming (``distance``,
    :func:`pipeline.analysis.selection.distance_to_jamming`; pressure subset
    ``pressures``), weighted least squares in log-log (:func:`~pipeline.analysis.stats.fit_power_law`).
    ``lambda = mu + (lambda - mu)`` with the two errors added in quadrature (an
    approximation: the fits share Delta z). Paper: mu = 1, lambda - mu = 1.
    For a contact law other than the harmonic one G0 is G0 / k_eff
    (:mod:`pipeline.analysis.units`; eta0 / (k_eff tau_eff) is eta0 / (k tau0)).
    """
    require_variables(gstar, ("G0", "eta0"), "quasistatic_scaling")
    ds = select_beta(gstar, beta)
    ds = ds.isel(pressure=np.flatnonzero(pressure_subset(ds["pressure"].values, pressures)))
    dist = distance_to_jamming(ds.transpose("pressure", "packing", ...), distance)
    table = {}
    k_eff = effective_stiffness(ds.transpose("pressure", "packing", ...))
    for name in ("G0", "eta0"):
        table[name], table[name + "_error"] = _per_pressure(ds, name, dist, k_eff if name == "G0" else None)
    mdz = np.array([np.nanmean(row) if np.isfinite(row).any() else np.nan for row in dist])
    g0 = fit_power_law(mdz, table["G0"], table["G0_error"], min_points=min_points)
    eta = fit_power_law(mdz, table["eta0"], table["eta0_error"], min_points=min_points)
    lmm = Estimate(-eta.exponent.value, eta.exponent.error)
    lam = Estimate(g0.exponent.value + lmm.value, math.hypot(g0.exponent.error, lmm.error))
    tab = xr.Dataset({k: ("pressure", v) for k, v in table.items()},
                     coords={"pressure": ds["pressure"].values, "delta_z": ("pressure", mdz)})
    return QuasistaticScaling(g0.exponent, lmm, lam, g0, eta, tab, distance, pressures)


# --------------------------------------------------------------------------- Delta z against p

@dataclass(frozen=True)
class DeltaZScaling:
    """The ensemble's distance to jamming against pressure: ``Delta z ~ (p/k)^exponent``.

    ``table`` holds, per pressure, the ensemble mean ``delta_z``, its standard
    error and the local exponent ``local_exponent`` between neighbouring
    pressures (assigned to the geometric mean pressure of the pair, NaN at the
    last). The paper's scaling variable assumes ``exponent = 1/2``; a collapse
    exponent x measured in Delta z then corresponds to ``2 exponent x`` in
    ``(p/k)^(1/2)``.
    """

    exponent: Estimate
    amplitude: Estimate
    chi2_reduced: float
    table: xr.Dataset
    definition: str = "z-4"
    pressures: str = "all"
    variants: VariantTable | None = field(default=None, repr=False)


def delta_z_scaling(gstar: xr.Dataset, *, beta=1.0, definition="z-4", pressures="all", n_bootstrap=100,
                    seed=0, min_points=3) -> DeltaZScaling:
    """Fit the ensemble's ``Delta z ~ (p/k)^exponent`` (the paper assumes 1/2: Delta z ~ Delta phi^(1/2) ~ p^(1/2)).

    Ensemble mean Delta z per pressure (``definition``: ``"z-4"`` or
    ``"z-z_iso"``) against the pressure coordinate (``p / <k_eff>`` for a
    contact law other than the harmonic one, :mod:`pipeline.analysis.units`:
    the overlap scale, so that the exponent is comparable with the harmonic
    1/2), weighted least squares in log-log; the exponent's error is the standard deviation over
    ``n_bootstrap`` replicates of the packings resampled within each pressure
    (the fit error without bootstrap).

    Examples
    --------
    >>> import xarray as xr
    >>> p = np.array([1e-2, 1e-3, 1e-4]); dz = 2 * p[:, None] ** 0.55 * np.array([[0.99, 1.01]])
    >>> g = xr.Dataset(coords={"pressure": p, "delta_z": (("pressure", "packing"), dz)})
    >>> round(delta_z_scaling(g, n_bootstrap=0).exponent.value, 6)
    0.55
    """
    if definition == "sqrt_p":
        raise AnalysisError("delta_z_scaling: the distance must be a Delta z (z-4 or z-z_iso), not sqrt_p")
    ds = select_beta(gstar, beta) if "beta" in gstar.dims else gstar
    ds = ds.isel(pressure=np.flatnonzero(pressure_subset(ds["pressure"].values, pressures)))
    pressure = ds["pressure"].values.astype(float)
    kbar = ensemble_stiffness(ds.transpose("pressure", "packing", ...))
    p = pressure if kbar is None else pressure / kbar   # p / k_eff for a contact law other than the harmonic one
    dz = distance_to_jamming(ds, definition)
    valid = np.isfinite(dz)
    mean, sem = _ensemble_means(dz, resample_packings(valid, None))
    fit = fit_power_law(p, mean, sem, min_points=min_points)
    rng = as_generator(seed)
    reps = []
    for _ in range(n_bootstrap):
        m, e = _ensemble_means(dz, resample_packings(valid, rng))
        try:
            reps.append(fit_power_law(p, m, e, min_points=min_points).exponent.value)
        except AnalysisError:
            continue
    exponent = bootstrap_estimate(fit.exponent.value, reps) if n_bootstrap else fit.exponent
    order = np.argsort(p)
    local = np.full(p.size, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        ls = np.diff(np.log(mean[order])) / np.diff(np.log(p[order]))
    local[order[:-1]] = ls
    table = xr.Dataset({"delta_z": ("pressure", mean), "delta_z_error": ("pressure", sem),
                        "local_exponent": ("pressure", local)}, coords={"pressure": pressure})
    table["local_exponent"].attrs["long_name"] = "d ln Delta z / d ln p between this and the next higher pressure"
    if kbar is not None:
        table["p_over_k_eff"] = ("pressure", p, {"long_name": "p / <k_eff>, the pressure the fit uses"})
    return DeltaZScaling(exponent, fit.amplitude, fit.chi2_reduced, table, definition, pressures)


# --------------------------------------------------------------------------- the critical regime of G''

@dataclass(frozen=True)
class LossModulusSlope:
    """``G'' ~ omega^Delta`` in the critical regime ``1/tau* << omega << 1/tau0`` at the pressure closest to jamming.

    The frequency-domain twin of ``G_r ~ t^-Delta`` (sec. IV D): it needs
    only ``gstar.nc``. ``exponent`` (paper: Delta = 1/2 predicted, 0.54 from
    the collapse) has a bootstrap error over packings and a systematic one
    over ``windows`` (fractions ``(a, b)``: ``tau*^-b <= omega tau0 <= tau*^-a``);
    ``slopes`` are the values in each window. For a contact law other than
    the harmonic one (:mod:`pipeline.analysis.units`) the slopes are those of
    ``G'' / k_eff`` over ``(tau*/tau_eff)^-b <= omega tau_eff <= (tau*/tau_eff)^-a``;
    ``tau_star`` is given in tau0 (``tau* / tau_eff = tau_star contact_stiffness``)
    and ``contact_stiffness`` is the ensemble-mean k_eff / k of the fitted
    pressure (1: harmonic), ``tau_eff = tau0 / contact_stiffness``.
    """

    exponent: Estimate
    pressure: float
    tau_star: float
    windows: tuple
    slopes: tuple
    contact_stiffness: float = 1.0


def critical_loss_slope(gstar: xr.Dataset, *, beta=1.0, n_bootstrap=100, seed=0,
                        window_fractions=((0.25, 0.75), (1 / 3, 2 / 3), (0.25, 0.5), (0.5, 0.75))) -> LossModulusSlope:
    """Fit ``G'' ~ omega^Delta`` over the central part of the critical regime (sec. III B, sec. IV D).

    At the pressure with the smallest ensemble-mean Delta z, ``tau* = <eta0>/<G0>``
    (eq. eta0) and the ensemble-mean G'' (standard errors over packings) is
    fitted by :func:`~pipeline.analysis.stats.fit_power_law` for ``tau*^-b <= omega tau0 <= tau*^-a``
    with ``(a, b)`` the first of ``window_fractions`` (the central half in
    log omega, away from the Kelvin-Voigt ends); error: bootstrap over
    packings, in quadrature with the largest deviation of the other windows
    (a window with fewer than three frequencies is left out).

    For a contact law other than the harmonic one all of this is in k_eff and
    tau_eff (:mod:`pipeline.analysis.units`), as
    :func:`pipeline.analysis.mode_viscosity.median_viscosity_loss_slope` takes
    its G'' slope: ``tau* / tau_eff = <eta0> / <G0 / k_eff>``
    (:func:`~pipeline.analysis.units.critical_time`), ``G'' / k_eff`` per
    packing, the windows ``(tau*/tau_eff)^-b <= omega tau_eff <= (tau*/tau_eff)^-a``
    (:func:`~pipeline.analysis.units.critical_frequency_window`) and the check
    ``tau* > 100 tau_eff``. The slope is a logarithmic one, which the units do
    not alter; what they move is where the windows lie (near jamming
    ``tau_eff >> tau0``: a window placed in tau0 lies partly in the band
    above ``1/tau_eff``).

    Raises
    ------
    AnalysisError
        tau* <= 100 tau0 (tau_eff; no critical regime), too few frequencies in
        a window, or alpha != 2 without the per-packing ``contact_stiffness`` (k_eff).
    """
    require_variables(gstar, ("loss_modulus", "G0", "eta0"), "critical_loss_slope")
    g = select_beta(gstar, beta)
    dz = g["delta_z"].transpose("pressure", "packing").values.astype(float)
    a = int(np.nanargmin(np.nanmean(dz, axis=1)))
    one = g.isel(pressure=a)
    k_eff = effective_stiffness(g.transpose("pressure", "packing", ...))
    if k_eff is not None:
        k_eff = k_eff[a]
    tau, kbar = critical_time(one["eta0"].values, one["G0"].values, k_eff)
    unit = "tau0" if k_eff is None else "tau_eff"
    if not (np.isfinite(tau) and tau > 100.0):
        raise AnalysisError(f"critical_loss_slope: tau* = {tau:.3g} {unit} leaves no critical regime")
    w = one["omega"].values.astype(float)
    gpp = one["loss_modulus"].transpose("packing", "omega").values.astype(float)
    if k_eff is not None:   # G'' / k_eff of each packing (a packing without k_eff drops out)
        gpp = gpp / k_eff[:, None]
    packs = np.flatnonzero(np.isfinite(gpp).any(axis=1))
    mean, sem = mean_sem(gpp, packs)

    def fit(m, e, fr, need=4):   # the window in omega tau0: kbar = 1 exactly for harmonic contacts
        return fit_power_law(w, m, e, window=critical_frequency_window(tau, kbar, fr), min_points=need).exponent

    def variant(fr):  # a window variant with too few frequencies is left out
        try:
            return fit(mean, sem, fr, 3)
        except AnalysisError:
            return NAN_ESTIMATE

    slopes = [fit(mean, sem, window_fractions[0])] + [variant(fr) for fr in window_fractions[1:]]
    rng = as_generator(seed)
    reps = []
    for _ in range(n_bootstrap if packs.size > 1 else 0):
        pick = rng.choice(packs, size=packs.size, replace=True)
        reps.append(fit(*mean_sem(gpp, pick), window_fractions[0]).value)
    stat = bootstrap_estimate(slopes[0].value, reps) if len(reps) > 1 else slopes[0]
    return LossModulusSlope(combine_errors(stat, [e.value for e in slopes[1:]]), float(g["pressure"].values[a]),
                            tau / kbar, tuple(tuple(float(x) for x in f) for f in window_fractions),
                            tuple(float(e.value) for e in slopes), kbar)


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

