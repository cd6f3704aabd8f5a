r"""The critical regime: whether x of Delta z ~ p^x tends to 1/2 and lambda, mu in Delta z to 2 and 1.

The paper's scaling variable is Delta z, and it takes Delta z^2 ~ Delta phi ~ p/k (sec. III B, before
eq. G0). Where Delta z ~ p^x with x above 1/2, an exponent measured in Delta z and the same exponent in
(p/k)^(1/2) differ by the factor 2x: lambda in (p/k)^(1/2) ~ 1.97 and x ~ 0.53 give lambda in Delta z ~ 1.86.
Whether that is a correction to scaling (x -> 1/2 as p -> 0) or the asymptotic law needs lower pressures
at sizes where p N^2 >> 1 (issue 24). This module measures, per size N:

* :func:`local_exponents`: x(p) = d ln Delta z / d ln p between neighbouring pressures, and the same
  for G0(p) (eq. G0) and tau*(p) = eta0 / G0 (eq. eta0), with a bootstrap error over packings, a
  jackknife beside it for small ensembles, and the Delta z definition as the systematic variant;
* :func:`delta_z_asymptotic`: on the bulk points (p N^2 >= ``bulk_p_n2``) of all sizes, the
  corrections-to-scaling form ``Delta z = A p^(1/2) (1 + B p^w)`` against the free power law
  ``Delta z = A p^x``, chosen by the small-sample Akaike criterion AICc (:data:`CRITERION`);
* :func:`window_exponents`: lambda and mu of the G* collapse (eq. Gstar's ansatz,
  :func:`~pipeline.analysis.gstar.collapse_exponents`) in Delta z and in (p/k)^(1/2), and the slope x
  of Delta z(p), in sliding windows of one decade of pressure moving down from 1e-3;
* :func:`slowest_mode_cutoff`: where D(s) (eq. dos) ends, and whether the bins reach below it;
* :func:`critical_answer`: "yes" / "no" / "not decided", with a power estimate of what would decide.

The G' and G'' collapses, separately and jointly, are those of
:func:`pipeline.analysis.finite_size.size_exponents` on the bulk pressures (:func:`bulk_pressures`).

Statistics conventions: :mod:`pipeline.analysis.stats` (bootstrap over packings within each pressure,
systematic error the largest deviation over declared variants, :func:`~pipeline.analysis.stats.combine_errors`).
Nothing here is tuned towards the paper's numbers: a fit that fails is returned as failed, with its reason.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, field

import numpy as np
import xarray as xr
from scipy.optimize import least_squares

from pipeline.analysis.finite_size import ANSWER_SIGMA, JACKKNIFE_MAX_PACKINGS, jackknife_stratified
from pipeline.analysis.gstar import collapse_exponents
from pipeline.analysis.selection import distance_to_jamming, select_beta
from pipeline.analysis.stats import (
    NAN_ESTIMATE,
    Estimate,
    as_generator,
    bootstrap_estimate,
    combine_errors,
    fit_power_law,
    mean_sem,
    resample_packings,
)
from pipeline.analysis.units import effective_stiffness
from pipeline.analysis.variants import VariantTable, fit_with_systematics, run_variants, variant_grid
from pipeline.errors import AnalysisError, JamrheoError

logger = logging.getLogger(__name__)

__all__ = [
    "BULK_P_N2", "LOCAL_QUANTITIES", "CRITERION", "W_BOUNDS", "ALTERNATIVES", "TARGETS", "LocalExponents",
    "local_exponents", "FreeFit", "CorrectionFit", "DeltaZAsymptotic", "delta_z_asymptotic", "fit_free",
    "fit_correction", "aicc", "WindowExponents", "window_exponents", "window_pressures", "bulk_pressures",
    "slowest_mode_cutoff", "CriticalAnswer", "critical_answer", "correction_local_exponent", "contact_rule_shifts",
]

#: Points with p N^2 below this are finite-size (Goodrich, Liu and Nagel's scaling variable): out of bulk fits.
BULK_P_N2 = 10.0
#: The quantities of :func:`local_exponents`.
LOCAL_QUANTITIES = ("delta_z", "G0", "tau_star")
#: How :func:`delta_z_asymptotic` chooses between the two forms.
CRITERION = ("AICc = chi2 + 2k + 2k(k + 1)/(n - k - 1) (Akaike's criterion with the small-sample correction; "
             "chi2 with the standard errors of the ensemble means, k = 2 for A p^x, 3 for A p^(1/2) (1 + B p^w)); "
             "the form with the lower AICc is preferred; |Delta AICc| < 2 is no clear preference")
#: The correction exponent w is fitted within these bounds; a w at a bound is a failed fit (not determined).
W_BOUNDS = (0.05, 3.0)
#: The targets of the three questions (the paper's mean-field values).
TARGETS = {"x_to_half": 0.5, "lambda_delta_z_to_2": 2.0, "mu_delta_z_to_1": 1.0}
#: The values each answer must be told apart from: the effective exponents of the finite-size study at
#: N = 16384, p = 1e-2 .. 1e-5 (results/finite_size/summary.json, issue 24's text: x = 0.53, lambda in
#: Delta z = 1.87, mu in Delta z = 0.96). Not tuned: they set the resolution a "yes" needs, not the answer.
ALTERNATIVES = {"x_to_half": 0.53, "lambda_delta_z_to_2": 1.87, "mu_delta_z_to_1": 0.96}


def _per_packing(gstar, definition, beta):
    """Ascending pressures and the per-packing arrays (pressure, packing): Delta z, G0, eta0.

    In the units k_eff, tau_eff of a contact law other than the harmonic one
    (:mod:`pipeline.analysis.units`).
    """
    ds = select_beta(gstar, beta) if "beta" in gstar.dims else gstar
    ds = ds.transpose("pressure", "packing", ...)
    p = np.asarray(ds["pressure"].values, float)
    order = np.argsort(p)
    out = {"delta_z": distance_to_jamming(ds, definition)[order]}
    for name in ("G0", "eta0"):
        out[name] = (np.asarray(ds[name].values, float)[order] if name in ds.variables
                     else np.full(out["delta_z"].shape, np.nan))
    k_eff = effective_stiffness(ds)
    if k_eff is not None:  # G0 / k_eff; eta0 is already in k_eff tau_eff = k tau0, so tau* comes out / tau_eff
        out["G0"] = out["G0"] / k_eff[order]
    return p[order], out


def _means(arrays, idx):
    """Ensemble means per pressure of Delta z, G0 and tau* = <eta0>/<G0> over the packings ``idx``."""
    m = {}
    for name, v in arrays.items():
        m[name] = np.array([mean_sem(v[a], idx[a])[0] for a in range(v.shape[0])], float)
    with np.errstate(invalid="ignore", divide="ignore"):
        tau = m["eta0"] / m["G0"]
    return {"delta_z": m["delta_z"], "G0": m["G0"], "tau_star": tau}


def _pair_slopes(p, values):
    """The slopes d ln y / d ln p between neighbouring (ascending) pressures; NaN where y <= 0."""
    with np.errstate(invalid="ignore", divide="ignore"):
        ly = np.where(values > 0, np.log(np.where(values > 0, values, 1.0)), np.nan)
    return np.diff(ly) / np.diff(np.log(p))


# --------------------------------------------------------------------------- local exponents x(p)

@dataclass(frozen=True)
class LocalExponents:
    """Local exponents d ln y / d ln p of one size between neighbouring pressures (ascending).

    ``pressure`` is the geometric mean of each pair (``p_low``, ``p_high``), ``bulk`` whether its lower
    pressure has p N^2 >= ``bulk_p_n2``. ``values[q]``, ``error[q]`` (total), ``error_bootstrap[q]``,
    ``error_jackknife[q]`` (NaN when not run), ``error_systematic[q]`` per pair, for q in
    :data:`LOCAL_QUANTITIES`; the statistical part is the larger of bootstrap and jackknife.
    ``means`` holds the ensemble means per pressure (``pressures``) and ``delta_z_error`` their standard errors.
    """

    n_particles: int
    pressure: np.ndarray
    p_low: np.ndarray
    p_high: np.ndarray
    bulk: np.ndarray
    values: dict
    error: dict
    error_bootstrap: dict
    error_jackknife: dict
    error_systematic: dict
    pressures: np.ndarray
    means: dict
    delta_z_error: np.ndarray
    definition: str
    bulk_p_n2: float
    n_packings: int
    systematic_variants: dict = field(default_factory=dict)

    def estimate(self, q, i) -> Estimate:
        """Pair ``i`` of quantity ``q`` as a :class:`~pipeline.analysis.stats.Estimate` (statistical, systematic)."""
        stat = self.error_bootstrap[q][i]
        jack = self.error_jackknife[q][i]
        if math.isfinite(jack) and not jack <= stat:
            stat = jack
        return Estimate(float(self.values[q][i]), float(self.error[q][i]), float(stat),
                        float(self.error_systematic[q][i]))

    def lowest_bulk(self, q="delta_z"):
        """Index of the lowest-pressure bulk pair with a finite value of ``q``, or None."""
        ok = np.flatnonzero(self.bulk & np.isfinite(self.values[q]))
        return int(ok[0]) if ok.size else None


def local_exponents(gstar, *, n_particles, definition="z-4", variants_delta_z=("z-z_iso",), n_bootstrap=100,
                    seed=0, beta=1.0, bulk_p_n2=BULK_P_N2,
                    jackknife_max_packings=JACKKNIFE_MAX_PACKINGS) -> LocalExponents:
    r"""x(p) = d ln Delta z / d ln p, and d ln G0 / d ln p, d ln tau* / d ln p, between neighbouring pressures.

    The paper's scaling relations predict 1/2 (Delta z ~ p^(1/2)), mu/2 (eq. G0, G0 ~ Delta z^mu) and
    -lambda/2 (eq. eta0, tau* = eta0/G0 ~ Delta z^-lambda) where Delta z ~ p^(1/2). Each pair's exponent
    is ``ln(m_{i+1}/m_i) / ln(p_{i+1}/p_i)`` of the ensemble means ``m`` (tau* = <eta0>/<G0>), placed at
    the geometric mean pressure.

    Parameters
    ----------
    gstar : Dataset
        One size's ``gstar.nc`` (``delta_z`` per packing, ``G0``, ``eta0``).
    n_particles : int
        N of the size (for p N^2).
    definition, variants_delta_z : str, sequence
        Delta z of the main analysis and the other definitions, whose largest deviation is the
        systematic error of x (G0 and tau* do not depend on it: their systematic part is 0).
    n_bootstrap, seed : int
        Bootstrap over packings within each pressure (the same resamples for every pair and quantity).
    jackknife_max_packings : int
        With at most this many packings per pressure, a stratified delete-one jackknife
        (:func:`~pipeline.analysis.finite_size.jackknife_stratified`) is computed beside the bootstrap.

    Examples
    --------
    >>> p = np.logspace(-7, -3, 9)
    >>> dz = 3 * p[:, None] ** 0.5 * np.ones((1, 4))
    >>> g = xr.Dataset({"G0": (("pressure", "packing"), dz ** 1.0), "eta0": (("pressure", "packing"), dz ** -1.0)},
    ...                coords={"pressure": p, "delta_z": (("pressure", "packing"), dz)})
    >>> le = local_exponents(g, n_particles=1024, variants_delta_z=(), n_bootstrap=0)
    >>> np.allclose(le.values["delta_z"], 0.5), np.allclose(le.values["tau_star"], -1.0)
    (True, True)
    """
    p, arrays = _per_packing(gstar, definition, beta)
    valid = np.isfinite(arrays["delta_z"]) | np.isfinite(arrays["G0"])
    all_idx = resample_packings(valid, None)
    means = _means(arrays, all_idx)
    values = {q: _pair_slopes(p, means[q]) for q in LOCAL_QUANTITIES}
    n_pairs = max(p.size - 1, 0)
    nan = np.full(n_pairs, np.nan)
    boot = {q: nan.copy() for q in LOCAL_QUANTITIES}
    if n_bootstrap:
        rng = as_generator(seed)
        reps = {q: [] for q in LOCAL_QUANTITIES}
        for _ in range(n_bootstrap):
            m = _means(arrays, resample_packings(valid, rng))
            for q in LOCAL_QUANTITIES:
                reps[q].append(_pair_slopes(p, m[q]))
        for q in LOCAL_QUANTITIES:
            r = np.array(reps[q])
            boot[q] = np.array([bootstrap_estimate(0.0, r[:, j]).error for j in range(n_pairs)])
    jack = {q: nan.copy() for q in LOCAL_QUANTITIES}
    n_k = arrays["delta_z"].shape[1]
    if 1 < n_k <= jackknife_max_packings:
        reps = {q: [{} for _ in range(n_pairs)] for q in LOCAL_QUANTITIES}
        for h in range(p.size):
            for k in np.flatnonzero(valid[h]):
                idx = [i if a != h else i[i != k] for a, i in enumerate(all_idx)]
                m = _means(arrays, idx)
                for q in LOCAL_QUANTITIES:
                    s = _pair_slopes(p, m[q])
                    for j in range(n_pairs):
                        if h in (j, j + 1):   # pair j depends on pressures j and j + 1 only
                            reps[q][j].setdefault(h, []).append(s[j])
        jack = {q: np.array([jackknife_stratified(reps[q][j]) for j in range(n_pairs)]) for q in LOCAL_QUANTITIES}
    systematic = {q: np.zeros(n_pairs) for q in LOCAL_QUANTITIES}
    variants = {}
    for other in variants_delta_z:
        if other == definition:
            continue
        try:
            _, arr = _per_packing(gstar, other, beta)
        except AnalysisError as exc:
            variants[other] = f"failed: {exc}"
            continue
        v = _pair_slopes(p, _means(arr, all_idx)["delta_z"])
        variants[other] = v
        dev = np.abs(v - values["delta_z"])
        systematic["delta_z"] = np.fmax(systematic["delta_z"], np.where(np.isfinite(dev), dev, 0.0))
    error = {}
    for q in LOCAL_QUANTITIES:
        stat = np.where(np.isfinite(jack[q]) & ~(jack[q] <= boot[q]), jack[q], boot[q])
        error[q] = np.hypot(stat, systematic[q])
    with np.errstate(invalid="ignore"):
        pdz = np.array([mean_sem(arrays["delta_z"][a], all_idx[a])[1] for a in range(p.size)], float)
    return LocalExponents(
        n_particles=int(n_particles), pressure=np.sqrt(p[:-1] * p[1:]), p_low=p[:-1], p_high=p[1:],
        bulk=p[:-1] * float(n_particles) ** 2 >= bulk_p_n2, values=values, error=error, error_bootstrap=boot,
        error_jackknife=jack, error_systematic=systematic, pressures=p, means=means, delta_z_error=pdz,
        definition=definition, bulk_p_n2=float(bulk_p_n2), n_packings=int(n_k), systematic_variants=variants)


def contact_rule_shifts(local: LocalExponents, thresholds) -> dict:
    """How much x(p) moves under the other contact rules: ``{rule: shift per pair}`` (NaN where not known).

    ``thresholds`` is :func:`pipeline.analysis.contacts.contact_threshold_sensitivity` of the size's sample
    packings (one per pressure): with ``c_r(p)`` the relative change of Delta z under rule r, the local
    exponent of ``Delta z (1 + c_r)`` differs by ``[ln(1 + c_r(p_high)) - ln(1 + c_r(p_low))] / ln(p_high/p_low)``
    (one packing per pressure: an indication of the rule's effect, not a variant of the ensemble).
    """
    tab = thresholds.table
    tp = np.asarray(tab["pressure"].values, float)
    out = {}
    for r, rule in enumerate(thresholds.rules):
        c = np.asarray(tab["relative_change"].values[r], float)

        def at(p, c=c):
            i = np.flatnonzero(np.isclose(tp, p, rtol=1e-9))
            return c[i[0]] if i.size else np.nan

        with np.errstate(invalid="ignore", divide="ignore"):
            hi = np.log1p(np.array([at(p) for p in local.p_high]))
            lo = np.log1p(np.array([at(p) for p in local.p_low]))
            out[rule] = (hi - lo) / np.log(local.p_high / local.p_low)
    return out


# --------------------------------------------------------------------------- corrections to scaling

def aicc(chi2, n_points, n_parameters) -> float:
    """Akaike's criterion with the small-sample correction: chi2 + 2k + 2k(k + 1)/(n - k - 1) (inf when n <= k + 1).

    Examples
    --------
    >>> aicc(10.0, 12, 3)
    19.0
    """
    k, n = int(n_parameters), int(n_points)
    if n <= k + 1:
        return float("inf")
    return float(chi2 + 2 * k + 2 * k * (k + 1) / (n - k - 1))


@dataclass(frozen=True)
class FreeFit:
    """``Delta z = A p^x`` (weighted least squares in log-log): x, A, chi2 over dof, AICc."""

    x: Estimate
    A: Estimate
    chi2: float
    dof: int
    aicc: float
    failed: str = ""


@dataclass(frozen=True)
class CorrectionFit:
    """``Delta z = A p^(1/2) (1 + B p^w)``: A, B, w, chi2 over dof, AICc; ``failed`` says why it is not a fit."""

    A: Estimate
    B: Estimate
    w: Estimate
    chi2: float
    dof: int
    aicc: float
    failed: str = ""


def fit_free(p, y, dy) -> FreeFit:
    """The free power law ``y = A p^x`` (:func:`~pipeline.analysis.stats.fit_power_law`, errors ``dy``).

    Examples
    --------
    >>> p = np.logspace(-7, -3, 9)
    >>> f = fit_free(p, 2 * p ** 0.53, 0.01 * 2 * p ** 0.53)
    >>> round(f.x.value, 9), round(f.chi2, 9)
    (0.53, 0.0)
    """
    try:
        f = fit_power_law(p, y, dy, min_points=3)
    except AnalysisError as exc:
        return FreeFit(NAN_ESTIMATE, NAN_ESTIMATE, float("nan"), 0, float("inf"), str(exc))
    dof = f.n_points - 2
    chi2 = f.chi2_reduced * dof if dof > 0 else 0.0
    return FreeFit(f.exponent, f.amplitude, float(chi2), int(dof), aicc(chi2, f.n_points, 2))


def _clean(p, y, dy):
    p, y, dy = (np.asarray(v, float) for v in (p, y, dy))
    keep = np.isfinite(p) & np.isfinite(y) & (p > 0) & (y > 0) & np.isfinite(dy) & (dy > 0)
    return p[keep], y[keep], dy[keep]


def fit_correction(p, y, dy, *, w_bounds=W_BOUNDS, w_grid=None) -> CorrectionFit:
    r"""The corrections-to-scaling form ``y = A p^(1/2) (1 + B p^w)``, weighted least squares in ln y.

    The residuals are ``(ln y - ln A - ln p / 2 - ln(1 + B p^w)) / (dy / y)``. w is located on a grid
    (``w_grid``, default 0.1 .. 2 in steps of 0.1, with (ln A, B) fitted at each) and then refined with
    all three free (:func:`scipy.optimize.least_squares`, w within ``w_bounds``). The errors are the
    Jacobian's covariance, scaled by chi2/dof when that exceeds one (the report's errors are bootstrap ones).
    A fit whose w ends at a bound, or with no degree of freedom, is returned with ``failed`` set.

    Examples
    --------
    >>> p = np.logspace(-7, -3, 13)
    >>> y = 0.9 * p ** 0.5 * (1 + 4.0 * p ** 0.3)
    >>> f = fit_correction(p, y, 1e-3 * y)
    >>> round(f.A.value, 4), round(f.B.value, 3), round(f.w.value, 4), f.failed
    (0.9, 4.0, 0.3, '')
    """
    p, y, dy = _clean(p, y, dy)
    nan = CorrectionFit(NAN_ESTIMATE, NAN_ESTIMATE, NAN_ESTIMATE, float("nan"), 0, float("inf"), "")
    if p.size < 4:
        return CorrectionFit(**{**nan.__dict__, "failed": f"needs at least 4 points, got {p.size}"})
    lp, ly, sig = np.log(p), np.log(y), dy / y

    def resid(theta, w=None):
        ln_a, b = theta[0], theta[1]
        w = theta[2] if w is None else w
        f = 1.0 + b * np.exp(w * lp)
        bad = f <= 0
        model = ln_a + 0.5 * lp + np.log(np.where(bad, 1e-300, f))
        return np.where(bad, 1e6, (ly - model) / sig)

    grid = np.round(np.arange(0.1, 2.0 + 1e-9, 0.1), 6) if w_grid is None else np.asarray(w_grid, float)
    start_a = float(np.mean(ly - 0.5 * lp))
    best = None
    for w in grid:
        r = least_squares(resid, x0=[start_a, 0.0], args=(w,), method="lm")
        cost = float(np.sum(r.fun**2))
        if best is None or cost < best[0]:
            best = (cost, r.x[0], r.x[1], w)
    lo, hi = w_bounds
    x0 = [best[1], best[2], float(np.clip(best[3], lo * 1.001, hi * 0.999))]
    r = least_squares(resid, x0=x0, bounds=([-np.inf, -np.inf, lo], [np.inf, np.inf, hi]), x_scale="jac")
    chi2 = float(np.sum(r.fun**2))
    dof = int(p.size - 3)
    ln_a, b, w = (float(v) for v in r.x)
    try:
        cov = np.linalg.inv(r.jac.T @ r.jac) * max(1.0, chi2 / dof)
        err = np.sqrt(np.clip(np.diag(cov), 0, np.inf))
    except np.linalg.LinAlgError:
        err = np.full(3, np.nan)
    failed = ""
    if min(w - lo, hi - w) <= 1e-3 * (hi - lo):
        failed = (f"the correction exponent w ran to the bound {lo if w - lo < hi - w else hi:g} of "
                  f"[{lo:g}, {hi:g}]: the correction is not determined by these points")
    elif not r.success:
        failed = f"least squares did not converge: {r.message}"
    a = math.exp(ln_a)
    return CorrectionFit(Estimate(a, a * float(err[0])), Estimate(b, float(err[1])), Estimate(w, float(err[2])),
                         chi2, dof, aicc(chi2, p.size, 3), failed)


def correction_local_exponent(p, B, w):
    """The local exponent d ln Delta z / d ln p of ``A p^(1/2) (1 + B p^w)``: 1/2 + B w p^w / (1 + B p^w).

    Examples
    --------
    >>> float(correction_local_exponent(1e-4, 0.0, 0.5))
    0.5
    """
    p = np.asarray(p, float)
    return 0.5 + B * w * p**w / (1.0 + B * p**w)


@dataclass(frozen=True)
class DeltaZAsymptotic:
    """Delta z on the bulk points: free power law against corrections to scaling (:func:`delta_z_asymptotic`).

    ``free`` and ``correction`` carry bootstrap (statistical) and variant (systematic) errors;
    ``preferred`` is "free" or "correction" by :data:`CRITERION`; ``delta_aicc`` = AICc(free) -
    AICc(correction) (> 0 favours the correction), ``weight_correction`` the Akaike weight of the
    correction form, ``bootstrap_correction_fraction`` the fraction of bootstrap replicates preferring it.
    ``points`` (size, pressure, Delta z, error) are the bulk points fitted; ``variants`` the table of the
    systematic variants (``preferred`` per variant in ``variant_preferred``).
    """

    free: FreeFit
    correction: CorrectionFit
    preferred: str
    delta_aicc: float
    weight_correction: float
    bootstrap_correction_fraction: float
    points: xr.Dataset
    sizes: tuple
    bulk_p_n2: float
    definition: str
    criterion: str
    variants: VariantTable | None = None
    variant_preferred: tuple = ()
    n_bootstrap: int = 0

    @property
    def strength(self) -> str:
        """Burnham and Anderson's reading of ``|Delta AICc|``: "none" (< 2), "positive" (2-6), "strong" (> 6)."""
        d = abs(self.delta_aicc)
        if not math.isfinite(d):
            return "none"
        return "none" if d < 2 else "positive" if d <= 6 else "strong"


def _bulk_points(per_size, idx_of, bulk_p_n2, sizes):
    """Pooled bulk points (p, mean Delta z, SEM, N) of ``sizes`` from the packings ``idx_of(n, valid)``."""
    ps, ys, es, ns = [], [], [], []
    for n in sizes:
        p, dz = per_size[n]
        valid = np.isfinite(dz)
        idx = idx_of(n, valid)
        for a in range(p.size):
            if p[a] * n**2 < bulk_p_n2:
                continue
            m, e = mean_sem(dz[a], idx[a])
            ps.append(p[a])
            ys.append(float(m))
            es.append(float(e))
            ns.append(n)
    return np.array(ps), np.array(ys), np.array(es), np.array(ns)


def _preference(free, corr):
    if corr.failed or not math.isfinite(corr.aicc):
        return "free", float("nan")
    if free.failed or not math.isfinite(free.aicc):
        return "correction", float("nan")
    d = free.aicc - corr.aicc
    return ("correction" if d > 0 else "free"), float(d)


def _delta_z_table(gstars, definition, beta):
    per_size = {}
    for n, g in gstars.items():
        if g is None:
            continue
        p, arr = _per_packing(g, definition, beta)
        per_size[int(n)] = (p, arr["delta_z"])
    return per_size


@dataclass(frozen=True)
class _AsymptoticVariant:
    x_free: Estimate
    A: Estimate
    B: Estimate
    w: Estimate
    preferred: str


def delta_z_asymptotic(gstars, *, definition="z-4", variants_delta_z=("z-z_iso",), bulk_p_n2=BULK_P_N2,
                       variants_bulk_factor=(3.0,), n_bootstrap=100, seed=0, beta=1.0) -> DeltaZAsymptotic:
    r"""Delta z = A p^(1/2) (1 + B p^w) against Delta z = A p^x on the bulk points of all sizes.

    The bulk points are the ensemble means (standard errors of the mean) at every size and pressure with
    p N^2 >= ``bulk_p_n2``, pooled over the sizes. Both forms are weighted least-squares fits in
    ln Delta z (:func:`fit_free`, :func:`fit_correction`); the preferred one has the lower AICc
    (:data:`CRITERION`). Statistical errors: a bootstrap over packings (within each size and pressure),
    repeating both fits and the choice. Systematic errors: the largest deviation over the variants
    (Delta z definition ``variants_delta_z``, a stricter bulk cut ``bulk_p_n2 * variants_bulk_factor``, the
    largest size alone, the highest pressure of each size dropped).

    Parameters
    ----------
    gstars : mapping
        ``{N: gstar.nc Dataset or None}``.

    Raises
    ------
    AnalysisError
        Fewer than 4 bulk points.
    """
    per_size = _delta_z_table(gstars, definition, beta)
    sizes = tuple(sorted(per_size))

    def all_packings(n, valid):
        return resample_packings(valid, None)

    def fit(per, cut, use_sizes, drop_highest=False, idx_of=all_packings):
        p, y, e, ns = _bulk_points(per, idx_of, cut, use_sizes)
        if drop_highest and p.size:
            keep = np.ones(p.size, bool)
            for n in use_sizes:
                sel = np.flatnonzero(ns == n)
                if sel.size:
                    keep[sel[np.argmax(p[sel])]] = False
            p, y, e, ns = p[keep], y[keep], e[keep], ns[keep]
        ok = np.isfinite(y) & (y > 0) & np.isfinite(e) & (e > 0)
        if ok.sum() < 4:
            raise AnalysisError(f"delta_z_asymptotic needs at least 4 bulk points (p N^2 >= {cut:g}) with a "
                                f"positive mean Delta z and an error, got {int(ok.sum())}")
        free, corr = fit_free(p, y, e), fit_correction(p, y, e)
        return free, corr, (p, y, e, ns)

    free, corr, (p, y, e, ns) = fit(per_size, bulk_p_n2, sizes)
    preferred, d_aicc = _preference(free, corr)
    rng = as_generator(seed)
    reps = {"x": [], "A_free": [], "A": [], "B": [], "w": [], "prefers_correction": []}
    for _ in range(n_bootstrap):
        try:
            f, c, _ = fit(per_size, bulk_p_n2, sizes, idx_of=lambda n, valid: resample_packings(valid, rng))
        except AnalysisError:
            continue
        reps["x"].append(f.x.value)
        reps["A_free"].append(f.A.value)
        ok = not c.failed
        for k, v in (("A", c.A.value), ("B", c.B.value), ("w", c.w.value)):
            reps[k].append(v if ok else np.nan)
        reps["prefers_correction"].append(_preference(f, c)[0] == "correction")
    if n_bootstrap:
        x_stat = bootstrap_estimate(free.x.value, reps["x"])
        a_free = bootstrap_estimate(free.A.value, reps["A_free"])
        stats = {k: bootstrap_estimate(getattr(corr, k).value, reps[k]) for k in ("A", "B", "w")}
        frac = float(np.mean(reps["prefers_correction"])) if reps["prefers_correction"] else float("nan")
    else:
        x_stat, a_free = free.x, free.A
        stats = {k: getattr(corr, k) for k in ("A", "B", "w")}
        frac = float("nan")

    largest = (sizes[-1],) if sizes else ()
    defs = [definition, *[d for d in variants_delta_z if d != definition]]
    cuts = [bulk_p_n2, *[bulk_p_n2 * f for f in variants_bulk_factor]]
    grid = variant_grid(definition=defs, bulk_p_n2=cuts, sizes=["all", "largest"], pressures=["all", "drop_highest"])

    def variant(definition, bulk_p_n2, sizes, pressures):
        per = per_size if definition == defs[0] else _delta_z_table(gstars, definition, beta)
        use = tuple(sorted(per)) if sizes == "all" else largest
        f, c, _ = fit(per, bulk_p_n2, use, drop_highest=pressures == "drop_highest")
        if c.failed:
            c = CorrectionFit(NAN_ESTIMATE, NAN_ESTIMATE, NAN_ESTIMATE, c.chi2, c.dof, c.aicc, c.failed)
        return _AsymptoticVariant(f.x, c.A, c.B, c.w, _preference(f, c)[0])

    main = _AsymptoticVariant(x_stat, stats["A"], stats["B"], stats["w"], preferred)
    table = run_variants(variant, grid, {"x_free": "x_free", "A": "A", "B": "B", "w": "w"}, main=main)
    prefs = []
    for i, o in enumerate(grid):
        if table.reasons[i]:
            prefs.append("failed")
            continue
        prefs.append(main.preferred if i == 0 else variant(**o).preferred)
    x_tot = combine_errors(x_stat, np.asarray(table.values["x_free"])[1:])
    free = FreeFit(x_tot, a_free, free.chi2, free.dof, free.aicc, free.failed)
    if not corr.failed:
        corr = CorrectionFit(*(combine_errors(stats[k], np.asarray(table.values[k])[1:]) for k in ("A", "B", "w")),
                             corr.chi2, corr.dof, corr.aicc, corr.failed)
    weight = (1.0 / (1.0 + math.exp(-d_aicc / 2.0)) if math.isfinite(d_aicc) and abs(d_aicc) < 1400 else
              (float(d_aicc > 0) if math.isfinite(d_aicc) else float("nan")))
    pts = xr.Dataset({"delta_z": ("point", y), "delta_z_error": ("point", e)},
                     coords={"pressure": ("point", p), "size": ("point", ns.astype(int))})
    res = DeltaZAsymptotic(free, corr, preferred, d_aicc, weight, frac, pts, sizes, float(bulk_p_n2), definition,
                           CRITERION, table, tuple(prefs), int(n_bootstrap))
    logger.info("Delta z asymptotic over N = %s: x = %s, correction %s, preferred %s (Delta AICc %.3g)", sizes,
                free.x, corr.failed or f"B = {corr.B}, w = {corr.w}", preferred, d_aicc)
    return res


# --------------------------------------------------------------------------- sliding windows

def window_pressures(pressures, *, decades=1.0, start=1e-3, min_pressures=3):
    """The sliding windows ``[p_max 10^-decades, p_max]``, p_max moving down from ``start`` over the pressures.

    A window must lie inside the measured range (its lower end at or above the lowest pressure) and hold
    at least ``min_pressures`` pressures. Returns ``[(p_max, p_min, pressures in the window), ...]``,
    highest first.

    Examples
    --------
    >>> [(w[0], w[1], len(w[2])) for w in window_pressures([1e-3, 3e-4, 1e-4, 3e-5, 1e-5])]
    [(0.001, 0.0001, 3), (0.0003, 3e-05, 3), (0.0001, 1e-05, 3)]
    """
    p = np.sort(np.asarray(pressures, float))[::-1]
    out = []
    for p_max in p:
        if p_max > start * (1 + 1e-9):
            continue
        p_min = float(f"{p_max / 10.0**decades:.12g}")   # 3e-4 / 10 is 3e-5, not 2.9999999999999997e-05
        if p_min < p[-1] * (1 - 1e-9):
            break
        inside = p[(p >= p_min * (1 - 1e-9)) & (p <= p_max * (1 + 1e-9))]
        if inside.size >= min_pressures:
            out.append((float(p_max), float(p_min), tuple(float(v) for v in inside)))
    return out


def bulk_pressures(pressures, n_particles, bulk_p_n2=BULK_P_N2):
    """The pressures with p N^2 >= ``bulk_p_n2`` (Goodrich, Liu and Nagel's bulk), in the order given.

    Examples
    --------
    >>> bulk_pressures([1e-3, 1e-5, 1e-7], 1024)
    (0.001, 1e-05)
    """
    return tuple(float(p) for p in pressures if p * float(n_particles) ** 2 >= bulk_p_n2)


@dataclass(frozen=True)
class WindowExponents:
    """The exponents of one window ``[p_min, p_max]`` of one size.

    ``lambda_delta_z``, ``mu_delta_z``: the G* collapse in Delta z; ``lambda_sqrtp``, ``mu_sqrtp``: in
    (p/k)^(1/2); ``x_delta_z``: the slope of ln Delta z against ln p over the window. Each with bootstrap
    (statistical) and variant (systematic) errors; NaN with ``failed[name]`` the reason when a fit failed.
    ``bulk``: every pressure of the window has p N^2 >= the bulk cut.
    """

    n_particles: int
    p_max: float
    p_min: float
    pressures: tuple
    bulk: bool
    lambda_delta_z: Estimate
    mu_delta_z: Estimate
    lambda_sqrtp: Estimate
    mu_sqrtp: Estimate
    x_delta_z: Estimate
    failed: dict
    n_packings: int = 0


def _window_slope(sub, definitions, n_bootstrap, seed, beta):
    """The slope of ln <Delta z> against ln p over the window, bootstrap error, definitions as the systematic."""
    from pipeline.analysis.gstar import delta_z_scaling

    r = fit_with_systematics(functools.partial(delta_z_scaling, sub, beta=beta, min_points=3),
                             {"definition": list(definitions)}, {"exponent": "exponent"},
                             n_bootstrap=n_bootstrap, seed=seed)
    return r.exponent


def window_exponents(gstar, *, n_particles, decades=1.0, start=1e-3, bulk_p_n2=BULK_P_N2, omega_max=(0.3, 0.1, 0.03),
                     delta_z=("z-4", "z-z_iso"), n_bootstrap=100, seed=0, beta=1.0) -> list:
    r"""The exponents lambda and mu of the G* collapse (eq. Gstar's ansatz) in sliding one-decade windows of pressure.

    For each window of :func:`window_pressures` the collapse of
    :func:`~pipeline.analysis.gstar.collapse_exponents` is fitted on the window's pressures alone, with
    the distance Delta z (``delta_z[0]``; the other definitions are systematic variants) and (p/k)^(1/2),
    the fit windows ``omega_max`` (first: main) as the other variants
    (:func:`~pipeline.analysis.variants.fit_with_systematics`), and the bootstrap over packings for the
    statistical error. Where Delta z ~ p^x, lambda in Delta z = lambda in (p/k)^(1/2) / (2x).

    Returns
    -------
    list of WindowExponents
        Highest window first; a fit that fails leaves NaN and its reason in ``failed``.
    """
    p_all = np.asarray(gstar["pressure"].values, float)
    coarse = {"variant_options": {"n_bootstrap": 0, "xatol": 1e-3}}
    fields = {"mu": "mu", "lambda": "lambda_"}
    out = []
    n_k = int(gstar.sizes.get("packing", 0))
    for p_max, p_min, inside in window_pressures(p_all, decades=decades, start=start):
        idx = [int(np.flatnonzero(np.isclose(p_all, v, rtol=1e-9))[0]) for v in inside]
        sub = gstar.isel(pressure=idx)
        failed, est = {}, {}
        for name, distances in (("delta_z", list(delta_z)), ("sqrtp", ["sqrt_p"])):
            try:
                r = fit_with_systematics(functools.partial(collapse_exponents, sub, beta=beta),
                                         {"omega_max": list(omega_max), "distance": distances}, fields,
                                         n_bootstrap=n_bootstrap, seed=seed, **coarse)
                est[f"lambda_{name}"], est[f"mu_{name}"] = r.lambda_, r.mu
            except JamrheoError as exc:
                reason = f"{type(exc).__name__}: {exc}"
                failed[f"lambda_{name}"] = failed[f"mu_{name}"] = reason
                est[f"lambda_{name}"] = est[f"mu_{name}"] = NAN_ESTIMATE
        try:
            est["x_delta_z"] = _window_slope(sub, delta_z, n_bootstrap, seed, beta)
        except JamrheoError as exc:
            failed["x_delta_z"] = f"{type(exc).__name__}: {exc}"
            est["x_delta_z"] = NAN_ESTIMATE
        bulk = all(v * float(n_particles) ** 2 >= bulk_p_n2 for v in inside)
        out.append(WindowExponents(int(n_particles), p_max, p_min, tuple(inside), bulk, est["lambda_delta_z"],
                                   est["mu_delta_z"], est["lambda_sqrtp"], est["mu_sqrtp"], est["x_delta_z"],
                                   failed, n_k))
        logger.info("N = %d, window %.3g .. %.3g: lambda %s (Delta z), %s (sqrt p)%s", n_particles, p_min, p_max,
                    est["lambda_delta_z"], est["lambda_sqrtp"], f"; failed: {failed}" if failed else "")
    return out


# --------------------------------------------------------------------------- where D(s) ends

def slowest_mode_cutoff(dos, *, beta=1.0) -> xr.Dataset:
    """Per pressure, the bin of D(s) (eq. dos) holding the slowest mode, and whether the bins reach below it.

    ``dos`` is a merged ``dos.nc`` (``mode_count`` per pressure, ``packing_mode_count`` per packing
    when present). Returns a Dataset over pressure: ``s_slowest_lower``, ``s_slowest_upper`` (the edges of
    the lowest non-empty bin over all packings), ``s_floor`` (the lowest edge) and ``floor_below_slowest``
    (the lowest bin is empty: the bins reach below the slowest rate; if not, modes may lie below the floor).
    """
    d = select_beta(dos, beta) if "beta" in dos.dims else dos
    counts = d["mode_count"].transpose("pressure", "s").values
    lower, upper = d["s_lower"].values, d["s_upper"].values
    lo = np.full(counts.shape[0], np.nan)
    hi = np.full(counts.shape[0], np.nan)
    for a, row in enumerate(counts):
        nz = np.flatnonzero(np.nan_to_num(row) > 0)
        if nz.size:
            lo[a], hi[a] = lower[nz[0]], upper[nz[0]]
    floor_ok = np.nan_to_num(counts[:, 0]) == 0
    return xr.Dataset({"s_slowest_lower": ("pressure", lo), "s_slowest_upper": ("pressure", hi),
                       "floor_below_slowest": ("pressure", floor_ok)},
                      coords={"pressure": d["pressure"].values}, attrs={"s_floor": float(lower[0])})


# --------------------------------------------------------------------------- the plain answers

@dataclass(frozen=True)
class CriticalAnswer:
    """One plain answer: ``answer`` is "yes", "no" or "not decided", with the numbers in ``statement``.

    ``packings_needed``: packings per pressure at which the statistical error would decide (None when
    the systematic part alone is too large, or the answer is decided); ``needs`` says what else would.
    """

    key: str
    question: str
    answer: str
    value: Estimate
    target: float
    alternative: float
    basis: str
    statement: str
    packings_needed: int | None
    needs: str


def critical_answer(key, value: Estimate, *, question, basis, n_packings, target=None, alternative=None,
                    sigma=ANSWER_SIGMA, caveat="", needs="") -> CriticalAnswer:
    r"""Answer "does the exponent tend to ``target``?" from ``value`` at ``sigma`` standard errors.

    * "no": ``value`` lies more than ``sigma`` errors from the target;
    * "yes": within ``sigma`` errors of the target *and* more than ``sigma`` errors from the
      ``alternative`` (the effective exponent of the range measured before, :data:`ALTERNATIVES`): only
      an error small enough to tell the two apart decides;
    * otherwise "not decided", as is any answer with a ``caveat`` (e.g. the two forms of
      :func:`delta_z_asymptotic` pointing the other way), or without a value.

    When not decided, the power estimate: the error that decides is ``sigma_d = |target - alternative| /
    (2 sigma)`` (then no value can lie within ``sigma`` errors of both); the statistical error falls as
    1/sqrt(packings), so ``packings_needed = n (sigma_stat / sqrt(sigma_d^2 - sigma_syst^2))^2``, and
    none when the systematic part alone exceeds ``sigma_d``.

    Examples
    --------
    >>> ask = functools.partial(critical_answer, "x_to_half", question="x -> 1/2?", basis="", n_packings=30)
    >>> ask(Estimate(0.505, 0.004, 0.004, 0.0)).answer
    'yes'
    >>> a = ask(Estimate(0.52, 0.03, 0.03, 0.0))
    >>> a.answer, a.packings_needed
    ('not decided', 480)
    """
    target = TARGETS[key] if target is None else float(target)
    alternative = ALTERNATIVES[key] if alternative is None else float(alternative)
    sigma_d = abs(target - alternative) / (2 * sigma)
    v, e = value.value, value.error
    stat = value.error_statistical if math.isfinite(value.error_statistical) else e
    syst = value.error_systematic if math.isfinite(value.error_systematic) else 0.0
    if not (math.isfinite(v) and math.isfinite(e) and e > 0):
        return CriticalAnswer(key, question, "not decided", value, target, alternative, basis,
                              f"not decided: no value with an error ({basis})", None,
                              needs or "a bulk window (p N^2 >= the bulk cut) at the largest size")
    z_t, z_a = abs(v - target) / e, abs(v - alternative) / e
    nums = (f"{v:.4g} ± {e:.2g} (stat {stat:.2g}, syst {syst:.2g}; {basis}): {z_t:.1f} sigma from {target:g}, "
            f"{z_a:.1f} sigma from {alternative:g}")
    if z_t > sigma and not caveat:
        answer, text = "no", f"no at {sigma:g} sigma: {nums}"
    elif z_t <= sigma and z_a > sigma and not caveat:
        answer, text = "yes", f"yes at {sigma:g} sigma: {nums}"
    else:
        answer = "not decided"
        why = caveat or (f"the error does not tell {target:g} from {alternative:g} (an error of at most "
                         f"{sigma_d:.2g} would)")
        text = f"not decided: {why}; {nums}"
    packings = None
    extra = needs if answer == "not decided" else ""
    if answer == "not decided" and not caveat:
        if syst >= sigma_d:
            extra = (f"more packings cannot decide: the systematic spread alone ({syst:.2g}) exceeds {sigma_d:.2g}; "
                     + (needs or "lower pressures at larger N, where the variants agree"))
        elif math.isfinite(stat) and stat > 0:
            packings = int(math.ceil(n_packings * (stat / math.sqrt(sigma_d**2 - syst**2)) ** 2))
            extra = (f"about {packings} packings per pressure (now {n_packings}) would bring the error to "
                     f"{sigma_d:.2g}" + (f"; or {needs}" if needs else ""))
    return CriticalAnswer(key, question, answer, value, target, alternative, basis, text, packings, extra)
