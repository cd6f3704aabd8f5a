r"""The natural units of a contact law other than the harmonic one: k_eff and tau_eff (issue 26).

For the contact potential ``V = (k / alpha) delta^alpha`` the stiffness of a
contact is ``dF/d delta = (alpha - 1) k delta^(alpha - 2)``. At alpha = 2 (the
paper's harmonic disks, eqn:V) it is k for every contact, and the paper's
units, k and ``tau0 = b_par / k``, are the natural ones. At alpha != 2
(Hertzian contacts: alpha = 5/2) the contacts stiffen with their overlap; near
jamming, where delta -> 0, k is no longer a scale of the response, and the
moduli and time scales pick up powers of the pressure that have nothing to do
with the critical point. The natural units are then, per packing,

* ``k_eff = < (alpha - 1) k delta^(alpha - 2) >``, the mean over the contacts
  of the non-rattlers of the normal stiffness that K of eqn:KandB holds
  (:func:`pipeline.packing.contact_stiffness`), stored per packing by the
  response tasks as the ``contact_stiffness`` coordinate of the datasets
  (:data:`pipeline.datasets.CONTACT_STIFFNESS`);
* ``tau_eff = b_par / k_eff = tau0 k / k_eff``, the relaxation time of an
  isolated contact of stiffness k_eff (the damping law of eqn:R stays linear).

The analyses rescale with them (:func:`effective_stiffness` gives k_eff / k):

* moduli: ``G / k -> G / k_eff`` (G', G'', G0, G_inf);
* frequencies: ``omega tau0 -> omega tau_eff = omega tau0 (k / k_eff)``; in a
  collapse of ensemble means this shifts each pressure's log omega by
  ``-log10 <k_eff / k>`` (:func:`ensemble_stiffness`);
* viscosities are unchanged: ``eta / (k_eff tau_eff) = eta / (k tau0)``, since
  ``k_eff tau_eff = b_par = k tau0``;
* times: ``tau* / tau0 -> tau* / tau_eff = (eta0 / G0) k_eff / (k tau0)``;
* pressure: ``p / k -> p / k_eff``: the distance ``(p/k)^(1/2)`` becomes
  ``(p / k_eff)^(1/2)``, which is proportional to the typical overlap in every
  contact law (``p ~ k_eff delta``), as ``(p/k)^(1/2)`` is for harmonic disks.

The scaling argument expects the exponents in Delta z to be the harmonic ones
in these units; the report of a Hertzian study says whether they are.

At alpha = 2, ``k_eff = k`` and ``tau_eff = tau0`` exactly: a harmonic dataset
(no ``contact_exponent`` attribute, :func:`pipeline.datasets.contact_law_attributes`)
is not rescaled at all, so every harmonic number stays bit for bit what it was.

Examples
--------
>>> import numpy as np, xarray as xr
>>> ds = xr.Dataset(coords={"pressure": [1e-3, 1e-4], "packing": [0, 1],
...                         "contact_stiffness": (("pressure", "packing"), [[0.3, 0.5], [0.1, 0.1]])},
...                 attrs={"contact_exponent": 2.5})
>>> effective_stiffness(ds).tolist()
[[0.3, 0.5], [0.1, 0.1]]
>>> ensemble_stiffness(ds).tolist()
[0.4, 0.1]
>>> effective_stiffness(xr.Dataset()) is None   # harmonic: nothing to rescale
True
"""

from __future__ import annotations

import numpy as np

from pipeline.datasets import CONTACT_STIFFNESS
from pipeline.errors import AnalysisError
from pipeline.packing import CONTACT_EXPONENT

__all__ = ["CONTACT_STIFFNESS", "contact_exponent_of_dataset", "common_contact_exponent", "effective_stiffness",
           "ensemble_stiffness", "critical_time", "critical_frequency_window"]
#: The harmonic contact exponent (:data:`pipeline.packing.CONTACT_EXPONENT`), whose datasets are not rescaled.



def contact_exponent_of_dataset(ds) -> float:
    """The contact exponent alpha of a dataset: its ``contact_exponent`` attribute, 2 (harmonic) without one.

    Raises
    ------
    AnalysisError
        The attribute holds several values (a merge of studies of different
        contact laws), which no analysis can put in one set of units.
    """
    value = ds.attrs.get("contact_exponent", CONTACT_EXPONENT)
    try:
        return float(value)
    except (TypeError, ValueError):
        raise AnalysisError(f"the dataset mixes contact laws (contact_exponent = {value!r}): "
                            "analyse each law on its own") from None


def common_contact_exponent(**datasets) -> float:
    """The contact exponent alpha that the named datasets share (None entries skipped).

    An analysis that combines two datasets (``modes.nc`` with ``gstar.nc``)
    puts both in the units of one contact law.

    Raises
    ------
    AnalysisError
        Two of them are of different contact laws (or one mixes laws).

    Examples
    --------
    >>> import xarray as xr
    >>> common_contact_exponent(modes=xr.Dataset(attrs={"contact_exponent": 2.5}),
    ...                         gstar=xr.Dataset(attrs={"contact_exponent": 2.5}))
    2.5
    >>> common_contact_exponent(modes=xr.Dataset(), gstar=None)   # harmonic
    2.0
    """
    alphas = {name: contact_exponent_of_dataset(ds) for name, ds in datasets.items() if ds is not None}
    if len(set(alphas.values())) > 1:
        listed = ", ".join(f"{name} alpha = {alpha:g}" for name, alpha in alphas.items())
        raise AnalysisError(f"the datasets are of different contact laws ({listed}): analyse the datasets of one "
                            "study together")
    return next(iter(alphas.values()), float(CONTACT_EXPONENT))


def effective_stiffness(ds):
    """k_eff / k per packing, a float array shaped like the ``contact_stiffness`` coordinate; None if harmonic.

    None means: nothing to rescale (alpha = 2, k_eff = k exactly), and the
    callers leave their arrays untouched.

    Raises
    ------
    AnalysisError
        alpha != 2 but the dataset has no ``contact_stiffness`` coordinate
        (a dataset written before k_eff was stored: run the study again), or
        it holds a value that is not finite and positive where the packing
        has results.
    """
    alpha = contact_exponent_of_dataset(ds)
    if alpha == CONTACT_EXPONENT:
        return None
    if CONTACT_STIFFNESS not in ds.coords and CONTACT_STIFFNESS not in ds.variables:
        raise AnalysisError(f"a dataset of contact exponent alpha = {alpha:g} needs the per-packing "
                            f"{CONTACT_STIFFNESS} coordinate (k_eff) to be analysed in its natural units; "
                            "it has none (made before k_eff was stored: run the study again)")
    k_eff = np.asarray(ds[CONTACT_STIFFNESS].values, float)
    bad = np.isfinite(k_eff) & ~(k_eff > 0)
    if bad.any():
        raise AnalysisError(f"{CONTACT_STIFFNESS} must be positive, got {k_eff[bad].ravel()[0]!r}")
    return k_eff


def ensemble_stiffness(ds):
    """The ensemble mean k_eff / k per pressure (NaN-aware over packings; axis 1), None if harmonic.

    The collapse of ensemble-mean curves shifts each pressure's ``log10 omega``
    by ``-log10`` of it (module docstring).
    """
    k_eff = effective_stiffness(ds)
    if k_eff is None:
        return None
    out = np.full(k_eff.shape[0], np.nan)
    rows = np.isfinite(k_eff).any(axis=1)
    out[rows] = np.nanmean(k_eff[rows], axis=1)
    return out


def critical_time(eta0, g0, k_eff=None):
    """``(tau*, kbar)`` of one pressure's packings: tau* in the natural time unit, kbar = <k_eff / k>.

    Harmonic (``k_eff`` None): ``tau* / tau0 = <eta0> / <G0>`` (eq. eta0 over
    eq. G0) and kbar = 1.0 exactly, the operations the analyses did before
    k_eff existed. Otherwise ``tau* / tau_eff = <eta0 / (k tau0)> / <G0 / k_eff>``
    (G0 / k_eff per packing; the viscosity needs no rescaling, module
    docstring) and kbar the NaN-aware mean of ``k_eff``; ``tau* / tau0`` is
    then ``tau* / tau_eff / kbar``.

    Parameters
    ----------
    eta0, g0 : array_like
        Per packing, in ``k tau0`` and ``k``.
    k_eff : array_like, optional
        k_eff / k of the same packings (:func:`effective_stiffness` of that pressure).

    Examples
    --------
    >>> critical_time([10.0, 30.0], [0.1, 0.1])
    (200.0, 1.0)
    >>> critical_time([10.0, 30.0], [0.001, 0.003], [0.01, 0.03])
    (200.0, 0.02)
    """
    if k_eff is None:
        return float(np.nanmean(eta0) / np.nanmean(g0)), 1.0
    k_eff = np.asarray(k_eff, float)
    return float(np.nanmean(eta0) / np.nanmean(np.asarray(g0, float) / k_eff)), float(np.nanmean(k_eff))


def critical_frequency_window(tau_star, kbar, fractions):
    """``(lo, hi)`` in omega tau0 of the window ``(tau*/tau)^-b <= omega tau <= (tau*/tau)^-a`` of the critical regime.

    ``tau_star`` and ``kbar`` as :func:`critical_time` gives them (tau = tau0,
    kbar = 1 for harmonic contacts, whose window ``tau*^-b <= omega tau0 <=
    tau*^-a`` is then computed by the same operations as before; tau =
    tau_eff otherwise, ``omega tau0 = kbar omega tau_eff``); ``fractions`` is
    ``(a, b)``.

    Examples
    --------
    >>> critical_frequency_window(1e4, 1.0, (0.25, 0.75))
    (0.001, 0.1)
    >>> [round(w, 12) for w in critical_frequency_window(1e4, 0.01, (0.25, 0.75))]
    [1e-05, 0.001]
    """
    return kbar * tau_star ** -fractions[1], kbar * tau_star ** -fractions[0]
