"""The crossover from strong to weak tangential damping (sec. V, eq. dos, Fig. 7).

:func:`beta_crossover` analyses the beta sweep at one pressure: the collapse
of ``D / (beta tau0)`` against ``beta s tau0`` under strong damping, the
power laws of eta0 and eta_inf against beta in the strong and weak windows,
and the narrowing of the shear-thinning window of G' as beta falls.

Input: ``gstar.nc`` and ``modes.nc`` with several betas at one pressure
(:mod:`pipeline.datasets`); statistics conventions in :mod:`pipeline.analysis.stats`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import xarray as xr

from pipeline.analysis.collapse import Curve, houdayer_hartmann_terms, objective_value
from pipeline.analysis.selection import packing_delta_z, require_variables
from pipeline.analysis.spectrum import dos_bin_range
from pipeline.analysis.stats import (
    LN10,
    NAN_ESTIMATE,
    Estimate,
    fit_power_law,
    mean_sem,
    resample_packings,
    slope_window,
)
from pipeline.datasets import density_of_states
from pipeline.errors import AnalysisError, CollapseError

logger = logging.getLogger(__name__)

__all__ = ["BetaCrossover", "beta_crossover"]


@dataclass(frozen=True)
class BetaCrossover:
    """The beta sweep of sec. V at one pressure (Fig. 7).

    ``strong_window`` / ``weak_window`` are the beta ranges of the fits
    (``beta > strong_factor Delta z^2``, ``0 < beta < weak_factor Delta z^2``);
    ``thinning`` holds, per beta, the shear-thinning window: the longest
    frequency interval where the local slope d ln G' / d ln omega of the
    ensemble-mean G' lies in ``slope_band`` (ends interpolated),
    ``omega_lower``, ``omega_upper`` and ``width_decades = log10(upper/lower)``
    (0 when the slope never enters the band).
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


def beta_crossover(gstar: xr.Dataset, modes: xr.Dataset, delta_z=None, *, strong_factor=1.0, weak_factor=0.1,
                   beta_max=np.inf, s_max=0.1, n_bins=40, s_range=None, min_count=5, slope_band=(0.3, 0.7),
                   max_quality=10.0, min_points=3) -> BetaCrossover:
    """The crossover from strong to weak tangential damping (sec. V, eq. dos, Fig. 7).

    Parameters
    ----------
    delta_z : float, optional
        Among the pressures carrying the beta sweep (those with eta0 at the
        largest number of betas), analyse the one whose ensemble-mean Delta z
        is closest to this (paper: 0.063); default the smallest Delta z.
    strong_factor, weak_factor, beta_max : float
        Fit windows: strong damping ``strong_factor Delta z^2 < beta <= beta_max``,
        weak damping ``0 < beta < weak_factor Delta z^2``.
    s_max : float
        Slow modes used in the D(s) collapse: ``s tau0 < s_max`` (paper 0.1).

    Notes
    -----
    * D(s) per beta: :func:`pipeline.datasets.density_of_states` of this
      pressure's eigenrates (common log bins).
    * Collapse of ``D / (beta tau0)`` against ``beta s tau0`` for the betas of
      the strong window and bins with ``s <= s_max`` and ``min_count`` modes
      (eq. dos): no free parameter, its Houdayer-Hartmann S is returned and
      :class:`CollapseError` raised above ``max_quality``.
    * ``eta0(beta)``, ``eta_inf(beta)``: ensemble means (standard errors) of
      ``gstar.nc``'s ``eta0``/``eta_inf``, power laws fitted by
      :func:`fit_power_law` in each window (paper: exponents 1 and 1/2 under
      strong damping, 0 under weak damping). A window with fewer than
      ``min_points`` betas gives a NaN estimate for the weak window and raises
      :class:`AnalysisError` for the strong one.
    """
    require_variables(gstar, ("storage_modulus", "eta0", "eta_inf"), "beta_crossover")
    require_variables(modes, ("eigenrate",), "beta_crossover")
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
    m = modes.sel(pressure=pressure, method="nearest")
    betas = g["beta"].values.astype(float)
    lo_strong, lo_weak = strong_factor * dz**2, weak_factor * dz**2
    strong = (betas > lo_strong) & (betas <= beta_max)
    weak = (betas > 0) & (betas < lo_weak)

    # D(s) per beta
    s = m["eigenrate"].transpose("beta", "packing", "mode").values.astype(float)
    s = np.where(np.isfinite(s) & (s > 0), s, np.nan)
    s_lo, s_hi, nb = dos_bin_range(s, n_bins, s_range)
    rates = xr.DataArray(np.where((s >= s_lo) & (s <= s_hi), s, np.nan)[None].transpose(0, 2, 1, 3),
                         dims=("pressure", "packing", "beta", "mode"),
                         coords={"pressure": [pressure], "beta": m["beta"].values})
    dos = density_of_states(rates, nb, s_lo, s_hi).isel(pressure=0, drop=True)
    curves, used = [], []
    for b in np.flatnonzero(np.isin(m["beta"].values, betas[strong])):
        beta = float(m["beta"].values[b])
        D, cnt, sc = dos["dos"].values[b], dos["mode_count"].values[b], dos["s"].values
        ok = (cnt >= min_count) & (sc <= s_max) & (D > 0)
        if ok.sum() >= 2:
            curves.append(Curve.clean(np.log10(beta * sc[ok]), np.log10(D[ok] / beta),
                                      1.0 / (np.sqrt(cnt[ok]) * LN10)))
            used.append(beta)
    if len(curves) < 2:
        raise AnalysisError(f"beta_crossover: the D(s) collapse needs two betas > {lo_strong:.3g} with slow "
                            f"modes (s <= {s_max:g}); got {len(curves)}")
    quality = objective_value(houdayer_hartmann_terms(curves), 0.0)
    if quality > max_quality:
        raise CollapseError(f"D/beta against beta s does not collapse at Delta z = {dz:.3g}: "
                            f"Houdayer-Hartmann S = {quality:.3g} > {max_quality:g}")

    # viscosities
    visc = {}
    for name in ("eta0", "eta_inf"):
        v = g[name].transpose("beta", "packing").values.astype(float)
        idx = resample_packings(np.isfinite(v), None)
        st = [mean_sem(v[i], idx[i]) for i in range(v.shape[0])]
        visc[name] = np.array([x[0] for x in st])
        visc[name + "_error"] = np.array([x[1] for x in st])

    def fit(name, mask, required):
        try:
            return fit_power_law(betas[mask], visc[name][mask], visc[name + "_error"][mask],
                                 min_points=min_points).exponent
        except AnalysisError as exc:
            if required:
                raise AnalysisError(f"beta_crossover: {name}(beta) in the strong-damping window "
                                    f"beta > {lo_strong:.3g}: {exc}") from exc
            return NAN_ESTIMATE

    # shear-thinning window
    omega = g["omega"].values.astype(float)
    gp = g["storage_modulus"].transpose("beta", "packing", "omega").values.astype(float)
    th = np.array([slope_window(omega, np.nanmean(gp[i], axis=0) if np.isfinite(gp[i]).any()
                                    else np.full(omega.size, np.nan), slope_band) for i in range(betas.size)])
    cb = {"beta": betas}
    return BetaCrossover(
        pressure=pressure, delta_z=dz, dos=dos, collapse_quality=quality, collapse_betas=tuple(used),
        viscosities=xr.Dataset({k: ("beta", v) for k, v in visc.items()}, coords=cb),
        eta0_exponent=fit("eta0", strong, True), eta_inf_exponent=fit("eta_inf", strong, True),
        eta0_weak_exponent=fit("eta0", weak, False), eta_inf_weak_exponent=fit("eta_inf", weak, False),
        strong_window=(lo_strong, float(beta_max)), weak_window=(0.0, lo_weak),
        thinning=xr.Dataset({"omega_lower": ("beta", th[:, 0]), "omega_upper": ("beta", th[:, 1]),
                             "width_decades": ("beta", th[:, 2])}, coords=cb),
        slope_band=tuple(slope_band))

