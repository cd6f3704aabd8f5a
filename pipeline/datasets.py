"""The netCDF schema: per-task datasets and the merged datasets of a study.

The schema is stable (other tools read it); it is documented in the README.

Per task (one packing, one beta): :func:`response_dataset` (G*(omega), the
``response`` command and task) and :func:`modes_dataset` (the relaxational
modes, the ``modes`` command and task). :func:`merge_study` combines a
study's task files into:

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
from pipeline.matrices import linear_system
from pipeline.modes import relaxational_modes
from pipeline.packing_io import read_packing
from pipeline.response import complex_shear_modulus, frequency_grid, high_frequency_limits, quasistatic_limits
from pipeline.storage import write_dataset
from pipeline.tasks import plan_tasks, study_dir, task_file_is_valid

logger = logging.getLogger(__name__)

__all__ = ["response_dataset", "modes_dataset", "merge_study", "density_of_states"]


def _open(path):
    with xr.open_dataset(path, engine="netcdf4") as ds:
        return ds.load()


def _attrs(units, long_name):
    return {"units": units, "long_name": long_name}


# ----------------------------------------------------------------------------- per-task datasets
def _system_without_rattlers(packing, *, beta: float, prestress: bool):
    """The linear system of ``packing`` (rattlers removed) and the number of rattlers removed."""
    system = linear_system(packing, beta=beta, prestress=prestress)
    n_total = int(getattr(packing, "n_particles", system.n_particles))
    n_rattlers = n_total - system.n_particles
    logger.info("removed %d rattlers: %d of %d particles remain", n_rattlers, system.n_particles, n_total)
    return system, n_rattlers


def response_dataset(
    packing,
    *,
    beta: float,
    omega_min: float,
    omega_max: float,
    n_omega: int,
    prestress: bool = False,
    method: str = "auto",
    on_failure: str = "fallback",
    tol: float = 1e-10,
):
    """G*(omega) of one packing as an xarray Dataset (the ``response`` CLI contract).

    Parameters
    ----------
    packing : Packing or ContactGeometry
        Rattlers are removed (:func:`pipeline.packing.contact_geometry`).
    beta : float
        Damping ratio ``b_perp / b_par >= 0``.
    omega_min, omega_max, n_omega :
        Log-spaced frequency grid (:func:`pipeline.response.frequency_grid`).
    prestress : bool
        Pre-stress term of eqn:V.
    method, on_failure, tol :
        Passed to :func:`pipeline.response.complex_shear_modulus`.

    Returns
    -------
    xarray.Dataset
        Coordinate ``omega``; float64 ``storage_modulus``, ``loss_modulus``,
        ``residual`` (omega), ``iterations`` (int), ``fallback`` (0/1) and
        ``solver`` (str) per frequency; attributes ``G0, eta0, G_inf,
        eta_inf, method, beta, prestress, n_particles`` (after rattler
        removal), ``n_rattlers``, ``delta_z`` (``2 M / N' - 4``).
    """
    omega = frequency_grid(omega_min, omega_max, n_omega)
    system, n_rattlers = _system_without_rattlers(packing, beta=beta, prestress=prestress)
    result = complex_shear_modulus(system, omega, method=method, tol=tol, on_failure=on_failure)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", JamrheoWarning)
        g0, eta0 = quasistatic_limits(system)
    for w in caught:  # re-issue so the caller sees it once, from here
        warnings.warn(str(w.message), JamrheoWarning, stacklevel=2)
    g_inf, eta_inf = high_frequency_limits(system)
    ds = xr.Dataset(
        {
            "storage_modulus": ("omega", result.storage_modulus.astype(np.float64),
                                {"units": "k", "long_name": "storage modulus G'"}),
            "loss_modulus": ("omega", result.loss_modulus.astype(np.float64),
                             {"units": "k", "long_name": "loss modulus G''"}),
            "residual": ("omega", result.residual.astype(np.float64),
                         {"units": "1", "long_name": "relative residual ||(K + i omega B) Q - sigma|| / ||sigma||"}),
            "iterations": ("omega", result.iterations.astype(np.int64),
                           {"units": "1", "long_name": "Krylov iterations (0 for direct)"}),
            "fallback": ("omega", result.fallback.astype(np.int8),
                         {"units": "1", "long_name": "1 where the iterative method failed and direct was used"}),
            "solver": ("omega", result.method.astype(str),
                       {"units": "1", "long_name": "method that produced the value"}),
        },
        coords={"omega": ("omega", omega, {"units": "1/tau0", "long_name": "angular frequency"})},
        attrs={
            "G0": g0, "eta0": eta0, "G_inf": g_inf, "eta_inf": eta_inf,
            "method": result.requested, "beta": float(beta), "prestress": int(bool(prestress)),
            "n_particles": int(system.n_particles), "n_rattlers": int(n_rattlers),
            "delta_z": system.delta_z, "tol": float(tol),
            "G0_units": "k", "eta0_units": "k tau0",
        },
    )
    return ds


def modes_dataset(packing, *, beta: float, prestress: bool = False, k: int | None = None,
                  method: str | None = None, tol: float | None = None, seed: int = 0):
    """Relaxational modes of one packing as an xarray Dataset (the ``modes`` CLI contract).

    Parameters
    ----------
    packing : Packing or ContactGeometry
        Rattlers are removed first.
    beta : float
        Damping ratio ``b_perp / b_par >= 0``.
    prestress : bool
        Pre-stress term of eqn:V.
    k, method, tol, seed :
        Passed to :func:`pipeline.modes.relaxational_modes`.

    Returns
    -------
    xarray.Dataset
        Coordinate ``mode`` (0 = slowest); float64 ``eigenrate``,
        ``mode_viscosity``, ``shear_coupling``, ``nonaffinity``, ``residual``,
        ``ur_residual`` (mode); attributes ``method, beta, prestress,
        n_particles`` (after rattler removal), ``n_rattlers``, ``delta_z``
        (``z - 4`` over the non-rattlers, the paper's Delta z = z - z_c, as in
        :func:`pipeline.packing.describe_packing` and :func:`response_dataset`; it can be
        slightly negative at finite N, where z_iso = 4 - 2/N'),
        ``pressure, n_modes_total, iterations, wall_time``.
    """
    system, n_rattlers = _system_without_rattlers(packing, beta=beta, prestress=prestress)
    modes = relaxational_modes(system, k=k, method=method, tol=tol, seed=seed)
    pressure = getattr(packing, "pressure", None)
    mode = np.arange(len(modes), dtype=np.int64)

    def var(values, units, long_name):
        return ("mode", np.asarray(values, dtype=np.float64), {"units": units, "long_name": long_name})

    return xr.Dataset(
        {
            "eigenrate": var(modes.eigenrate, "1/tau0", "relaxation rate s_n of (K + s B) v = 0"),
            "mode_viscosity": var(modes.mode_viscosity, "k tau0",
                                  "mode viscosity eta_n = k <s_n|B|s_n> / |<s_n|sigma_hat>|^2"),
            "shear_coupling": var(modes.shear_coupling, "L^2 (B-normalised mode)",
                                  "coupling to shear <s_n|sigma_hat>"),
            "nonaffinity": var(modes.nonaffinity, "1",
                               "non-affinity Gamma_n = sqrt(mean (Delta u_perp)^2 / mean (Delta u_par)^2)"),
            "residual": var(modes.residual, "1", "relative eigen-residual ||K v - s B v|| / (||K v|| + s ||B v||)"),
            "ur_residual": var(modes.ur_residual, "1", "relative deviation of s_n from <K>/<B> (eq. UR)"),
        },
        coords={"mode": ("mode", mode, {"units": "1", "long_name": "mode index, slowest first"})},
        attrs={
            "method": modes.method, "beta": float(beta), "prestress": int(bool(prestress)),
            "n_particles": int(system.n_particles), "n_rattlers": int(n_rattlers),
            "delta_z": system.delta_z,
            "pressure": float(pressure) if pressure is not None else float("nan"),
            "n_modes_total": int(modes.n_modes_total), "iterations": int(modes.iterations),
            "wall_time": float(modes.wall_time),
        },
    )


# ----------------------------------------------------------------------------- the merge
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
