"""The study datasets as the analyses read them: a beta slice, required variables, Delta z.

Every analysis of :mod:`pipeline.analysis` starts from the merged datasets of
:mod:`pipeline.datasets` (``gstar.nc``, ``modes.nc``, ``dos.nc``) and picks
one damping ratio beta, checks that the variables it needs are there and
reads the per-packing excess coordination Delta z = z - z_iso (a coordinate
over (pressure, packing), not a dimension). Missing inputs raise
:class:`~pipeline.errors.AnalysisError`, so a report can say what was missing.
"""

from __future__ import annotations

import numpy as np

from pipeline.errors import AnalysisError

__all__ = ["has_beta", "packing_delta_z", "require_variables", "select_beta"]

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
