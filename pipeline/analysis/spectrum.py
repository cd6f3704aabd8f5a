"""The relaxational spectrum of sec. IV: D(s) (eq. dos), non-affinity (eqs. Gamma, nonaff), eta_n.

* :func:`dos_collapse` fits Delta' and lambda' of the density of relaxation
  rates, ``s^Delta' D(s)`` against ``s / Delta z^lambda'`` (sec. IV B, Fig. 5b).
* :func:`nonaffinity_collapse` fits eq. nonaff,
  ``1/(Gamma^2 p/k) = c + A (s tau0 / (p/k))^slope`` (Fig. 6).
* :func:`mode_viscosity_statistics` checks the assumption (text after eq. J)
  that the mode viscosities eta_n are random and independent of s_n.

Input: ``modes.nc`` (or ``dos.nc`` for the D(s) collapse without errors,
:mod:`pipeline.datasets`); statistics conventions in :mod:`pipeline.analysis.stats`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import xarray as xr
from scipy.optimize import least_squares
from scipy.stats import rankdata

from pipeline.analysis.collapse import (
    OVERLAP_PENALTY,
    Curve,
    Terms,
    bootstrap_collapse,
    check_inside_grid,
    houdayer_hartmann_terms,
    minimise_collapse,
    objective_value,
)
from pipeline.analysis.selection import packing_delta_z, require_variables, select_beta
from pipeline.analysis.stats import (
    LN10,
    Estimate,
    as_generator,
    bootstrap_estimate,
    resample_packings,
    spearman,
)
from pipeline.datasets import density_of_states
from pipeline.errors import AnalysisError, CollapseError

logger = logging.getLogger(__name__)

__all__ = [
    "DosCollapse", "dos_collapse", "dos_bin_range", "NonaffinityCollapse", "nonaffinity_collapse",
    "ModeViscosityStatistics", "mode_viscosity_statistics",
]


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


def _eigenrates(modes, beta):
    require_variables(modes, ("eigenrate",), "the D(s) analysis")
    ds = select_beta(modes, beta).transpose("pressure", "packing", "mode")
    s = ds["eigenrate"].values.astype(float)
    s = np.where(np.isfinite(s) & (s > 0), s, np.nan)
    return ds, s


def dos_bin_range(s, n_bins, s_range):
    """``(s_lo, s_hi, n_bins)`` of the log bins of D(s): ``s_range``, or just around all finite rates ``s``.

    Shared by the D(s) collapse and the beta crossover, which re-bin the
    eigenrates with :func:`pipeline.datasets.density_of_states`.

    Raises
    ------
    AnalysisError
        ``s_range`` is None and ``s`` has no finite entry.
    """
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
        require_variables(modes, ("mode_count", "delta_z"), "dos_collapse of a dos.nc dataset")
        dos0 = select_beta(modes, beta).transpose("pressure", "s")
        pressures = dos0["pressure"].values
        n_bootstrap = 0
    else:
        ds, s = _eigenrates(modes, beta)
        dz = packing_delta_z(ds)
        valid = np.isfinite(s).any(axis=2) & np.isfinite(dz)
        edges = dos_bin_range(np.where(valid[..., None], s, np.nan), n_bins, s_range)
        pressures = ds["pressure"].values
        dos0 = _dos_of(s, resample_packings(valid, None), pressures, dz, edges)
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
    check_inside_grid(best.params, (Delta_grid, lambda_grid), ("Delta'", "lambda'"), "D(s)")
    if flat.n_terms < min_plateau_points:
        raise AnalysisError(f"dos_collapse: only {flat.n_terms} plateau points (s / Delta z^lambda' >= "
                            f"{plateau_x_min:g}, s <= {s_max:g}); need {min_plateau_points}")
    if best.quality > max_quality:
        raise CollapseError(f"D(s) does not collapse: best objective {best.quality:.3g} > {max_quality:g} "
                            f"(Delta' = {best.params[0]:.3g}, lambda' = {best.params[1]:.3g})")
    def refit(rng):
        d = _dos_of(s, resample_packings(valid, rng), pressures, dz, edges)
        return minimise_collapse(terms_for(d, d["delta_z"].values), (Delta_grid, lambda_grid),
                                 min_overlap=min_overlap, start=None if regrid else best.params)

    reps, failed = bootstrap_collapse(refit, n_bootstrap, as_generator(seed), max_quality, (Delta_grid, lambda_grid),
                                       "D(s)")
    res = DosCollapse(
        Delta_prime=bootstrap_estimate(best.params[0], reps[:, 0]),
        lambda_prime=bootstrap_estimate(best.params[1], reps[:, 1]), quality=best.quality,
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
    require_variables(modes, ("eigenrate", "nonaffinity"), "nonaffinity_collapse")
    ds = select_beta(modes, beta).transpose("pressure", "packing", "mode")
    pressures = ds["pressure"].values.astype(float)
    valid = np.isfinite(ds["eigenrate"].values).any(axis=2) & np.isfinite(ds["nonaffinity"].values).any(axis=2)
    idx0 = resample_packings(valid, None)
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
    rng = as_generator(seed)
    reps = []
    for _ in range(n_bootstrap):
        xb, yb, _ = _nonaff_points(ds, resample_packings(valid, rng), pressures, s_max)
        b = _binned_log_mean(xb, yb, edges, min_per_bin)
        try:
            reps.append(_fit_nonaff(b[0], b[1], b[2], p0))
        except AnalysisError:
            continue
    reps = np.array(reps).reshape(-1, 3)
    c = bootstrap_estimate(10 ** p0[0], 10 ** reps[:, 0])
    resolved = bool(10 ** p0[0] > 0.1 * 10 ** np.nanmin(ym))
    if not resolved:
        logger.warning("nonaffinity_collapse: the constant c = %.3g is not resolved (smallest binned y = %.3g)",
                       c.value, 10 ** np.nanmin(ym))
        c = Estimate(c.value, float("nan"))
    A = bootstrap_estimate(10 ** p0[1], 10 ** reps[:, 1])
    binned = xr.Dataset({"log10_y": ("bin", ym), "log10_y_error": ("bin", em), "count": ("bin", n)},
                        coords={"log10_x": ("bin", xm)},
                        attrs={"long_name": "binned log10[1/(Gamma^2 p/k)] against log10[s tau0/(p/k)]"})
    return NonaffinityCollapse(c, A, bootstrap_estimate(p0[2], reps[:, 2]), quality, float(beta), float(s_max),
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
    require_variables(modes, ("eigenrate", "mode_viscosity"), "mode_viscosity_statistics")
    ds = select_beta(modes, beta).transpose("pressure", "packing", "mode")
    s = ds["eigenrate"].values.astype(float)
    eta = ds["mode_viscosity"].values.astype(float)
    ok = np.isfinite(s) & np.isfinite(eta) & (s > 0) & (eta > 0)
    if ok.sum() < 10:
        raise AnalysisError(f"mode_viscosity_statistics: only {int(ok.sum())} modes with finite positive eta_n")
    le_all = np.log10(eta[ok])
    edges = np.linspace(le_all.min(), le_all.max() + 1e-9, n_bins + 1)
    rng = as_generator(seed)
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
        rho[a] = spearman(sa, le)
        packs = np.flatnonzero(m.any(axis=1))
        reps = []
        for _ in range(n_bootstrap):
            pick = rng.choice(packs, size=packs.size, replace=True)
            mb = m[pick]
            reps.append(spearman(s[a][pick][mb], eta[a][pick][mb]))
        rho_err[a] = np.std(reps, ddof=1) if len(reps) > 1 else np.nan
        rs, re = rankdata(sa), rankdata(le)
        rs, re = rs - rs.mean(), re - re.mean()
        norm = math.sqrt(np.sum(rs * rs) * np.sum(re * re))
        perm = np.array([np.sum(rs * rng.permutation(re)) / norm for _ in range(n_permutations)])
        pval[a] = (1 + np.sum(np.abs(perm) >= abs(rho[a]))) / (1 + n_permutations) if n_permutations else np.nan
    pooled = spearman(s[ok], eta[ok])
    packs_ok = np.argwhere(ok.any(axis=2))
    reps = []
    for _ in range(n_bootstrap):
        pick = packs_ok[rng.integers(0, len(packs_ok), len(packs_ok))]
        mb = ok[pick[:, 0], pick[:, 1]]
        reps.append(spearman(s[pick[:, 0], pick[:, 1]][mb], eta[pick[:, 0], pick[:, 1]][mb]))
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
        spearman_pooled=bootstrap_estimate(pooled, reps))

