"""The statistics toolkit of the analyses: estimates with errors, ensembles, fits, slopes.

Conventions (shared by every module of :mod:`pipeline.analysis`):

* Ensemble averages are over the packings of one pressure; packings whose
  entries are all NaN (failed tasks, padding) are ignored.
* Error bars of fitted exponents come from a bootstrap over packings:
  packings are resampled with replacement *within each pressure*
  (:func:`resample_packings`) with an explicit :class:`numpy.random.Generator`
  (:func:`as_generator` of the analysis's ``seed``), the ensemble averages
  recomputed and the fit redone; the error is the standard deviation of the
  replicates (:func:`bootstrap_estimate`).
* Power-law fits of ensemble means (:func:`fit_power_law`) use weighted least
  squares (errors: standard error of the mean, :func:`mean_sem`) with the
  covariance scaled by the reduced chi-square when it exceeds one.
* Systematic errors (:func:`combine_errors`): the largest deviation from the
  main value over a declared list of analysis variants (fit windows, the
  definition of Delta z, pressure subsets: :mod:`pipeline.analysis.variants`),
  added in quadrature to the statistical error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import xarray as xr
from scipy.stats import rankdata

from pipeline.errors import AnalysisError

__all__ = [
    "LN10", "Estimate", "NAN_ESTIMATE", "bootstrap_estimate", "combine_errors", "as_generator",
    "resample_packings", "mean_sem",
    "PowerLawFit", "fit_power_law", "weighted_line", "local_log_slope", "slope_window", "spearman",
]

#: ln 10: the error of log10(y) is (dy / y) / LN10.
LN10 = math.log(10.0)


# --------------------------------------------------------------------------- estimates and the bootstrap

@dataclass(frozen=True)
class Estimate:
    """A number with its (one standard deviation) error.

    When the error has a statistical and a systematic part
    (:func:`combine_errors`), ``error`` is their sum in quadrature and
    ``error_statistical``, ``error_systematic`` hold the parts (NaN when not
    split).
    """

    value: float
    error: float
    error_statistical: float = float("nan")
    error_systematic: float = float("nan")

    @property
    def split(self) -> bool:
        """Whether the error has been split into statistical and systematic parts."""
        return bool(math.isfinite(self.error_statistical) or math.isfinite(self.error_systematic))

    def as_dict(self) -> dict:
        """``{"value": v, "error": e}`` as plain floats (for ``summary.json``), plus the parts when split."""
        out = {"value": float(self.value), "error": float(self.error)}
        if self.split:
            out.update(error_statistical=float(self.error_statistical), error_systematic=float(self.error_systematic))
        return out

    def __format__(self, spec):
        return f"{format(self.value, spec)} +- {format(self.error, spec)}"


NAN_ESTIMATE = Estimate(float("nan"), float("nan"))


def bootstrap_estimate(value, replicates) -> Estimate:
    """``value`` with the standard deviation of the finite bootstrap ``replicates`` as its error.

    The error is NaN with fewer than two finite replicates.

    Examples
    --------
    >>> e = bootstrap_estimate(1.0, [0.9, 1.1, float("nan")])
    >>> e.value, round(e.error, 12)
    (1.0, 0.141421356237)
    """
    replicates = np.asarray(replicates, dtype=float)
    replicates = replicates[np.isfinite(replicates)]
    err = float(np.std(replicates, ddof=1)) if replicates.size > 1 else float("nan")
    return Estimate(float(value), err)


def combine_errors(statistical: Estimate, variant_values) -> Estimate:
    """The main estimate with a systematic error from analysis variants, in quadrature with the statistical one.

    Parameters
    ----------
    statistical : Estimate
        The main analysis: its value and statistical (bootstrap) error.
    variant_values : array_like
        The values of the same quantity from the other analysis variants
        (non-finite ones, failed variants, are ignored).

    Returns
    -------
    Estimate
        ``error_systematic = max |variant - value|`` (0 without variants: every
        variant lies within ``value +- error_systematic``), ``error =
        sqrt(error_statistical^2 + error_systematic^2)`` (the systematic part
        alone when the statistical error is not known).

    Examples
    --------
    >>> e = combine_errors(Estimate(1.0, 0.03), [1.02, 0.96, float("nan")])
    >>> round(e.error_systematic, 12), round(e.error, 12)
    (0.04, 0.05)
    """
    v = np.asarray(variant_values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    sys_err = float(np.max(np.abs(v - statistical.value))) if v.size else 0.0
    stat = float(statistical.error)
    total = math.hypot(stat, sys_err) if math.isfinite(stat) else sys_err
    return Estimate(float(statistical.value), total, stat, sys_err)


def as_generator(seed):
    """``seed`` itself when it is a :class:`numpy.random.Generator`, else ``numpy.random.default_rng(seed)``."""
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def resample_packings(valid, rng):
    """Per pressure, packing indices: all valid ones (rng None) or a bootstrap resample."""
    out = []
    for row in valid:
        idx = np.flatnonzero(row)
        if rng is not None and idx.size:
            idx = rng.choice(idx, size=idx.size, replace=True)
        out.append(idx)
    return out


#: standard errors at or below this fraction of the mean are round-off of identical samples
ROUNDOFF_SEM = 1e-12


def mean_sem(values, idx):
    """Ensemble mean and standard error over packings ``idx`` (axis 0 of ``values``)."""
    v = values[idx]
    n = np.sum(np.isfinite(v), axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.nanmean(v, axis=0) if v.size else np.full(values.shape[1:], np.nan)
        sd = np.nanstd(v, axis=0, ddof=1) if v.shape[0] > 1 else np.full(values.shape[1:], np.nan)
        sem = np.where(n > 1, sd / np.sqrt(np.maximum(n, 1)), np.nan)
        # a resample that drew one packing n times has sd = 0 up to round-off: its error is
        # unknown, not zero (a weight of 1e34 would make the fit singular or silently dominant)
        sem = np.where(sem > ROUNDOFF_SEM * np.abs(mean), sem, np.nan)
    return mean, sem


# --------------------------------------------------------------------------- fits and slopes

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
        ``ln y``); unit weights without them. A point whose error is
        missing or zero (while others have one) gets the largest relative
        error of the others.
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
    known = np.isfinite(dy) & (dy > 0)
    have_errors = bool(np.any(known[keep]))
    if have_errors and not np.all(known[keep]):
        # points whose error is unknown (one distinct packing in a bootstrap replicate) get the
        # largest relative error of the others: conservative, and the weighting stays the same
        # kind as in the fit of the full ensemble instead of silently turning unweighted
        rel = np.max(dy[keep & known] / y[keep & known])
        dy = np.where(known, dy, rel * np.abs(y))
    if keep.sum() < min_points:
        raise AnalysisError(f"power-law fit needs at least {min_points} positive points in the window "
                            f"[{window[0]:g}, {window[1]:g}], got {int(keep.sum())}")
    lx, ly = np.log(x[keep]), np.log(y[keep])
    sig = dy[keep] / y[keep] if have_errors else np.ones(lx.size)
    line = weighted_line(lx, ly, 1.0 / sig**2)
    if line is None:
        raise AnalysisError(f"power-law fit: the {int(keep.sum())} points in the window share one x")
    intercept, slope, var_i, var_s, chi2_sum = line
    dof = lx.size - 2
    chi2 = chi2_sum / dof if dof > 0 else float("nan")
    if have_errors:
        scale = max(1.0, chi2) if dof > 0 else 1.0
    else:
        scale = chi2 if dof > 0 else float("nan")
    amp = math.exp(intercept)
    return PowerLawFit(Estimate(slope, math.sqrt(var_s * scale)), Estimate(amp, amp * math.sqrt(var_i * scale)),
                       chi2, int(lx.size), (float(window[0]), float(window[1])))


def weighted_line(x, y, w):
    """Weighted least squares ``y = a + b x``: ``(a, b, var a, var b, chi2)``, or None when all x coincide.

    Closed-form sums (numpy's pairwise summation, no BLAS call): BLAS kernels
    differ between CPUs (OpenBLAS picks one per processor, with or without
    FMA), and a matrix product here made every re-analysis on another machine
    differ in the last digits (issue 20, "Reproducible bytes").

    Examples
    --------
    >>> a, b, va, vb, chi2 = weighted_line(np.array([0.0, 1.0, 2.0]), np.array([1.0, 3.0, 5.0]), np.ones(3))
    >>> float(a), float(b), round(float(chi2), 12)
    (1.0, 2.0, 0.0)
    """
    x, y, w = (np.asarray(v, float) for v in (x, y, w))
    s0, sx, sxx = float(np.sum(w)), float(np.sum(w * x)), float(np.sum(w * x * x))
    sy, sxy = float(np.sum(w * y)), float(np.sum(w * x * y))
    det = s0 * sxx - sx * sx
    if not det > 1e-300 * max(s0 * sxx, 1e-300):
        return None
    a, b = (sxx * sy - sx * sxy) / det, (s0 * sxy - sx * sy) / det
    chi2 = float(np.sum(w * (y - a - b * x) ** 2))
    return a, b, sxx / det, s0 / det, chi2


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
    """Natural logarithm of ``v``, NaN (not a warning) where ``v <= 0``."""
    v = np.asarray(v, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(v > 0, np.log(np.where(v > 0, v, 1.0)), np.nan)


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


def spearman(x, y):
    """Spearman rank correlation of ``x`` and ``y`` (Pearson correlation of their ranks, ties averaged).

    Examples
    --------
    >>> spearman([1, 2, 3, 4], [1, 4, 9, 16]), spearman([1, 2, 3], [3, 2, 1])
    (1.0, -1.0)
    """
    rx, ry = rankdata(x), rankdata(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    return float(np.sum(rx * ry) / math.sqrt(np.sum(rx * rx) * np.sum(ry * ry)))
