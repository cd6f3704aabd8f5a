r"""Objective data-collapse measure, its minimisation and the bootstrap of a collapse.

The quality of a finite-size-scaling style collapse is measured with the
quality function S of Houdayer and Hartmann [HH04]_: for every point
``(x_ij, y_ij, dy_ij)`` of curve ``j``, the master curve ``Y_ij`` is estimated
at ``x_ij`` from the *other* curves by a weighted least-squares straight line
through the two points of each other curve that bracket ``x_ij``; then

.. math::

    S = \frac{1}{\mathcal N} \sum_{j} \sum_{i}
        \frac{(y_{ij} - Y_{ij})^2}{dy_{ij}^2 + dY_{ij}^2},

where the sum runs over the points at which at least one other curve overlaps
and ``N`` counts those terms. ``S ~ 1`` for a collapse within the error bars;
``S >> 1`` means the curves do not collapse. The scaling analyses of the paper
(sec. III B, sec. IV B, sec. V) are all fits of exponents minimising S
(:mod:`pipeline.analysis.gstar`, :mod:`pipeline.analysis.spectrum`,
:mod:`pipeline.analysis.crossover`): :func:`minimise_collapse` finds the best
exponents, :func:`check_inside_grid` rejects an optimum outside the search
range and :func:`bootstrap_collapse` turns refits of resampled ensembles into
replicates (:class:`~pipeline.errors.CollapseError` when most of them fail).

.. [HH04] J. Houdayer and A. K. Hartmann, "Low-temperature behavior of
   two-dimensional Gaussian Ising spin glasses", Phys. Rev. B 70, 014418
   (2004), appendix: "a quality measure for data collapses".
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from pipeline.errors import CollapseError

logger = logging.getLogger(__name__)

__all__ = [
    "OVERLAP_PENALTY", "Curve", "Terms", "houdayer_hartmann_terms", "collapse_quality", "objective_value",
    "Minimum", "minimise_collapse", "check_inside_grid", "bootstrap_collapse",
]

#: Objective value returned when too few points overlap (pushes minimisers back).
OVERLAP_PENALTY = 1e6


@dataclass(frozen=True)
class Curve:
    """One curve of a collapse: abscissae ``x`` (ascending), ordinates ``y``, errors ``dy``."""

    x: np.ndarray
    y: np.ndarray
    dy: np.ndarray

    @classmethod
    def clean(cls, x, y, dy):
        """Drop non-finite points and sort by ``x``."""
        x, y, dy = (np.asarray(a, dtype=float) for a in (x, y, dy))
        keep = np.isfinite(x) & np.isfinite(y) & np.isfinite(dy) & (dy > 0)
        order = np.argsort(x[keep], kind="stable")
        return cls(x[keep][order], y[keep][order], dy[keep][order])


@dataclass(frozen=True)
class Terms:
    """Sum of squared normalised residuals, number of terms, number of points."""

    chi2: float
    n_terms: int
    n_points: int

    def __add__(self, other):
        return Terms(self.chi2 + other.chi2, self.n_terms + other.n_terms, self.n_points + other.n_points)


def houdayer_hartmann_terms(curves) -> Terms:
    """Residual terms of the Houdayer-Hartmann quality S [HH04]_ of a family of curves.

    Parameters
    ----------
    curves : sequence of :class:`Curve`
        Curves already rescaled (``x`` ascending, ``dy > 0``).

    Returns
    -------
    Terms
        ``chi2`` the sum over overlapping points of ``(y - Y)^2 / (dy^2 + dY^2)``,
        ``n_terms`` the number of such points, ``n_points`` all points. The
        quality is ``S = chi2 / n_terms``.

    Examples
    --------
    >>> x = np.linspace(0, 1, 11)
    >>> a, b = Curve(x, 2 * x, np.full(11, 0.1)), Curve(x + 0.05, 2 * (x + 0.05), np.full(11, 0.1))
    >>> t = houdayer_hartmann_terms([a, b])
    >>> t.n_terms, round(t.chi2, 12)
    (20, 0.0)
    """
    chi2 = 0.0
    n_terms = 0
    n_points = sum(c.x.size for c in curves)
    for j, cj in enumerate(curves):
        if cj.x.size == 0:
            continue
        # weighted sums of the bracketing points of every other curve
        K = np.zeros(cj.x.size)
        K_x = np.zeros_like(K)
        K_y = np.zeros_like(K)
        K_xx = np.zeros_like(K)
        K_xy = np.zeros_like(K)
        for k, ck in enumerate(curves):
            if k == j or ck.x.size < 2:
                continue
            inside = (cj.x >= ck.x[0]) & (cj.x <= ck.x[-1])
            if not inside.any():
                continue
            hi = np.clip(np.searchsorted(ck.x, cj.x[inside], side="right"), 1, ck.x.size - 1)
            for idx in (hi - 1, hi):
                w = 1.0 / ck.dy[idx] ** 2
                xv, yv = ck.x[idx], ck.y[idx]
                K[inside] += w
                K_x[inside] += w * xv
                K_y[inside] += w * yv
                K_xx[inside] += w * xv * xv
                K_xy[inside] += w * xv * yv
        det = K * K_xx - K_x * K_x
        ok = (K > 0) & (det > 1e-300 * np.maximum(K * K_xx, 1e-300))
        ok &= det > 0
        if not ok.any():
            continue
        x = cj.x[ok]
        d = det[ok]
        slope = (K[ok] * K_xy[ok] - K_x[ok] * K_y[ok]) / d
        icpt = (K_xx[ok] * K_y[ok] - K_x[ok] * K_xy[ok]) / d
        Y = icpt + slope * x
        Y_var = (K_xx[ok] - 2 * x * K_x[ok] + x * x * K[ok]) / d  # dY^2
        chi2 += float(np.sum((cj.y[ok] - Y) ** 2 / (cj.dy[ok] ** 2 + np.maximum(Y_var, 0.0))))
        n_terms += int(ok.sum())
    return Terms(chi2, n_terms, n_points)


def collapse_quality(curves) -> float:
    """Houdayer-Hartmann quality S of a family of curves (NaN without overlap).

    Examples
    --------
    >>> x = np.linspace(0, 1, 11)
    >>> bad = [Curve(x, x, np.full(11, 0.01)), Curve(x, x + 1.0, np.full(11, 0.01))]
    >>> collapse_quality(bad) > 1e3
    True
    """
    t = houdayer_hartmann_terms(curves)
    return t.chi2 / t.n_terms if t.n_terms else float("nan")


def objective_value(terms: Terms, min_overlap: float) -> float:
    """``chi2 / n_terms``, or a large penalty when fewer than ``min_overlap * n_points`` terms."""
    need = max(1, int(np.ceil(min_overlap * terms.n_points)))
    if terms.n_terms < need:
        return OVERLAP_PENALTY * (1.0 + (need - terms.n_terms) / need)
    return terms.chi2 / terms.n_terms


@dataclass(frozen=True)
class Minimum:
    """Best parameters, objective value there and the terms."""

    params: np.ndarray
    quality: float
    terms: Terms


def minimise_collapse(terms_of, grid, *, min_overlap=0.5, start=None, xatol=1e-4) -> Minimum:
    """Minimise a collapse objective over parameters.

    Parameters
    ----------
    terms_of : callable
        ``terms_of(params) -> Terms`` (e.g. summed :func:`houdayer_hartmann_terms`
        of the rescaled curves).
    grid : sequence of 1-D arrays
        A coarse grid searched first (ignored when ``start`` is given), one array
        per parameter; the best grid point starts a Nelder-Mead refinement.
    min_overlap : float
        Minimum fraction of points that must overlap another curve; below it the
        objective is :data:`OVERLAP_PENALTY` (prevents the trivial "no overlap"
        optimum).
    start : array, optional
        Start of the refinement (used for bootstrap replicates). The initial
        simplex has the grid spacing as its edges either way, so replicates
        can leave shallow local minima of the (piecewise smooth) objective.
    """

    def f(p):
        return objective_value(terms_of(np.asarray(p, dtype=float)), min_overlap)

    step = np.array([(g[1] - g[0]) if len(g) > 1 else 0.1 for g in grid], dtype=float)
    if start is None:
        mesh = np.meshgrid(*grid, indexing="ij")
        points = np.stack([m.ravel() for m in mesh], axis=1)
        values = np.array([f(p) for p in points])
        start = points[int(np.argmin(values))]
    else:
        start = np.asarray(start, dtype=float)
    simplex = np.vstack([start] + [start + np.eye(start.size)[i] * step[i] for i in range(start.size)])
    res = minimize(f, start, method="Nelder-Mead",
                   options={"xatol": xatol, "fatol": 1e-8, "initial_simplex": simplex, "maxiter": 2000})
    params = np.asarray(res.x, dtype=float)
    return Minimum(params, float(res.fun), terms_of(params))


def check_inside_grid(params, grids, names, what):
    """CollapseError when the optimum left the search range (no genuine minimum).

    Parameters
    ----------
    params : sequence of float
        The optimum, one value per parameter.
    grids : sequence of 1-D arrays
        The search grids of :func:`minimise_collapse` (their ends are the range).
    names : sequence of str
        Parameter names for the message.
    what : str
        The collapse (e.g. ``"G*"``), for the message.

    Raises
    ------
    CollapseError
        A parameter lies outside its grid's range.
    """
    for v, g, n in zip(params, grids, names):
        if not (g[0] <= v <= g[-1]):
            raise CollapseError(f"{what} does not collapse: the best {n} = {v:.3g} lies outside the search "
                                f"range [{g[0]:g}, {g[-1]:g}]")


def bootstrap_collapse(refit, n_bootstrap, rng, max_quality, grids, what):
    """Bootstrap replicates of a collapse fit.

    Parameters
    ----------
    refit : callable
        ``refit(rng) -> Minimum``: resample the ensemble with ``rng`` and redo the fit.
    n_bootstrap : int
        Number of replicates.
    rng : numpy.random.Generator
        Drives the resampling.
    max_quality : float
        Replicates whose quality exceeds it fail.
    grids : sequence of 1-D arrays
        The search grids; replicates whose optimum lies outside fail.
    what : str
        The collapse, for the message.

    Returns
    -------
    (replicates, n_failed)
        The parameters of the successful replicates, shape (n, len(grids)),
        and the number of failed ones (dropped).

    Raises
    ------
    CollapseError
        More than half of the replicates fail.
    """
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
