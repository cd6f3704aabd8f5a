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
:mod:`pipeline.analysis.crossover`): :func:`minimise_collapse` finds the
best exponents (a batched grid search over :class:`ScalingFamily`
rescalings, vectorised in :func:`houdayer_hartmann_batch`, then
Nelder-Mead), :func:`check_inside_grid` rejects an optimum outside the search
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
    "OVERLAP_PENALTY", "GRID_CHUNK", "Curve", "Terms", "houdayer_hartmann_batch", "pad_curves",
    "houdayer_hartmann_terms", "ScalingFamily", "collapse_quality", "objective_value", "Minimum",
    "minimise_collapse", "minimise_batch", "BATCH_POINTS", "grid_around", "check_inside_grid",
    "replicate_minima", "bootstrap_collapse",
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
    """Sum of squared normalised residuals, number of terms, number of points (arrays for a batch)."""

    chi2: float
    n_terms: int
    n_points: int

    def __add__(self, other):
        return Terms(self.chi2 + other.chi2, self.n_terms + other.n_terms, self.n_points + other.n_points)


def houdayer_hartmann_batch(x, y, dy, valid=None):
    """Houdayer-Hartmann residual terms of a batch of curve families, vectorised.

    S as defined in :mod:`pipeline.analysis.collapse` (Houdayer and Hartmann, Phys. Rev. B 70, 014418).

    Parameters
    ----------
    x, y, dy : array_like, shape (..., C, n)
        ``C`` curves of ``n`` points each (pad short curves and mark the
        padding invalid); leading dimensions are a batch (e.g. the points of a
        parameter grid), each batch entry one family of curves.
    valid : array_like of bool, broadcastable to (..., C, n), optional
        Points that take part; default: finite ``x``, ``y``, ``dy`` with ``dy > 0``.

    Returns
    -------
    (chi2, n_terms, n_points) : arrays of the batch shape
        As :class:`Terms`: for every valid point of curve ``j`` the master
        curve ``Y`` is the weighted least-squares line through the two
        bracketing points of every other curve that spans it (the points of
        curve ``k`` at positions ``searchsorted(x_k, x, "right") - 1`` and
        ``+ 0``, clipped to the curve); ``chi2`` sums ``(y - Y)^2 / (dy^2 +
        dY^2)`` over the points with at least one such curve, ``n_terms``
        counts them, ``n_points`` counts all valid points.

    Examples
    --------
    >>> x = np.linspace(0, 1, 11)
    >>> X = np.stack([x, x + 0.05]); Y = 2 * X
    >>> chi2, n, m = houdayer_hartmann_batch(X, Y, np.full(X.shape, 0.1))
    >>> int(n), int(m), round(float(chi2), 12)
    (20, 22, 0.0)
    """
    x, y, dy = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x, y, dy)))
    if valid is None:
        valid = np.isfinite(x) & np.isfinite(y) & np.isfinite(dy) & (dy > 0)
    valid = np.broadcast_to(np.asarray(valid, bool), x.shape)
    # the valid points of each curve first, ascending in x (invalid ones at +inf)
    order = np.argsort(np.where(valid, x, np.inf), axis=-1, kind="stable")
    xs, ys, ds, vs = (np.take_along_axis(a, order, axis=-1) for a in (x, y, dy, valid))
    return _sorted_terms(xs, ys, ds, vs)


def _sorted_terms(xs, ys, ds, vs):
    """:func:`houdayer_hartmann_batch` of curves whose valid points ``vs`` come first, ascending in ``xs``."""
    n_curves, n = xs.shape[-2], xs.shape[-1]
    nk = vs.sum(axis=-1)                                              # (..., C)
    xs = np.where(vs, xs, np.inf)
    ys = np.where(vs, ys, 0.0)
    w = np.where(vs, 1.0 / np.where(vs, ds, 1.0) ** 2, 0.0)
    # count[..., j, i, k] = number of points of curve k with x <= x_ji  (searchsorted side="right")
    count = (xs[..., None, None, :, :] <= xs[..., :, :, None, None]).sum(axis=-1)   # (..., C, n, C)
    hi = np.minimum(np.clip(count, 1, np.maximum(nk[..., None, None, :] - 1, 1)), n - 1)
    first = xs[..., None, None, :, 0]
    last = np.take_along_axis(xs, np.maximum(nk - 1, 0)[..., None], axis=-1)[..., None, None, :, 0]
    qx = xs[..., :, :, None]
    inside = ((qx >= first) & (qx <= last) & (nk[..., None, None, :] >= 2)
              & ~np.eye(n_curves, dtype=bool)[:, None, :])            # qx = inf (invalid) is never inside
    lead = xs.shape[:-2]
    flat = np.moveaxis(hi, -1, -3).reshape(lead + (n_curves, -1))     # (..., C_k, C_j n)
    xw = np.where(vs, xs, 0.0)
    sums = np.zeros((5,) + xs.shape)
    for idx in (flat - (flat > 0), flat):  # the two bracketing points (lo = max(hi - 1, 0), hi)

        def gather(a, idx=idx):  # a[..., k, idx[..., j, i, k]] as (..., C_j, n, C_k)
            return np.moveaxis(np.take_along_axis(a, idx, axis=-1).reshape(lead + (n_curves, n_curves, n)), -3, -1)

        wv = np.where(inside, gather(w), 0.0)
        xv, yv = gather(xw), gather(ys)
        wx = wv * xv
        sums += np.stack([wv.sum(-1), wx.sum(-1), (wv * yv).sum(-1), (wx * xv).sum(-1), (wx * yv).sum(-1)])
    K, K_x, K_y, K_xx, K_xy = sums
    det = K * K_xx - K_x * K_x
    ok = vs & (K > 0) & (det > 1e-300 * np.maximum(K * K_xx, 1e-300)) & (det > 0)
    d = np.where(ok, det, 1.0)
    xv = np.where(ok, xs, 0.0)
    Y = ((K_xx * K_y - K_x * K_xy) + (K * K_xy - K_x * K_y) * xv) / d
    Y_var = np.maximum((K_xx - 2 * xv * K_x + xv * xv * K) / d, 0.0)
    r = np.where(ok, (ys - Y) ** 2 / (np.where(ok, ds, 1.0) ** 2 + Y_var), 0.0)
    return r.sum(axis=(-2, -1)), ok.sum(axis=(-2, -1)), vs.sum(axis=(-2, -1))


class ScalingFamily:
    """Curves to be collapsed by per-curve shifts in log-log, prepared once for fast evaluation.

    Curve ``j`` has points ``(X_ji, Y_ji, dy_ji)`` (log10 abscissa and
    ordinate, NaN where missing); a candidate collapse maps them to
    ``x = X - a_j`` and ``y = Y - b_j + t X`` (the scaling ansaetze of
    sec. III B and sec. IV B are of this form: ``a_j = lambda log10 Delta z_j``,
    ``b_j = mu log10 Delta z_j``, and ``t = Delta'`` for ``s^Delta' D(s)``).
    Shifts keep each curve's order, so the valid points are sorted once here.

    Examples
    --------
    >>> X = np.tile(np.linspace(-2, 2, 9), (3, 1)) + np.array([[0.0], [1.0], [2.0]])
    >>> fam = ScalingFamily(X, 0.5 * X, np.full(X.shape, 0.01))
    >>> chi2, n, _ = fam.terms(np.array([[0.0, 1.0, 2.0]]), np.array([[0.0, 0.5, 1.0]]))
    >>> round(float(chi2[0]), 9), int(n[0])   # x = X - a, y = Y - b: one straight line
    (0.0, 27)
    """

    def __init__(self, X, Y, dy):
        X, Y, dy = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (X, Y, dy)))
        valid = np.isfinite(X) & np.isfinite(Y) & np.isfinite(dy) & (dy > 0)
        order = np.argsort(np.where(valid, X, np.inf), axis=-1, kind="stable")
        self.X, self.Y, self.dy, self.valid = (np.take_along_axis(a, order, axis=-1) for a in (X, Y, dy, valid))
        self.X = np.where(self.valid, self.X, 0.0)
        self.n_curves = X.shape[-2]

    @classmethod
    def stack(cls, families):
        """One family whose leading axis runs over ``families`` (e.g. the bootstrap replicates)."""
        out = cls.__new__(cls)
        out.X, out.Y, out.dy, out.valid = (np.stack([getattr(f, a) for f in families])
                                           for a in ("X", "Y", "dy", "valid"))
        out.n_curves = families[0].n_curves
        return out

    def take(self, rows, *, new_axis=False):
        """The family restricted to the leading-axis entries ``rows`` (of a :meth:`stack`).

        ``new_axis`` inserts an axis of length one after the leading one, for
        shifts with a parameter-point axis (shape (rows, points, ..., C)).
        """
        out = type(self).__new__(type(self))
        out.X, out.Y, out.dy, out.valid = ((a[rows][:, None] if new_axis else a[rows])
                                           for a in (self.X, self.Y, self.dy, self.valid))
        out.n_curves = self.n_curves
        return out

    def rescaled(self, x_shift, y_shift, tilt=0.0):
        """``(x, y)`` of the rescaled curves for shifts of shape (..., C) and tilts of shape (...)."""
        a = np.asarray(x_shift, float)[..., None]
        b = np.asarray(y_shift, float)[..., None]
        t = np.asarray(tilt, float)[..., None, None]
        return self.X - a, self.Y - b + t * self.X

    def terms(self, x_shift, y_shift, tilt=0.0):
        """``(chi2, n_terms, n_points)`` of the rescaled curves (:func:`houdayer_hartmann_batch`)."""
        x, y = self.rescaled(x_shift, y_shift, tilt)
        shape = x.shape
        return _sorted_terms(x, y, np.broadcast_to(self.dy, shape), np.broadcast_to(self.valid, shape))


def pad_curves(curves):
    """``(x, y, dy)`` arrays of shape (C, n_max) from a list of :class:`Curve` (NaN padding)."""
    n_max = max([c.x.size for c in curves] + [1])
    out = np.full((3, len(curves), n_max), np.nan)
    for j, c in enumerate(curves):
        out[:, j, : c.x.size] = (c.x, c.y, c.dy)
    return out[0], out[1], out[2]


def houdayer_hartmann_terms(curves) -> Terms:
    """Residual terms of the Houdayer-Hartmann quality S of a family of curves.

    S as defined in :mod:`pipeline.analysis.collapse` (Houdayer and Hartmann, Phys. Rev. B 70, 014418).

    Parameters
    ----------
    curves : sequence of :class:`Curve`
        Curves already rescaled (``x`` ascending, ``dy > 0``).

    Returns
    -------
    Terms
        ``chi2`` the sum over overlapping points of ``(y - Y)^2 / (dy^2 + dY^2)``,
        ``n_terms`` the number of such points, ``n_points`` all points. The
        quality is ``S = chi2 / n_terms`` (:func:`houdayer_hartmann_batch`).

    Examples
    --------
    >>> x = np.linspace(0, 1, 11)
    >>> a, b = Curve(x, 2 * x, np.full(11, 0.1)), Curve(x + 0.05, 2 * (x + 0.05), np.full(11, 0.1))
    >>> t = houdayer_hartmann_terms([a, b])
    >>> t.n_terms, round(t.chi2, 12)
    (20, 0.0)
    """
    if not curves:
        return Terms(0.0, 0, 0)
    chi2, n_terms, n_points = houdayer_hartmann_batch(*pad_curves(curves))
    return Terms(float(chi2), int(n_terms), int(n_points))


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


def objective_value(terms: Terms, min_overlap: float):
    """``chi2 / n_terms``, or a large penalty when fewer than ``min_overlap * n_points`` terms.

    Element-wise for :class:`Terms` of arrays (a batch of parameters); a float for scalar terms.

    Examples
    --------
    >>> objective_value(Terms(3.0, 3, 4), 0.5), objective_value(Terms(3.0, 1, 4), 0.5)
    (1.0, 1500000.0)
    """
    chi2, n_terms, n_points = (np.asarray(v, float) for v in (terms.chi2, terms.n_terms, terms.n_points))
    need = np.maximum(1.0, np.ceil(min_overlap * n_points))
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(n_terms < need, OVERLAP_PENALTY * (1.0 + (need - n_terms) / need),
                       chi2 / np.maximum(n_terms, 1.0))
    return float(out) if out.ndim == 0 else out


@dataclass(frozen=True)
class Minimum:
    """Best parameters, objective value there and the terms."""

    params: np.ndarray
    quality: float
    terms: Terms


#: Parameter points evaluated per batch in the grid search (bounds the memory of the batched objective).
GRID_CHUNK = 64


def minimise_collapse(terms_of, grid, *, min_overlap=0.5, start=None, xatol=1e-4) -> Minimum:
    """Minimise a collapse objective over parameters.

    Parameters
    ----------
    terms_of : callable
        ``terms_of(params) -> Terms`` for a batch of parameter points,
        ``params`` of shape (P, n_params), the Terms holding arrays of length P
        (e.g. :meth:`ScalingFamily.terms` of the rescaled curves).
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

    def f_batch(points):
        return np.asarray(objective_value(terms_of(points), min_overlap), float).reshape(-1)

    def f(p):
        return float(f_batch(np.asarray(p, dtype=float)[None])[0])

    step = np.array([(g[1] - g[0]) if len(g) > 1 else 0.1 for g in grid], dtype=float)
    if start is None:
        mesh = np.meshgrid(*grid, indexing="ij")
        points = np.stack([m.ravel() for m in mesh], axis=1)
        values = np.concatenate([f_batch(points[c:c + GRID_CHUNK]) for c in range(0, len(points), GRID_CHUNK)])
        start = points[int(np.argmin(values))]
    else:
        start = np.asarray(start, dtype=float)
    simplex = np.vstack([start] + [start + np.eye(start.size)[i] * step[i] for i in range(start.size)])
    res = minimize(f, start, method="Nelder-Mead",
                   options={"xatol": xatol, "fatol": 1e-8, "initial_simplex": simplex, "maxiter": 2000})
    params = np.asarray(res.x, dtype=float)
    t = terms_of(params[None])
    terms = Terms(float(np.sum(t.chi2)), int(np.sum(t.n_terms)), int(np.sum(t.n_points)))
    return Minimum(params, float(res.fun), terms)


#: Parameter points evaluated per call of a batched objective in :func:`minimise_batch` (bounds the memory).
BATCH_POINTS = 256


def minimise_batch(objective, grids, starts, *, radius=3, min_step=1e-3, max_steps=200):
    """Minimise many collapse objectives at once (the bootstrap replicates): local grid, then compass search.

    Parameters
    ----------
    objective : callable
        ``objective(rows, points) -> values``: the objective values of the
        problems ``rows`` (R' indices) at ``points`` of shape (R', P, d), as an
        (R', P) array (e.g. :meth:`ScalingFamily.terms` of a stacked family
        through :func:`objective_value`).
    grids : sequence of 1-D arrays
        The search grid (its spacing is the initial step).
    starts : array, (R, d)
        Where each problem's search begins (e.g. the optimum of the full data).
    radius : int or None
        Each problem first evaluates the points of ``grids`` within ``radius``
        steps of its start (:func:`grid_around`; 0: none), all problems in one
        batched call, and moves to the best.
    min_step : float
        The compass search (steps +-h along each axis; h halves when no step
        improves) stops when every h is below it.

    Returns
    -------
    (params, values) : arrays (R, d) and (R,)

    Examples
    --------
    >>> f = lambda rows, p: ((p - np.array([0.3, -0.2]) - 0.01 * rows[:, None, None]) ** 2).sum(-1)
    >>> x, v = minimise_batch(f, (np.linspace(-1, 1, 11),) * 2, np.zeros((3, 2)), min_step=1e-6)
    >>> np.round(x, 4).tolist()
    [[0.3, -0.2], [0.31, -0.19], [0.32, -0.18]]
    """
    starts = np.atleast_2d(np.asarray(starts, float))
    n_prob, d = starts.shape
    steps = np.array([(g[1] - g[0]) if len(g) > 1 else 0.1 for g in grids], float)

    def evaluate(rows, points):
        out = np.empty(points.shape[:2])
        per = max(1, BATCH_POINTS // points.shape[1])
        for c in range(0, rows.size, per):
            out[c:c + per] = objective(rows[c:c + per], points[c:c + per])
        return out

    x = starts.copy()
    rows = np.arange(n_prob)
    fx = evaluate(rows, x[:, None, :])[:, 0]
    if radius:
        local = [grid_around(grids, x[r], radius) for r in rows]
        meshes = [np.stack([m.ravel() for m in np.meshgrid(*g, indexing="ij")], axis=1) for g in local]
        size = max(m.shape[0] for m in meshes)
        pts = np.stack([np.vstack([m, np.repeat(m[-1:], size - m.shape[0], axis=0)]) for m in meshes])
        vals = evaluate(rows, pts)
        best = np.argmin(vals, axis=1)
        better = vals[rows, best] < fx
        x[better], fx[better] = pts[better, best[better]], vals[better, best[better]]
    h = np.tile(steps, (n_prob, 1))
    directions = np.vstack([np.eye(d), -np.eye(d)])
    for _ in range(max_steps):
        active = np.flatnonzero(h.max(axis=1) >= min_step)
        if active.size == 0:
            break
        cand = x[active, None, :] + directions[None] * h[active, None, :]
        vals = evaluate(active, cand)
        best = np.argmin(vals, axis=1)
        improve = vals[np.arange(active.size), best] < fx[active] - 1e-12 * np.abs(fx[active])
        moved = active[improve]
        x[moved] = cand[improve, best[improve]]
        fx[moved] = vals[improve, best[improve]]
        h[active[~improve]] /= 2.0
    return x, fx


def grid_around(grids, centre, radius):
    """The points of each grid within ``radius`` grid steps of ``centre`` (a local search grid).

    ``radius=None`` returns the grids unchanged. Used by the bootstrap
    replicates: a resampled ensemble's optimum lies close to the main one,
    so a local grid search (then Nelder-Mead) finds it at a fraction of the
    cost of the full grid, while still letting the replicate leave a shallow
    local minimum of the piecewise smooth objective.

    Examples
    --------
    >>> [g.tolist() for g in grid_around((np.arange(10.0),), (4.2,), 2)]
    [[2.0, 3.0, 4.0, 5.0, 6.0]]
    """
    if radius is None:
        return tuple(np.asarray(g, float) for g in grids)
    out = []
    for g, c in zip(grids, centre):
        g = np.asarray(g, float)
        i = int(np.argmin(np.abs(g - c)))
        out.append(g[max(0, i - radius): i + radius + 1])
    return tuple(out)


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


def replicate_minima(params, values, terms=None):
    """An iterator of :class:`Minimum` over batched results (:func:`minimise_batch`), for :func:`bootstrap_collapse`."""
    blank = Terms(float("nan"), 0, 0)
    return iter([Minimum(np.asarray(p, float), float(v), blank if terms is None else terms[i])
                 for i, (p, v) in enumerate(zip(params, values))])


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
