"""The study datasets as the analyses read them: a beta slice, required variables, Delta z.

Every analysis of :mod:`pipeline.analysis` starts from the merged datasets of
:mod:`pipeline.datasets` (``gstar.nc``, ``modes.nc``, ``dos.nc``) and picks
one damping ratio beta, checks that the variables it needs are there and
reads the per-packing excess coordination Delta z (a coordinate over
(pressure, packing), not a dimension; ``gstar.nc`` stores z - 4). Missing
inputs raise :class:`~pipeline.errors.AnalysisError`, so a report can say
what was missing.

The analysis variants behind the systematic errors (:mod:`pipeline.analysis.variants`)
choose here how the distance to jamming is measured (:data:`DISTANCES`,
:func:`distance_to_jamming`) and which pressures enter a fit
(:data:`pipeline.names.PRESSURE_SUBSETS`, :func:`pressure_subset`).
"""

from __future__ import annotations

import numpy as np

from pipeline.analysis.units import effective_stiffness
from pipeline.config import DELTA_Z_DEFINITIONS, PRESSURE_SUBSETS
from pipeline.dimension import DIM, dimension
from pipeline.errors import AnalysisError, InputError

__all__ = [
    "DISTANCES", "PRESSURE_SUBSETS", "dimension_of_dataset", "distance_to_jamming", "has_beta", "packing_delta_z",
    "pressure_subset", "require_variables", "select_beta",
]

#: How the distance to jamming of a packing is measured: the excess coordination
#: Delta z = z - 4 (as stored; z - z_c, z_c = 2d), Delta z = z - z_iso (z_iso = 4 - 2/N',
#: :meth:`pipeline.dimension.Dimension.z_isostatic`) (the config's
#: :data:`pipeline.names.DELTA_Z_DEFINITIONS`), or the square root of the pressure
#: (the paper's Delta z ~ (p/k)^(1/2)). The pressure subsets of the fit variants are
#: :data:`pipeline.names.PRESSURE_SUBSETS`: all pressures, or dropping the highest
#: pressure, the lowest, both, or the two highest.
DISTANCES = tuple(DELTA_Z_DEFINITIONS) + ("sqrt_p",)

#: Tolerances of matching a requested beta against the dataset's beta coordinate.
BETA_RTOL, BETA_ATOL = 1e-9, 1e-12


def has_beta(ds, beta) -> bool:
    """Whether ``ds`` (None for a missing dataset) has damping ratio ``beta`` in its beta coordinate.

    Examples
    --------
    >>> import xarray as xr
    >>> ds = xr.Dataset(coords={"beta": [0.0, 1.0]})
    >>> has_beta(ds, 1.0), has_beta(ds, 0.5), has_beta(None, 1.0)
    (True, False, False)
    """
    return ds is not None and "beta" in ds.coords and bool(
        np.isclose(ds["beta"].values.astype(float), beta, rtol=BETA_RTOL, atol=BETA_ATOL).any())


def select_beta(ds, beta, keep_dim=False):
    """The slice of ``ds`` at damping ratio ``beta`` (exact match required).

    Parameters
    ----------
    ds : Dataset or DataArray
        Returned unchanged when it has no ``beta`` dimension.
    beta : float
        The damping ratio (matched to relative tolerance ``BETA_RTOL``).
    keep_dim : bool
        Keep ``beta`` as a dimension of length one.

    Raises
    ------
    AnalysisError
        ``beta`` is not in the dataset.

    Examples
    --------
    >>> import xarray as xr
    >>> ds = xr.Dataset({"G0": ("beta", [1.0, 2.0])}, coords={"beta": [0.0, 1.0]})
    >>> float(select_beta(ds, 1.0)["G0"]), select_beta(ds, 1.0, keep_dim=True).sizes["beta"]
    (2.0, 1)
    """
    if "beta" not in ds.dims:
        return ds
    betas = ds["beta"].values.astype(float)
    hit = np.flatnonzero(np.isclose(betas, beta, rtol=BETA_RTOL, atol=BETA_ATOL))
    if hit.size == 0:
        raise AnalysisError(f"beta = {beta:g} is not in the dataset (betas: {', '.join(f'{b:g}' for b in betas)})")
    return ds.isel(beta=[int(hit[0])] if keep_dim else int(hit[0]))


def require_variables(ds, names, what):
    """Raise :class:`~pipeline.errors.AnalysisError` naming the ``names`` missing from ``ds`` (for ``what``)."""
    missing = [n for n in names if n not in ds.variables]
    if missing:
        raise AnalysisError(f"{what} needs the variables {', '.join(missing)}, missing from the dataset")


def packing_delta_z(ds):
    """The per-packing excess coordination Delta z of ``ds`` as a float array (pressure, packing)."""
    if "delta_z" not in ds.coords and "delta_z" not in ds.variables:
        raise AnalysisError("the dataset has no delta_z coordinate (per-packing excess coordination)")
    dz = np.asarray(ds["delta_z"].values, float)
    return dz


def distance_to_jamming(ds, definition="z-4"):
    """Per-packing distance to jamming, float array (pressure, packing), as :data:`DISTANCES` defines it.

    ``"z-4"`` is the stored ``delta_z``; ``"z-z_iso"`` adds ``z_c - z_iso = 2 (d - 1)/N'``
    (2/N' for disks; d from :func:`dimension_of_dataset`) with ``N'`` the
    ``n_particles`` coordinate (non-rattlers); ``"sqrt_p"`` is
    ``(p/k)^(1/2)`` of the ``pressure`` coordinate, wherever ``delta_z`` is
    finite, and ``(p/k_eff)^(1/2)`` for a contact law other than the harmonic
    one (:mod:`pipeline.analysis.units`). ``dos.nc`` has only the ensemble mean ``delta_z`` over pressure
    and gives a (pressure,) array (``"z-z_iso"`` needs an ``n_particles``
    coordinate there too).

    Examples
    --------
    >>> import xarray as xr
    >>> ds = xr.Dataset(coords={"pressure": [1e-2, 1e-4], "delta_z": (("pressure", "packing"), [[0.5], [0.05]]),
    ...                         "n_particles": (("pressure", "packing"), [[100.0], [200.0]])})
    >>> np.round(distance_to_jamming(ds, "z-z_iso").ravel(), 12).tolist()   # + 2/N'
    [0.52, 0.06]
    >>> distance_to_jamming(ds, "sqrt_p").ravel().tolist()
    [0.1, 0.01]
    """
    if definition not in DISTANCES:
        raise AnalysisError(f"unknown distance to jamming {definition!r} (known: {', '.join(DISTANCES)})")
    dz = packing_delta_z(ds)
    if definition == "z-4":
        return dz
    if definition == "sqrt_p":
        p = np.asarray(ds["pressure"].values, float).reshape((-1,) + (1,) * (dz.ndim - 1))
        k_eff = effective_stiffness(ds)  # None for harmonic contacts: (p/k)^(1/2) itself
        if k_eff is not None:  # (p / k_eff)^(1/2), the overlap scale of any contact law (analysis.units)
            p = p / k_eff.reshape(k_eff.shape + (1,) * (dz.ndim - k_eff.ndim))
        return np.where(np.isfinite(dz), np.sqrt(p), np.nan)
    if "n_particles" not in ds.coords and "n_particles" not in ds.variables:
        raise AnalysisError("Delta z = z - z_iso needs the n_particles coordinate (non-rattlers per packing)")
    n = np.asarray(ds["n_particles"].values, float)
    dim = dimension_of_dataset(ds)
    return dz + (dim.z_c - np.vectorize(dim.z_isostatic, otypes=[float])(n))


def dimension_of_dataset(ds):
    """The :class:`~pipeline.dimension.Dimension` of a dataset: its ``dim`` attribute, d = 2 (disks) without one.

    Raises
    ------
    AnalysisError
        The attribute is not a dimension the model describes.

    Examples
    --------
    >>> import xarray as xr
    >>> dimension_of_dataset(xr.Dataset()).d, dimension_of_dataset(xr.Dataset(attrs={"dim": 3})).z_c
    (2, 6)
    """
    value = ds.attrs.get("dim", DIM)
    try:
        return dimension(int(value))
    except (InputError, TypeError, ValueError):
        raise AnalysisError(f"the dataset's dim attribute is not a dimension 2 or 3: {value!r}") from None


def pressure_subset(pressures, name="all"):
    """Boolean mask over ``pressures`` keeping the subset :data:`pipeline.names.PRESSURE_SUBSETS` names.

    Examples
    --------
    >>> pressure_subset([1e-2, 1e-4, 1e-3, 1e-5], "drop_both").tolist()
    [False, True, True, False]
    >>> pressure_subset([1e-2, 1e-4, 1e-3, 1e-5], "drop_two_highest").tolist()
    [False, True, False, True]
    """
    if name not in PRESSURE_SUBSETS:
        raise AnalysisError(f"unknown pressure subset {name!r} (known: {', '.join(PRESSURE_SUBSETS)})")
    p = np.asarray(pressures, float)
    order = np.argsort(p)                                   # ascending pressure
    drop = {"all": (), "drop_highest": (-1,), "drop_lowest": (0,), "drop_both": (0, -1),
            "drop_two_highest": (-1, -2)}[name]
    keep = np.ones(p.size, bool)
    for d in drop:
        if p.size > len(drop):
            keep[order[d]] = False
    return keep
