r"""Does eta_n depend on s_n? A power law eta_n ~ s_n^kappa in the critical range, and what it does to G''.

The paper assumes (text after eq. J) that the mode viscosities eta_n are
random and independent of the eigenrates s_n. A small rank correlation
(:func:`pipeline.analysis.spectrum.mode_viscosity_statistics`) does not rule
out a weak power law ``eta_n ~ s_n^kappa``, and such a law shifts the loss
exponent: with ``D(s) ~ s^-Delta'`` and ``eta_n ~ s^kappa``, eq. J gives
``G* ~ omega^(Delta' + kappa)`` in the critical regime, so ``Delta = Delta'``
holds only for kappa = 0.

* :func:`viscosity_rate_exponent` fits kappa to the binned median of eta_n
  against s_n over ``s* < s < s_max`` (``s* = <G0>/<eta0> = 1/tau*`` of each
  pressure, from ``gstar.nc``), per pressure and pooled (a common slope with
  one intercept per pressure, so that a pressure dependence of the typical
  eta_n does not pass for an s dependence); bootstrap over packings.
* :func:`median_viscosity_loss_slope` recomputes G'' from the modes (eq. J)
  at the pressure closest to jamming with every eta_n replaced by its
  packing's median, and fits the local slope of G'' over the same window as
  :func:`pipeline.analysis.gstar.critical_loss_slope`, with and without the
  replacement.

Units of a contact law other than the harmonic one (alpha != 2,
:mod:`pipeline.analysis.units`): the analysis is done in ``k_eff`` and
``tau_eff = tau0 k / k_eff``, ``kbar = <k_eff / k>`` the ensemble mean of each
pressure's packings:

* ``eta_n`` is a viscosity (``G_n = eta_n s_n`` is the modulus of mode n in
  eq. J), so ``eta_n / (k_eff tau_eff) = eta_n / (k tau0)``: unchanged;
* rates: ``s tau_eff = s tau0 / kbar``; the critical regime ends at
  ``s tau_eff ~ s_max`` (the band of single-contact rates lies at
  ``s tau_eff ~ 1``), so the window of kappa is
  ``s_min_factor s* < s < s_max / tau_eff``;
* ``s* = 1 / tau*``: ``s* tau_eff = <G0 / k_eff> / <eta0 / (k tau0)>`` (G0 /
  k_eff per packing, as :func:`pipeline.analysis.gstar.quasistatic_scaling`
  takes it);
* G'' from the modes: ``G'' / k_eff`` per packing against ``omega tau_eff =
  omega tau0 / kbar``, over ``(tau*/tau_eff)^-b <= omega tau_eff <= (tau*/tau_eff)^-a``
  with ``tau* / tau_eff = <eta0> / <G0 / k_eff>``.

kappa and the slopes of G'' are logarithmic slopes, which a change of unit
does not alter: what the units change is where the windows lie. The results
that echo the data (the binned medians, ``s_star``, the G'' window and tau*)
stay in the units of the data, ``s tau0`` and ``omega tau0``, so that they can
be drawn over it; ``contact_stiffness`` (kbar) converts them. Harmonic
datasets are not rescaled: the same operations as before.

No BLAS call: the fits are closed-form sums, so they are bit-reproducible.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from pipeline.analysis.relaxation import complex_modulus_from_modes
from pipeline.analysis.selection import require_variables, select_beta
from pipeline.analysis.stats import Estimate, as_generator, bootstrap_estimate, fit_power_law, mean_sem
from pipeline.analysis.units import (
    CONTACT_STIFFNESS,
    common_contact_exponent,
    effective_stiffness,
    ensemble_stiffness,
)
from pipeline.analysis.variants import VariantTable
from pipeline.errors import AnalysisError

logger = logging.getLogger(__name__)

__all__ = ["ViscosityRateExponent", "viscosity_rate_exponent", "MedianViscosityLossSlope",
           "median_viscosity_loss_slope", "binned_medians", "pooled_slope"]


def binned_medians(s, eta, edges, min_count):
    """Log10 bin centres and log10 medians of ``eta`` in the bins ``edges`` of ``s`` (bins with >= min_count modes).

    Examples
    --------
    >>> s = np.logspace(-3, -1, 200); x, y = binned_medians(s, s ** 0.3, np.logspace(-3, -1, 5), 10)
    >>> np.allclose(np.diff(y) / np.diff(x), 0.3, atol=0.02)
    True
    """
    which = np.searchsorted(edges, s, side="right") - 1
    xs, ys = [], []
    for b in range(edges.size - 1):
        sel = which == b
        if np.count_nonzero(sel) >= min_count:
            xs.append(0.5 * (math.log10(edges[b]) + math.log10(edges[b + 1])))
            ys.append(math.log10(float(np.median(eta[sel]))))
    return np.array(xs), np.array(ys)


def pooled_slope(groups):
    """The common slope of ``[(x, y), ...]`` with one intercept per group (within-group least squares).

    NaN when fewer than two points in all groups vary.

    Examples
    --------
    >>> x = np.arange(4.0)
    >>> round(pooled_slope([(x, 2 * x + 1), (x, 2 * x - 5)]), 12)
    2.0
    """
    num = den = 0.0
    for x, y in groups:
        if x.size < 2:
            continue
        dx, dy = x - x.mean(), y - y.mean()
        num += float(np.sum(dx * dy))
        den += float(np.sum(dx * dx))
    return num / den if den > 0 else float("nan")


def _slope(x, y):
    return pooled_slope([(x, y)]) if x.size >= 3 else float("nan")


@dataclass(frozen=True)
class ViscosityRateExponent:
    """kappa of ``median eta_n ~ s_n^kappa`` over ``s* < s < s_max`` (:func:`viscosity_rate_exponent`).

    ``kappa`` is pooled over the pressures (bootstrap error; with its
    systematic part when run through :func:`pipeline.analysis.variants.fit_with_systematics`);
    ``per_pressure`` a Dataset over pressure with ``kappa``, ``kappa_error``,
    ``s_star`` and ``n_modes``; ``medians`` the binned medians (pressure,
    bin) for the figure. ``s_star`` and the medians' ``log10_s`` are in the
    units of the data, ``s tau0``; for a contact law other than the harmonic
    one ``per_pressure`` also holds ``contact_stiffness`` (kbar), the window
    was ``s_min_factor s* < s tau0 < s_max kbar`` (``s tau_eff < s_max``) and
    ``s* tau_eff = s_star / kbar`` (module docstring).
    """

    kappa: Estimate
    per_pressure: xr.Dataset
    medians: xr.Dataset
    s_max: float
    s_min_factor: float
    bins_per_decade: int
    variants: VariantTable | None = field(default=None, repr=False)


def _inputs(modes, gstar, beta):
    require_variables(modes, ("eigenrate", "mode_viscosity"), "viscosity_rate_exponent")
    require_variables(gstar, ("G0", "eta0"), "viscosity_rate_exponent")
    common_contact_exponent(modes=modes, gstar=gstar)
    m = select_beta(modes, beta).transpose("pressure", "packing", "mode")
    g = select_beta(gstar, beta).sel(pressure=m["pressure"].values)   # the modes' pressure order
    s = m["eigenrate"].values.astype(float)
    eta = m["mode_viscosity"].values.astype(float)
    g0, eta0 = (g[v].transpose("pressure", "packing").values.astype(float) for v in ("G0", "eta0"))
    kbar = ensemble_stiffness(m)
    if kbar is not None:   # s* tau_eff = <G0 / k_eff> / <eta0>, then in s tau0 with the modes' kbar
        g0 = g0 / effective_stiffness(g.transpose("pressure", "packing", ...))
    with np.errstate(invalid="ignore", divide="ignore"):
        s_star = np.nanmean(g0, axis=1) / np.nanmean(eta0, axis=1)
    if kbar is not None:
        s_star = s_star * kbar
    return m, s, eta, s_star, kbar


def viscosity_rate_exponent(modes: xr.Dataset, gstar: xr.Dataset, *, beta=1.0, s_max=0.1, s_min_factor=1.0,
                            bins_per_decade=4, min_count=20, n_bootstrap=100, seed=0) -> ViscosityRateExponent:
    """Fit kappa of ``median(eta_n) ~ s_n^kappa`` for ``s_min_factor s* < s < s_max`` (module docstring).

    Parameters
    ----------
    modes, gstar : Dataset
        ``modes.nc`` (eigenrate, mode_viscosity) and ``gstar.nc`` (G0 and eta0 for s*).
    s_max : float
        Upper end of the window (the critical regime ends near s tau0 ~ 0.1;
        ``s tau_eff`` for a contact law other than the harmonic one).
    s_min_factor : float
        The window starts at this multiple of s* = 1/tau* (the crossover).
    bins_per_decade : int
        Logarithmic bins of s; the median eta_n of each bin with at least
        ``min_count`` modes (all packings of the pressure pooled) is one point.
    n_bootstrap, seed
        Packings resampled with replacement within each pressure.

    Raises
    ------
    AnalysisError
        No pressure with three bins in its window; alpha != 2 without the
        per-packing ``contact_stiffness`` (k_eff) in both datasets, or the two
        of different contact laws.
    """
    m, s, eta, s_star, kbar = _inputs(modes, gstar, beta)
    ok = np.isfinite(s) & np.isfinite(eta) & (s > 0) & (eta > 0)
    pressures = m["pressure"].values.astype(float)

    def window_of(a):
        lo = s_min_factor * s_star[a]
        if kbar is not None:   # s tau_eff < s_max; the bins stay in s tau0 (module docstring)
            hi = s_max * kbar[a]
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                return None
            n_dec = math.log10(s_max / (lo / kbar[a]))
            return np.logspace(math.log10(lo), math.log10(hi), max(2, int(math.ceil(n_dec * bins_per_decade))) + 1)
        if not (np.isfinite(lo) and lo < s_max):
            return None
        n_dec = math.log10(s_max / lo)
        return np.logspace(math.log10(lo), math.log10(s_max), max(2, int(math.ceil(n_dec * bins_per_decade))) + 1)

    edges = [window_of(a) for a in range(s.shape[0])]

    def fit(packs):
        groups, kappas = [], np.full(s.shape[0], np.nan)
        for a in range(s.shape[0]):
            if edges[a] is None or packs[a].size == 0:
                groups.append((np.zeros(0), np.zeros(0)))
                continue
            sel = ok[a][packs[a]]
            sa, ea = s[a][packs[a]][sel], eta[a][packs[a]][sel]
            inside = (sa > edges[a][0]) & (sa < edges[a][-1])
            x, y = binned_medians(sa[inside], ea[inside], edges[a], min_count)
            groups.append((x, y))
            kappas[a] = _slope(x, y)
        usable = [g for g in groups if g[0].size >= 3]
        return (pooled_slope(usable) if usable else float("nan")), kappas, groups

    valid = ok.any(axis=2)
    all_packs = [np.flatnonzero(v) for v in valid]
    kappa, kappas, groups = fit(all_packs)
    if not np.isfinite(kappa):
        raise AnalysisError(f"viscosity_rate_exponent: no pressure has three bins of >= {min_count} modes in "
                            f"{s_min_factor:g} s* < s{'' if kbar is None else ' tau_eff'} < {s_max:g}")
    rng = as_generator(seed)
    reps, reps_p = [], []
    for _ in range(n_bootstrap):
        packs = [rng.choice(p, size=p.size, replace=True) if p.size else p for p in all_packs]
        k, kp, _ = fit(packs)
        reps.append(k)
        reps_p.append(kp)
    reps_p = np.array(reps_p).reshape(-1, s.shape[0])
    with np.errstate(invalid="ignore"):
        kp_err = np.array([bootstrap_estimate(0.0, reps_p[:, a]).error if reps_p.size else np.nan
                           for a in range(s.shape[0])])
    n_modes = np.array([int(np.sum(ok[a] & (s[a] > edges[a][0]) & (s[a] < edges[a][-1]))) if edges[a] is not None
                        else 0 for a in range(s.shape[0])])
    per = xr.Dataset({"kappa": ("pressure", kappas), "kappa_error": ("pressure", kp_err),
                      "s_star": ("pressure", s_star), "n_modes": ("pressure", n_modes)},
                     coords={"pressure": pressures})
    if kbar is not None:
        per[CONTACT_STIFFNESS] = ("pressure", kbar, {"long_name": "ensemble mean k_eff / k (s tau_eff = s tau0 / it)"})
    width = max((g[0].size for g in groups), default=0)
    lx, ly = np.full((s.shape[0], width), np.nan), np.full((s.shape[0], width), np.nan)
    for a, (x, y) in enumerate(groups):
        lx[a, :x.size], ly[a, :y.size] = x, y
    medians = xr.Dataset({"log10_s": (("pressure", "bin"), lx), "log10_median_eta": (("pressure", "bin"), ly)},
                         coords={"pressure": pressures})
    est = bootstrap_estimate(kappa, reps) if n_bootstrap else Estimate(kappa, float("nan"))
    logger.info("eta_n ~ s_n^kappa over %g s* < s %s < %g: kappa = %s", s_min_factor,
                "tau0" if kbar is None else "tau_eff", s_max, est)
    return ViscosityRateExponent(est, per, medians, float(s_max), float(s_min_factor), int(bins_per_decade))


@dataclass(frozen=True)
class MedianViscosityLossSlope:
    """The local slope of G'' from the modes, with eta_n as measured and replaced by its packing's median.

    ``slope`` and ``slope_median_eta`` over ``tau*^-b <= omega tau0 <= tau*^-a``
    (``window``) at ``pressure``; their difference is what the s dependence of
    eta_n contributes to Delta. For a contact law other than the harmonic one
    the window is ``(tau*/tau_eff)^-b <= omega tau_eff <= (tau*/tau_eff)^-a``
    and the slopes those of G'' / k_eff (module docstring); ``window`` and
    ``tau_star`` stay in omega tau0 and tau0, ``contact_stiffness`` is kbar at
    ``pressure`` (1: harmonic), ``tau_eff = tau0 / contact_stiffness``.
    """

    slope: Estimate
    slope_median_eta: Estimate
    difference: Estimate
    pressure: float
    tau_star: float
    window: tuple
    contact_stiffness: float = 1.0


def median_viscosity_loss_slope(modes: xr.Dataset, gstar: xr.Dataset, *, beta=1.0, fractions=(0.25, 0.75),
                                n_omega=40, n_bootstrap=100, seed=0) -> MedianViscosityLossSlope:
    """G'' from the modes (eq. J) with and without eta_n -> median per packing, and its local slope.

    At the pressure with the smallest mean Delta z, ``tau* = <eta0>/<G0>``
    from ``gstar.nc``; G''(omega) of each packing from its modes
    (:func:`pipeline.analysis.relaxation.complex_modulus_from_modes`, the
    dataset's cell volume), ensemble mean over packings, fitted by a power
    law over ``tau*^-fractions[1] <= omega tau0 <= tau*^-fractions[0]``.
    Errors: bootstrap over packings, the difference from the same resamples.
    For a contact law other than the harmonic one, tau*, the window and G''
    are in tau_eff and k_eff (module docstring).

    Raises
    ------
    AnalysisError
        tau* <= 100 tau0 (tau_eff): no critical regime; fewer than two packings
        with modes; alpha != 2 without the per-packing ``contact_stiffness``;
        modes and gstar of different contact laws.
    """
    require_variables(modes, ("eigenrate", "mode_viscosity"), "median_viscosity_loss_slope")
    common_contact_exponent(modes=modes, gstar=gstar)
    m = select_beta(modes, beta).transpose("pressure", "packing", "mode")
    g = select_beta(gstar, beta)
    dz = m["delta_z"].transpose("pressure", "packing").values.astype(float)
    a = int(np.nanargmin(np.nanmean(dz, axis=1)))
    p = float(m["pressure"].values[a])
    ga = g.sel(pressure=p)
    k_modes = effective_stiffness(m)
    if k_modes is None:
        tau = float(np.nanmean(ga["eta0"].values) / np.nanmean(ga["G0"].values))
        kbar, unit = 1.0, "tau0"
    else:   # tau* / tau_eff = <eta0> / <G0 / k_eff>; omega tau0 = kbar omega tau_eff
        tau = float(np.nanmean(ga["eta0"].values) / np.nanmean(ga["G0"].values / effective_stiffness(ga)))
        kbar, unit = float(np.nanmean(k_modes[a])), "tau_eff"
    if not (np.isfinite(tau) and tau > 100.0):
        raise AnalysisError(f"median_viscosity_loss_slope: tau* = {tau:.3g} {unit} leaves no critical regime")
    lo, hi = kbar * tau ** -fractions[1], kbar * tau ** -fractions[0]   # kbar = 1 exactly: harmonic unchanged
    w = np.logspace(math.log10(lo), math.log10(hi), n_omega)
    volume = m["volume"].transpose("pressure", "packing").values[a] if "volume" in m.coords else None
    s, eta = m["eigenrate"].values[a].astype(float), m["mode_viscosity"].values[a].astype(float)
    rows, rows_med = [], []
    for k in range(s.shape[0]):
        ok = np.isfinite(s[k]) & np.isfinite(eta[k]) & (s[k] > 0) & (eta[k] > 0)
        if ok.sum() < 3 or (k_modes is not None and not np.isfinite(k_modes[a, k])):
            continue
        vol = float(volume[k]) if volume is not None else 1.0
        loss = complex_modulus_from_modes(s[k][ok], eta[k][ok], w, volume=vol).imag
        loss_med = complex_modulus_from_modes(s[k][ok], np.full(ok.sum(), np.median(eta[k][ok])), w,
                                              volume=vol).imag
        if k_modes is not None:   # G'' / k_eff of this packing
            loss, loss_med = loss / k_modes[a, k], loss_med / k_modes[a, k]
        rows.append(loss)
        rows_med.append(loss_med)
    if len(rows) < 2:
        raise AnalysisError("median_viscosity_loss_slope: fewer than two packings with modes at the lowest pressure")
    rows, rows_med = np.array(rows), np.array(rows_med)
    everyone = np.arange(rows.shape[0])

    def slopes(pick):
        out = []
        for r in (rows, rows_med):
            mean, sem = mean_sem(r, pick)
            out.append(fit_power_law(w, mean, sem).exponent.value)
        return out

    main = slopes(everyone)
    rng = as_generator(seed)
    reps = np.array([slopes(rng.choice(everyone, size=everyone.size, replace=True)) for _ in range(n_bootstrap)])
    reps = reps.reshape(-1, 2)
    return MedianViscosityLossSlope(bootstrap_estimate(main[0], reps[:, 0]), bootstrap_estimate(main[1], reps[:, 1]),
                                    bootstrap_estimate(main[0] - main[1], reps[:, 0] - reps[:, 1]), p, tau / kbar,
                                    (float(lo), float(hi)), kbar)
