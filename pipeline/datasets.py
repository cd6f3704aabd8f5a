"""The netCDF schema: per-task datasets and the merged datasets of a study.

The schema is stable (other tools read it); it is documented in the README.

Per task (one packing, one beta): :func:`response_dataset` (G*(omega), the
``response`` command and task) and :func:`modes_dataset` (the relaxational
modes, the ``modes`` command and task); per packing of a beta sweep:
:func:`no_sliding_dataset` (the ``no_sliding`` task). :func:`merge_study` combines a
study's task files into:

``gstar.nc``
    dims ``(pressure, packing, beta, omega)``;
    ``storage_modulus``, ``loss_modulus``, ``residual`` over all four;
    ``G0``, ``eta0``, ``G_inf``, ``eta_inf`` over ``(pressure, packing, beta)``;
    per-packing coordinates ``delta_z``, ``phi``, ``n_particles``, ``volume``
    (the cell area Omega = L^2 that eq. J divides by; the cell volume L^3 of
    spheres) over ``(pressure, packing)``;
    in a study with a beta sweep, also the exact beta -> infinity limit of
    eta_inf of the sweep's packings (its ``no_sliding`` tasks,
    :func:`no_sliding_dataset`): ``eta_inf_no_sliding``, ``no_sliding_residual``
    and ``no_sliding_iterations`` over ``(pressure, packing)``, NaN where not
    computed (a study merged before these were tasks has none of them).
``modes.nc``
    dims ``(pressure, packing, beta, mode)``; ``eigenrate`` (ascending),
    ``mode_viscosity``, ``shear_coupling``, ``nonaffinity``, NaN-padded where
    packings differ in size; the same per-packing coordinates.
``dos.nc``
    dims ``(pressure, beta, s)``; ``dos``: ensemble-averaged relaxational
    density of states D(s), normalised so that sum(D ds) = 1 over the modes
    of the ensemble, on log-spaced bins (``s`` are geometric bin centres,
    ``s_lower``/``s_upper`` the edges); ``mode_count``, ``n_packings``;
    coordinate ``delta_z`` (ensemble mean) over ``pressure``. From the modes
    (:func:`density_of_states`) or, in a study with dos tasks instead of
    modes tasks, from their counts per bin (:func:`dos_from_counts`): the
    same numbers, plus the attribute ``dos_method`` and, where a count is
    estimated (``slq``), ``dos_error``.

A study of a contact law other than the harmonic one (alpha != 2) also
carries k_eff / k, the unit of its analyses (:mod:`pipeline.analysis.units`),
as every task file of it records it (attribute ``contact_stiffness``,
:func:`effective_stiffness_attributes`): the per-packing coordinate
``contact_stiffness(pressure, packing)`` of ``gstar.nc`` and ``modes.nc``, and
in ``dos.nc`` its ensemble mean ``contact_stiffness(pressure)`` (and, from dos
tasks, ``packing_contact_stiffness(pressure, packing)``). Harmonic datasets
have none of them.

Entries that were not computed (a failed task, a beta only in the beta
sweep) are NaN.

Conventions (CF-1.10)
---------------------
Every dataset built here carries the global attributes ``Conventions``
(``"CF-1.10"``), ``title``, ``history`` (creation time and command line),
``source``, ``references`` (the paper), ``units_system`` and
``linalg_backend`` (the factorisation libraries that made its numbers),
besides the provenance that :func:`pipeline.storage.write_dataset` adds.
A dataset of packings whose contact law is not harmonic also carries
``contact_exponent``, the alpha of V = (k / alpha) delta^alpha (2.5: Hertzian
disks, issue 26; :func:`contact_law_attributes`); a dataset without it is of
harmonic packings (alpha = 2), as a packing file without it is, so that
harmonic datasets hold the attributes they held before the contact law had
an exponent. Likewise a dataset of spheres carries ``dim`` = 3
(:func:`model_attributes`); one without it is of disks.
All quantities
are in the paper's reduced units (k = 1, tau0 = 1, lengths in the unit of
the disk radii), so every variable has ``units = "1"`` (a UDUNITS string);
the attribute ``reduced_units`` of a variable names its scale (``"k"`` for a
modulus, ``"k tau0"`` for a viscosity, ``"1/tau0"`` for a rate, ``"L^2"`` for
an area), and its ``long_name`` says it too.

The texts that depend on the dimension come from the dimension of the
packings a dataset is made of (:func:`pipeline.dimension.dimension_of` of
the packing of a task file, the packing tasks' ``dim`` in a merge): in a
dataset of spheres ``source`` and ``units_system`` name spheres, Delta z
is ``z - 6`` (z - z_c, z_c = 2d), the per-packing ``volume`` is the cell
volume Omega = L_box^3 (``"L^3"``), ``shear_coupling`` (Omega v_gamma) is
in units of ``"L^3"``, and a modulus or pressure (a force per area, k L /
L^2) is in units of ``"k L^-1"``, a viscosity of ``"k tau0 L^-1"``
(:func:`reduced_units_in`). A dataset of disks holds the texts it always did,
byte for byte. The merged datasets are written
zlib-compressed (lossless) in chunks of at most :data:`CHUNK_BYTES` that
keep whole omega and mode axes (:func:`chunked_encoding`; variables under
:data:`pipeline.storage.COMPRESS_MIN_BYTES` stay uncompressed); ``modes.nc`` keeps its
NaN-padded layout, which compresses well (2.4 MB -> 0.46 MB for the quick
study).
"""

from __future__ import annotations

import dataclasses
import datetime
import logging
import os
import shlex
import sys
import warnings

import numpy as np
import xarray as xr

import pipeline
from pipeline.config import StudyConfig
from pipeline.dimension import DIM, dimension, dimension_of
from pipeline.errors import InputError, JamrheoWarning
from pipeline.ledger import PACKING_FIELDS, PACKING_TEXT, held_tasks, read_ledger, task_cost, write_ledger
from pipeline.matrices import linear_system
from pipeline.modes import relaxational_modes
from pipeline.packing import CONTACT_EXPONENT, contact_exponent_of, contact_stiffness
from pipeline.packing_io import read_packing
from pipeline.response import (
    DEFAULT_RTOL,
    complex_shear_modulus,
    frequency_grid,
    high_frequency_limits,
    no_sliding_viscosity,
    quasistatic_limits,
)
from pipeline.storage import COMPRESS_MIN_BYTES, write_dataset
from pipeline.tasks import plan_tasks, study_dir, task_file_is_valid

logger = logging.getLogger(__name__)

__all__ = ["response_dataset", "modes_dataset", "no_sliding_dataset", "merge_study", "density_of_states",
           "dos_from_counts", "cf_attributes", "chunked_encoding", "system_without_rattlers",
           "contact_law_attributes", "model_attributes", "effective_stiffness_attributes"]


def _open(path):
    with xr.open_dataset(path, engine="netcdf4") as ds:
        return ds.load()


#: The per-packing coordinate (and response-file attribute) of k_eff / k, only in studies of alpha != 2
#: (:mod:`pipeline.analysis.units`).
CONTACT_STIFFNESS = "contact_stiffness"
#: The CF version the datasets follow (global attribute ``Conventions``).
CONVENTIONS = "CF-1.10"
#: The paper the datasets reproduce (global attribute ``references``); its source gives no journal reference.
REFERENCES = "B. P. Tighe, Critical viscoelastic response in jammed solids"
#: The reduced units of every quantity (global attribute ``units_system``).
UNITS_SYSTEM = ("k = 1, tau0 = 1 (contact stiffness k, microscopic time tau0 = b_par / k), L = 1 (the length "
                "unit of the disk radii): every quantity is dimensionless in these units, units = \"1\"; the "
                "attribute reduced_units of a variable names its scale (a value v of reduced_units \"k tau0\" "
                "is v k tau0)")
#: Upper bound on the uncompressed size of one chunk of a merged dataset's variable.
CHUNK_BYTES = 2**20
#: What the particles of a dataset of dimension d are called (its ``source``, ``units_system`` and titles).
PARTICLE_NAMES = {2: "disk", 3: "sphere"}


def reduced_units_in(reduced_units: str, dim: int = DIM) -> str:
    """The reduced units, in ``dim`` dimensions, of a quantity whose units for disks are ``reduced_units``.

    Disks' units are returned as they are. In d = 3 a modulus or a pressure,
    a force per area, is k L / L^2 = k L^-1 (k, the contact stiffness, is a
    force per length), a viscosity k tau0 L^-1, and an area L^2 (the cell's
    Omega, :meth:`pipeline.dimension.Dimension.volume`; ``shear_coupling`` =
    Omega v_gamma) is the volume L^3. Rates, times and numbers are the same
    in every dimension.

    Examples
    --------
    >>> reduced_units_in("k"), reduced_units_in("k", 3), reduced_units_in("L^2", 3), reduced_units_in("1/tau0", 3)
    ('k', 'k L^-1', 'L^3', '1/tau0')
    """
    d = dimension(dim).d
    if d == DIM:
        return reduced_units
    return {"k": f"k L^{2 - d}", "k tau0": f"k tau0 L^{2 - d}", "L^2": f"L^{d}"}.get(reduced_units, reduced_units)


def _attrs(reduced_units, long_name, dim=DIM):
    """CF variable attributes of a quantity in the reduced units ``reduced_units`` ("1": dimensionless).

    ``reduced_units`` are those of disks, converted to ``dim`` dimensions (:func:`reduced_units_in`).
    """
    reduced_units = reduced_units_in(reduced_units, dim)
    if reduced_units == "1":
        return {"units": "1", "long_name": long_name}
    return {"units": "1", "long_name": f"{long_name}, in units of {reduced_units}",
            "reduced_units": reduced_units}


def _delta_z_text(dim=DIM) -> str:
    """``"excess coordination Delta z = z - z_c"`` with z_c = 2d written out (``z - 4`` for disks)."""
    return f"excess coordination Delta z = z - {dimension(dim).z_c}"


def _volume_attrs(dim=DIM) -> dict:
    """The attributes of the per-packing ``volume``: the cell area Omega = L_box^2 of disks, L_box^3 of spheres."""
    d = dimension(dim).d
    return _attrs("L^2", "cell area Omega = L_box^2" if d == 2 else f"cell volume Omega = L_box^{d}", d)


def units_system(dim: int = DIM) -> str:
    """The global attribute ``units_system`` of a dataset of ``dim`` dimensions (:data:`UNITS_SYSTEM` for disks)."""
    d = dimension(dim).d
    return UNITS_SYSTEM if d == DIM else UNITS_SYSTEM.replace("disk radii", f"{PARTICLE_NAMES[d]} radii")


def _command_line() -> str:
    """The command line of this process, ``python -m pipeline ...`` for the package's entry point."""
    argv = list(sys.argv) or [""]
    if argv[0].endswith(os.path.join("pipeline", "__main__.py")):
        argv[:1] = ["python", "-m", "pipeline"]
    elif argv[0] == "-c":
        argv[:1] = ["python", "-c"]
    else:
        argv[0] = os.path.basename(argv[0]) or "python"
    return shlex.join(argv)


def cf_attributes(title: str, *, dim: int = DIM) -> dict:
    """The CF-1.10 global attributes (sec. 2.6.2) of a dataset called ``title``, created now.

    ``dim``: the dimension of the dataset's packings, named by ``source``
    ("soft disks (2d)", "soft spheres (3d)") and ``units_system``.

    Examples
    --------
    >>> attrs = cf_attributes("G*(omega) of one packing")
    >>> attrs["Conventions"], sorted(attrs)  # doctest: +NORMALIZE_WHITESPACE
    ('CF-1.10', ['Conventions', 'history', 'references', 'source', 'title', 'units_system'])
    >>> cf_attributes("t", dim=3)["source"].rsplit(" of ", 1)[1]
    'frictionless viscous soft spheres (3d), from their stiffness and damping matrices'
    """
    d = dimension(dim).d
    now = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    return {
        "Conventions": CONVENTIONS,
        "title": title,
        "history": f"{now}: {_command_line()}",
        "source": f"jamrheo {pipeline.__version__}: linear viscoelastic response of jammed packings of "
                  f"frictionless viscous soft {PARTICLE_NAMES[d]}s ({d}d), from their stiffness and damping matrices",
        "references": REFERENCES,
        "units_system": units_system(d),
    }


def contact_law_attributes(obj) -> dict:
    """The global attributes of a dataset of one packing's results that name its contact law.

    ``{"contact_exponent": alpha}`` when alpha (:func:`pipeline.packing.contact_exponent_of`
    of a Packing, ContactGeometry or LinearSystem) is not 2, else ``{}``: a dataset
    without the attribute is of harmonic contacts, as a packing file without it is
    (module docstring).

    Examples
    --------
    >>> from pipeline.packing import Packing
    >>> contact_law_attributes(Packing(np.zeros((1, 2)), np.ones(1), 4.0, meta={"contact_exponent": 2.5}))
    {'contact_exponent': 2.5}
    >>> contact_law_attributes(Packing(np.zeros((1, 2)), np.ones(1), 4.0))
    {}
    """
    alpha = contact_exponent_of(obj)
    return {} if alpha == CONTACT_EXPONENT else {"contact_exponent": alpha}


def effective_stiffness_attributes(system) -> dict:
    """``{"contact_stiffness": k_eff / k}`` of a linear system of contacts other than harmonic ones, else ``{}``.

    k_eff = <(alpha - 1) k delta^(alpha - 2)> over the contacts of the
    non-rattlers, the unit of the analyses of such a study
    (:mod:`pipeline.analysis.units`); harmonic datasets hold nothing new.
    The response, modes and dos task files all record it
    (:func:`response_dataset`, :func:`modes_dataset`, :func:`pipeline.dos.dos_dataset`),
    so that every merged dataset of such a study carries it.
    """
    alpha = contact_exponent_of(system)
    if alpha == CONTACT_EXPONENT:
        return {}
    overlap = system.geometry.overlap
    return {CONTACT_STIFFNESS: float(np.mean(contact_stiffness(overlap, alpha))) if overlap.size else float("nan")}


def model_attributes(obj) -> dict:
    """The global attributes of a dataset of one packing's results that name its model: contact law and dimension.

    :func:`contact_law_attributes` plus ``{"dim": d}`` when the packing's
    dimension (:func:`pipeline.dimension.dimension_of`) is not 2: a dataset
    without ``dim`` is of disks, as every dataset before spheres was
    (:func:`pipeline.analysis.selection.dimension_of_dataset` reads it).

    Examples
    --------
    >>> from pipeline.packing import Packing
    >>> model_attributes(Packing(np.zeros((2, 3)), np.ones(2), 4.0))
    {'dim': 3}
    >>> model_attributes(Packing(np.zeros((2, 2)), np.ones(2), 4.0))
    {}
    """
    d = dimension_of(obj).d
    return {**contact_law_attributes(obj), **({} if d == DIM else {"dim": d})}


def _study_dimensions(tasks) -> list[int]:
    """The distinct dimensions of a study's packing tasks (their parameters; none: disks), ascending."""
    return sorted({int(t.params.get("dim", DIM)) for t in tasks if t.kind == "packing"})


def _study_dimension(tasks) -> int:
    """The dimension whose texts a study's merged datasets carry: that of its packing tasks, d = 2 if not one.

    A config has one dimension (pipeline.config refuses a list), so a study has one.
    """
    dims = _study_dimensions(tasks)
    return dims[0] if len(dims) == 1 else DIM


def _study_model(tasks) -> dict:
    """The contact exponent and dimension of a study's packing tasks (:func:`_study_contact_exponent`, ``dim``).

    ``dim`` only when not 2; a config has one dimension (pipeline.config refuses a list).
    """
    dims = _study_dimensions(tasks)
    out = _study_contact_exponent(tasks)
    if dims and dims != [DIM]:
        out["dim"] = dims[0] if len(dims) == 1 else ",".join(map(str, dims))
    return out


def _study_contact_exponent(tasks) -> dict:
    """``{"contact_exponent": ...}`` of a study's packing tasks (their parameters), ``{}`` if all are harmonic.

    One value when every packing has the same law (a config has one), else the
    distinct values, comma-separated, as ``protocol`` is.
    """
    alphas = sorted({float(t.params.get("contact_exponent", CONTACT_EXPONENT)) for t in tasks if t.kind == "packing"})
    if not alphas or alphas == [CONTACT_EXPONENT]:
        return {}
    return {"contact_exponent": alphas[0] if len(alphas) == 1 else ",".join(f"{a:g}" for a in alphas)}


def chunked_encoding(ds: xr.Dataset, split=("pressure", "beta", "packing"), max_bytes: int | None = None) -> dict:
    """How :func:`pipeline.storage.write_dataset` should store each numeric variable of ``ds``.

    A variable smaller than :data:`pipeline.storage.COMPRESS_MIN_BYTES` is stored contiguous
    and uncompressed: the chunk index that compression needs costs about 2 kB
    per variable, more than zlib saves on a few hundred values. A larger
    multi-dimensional variable is compressed (the storage default) in chunks:
    the whole variable, cut to size 1 along the dimensions of ``split``, in
    that order, until a chunk holds at most ``max_bytes`` (uncompressed;
    default :data:`CHUNK_BYTES`); a
    chunk thus keeps whole frequency or mode axes, which is how the analyses
    read them. Larger one-dimensional variables keep the library's chunks.

    Returns
    -------
    dict
        ``{variable name: netCDF4 encoding}``, for ``write_dataset(...,
        encoding=...)``.

    Examples
    --------
    >>> import numpy as np, xarray as xr
    >>> ds = xr.Dataset({"x": (("pressure", "packing", "beta", "mode"), np.zeros((8, 50, 8, 2047))),
    ...                  "y": ("s", np.zeros(60))})
    >>> chunked_encoding(ds)  # doctest: +NORMALIZE_WHITESPACE
    {'x': {'chunksizes': (1, 50, 1, 2047)},
     'y': {'zlib': False, 'shuffle': False, 'contiguous': True}}
    """
    max_bytes = CHUNK_BYTES if max_bytes is None else max_bytes
    encoding = {}
    for name, var in ds.variables.items():
        if var.dtype.kind not in "biuf" or var.ndim == 0:
            continue
        if var.size * var.dtype.itemsize < COMPRESS_MIN_BYTES:
            encoding[name] = {"zlib": False, "shuffle": False, "contiguous": True}
        elif var.ndim >= 2:
            chunks = dict(var.sizes)
            for dim in split:
                if int(np.prod(list(chunks.values()))) * var.dtype.itemsize <= max_bytes:
                    break
                if dim in chunks:
                    chunks[dim] = 1
            encoding[name] = {"chunksizes": tuple(chunks[d] for d in var.dims)}
    return encoding


# ----------------------------------------------------------------------------- per-task datasets
#: ``(reduced_units, long_name)`` of the per-frequency variables of a response dataset (and gstar.nc).
#: The reduced units of these tables are those of disks; :func:`_attrs` writes them in the dataset's
#: dimension (:func:`reduced_units_in`).
_RESPONSE_VARIABLES = {
    "storage_modulus": ("k", "storage modulus G'"),
    "loss_modulus": ("k", "loss modulus G''"),
    "residual": ("1", "relative residual ||(K + i omega B) Q - sigma|| / ||sigma||"),
    "error_bound": ("1", "relative error bound of G* (certified by krylov, estimated by direct; NaN if none)"),
    "loss_error_bound": ("1", "relative error bound of G'' (certified by krylov, estimated by direct; NaN if none)"),
    "iterations": ("1", "Krylov iterations (0 for direct)"),
    "fallback": ("1", "1 where the iterative method failed and direct was used"),
    "solver": ("1", "method that produced the value"),
}
#: ``(reduced_units, long_name)`` of the per-mode variables of a modes dataset (and modes.nc).
_MODES_VARIABLES = {
    "eigenrate": ("1/tau0", "relaxation rate s_n of (K + s B) v = 0"),
    "mode_viscosity": ("k tau0", "mode viscosity eta_n = k <s_n|B|s_n> / |<s_n|sigma_hat>|^2"),
    "shear_coupling": ("L^2", "coupling to shear <s_n|sigma_hat> of the B-normalised mode"),
    "nonaffinity": ("1", "non-affinity Gamma_n = sqrt(mean (Delta u_perp)^2 / mean (Delta u_par)^2)"),
    "residual": ("1", "relative eigen-residual ||K v - s B v|| / (||K v|| + s ||B v||)"),
    "ur_residual": ("1", "relative deviation of s_n from <K>/<B> (eq. UR)"),
}
_OMEGA = ("1/tau0", "angular frequency omega")
_MODE_INDEX = ("1", "mode index, slowest first")


def system_without_rattlers(packing, *, beta: float, prestress: bool):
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
    rtol: float | None = DEFAULT_RTOL,
):
    """G*(omega) of one packing as an xarray Dataset (the ``response`` CLI contract).

    Parameters
    ----------
    packing : Packing or ContactGeometry
        Rattlers are removed (:func:`pipeline.packing.contact_geometry`).
    beta : float
        Damping ratio ``b_perp / b_par >= 0``.
    omega_min, omega_max, n_omega :
        Log-spaced frequency grid (:func:`pipeline.response_methods.frequency_grid`).
    prestress : bool
        Pre-stress term of eqn:V.
    method, on_failure, tol, rtol :
        Passed to :func:`pipeline.response.complex_shear_modulus` (``rtol``:
        the target relative error of G*, G', G'' that ``krylov`` certifies).

    Returns
    -------
    xarray.Dataset
        Coordinate ``omega``; float64 ``storage_modulus``, ``loss_modulus``,
        ``residual``, ``error_bound``, ``loss_error_bound`` (omega), ``iterations`` (int), ``fallback`` (0/1) and
        ``solver`` (str) per frequency; attributes ``G0, eta0, G_inf,
        eta_inf, method, beta, prestress, n_particles`` (after rattler
        removal), ``n_rattlers``, ``delta_z`` (``2 M / N' - 2d``: ``- 4`` for disks),
        ``linalg_backend`` (the sparse factorisation libraries used,
        :func:`pipeline.linalg.backend_names`; "" if none),
        ``contact_exponent`` and ``contact_stiffness`` (k_eff / k, the mean
        of :func:`pipeline.packing.contact_stiffness` over the non-rattlers'
        contacts, :data:`CONTACT_STIFFNESS`) when the packing's alpha is not 2
        (:func:`contact_law_attributes`) and the CF attributes of
        :func:`cf_attributes`; the texts of its variables and attributes in the
        packing's dimension (module docstring), ``dim`` for spheres
        (:func:`model_attributes`).
    """
    d = dimension_of(packing).d
    omega = frequency_grid(omega_min, omega_max, n_omega)
    system, n_rattlers = system_without_rattlers(packing, beta=beta, prestress=prestress)
    result = complex_shear_modulus(system, omega, method=method, tol=tol, rtol=rtol, on_failure=on_failure)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", JamrheoWarning)
        g0, eta0 = quasistatic_limits(system)
    for w in caught:  # re-issue so the caller sees it once, from here
        warnings.warn(str(w.message), JamrheoWarning, stacklevel=2)
    g_inf, eta_inf = high_frequency_limits(system)
    values = {
        "storage_modulus": result.storage_modulus.astype(np.float64),
        "loss_modulus": result.loss_modulus.astype(np.float64),
        "residual": result.residual.astype(np.float64),
        "error_bound": result.error_bound.astype(np.float64),
        "loss_error_bound": result.loss_error_bound.astype(np.float64),
        "iterations": result.iterations.astype(np.int64),
        "fallback": result.fallback.astype(np.int8),
        "solver": result.method.astype(str),
    }
    data_vars = {name: ("omega", v, _attrs(*_RESPONSE_VARIABLES[name], d)) for name, v in values.items()}
    data_vars["fallback"][2].update(flag_values=np.array([0, 1], dtype=np.int8),
                                    flag_meanings="requested_method direct_fallback")
    ds = xr.Dataset(
        data_vars,
        coords={"omega": ("omega", omega, _attrs(*_OMEGA, d))},
        attrs={
            **cf_attributes("jamrheo: complex shear modulus G*(omega) of one packing", dim=d),
            "G0": g0, "eta0": eta0, "G_inf": g_inf, "eta_inf": eta_inf,
            "method": result.requested, "beta": float(beta), "prestress": int(bool(prestress)),
            "n_particles": int(system.n_particles), "n_rattlers": int(n_rattlers),
            "delta_z": system.delta_z, "tol": float(tol), "rtol": float("nan") if rtol is None else float(rtol),
            "G0_units": reduced_units_in("k", d), "eta0_units": reduced_units_in("k tau0", d),
            "linalg_backend": result.info.get("backend", ""),
            **model_attributes(packing),
            **effective_stiffness_attributes(system),
        },
    )
    # a char array, not netCDF-4's variable-length string, which tools older than CF-1.8 reject
    ds["solver"].encoding["dtype"] = "S1"
    return ds


def modes_dataset(packing, *, beta: float, prestress: bool = False, k: int | None = None,
                  method: str | None = None, tol: float | None = None, seed: int = 0,
                  maxiter: int | None = None):
    """Relaxational modes of one packing as an xarray Dataset (the ``modes`` CLI contract).

    Parameters
    ----------
    packing : Packing or ContactGeometry
        Rattlers are removed first.
    beta : float
        Damping ratio ``b_perp / b_par >= 0``.
    prestress : bool
        Pre-stress term of eqn:V.
    k, method, tol, seed, maxiter :
        Passed to :func:`pipeline.modes.relaxational_modes`.

    Returns
    -------
    xarray.Dataset
        Coordinate ``mode`` (0 = slowest); float64 ``eigenrate``,
        ``mode_viscosity``, ``shear_coupling``, ``nonaffinity``, ``residual``,
        ``ur_residual`` (mode); attributes ``method, beta, prestress,
        n_particles`` (after rattler removal), ``n_rattlers``, ``delta_z``
        (``z - 2d`` over the non-rattlers, ``z - 4`` for disks, the paper's Delta z = z - z_c, as in
        :func:`pipeline.packing.describe_packing` and :func:`response_dataset`; it can be
        slightly negative at finite N, where z_iso = 2d - 2(d - 1)/N'),
        ``pressure, n_modes_total, iterations, wall_time``, ``linalg_backend``
        (as in :func:`response_dataset`), ``contact_exponent`` and
        ``contact_stiffness`` (k_eff / k, :func:`effective_stiffness_attributes`)
        when alpha is not 2 (:func:`contact_law_attributes`) and the CF
        attributes of :func:`cf_attributes`; the texts in the packing's
        dimension (module docstring: ``shear_coupling`` in units of L^d).
    """
    d = dimension_of(packing).d
    system, n_rattlers = system_without_rattlers(packing, beta=beta, prestress=prestress)
    modes = relaxational_modes(system, k=k, method=method, tol=tol, seed=seed, maxiter=maxiter)
    pressure = getattr(packing, "pressure", None)
    mode = np.arange(len(modes), dtype=np.int64)

    return xr.Dataset(
        {name: ("mode", np.asarray(getattr(modes, name), dtype=np.float64), _attrs(*meta, d))
         for name, meta in _MODES_VARIABLES.items()},
        coords={"mode": ("mode", mode, _attrs(*_MODE_INDEX, d))},
        attrs={
            **cf_attributes("jamrheo: relaxational modes of one packing", dim=d),
            "method": modes.method, "beta": float(beta), "prestress": int(bool(prestress)),
            "n_particles": int(system.n_particles), "n_rattlers": int(n_rattlers),
            "delta_z": system.delta_z,
            "pressure": float(pressure) if pressure is not None else float("nan"),
            "n_modes_total": int(modes.n_modes_total), "iterations": int(modes.iterations),
            "wall_time": float(modes.wall_time), "linalg_backend": modes.info.get("backend", ""),
            **model_attributes(packing),
            **effective_stiffness_attributes(system),
        },
    )


#: ``(reduced_units, long_name)`` of the beta -> infinity limit of a no_sliding task (and of gstar.nc,
#: whose names add the ``no_sliding_`` prefix to the last two).
_NO_SLIDING_VARIABLES = {
    "eta_inf_no_sliding": ("k tau0", "exact beta -> infinity limit of eta_inf (no sliding at any contact; "
                                     "NaN: no such field, eta_inf grows ~ beta)"),
    "residual": ("1", "largest |sliding| / largest |normal| relative displacement of the minimising field"),
    "iterations": ("1", "iterations of the method of multipliers"),
}


def no_sliding_dataset(packing, *, penalty: float, tol: float, max_iter: int):
    """The beta -> infinity limit of eta_inf of one packing as an xarray Dataset (the ``no_sliding`` task).

    Parameters
    ----------
    packing : Packing or ContactGeometry
    penalty, tol, max_iter :
        Passed to :func:`pipeline.response.no_sliding_viscosity` (the task's
        parameters, :data:`pipeline.tasks.NO_SLIDING`).

    Returns
    -------
    xarray.Dataset
        Scalars ``eta_inf_no_sliding`` (k tau0), ``residual`` (the
        ``sliding_residual`` of :class:`pipeline.response.NoSlidingLimit`: the
        check that the constraint holds) and ``iterations``; attributes
        ``n_contacts``, ``n_unknowns``, the parameters, ``contact_exponent`` when not
        2 (:func:`contact_law_attributes`) and the CF attributes of :func:`cf_attributes`.
    """
    d = dimension_of(packing).d
    limit = no_sliding_viscosity(packing, penalty=penalty, tol=tol, max_iter=max_iter)
    values = {"eta_inf_no_sliding": np.float64(limit.viscosity), "residual": np.float64(limit.sliding_residual),
              "iterations": np.int64(limit.iterations)}
    return xr.Dataset(
        {name: ((), value, _attrs(*_NO_SLIDING_VARIABLES[name], d)) for name, value in values.items()},
        attrs={
            **cf_attributes("jamrheo: beta -> infinity limit of eta_inf of one packing", dim=d),
            "n_contacts": int(limit.n_contacts), "n_unknowns": int(limit.n_unknowns),
            "penalty": float(penalty), "tol": float(tol), "max_iter": int(max_iter),
            **model_attributes(packing),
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
#: gstar.nc's names of a no_sliding task's variables (per packing, over ``(pressure, packing)``).
_NO_SLIDING_FIELDS = {"eta_inf_no_sliding": "eta_inf_no_sliding", "residual": "no_sliding_residual",
                      "iterations": "no_sliding_iterations"}


def _task_files(tasks, root, kind):
    """``(task, dataset)`` for every valid task file of ``kind``, in task order."""
    for task in tasks:
        if task.kind == kind and task_file_is_valid(root / task.relpath, task.key):
            yield task, _open(root / task.relpath)


def _backends(task_datasets) -> str:
    """The distinct ``linalg_backend`` entries of task datasets, comma-separated in order of first use."""
    names = (name for ds in task_datasets for name in str(ds.attrs.get("linalg_backend", "")).split(","))
    return ",".join(dict.fromkeys(name for name in names if name))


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

    The datasets carry the CF attributes of :func:`cf_attributes`, the
    study's name and config, ``protocol`` (the jamming protocol recorded by
    the packing files; comma-separated if they differ) with its
    ``protocol_parameters`` (JSON), ``linalg_backend`` (the distinct backends
    of their task files) and, when the packings' contact law is not harmonic,
    ``contact_exponent`` (from the packing tasks' parameters); they are written compressed in the chunks of
    :func:`chunked_encoding`. Their texts are in the dimension of the packing tasks (``dim`` in their
    parameters for spheres; module docstring).

    Returns ``{name: path}`` of the datasets written.
    """
    tasks = plan_tasks(config) if tasks is None else tasks
    d = _study_dimension(tasks)
    root = study_dir(config, results_root)
    pressures = list(config.ensemble.pressures)
    n_pack = config.ensemble.packings_per_pressure
    betas = sorted({t.labels["beta"] for t in tasks if t.kind == "response"})
    grid = {"pressure": pressures, "packing": np.arange(n_pack), "beta": betas}
    pi = {p: i for i, p in enumerate(pressures)}

    # what an earlier merge holds (its ledger, gstar.nc, dos.nc), read before anything is rewritten: the
    # results of tasks whose files are gone (another machine, a fresh clone) are taken from it
    held = _held_results(root)
    ledger_rows = []   # the finished tasks the datasets written here hold (pipeline.ledger)
    per_packing, protocols = _packing_coordinates(tasks, root, held, pi, (len(pressures), n_pack), ledger_rows, d)
    base_coords = {
        "pressure": ("pressure", np.array(pressures), _attrs("k", "target pressure p", d)),
        "packing": ("packing", np.arange(n_pack), _attrs("1", "packing index")),
        "beta": ("beta", np.array(betas, dtype=float),
                 _attrs("1", "damping ratio beta = b_perp / b_par")),
    }
    common_attrs = {"study": config.name, "config": config.source}
    common_attrs.update(_study_model(tasks))  # only when not harmonic disks (module docstring)
    if protocols:
        # one name (and its parameters) when one protocol made every packing, else all of them
        common_attrs["protocol"] = ",".join(name or "unrecorded" for name in protocols)
        if len(protocols) == 1:
            common_attrs["protocol_parameters"] = next(iter(protocols.values()))

    def dataset_attrs(what):
        return {**cf_attributes(f"jamrheo study {config.name}: {what}", dim=d), **common_attrs}

    study = _StudyGrid(root, grid, pi, base_coords, per_packing, dataset_attrs, d)
    written = {}
    _merge_gstar(study, tasks, held, ledger_rows, written)
    # modes.nc and dos.nc; the pre-stressed modes of a [nonaffinity] table (tasks labelled
    # prestress=True) go to modes_prestress.nc, never into modes.nc
    every = list(_task_files(tasks, root, "modes"))
    _record_stiffness(per_packing, pi, every)   # k_eff of packings without a response file (alpha != 2 only)
    _merge_prestressed_modes(study, config, [(task, ds) for task, ds in every if task.labels.get("prestress")],
                             written)
    dos = _merge_modes(study, config, [(task, ds) for task, ds in every if not task.labels.get("prestress")],
                       written)
    if "dos" not in written:
        dos = _merge_counts(study, config, tasks, held, ledger_rows, written)
    held_in = [name for name in ("gstar", "dos") if name in written]
    if held_in:  # last: a ledger never names results that are not written yet
        kinds = {"packing"} | ({"response", "no_sliding"} if "gstar" in written else set())
        if "dos" in written and "dos_error" not in dos:  # estimated counts are not restorable (_held_counts)
            kinds.add("dos")
        write_ledger(root, [row for row in ledger_rows if row["kind"] in kinds],
                     datasets=[f"{name}.nc" for name in held_in])
    logger.info("merged datasets: %s", ", ".join(written) or "none")
    return written


@dataclasses.dataclass(frozen=True)
class _StudyGrid:
    """What every merged dataset of a study shares: its directory, grid, coordinates and attributes."""

    root: os.PathLike      #: the study's directory
    grid: dict             #: the full (pressure, packing, beta) grid, in the config's order
    index: dict            #: pressure -> its index on the grid
    coords: dict           #: the coordinates pressure, packing, beta (dims, values, attrs)
    per_packing: dict      #: delta_z, phi, n_particles, volume over (pressure, packing): (dims, values, attrs)
    attrs: object          #: what -> the global attributes of a dataset of ``what``
    dim: int = DIM         #: the dimension of the packings, whose texts the datasets carry

    @property
    def particles(self) -> str:
        """What the packings are of, for the titles: ``"disk"`` or ``"sphere"``."""
        return PARTICLE_NAMES[self.dim]


def _packing_coordinates(tasks, root, held, pi, shape_pk, ledger_rows, dim=DIM):
    """The per-packing coordinates and the protocols that made the packings, from their files or the ledger.

    A packing whose file is gone but which the trusted ledger lists is taken from the ledger; each
    packing held goes into ``ledger_rows``. ``dim``: the packings' dimension (the texts of Delta z
    and of the volume).
    """
    delta_z = np.full(shape_pk, np.nan)
    phi = np.full(shape_pk, np.nan)
    n_particles = np.full(shape_pk, np.nan)
    volume = np.full(shape_pk, np.nan)
    protocols = {}  # the jamming protocols that made the packings, as their files record them (issue 22)
    for task in tasks:
        if task.kind != "packing":
            continue
        idx = pi[task.labels["pressure"]], task.labels["packing"]
        if task_file_is_valid(root / task.relpath, task.key):
            packing = read_packing(root / task.relpath)
            row = {"phi": packing.phi if packing.phi is not None else np.nan,
                   "volume": dimension_of(packing).volume(packing.box_length),
                   "delta_z": packing.meta.get("delta_z", np.nan),
                   "n_particles": packing.n_particles - int(np.count_nonzero(packing.rattler))
                   if packing.rattler is not None else np.nan,
                   "protocol": str(packing.meta.get("protocol", "")),
                   "protocol_parameters": str(packing.meta.get("protocol_parameters", ""))}
            cost = task_cost(root / task.relpath)
        elif task.key in held["ledger"] and not (root / task.relpath).exists():
            row = held["ledger"][task.key]
            cost = row.get("wall_time", np.nan), row.get("cpu_time", np.nan)
        else:
            continue
        protocols.setdefault(row.get("protocol", ""), row.get("protocol_parameters", ""))
        phi[idx], volume[idx] = row.get("phi", np.nan), row.get("volume", np.nan)
        delta_z[idx], n_particles[idx] = row.get("delta_z", np.nan), row.get("n_particles", np.nan)
        ledger_rows.append({**{k: row.get(k, np.nan) for k in PACKING_FIELDS},
                            **{k: row.get(k, "") for k in PACKING_TEXT},
                            "key": task.key, "kind": "packing", **_cost_fields(cost)})

    per_packing = {
        "delta_z": (("pressure", "packing"), delta_z,
                    _attrs("1", f"{_delta_z_text(dim)} (rattlers removed)")),
        "phi": (("pressure", "packing"), phi, _attrs("1", "packing fraction")),
        "n_particles": (("pressure", "packing"), n_particles,
                        _attrs("1", "number of particles after rattler removal")),
        "volume": (("pressure", "packing"), volume, _volume_attrs(dim)),
    }
    return per_packing, protocols


def _merge_gstar(study, tasks, held, ledger_rows, written):
    """``gstar.nc``: the response task files and the responses an earlier merge holds (their ledger rows)."""
    root, pi, per_packing = study.root, study.index, study.per_packing
    parts, sources = [], []
    for task, ds in _task_files(tasks, root, "response"):
        sources.append(ds)
        part = ds[list(_GSTAR_FIELDS)]
        for name in _GSTAR_SCALARS:
            part[name] = float(ds.attrs.get(name, np.nan))
        parts.append(part.expand_dims({d: [task.labels[d]] for d in _TASK_DIMS}))
        for name in ("delta_z", "n_particles"):  # as the response solver counted them
            if name in ds.attrs:
                per_packing[name][1][pi[task.labels["pressure"]], task.labels["packing"]] = float(ds.attrs[name])
        if CONTACT_STIFFNESS in ds.attrs:
            _stiffness_row(per_packing)[pi[task.labels["pressure"]], task.labels["packing"]] = \
                float(ds.attrs[CONTACT_STIFFNESS])
        ledger_rows.append({"key": task.key, "kind": "response", **_cost_fields(_attrs_cost(ds.attrs))})
    for task, part, row, counted in _held_responses(tasks, root, held):
        parts.append(part)
        sources.append(held["gstar"])
        for name, value in counted.items():  # as the earlier merge had them (the solver's counts)
            values = _stiffness_row(per_packing) if name == CONTACT_STIFFNESS else per_packing[name][1]
            values[pi[task.labels["pressure"]], task.labels["packing"]] = value
        ledger_rows.append({"key": task.key, "kind": "response", **_cost_fields(_row_cost(row))})
    if not parts:
        return
    combined = _combine(parts, study.grid, _TASK_DIMS + ("omega",))
    data_vars = {name: (_TASK_DIMS + ("omega",), combined[name].values,
                        _attrs(*_RESPONSE_VARIABLES[name], study.dim))
                 for name in _GSTAR_FIELDS}
    data_vars.update({name: (_TASK_DIMS, combined[name].values, _attrs(*meta, study.dim))
                      for name, meta in _GSTAR_SCALARS.items()})
    data_vars.update(_merge_no_sliding(study, tasks, held, ledger_rows))
    coords = dict(study.coords)
    coords["omega"] = ("omega", combined["omega"].values, _attrs(*_OMEGA, study.dim))
    coords.update(per_packing)
    gstar = xr.Dataset(data_vars, coords=coords,
                       attrs=study.attrs(f"complex shear modulus G*(omega) of jammed {study.particles} packings"))
    gstar.attrs["linalg_backend"] = _backends(sources)
    write_dataset(gstar, root / "gstar.nc", encoding=chunked_encoding(gstar))
    written["gstar"] = str(root / "gstar.nc")


def _merge_no_sliding(study, tasks, held, ledger_rows) -> dict:
    """gstar.nc's per-packing beta -> infinity limits: the no_sliding task files and those an earlier merge holds.

    ``{}`` when the study has none (no beta sweep, or none computed yet): its gstar.nc has what it had
    before these were tasks. NaN where a packing has none.
    """
    root, pi = study.root, study.index
    shape = (len(study.grid["pressure"]), len(study.grid["packing"]))
    values = {name: np.full(shape, np.nan) for name in _NO_SLIDING_FIELDS.values()}
    found = False
    for task, ds in _task_files(tasks, root, "no_sliding"):
        at = pi[task.labels["pressure"]], task.labels["packing"]
        for name, merged in _NO_SLIDING_FIELDS.items():
            values[merged][at] = float(ds[name].values)
        ledger_rows.append({"key": task.key, "kind": "no_sliding", **_cost_fields(_attrs_cost(ds.attrs))})
        found = True
    gstar = held["gstar"]
    if gstar is not None and "no_sliding_residual" in gstar:  # a study merged before they were tasks has none
        for task, row in _held_tasks(tasks, root, held, "no_sliding"):
            at = _held_entry(gstar, task)
            if at is None or not np.isfinite(gstar["no_sliding_residual"].values[at[:2]]):
                continue
            for merged in _NO_SLIDING_FIELDS.values():
                values[merged][pi[task.labels["pressure"]], task.labels["packing"]] = float(
                    gstar[merged].values[at[:2]])
            ledger_rows.append({"key": task.key, "kind": "no_sliding", **_cost_fields(_row_cost(row))})
            found = True
    if not found:
        return {}
    return {merged: (("pressure", "packing"), values[merged], _attrs(*_NO_SLIDING_VARIABLES[name], study.dim))
            for name, merged in _NO_SLIDING_FIELDS.items()}


def _merge_prestressed_modes(study, config, stressed, written):
    """``modes_prestress.nc``: the modes with the pre-stress term of eq. V of the first packings ([nonaffinity])."""
    if not stressed:
        return
    base_coords = study.coords
    parts = [ds[list(_MODES_FIELDS)].expand_dims({d: [task.labels[d]] for d in _TASK_DIMS})
             for task, ds in stressed]
    n_stressed = config.nonaffinity.packings
    sub_grid = {**study.grid, "packing": np.arange(n_stressed), "beta": [1.0]}
    combined = _combine(parts, sub_grid, _TASK_DIMS + ("mode",))
    coords = {**base_coords, "packing": ("packing", np.arange(n_stressed), base_coords["packing"][2]),
              "beta": ("beta", np.array([1.0]), base_coords["beta"][2]),
              "mode": ("mode", np.arange(combined.sizes["mode"]), _attrs(*_MODE_INDEX, study.dim))}
    coords.update({name: (dims, values[:, :n_stressed], attrs)
                   for name, (dims, values, attrs) in study.per_packing.items()})
    extra = xr.Dataset({name: (_TASK_DIMS + ("mode",), combined[name].values,
                               _attrs(*_MODES_VARIABLES[name], study.dim))
                        for name in _MODES_FIELDS}, coords=coords,
                       attrs=study.attrs("relaxational modes with the pre-stress term of eq. V"))
    extra.attrs["prestress"] = 1
    extra.attrs["linalg_backend"] = _backends(ds for _, ds in stressed)
    write_dataset(extra, study.root / "modes_prestress.nc", encoding=chunked_encoding(extra))
    written["modes_prestress"] = str(study.root / "modes_prestress.nc")


def _merge_modes(study, config, labelled, written):
    """``modes.nc`` from the modes task files, and ``dos.nc`` from their eigenrates; returns D(s) (None: no modes)."""
    parts = [ds[list(_MODES_FIELDS)].expand_dims({d: [task.labels[d]] for d in _TASK_DIMS}) for task, ds in labelled]
    if not parts:
        return None
    root = study.root
    combined = _combine(parts, study.grid, _TASK_DIMS + ("mode",))
    coords = dict(study.coords)
    coords["mode"] = ("mode", np.arange(combined.sizes["mode"]), _attrs(*_MODE_INDEX, study.dim))
    coords.update(study.per_packing)
    modes = xr.Dataset({name: (_TASK_DIMS + ("mode",), combined[name].values,
                               _attrs(*_MODES_VARIABLES[name], study.dim))
                        for name in _MODES_FIELDS}, coords=coords,
                       attrs=study.attrs(f"relaxational modes of jammed {study.particles} packings"))
    modes.attrs["linalg_backend"] = _backends(ds for _, ds in labelled)
    write_dataset(modes, root / "modes.nc", encoding=chunked_encoding(modes))
    written["modes"] = str(root / "modes.nc")
    dos = density_of_states(modes["eigenrate"], config.dos.n_bins, config.dos.s_min, config.dos.s_max,
                            dim=study.dim)
    dos.attrs.update(study.attrs(f"relaxational density of states D(s) of jammed {study.particles} packings"))
    dos.attrs["linalg_backend"] = modes.attrs["linalg_backend"]
    write_dataset(dos, root / "dos.nc", encoding=chunked_encoding(dos))
    written["dos"] = str(root / "dos.nc")
    return dos


def _merge_counts(study, config, tasks, held, ledger_rows, written):
    """``dos.nc`` from the dos tasks' counts per bin and the exact counts an earlier merge holds (None: no counts)."""
    root = study.root
    counted = list(_task_files(tasks, root, "dos"))
    ledger_rows.extend({"key": task.key, "kind": "dos", **_cost_fields(_attrs_cost(ds.attrs))}
                       for task, ds in counted)
    for task, ds, row in _held_counts(tasks, root, held):
        counted.append((task, ds))
        ledger_rows.append({"key": task.key, "kind": "dos", **_cost_fields(_row_cost(row))})
    if not counted:
        return None
    _record_stiffness(study.per_packing, study.index, counted)
    stiffness = study.per_packing.get(CONTACT_STIFFNESS)   # only when alpha != 2
    dos = dos_from_counts(counted, study.grid, config.dos.n_bins, config.dos.s_min, config.dos.s_max,
                          delta_z=study.per_packing["delta_z"][1], n_particles=study.per_packing["n_particles"][1],
                          contact_stiffness=None if stiffness is None else stiffness[1], dim=study.dim)
    dos.attrs.update(study.attrs(f"relaxational density of states D(s) of jammed {study.particles} packings"))
    dos.attrs["linalg_backend"] = _backends(ds for _, ds in counted)
    dos.attrs["dos_method"] = ",".join(dict.fromkeys(str(ds.attrs.get("method", "")) for _, ds in counted))
    write_dataset(dos, root / "dos.nc", encoding=chunked_encoding(dos))
    written["dos"] = str(root / "dos.nc")
    return dos


def _cost_fields(cost) -> dict:
    wall, cpu = cost if cost is not None else (np.nan, np.nan)
    return {"wall_time": float(wall), "cpu_time": float(cpu)}


def _attrs_cost(attrs):
    wall = attrs.get("task_wall_time")
    return None if wall is None else (float(wall), float(attrs.get("task_cpu_time", np.nan)))


def _row_cost(row):
    return row.get("wall_time", np.nan), row.get("cpu_time", np.nan)


def _held_results(root) -> dict:
    """What an earlier merge left in ``root``: ``{"ledger": rows by key, "gstar": Dataset|None, "dos": ...}``.

    Loaded into memory (the files are rewritten by this merge); a dataset
    the trusted ledger does not name is not used (:func:`pipeline.ledger.read_ledger`).
    """
    ledger = read_ledger(root)
    held = {"ledger": ledger, "gstar": None, "dos": None}
    if ledger:
        for name in ("gstar", "dos"):
            if (root / f"{name}.nc").exists():
                held[name] = _open(root / f"{name}.nc")
    return held


def _held_entry(ds, task):
    """The (pressure, packing, beta) indices of ``task`` in a held dataset, or None if it is not there.

    A task without a beta (a no_sliding task) has the beta index 0: its entries are per packing.
    """
    try:
        return (int(np.flatnonzero(ds["pressure"].values == task.labels["pressure"])[0]),
                int(np.flatnonzero(ds["packing"].values == task.labels["packing"])[0]),
                int(np.flatnonzero(ds["beta"].values == task.labels["beta"])[0]) if "beta" in task.labels else 0)
    except IndexError:
        return None


def _held_tasks(tasks, root, held, kind):
    """``(task, ledger row)`` for every ``kind`` task the held ledger holds (:func:`pipeline.ledger.held_tasks`).

    A file that is there (valid, or damaged: then computed again) is never replaced by held results.
    """
    of_kind = [task for task in tasks if task.kind == kind]
    rows = held_tasks(of_kind, root, lambda task: held["ledger"])
    for task in of_kind:
        if task.key in rows:
            yield task, rows[task.key]


def _stiffness_row(per_packing) -> np.ndarray:
    """The (pressure, packing) array of k_eff / k in ``per_packing``, added (NaN) at its first use.

    Only studies of a contact law other than the harmonic one have it, so
    harmonic datasets keep exactly the coordinates they had.
    """
    if CONTACT_STIFFNESS not in per_packing:
        shape = per_packing["delta_z"][1].shape
        per_packing[CONTACT_STIFFNESS] = (("pressure", "packing"), np.full(shape, np.nan),
                                          _attrs("1", "k_eff / k = <(alpha - 1) delta^(alpha - 2)> over the contacts "
                                                      "of the non-rattlers (pipeline.analysis.units)"))
    return per_packing[CONTACT_STIFFNESS][1]


def _record_stiffness(per_packing, pi, labelled):
    """Put the k_eff / k of the task files ``(task, dataset)`` that record one into ``per_packing``.

    A packing's k_eff does not depend on the task (the same contacts in its
    response, modes and dos files), so this only fills in the packings
    without a response file; harmonic task files record none, and then
    nothing is added.
    """
    for task, ds in labelled:
        if CONTACT_STIFFNESS in ds.attrs:
            _stiffness_row(per_packing)[pi[task.labels["pressure"]], task.labels["packing"]] = \
                float(ds.attrs[CONTACT_STIFFNESS])


def _held_responses(tasks, root, held):
    """``(task, part, ledger row, per-packing counts)`` for every response task without a valid file that ``held`` has.

    The counts are the per-packing ``delta_z`` and ``n_particles`` the earlier merge wrote (the solver's).
    """
    gstar = held["gstar"]
    if gstar is None:
        return
    for task, row in _held_tasks(tasks, root, held, "response"):
        at = _held_entry(gstar, task)
        if at is None:
            continue
        entry = gstar.isel(pressure=at[0], packing=at[1], beta=at[2])
        part = entry[list(_GSTAR_FIELDS) + list(_GSTAR_SCALARS)].drop_vars(
            [c for c in entry.coords if c != "omega"])
        counted = {name: float(entry[name].values.item()) for name in ("delta_z", "n_particles", CONTACT_STIFFNESS)
                   if name in entry.coords}
        yield task, part.expand_dims({d: [task.labels[d]] for d in _TASK_DIMS}), row, counted


def _held_counts(tasks, root, held):
    """``(task, counts dataset, ledger row)`` for every dos task without a valid file whose exact counts ``held`` has.

    The dataset has what :func:`dos_from_counts` reads of a dos task file.
    Estimated counts (a held ``dos.nc`` with ``dos_error``) are not restored:
    their per-packing errors are not kept.
    """
    dos = held["dos"]
    if dos is None or "packing_mode_count" not in dos or "dos_error" in dos:
        return
    for task, row in _held_tasks(tasks, root, held, "dos"):
        at = _held_entry(dos, task)
        if at is None:
            continue
        n_modes = float(dos["packing_n_modes"].values[at])
        if not np.isfinite(n_modes):
            continue
        stiffness = ({CONTACT_STIFFNESS: float(dos[_PACKING_STIFFNESS].values[at[:2]])}
                     if _PACKING_STIFFNESS in dos else {})   # k_eff of a packing of alpha != 2, as it was merged
        counts = xr.Dataset({"count": ("s", dos["packing_mode_count"].values[at]),
                             "s_lower": ("s", dos["s_lower"].values), "s_upper": ("s", dos["s_upper"].values)},
                            attrs={"n_modes": n_modes, "method": dos.attrs.get("dos_method", ""),
                                   "linalg_backend": dos.attrs.get("linalg_backend", ""), **stiffness})
        yield task, counts, row


def _dos_coordinates(n_bins: int, s_min: float, s_max: float):
    """Edges, widths and geometric centres of the log-spaced bins of D(s)."""
    edges = np.logspace(np.log10(s_min), np.log10(s_max), n_bins + 1)
    return edges, np.diff(edges), np.sqrt(edges[1:] * edges[:-1])


#: dos.nc's per-packing k_eff / k (pressure, packing) in a study of dos tasks of alpha != 2 (beside
#: ``packing_delta_z``); its ensemble mean is the coordinate ``contact_stiffness(pressure)``.
_PACKING_STIFFNESS = "packing_" + CONTACT_STIFFNESS


def _ensemble_mean(values):
    """The mean over packings (axis 1) of the finite entries of a (pressure, packing) array; NaN where none."""
    finite = np.isfinite(values)
    n_finite = finite.sum(axis=1)
    return np.where(n_finite > 0, np.where(finite, values, 0.0).sum(axis=1) / np.maximum(n_finite, 1), np.nan)


def _dos_dataset(pressures, betas, edges, centres, dos, counts, n_packings, delta_z,
                 contact_stiffness=None, dim=DIM) -> xr.Dataset:
    """The ``dos.nc`` layout (module docstring) of ensemble counts and densities.

    ``contact_stiffness`` (pressure, packing), k_eff / k of a study of alpha
    != 2, becomes its ensemble mean per pressure, the coordinate
    ``contact_stiffness(pressure)`` with which the D(s) analysis rescales
    each pressure (:func:`pipeline.analysis.spectrum.dos_source`); None (harmonic): no such coordinate.
    ``dim``: the packings' dimension (the units of the pressure).
    """
    coords = {
        "pressure": np.asarray(pressures),
        "beta": np.asarray(betas),
        "s": ("s", centres, _attrs("1/tau0", "relaxation rate (geometric bin centre)")),
        "s_lower": ("s", edges[:-1], _attrs("1/tau0", "lower bin edge")),
        "s_upper": ("s", edges[1:], _attrs("1/tau0", "upper bin edge")),
    }
    if delta_z is not None:
        coords["delta_z"] = ("pressure", _ensemble_mean(delta_z), _attrs("1", "ensemble mean excess coordination"))
    if contact_stiffness is not None:
        coords[CONTACT_STIFFNESS] = ("pressure", _ensemble_mean(np.asarray(contact_stiffness, dtype=float)),
                                     _attrs("1", "ensemble mean k_eff / k = <(alpha - 1) delta^(alpha - 2)> "
                                                 "(pipeline.analysis.units)"))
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
    out["pressure"].attrs.update(_attrs("k", "target pressure p", dim))
    out["beta"].attrs.update(_attrs("1", "damping ratio beta = b_perp / b_par"))
    return out


def dos_from_counts(task_datasets, grid: dict, n_bins: int, s_min: float, s_max: float, *, delta_z=None,
                    n_particles=None, contact_stiffness=None, dim: int = DIM) -> xr.Dataset:
    """The ensemble D(s) of a study from its dos tasks' counts per bin (:func:`pipeline.dos.dos_dataset`).

    The counts of every packing at one pressure and beta are summed and
    normalised as :func:`density_of_states` normalises the modes: ``dos =
    count / (n_modes * ds)``, with ``n_modes`` the number of modes of those
    packings (inside the bins or not), so that the result equals the
    modes-derived ``dos.nc`` bin for bin where the counts are exact.

    Parameters
    ----------
    task_datasets : iterable of (Task, Dataset)
        The dos task files with their tasks (labels ``pressure``, ``packing``, ``beta``); each has
        ``count(s)``, ``s_lower(s)``, ``s_upper(s)``, optionally ``dos_error(s)`` (an
        estimate's standard error of its ``dos``) and the attribute ``n_modes``.
    grid : dict
        ``{"pressure": [...], "packing": [...], "beta": [...]}``: the study's grid.
    n_bins, s_min, s_max :
        The bins (``[dos]``): every task's bin edges must be these.
    delta_z, n_particles : array (pressure, packing), optional
        Per-packing Delta z (averaged into the coordinate ``delta_z``) and N' (after rattler removal).
    contact_stiffness : array (pressure, packing), optional
        Per-packing k_eff / k of a study of alpha != 2 (:func:`effective_stiffness_attributes`),
        averaged into the coordinate ``contact_stiffness(pressure)`` and kept per packing as
        ``packing_contact_stiffness``; None (harmonic): neither.
    dim : int, optional
        The packings' dimension (2: disks): the texts of Delta z and the units of the pressure.

    Returns
    -------
    xarray.Dataset
        In the ``dos.nc`` layout (module docstring); with ``dos_error(pressure, beta, s)``
        (the task errors propagated in quadrature) where a task's error is non-zero; and the
        per-packing counts that the bootstrap over packings of the D(s) collapse resamples
        (:data:`pipeline.analysis.spectrum.PACKING_COUNTS`): ``packing_mode_count(pressure, packing,
        beta, s)``, ``packing_n_modes(pressure, packing, beta)`` (NaN: no task file),
        ``packing_delta_z`` and ``packing_n_particles`` (pressure, packing) and, given
        ``contact_stiffness``, ``packing_contact_stiffness``.

    Raises
    ------
    InputError
        A task file's bins are not the study's.
    """
    edges, widths, centres = _dos_coordinates(n_bins, s_min, s_max)
    pressures, betas = list(grid["pressure"]), list(grid["beta"])
    pi, bi = {p: i for i, p in enumerate(pressures)}, {b: i for i, b in enumerate(betas)}
    packings = list(grid["packing"])
    ki = {k: i for i, k in enumerate(packings)}
    shape = (len(pressures), len(betas))
    per_count = np.full((len(pressures), len(packings), len(betas), n_bins), np.nan)
    per_modes = np.full((len(pressures), len(packings), len(betas)), np.nan)
    counts = np.zeros(shape + (n_bins,))
    count_var = np.zeros(shape + (n_bins,))
    n_modes = np.zeros(shape)
    n_packings = np.zeros(shape, dtype=int)
    for task, ds in task_datasets:
        labels = task.labels
        if labels["pressure"] not in pi or labels["beta"] not in bi:
            continue
        if ds.sizes.get("s") != n_bins or not np.allclose(ds["s_lower"].values, edges[:-1], rtol=1e-12) \
                or not np.allclose(ds["s_upper"].values, edges[1:], rtol=1e-12):
            raise InputError(f"dos task {task.describe()}: its bins are not the study's {n_bins} log-spaced "
                             f"bins on [{s_min}, {s_max}]")
        a, b = pi[labels["pressure"]], bi[labels["beta"]]
        total = float(ds.attrs["n_modes"])
        counts[a, b] += ds["count"].values
        if "dos_error" in ds:  # the error of this packing's D(s), as an error of its counts
            count_var[a, b] += (np.nan_to_num(ds["dos_error"].values) * total * widths) ** 2
        n_modes[a, b] += total
        n_packings[a, b] += 1
        per_count[a, ki[labels["packing"]], b] = ds["count"].values
        per_modes[a, ki[labels["packing"]], b] = total
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = np.where(n_modes > 0, n_modes, np.nan)[..., None] * widths
        dos = counts / norm
        error = np.sqrt(count_var) / norm
    for a, b in zip(*np.nonzero(n_modes > 0)):
        outside = n_modes[a, b] - counts[a, b].sum()
        if outside > 0.5:
            warnings.warn(f"{outside:.0f} of {n_modes[a, b]:.0f} modes at pressure {pressures[a]}, beta "
                          f"{betas[b]} lie outside the DOS range [{s_min}, {s_max}]", JamrheoWarning, stacklevel=2)
    out = _dos_dataset(pressures, betas, edges, centres, dos, counts, n_packings, delta_z, contact_stiffness, dim)
    out = out.assign_coords(packing=("packing", np.asarray(packings), _attrs("1", "packing index")))
    out["packing_mode_count"] = (("pressure", "packing", "beta", "s"), per_count,
                                 _attrs("1", "modes per bin of each packing"))
    out["packing_n_modes"] = (("pressure", "packing", "beta"), per_modes,
                              _attrs("1", "non-zero modes of each packing (in the bins or not)"))
    for name, values, what in (("packing_delta_z", delta_z, f"{_delta_z_text(dim)} of each packing"),
                               ("packing_n_particles", n_particles,
                                "particles of each packing after rattler removal"),
                               (_PACKING_STIFFNESS, contact_stiffness,
                                "k_eff / k = <(alpha - 1) delta^(alpha - 2)> of each packing "
                                "(pipeline.analysis.units)")):
        if values is not None:
            out[name] = (("pressure", "packing"), np.asarray(values, dtype=float), _attrs("1", what))
    if np.any(count_var > 0):
        out["dos_error"] = (("pressure", "beta", "s"), error,
                            _attrs("tau0", "standard error of D(s) (estimated counts, in quadrature)"))
    return out


def density_of_states(eigenrate: xr.DataArray, n_bins: int, s_min: float, s_max: float, *,
                      dim: int = DIM) -> xr.Dataset:
    """Ensemble-averaged relaxational density of states D(s) on log-spaced bins.

    Parameters
    ----------
    eigenrate : DataArray with dims (pressure, packing, beta, mode)
        NaN entries (padding, failed tasks) are ignored.
    dim : int, optional
        The packings' dimension (2: disks): the units of the pressure coordinate.

    Returns
    -------
    xarray.Dataset
        ``dos(pressure, beta, s)`` normalised so that the sum of
        D ds over the bins equals the fraction of the ensemble's modes that fall
        inside [s_min, s_max]; ``mode_count(pressure, beta, s)``;
        ``n_packings(pressure, beta)``; the ensemble means of the
        coordinates ``delta_z`` and (alpha != 2) ``contact_stiffness`` of
        ``eigenrate``, if it has them, over ``pressure``.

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
    edges, widths, centres = _dos_coordinates(n_bins, s_min, s_max)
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
    delta_z = eigenrate["delta_z"].values if "delta_z" in eigenrate.coords else None
    stiffness = (eigenrate[CONTACT_STIFFNESS].transpose("pressure", "packing").values
                 if CONTACT_STIFFNESS in eigenrate.coords else None)   # only a study of alpha != 2 has it
    return _dos_dataset(eigenrate["pressure"].values, eigenrate["beta"].values, edges, centres, dos, counts,
                        n_packings, delta_z, stiffness, dim)
