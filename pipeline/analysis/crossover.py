"""The crossover from strong to weak tangential damping (sec. V, eq. dos, Fig. 7).

:func:`beta_crossover` analyses the beta sweep at one pressure: the collapse
of ``D / (beta tau0)`` against ``beta s tau0`` under strong damping, the
power laws of eta0 and eta_inf against beta in the strong and weak windows,
and the narrowing of the shear-thinning window of G' as beta falls.

Input: ``gstar.nc`` and ``modes.nc`` with several betas at one pressure
(:mod:`pipeline.datasets`); statistics conventions in :mod:`pipeline.analysis.stats`.

Units of a contact law other than the harmonic one (alpha != 2,
:mod:`pipeline.analysis.units`): the analysis is done in ``k_eff`` and
``tau_eff = tau0 k / k_eff``, with ``kbar = <k_eff / k>`` the ensemble mean of
the sweep pressure's packings (the same packings at every beta, so one kbar
for the whole sweep):

* ``beta = b_perp / b_par`` is a ratio of two linear dampers and ``Delta z`` a
  count: neither depends on the contact law, so the windows
  ``beta_min_factor Delta z^2 < beta`` and ``beta < weak_factor Delta z^2``
  (the crossover ``beta ~ (q*)^2 ~ Delta z^2`` of the dispersion relation
  eq. dispersion0, ``s tau_eff ~ (q^2 + c p/k_eff) / (q^2 + c' beta)``) stay as they are;
* viscosities are unchanged, ``eta / (k_eff tau_eff) = eta / (k tau0)`` (eta0,
  eta_inf, the no-sliding limit, their exponents in beta);
* D(s), eq. dos: ``D / (beta tau_eff)`` against ``beta s tau_eff``, with
  ``s tau_eff = s tau0 / kbar`` and ``D / tau_eff = (D / tau0) kbar``
  (:func:`pipeline.analysis.spectrum.dos_natural_units`); the slow-mode cut is
  ``s tau_eff < s_max``. At one pressure this moves every curve by the same
  amount, so it is the cut, not the collapse, that changes;
* the shear-thinning window of G': ``G' / k_eff`` per packing against
  ``omega tau_eff = omega tau0 / kbar`` (its ends ``omega_lower``,
  ``omega_upper`` in ``1 / tau_eff``; ``width_decades`` does not depend on the unit).

Harmonic datasets are not rescaled (kbar = 1): the same operations as before.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import numpy as np
import xarray as xr

from pipeline.analysis.collapse import Curve, houdayer_hartmann_terms, objective_value
from pipeline.analysis.selection import packing_delta_z, require_variables
from pipeline.analysis.spectrum import dos_bin_range, dos_natural_units
from pipeline.analysis.stats import (
    LN10,
    NAN_ESTIMATE,
    Estimate,
    as_generator,
    bootstrap_estimate,
    combine_errors,
    fit_power_law,
    local_log_slope,
    mean_sem,
    slope_window,
)
from pipeline.analysis.units import (
    CONTACT_STIFFNESS,
    common_contact_exponent,
    effective_stiffness,
    ensemble_stiffness,
)
from pipeline.datasets import density_of_states
from pipeline.errors import AnalysisError, CollapseError, JamrheoWarning

logger = logging.getLogger(__name__)

__all__ = ["BetaCrossover", "beta_crossover"]


@dataclass(frozen=True)
class BetaCrossover:
    """The beta sweep of sec. V at one pressure (Fig. 7).

    ``strong_window`` is the beta range of the strong-damping fits,
    ``beta_min_factor Delta z^2 < beta <= beta_max`` (the paper's
    ``Delta z^2 << beta``; above beta ~ 1 eta_inf saturates, see
    ``eta_inf_limit``), ``weak_window`` that of the weak-damping fits
    ``0 < beta < weak_factor Delta z^2``. The exponents have a bootstrap error
    over packings and a systematic one from refitting without the lowest,
    and without the highest, beta of the window (two-point slopes allowed).
    ``local_slopes`` holds ``d ln eta / d ln beta`` of the ensemble means
    (centred differences in ln beta over beta > 0) for eta0 and eta_inf.
    ``eta_inf_limit`` is the ensemble mean (standard error) of the exact
    beta -> infinity limit (:func:`pipeline.response.no_sliding_viscosity`) when the packings
    were given, ``saturation`` the ratio of eta_inf at the largest beta to it.
    ``thinning`` holds, per beta, the shear-thinning window: the longest
    frequency interval where the local slope d ln G' / d ln omega of the
    ensemble-mean G' lies in ``slope_band`` (ends interpolated),
    ``omega_lower``, ``omega_upper`` and ``width_decades = log10(upper/lower)``
    (0 when the slope never enters the band); for a contact law other than the
    harmonic one in ``G' / k_eff`` and ``omega tau_eff`` (module docstring).
    ``contact_stiffness`` is the ensemble-mean k_eff / k of the sweep's
    packings (1: harmonic), so ``tau_eff = tau0 / contact_stiffness`` and
    ``p / k_eff = pressure / contact_stiffness``; ``dos`` keeps the bins of
    the data (``s tau0``) and then carries it as its ``contact_stiffness``
    coordinate (:func:`pipeline.analysis.spectrum.dos_natural_units`).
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
    local_slopes: xr.Dataset | None = None
    eta_inf_limit: Estimate = NAN_ESTIMATE
    saturation: float = float("nan")
    window_betas: tuple = ()
    contact_stiffness: float = 1.0


def _viscosity_means(v, idx):
    """Per beta: ensemble mean and standard error of v (beta, packing) over the packings idx."""
    st = [mean_sem(v[i], idx) for i in range(v.shape[0])]
    return np.array([x[0] for x in st]), np.array([x[1] for x in st])


def _window_exponent(betas, mean, err, mask, min_points):
    return fit_power_law(betas[mask], mean[mask], err[mask], min_points=min_points).exponent.value


def beta_crossover(gstar: xr.Dataset, modes: xr.Dataset | None, delta_z=None, *, beta_min_factor=1.0,
                   beta_max=np.inf, weak_factor=0.1, s_max=0.1, n_bins=40, s_range=None, min_count=5,
                   slope_band=(0.3, 0.7), max_quality=10.0, min_points=3, n_bootstrap=100, seed=0,
                   no_sliding=None, strong_factor=None) -> BetaCrossover:
    """The crossover from strong to weak tangential damping (sec. V, eq. dos, Fig. 7).

    Parameters
    ----------
    modes : Dataset or None
        ``modes.nc`` with the sweep's eigenrates (the D(s) collapse), or
        ``dos.nc`` (already binned per beta; same bins for every beta), or
        None (no D(s) collapse: its quality is NaN).
    delta_z : float, optional
        Among the pressures carrying the beta sweep (those with eta0 at the
        largest number of betas), analyse the one whose ensemble-mean Delta z
        is closest to this (paper: 0.063); default the smallest Delta z.
    beta_min_factor, beta_max, weak_factor : float
        Fit windows: strong damping ``beta_min_factor Delta z^2 < beta <= beta_max``,
        weak damping ``0 < beta < weak_factor Delta z^2``. ``strong_factor``
        is the former name of ``beta_min_factor``.
    s_max : float
        Slow modes used in the D(s) collapse: ``s tau0 < s_max`` (paper 0.1);
        ``s tau_eff < s_max`` for a contact law other than the harmonic one.
    n_bootstrap, seed : int
        Bootstrap over packings of the viscosity exponents.
    no_sliding : array_like, optional
        Per packing of the sweep, the exact beta -> infinity limit of eta_inf
        (:func:`pipeline.response.no_sliding_viscosity`).

    Notes
    -----
    * D(s) per beta: :func:`pipeline.datasets.density_of_states` of this
      pressure's eigenrates (common log bins).
    * Collapse of ``D / (beta tau0)`` against ``beta s tau0`` for the betas
      above ``Delta z^2`` (the paper's inset: beta > Delta z^2) and bins with
      ``s <= s_max`` and ``min_count`` modes (eq. dos): no free parameter, its
      Houdayer-Hartmann S is returned and :class:`CollapseError` raised above
      ``max_quality``.
    * ``eta0(beta)``, ``eta_inf(beta)``: ensemble means (standard errors) of
      ``gstar.nc``'s ``eta0``/``eta_inf``, power laws fitted by
      :func:`~pipeline.analysis.stats.fit_power_law` in each window (paper: exponents 1 and 1/2 under
      strong damping, 0 under weak damping). A window with fewer than
      ``min_points`` betas gives a NaN estimate for the weak window and raises
      :class:`AnalysisError` for the strong one.
    * alpha != 2: D(s) and G' in the natural units k_eff, tau_eff (module
      docstring); the viscosities and the beta windows need no rescaling.

    Raises
    ------
    AnalysisError
        No beta sweep, too few betas in the strong window or D(s) curves,
        alpha != 2 without the per-packing ``contact_stiffness`` (k_eff), or
        gstar and modes of different contact laws.
    """
    if strong_factor is not None:
        beta_min_factor = strong_factor
    require_variables(gstar, ("storage_modulus", "eta0", "eta_inf"), "beta_crossover")
    common_contact_exponent(gstar=gstar, modes=modes)
    packing_delta_z(gstar)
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
    # k_eff / k of the sweep's packings (None: harmonic, nothing is rescaled)
    k_eff = effective_stiffness(gstar.transpose("pressure", "packing", ...))
    kbar = None if k_eff is None else float(ensemble_stiffness(gstar.transpose("pressure", "packing", ...))[a])
    if kbar is not None and not np.isfinite(kbar):
        raise AnalysisError(f"beta_crossover: no packing at p/k = {pressure:g} has a finite {CONTACT_STIFFNESS}")
    betas = g["beta"].values.astype(float)
    lo_strong, lo_weak = beta_min_factor * dz**2, weak_factor * dz**2
    strong = (betas > lo_strong) & (betas <= beta_max)
    weak = (betas > 0) & (betas < lo_weak)
    dos, quality, used = _beta_dos(modes, pressure, betas, dz, s_max, n_bins, s_range, min_count, max_quality)

    # viscosities: ensemble means, exponents with bootstrap and window-end variants
    values = {name: g[name].transpose("beta", "packing").values.astype(float) for name in ("eta0", "eta_inf")}
    # the packings of the sweep: those with viscosities at the most betas
    count = (np.isfinite(values["eta0"]) & np.isfinite(values["eta_inf"])).sum(axis=0)
    packs = np.flatnonzero(count == count.max())
    visc = {}
    for name, v in values.items():
        visc[name], visc[name + "_error"] = _viscosity_means(v, packs)
    rng = as_generator(seed)
    picks = [rng.choice(packs, size=packs.size, replace=True) for _ in range(n_bootstrap if packs.size > 1 else 0)]
    window_idx = np.flatnonzero(strong)

    def exponent(name, mask, required):
        try:
            main = fit_power_law(betas[mask], visc[name][mask], visc[name + "_error"][mask], min_points=min_points)
        except AnalysisError as exc:
            if required:
                raise AnalysisError(f"beta_crossover: {name}(beta) in the strong-damping window "
                                    f"{lo_strong:.3g} < beta <= {beta_max:g}: {exc}") from exc
            return NAN_ESTIMATE
        reps = []
        for pick in picks:
            m, e = _viscosity_means(values[name], pick)
            try:
                reps.append(_window_exponent(betas, m, e, mask, min_points))
            except AnalysisError:
                continue
        stat = bootstrap_estimate(main.exponent.value, reps) if len(reps) > 1 else main.exponent
        idx = np.flatnonzero(mask)
        variants = []
        for drop in (idx[:1], idx[-1:]):
            sub = mask.copy()
            sub[drop] = False
            if sub.sum() >= 2:
                variants.append(_window_exponent(betas, visc[name], visc[name + "_error"], sub, 2))
        return combine_errors(stat, variants)

    positive = betas > 0
    slopes = {}
    for name in ("eta0", "eta_inf"):
        ls = np.full(betas.size, np.nan)
        if positive.sum() >= 2:
            ls[positive] = local_log_slope(visc[name][positive], betas[positive])
        slopes[name] = ("beta", ls, {"units": "1", "long_name": f"d ln {name} / d ln beta"})
    limit, saturation = NAN_ESTIMATE, float("nan")
    if no_sliding is not None:
        lim = np.asarray(no_sliding, float)
        lim = lim[np.isfinite(lim)]
        if lim.size:
            mean, sem = mean_sem(lim[:, None], np.arange(lim.size))
            limit = Estimate(float(mean[0]), float(sem[0]))
            top = int(np.argmax(np.where(positive & np.isfinite(visc["eta_inf"]), betas, -np.inf)))
            saturation = float(visc["eta_inf"][top] / limit.value)

    # shear-thinning window
    omega = g["omega"].values.astype(float)
    gp = g["storage_modulus"].transpose("beta", "packing", "omega").values.astype(float)
    if kbar is not None:   # G' / k_eff of each packing against omega tau_eff (module docstring)
        gp = gp / k_eff[a][None, :, None]
        omega = omega / kbar
    th = np.array([slope_window(omega, np.nanmean(gp[i], axis=0) if np.isfinite(gp[i]).any()
                                    else np.full(omega.size, np.nan), slope_band) for i in range(betas.size)])
    cb = {"beta": betas}
    return BetaCrossover(
        pressure=pressure, delta_z=dz, dos=dos, collapse_quality=quality, collapse_betas=tuple(used),
        viscosities=xr.Dataset({k: ("beta", v) for k, v in visc.items()}, coords=cb),
        eta0_exponent=exponent("eta0", strong, True), eta_inf_exponent=exponent("eta_inf", strong, True),
        eta0_weak_exponent=exponent("eta0", weak, False), eta_inf_weak_exponent=exponent("eta_inf", weak, False),
        strong_window=(lo_strong, float(beta_max)), weak_window=(0.0, lo_weak),
        thinning=xr.Dataset({"omega_lower": ("beta", th[:, 0]), "omega_upper": ("beta", th[:, 1]),
                             "width_decades": ("beta", th[:, 2])}, coords=cb,
                            attrs={"omega_units": "1/tau0" if kbar is None else "1/tau_eff"}),
        slope_band=tuple(slope_band), local_slopes=xr.Dataset(slopes, coords=cb), eta_inf_limit=limit,
        saturation=saturation, window_betas=tuple(float(b) for b in betas[window_idx]),
        contact_stiffness=1.0 if kbar is None else kbar)


def _sweep_stiffness(ds):
    """Ensemble-mean k_eff / k of one pressure's ``modes.nc`` (per packing) or ``dos.nc`` (its mean); None: harmonic."""
    k_eff = effective_stiffness(ds)
    if k_eff is None:
        return None
    if not np.isfinite(k_eff).any():
        raise AnalysisError(f"beta_crossover: the D(s) of the sweep pressure has no finite {CONTACT_STIFFNESS}")
    return float(np.nanmean(k_eff))


def _beta_dos(modes, pressure, betas, dz, s_max, n_bins, s_range, min_count, max_quality):
    """D(s) per beta at ``pressure`` and the collapse of D/beta against beta s for beta > Delta z^2 (eq. dos).

    For a contact law other than the harmonic one, D / (beta tau_eff) against
    beta s tau_eff for s tau_eff <= s_max (module docstring); the returned D(s)
    keeps its bins in s tau0 and has the coordinate ``contact_stiffness(beta)``,
    the one kbar of the sweep's packings.
    """
    if modes is None:
        return None, float("nan"), ()
    if "eigenrate" in modes.variables:
        m = modes.sel(pressure=pressure, method="nearest")
        kbar = _sweep_stiffness(m)
        s = m["eigenrate"].transpose("beta", "packing", "mode").values.astype(float)
        s = np.where(np.isfinite(s) & (s > 0), s, np.nan)
        s_lo, s_hi, nb = dos_bin_range(s, n_bins, s_range)
        rates = xr.DataArray(s[None].transpose(0, 2, 1, 3), dims=("pressure", "packing", "beta", "mode"),
                             coords={"pressure": [pressure], "beta": m["beta"].values})
        with warnings.catch_warnings():   # rates outside s_range count in the normalisation, unbinned
            warnings.filterwarnings("ignore", message=r".* lie outside the DOS range", category=JamrheoWarning)
            dos = density_of_states(rates, nb, s_lo, s_hi).isel(pressure=0, drop=True)
    else:
        require_variables(modes, ("dos", "mode_count"), "beta_crossover's D(s) of a dos.nc dataset")
        dos = modes.sel(pressure=pressure, method="nearest")
        kbar = _sweep_stiffness(dos)
        dos = dos.drop_vars([c for c in ("pressure", "delta_z") if c in dos.coords])
    curves, used = [], []
    dos_betas = dos["beta"].values.astype(float)
    if kbar is not None:   # the same packings at every beta: one k_eff / k for the sweep
        dos = dos.assign_coords({CONTACT_STIFFNESS: ("beta", np.full(dos_betas.size, kbar))})
        s_nat, D_nat = dos_natural_units(dos)
    for b in np.flatnonzero((dos_betas > dz**2) & np.isin(dos_betas, betas)):
        beta = float(dos_betas[b])
        D, cnt, sc = dos["dos"].values[b], dos["mode_count"].values[b], dos["s"].values
        if kbar is not None:   # D / tau_eff against s tau_eff
            D, sc = D_nat[b], s_nat[b]
        ok = (cnt >= min_count) & (sc <= s_max) & (D > 0)
        if ok.sum() >= 2:
            curves.append(Curve.clean(np.log10(beta * sc[ok]), np.log10(D[ok] / beta),
                                      1.0 / (np.sqrt(cnt[ok]) * LN10)))
            used.append(beta)
    if len(curves) < 2:
        unit = "" if kbar is None else " tau_eff"
        raise AnalysisError(f"beta_crossover: the D(s) collapse needs two betas > Delta z^2 = {dz**2:.3g} with "
                            f"slow modes (s{unit} <= {s_max:g}); got {len(curves)}")
    quality = objective_value(houdayer_hartmann_terms(curves), 0.0)
    if quality > max_quality:
        raise CollapseError(f"D/beta against beta s does not collapse at Delta z = {dz:.3g}: "
                            f"Houdayer-Hartmann S = {quality:.3g} > {max_quality:g}")
    return dos, quality, used
