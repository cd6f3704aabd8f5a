"""Merged, labelled datasets of a study: ``gstar.nc``, ``modes.nc``, ``dos.nc``.

The schema is stable (other tools read it); it is documented in the README.

``gstar.nc``
    dims ``(pressure, packing, beta, omega)``;
    ``storage_modulus``, ``loss_modulus``, ``residual`` over all four;
    ``G0``, ``eta0``, ``G_inf``, ``eta_inf`` over ``(pressure, packing, beta)``;
    per-packing coordinates ``delta_z``, ``phi``, ``n_particles``, ``volume``
    (the cell area Omega = L^2 that eq. J divides by) over ``(pressure, packing)``.
``modes.nc``
    dims ``(pressure, packing, beta, mode)``; ``eigenrate`` (ascending),
    ``mode_viscosity``, ``shear_coupling``, ``nonaffinity``, NaN-padded where
    packings differ in size; the same per-packing coordinates.
``dos.nc``
    dims ``(pressure, beta, s)``; ``dos``: ensemble-averaged relaxational
    density of states D(s), normalised so that sum(D ds) = 1 over the modes
    of the ensemble, on log-spaced bins (``s`` are geometric bin centres,
    ``s_lower``/``s_upper`` the edges); ``mode_count``, ``n_packings``;
    coordinate ``delta_z`` (ensemble mean) over ``pressure``.

Entries that were not computed (a failed task, a beta only in the beta
sweep) are NaN.
"""

from __future__ import annotations

import logging
import warnings

import numpy as np
import xarray as xr

from pipeline.config import StudyConfig
from pipeline.errors import JamrheoWarning
from pipeline.modes import modes_dataset
from pipeline.packing_io import read_packing
from pipeline.response import response_dataset
from pipeline.storage import write_dataset
from pipeline.tasks import plan_tasks, study_dir, task_file_is_valid

logger = logging.getLogger(__name__)

__all__ = ["response_dataset", "modes_dataset", "merge_study", "density_of_states"]


def _open(path):
    with xr.open_dataset(path, engine="netcdf4") as ds:
        return ds.load()


def _attrs(units, long_name):
    return {"units": units, "long_name": long_name}


#: The labels of a response or modes task, which place its file in the merged datasets.
_TASK_DIMS = ("pressure", "packing", "beta")
_GSTAR_FIELDS = ("storage_modulus", "loss_modulus", "residual")
_GSTAR_SCALARS = {
    "G0": ("k", "quasistatic shear modulus G0 = lim G'(omega -> 0)"),
    "eta0": ("k tau0", "dynamic viscosity eta0 = lim G''/omega (omega -> 0)"),
    "G_inf": ("k", "high-frequency storage modulus lim G'(omega -> inf)"),
    "eta_inf": ("k tau0", "high-frequency viscosity lim G''/omega (omega -> inf)"),
}
_MODES_FIELDS = ("eigenrate", "mode_viscosity", "shear_coupling", "nonaffinity")


def _task_files(tasks, root, kind):
    """``(task, dataset)`` for every valid task file of ``kind``, in task order."""
    for task in tasks:
        if task.kind == kind and task_file_is_valid(root / task.relpath, task.key):
            yield task, _open(root / task.relpath)


def _combine(parts, grid: dict, dims: tuple[str, ...]) -> xr.Dataset:
    """Task-file datasets that carry their own coordinates, combined onto the study's full grid.

    :func:`xarray.combine_by_coords` places each part by its coordinates (an
    outer join: shorter ``mode`` axes are NaN-padded); ``reindex`` then puts
    the coordinates of ``grid`` in the config's order and makes every entry
    that no valid file provides NaN.
    """
    combined = xr.combine_by_coords(parts, join="outer", combine_attrs="drop")
    return combined.reindex(grid, fill_value=np.nan).transpose(*dims, ...)


def merge_study(config: StudyConfig, results_root="results", tasks=None) -> dict[str, str]:
    """Merge the task files of a study into ``gstar.nc``, ``modes.nc``, ``dos.nc``.

    Each response or modes file is labelled with its task's pressure, packing
    index and beta and the labelled files are combined by their coordinates
    (:func:`xarray.combine_by_coords`); the per-packing coordinates come from
    the packing files, with ``delta_z`` and ``n_particles`` as the response
    files record them where they do.

    Returns ``{name: path}`` of the datasets written.
    """
    tasks = plan_tasks(config) if tasks is None else tasks
    root = study_dir(config, results_root)
    pressures = list(config.ensemble.pressures)
    n_pack = config.ensemble.packings_per_pressure
    betas = sorted({t.labels["beta"] for t in tasks if t.kind == "response"})
    grid = {"pressure": pressures, "packing": np.arange(n_pack), "beta": betas}
    pi = {p: i for i, p in enumerate(pressures)}
    shape_pk = (len(pressures), n_pack)
    delta_z = np.full(shape_pk, np.nan)
    phi = np.full(shape_pk, np.nan)
    n_particles = np.full(shape_pk, np.nan)
    volume = np.full(shape_pk, np.nan)

    for task in tasks:
        if task.kind == "packing" and task_file_is_valid(root / task.relpath, task.key):
            packing = read_packing(root / task.relpath)
            idx = pi[task.labels["pressure"]], task.labels["packing"]
            phi[idx] = packing.phi if packing.phi is not None else np.nan
            volume[idx] = packing.box_length ** 2
            delta_z[idx] = packing.meta.get("delta_z", np.nan)
            n_particles[idx] = packing.n_particles - int(np.count_nonzero(packing.rattler)) \
                if packing.rattler is not None else np.nan

    per_packing = {
        "delta_z": (("pressure", "packing"), delta_z,
                    _attrs("1", "excess coordination Delta z = z - 4 (rattlers removed)")),
        "phi": (("pressure", "packing"), phi, _attrs("1", "packing fraction")),
        "n_particles": (("pressure", "packing"), n_particles,
                        _attrs("1", "number of particles after rattler removal")),
        "volume": (("pressure", "packing"), volume,
                   _attrs("1", "cell area Omega = L^2 (in the length unit of the disk radii, squared)")),
    }
    base_coords = {
        "pressure": ("pressure", np.array(pressures), _attrs("k", "target pressure p/k")),
        "packing": ("packing", np.arange(n_pack), _attrs("1", "packing index")),
        "beta": ("beta", np.array(betas, dtype=float),
                 _attrs("1", "damping ratio beta = b_perp / b_par")),
    }
    written = {}
    common_attrs = {"study": config.name, "config": config.source}

    # ---- gstar.nc
    parts, field_attrs = [], {}
    for task, ds in _task_files(tasks, root, "response"):
        part = ds[list(_GSTAR_FIELDS)]
        for name in _GSTAR_SCALARS:
            part[name] = float(ds.attrs.get(name, np.nan))
        parts.append(part.expand_dims({d: [task.labels[d]] for d in _TASK_DIMS}))
        field_attrs = field_attrs or {name: ds[name].attrs for name in _GSTAR_FIELDS}
        for name in ("delta_z", "n_particles"):  # as the response solver counted them
            if name in ds.attrs:
                per_packing[name][1][pi[task.labels["pressure"]], task.labels["packing"]] = float(ds.attrs[name])
    if parts:
        combined = _combine(parts, grid, _TASK_DIMS + ("omega",))
        data_vars = {name: (_TASK_DIMS + ("omega",), combined[name].values, field_attrs[name])
                     for name in _GSTAR_FIELDS}
        data_vars.update({name: (_TASK_DIMS, combined[name].values, _attrs(*meta))
                          for name, meta in _GSTAR_SCALARS.items()})
        coords = dict(base_coords)
        coords["omega"] = ("omega", combined["omega"].values, _attrs("1/tau0", "angular frequency"))
        coords.update(per_packing)
        gstar = xr.Dataset(data_vars, coords=coords, attrs=dict(common_attrs))
        write_dataset(gstar, root / "gstar.nc")
        written["gstar"] = str(root / "gstar.nc")

    # ---- modes.nc and dos.nc
    parts, field_attrs = [], {}
    for task, ds in _task_files(tasks, root, "modes"):
        parts.append(ds[list(_MODES_FIELDS)].expand_dims({d: [task.labels[d]] for d in _TASK_DIMS}))
        field_attrs = {name: ds[name].attrs for name in _MODES_FIELDS}
    if parts:
        combined = _combine(parts, grid, _TASK_DIMS + ("mode",))
        coords = dict(base_coords)
        coords["mode"] = ("mode", np.arange(combined.sizes["mode"]), _attrs("1", "mode index, slowest first"))
        coords.update(per_packing)
        modes = xr.Dataset({name: (_TASK_DIMS + ("mode",), combined[name].values, field_attrs[name])
                            for name in _MODES_FIELDS}, coords=coords, attrs=dict(common_attrs))
        write_dataset(modes, root / "modes.nc")
        written["modes"] = str(root / "modes.nc")
        dos = density_of_states(modes["eigenrate"], config.dos.n_bins, config.dos.s_min, config.dos.s_max)
        dos.attrs.update(common_attrs)
        write_dataset(dos, root / "dos.nc")
        written["dos"] = str(root / "dos.nc")
    logger.info("merged datasets: %s", ", ".join(written) or "none")
    return written


def density_of_states(eigenrate: xr.DataArray, n_bins: int, s_min: float, s_max: float) -> xr.Dataset:
    """Ensemble-averaged relaxational density of states D(s) on log-spaced bins.

    Parameters
    ----------
    eigenrate : DataArray with dims (pressure, packing, beta, mode)
        NaN entries (padding, failed tasks) are ignored.

    Returns
    -------
    Dataset with ``dos(pressure, beta, s)`` normalised so that the sum of
    D ds over the bins equals the fraction of the ensemble's modes that fall
    inside [s_min, s_max]; ``mode_count(pressure, beta, s)``;
    ``n_packings(pressure, beta)``.

    Examples
    --------
    >>> import numpy as np, xarray as xr
    >>> s = xr.DataArray(np.logspace(-3, 0, 400).reshape(1, 1, 1, 400),
    ...                  dims=("pressure", "packing", "beta", "mode"),
    ...                  coords={"pressure": [1e-3], "beta": [1.0]})
    >>> d = density_of_states(s, 30, 1e-4, 1e1)
    >>> float((d.dos * (d.s_upper - d.s_lower)).sum())  # doctest: +ELLIPSIS
    1.0...
    """
    edges = np.logspace(np.log10(s_min), np.log10(s_max), n_bins + 1)
    widths = np.diff(edges)
    centres = np.sqrt(edges[1:] * edges[:-1])
    values = eigenrate.transpose("pressure", "beta", "packing", "mode").values
    n_p, n_b = values.shape[:2]
    counts = np.zeros((n_p, n_b, n_bins))
    dos = np.full((n_p, n_b, n_bins), np.nan)
    n_packings = np.zeros((n_p, n_b), dtype=int)
    for a in range(n_p):
        for b in range(n_b):
            rates = values[a, b].ravel()
            rates = rates[np.isfinite(rates)]
            n_packings[a, b] = int(np.any(np.isfinite(values[a, b]), axis=1).sum())
            if rates.size == 0:
                continue
            outside = np.count_nonzero((rates < s_min) | (rates > s_max))
            if outside:
                warnings.warn(f"{outside} of {rates.size} eigenrates at pressure index {a}, beta index {b} "
                              f"lie outside the DOS range [{s_min}, {s_max}]", JamrheoWarning, stacklevel=2)
            counts[a, b] = np.histogram(rates, bins=edges)[0]
            dos[a, b] = counts[a, b] / (rates.size * widths)
    coords = {
        "pressure": eigenrate["pressure"].values,
        "beta": eigenrate["beta"].values,
        "s": ("s", centres, _attrs("1/tau0", "relaxation rate (geometric bin centre)")),
        "s_lower": ("s", edges[:-1], _attrs("1/tau0", "lower bin edge")),
        "s_upper": ("s", edges[1:], _attrs("1/tau0", "upper bin edge")),
    }
    if "delta_z" in eigenrate.coords:
        dz = eigenrate["delta_z"].values
        finite = np.isfinite(dz)
        n_finite = finite.sum(axis=1)
        mean_dz = np.where(n_finite > 0, np.where(finite, dz, 0.0).sum(axis=1) / np.maximum(n_finite, 1),
                           np.nan)
        coords["delta_z"] = ("pressure", mean_dz,
                             _attrs("1", "ensemble mean excess coordination"))
    out = xr.Dataset(
        {
            "dos": (("pressure", "beta", "s"), dos,
                    _attrs("tau0", "relaxational density of states D(s)")),
            "mode_count": (("pressure", "beta", "s"), counts, _attrs("1", "modes per bin")),
            "n_packings": (("pressure", "beta"), n_packings,
                           _attrs("1", "packings contributing")),
        },
        coords=coords,
    )
    out["pressure"].attrs.update(_attrs("k", "target pressure p/k"))
    out["beta"].attrs.update(_attrs("1", "damping ratio beta = b_perp / b_par"))
    return out
