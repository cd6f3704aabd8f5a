"""Stress relaxation from the modes (sec. IV D, eq. J): Prony series, G_r(t) and its t^(-Delta) regime.

The modes of a packing form a series circuit of Kelvin-Voigt elements
(eq. J: ``J*(omega) = (1/Omega) sum_n 1/(eta_n (s_n + i omega))``).

* :func:`complex_modulus_from_modes` evaluates ``G* = 1/J*``;
  :func:`prony_series` inverts the circuit exactly into a generalized Maxwell
  (Prony) series, from which :func:`relaxation_modulus` gives G_r(t) of every
  packing of ``modes.nc``.
* :func:`cell_volume_from_gstar` recovers the Omega of eq. J from the
  response's G0 and eta_inf (``modes.nc`` does not store it).
* :func:`relaxation_analysis` fits ``G_r ~ t^(-Delta)`` (Hatano's t^(-1/2)) in
  the critical regime ``tau0 << t << tau*`` at the pressure closest to jamming.

Units of a contact law other than the harmonic one (alpha != 2,
:mod:`pipeline.analysis.units`): :func:`relaxation_analysis` works in ``k_eff``
and ``tau_eff = tau0 k / k_eff`` (``kbar = <k_eff / k>`` of the fitted
pressure's packings, ``tau_eff = tau0 / kbar``):

* moduli ``G_r / k_eff`` and ``(G_r - G0) / k_eff``, per packing;
* times ``t / tau_eff = (t / tau0) kbar``, and
  ``tau* / tau_eff = <eta0 / (k tau0)> / <G0 / k_eff>`` (as
  :func:`pipeline.analysis.critical.local_exponents` takes it);
* the critical regime ``tau_eff << t << tau*``: the fit windows are
  ``(tau*/tau_eff)^a <= t / tau_eff <= (tau*/tau_eff)^b`` and the check
  ``tau* > 100 tau_eff``.

The exponents are logarithmic slopes, which the units do not alter; the
windows move (by a factor kbar^(1 - a) at the lower end, kbar^(1 - b) at the
upper). The circuit itself needs no rescaling: ``s_n`` (1/tau0) and ``eta_n``
(k tau0) give G* in k (eq. J), and the eq. J volume ``G0 sum 1/(eta_n s_n)``
is a volume in every contact law. :func:`relaxation_modulus` and the fields
of :class:`RelaxationResult` that are drawn over it (``gr``, ``tau_star``,
``window``, ``slope_band_window``) stay in k and tau0; ``critical`` is the
fitted ``(G_r - G0) / k_eff`` (on the grid t / tau0) and ``contact_stiffness``
is kbar. Harmonic datasets are not rescaled (kbar = 1 exactly): the same
numbers as before.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import xarray as xr

from pipeline.analysis.selection import require_variables, select_beta
from pipeline.analysis.stats import NAN_ESTIMATE, Estimate, combine_errors, fit_power_law, slope_window
from pipeline.analysis.units import common_contact_exponent, effective_stiffness
from pipeline.errors import AnalysisError

logger = logging.getLogger(__name__)

__all__ = [
    "PronySeries", "prony_series", "complex_modulus_from_modes", "relaxation_modulus", "cell_volume_from_gstar",
    "RelaxationResult", "relaxation_analysis",
]


# --------------------------------------------------------------------------- the modes as a circuit (eq. J)

@dataclass(frozen=True)
class PronySeries:
    """Generalized Maxwell form of a packing's modulus (exact inverse of the series circuit).

    ``G*(omega) = G_e + sum_k g_k i omega / (z_k + i omega) + i omega eta_inf`` and
    ``G_r(t) = G_e + sum_k g_k exp(-z_k t)`` for t > 0 (plus ``eta_inf delta(t)``).
    """

    G_e: float
    eta_inf: float
    moduli: np.ndarray
    rates: np.ndarray

    @property
    def G_inf(self) -> float:
        """Instantaneous modulus ``G_r(0+) = G_e + sum g_k``."""
        return float(self.G_e + self.moduli.sum())

    def relaxation_modulus(self, t):
        """``G_r(t) = G_e + sum_k g_k exp(-z_k t)`` at times ``t`` (in tau0, t > 0)."""
        t = np.asarray(t, float)
        # elementwise product and numpy's sum, not a BLAS product: bit-identical on every CPU
        return self.G_e + np.sum(np.exp(-np.multiply.outer(t, self.rates)) * self.moduli, axis=-1)

    def complex_modulus(self, omega):
        """``G*(omega)`` of the series (equal to :func:`complex_modulus_from_modes` of its modes)."""
        w = np.asarray(omega, float)
        iw = 1j * w[..., None]
        return self.G_e + (self.moduli * iw / (self.rates + iw)).sum(-1) + 1j * w * self.eta_inf


def _coefficients(eigenrate, mode_viscosity, volume):
    s = np.asarray(eigenrate, float).ravel()
    eta = np.asarray(mode_viscosity, float).ravel()
    ok = np.isfinite(s) & np.isfinite(eta) & (s > 0) & (eta > 0)
    if not ok.any():
        raise AnalysisError("no mode with finite positive eigenrate and mode viscosity")
    s, a = s[ok], 1.0 / (float(volume) * eta[ok])
    order = np.argsort(s)
    s, a = s[order], a[order]
    # merge (numerically) degenerate rates: their poles coincide
    new = np.concatenate([[True], np.diff(s) > 1e-12 * s[1:]])
    grp = np.cumsum(new) - 1
    a = np.bincount(grp, a)
    s = s[new]
    return s, a


def complex_modulus_from_modes(eigenrate, mode_viscosity, omega, *, volume):
    """G*(omega) = 1/J*(omega) with J* of eq. J (series Kelvin-Voigt circuit).

    ``J*(omega) = sum_n a_n / (s_n + i omega)`` with ``a_n = 1 / (volume * eta_n)``
    (eq. J: ``J' = (1/Omega) sum (1/eta_n) s_n/(omega^2+s_n^2)``, ``J''`` likewise).

    Examples
    --------
    >>> g = complex_modulus_from_modes([2.0], [0.5], [0.0, 1.0], volume=1.0)
    >>> np.allclose(g, [1.0, 1.0 + 0.5j])   # one Kelvin-Voigt element: G_n + i eta_n omega
    True
    """
    s, a = _coefficients(eigenrate, mode_viscosity, volume)
    w = np.asarray(omega, float)
    J = (a / (s + 1j * w[..., None])).sum(-1)
    return 1.0 / J


def prony_series(eigenrate, mode_viscosity, *, volume, tol=4e-16) -> PronySeries:
    """Invert the series Kelvin-Voigt circuit (eq. J) of one packing into a Prony series.

    In Laplace variable p the compliance kernel is ``H(p) = sum_n a_n/(p + s_n)``,
    ``a_n = 1/(volume eta_n) > 0``. The modulus kernel ``1/H(p)`` is rational;
    its poles are the zeros ``-z_k`` of ``H``, one in each interval
    ``(s_k, s_{k+1})`` between consecutive eigenrates (H decreases
    monotonically from +inf to -inf there), bracketed by vectorised bisection
    and polished by safeguarded Newton steps, so no polynomial root finding
    is needed. Residues give
    ``g_k = 1 / (z_k |H'(-z_k)|) > 0``; ``G_e = 1/H(0) = (sum 1/G_n)^-1 = G0``
    and ``eta_inf = 1 / sum a_n``. Hence
    ``G_r(t) = G_e + sum_k g_k exp(-z_k t)`` decreases monotonically from
    ``G_r(0+) = sum a_n s_n / (sum a_n)^2`` to G0.

    Parameters
    ----------
    eigenrate, mode_viscosity : array_like
        ``s_n`` and ``eta_n`` of one packing (NaN and non-positive entries,
        e.g. trivial or non-coupling modes, are dropped).
    volume : float
        The Omega of eq. J. Pass the cell volume if ``mode_viscosity`` is the
        paper's ``eta_n = k <s_n|B|s_n> / |<s_n|sigma>|^2``; pass 1 if it already
        includes the 1/Omega (i.e. ``J* = sum 1/(eta_n (s_n + i omega))``).

    Examples
    --------
    >>> pr = prony_series([1.0, 3.0], [1.0, 1.0], volume=1.0)
    >>> round(pr.G_e, 12), np.round(pr.rates, 12)   # 1/H(0) = 3/4; zero of H at p = -2
    (0.75, array([2.]))
    """
    s, a = _coefficients(eigenrate, mode_viscosity, volume)
    A = a.sum()
    G_e = 1.0 / np.sum(a / s)
    if s.size == 1:
        return PronySeries(G_e, 1.0 / A, np.empty(0), np.empty(0))
    lo, hi = s[:-1].copy(), s[1:].copy()

    def H(z, slope=False):  # H(-z) = sum a_n / (s_n - z) and its derivative sum a_n / (s_n - z)^2, chunked
        out, der = np.empty_like(z), np.empty_like(z)
        for c in range(0, z.size, 256):
            r = 1.0 / (s - z[c:c + 256, None])
            out[c:c + 256] = np.sum(r * a, axis=-1)   # not BLAS: bit-identical on every CPU
            if slope:
                der[c:c + 256] = np.sum((r * r) * a, axis=-1)
        return (out, der) if slope else out

    # on (s_k, s_k+1), H(-z) increases from -inf (z -> s_k+) to +inf (z -> s_k+1-). Newton steps on
    # (z - s_k)(s_k+1 - z) H(-z), smooth across the two nearest poles, kept inside the bracket that the
    # sign of H maintains (a step leaving it is a bisection); a root stops when its step is below tol.
    left, right = s[:-1], s[1:]
    z = 0.5 * (lo + hi)
    active = np.arange(z.size)
    for _ in range(200):
        if active.size == 0:
            break
        za, la, ha = z[active], lo[active], hi[active]
        h, dh = H(za, slope=True)
        q, dq = (za - left[active]) * (right[active] - za), right[active] + left[active] - 2 * za
        neg = h < 0
        la, ha = np.where(neg, za, la), np.where(neg, ha, za)
        with np.errstate(invalid="ignore", divide="ignore"):
            step = za - q * h / (dq * h + q * dh)
        new = np.where((step >= la) & (step <= ha) & np.isfinite(step), step, 0.5 * (la + ha))
        done = (np.abs(new - za) <= tol * za) | (ha - la <= tol * ha)
        z[active], lo[active], hi[active] = new, la, ha
        active = active[~done]
    H_slope = H(z, slope=True)[1]  # |H'(-z)| = sum a_n / (s_n - z)^2
    g = 1.0 / (z * H_slope)
    return PronySeries(float(G_e), float(1.0 / A), g, z)


def relaxation_modulus(modes: xr.Dataset, t, *, volume, beta=None, where=None) -> xr.DataArray:
    """Stress relaxation modulus G_r(t) of every packing from its modes (sec. IV D, Hatano's t^-1/2).

    Each packing's ``(eigenrate, mode_viscosity)`` is turned into an exact
    Prony series by :func:`prony_series` (the generalized-Maxwell inverse of
    the series Kelvin-Voigt circuit of eq. J) and evaluated at ``t`` (t > 0;
    the ``eta_inf delta(t)`` term is omitted). Use :func:`~pipeline.analysis.stats.local_log_slope` on
    the ensemble mean to see the ``G_r ~ t^(-Delta)``, Delta = 1/2, regime, and
    :func:`~pipeline.analysis.stats.slope_window` for its extent.

    Parameters
    ----------
    t : array_like
        Times in tau0.
    volume : float or DataArray over (pressure, packing)
        Normalisation Omega of eq. J, see :func:`prony_series`. ``modes.nc``
        holds the paper's eta_n, so this is the cell volume; without it at
        hand use ``cell_volume_from_gstar(modes, gstar).volume``.
    beta : float, optional
        Only this damping ratio (default: all).
    where : array_like of bool (pressure, packing), optional
        Only these packings (the others are NaN); default all.

    Returns
    -------
    xarray.DataArray
        ``G_r(pressure, packing, beta, t)`` in units of k (NaN for
        packings without modes).
    """
    require_variables(modes, ("eigenrate", "mode_viscosity"), "relaxation_modulus")
    ds = modes if beta is None else select_beta(modes, beta, keep_dim=True)
    ds = ds.transpose("pressure", "packing", "beta", "mode")
    t = np.asarray(t, float)
    vol = xr.DataArray(volume) if not isinstance(volume, xr.DataArray) else volume
    vol = vol.broadcast_like(ds["eigenrate"].isel(beta=0, mode=0, drop=True)).transpose("pressure", "packing")
    s, eta = ds["eigenrate"].values, ds["mode_viscosity"].values
    out = np.full(s.shape[:3] + (t.size,), np.nan)
    where = np.ones(s.shape[:2], bool) if where is None else np.asarray(where, bool)
    for i, j, b in np.ndindex(*s.shape[:3]):
        if not where[i, j]:
            continue
        ok = np.isfinite(s[i, j, b]) & np.isfinite(eta[i, j, b]) & (s[i, j, b] > 0) & (eta[i, j, b] > 0)
        if ok.any():
            out[i, j, b] = prony_series(s[i, j, b], eta[i, j, b],
                                        volume=float(vol.values[i, j])).relaxation_modulus(t)
    coords = {k: ds[k] for k in ("pressure", "packing", "beta") if k in ds.coords}
    coords["t"] = ("t", t, {"units": "tau0", "long_name": "time after the step strain"})
    return xr.DataArray(out, dims=("pressure", "packing", "beta", "t"), coords=coords,
                        attrs={"units": "k", "long_name": "stress relaxation modulus G_r(t)"})


def cell_volume_from_gstar(modes: xr.Dataset, gstar: xr.Dataset, *, beta=1.0) -> xr.Dataset:
    """The Omega of eq. J per packing, from the response's G0 and eta_inf and the modes.

    ``modes.nc`` stores the paper's ``eta_n`` (without 1/Omega) but not the cell
    volume. With *all* modes of a packing (``dense`` method), eq. J gives
    ``1/G0 = (1/Omega) sum_n 1/(eta_n s_n)`` and
    ``eta_inf = Omega / sum_n (1/eta_n)``, hence two independent estimates
    ``volume = G0 sum 1/(eta_n s_n)`` and ``volume_from_eta_inf = eta_inf sum 1/eta_n``.
    Their relative difference ``mismatch`` is a check that the mode set is
    complete and consistent with the direct solve (with a partial set of slow
    modes the second is wrong and the first slightly off).

    Returns
    -------
    xarray.Dataset
        Over (pressure, packing), with ``volume``, ``volume_from_eta_inf``,
        ``mismatch``; pass ``volume`` to :func:`relaxation_modulus`.
    """
    require_variables(modes, ("eigenrate", "mode_viscosity"), "cell_volume_from_gstar")
    require_variables(gstar, ("G0", "eta_inf"), "cell_volume_from_gstar")
    m = select_beta(modes, beta).transpose("pressure", "packing", "mode")
    g = select_beta(gstar, beta)
    g0 = g["G0"].transpose("pressure", "packing").values
    eta_inf = g["eta_inf"].transpose("pressure", "packing").values
    s, eta = m["eigenrate"].values, m["mode_viscosity"].values
    ok = np.isfinite(s) & np.isfinite(eta) & (s > 0) & (eta > 0)
    inv_eta_s = np.where(ok, 1.0 / np.where(ok, eta * s, 1.0), 0.0).sum(axis=2)
    inv_eta = np.where(ok, 1.0 / np.where(ok, eta, 1.0), 0.0).sum(axis=2)
    have = ok.any(axis=2)
    v1 = np.where(have, g0 * inv_eta_s, np.nan)
    v2 = np.where(have, eta_inf * inv_eta, np.nan)
    dims = ("pressure", "packing")
    return xr.Dataset({
        "volume": (dims, v1, {"units": "rho^2", "long_name": "cell volume Omega = G0 sum 1/(eta_n s_n)"}),
        "volume_from_eta_inf": (dims, v2, {"units": "rho^2", "long_name": "Omega = eta_inf sum 1/eta_n"}),
        "mismatch": (dims, np.abs(v2 / v1 - 1), {"units": "1", "long_name": "relative difference"}),
    }, coords={"pressure": m["pressure"].values, "packing": m["packing"].values})


# --------------------------------------------------------------------------- the critical regime of G_r(t)

@dataclass(frozen=True)
class RelaxationResult:
    """G_r(t) of every packing and the t^(-Delta) fits at the pressure closest to jamming.

    ``exponent`` is the slope of G_r itself over ``window``; the G0 plateau
    that G_r approaches at t ~ tau* flattens it. ``critical_exponent`` is the
    slope of ``G_r - G0`` (the critical part, ``G_r - G0 ~ t^(-Delta)`` for
    tau0 << t << tau*) over the same window, with a systematic error over
    ``critical_windows`` (the fractions ``(a, b)`` of the window
    ``tau*^a <= t/tau0 <= tau*^b``; ``critical_slopes`` their values);
    ``critical`` is the ensemble mean of ``G_r - G0`` at that pressure.
    For a contact law other than the harmonic one (module docstring) the fits
    are of ``G_r / k_eff`` and ``(G_r - G0) / k_eff`` (``critical``) over
    windows placed in ``t / tau_eff``; ``tau_star`` and the windows are given
    in tau0 (``tau* / tau_eff = tau_star contact_stiffness``), with
    ``contact_stiffness`` the ensemble-mean k_eff / k of the fitted pressure
    (1: harmonic).
    """

    gr: xr.DataArray
    delta_z: xr.DataArray
    volume_mismatch: float
    pressure: float
    tau_star: float
    exponent: Estimate
    window: tuple
    slope_band_window: tuple
    critical_exponent: Estimate = NAN_ESTIMATE
    critical_windows: tuple = ()
    critical_slopes: tuple = ()
    critical: xr.DataArray | None = None
    contact_stiffness: float = 1.0


def relaxation_analysis(modes, gstar, *, beta=1.0, points_per_decade=10, n_bootstrap=100, seed=0,
                        window_fractions=((0.25, 0.75), (1 / 3, 2 / 3), (0.25, 0.5), (0.5, 0.75)),
                        figure_packings=10) -> RelaxationResult:
    """G_r(t) from the modes (:func:`relaxation_modulus`) and its critical power law.

    The cell volume of eq. J comes from :func:`cell_volume_from_gstar`.
    At the pressure with the smallest Delta z, ``tau* = <eta0>/<G0>`` (eq. eta0)
    and the ensemble-mean G_r is fitted by a power law over the central half
    (in log t) of the critical regime ``tau0 < t < tau*``, i.e.
    ``tau*^(1/4) <= t/tau0 <= tau*^(3/4)`` (away from the affine plateau
    G_inf at t ~ tau0 and the quasistatic G0 at t ~ tau*; G_r ~ t^(-Delta),
    paper Delta = 1/2); errors of the mean are the standard errors over
    packings; the exponent's error is the standard deviation over
    ``n_bootstrap`` bootstrap replicates of the packings (the fit error when
    there is one packing).
    Also reported: the extent of the region where the local slope lies in
    [-0.6, -0.4] (:func:`pipeline.analysis.stats.slope_window`).

    The critical regime proper: ``G_r - G0`` (G0 of each packing from
    ``gstar.nc``, equal to the Prony series' G_e by the choice of the volume)
    fitted over the same window, bootstrap error likewise, and a systematic
    error from the other ``window_fractions`` (the largest deviation, in
    quadrature): ``critical_exponent`` (paper -Delta = -1/2).

    For a contact law other than the harmonic one all of this is in k_eff and
    tau_eff (module docstring): ``tau* / tau_eff``, windows
    ``(tau*/tau_eff)^a <= t / tau_eff <= (tau*/tau_eff)^b``, moduli / k_eff.

    Parameters
    ----------
    modes, gstar : Dataset
        ``modes.nc`` (all modes of each packing, e.g. the ``dense`` method) and
        ``gstar.nc`` (``G0``, ``eta0``, ``eta_inf``, coord ``delta_z``).
    beta : float
        The damping ratio analysed.
    points_per_decade : int
        Times: log grid from 0.01 tau0 to 10 / (slowest eigenrate).
    n_bootstrap, seed : int
        Bootstrap replicates of the exponent and the seed of their Generator.
    figure_packings : int or None
        G_r of every packing at the fitted pressure; at the other pressures
        (only drawn, not fitted) of the first ``figure_packings`` (None: all),
        since each packing's Prony series costs O(modes^2) per iteration.

    Returns
    -------
    RelaxationResult
        ``gr`` over (pressure, packing, beta, t), the ensemble-mean ``delta_z``,
        the largest relative mismatch of the two eq. J volume estimates, the
        fitted pressure, tau*, the exponent, the fit window and the slope-band
        window ``(t_lower, t_upper, decades)``.

    Raises
    ------
    AnalysisError
        No positive eigenrates, tau* <= 100 tau0 (tau_eff; no critical regime),
        too few points in the fit window, alpha != 2 without the per-packing
        ``contact_stiffness`` (k_eff) of ``gstar.nc``, or modes and gstar of
        different contact laws.
    """
    common_contact_exponent(modes=modes, gstar=gstar)
    vol = cell_volume_from_gstar(modes, gstar, beta=beta)
    s = select_beta(modes, beta)["eigenrate"].values
    s = s[np.isfinite(s) & (s > 0)]
    if s.size == 0:
        raise AnalysisError("relaxation: no positive eigenrates at this beta")
    t_hi = 10.0 / s.min()
    n = int(points_per_decade * (math.log10(t_hi) + 2)) + 1
    t = np.logspace(-2, math.log10(t_hi), n)
    g1 = select_beta(gstar, beta)
    dz = g1["delta_z"].mean("packing", skipna=True)
    a = int(np.nanargmin(dz.values))
    pressure = float(g1["pressure"].values[a])
    k_eff = effective_stiffness(g1.transpose("pressure", "packing", ...))
    if k_eff is None:
        tau_star = float(np.nanmean(g1["eta0"].values[a]) / np.nanmean(g1["G0"].values[a]))
        kbar, unit = 1.0, "tau0"
    else:   # tau* / tau_eff = <eta0> / <G0 / k_eff>; tau_eff = tau0 / kbar
        k_eff = k_eff[a]
        tau_star = float(np.nanmean(g1["eta0"].values[a]) / np.nanmean(g1["G0"].values[a] / k_eff))
        kbar, unit = float(np.nanmean(k_eff)), "tau_eff"
    if not (np.isfinite(tau_star) and tau_star > 100.0):
        raise AnalysisError(f"relaxation: tau* = eta0/G0 = {tau_star:.3g} {unit} at p/k = {pressure:g} leaves no "
                            f"critical regime {unit} << t << tau* to fit")
    tau_eff = 1.0 / kbar   # in tau0; exactly 1 for harmonic contacts, whose windows are then unchanged
    where = np.ones((modes.sizes["pressure"], modes.sizes["packing"]), bool)
    if figure_packings is not None:
        where[:, figure_packings:] = False
    where[int(np.argmin(np.abs(modes["pressure"].values.astype(float) - pressure)))] = True
    gr = relaxation_modulus(modes, t, volume=vol["volume"], beta=beta, where=where)
    window = (tau_eff * tau_star**0.25, tau_eff * tau_star**0.75)  # the central half, in log t, of tau0 < t < tau*
    one = gr.isel(pressure=a, beta=0).transpose("packing", "t").values
    if k_eff is not None:   # G_r / k_eff of each packing
        one = one / k_eff[:, None]
    have = np.isfinite(one).any(axis=1)
    mean = np.nanmean(one[have], axis=0)
    sem = np.nanstd(one[have], axis=0, ddof=1) / math.sqrt(have.sum()) if have.sum() > 1 else None
    fit = fit_power_law(t, mean, sem, window=window, min_points=4)
    rng = np.random.default_rng(seed)
    packs, reps = np.flatnonzero(have), []
    for _ in range(n_bootstrap if packs.size > 1 else 0):
        pick = rng.choice(packs, size=packs.size, replace=True)
        reps.append(fit_power_law(t, np.nanmean(one[pick], axis=0), window=window, min_points=4).exponent.value)
    exponent = Estimate(fit.exponent.value, float(np.std(reps, ddof=1)) if len(reps) > 1 else fit.exponent.error)
    band = slope_window(t, mean, (-0.6, -0.4))
    mism = float(np.nanmax(vol["mismatch"].values)) if np.isfinite(vol["mismatch"].values).any() else float("nan")
    # the critical part G_r - G0
    g0 = g1["G0"].transpose("pressure", "packing").values[a]
    if k_eff is not None:
        g0 = g0 / k_eff
    crit = one - g0[:, None]
    crit_mean = np.nanmean(crit[have], axis=0)
    crit_sem = np.nanstd(crit[have], axis=0, ddof=1) / math.sqrt(have.sum()) if have.sum() > 1 else None
    slopes = []
    for lo, hi in window_fractions:
        w = (tau_eff * tau_star**lo, tau_eff * tau_star**hi)
        try:
            slopes.append(fit_power_law(t, crit_mean, crit_sem, window=w, min_points=4).exponent)
        except AnalysisError:
            if not slopes:
                raise
            slopes.append(NAN_ESTIMATE)
    reps = []
    rng = np.random.default_rng(seed)
    w0 = (tau_eff * tau_star ** window_fractions[0][0], tau_eff * tau_star ** window_fractions[0][1])
    for _ in range(n_bootstrap if packs.size > 1 else 0):
        pick = rng.choice(packs, size=packs.size, replace=True)
        try:
            reps.append(fit_power_law(t, np.nanmean(crit[pick], axis=0), window=w0, min_points=4).exponent.value)
        except AnalysisError:
            continue
    main = slopes[0]
    stat = Estimate(main.value, float(np.std(reps, ddof=1)) if len(reps) > 1 else main.error)
    critical = combine_errors(stat, [e.value for e in slopes[1:]])
    units = {"units": "k", "long_name": "ensemble mean G_r(t) - G0"} if k_eff is None else \
        {"units": "k_eff", "long_name": "ensemble mean (G_r(t) - G0) / k_eff"}
    return RelaxationResult(gr, dz, mism, pressure, tau_eff * tau_star, exponent, window, tuple(band), critical,
                            tuple(tuple(float(x) for x in f) for f in window_fractions),
                            tuple(float(e.value) for e in slopes),
                            xr.DataArray(crit_mean, dims="t", coords={"t": t}, attrs=units), kbar)
