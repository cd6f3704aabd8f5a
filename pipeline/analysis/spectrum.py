"""The relaxational spectrum of sec. IV: D(s) (eq. dos), non-affinity (eqs. Gamma, nonaff), eta_n.

* :func:`dos_collapse` fits Delta' and lambda' of the density of relaxation
  rates, ``s^Delta' D(s)`` against ``s / Delta z^lambda'`` (sec. IV B, Fig. 5b).
* :func:`nonaffinity_collapse` fits eq. nonaff,
  ``1/(Gamma^2 p/k) = c + A (s tau0 / (p/k))^slope`` (Fig. 6; ``p/k_eff`` and
  ``s tau_eff`` for a contact law other than the harmonic one).
* :func:`mode_viscosity_statistics` checks the assumption (text after eq. J)
  that the mode viscosities eta_n are random and independent of s_n.

Input: ``modes.nc``, or for the D(s) collapse the bin counts of ``dos.nc``
(:func:`dos_source`: per-packing counts, as spectrum slicing gives them at
sizes where not all modes can be computed, with the same bootstrap over
packings; per-pressure counts without it; :mod:`pipeline.datasets`);
statistics conventions in :mod:`pipeline.analysis.stats`.

Units of a contact law other than the harmonic one (alpha != 2,
:mod:`pipeline.analysis.units`): the D(s) collapse is done in ``tau_eff =
tau0 k / k_eff``. Rates become ``s tau_eff = s tau0 / (k_eff / k)`` and the
density per unit rate ``D / tau_eff = (D / tau0) (k_eff / k)`` (the counts,
and so the Poisson errors, do not change), each pressure with the ensemble
mean k_eff of its packings (of the resampled ones in a bootstrap replicate),
as the G* collapse shifts log omega (:func:`dos_natural_units`); the fit
window ``s_max`` and ``plateau_x_min`` are then in ``s tau_eff``. The bins
stay those of the data, in ``s tau0``. Harmonic datasets are not rescaled
(the same operations as before k_eff existed).

The non-affinity collapse in these units: ``Gamma_n`` (eq. Gamma) is a ratio
of mean squared relative displacements over the contacts
(:mod:`pipeline.modes`, ``nonaffinity``), with no stiffness in it, so it is
the same number in every unit. Eq. UR with the stiffness k_eff of the
contacts and the pre-stress ``f/r ~ p`` gives eq. dispersion00 as
``s tau_eff ~ (Gamma^-2 + c p/k_eff) / (Gamma^-2 + c' beta)`` and eq. nonaff as
``1/Gamma^2 ~ (p/k_eff) [const + s tau_eff / (p/k_eff)]``: the collapse is of
``y = 1/(Gamma^2 p/k_eff) = (k_eff/k) / (Gamma^2 p/k)`` against
``x = s tau_eff / (p/k_eff) = s tau0 / (p/k)`` (x is ``s b_par / p`` in every
unit: unchanged), for the slow modes ``s tau_eff <= s_max``. Each mode takes
the k_eff of its own packing, as the per-packing ``(p/k_eff)^(1/2)`` of
:func:`~pipeline.analysis.selection.distance_to_jamming` and the moduli
``G / k_eff`` do; packings without a finite k_eff are left out. The
correlation of eta_n with s_n (:func:`mode_viscosity_statistics`) is taken
with ``s tau_eff`` of each packing (eta_n needs no rescaling, ``k_eff tau_eff
= k tau0``), per pressure and pooled over the pressures; pooled in ``s tau0``
it would rank the modes of a pressure with a small k_eff / k as slower than
they are.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field

import numpy as np
import xarray as xr
from scipy.optimize import least_squares
from scipy.stats import rankdata

from pipeline.analysis.collapse import (
    OVERLAP_PENALTY,
    Curve,
    ScalingFamily,
    Terms,
    bootstrap_collapse,
    check_inside_grid,
    houdayer_hartmann_terms,
    minimise_batch,
    minimise_collapse,
    objective_value,
    replicate_minima,
)
from pipeline.analysis.selection import distance_to_jamming, pressure_subset, require_variables, select_beta
from pipeline.analysis.stats import (
    LN10,
    Estimate,
    as_generator,
    bootstrap_estimate,
    resample_packings,
    spearman,
)
from pipeline.analysis.units import CONTACT_STIFFNESS, effective_stiffness
from pipeline.analysis.variants import VariantTable
from pipeline.datasets import density_of_states
from pipeline.errors import AnalysisError, CollapseError, JamrheoWarning

logger = logging.getLogger(__name__)

__all__ = [
    "DosCollapse", "dos_collapse", "dos_bin_range", "DosSource", "dos_source", "PACKING_COUNTS", "dos_natural_units",
    "NonaffinityCollapse", "nonaffinity_collapse",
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
    distance: str = "z-4"
    pressures: str = "all"
    variants: VariantTable | None = field(default=None, repr=False)
    source: str = "eigenrates"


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


def _mean_stiffness(k_eff, idx):
    """The mean k_eff / k of the packings ``idx[a]`` of each pressure a, as the G* collapse takes it (NaN: none)."""
    return np.array([np.nanmean(k_eff[a][i]) if i.size else np.nan for a, i in enumerate(idx)])


def _with_stiffness(dos, k_eff, idx):
    """``dos`` with the coordinate ``contact_stiffness(pressure)``, the mean k_eff / k of ``idx``; as is if harmonic."""
    if k_eff is None:
        return dos
    return dos.assign_coords({CONTACT_STIFFNESS: ("pressure", _mean_stiffness(k_eff, idx))})


def dos_natural_units(dos: xr.Dataset):
    """``(s, D)``, (pressure, s) arrays: a binned D(s) in the units of its contact law (module docstring).

    Without a ``contact_stiffness(pressure)`` coordinate (harmonic contacts)
    the bin centres ``s tau0`` and ``D / tau0`` as they are; with one (the
    ensemble mean k_eff / k of each pressure, as :func:`dos_source` binds it)
    ``s tau_eff = s tau0 / (k_eff / k)`` and ``D / tau_eff = (D / tau0) (k_eff / k)``.

    Examples
    --------
    >>> import xarray as xr
    >>> d = xr.Dataset({"dos": (("pressure", "s"), [[1.0, 2.0]])}, coords={"s": [0.1, 1.0]})
    >>> [a.tolist() for a in dos_natural_units(d)]
    [[[0.1, 1.0]], [[1.0, 2.0]]]
    >>> [a.tolist() for a in dos_natural_units(d.assign_coords(contact_stiffness=("pressure", [0.5])))]
    [[[0.2, 2.0]], [[0.5, 1.0]]]
    """
    s = dos["s"].values
    D = dos["dos"].values
    if CONTACT_STIFFNESS not in dos.coords:
        return np.broadcast_to(s, D.shape), D
    kbar = dos[CONTACT_STIFFNESS].values[:, None]
    return s[None, :] / kbar, D * kbar


def _dos_of(s, idx, pressures, dz, edges, k_eff=None):
    """density_of_states of the packings idx[a] of each pressure a (NaN-padded to equal counts).

    ``k_eff`` (pressure, packing), alpha != 2: the result also has their mean
    k_eff / k per pressure (:func:`_with_stiffness`).
    """
    n_max = max(1, max(i.size for i in idx))
    arr = np.full((s.shape[0], n_max, 1, s.shape[2]), np.nan)
    dzm = np.full(s.shape[0], np.nan)
    for a, i in enumerate(idx):
        arr[a, : i.size, 0] = s[a, i]
        if i.size:
            dzm[a] = np.nanmean(dz[a, i])
    rates = xr.DataArray(arr, dims=("pressure", "packing", "beta", "mode"),
                         coords={"pressure": pressures, "beta": [0.0]})
    # D(s) is a density per mode of the ensemble: rates outside the caller's range (e.g. the fast band) are
    # not binned but still count in the normalisation, as density_of_states does; its warning about them is
    # expected here
    s_lo, s_hi, n_bins = edges
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".* lie outside the DOS range", category=JamrheoWarning)
        out = density_of_states(rates, n_bins, s_lo, s_hi).isel(beta=0, drop=True)
    return _with_stiffness(out.assign_coords(delta_z=("pressure", dzm)), k_eff, idx)


def _dos_family(dos, s_max, min_count):
    """The binned D(s) per pressure as a :class:`ScalingFamily` (x = log10 s, y = log10 D, Poisson errors).

    s and D in the units of the contact law (:func:`dos_natural_units`), ``s <= s_max`` in them.
    """
    s, D = dos_natural_units(dos)
    cnt = dos["mode_count"].values
    ls = np.log10(s)
    ok = (cnt >= min_count) & (s <= s_max) & (D > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        Y = np.where(ok, np.log10(np.where(ok, D, 1.0)), np.nan)
        dy = np.where(ok, 1.0 / (np.sqrt(np.maximum(cnt, 1)) * LN10), np.nan)
    return ScalingFamily(ls, Y, dy)


def _dos_terms(fam, ldz, plateau_x_min, min_plateau_points):
    """Batched objective terms of the D(s) collapse: Houdayer-Hartmann plus plateau flatness (see dos_collapse).

    ``terms_of(p)`` for p (P, 2) = (Delta', lambda'): ``x = log10 s - lambda' log10 Delta z``,
    ``y = log10 D + Delta' log10 s``; parameter points with fewer than
    ``min_plateau_points`` plateau points (``x >= log10 plateau_x_min``) get the penalty.
    """
    xmin = math.log10(plateau_x_min)

    def terms_of(p):   # p (..., P, 2); ldz (..., C) broadcast against p's leading axes
        x_shift = p[..., 1:2] * ldz
        chi2, n_hh, _ = fam.terms(x_shift, np.zeros_like(x_shift), p[..., 0])
        x, y = fam.rescaled(x_shift, np.zeros_like(x_shift), p[..., 0])
        pl = fam.valid & (x >= xmin)
        w = np.where(pl, 1.0 / np.where(pl, fam.dy, 1.0) ** 2, 0.0)
        n_pl = pl.sum(axis=(-2, -1))
        sw = np.maximum(w.sum(axis=(-2, -1)), 1e-300)
        yv = np.where(pl, y, 0.0)
        ybar = (w * yv).sum(axis=(-2, -1)) / sw
        flat = (w * (yv - ybar[..., None, None]) ** 2).sum(axis=(-2, -1)) * n_pl / np.maximum(n_pl - 1, 1)
        flat = np.where(n_pl >= 2, flat, 0.0)
        bad = n_pl < min_plateau_points      # no plateau: not an admissible collapse
        n = n_hh + n_pl
        return Terms(np.where(bad, OVERLAP_PENALTY * (n_hh + 1), chi2 + flat), np.where(bad, n_hh + 1, n),
                     np.where(bad, n_hh + 1, n))

    return terms_of


def _dos_curves(dos, dzm, dprime, lprime, s_max, min_count, plateau_x_min):
    """The rescaled curves of each pressure and their plateau points (s, D as in :func:`_dos_family`)."""
    s, D = dos_natural_units(dos)
    cnt = dos["mode_count"].values
    curves, plateau = [], []
    ls = np.log10(s)
    for a in range(D.shape[0]):
        if not np.isfinite(dzm[a]) or dzm[a] <= 0:
            continue
        ok = (cnt[a] >= min_count) & (s[a] <= s_max) & (D[a] > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            x = ls[a] - lprime * math.log10(dzm[a])
            y = dprime * ls[a] + np.log10(D[a])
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


#: The per-packing bin counts of a ``dos.nc``-style dataset that allow the bootstrap over packings:
#: ``packing_mode_count(pressure, packing, beta, s)`` (modes of each packing per bin) and
#: ``packing_n_modes(pressure, packing, beta)`` (all non-zero modes of each packing, the normalisation of
#: D(s), in or out of the bins). The per-packing distance to jamming comes from ``packing_delta_z(pressure,
#: packing)`` (and ``packing_n_particles`` for z - z_iso), else from a ``delta_z(pressure, packing)``.
PACKING_COUNTS = ("packing_mode_count", "packing_n_modes")


@dataclass(frozen=True)
class DosSource:
    """Where a D(s) collapse gets its binned D(s) from (:func:`dos_source`).

    ``binned(idx)`` is the ensemble D(s) of the packings ``idx[a]`` of each
    pressure ``a`` (``None``: all of them), as :func:`pipeline.datasets.density_of_states`
    normalises it, with the mean distance to jamming as the ``delta_z``
    coordinate; ``valid`` the (pressure, packing) mask of the packings that
    can be resampled (None: the source has no packings, no bootstrap).
    ``kind`` is ``"eigenrates"``, ``"packing counts"`` or ``"pressure counts"``.
    For a contact law other than the harmonic one the binned D(s) also has
    the coordinate ``contact_stiffness(pressure)``, the mean k_eff / k of its
    packings, which :func:`dos_natural_units` applies.
    """

    kind: str
    pressures: np.ndarray
    valid: np.ndarray | None
    binned: object = field(repr=False)


def _per_packing_distance(ds, distance):
    """(pressure, packing) distance to jamming of a per-packing count dataset (see :data:`PACKING_COUNTS`).

    For a contact law other than the harmonic one the dataset handed to
    :func:`~pipeline.analysis.selection.distance_to_jamming` carries the law
    and the per-packing k_eff / k (:func:`_packing_stiffness`), so that
    ``"sqrt_p"`` is ``(p / k_eff)^(1/2)`` of each packing, as for eigenrates
    (without them it was ``(p/k)^(1/2)``: issue 26), and it carries the
    dimension, so that ``"z-z_iso"`` of spheres is z - 6 + 4/N' (it was the
    disks' z - 4 + 2/N'). Harmonic disks: as before.
    """
    coords = {"pressure": ds["pressure"].values}
    attrs = {}
    if "packing_delta_z" in ds.variables:
        coords["delta_z"] = (("pressure", "packing"), ds["packing_delta_z"].transpose("pressure", "packing").values)
    elif "delta_z" in ds.variables and ds["delta_z"].dims == ("pressure", "packing"):
        coords["delta_z"] = (("pressure", "packing"), ds["delta_z"].values)
    else:
        raise AnalysisError("per-packing D(s) counts need the per-packing distance packing_delta_z(pressure, packing)")
    for name in ("packing_n_particles", "n_particles"):
        if name in ds.variables and set(ds[name].dims) == {"pressure", "packing"}:
            coords["n_particles"] = (("pressure", "packing"), ds[name].transpose("pressure", "packing").values)
            break
    k_eff = _packing_stiffness(ds)
    if k_eff is not None:
        coords[CONTACT_STIFFNESS] = (("pressure", "packing"), k_eff)
        attrs["contact_exponent"] = ds.attrs["contact_exponent"]
    if "dim" in ds.attrs:  # spheres: z_iso = 2d - 2(d - 1)/N' of d = 3 (without it, the disks' 4 - 2/N')
        attrs["dim"] = ds.attrs["dim"]
    return distance_to_jamming(xr.Dataset(coords=coords, attrs=attrs), distance)


def _packing_stiffness(ds):
    """k_eff / k (pressure, packing) of a per-packing count dataset (``packing_contact_stiffness``); None if harmonic.

    Raises
    ------
    AnalysisError
        alpha != 2 and no per-packing k_eff (:func:`pipeline.analysis.units.effective_stiffness`).
    """
    name = "packing_" + CONTACT_STIFFNESS
    if name in ds.variables:
        values = ds[name].transpose("pressure", "packing").values
        return effective_stiffness(xr.Dataset(coords={CONTACT_STIFFNESS: (("pressure", "packing"), values)},
                                              attrs=ds.attrs))
    k_eff = effective_stiffness(ds)
    if k_eff is not None and k_eff.ndim != 2:
        raise AnalysisError(f"per-packing D(s) counts of a contact law other than the harmonic one need the "
                            f"per-packing k_eff, {name}(pressure, packing); the dataset has only its mean per pressure")
    return k_eff


def _counts_of(cnt, n_modes, idx, pressures, dz, bins, k_eff=None):
    """The ensemble D(s) of the packings idx[a] from per-packing bin counts (normalised as density_of_states)."""
    n_p, n_s = cnt.shape[0], cnt.shape[2]
    counts = np.zeros((n_p, n_s))
    dos = np.full((n_p, n_s), np.nan)
    dzm = np.full(n_p, np.nan)
    widths = bins["s_upper"].values - bins["s_lower"].values
    for a, i in enumerate(idx):
        if not i.size:
            continue
        counts[a] = cnt[a, i].sum(axis=0)
        total = n_modes[a, i].sum()
        if total > 0:
            dos[a] = counts[a] / (total * widths)
        dzm[a] = np.nanmean(dz[a, i])
    out = xr.Dataset({"dos": (("pressure", "s"), dos), "mode_count": (("pressure", "s"), counts)},
                     coords={"pressure": pressures, "delta_z": ("pressure", dzm), **bins.coords})
    return _with_stiffness(out, k_eff, idx)


def dos_source(ds: xr.Dataset, *, beta=1.0, distance="z-4", n_bins=40, s_range=None) -> DosSource:
    """The binned D(s) of ``modes.nc``, of per-packing bin counts or of a ``dos.nc`` (see :func:`dos_collapse`).

    Parameters
    ----------
    ds : Dataset
        ``modes.nc``-like (``eigenrate``), a count dataset with
        :data:`PACKING_COUNTS`, or ``dos.nc``-like (``dos``, ``mode_count``,
        ``delta_z(pressure)``).
    distance : str
        The distance to jamming of the ``delta_z`` coordinate of the binned D(s)
        (:func:`pipeline.analysis.selection.distance_to_jamming`).
    n_bins, s_range
        The log bins of eigenrates (:func:`dos_bin_range`), in ``s tau0``; bin counts keep their own bins.

    For a contact law other than the harmonic one (module docstring) the
    eigenrates and per-packing counts need the per-packing k_eff / k
    (``contact_stiffness(pressure, packing)`` of ``modes.nc``,
    ``packing_contact_stiffness`` of a ``dos.nc`` of counts), ``dos.nc``'s
    per-pressure counts its mean ``contact_stiffness(pressure)``; packings
    without a finite k_eff are left out.

    Raises
    ------
    AnalysisError
        A variable the source needs is missing (k_eff at alpha != 2 among
        them), or ``beta`` is not in it.
    """
    if "eigenrate" in ds.variables:
        sel, s = _eigenrates(ds, beta)
        dz = distance_to_jamming(sel, distance)
        k_eff = effective_stiffness(sel)
        valid = np.isfinite(s).any(axis=2) & np.isfinite(dz)
        if k_eff is not None:
            valid &= np.isfinite(k_eff)
        edges = dos_bin_range(np.where(valid[..., None], s, np.nan), n_bins, s_range)
        pressures = sel["pressure"].values
        return DosSource("eigenrates", pressures, valid,
                         lambda idx: _dos_of(s, resample_packings(valid, None) if idx is None else idx, pressures,
                                             dz, edges, k_eff))
    if all(name in ds.variables for name in PACKING_COUNTS):
        sel = select_beta(ds, beta)
        cnt = np.nan_to_num(sel[PACKING_COUNTS[0]].transpose("pressure", "packing", "s").values.astype(float))
        n_modes = np.nan_to_num(sel[PACKING_COUNTS[1]].transpose("pressure", "packing").values.astype(float))
        dz = _per_packing_distance(sel, distance)
        k_eff = _packing_stiffness(sel)
        valid = (n_modes > 0) & np.isfinite(dz)
        if k_eff is not None:
            valid &= np.isfinite(k_eff)
        pressures = sel["pressure"].values
        bins = xr.Dataset(coords={"s": sel["s"].values, "s_lower": ("s", sel["s_lower"].values),
                                  "s_upper": ("s", sel["s_upper"].values)})
        return DosSource("packing counts", pressures, valid,
                         lambda idx: _counts_of(cnt, n_modes, resample_packings(valid, None) if idx is None else idx,
                                                pressures, dz, bins, k_eff))
    require_variables(ds, ("dos", "mode_count", "delta_z"), "dos_collapse of a dos.nc dataset")
    dos0 = select_beta(ds, beta).drop_dims("packing", errors="ignore").transpose("pressure", "s")
    if effective_stiffness(dos0) is None and CONTACT_STIFFNESS in dos0.variables:
        dos0 = dos0.drop_vars(CONTACT_STIFFNESS)   # read as harmonic: nothing to rescale (dos_natural_units)
    dos0 = dos0.assign_coords(delta_z=("pressure", distance_to_jamming(dos0, distance)))
    return DosSource("pressure counts", dos0["pressure"].values, None, lambda idx: dos0)


def dos_collapse(modes: xr.Dataset, *, beta=1.0, n_bins=40, s_range=None, s_max=0.1, plateau_x_min=10.0,
                 min_count=5, n_bootstrap=100, seed=0, distance="z-4", pressures="all", Delta_grid=None,
                 lambda_grid=None, min_overlap=0.3, max_quality=10.0, min_plateau_points=3, regrid=True,
                 grid_radius=3, xatol=1e-4) -> DosCollapse:
    """Fit Delta' and lambda' of the relaxational density of states (sec. IV B, eq. dos).

    D(s) per pressure is re-binned from the eigenrates of ``modes.nc`` with
    :func:`pipeline.datasets.density_of_states` on ``n_bins`` log bins over
    ``s_range`` (default: the range of all eigenrates). Rescaled curves:
    ``y = log10[s^Delta' D(s)]`` against ``x = log10[s / Delta z^lambda']``,
    using bins with at least ``min_count`` modes and ``s tau0 <= s_max`` (the
    band at s tau0 ~ 1 does not scale); errors are Poisson,
    ``dy = 1 / (sqrt(count) ln 10)``. For a contact law other than the
    harmonic one s and D are in the units tau_eff of each pressure's mean
    k_eff (module docstring, :func:`dos_natural_units`), and so are ``s_max``
    and ``plateau_x_min``; the stored ``dos`` keeps ``s tau0`` with the
    coordinate ``contact_stiffness(pressure)``.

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
    minimiser cannot dodge the flatness condition. Grid search (batched) then
    Nelder-Mead; bootstrap over packings within each pressure, each replicate
    repeating the grid search on the points within ``grid_radius`` steps of
    the optimum (``None``: the whole grid) when ``regrid`` (default;
    restarting from the optimum instead gave errors about 1.5 times too small
    on synthetic data; replicates use ten times Nelder-Mead's tolerance
    ``xatol``). ``distance`` and ``pressures`` as in
    :func:`pipeline.analysis.gstar.collapse_exponents` (with ``"sqrt_p"``
    lambda' is the exponent of ``(p/k)^(1/2)``). Paper: Delta' = 0.47(5),
    lambda' = 1.9(1).

    ``modes`` may instead be a ``dos.nc``-style dataset of bin counts (the
    only D(s) at sizes where not all modes can be computed: spectrum
    slicing). Three sources, one analysis (:func:`dos_source`): the
    eigenrates of ``modes.nc`` (binned here), per-packing bin counts
    (``packing_mode_count`` and ``packing_n_modes``, :data:`PACKING_COUNTS`:
    resampled like the eigenrates, so the bootstrap is the same and, on the
    bins of the eigenrates, the fit is identical), or only the ensemble's
    counts per pressure (``mode_count``, ``delta_z``, the committed
    ``dos.nc``): then no bootstrap is possible and the statistical errors are
    NaN. ``n_bins`` and ``s_range`` apply to eigenrates only (counts keep
    their bins).

    Raises
    ------
    AnalysisError
        Fewer than two pressures with points, or fewer than
        ``min_plateau_points`` plateau points at the optimum.
    CollapseError
        Best objective above ``max_quality``.
    """
    keep_p = np.flatnonzero(pressure_subset(modes["pressure"].values, pressures))
    src = dos_source(modes.isel(pressure=keep_p), beta=beta, distance=distance, n_bins=n_bins, s_range=s_range)
    if src.valid is None:
        n_bootstrap = 0
    pressures_p = src.pressures
    dos0 = src.binned(None)
    Delta_grid = np.linspace(0.0, 1.0, 11) if Delta_grid is None else np.asarray(Delta_grid, float)
    lambda_grid = np.linspace(0.6, 4.0, 18) if lambda_grid is None else np.asarray(lambda_grid, float)
    grids = (Delta_grid, lambda_grid)

    def prepared(dos):
        """The rescalable family of a binned D(s) and the log10 of its mean distances."""
        dzm = dos["delta_z"].values
        with np.errstate(invalid="ignore", divide="ignore"):
            ldz = np.where(dzm > 0, np.log10(np.where(dzm > 0, dzm, 1.0)), np.nan)
        fam = _dos_family(dos, s_max, min_count)
        fam.valid = fam.valid & np.isfinite(ldz)[:, None]
        return fam, np.where(np.isfinite(ldz), ldz, 0.0)

    dzm = dos0["delta_z"].values
    curves, _ = _dos_curves(dos0, dzm, 0.5, 2.0, s_max, min_count, plateau_x_min)
    if sum(c.x.size >= 3 for c in curves) < 2:
        raise AnalysisError(f"dos_collapse needs at least two pressures with 3 bins of >= {min_count} modes "
                            f"below s = {s_max:g} at beta = {beta:g}")
    fam0, ldz0 = prepared(dos0)
    best = minimise_collapse(_dos_terms(fam0, ldz0, plateau_x_min, min_plateau_points), grids,
                             min_overlap=min_overlap, xatol=xatol)
    curves, plateau = _dos_curves(dos0, dzm, *best.params, s_max, min_count, plateau_x_min)
    hh = houdayer_hartmann_terms(curves)
    flat = _flatness_terms(plateau)
    check_inside_grid(best.params, grids, ("Delta'", "lambda'"), "D(s)")
    if flat.n_terms < min_plateau_points:
        raise AnalysisError(f"dos_collapse: only {flat.n_terms} plateau points (s / Delta z^lambda' >= "
                            f"{plateau_x_min:g}, s <= {s_max:g}); need {min_plateau_points}")
    if best.quality > max_quality:
        raise CollapseError(f"D(s) does not collapse: best objective {best.quality:.3g} > {max_quality:g} "
                            f"(Delta' = {best.params[0]:.3g}, lambda' = {best.params[1]:.3g})")
    # bootstrap: every replicate re-binned, then all minimised together (local grid, then compass search)
    rng = as_generator(seed)
    reps_in = [prepared(src.binned(resample_packings(src.valid, rng))) for _ in range(n_bootstrap)]
    minima = iter(())
    if reps_in:
        stack = ScalingFamily.stack([r[0] for r in reps_in])
        ldzs = np.stack([r[1] for r in reps_in])

        def batch(rows, points):
            terms = _dos_terms(stack.take(rows, new_axis=True), ldzs[rows][:, None, :], plateau_x_min,
                               min_plateau_points)(points)
            return objective_value(terms, min_overlap)

        params, values = minimise_batch(batch, grids, np.tile(best.params, (n_bootstrap, 1)),
                                        radius=grid_radius if regrid else 0, min_step=10 * xatol)
        minima = replicate_minima(params, values)
    reps, failed = bootstrap_collapse(lambda _rng: next(minima), n_bootstrap, rng, max_quality, grids, "D(s)")
    res = DosCollapse(
        Delta_prime=bootstrap_estimate(best.params[0], reps[:, 0]),
        lambda_prime=bootstrap_estimate(best.params[1], reps[:, 1]), quality=best.quality,
        collapse_quality=hh.chi2 / hh.n_terms if hh.n_terms else float("nan"),
        flatness=flat.chi2 / flat.n_terms, n_plateau_points=flat.n_terms, beta=float(beta), s_max=float(s_max),
        plateau_x_min=float(plateau_x_min), dos=dos0,
        delta_z=xr.DataArray(dzm, dims="pressure", coords={"pressure": pressures_p}),
        bootstrap=reps, n_failed_replicates=failed, distance=distance, pressures=pressures, source=src.kind)
    logger.info("D(s) collapse (%s, %s, s <= %g): Delta' = %s, lambda' = %s, objective %.3g", distance, pressures,
                s_max, res.Delta_prime, res.lambda_prime, res.quality)
    return res


# --------------------------------------------------------------------------- non-affinity (eq. Gamma, eq. nonaff)

@dataclass(frozen=True)
class NonaffinityCollapse:
    """Fit of eq. nonaff: ``1/(Gamma^2 p/k) = c + A (s tau0 / (p/k))^slope``.

    Collapse quality, judged as the paper's Fig. 6 does (one packing per
    pressure, no ensemble average), so that it does not grow with the number
    of packings: ``collapse_quality`` is the median over packing indices k of
    the Houdayer-Hartmann S across pressures of the k-th packings
    (``packing_qualities``); ``dex_spread`` is the typical spread between
    pressures, in decades of y, of the per-pressure binned means
    (``pooled_quality``, the S of those ensemble means, grows with the sample
    size for any collapse that is not exact and is given for information).

    ``constant_resolved`` is False when the fitted ``c`` is below a tenth of
    the smallest binned ``y`` (the data do not reach the plateau x < c, e.g.
    without the pre-stress term, which is what produces c): the constant's
    error is then NaN and its value only an upper bound of order that ``y``.
    ``plateau_modes`` counts, per packing, the modes with ``s tau0 < p/k``
    (x < 1: where eq. nonaff's plateau lies when c ~ 1). ``prestress`` is the
    modes dataset's pre-stress flag (None when it does not say).

    For a contact law other than the harmonic one (module docstring) y, c and
    A are those of ``1/(Gamma^2 p/k_eff)`` (x is unchanged, and so is the
    count ``plateau_modes``: x < 1 is ``s tau_eff < p/k_eff``), the cut was
    ``s tau_eff <= s_max``, and ``contact_stiffness`` holds the ensemble-mean
    k_eff / k of each pressure's packings (None: harmonic).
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
    packing_qualities: np.ndarray = field(default_factory=lambda: np.empty(0), repr=False)
    dex_spread: float = float("nan")
    pooled_quality: float = float("nan")
    plateau_modes: xr.DataArray | None = field(default=None, repr=False)
    prestress: bool | None = None
    n_packings: int = 0
    variants: VariantTable | None = field(default=None, repr=False)
    contact_stiffness: xr.DataArray | None = field(default=None, repr=False)

    @property
    def crossover(self) -> float:
        """``x_c = (c/A)^(1/slope)``: where the plateau c meets the power law (in s tau0 / (p/k))."""
        return float((self.constant.value / self.amplitude.value) ** (1.0 / self.slope.value))


def _nonaff_points(ds, idx_per_p, pressures, s_max, k_eff=None):
    """x, y of eq. nonaff and the pressure index of every slow mode of the packings ``idx_per_p[a]``.

    ``x = s tau0 / (p/k)``, ``y = 1/(Gamma^2 p/k)`` with ``s tau0 <= s_max``;
    with ``k_eff`` (pressure, packing) k_eff / k, alpha != 2 (module
    docstring): ``y = 1/(Gamma^2 p/k_eff)`` and ``s tau_eff <= s_max``, each
    mode with its packing's k_eff.
    """
    xs, ys, ps = [], [], []
    s = ds["eigenrate"].values
    g = ds["nonaffinity"].values
    for a, idx in enumerate(idx_per_p):
        p = float(pressures[a])
        sa, ga = s[a, idx].ravel(), g[a, idx].ravel()
        if k_eff is None:
            ok = np.isfinite(sa) & np.isfinite(ga) & (sa > 0) & (ga > 0) & (sa <= s_max)
            xs.append(sa[ok] / p)
            ys.append(1.0 / (ga[ok] ** 2 * p))
        else:   # k_eff / k of each mode's packing
            ka = np.broadcast_to(k_eff[a, idx][..., None], s[a, idx].shape).ravel()
            with np.errstate(invalid="ignore"):
                ok = np.isfinite(sa) & np.isfinite(ga) & (sa > 0) & (ga > 0) & (sa / ka <= s_max)
            xs.append(sa[ok] / p)
            ys.append(ka[ok] / (ga[ok] ** 2 * p))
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


def _pressure_curves(x, y, pa, n_pressures, edges, min_per_bin):
    """Per pressure: the binned mean log10 y (Curve) on the common bins; None where too few points."""
    out = []
    for a in range(n_pressures):
        m = pa == a
        if m.sum() >= min_per_bin:
            xm, ym, em, _ = _binned_log_mean(x[m], y[m], edges, min_per_bin)
            out.append(Curve.clean(xm, ym, em))
        else:
            out.append(None)
    return out


def _dex_spread(curves, edges):
    """Root mean square over bins (with >= 2 pressures) of the standard deviation across pressures of log10 y."""
    nb = edges.size - 1
    table = np.full((len(curves), nb), np.nan)
    for a, c in enumerate(curves):
        if c is None or c.x.size == 0:
            continue
        b = np.clip(np.digitize(c.x, edges) - 1, 0, nb - 1)
        table[a, b] = c.y
    n = np.isfinite(table).sum(axis=0)
    table = table[:, n >= 2]
    sd = np.nanstd(table, axis=0, ddof=1) if table.size else np.empty(0)
    return float(np.sqrt(np.mean(sd**2))) if sd.size else float("nan")


def nonaffinity_collapse(modes: xr.Dataset, *, beta=1.0, s_max=0.1, n_bins=24, min_per_bin=5, n_bootstrap=100,
                         seed=0, max_quality=10.0, packings=None, packing_bins=12,
                         packing_min_per_bin=3, pressures="all") -> NonaffinityCollapse:
    """Collapse of the non-affinity Gamma_n (eq. Gamma) according to eq. nonaff (sec. IV B, Fig. 6).

    Each mode gives ``x = s_n tau0 / (p/k)`` and ``y = 1 / (Gamma_n^2 p/k)``, ``p``
    the pressure coordinate, for the slow modes ``s_n tau0 <= s_max`` (eq. nonaff
    is the small-s limit of eq. dispersion00; the band at s tau0 ~ 1 does not
    scale with p). ``log10 y`` is averaged on common log bins of x
    (geometric mean; error: standard error). The collapse is judged as in
    the paper's Fig. 6, one packing per pressure: for each packing index k the
    Houdayer-Hartmann S across pressures of the binned curves of the k-th
    packings, and ``collapse_quality`` their median (independent of how many
    packings there are; :class:`CollapseError` above ``max_quality``). The
    fit of ``y = c + A x^slope`` uses the bins pooled over pressures and
    packings (weighted least squares in log10 y; paper: slope one, ``c`` of
    order one, from the pre-stress term c p/k of eq. dispersion00). Errors:
    bootstrap over packings within each pressure.

    Parameters
    ----------
    modes : Dataset
        ``modes.nc``-like (``eigenrate``, ``nonaffinity``); for the plateau,
        modes computed with the pre-stress term (``modes_prestress.nc``).
    packings : int, optional
        Use only the first ``packings`` packings of each pressure (the paper
        shows one per pressure).
    packing_bins, packing_min_per_bin : int
        The coarser common bins (over the same x range) and the minimum count
        per bin of the one-packing-per-pressure curves of ``collapse_quality``
        (one packing has far fewer slow modes than the ensemble).

    For a contact law other than the harmonic one (module docstring):
    ``y = 1/(Gamma_n^2 p/k_eff)`` with the k_eff of each mode's packing,
    ``x = s_n tau_eff / (p/k_eff)`` (= ``s_n tau0 / (p/k)``) and the slow
    modes ``s_n tau_eff <= s_max``; packings without a finite k_eff are left
    out.

    Raises
    ------
    AnalysisError
        Too few slow modes or populated bins, or alpha != 2 without the
        per-packing ``contact_stiffness`` (k_eff).
    CollapseError
        ``collapse_quality`` above ``max_quality``.
    """
    require_variables(modes, ("eigenrate", "nonaffinity"), "nonaffinity_collapse")
    ds = select_beta(modes, beta).transpose("pressure", "packing", "mode")
    # a pressure subset (pipeline.analysis.selection.pressure_subset): c moves with which pressures
    # contribute modes with s < p, so the subsets are variants of its systematic error (issue 23)
    ds = ds.isel(pressure=np.flatnonzero(pressure_subset(ds["pressure"].values, pressures)))
    if packings is not None:
        ds = ds.isel(packing=slice(0, int(packings)))
    pressures = ds["pressure"].values.astype(float)
    valid = np.isfinite(ds["eigenrate"].values).any(axis=2) & np.isfinite(ds["nonaffinity"].values).any(axis=2)
    k_eff = effective_stiffness(ds)   # None: harmonic, nothing is rescaled
    if k_eff is not None:
        valid &= np.isfinite(k_eff)
    unit, stiff = ("", "p") if k_eff is None else (" tau_eff", "p/k_eff")
    idx0 = resample_packings(valid, None)
    x, y, pa = _nonaff_points(ds, idx0, pressures, s_max, k_eff)
    if x.size < 4 * min_per_bin:
        raise AnalysisError(f"nonaffinity_collapse: only {x.size} modes with finite positive Gamma and "
                            f"0 < s{unit} <= {s_max:g}")
    lx = np.log10(x)
    edges = np.linspace(lx.min(), lx.max() + 1e-9, n_bins + 1)
    curves = _pressure_curves(x, y, pa, pressures.size, edges, min_per_bin)
    if sum(c is not None and c.x.size >= 2 for c in curves) < 2:
        raise AnalysisError("nonaffinity_collapse needs at least two pressures with two populated bins")
    pooled = objective_value(houdayer_hartmann_terms([c for c in curves if c is not None]), 0.0)
    spread = _dex_spread(curves, edges)
    per_packing = []
    pedges = np.linspace(edges[0], edges[-1], packing_bins + 1)
    for k in range(valid.shape[1]):
        rows = [np.array([k]) if valid[a, k] else np.empty(0, int) for a in range(pressures.size)]
        if sum(r.size for r in rows) < 2:
            continue
        xk, yk, pk = _nonaff_points(ds, rows, pressures, s_max, k_eff)
        ck = [c for c in _pressure_curves(xk, yk, pk, pressures.size, pedges, packing_min_per_bin) if c is not None]
        if sum(c.x.size >= 2 for c in ck) >= 2:
            per_packing.append(objective_value(houdayer_hartmann_terms(ck), 0.0))
    per_packing = np.array(per_packing, float)
    quality = float(np.median(per_packing)) if per_packing.size else pooled
    if quality > max_quality:
        raise CollapseError(f"1/(Gamma^2 {stiff}) against s/p does not collapse: median Houdayer-Hartmann S of one "
                            f"packing per pressure = {quality:.3g} > {max_quality:g} (spread between pressures "
                            f"{spread:.2g} decades)")
    xm, ym, em, n = _binned_log_mean(x, y, edges, min_per_bin)
    start = np.array([np.nanmin(ym), 0.0, 1.0])
    p0 = _fit_nonaff(xm, ym, em, start)
    rng = as_generator(seed)
    reps = []
    # with one packing per pressure every replicate is the data itself: no bootstrap error (NaN)
    for _ in range(n_bootstrap if valid.sum(axis=1).max() > 1 else 0):
        xb, yb, _ = _nonaff_points(ds, resample_packings(valid, rng), pressures, s_max, k_eff)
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
    long_name = ("binned log10[1/(Gamma^2 p/k)] against log10[s tau0/(p/k)]" if k_eff is None else
                 "binned log10[1/(Gamma^2 p/k_eff)] against log10[s tau_eff/(p/k_eff)]")
    binned = xr.Dataset({"log10_y": ("bin", ym), "log10_y_error": ("bin", em), "count": ("bin", n)},
                        coords={"log10_x": ("bin", xm)}, attrs={"long_name": long_name})
    s_all = ds["eigenrate"].values
    below = np.where(valid, (np.isfinite(s_all) & (s_all > 0) & (s_all < pressures[:, None, None])).sum(axis=2),
                     -1).astype(float)
    plateau_modes = xr.DataArray(np.where(below >= 0, below, np.nan), dims=("pressure", "packing"),
                                 coords={"pressure": pressures}, attrs={"long_name": "modes with s tau0 < p/k"})
    flag = modes.attrs.get("prestress")
    stiffness = None if k_eff is None else xr.DataArray(
        _mean_stiffness(k_eff, idx0), dims="pressure", coords={"pressure": pressures},
        attrs={"long_name": "ensemble mean k_eff / k of the packings used"})
    return NonaffinityCollapse(
        c, A, bootstrap_estimate(p0[2], reps[:, 2]), quality, float(beta), float(s_max), resolved, binned, reps,
        packing_qualities=per_packing, dex_spread=spread, pooled_quality=float(pooled), plateau_modes=plateau_modes,
        prestress=None if flag is None else bool(int(flag)), n_packings=int(valid.sum()),
        contact_stiffness=stiffness)


# --------------------------------------------------------------------------- mode viscosities (text after eq. J)

@dataclass(frozen=True)
class ModeViscosityStatistics:
    """Distribution of eta_n and its rank correlation with s_n (per pressure and pooled).

    The correlation is judged by its size, not its significance: with 10^5
    modes any nonzero rho is "significant". ``threshold`` is the ``|rho|`` below
    which eta_n and s_n count as uncorrelated (default 0.1, Cohen's
    conventional boundary of a small effect); ``uncorrelated`` says whether
    the pooled rho plus two standard errors stays below it.
    """

    histogram: xr.DataArray
    median: xr.DataArray
    log10_spread: xr.DataArray
    spearman: xr.DataArray
    spearman_error: xr.DataArray
    permutation_p: xr.DataArray
    spearman_pooled: Estimate
    threshold: float = 0.1

    @property
    def uncorrelated(self) -> bool:
        """``|rho| + 2 error < threshold`` for the pooled Spearman correlation."""
        rho = self.spearman_pooled
        err = rho.error if math.isfinite(rho.error) else 0.0
        return bool(abs(rho.value) + 2 * err < self.threshold)


def _weighted_midranks(order, w):
    """Mid-ranks of points repeated ``w`` times (bootstrap multiplicities), given their ascending ``order``."""
    ranks = np.empty(w.size)
    c = np.cumsum(w[order])
    ranks[order] = c - (w[order] - 1) / 2.0
    return ranks


def _weighted_spearman(order_x, order_y, w):
    """Spearman correlation of a sample in which point i appears ``w[i]`` times (ties only among copies)."""
    keep = w > 0
    rx, ry = _weighted_midranks(order_x, w), _weighted_midranks(order_y, w)
    W = w.sum()
    mx, my = (w * rx).sum() / W, (w * ry).sum() / W
    dx, dy = np.where(keep, rx - mx, 0.0), np.where(keep, ry - my, 0.0)
    den = math.sqrt(float((w * dx * dx).sum() * (w * dy * dy).sum()))
    return float((w * dx * dy).sum() / den) if den > 0 else float("nan")


def _bootstrap_spearman(s, eta, pack, n_bootstrap, rng):
    """Bootstrap replicates of Spearman(s, eta) with packings (labels ``pack``) resampled with replacement.

    A packing drawn j times contributes its modes with multiplicity j; the
    ranks of the replicate are the mid-ranks of that weighted sample
    (:func:`_weighted_midranks`), computed from one sort of the data, so a
    replicate costs O(n) instead of a new ranking.
    """
    labels, inverse = np.unique(pack, return_inverse=True)
    order_s, order_e = np.argsort(s, kind="stable"), np.argsort(eta, kind="stable")
    reps = []
    for _ in range(n_bootstrap):
        counts = np.bincount(rng.integers(0, labels.size, labels.size), minlength=labels.size)
        reps.append(_weighted_spearman(order_s, order_e, counts[inverse].astype(float)))
    return np.array(reps)


def mode_viscosity_statistics(modes: xr.Dataset, *, beta=1.0, n_bins=30, n_bootstrap=100, n_permutations=200,
                              seed=0, threshold=0.1) -> ModeViscosityStatistics:
    """Distribution of the mode viscosities eta_n and their (lack of) correlation with s_n.

    The paper assumes (text after eq. J) that eta_n is random, independent of
    s_n, with a typical value k tau0. Per pressure: the histogram of
    ``log10 eta_n`` (probability density per decade on common bins), the median
    and the standard deviation of ``log10 eta_n``, and the Spearman rank
    correlation between eta_n and s_n with a bootstrap error (packings
    resampled with replacement) and a two-sided permutation
    p-value (eta_n shuffled). Modes with non-finite or non-positive eta_n
    (modes not coupling to shear) are dropped. ``threshold``: the effect size
    below which the correlation counts as negligible
    (:class:`ModeViscosityStatistics`). For a contact law other than the
    harmonic one the rates are ``s_n tau_eff`` of each mode's packing (module
    docstring), in the correlations per pressure and pooled; eta_n is
    unchanged (``eta / (k_eff tau_eff) = eta / (k tau0)``), and packings
    without a finite k_eff are left out.

    Raises
    ------
    AnalysisError
        Fewer than ten usable modes, or alpha != 2 without the per-packing
        ``contact_stiffness`` (k_eff).
    """
    require_variables(modes, ("eigenrate", "mode_viscosity"), "mode_viscosity_statistics")
    ds = select_beta(modes, beta).transpose("pressure", "packing", "mode")
    s = ds["eigenrate"].values.astype(float)
    eta = ds["mode_viscosity"].values.astype(float)
    k_eff = effective_stiffness(ds)
    if k_eff is not None:   # s tau_eff = s tau0 / (k_eff / k) of each packing; NaN k_eff: the packing drops out
        s = s / k_eff[..., None]
    ok = np.isfinite(s) & np.isfinite(eta) & (s > 0) & (eta > 0)
    if ok.sum() < 10:
        raise AnalysisError(f"mode_viscosity_statistics: only {int(ok.sum())} modes with finite positive eta_n")
    le_all = np.log10(eta[ok])
    edges = np.linspace(le_all.min(), le_all.max() + 1e-9, n_bins + 1)
    rng = as_generator(seed)
    n_p = s.shape[0]
    pack_of = np.broadcast_to(np.arange(s.shape[0] * s.shape[1]).reshape(s.shape[:2])[..., None], s.shape)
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
        reps = _bootstrap_spearman(sa, le, pack_of[a][m], n_bootstrap, rng)
        rho_err[a] = np.std(reps, ddof=1) if reps.size > 1 else np.nan
        rs, re = rankdata(sa), rankdata(le)
        rs, re = rs - rs.mean(), re - re.mean()
        norm = math.sqrt(np.sum(rs * rs) * np.sum(re * re))
        perm = np.array([np.sum(rs * rng.permutation(re)) / norm for _ in range(n_permutations)])
        pval[a] = (1 + np.sum(np.abs(perm) >= abs(rho[a]))) / (1 + n_permutations) if n_permutations else np.nan
    pooled = spearman(s[ok], eta[ok])
    reps = _bootstrap_spearman(s[ok], eta[ok], pack_of[ok], n_bootstrap, rng)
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
        spearman_pooled=bootstrap_estimate(pooled, reps), threshold=float(threshold))
