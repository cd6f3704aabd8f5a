"""Finite-size scaling: the exponents at several N, the collapse N Delta z against p N^2, and N -> infinity.

The paper measures at one size, N = 1024, where the lowest pressures have
1/Delta z larger than the box and Delta z(p) does not follow p^(1/2). A study
at several sizes (``[ensemble] n_particles = [256, 1024, ...]``) answers how
the exponents depend on N:

* :func:`size_exponents`: at one size, Delta z(p) and its exponent
  (:func:`~pipeline.analysis.gstar.delta_z_scaling`), mu and lambda of the G*
  collapse in Delta z and in (p/k)^(1/2)
  (:func:`~pipeline.analysis.gstar.collapse_exponents`), Delta' and lambda' of
  the D(s) collapse (:func:`~pipeline.analysis.spectrum.dos_collapse`, from the
  eigenrates or from bin counts), each with the honest errors of
  :func:`~pipeline.analysis.variants.fit_with_systematics` (bootstrap over
  packings, spread over the config's analysis variants), as the paper's
  report does; a failed fit is kept with its reason;
* :func:`finite_size_collapse`: the finite-size collapse of Goodrich, Liu and
  Nagel, PRL 109, 095704 (2012): ``N Delta z = F(p N^2)`` with
  ``Delta z = z - z_iso`` (:func:`pipeline.packing.z_isostatic`), F ~ const for
  p N^2 << 1 and F ~ (p N^2)^(1/2) for p N^2 >> 1. Quality: the
  Houdayer-Hartmann S (:mod:`~pipeline.analysis.collapse`) of the sizes'
  curves and, because S grows with the sample size for any collapse that is
  not exact (issue 12), the spread in decades between the sizes' curves,
  which does not; the large-p N^2 slope of ``N Delta z`` against ``p N^2``
  with a bootstrap error and a systematic one (fit window, Delta z
  definition);
* :func:`extrapolate`: the drift of an exponent with N and its N -> infinity
  limit from weighted fits of ``x(N) = x_inf + a N^(-omega)`` with omega fixed
  (:data:`EXTRAPOLATION_OMEGA`, the main form, and
  :data:`EXTRAPOLATION_OMEGA_VARIANTS`, whose spread is the systematic
  error); a bad main fit or forms that disagree beyond their errors leave the
  limit *not decided*;
* :func:`plain_answer`: "lambda -> 2?", "mu -> 1?" answered yes / no / not
  decided at a stated confidence, from the extrapolation alone (never tuned
  towards the paper's numbers).

Why omega = 1 is the main form: with the GLN scaling ``N Delta z = c0 + c1
(p N^2)^(1/2)`` for p N^2 >> 1, ``Delta z = c1 p^(1/2) + c0 / N``: at fixed
pressures the corrections to Delta z, and to exponents measured in Delta z,
fall as 1/N. omega = 1/2 (corrections in 1/sqrt(N), the scale of
packing-to-packing fluctuations and of 1/(N p^(1/2)) at the lowest pressures
of a window that moves with N) is the second form.

Statistics conventions: :mod:`pipeline.analysis.stats`.
"""

from __future__ import annotations

import functools
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
import xarray as xr
from scipy.stats import chi2 as chi2_distribution

from pipeline.analysis.collapse import Curve, houdayer_hartmann_terms
from pipeline.analysis.gstar import collapse_exponents, delta_z_scaling
from pipeline.analysis.selection import PRESSURE_SUBSETS, distance_to_jamming
from pipeline.analysis.spectrum import PACKING_COUNTS, dos_collapse
from pipeline.analysis.stats import (
    LN10,
    NAN_ESTIMATE,
    Estimate,
    as_generator,
    bootstrap_estimate,
    combine_errors,
    fit_power_law,
    mean_sem,
    resample_packings,
    weighted_line,
)
from pipeline.analysis.variants import VariantTable, fit_with_systematics, run_variants, variant_grid
from pipeline.errors import AnalysisError, JamrheoError

logger = logging.getLogger(__name__)

__all__ = [
    "QUANTITIES", "SIZE_ANALYSES", "SizeExponents", "size_exponents", "FiniteSizeCollapse", "finite_size_collapse",
    "ExtrapolationForm", "Extrapolation", "extrapolate", "PlainAnswer", "plain_answer", "EXTRAPOLATION_OMEGA",
    "EXTRAPOLATION_OMEGA_VARIANTS", "BAD_FIT_P", "FORMS_AGREE_SIGMA", "ANSWER_SIGMA", "ANSWER_RESOLUTION",
    "SLOPE_X_MIN", "SLOPE_X_MIN_VARIANTS", "LARGEST_SIZE_WEIGHT", "JACKKNIFE_MAX_PACKINGS", "jackknife_stratified",
    "without_packing", "BestCollapseExponent", "best_collapse_exponent", "DeltaZSizeDependence",
    "delta_z_size_dependence", "COLLAPSE_DEX_TOLERANCE", "dex_deviation",
]

#: The exponents measured at every size (the names of ``summary.json``'s ``by_size`` entries).
QUANTITIES = ("mu", "lambda", "lambda_prime", "Delta_prime", "delta_z_pressure_exponent", "mu_sqrtp",
              "lambda_sqrtp", "lambda_prime_sqrtp", "mu_storage", "lambda_storage", "mu_loss", "lambda_loss")

#: quantity -> (analysis, attribute of its result).
_SOURCES = {
    "mu": ("collapse", "mu"), "lambda": ("collapse", "lambda_"),
    "mu_sqrtp": ("collapse_sqrtp", "mu"), "lambda_sqrtp": ("collapse_sqrtp", "lambda_"),
    "Delta_prime": ("dos", "Delta_prime"), "lambda_prime": ("dos", "lambda_prime"),
    "lambda_prime_sqrtp": ("dos_sqrtp", "lambda_prime"),
    "delta_z_pressure_exponent": ("delta_z", "exponent"),
    "mu_storage": ("collapse_storage", "mu"), "lambda_storage": ("collapse_storage", "lambda_"),
    "mu_loss": ("collapse_loss", "mu"), "lambda_loss": ("collapse_loss", "lambda_"),
}
#: The analyses of one size, in the order they run.
SIZE_ANALYSES = ("delta_z", "collapse", "collapse_sqrtp", "dos", "dos_sqrtp", "collapse_storage", "collapse_loss")

#: Main correction exponent of the extrapolation x(N) = x_inf + a N^-omega (module docstring: why).
EXTRAPOLATION_OMEGA = 1.0
#: The other forms; their deviation from the main x_inf is the systematic error of the limit.
EXTRAPOLATION_OMEGA_VARIANTS = (0.5,)
#: A main fit with a chi-square p-value below this is bad: the limit is not decided.
BAD_FIT_P = 0.01
#: Forms whose limits differ by more than this many combined (fit) standard errors disagree: not decided.
FORMS_AGREE_SIGMA = 2.0
#: Confidence of the plain answers: a limit more than this many standard errors from the target is "no".
ANSWER_SIGMA = 2.0
#: A "yes" needs the limit's error at or below this: the precision (+-0.05) to which the paper quotes its
#: exponents; a larger error consistent with the target is "not decided".
ANSWER_RESOLUTION = 0.05
#: A size carrying more than this fraction of the weight of x_inf makes the "limit" that size's value.
LARGEST_SIZE_WEIGHT = 0.5
#: The large-p N^2 slope of N Delta z is fitted over p N^2 >= this (main window) ...
SLOPE_X_MIN = 100.0
#: ... and over these windows for its systematic error.
SLOPE_X_MIN_VARIANTS = (30.0, 300.0)
#: The sizes collapse when their curves N Delta z(p N^2) deviate by at most this many decades (rms): well
#: below the 0.06-0.08 decades (15-20 %) by which z - z_iso differs between N = 256 and 1024 at fixed p.
COLLAPSE_DEX_TOLERANCE = 0.03


def _attempt(fn):
    """``(result, "", seconds)``, or ``(None, reason, seconds)`` when ``fn()`` raises (as the report's analyses).

    A :class:`~pipeline.errors.JamrheoError` is a reported failure; any other
    exception is a bug of that one analysis, reported as "unexpected ..." so
    that it does not lose the other sizes and analyses.
    """
    t0 = time.perf_counter()
    try:
        return fn(), "", time.perf_counter() - t0
    except JamrheoError as exc:
        logger.warning("finite-size analysis failed: %s: %s", type(exc).__name__, exc)
        return None, f"{type(exc).__name__}: {exc}", time.perf_counter() - t0
    except Exception as exc:  # noqa: BLE001 - a bug in one analysis must not lose the whole report
        logger.exception("finite-size analysis raised unexpectedly")
        return None, f"unexpected {type(exc).__name__}: {exc}", time.perf_counter() - t0


# --------------------------------------------------------------------------- the exponents at one size

@dataclass(frozen=True)
class SizeExponents:
    """The analyses of one size: ``results[a]`` the result of analysis ``a`` (:data:`SIZE_ANALYSES`) or None.

    ``failures[a]`` says why analysis ``a`` has no result ("" when it has one;
    a missing dataset or a failed fit), ``seconds[a]`` how long it took,
    ``jackknife[q]`` = (bootstrap error, jackknife error) of quantity ``q``
    (:data:`QUANTITIES`) where its fit was also jackknifed.
    """

    n_particles: int
    results: dict
    failures: dict
    seconds: dict
    jackknife: dict = field(default_factory=dict)

    def estimate(self, name) -> Estimate:
        """The estimate of quantity ``name`` (:data:`QUANTITIES`); NaN when its analysis failed.

        Where a jackknife was run (``jackknife[name]`` = (bootstrap error, jackknife error)),
        the statistical part is the larger of the two.

        Returns
        -------
        pipeline.analysis.stats.Estimate
        """
        analysis, attr = _SOURCES[name]
        r = self.results.get(analysis)
        if r is None:
            return NAN_ESTIMATE
        e = getattr(r, attr)
        boot, jack = self.jackknife.get(name, (float("nan"), float("nan")))
        if math.isfinite(jack) and not (jack <= e.error_statistical):
            total = math.hypot(jack, e.error_systematic) if math.isfinite(e.error_systematic) else jack
            return Estimate(e.value, total, jack, e.error_systematic)
        return e

    def reason(self, name) -> str:
        """Why quantity ``name`` has no value ("" when it has one)."""
        analysis, _ = _SOURCES[name]
        if self.results.get(analysis) is not None:
            return "" if math.isfinite(self.estimate(name).value) else f"{analysis} gave no finite value"
        return f"{analysis}: {self.failures.get(analysis) or 'not run'}"


def _spectrum(dos, gstar):
    """The D(s) dataset with what it lacks from gstar.nc: N' for z - z_iso, per-packing Delta z for counts."""
    if dos is None or "eigenrate" in dos.variables or gstar is None:
        return dos
    if all(n in dos.variables for n in PACKING_COUNTS) and "packing_delta_z" not in dos.variables:
        extra = {}
        for name in ("delta_z", "n_particles"):
            if name in gstar.variables:
                v = gstar[name].reset_coords(drop=True).reindex(pressure=dos["pressure"].values)
                if "packing" in dos.coords:
                    v = v.reindex(packing=dos["packing"].values)
                extra[f"packing_{name}"] = (("pressure", "packing"), v.transpose("pressure", "packing").values)
        dos = dos.assign(extra)
    if "n_particles" not in dos.variables and "n_particles" in gstar.variables:
        n = gstar["n_particles"].reset_coords(drop=True).mean("packing").reindex(pressure=dos["pressure"].values)
        dos = dos.assign_coords(n_particles=("pressure", n.values))
    return dos


def without_packing(ds, pressure_index, packing):
    """``ds`` with packing ``packing`` at pressure ``pressure_index`` blanked (NaN): the analyses then ignore it."""
    if ds is None:
        return None
    out = ds.copy(deep=True)
    for name in list(out.variables):
        v = out[name]
        if "pressure" in v.dims and "packing" in v.dims and v.dtype.kind == "f":
            sel = {"pressure": pressure_index, "packing": packing}
            out[name] = v.copy(data=np.array(v.values))
            out[name][sel] = np.nan
    return out


def jackknife_stratified(replicates) -> float:
    """The delete-one jackknife error of a stratified sample: ``sqrt(sum_h (n_h - 1)/n_h sum_i (t_hi - t_h.)^2)``.

    ``replicates``: ``{stratum: [estimate with packing i of the stratum left out, ...]}`` (NaN: a failed
    refit, dropped). For one stratum this is the textbook ``sqrt((n - 1)/n sum (t_i - t_.)^2)``.

    Examples
    --------
    >>> x = np.array([1.0, 2.0, 4.0, 7.0])
    >>> loo = [(x.sum() - xi) / 3 for xi in x]               # the mean with x_i left out
    >>> bool(np.isclose(jackknife_stratified({0: loo}), x.std(ddof=1) / 2))   # = the standard error of the mean
    True
    """
    var = 0.0
    for values in replicates.values():
        t = np.asarray(values, float)
        t = t[np.isfinite(t)]
        if t.size > 1:
            var += (t.size - 1) / t.size * float(np.sum((t - t.mean()) ** 2))
    return math.sqrt(var) if var > 0 else float("nan")


#: Sizes with at most this many packings per pressure get a jackknife error beside the bootstrap one.
JACKKNIFE_MAX_PACKINGS = 8


def _jackknife(jobs, gstar, dos, n_particles, beta):
    """``{quantity: jackknife error}`` of the main fits of one size (packings left out one at a time)."""
    base = gstar
    n_p, n_k = base.sizes["pressure"], base.sizes["packing"]
    dz = base["delta_z"] if "delta_z" in base.variables else None
    valid = (np.isfinite(dz.transpose("pressure", "packing").values) if dz is not None and set(dz.dims) ==
             {"pressure", "packing"} else np.ones((n_p, n_k), bool))
    reps = {q: {} for q in _SOURCES}
    for h in range(n_p):
        for k in np.flatnonzero(valid[h]):
            g, d = without_packing(gstar, h, int(k)), without_packing(dos, h, int(k))
            for analysis, fit in jobs.items():
                try:
                    r = fit(g, d)
                except JamrheoError:
                    r = None
                for q, (a, attr) in _SOURCES.items():
                    if a == analysis:
                        reps[q].setdefault(h, []).append(float("nan") if r is None else getattr(r, attr).value)
    return {q: jackknife_stratified(r) for q, r in reps.items() if r}


def size_exponents(gstar, dos=None, *, n_particles, omega_max=(0.3, 0.1, 0.03), s_max=(0.1, 0.03),
                   delta_z=("z-4", "z-z_iso"), pressures=PRESSURE_SUBSETS, n_bootstrap=100, seed=0,
                   beta=1.0, analyses=SIZE_ANALYSES, jackknife_max_packings=JACKKNIFE_MAX_PACKINGS) -> SizeExponents:
    """The exponents of one size with statistical and systematic errors (the reproduction's analyses).

    Parameters
    ----------
    gstar : Dataset or None
        The size's ``gstar.nc`` (None: missing; its analyses fail with that reason).
    dos : Dataset or None
        The size's ``modes.nc``, or its ``dos.nc`` of bin counts
        (:func:`~pipeline.analysis.spectrum.dos_source`; per-packing counts
        get their per-packing Delta z from ``gstar``, per-pressure counts the
        mean N' for z - z_iso).
    n_particles : int
        N of the size (before rattler removal).
    omega_max, s_max, delta_z, pressures : sequences
        The analysis variants (``[analyses] variants_*``; first entries: the main analysis).
    n_bootstrap, seed : int
        Bootstrap over packings of the main fits.
    analyses : sequence
        The analyses to run (:data:`SIZE_ANALYSES`); the others are "not run".
    jackknife_max_packings : int
        With at most this many packings per pressure a bootstrap has few
        distinct resamples: the main fits are also jackknifed (each packing
        left out in turn, :func:`jackknife_stratified`) and the larger of the
        two errors is the statistical one (``jackknife`` of :class:`SizeExponents`).

    Returns
    -------
    SizeExponents
        Delta z ~ p^x (``delta_z``), the G* collapse in Delta z
        (``collapse``: mu, lambda) and in (p/k)^(1/2) (``collapse_sqrtp``), the
        D(s) collapse (``dos``: Delta', lambda'; ``dos_sqrtp``).
    """
    boot = {"n_bootstrap": n_bootstrap, "seed": seed}
    coarse = {"variant_options": {"n_bootstrap": 0, "xatol": 1e-3}}   # variants: their spread is what counts
    om, sm, dzd, ps = list(omega_max), list(s_max), list(delta_z), list(pressures)
    spectrum = _spectrum(dos, gstar)
    collapse_fields = {"mu": "mu", "lambda": "lambda_", "Delta": "Delta"}
    dos_fields = {"Delta_prime": "Delta_prime", "lambda_prime": "lambda_prime"}
    g = functools.partial(collapse_exponents, gstar, beta=beta)
    d = functools.partial(dos_collapse, spectrum, beta=beta)
    jobs = {
        "delta_z": (gstar, "gstar.nc", lambda: fit_with_systematics(
            functools.partial(delta_z_scaling, gstar, beta=beta), {"definition": dzd, "pressures": ps},
            {"delta_z_pressure_exponent": "exponent"}, **boot)),
        "collapse": (gstar, "gstar.nc", lambda: fit_with_systematics(
            g, {"omega_max": om, "distance": dzd, "pressures": ps}, collapse_fields, **coarse, **boot)),
        "collapse_sqrtp": (gstar, "gstar.nc", lambda: fit_with_systematics(
            g, {"omega_max": om, "distance": ["sqrt_p"], "pressures": ps}, collapse_fields, **coarse, **boot)),
        "dos": (spectrum, "dos.nc (or modes.nc)", lambda: fit_with_systematics(
            d, {"s_max": sm, "distance": dzd, "pressures": ps}, dos_fields, **coarse, **boot)),
        "dos_sqrtp": (spectrum, "dos.nc (or modes.nc)", lambda: fit_with_systematics(
            d, {"s_max": sm, "distance": ["sqrt_p"], "pressures": ps}, dos_fields, **coarse, **boot)),
        # G' and G'' alone (issue 23): the joint fit's variants and bootstrap, the same resamples
        "collapse_storage": (gstar, "gstar.nc", lambda: fit_with_systematics(
            functools.partial(collapse_exponents, gstar, beta=beta, component="storage"),
            {"omega_max": om, "distance": dzd, "pressures": ps}, collapse_fields, **coarse, **boot)),
        "collapse_loss": (gstar, "gstar.nc", lambda: fit_with_systematics(
            functools.partial(collapse_exponents, gstar, beta=beta, component="loss"),
            {"omega_max": om, "distance": dzd, "pressures": ps}, collapse_fields, **coarse, **boot)),
    }
    results, failures, seconds = {}, {}, {}
    for name in SIZE_ANALYSES:
        data, what, fn = jobs[name]
        if name not in analyses:
            results[name], failures[name], seconds[name] = None, "not run", 0.0
            continue
        if data is None:
            results[name], failures[name], seconds[name] = None, f"missing {what} of N = {n_particles}", 0.0
            continue
        results[name], failures[name], seconds[name] = _attempt(fn)
        logger.info("N = %d, %s: %s (%.1f s)", n_particles, name, failures[name] or "ok", seconds[name])
    jack = {}
    base = gstar   # the packings to leave out are gstar.nc's (its per-packing Delta z)
    if base is not None and "packing" in base.dims and 1 < base.sizes["packing"] <= jackknife_max_packings:
        main = {"delta_z": lambda g, d: delta_z_scaling(g, beta=beta, definition=dzd[0], pressures=ps[0],
                                                        n_bootstrap=0),
                "collapse": lambda g, d: collapse_exponents(g, beta=beta, omega_max=om[0], distance=dzd[0],
                                                            pressures=ps[0], n_bootstrap=0),
                "collapse_sqrtp": lambda g, d: collapse_exponents(g, beta=beta, omega_max=om[0], distance="sqrt_p",
                                                                  pressures=ps[0], n_bootstrap=0),
                "dos": lambda g, d: dos_collapse(_spectrum(d, g), beta=beta, s_max=sm[0], distance=dzd[0],
                                                 pressures=ps[0], n_bootstrap=0),
                "dos_sqrtp": lambda g, d: dos_collapse(_spectrum(d, g), beta=beta, s_max=sm[0], distance="sqrt_p",
                                                       pressures=ps[0], n_bootstrap=0),
                "collapse_storage": lambda g, d: collapse_exponents(g, beta=beta, omega_max=om[0], distance=dzd[0],
                                                                    pressures=ps[0], n_bootstrap=0,
                                                                    component="storage"),
                "collapse_loss": lambda g, d: collapse_exponents(g, beta=beta, omega_max=om[0], distance=dzd[0],
                                                                 pressures=ps[0], n_bootstrap=0, component="loss")}
        main = {a: f for a, f in main.items() if results.get(a) is not None}
        t0 = time.perf_counter()
        errors = _jackknife(main, gstar, dos, n_particles, beta)
        for q, err in errors.items():
            a, attr = _SOURCES[q]
            jack[q] = (float(getattr(results[a], attr).error_statistical), err)
        logger.info("N = %d: jackknife of %d fits over %d packings (%.1f s)", n_particles, len(main),
                    int(base.sizes["packing"]), time.perf_counter() - t0)
    return SizeExponents(int(n_particles), results, failures, seconds, jack)


# --------------------------------------------------------------------------- N Delta z against p N^2

def dex_deviation(curves) -> float:
    """Root-mean-square deviation, in decades, between curves where they overlap.

    For every point of every curve and every *other* curve whose x range
    brackets it, the difference between the point's y and that curve's y
    interpolated linearly at the same x; the result is the rms over all such
    pairs (NaN without overlap). Unlike the Houdayer-Hartmann S it has no
    error bars in it, so it tends to the true deviation between the curves,
    not to infinity, as the samples grow.

    Examples
    --------
    >>> x = np.linspace(0.0, 2.0, 9)
    >>> round(dex_deviation([Curve(x, x, x * 0 + 1), Curve(x + 0.1, x + 0.13, x * 0 + 1)]), 12)
    0.03
    """
    devs = []
    for j, c in enumerate(curves):
        for k, o in enumerate(curves):
            if k == j or o.x.size < 2:
                continue
            inside = (c.x >= o.x[0]) & (c.x <= o.x[-1])
            if inside.any():
                devs.append(c.y[inside] - np.interp(c.x[inside], o.x, o.y))
    if not devs:
        return float("nan")
    d = np.concatenate(devs)
    return float(np.sqrt(np.mean(d**2)))


@dataclass(frozen=True)
class FiniteSizeCollapse:
    """The collapse ``N Delta z = F(p N^2)`` over the sizes (Goodrich, Liu and Nagel 2012).

    ``table`` (dims size, pressure): the ensemble means ``delta_z`` and their
    standard errors, ``x = p N^2`` and ``y = N Delta z`` with ``y_error``.
    ``quality`` is the Houdayer-Hartmann S of the sizes' curves in log-log
    (``n_terms`` overlapping points), ``dex_spread`` the rms deviation in
    decades between them (:func:`dex_deviation`), ``raw_dex_spread`` the same
    for Delta z against p *without* the scaling (the finite-size effect the
    collapse removes), ``collapses`` whether ``dex_spread`` is at most
    ``tolerance``. ``slope`` is ``d ln(N Delta z) / d ln(p N^2)`` fitted to all
    sizes' points with ``p N^2 >= slope_window[0]`` (GLN: 1/2), its
    statistical error from a bootstrap over packings (within each size and
    pressure) and its systematic one from the ``variants`` (fit windows,
    Delta z definition). ``failed`` maps the sizes left out to the reason.
    """

    table: xr.Dataset
    quality: float
    n_terms: int
    dex_spread: float
    raw_dex_spread: float
    collapses: bool
    tolerance: float
    slope: Estimate
    slope_window: tuple
    n_slope_points: int
    slope_chi2_reduced: float
    definition: str
    sizes: tuple
    failed: dict
    variants: VariantTable | None = field(default=None, repr=False)


def _size_table(data, definition):
    """Per size: pressures, per-packing distance (pressure, packing) and validity; failures with reasons."""
    out, failed = {}, {}
    for n, ds in sorted(data.items()):
        if ds is None:
            failed[int(n)] = "missing dataset (gstar.nc)"
            continue
        try:
            dz = distance_to_jamming(ds.transpose("pressure", "packing", ...), definition)
        except AnalysisError as exc:
            failed[int(n)] = str(exc)
            continue
        if dz.ndim != 2:
            failed[int(n)] = "no per-packing delta_z (pressure, packing)"
            continue
        valid = np.isfinite(dz)
        if valid.sum() == 0:
            failed[int(n)] = "no finite Delta z"
            continue
        out[int(n)] = (np.asarray(ds["pressure"].values, float), dz, valid)
    return out, failed


def _scaled(per_size, idx_of, floor):
    """Per size: x = p N^2, y = N <Delta z>, dy (SEM, at least ``floor`` relative) from packings ``idx_of(n)``."""
    out = {}
    for n, (p, dz, valid) in per_size.items():
        idx = idx_of(n, valid)
        stats = [mean_sem(dz[a], idx[a]) for a in range(p.size)]
        m = np.array([s[0] for s in stats], float)
        e = np.array([s[1] for s in stats], float)
        e = np.where(np.isfinite(e), np.maximum(e, floor * np.abs(m)), floor * np.abs(m))
        out[n] = (p * n**2, n * m, n * e, m, e)
    return out


def _log_curves(scaled, raw=False):
    curves = []
    for n, (x, y, dy, m, e) in sorted(scaled.items()):
        xx, yy, ee = (x / n**2, m, e) if raw else (x, y, dy)
        ok = (xx > 0) & (yy > 0) & np.isfinite(yy)
        with np.errstate(invalid="ignore", divide="ignore"):
            curves.append(Curve.clean(np.log10(np.where(ok, xx, np.nan)), np.log10(np.where(ok, yy, np.nan)),
                                      ee / (np.where(ok, yy, np.nan) * LN10)))
    return curves


def _pooled_slope(scaled, x_min, min_points):
    x = np.concatenate([s[0] for s in scaled.values()])
    y = np.concatenate([s[1] for s in scaled.values()])
    dy = np.concatenate([s[2] for s in scaled.values()])
    return fit_power_law(x, y, dy, window=(x_min, np.inf), min_points=min_points)


def finite_size_collapse(data, *, definition="z-z_iso", slope_x_min=SLOPE_X_MIN,
                         variants_x_min=SLOPE_X_MIN_VARIANTS, variants_definition=("z-4",), n_bootstrap=100, seed=0,
                         relative_error_floor=0.01, tolerance=COLLAPSE_DEX_TOLERANCE,
                         min_slope_points=3) -> FiniteSizeCollapse:
    """The finite-size collapse N Delta z against p N^2 and its large-p N^2 slope (GLN, PRL 109, 095704).

    Parameters
    ----------
    data : mapping
        ``{N: Dataset or None}``: per size a dataset with the per-packing
        ``delta_z(pressure, packing)`` (and ``n_particles`` for z - z_iso),
        e.g. its ``gstar.nc``; None for a size whose data are missing (kept
        in ``failed``, not dropped silently).
    definition : str
        Delta z of the main analysis: ``"z-z_iso"`` (GLN's excess over the
        finite-N isostatic value, so that ``N Delta z`` stays positive down to
        p -> 0) or ``"z-4"``.
    slope_x_min : float
        The slope is fitted over ``p N^2 >= slope_x_min`` (:data:`SLOPE_X_MIN`).
    variants_x_min, variants_definition : sequences
        The other windows and definitions; their largest deviation is the
        systematic error of the slope (a variant that fails is left out).
    n_bootstrap, seed : int
        Bootstrap over packings within each size and pressure.
    relative_error_floor : float
        Smallest relative error of an ensemble mean (and its error when a
        pressure has one packing, whose standard error is unknown).
    tolerance : float
        The rms deviation in decades below which the sizes collapse (:data:`COLLAPSE_DEX_TOLERANCE`).

    Raises
    ------
    AnalysisError
        Fewer than two sizes with data, or too few points for the slope.
    """
    per_size, failed = _size_table(data, definition)
    if len(per_size) < 2:
        raise AnalysisError(f"finite_size_collapse needs at least two sizes with Delta z; got {len(per_size)}"
                            + (f" (left out: {', '.join(f'N = {n}: {r}' for n, r in failed.items())})"
                               if failed else ""))
    def all_packings(n, valid):
        return resample_packings(valid, None)

    scaled = _scaled(per_size, all_packings, relative_error_floor)
    curves = _log_curves(scaled)
    hh = houdayer_hartmann_terms(curves)
    spread = dex_deviation(curves)
    raw = dex_deviation(_log_curves(scaled, raw=True))
    fit = _pooled_slope(scaled, slope_x_min, min_slope_points)
    rng = as_generator(seed)
    reps = []
    for _ in range(n_bootstrap):
        s = _scaled(per_size, lambda n, valid: resample_packings(valid, rng), relative_error_floor)
        try:
            reps.append(_pooled_slope(s, slope_x_min, min_slope_points).exponent.value)
        except AnalysisError:
            continue
    stat = bootstrap_estimate(fit.exponent.value, reps) if n_bootstrap else fit.exponent

    def variant(x_min, definition):
        per, _ = _size_table(data, definition)
        if len(per) < 2:
            raise AnalysisError(f"fewer than two sizes with Delta z ({definition})")
        s = _scaled(per, all_packings, relative_error_floor)
        return _SlopeOnly(_pooled_slope(s, x_min, min_slope_points).exponent)

    options = variant_grid(x_min=[slope_x_min, *variants_x_min], definition=[definition, *variants_definition])
    table = run_variants(variant, options, {"slope": "slope"}, main=_SlopeOnly(stat))
    slope = combine_errors(stat, np.asarray(table.values["slope"])[1:])
    sizes = tuple(sorted(per_size))
    xs = np.concatenate([s[0] for s in scaled.values()])
    x_top = float(np.nanmax(xs[xs >= slope_x_min])) if np.any(xs >= slope_x_min) else float("nan")
    n_p = max(s[0].size for s in scaled.values())

    def pad(v):
        out = np.full(n_p, np.nan)
        out[: v.size] = v
        return out

    tab = xr.Dataset(
        {"p_N2": (("size", "index"), np.array([pad(scaled[n][0]) for n in sizes])),
         "N_delta_z": (("size", "index"), np.array([pad(scaled[n][1]) for n in sizes])),
         "N_delta_z_error": (("size", "index"), np.array([pad(scaled[n][2]) for n in sizes])),
         "delta_z": (("size", "index"), np.array([pad(scaled[n][3]) for n in sizes])),
         "delta_z_error": (("size", "index"), np.array([pad(scaled[n][4]) for n in sizes])),
         "pressure": (("size", "index"), np.array([pad(per_size[n][0]) for n in sizes]))},
        coords={"size": list(sizes)}, attrs={"definition": definition})
    res = FiniteSizeCollapse(
        table=tab, quality=hh.chi2 / hh.n_terms if hh.n_terms else float("nan"), n_terms=hh.n_terms,
        dex_spread=spread, raw_dex_spread=raw, collapses=bool(np.isfinite(spread) and spread <= tolerance),
        tolerance=float(tolerance), slope=slope, slope_window=(float(slope_x_min), x_top),
        n_slope_points=fit.n_points, slope_chi2_reduced=fit.chi2_reduced, definition=definition, sizes=sizes,
        failed=failed, variants=table)
    logger.info("finite-size collapse over N = %s: S = %.3g, spread %.3g decades (unscaled %.3g), slope %s",
                sizes, res.quality, spread, raw, slope)
    return res


@dataclass(frozen=True)
class _SlopeOnly:
    slope: Estimate


# --------------------------------------------------------------------------- N -> infinity

@dataclass(frozen=True)
class ExtrapolationForm:
    """One weighted fit ``x(N) = x_inf + a N^(-omega)`` (omega fixed): the limit, the amplitude, chi-square."""

    omega: float
    limit: Estimate
    amplitude: Estimate
    chi2: float
    dof: int
    p_value: float
    weights: tuple = ()


@dataclass(frozen=True)
class Extrapolation:
    """The N -> infinity limit of one exponent (:func:`extrapolate`).

    ``value``: the main form's limit, ``error_statistical`` its fit error,
    ``error_systematic`` the largest deviation of the other forms' limits.
    ``decided`` is False (``reason`` says why) with fewer than three sizes, a
    bad main fit (chi-square p-value below :data:`BAD_FIT_P`), forms that
    disagree by more than :data:`FORMS_AGREE_SIGMA` combined standard errors,
    a largest size carrying more than :data:`LARGEST_SIZE_WEIGHT` of the
    weight of x_inf (``weights``), or no resolved drift (then the number is
    :attr:`label`: the largest size's value, not a limit).
    ``drift`` is the main form's amplitude a (x changes with N when it differs
    from zero by more than two errors). ``sizes``/``values`` are the sizes
    used and their estimates; ``excluded`` the sizes left out, with reasons.
    """

    name: str
    value: Estimate
    forms: tuple
    sizes: tuple
    values: tuple
    excluded: dict
    decided: bool
    reason: str
    method: str

    @property
    def weights(self) -> dict:
        """``{N: c_N}``: the weight of each size in the main form's x_inf (they sum to one)."""
        return {n: c for n, c in zip(self.sizes, self.forms[0].weights)} if self.forms else {}

    @property
    def largest_size_value(self) -> bool:
        """Whether the "limit" is the largest size's value: it carries over half the weight, or no drift is resolved."""
        w = self.weights
        return bool(w) and (w[max(w)] > LARGEST_SIZE_WEIGHT or not self.drifts)

    @property
    def label(self) -> str:
        """What the number is: "N -> infinity limit" or "the N = <largest> value, no resolved drift"."""
        if not self.forms:
            return "not computed"
        if self.largest_size_value:
            return (f"the N = {max(self.sizes)} value, no resolved drift" if not self.drifts else
                    f"the N = {max(self.sizes)} value (it carries {self.weights[max(self.sizes)]:.0%} of the weight)")
        return "N -> infinity limit"

    @property
    def drift(self) -> Estimate:
        """The amplitude a of the main form (NaN without a fit)."""
        return self.forms[0].amplitude if self.forms else NAN_ESTIMATE

    @property
    def drifts(self) -> bool:
        """Whether the main form's amplitude differs from zero by more than two standard errors."""
        a = self.drift
        return bool(math.isfinite(a.error) and a.error > 0 and abs(a.value) > 2 * a.error)


def _linear_fit(t, y, e, omega):
    """Weighted least squares y = x_inf + a t (errors scaled by sqrt(chi2/dof) when that exceeds one).

    Closed-form 2 x 2 normal equations (no BLAS call: bit-reproducible).
    ``weights``: x_inf = sum_i c_i y_i with c_i = w_i (S_tt - S_t t_i) / det,
    which sum to one; a size with c_i > 1/2 decides the "limit" alone.

    Examples
    --------
    >>> f = _linear_fit(np.array([1.0, 0.5, 0.25]), np.array([3.0, 2.5, 2.25]), np.ones(3), 1.0)
    >>> round(f.limit.value, 12), round(f.amplitude.value, 12), round(sum(f.weights), 12)
    (2.0, 1.0, 1.0)
    """
    w = 1.0 / e**2
    line = weighted_line(t, y, w)
    if line is None:
        nan = float("nan")
        return ExtrapolationForm(float(omega), NAN_ESTIMATE, NAN_ESTIMATE, nan, int(t.size - 2), nan,
                                 tuple(nan for _ in t))
    x_inf, a, var_x, var_a, chi2 = line
    dof = t.size - 2
    scale = max(1.0, chi2 / dof) if dof > 0 else 1.0
    err = (math.sqrt(var_x * scale), math.sqrt(var_a * scale))
    p = float(chi2_distribution.sf(chi2, dof)) if dof > 0 else float("nan")
    # x_inf = sum_i c_i y_i: c_i = w_i (S_tt - S_t t_i) / det, with det = S S_tt - S_t^2 = S_tt / var_x
    s0, st, stt = float(np.sum(w)), float(np.sum(w * t)), float(np.sum(w * t * t))
    weights = tuple(float(c) for c in w * (stt - st * t) / (s0 * stt - st * st))
    return ExtrapolationForm(float(omega), Estimate(float(x_inf), err[0]), Estimate(float(a), err[1]), chi2,
                             int(dof), p, weights)


def extrapolate(name, estimates, *, omega=EXTRAPOLATION_OMEGA, variant_omegas=EXTRAPOLATION_OMEGA_VARIANTS,
                reasons=None, min_sizes=3, bad_fit_p=BAD_FIT_P, agree_sigma=FORMS_AGREE_SIGMA) -> Extrapolation:
    """The N -> infinity limit of an exponent from its values at several sizes.

    Parameters
    ----------
    name : str
        The quantity (for messages).
    estimates : mapping
        ``{N: Estimate}``; a size whose value or error is not finite is
        excluded, with ``reasons[N]`` (or "no value") as the reason, and so
        is a size with a systematic but no statistical error (no bootstrap:
        its error is not an error of its value).
    omega, variant_omegas : float, sequence
        The main and the other fixed correction exponents of
        ``x(N) = x_inf + a N^(-omega)`` (each a weighted linear fit in
        ``N^(-omega)`` with the total errors of the sizes).
    min_sizes : int
        Fewer sizes leave the limit not decided (two sizes still give a
        number: a straight line through them, with no test of the form).

    Returns
    -------
    Extrapolation
        ``value.error`` = sqrt(fit error^2 + spread of the forms^2).
    """
    reasons = reasons or {}
    sizes, vals, excluded = [], [], {}
    for n, e in sorted(estimates.items()):
        if not math.isfinite(e.value):
            excluded[int(n)] = reasons.get(n) or "no value"
        elif e.split and not math.isfinite(e.error_statistical):
            # its error would be the spread of the variants alone, possibly ~0: it would dominate the fit
            excluded[int(n)] = ("no statistical error (no bootstrap over packings, e.g. a dos.nc without "
                                "per-packing counts)")
        elif not (math.isfinite(e.error) and e.error > 0):
            excluded[int(n)] = "no error bar"
        else:
            sizes.append(int(n))
            vals.append(e)
    method = (f"weighted least-squares fit of x(N) = x_inf + a N^-{omega:g} over the sizes (errors: each size's "
              f"total error); systematic error: the largest deviation of the limit with omega = "
              f"{', '.join(f'{w:g}' for w in variant_omegas)}")
    if len(sizes) < 2:
        return Extrapolation(name, NAN_ESTIMATE, (), tuple(sizes), tuple(vals), excluded, False,
                             f"fewer than two sizes with a value ({len(sizes)})", method)
    n = np.array(sizes, float)
    y = np.array([v.value for v in vals])
    e = np.array([v.error for v in vals])
    forms = tuple(_linear_fit(n ** -w, y, e, w) for w in (omega, *variant_omegas))
    main = forms[0]
    value = combine_errors(main.limit, [f.limit.value for f in forms[1:]])
    why = []
    if len(sizes) < min_sizes:
        why.append(f"only {len(sizes)} sizes with a value: the form of the N dependence cannot be tested")
    elif main.p_value < bad_fit_p:
        why.append(f"the main fit (omega = {omega:g}) is bad: chi2 = {main.chi2:.3g} for {main.dof} degrees of "
                   f"freedom, p = {main.p_value:.2g} < {bad_fit_p:g}")
    weights = dict(zip(sizes, main.weights))
    if weights and weights[max(weights)] > LARGEST_SIZE_WEIGHT:
        why.append(f"the largest size N = {max(weights)} carries {weights[max(weights)]:.0%} of the weight of "
                   f"x_inf (more than {LARGEST_SIZE_WEIGHT:.0%}): the number is that size's value, not a limit")
    a = main.amplitude
    if not (math.isfinite(a.error) and a.error > 0 and abs(a.value) > 2 * a.error):
        why.append(f"no drift with N resolved (a = {a.value:.3g} ± {a.error:.2g}): the fit does not test its form")
    for f in forms[1:]:
        z = abs(f.limit.value - main.limit.value) / math.hypot(f.limit.error, main.limit.error)
        if z > agree_sigma:
            why.append(f"the forms disagree: x_inf = {main.limit.value:.3f} ± {main.limit.error:.2g} (omega = "
                       f"{omega:g}) against {f.limit.value:.3f} ± {f.limit.error:.2g} (omega = {f.omega:g}), "
                       f"{z:.1f} sigma > {agree_sigma:g}")
    return Extrapolation(name, value, forms, tuple(sizes), tuple(vals), excluded, not why, "; ".join(why), method)


# --------------------------------------------------------------------------- plain answers

@dataclass(frozen=True)
class PlainAnswer:
    """The answer to "x -> target?" from an extrapolation: ``answer`` is "yes", "no" or "not decided"."""

    question: str
    name: str
    target: float
    answer: str
    value: Estimate
    z: float
    statement: str


def plain_answer(extrapolation: Extrapolation, target, *, question=None, sigma=ANSWER_SIGMA,
                 resolution=ANSWER_RESOLUTION) -> PlainAnswer:
    """Whether the N -> infinity limit of an exponent is ``target``, at ``sigma`` standard errors.

    "no": the limit lies more than ``sigma`` errors from the target (and the
    extrapolation is decided); "yes": within ``sigma`` errors *and* the error
    is at most ``resolution``; otherwise "not decided" (the extrapolation is
    not decided, or its error is too large to tell). The statement gives the
    numbers.

    Examples
    --------
    >>> ex = Extrapolation("lambda", Estimate(1.99, 0.02), (), (256, 1024, 4096), (), {}, True, "", "")
    >>> plain_answer(ex, 2.0).answer
    'yes'
    """
    v = extrapolation.value
    q = question or f"{extrapolation.name} -> {target:g}?"
    conf = f"{sigma:g} sigma"
    if not math.isfinite(v.value):
        return PlainAnswer(q, extrapolation.name, float(target), "not decided", v, float("nan"),
                           f"not decided: no limit ({extrapolation.reason})")
    z = abs(v.value - target) / v.error if v.error > 0 else float("inf")
    nums = f"x_inf = {v.value:.3f} ± {v.error:.2g}, {z:.1f} sigma from {target:g}"
    if not extrapolation.decided:
        answer, text = "not decided", f"not decided: {extrapolation.reason} ({nums})"
    elif z > sigma:
        answer, text = "no", f"no at {conf}: {nums}"
    elif v.error > resolution:
        answer, text = "not decided", (f"not decided: consistent at {conf} ({nums}) but the error exceeds the "
                                        f"resolution {resolution:g} needed to tell")
    else:
        answer, text = "yes", f"yes at {conf}: {nums}, error <= {resolution:g}"
    return PlainAnswer(q, extrapolation.name, float(target), answer, v, z, text)


# --------------------------------------------------------------------------- the GLN exponent b, and Delta z(N)

@dataclass(frozen=True)
class BestCollapseExponent:
    """The exponent b of the best collapse ``N Delta z = F(p N^b)`` (GLN: b = 2), by Houdayer-Hartmann S.

    ``b`` has a bootstrap error over packings; ``quality`` is S at b, ``quality_at_2`` at b = 2;
    ``scan`` the S(b) of the grid.
    """

    b: Estimate
    quality: float
    quality_at_2: float
    scan: xr.DataArray
    definition: str


def _collapse_curves(scaled, b):
    curves = []
    for n, (x, y, dy, m, e) in sorted(scaled.items()):
        xx = x / n**2 * float(n) ** b
        ok = (xx > 0) & (y > 0) & np.isfinite(y)
        with np.errstate(invalid="ignore", divide="ignore"):
            curves.append(Curve.clean(np.log10(np.where(ok, xx, np.nan)), np.log10(np.where(ok, y, np.nan)),
                                      dy / (np.where(ok, y, np.nan) * LN10)))
    return curves


def _best_b(scaled, grid, min_overlap=0.3):
    from scipy.optimize import minimize_scalar

    from pipeline.analysis.collapse import objective_value

    def s_of(b):
        return float(objective_value(houdayer_hartmann_terms(_collapse_curves(scaled, b)), min_overlap))

    values = np.array([s_of(b) for b in grid])
    i = int(np.argmin(values))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    res = minimize_scalar(s_of, bounds=(lo, hi), method="bounded", options={"xatol": 1e-3})
    b = float(res.x) if res.fun <= values[i] else float(grid[i])
    return b, s_of(b), values


def best_collapse_exponent(data, *, definition="z-z_iso", b_grid=None, n_bootstrap=100, seed=0,
                           relative_error_floor=0.01) -> BestCollapseExponent:
    """Fit b of ``N Delta z = F(p N^b)``: the b minimising the Houdayer-Hartmann S of the sizes' curves.

    GLN's scaling (PRL 109, 095704) has b = 2. The minimum is located on ``b_grid`` (default 1 to 3 in
    steps of 0.05) and refined (bounded scalar search to 1e-3); bootstrap replicates (packings resampled
    within each size and pressure) repeat the search on the grid points within 0.15 of the optimum.

    Raises
    ------
    AnalysisError
        Fewer than two sizes, or the best b at an end of the grid (no minimum inside).
    """
    per_size, failed = _size_table(data, definition)
    if len(per_size) < 2:
        raise AnalysisError(f"best_collapse_exponent needs two sizes with Delta z; got {len(per_size)}")
    grid = np.round(np.arange(1.0, 3.0 + 1e-9, 0.05), 6) if b_grid is None else np.asarray(b_grid, float)
    scaled = _scaled(per_size, lambda n, valid: resample_packings(valid, None), relative_error_floor)
    b, quality, scan = _best_b(scaled, grid)
    if b <= grid[0] or b >= grid[-1]:
        raise AnalysisError(f"best_collapse_exponent: the best b = {b:.3g} lies at the end of [{grid[0]:g}, "
                            f"{grid[-1]:g}]")
    q2 = float(np.interp(2.0, grid, scan)) if grid[0] <= 2.0 <= grid[-1] else float("nan")
    rng = as_generator(seed)
    reps = []
    for _ in range(n_bootstrap):
        s = _scaled(per_size, lambda n, valid: resample_packings(valid, rng), relative_error_floor)
        local = grid[np.abs(grid - b) <= 0.15 + 1e-9]
        rb, _, _ = _best_b(s, local)
        reps.append(rb)
    est = bootstrap_estimate(b, reps) if n_bootstrap else Estimate(b, float("nan"))
    return BestCollapseExponent(est, quality, q2, xr.DataArray(scan, dims="b", coords={"b": grid}), definition)


@dataclass(frozen=True)
class DeltaZSizeDependence:
    """Delta z(N) = Delta z_inf + a / N at each pressure, and the test of that form at low and at high p.

    ``per_pressure``: pressure -> :class:`Extrapolation` of the ensemble-mean Delta z over the sizes;
    ``groups``: {"low": ..., "high": ...} with the summed chi2, dof and p-value of the 1/N fits of the
    pressures at p <= ``split`` (low) and above.
    """

    per_pressure: dict
    groups: dict
    split: float
    definition: str


def delta_z_size_dependence(data, *, definition="z-4", split=1e-3) -> DeltaZSizeDependence:
    """Fit ``Delta z = Delta z_inf + a/N`` at every pressure; test the 1/N form at p <= split and above.

    The sizes' ensemble-mean Delta z with their standard errors (statistical only: the form is tested
    against the scatter of the packings) are fitted by :func:`extrapolate` (main form omega = 1).
    """
    per_size, _ = _size_table(data, definition)
    if len(per_size) < 3:
        raise AnalysisError(f"delta_z_size_dependence needs three sizes; got {len(per_size)}")
    pressures = sorted({float(p) for (ps, _, _) in per_size.values() for p in ps}, reverse=True)
    out = {}
    for p in pressures:
        est = {}
        for n, (ps, dz, valid) in per_size.items():
            a = np.flatnonzero(np.isclose(ps, p, rtol=1e-9))
            if a.size:
                m, e = mean_sem(dz[a[0]], np.flatnonzero(valid[a[0]]))
                est[n] = Estimate(float(m), float(e))
        out[p] = extrapolate(f"Delta z at p = {p:g}", est, variant_omegas=())
    groups = {}
    for name, keep in (("low", lambda p: p <= split), ("high", lambda p: p > split)):
        forms = [ex.forms[0] for p, ex in out.items() if keep(p) and ex.forms and ex.forms[0].dof > 0]
        chi2 = float(sum(f.chi2 for f in forms))
        dof = int(sum(f.dof for f in forms))
        groups[name] = {"pressures": [p for p in out if keep(p)], "chi2": chi2, "dof": dof,
                        "p_value": float(chi2_distribution.sf(chi2, dof)) if dof else float("nan"),
                        "resolved_drifts": int(sum(1 for p, ex in out.items() if keep(p) and ex.drifts))}
    return DeltaZSizeDependence(out, groups, float(split), definition)
