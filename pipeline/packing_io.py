"""Packing files: read and write :class:`~pipeline.packing.Packing` records.

Two native formats, netCDF and text, and the exchange formats of
:mod:`pipeline.exchange` (extended XYZ ``.xyz``/``.extxyz``, HOOMD-blue GSD
``.gsd``, LAMMPS data ``.data``) are read and written here.
:func:`read_packing` tells them apart by content, not only by the file name,
in this order:

1. the netCDF classic (``CDF``) or HDF5 signature bytes: netCDF;
2. the GSD magic bytes: GSD (:func:`pipeline.exchange.read_gsd`), whatever the suffix;
3. suffix ``.xyz``, ``.extxyz`` or ``.data`` and a first non-blank line that
   does not start with ``#``: that exchange format
   (:func:`pipeline.exchange.read_exchange`);
4. anything else: text (so a text packing named ``.xyz`` is still read as text).

:func:`write_packing` chooses by extension: ``.nc`` (and the other netCDF
suffixes) -> netCDF, :data:`pipeline.exchange.EXCHANGE_SUFFIXES` -> that
exchange format, anything else -> text. netCDF and text carry positions,
radii and box length exactly, so netCDF -> Packing -> netCDF and
text -> Packing -> text round trips reproduce them bit for bit.

File schema (stable: other tools read these files)
--------------------------------------------------
Lengths are in the length unit of the radii (packings made by
:func:`pipeline.jamming.make_packing` have small-disk diameter 1 when
bidisperse, mean diameter 1 when polydisperse); the pressure is in units of
the contact stiffness k (harmonic repulsion V = (k/2) delta**2, paper sec. II),
p = sum_contacts f r / (2 L**2) (spheres: / (3 L**3)).

**netCDF** (``.nc``, NETCDF4/HDF5 format; classic netCDF is also read)::

    dimensions:
        particle = N ;  xy = 2 (xyz = 3 for spheres) ;  contact = M ;  pair = 2
    variables:
        double position(particle, xy)  ; disk centres, wrapped into [0, box_length)
                                       ;   (position(particle, xyz): sphere centres)
        double radius(particle)        ; disk radii, > 0
        int    contacts(contact, pair) ; optional: 0-based indices i < j of touching
                                       ;   non-rattler pairs (overlap > 0)
        byte   rattler(particle)       ; optional: 1 for rattlers, 0 otherwise
                                       ;   (CF flag_values/flag_meanings)
    global attributes:
        box_length    double  required: side L of the periodic square box (area L**2)
                              or cube (volume L**3)
        dim           int     optional: the dimension d, 3 for spheres in a cube; written
                              only when it is not 2 (a file without it holds disks, so
                              the files of disks are what they were before it existed)
        pressure      double  optional: virial pressure p / k
        phi           double  optional: packing fraction sum(pi r**2) / L**2
                              (spheres: sum(4 pi r**3 / 3) / L**3)
        residual      double  optional: max |F_i| / mean contact force (non-rattlers)
        seed          int     optional: seed the packing was made from (a decimal
                              string if it does not fit in int64)
        n_iterations  int     optional: FIRE steps used to make it
        meta_<key>            optional: the entries of ``Packing.meta`` (numbers,
                              strings, or 1-d arrays of them; bools are stored as 0/1)
        meta_contact_exponent double  optional: alpha of the contact law
                              V = (k / alpha) delta**alpha, in (1, 4]; written only
                              when it is not 2 (a file without it is harmonic, so
                              harmonic files are what they were before it existed)
        Conventions, title, jamrheo_version, git_commit, ..., created: provenance
                              (see :func:`pipeline.storage.provenance`), not read back

Every variable has ``units`` and ``long_name`` attributes. Only ``position``,
``radius`` and ``box_length`` are required to read a file; ``rattler`` may
also be stored as 0/1 integers or booleans of any width. The width of
``position`` must be the file's ``dim`` (2 when absent): a file of three
columns without ``dim = 3`` is refused, and :func:`read_packing` with
``dim=`` refuses, in one line, a file of the other dimension.

**Text** (``.txt``, ``.dat`` or any other extension)::

    # box_length 12.345
    # jamrheo packing: 64 disks, columns: x y radius
    # pressure 0.001        <- optional scalar fields, read back
    # phi 0.8412
    # seed 12
    # contact_exponent 2.5  <- only for a contact law other than harmonic (alpha = 2)
    0.12345 3.4567 0.5      <- one "x y radius" line per particle
    ...

Spheres (d = 3) add ``# dim 3`` to the header and have one "x y z radius"
line per particle; a text file without ``# dim`` holds disks.

The ``# box_length L`` comment (also ``# box_length = L`` or ``: L``) is
required, once, normally as the first line. The comments ``# pressure``,
``# phi``, ``# residual`` (numbers) and ``# seed``, ``# n_iterations``
(integers), in the same forms, are optional, at most once each, and read
back into the packing's fields; ``# contact_exponent`` (a number in (1, 4],
written only when it is not 2) is read back into ``meta``; every other line
starting with ``#`` and blank lines are ignored. Columns are whitespace separated. The text format
carries the geometry and these scalar fields: contacts and rattlers are
recomputed by :func:`pipeline.packing.describe_packing`, ``meta`` is not kept
(``.xyz`` keeps its scalar entries, netCDF all of it). Numbers are written
with ``%.17g`` (fields with ``repr``) so they read back exactly.

In both formats positions outside ``[0, L)`` are wrapped into the box on
reading. A malformed file raises :class:`~pipeline.errors.PackingFileError`
whose message names the file (and the line, for text) and the problem.
"""

from __future__ import annotations

import logging
import math
import re
from pathlib import Path

import numpy as np

from pipeline.dimension import DIM, SUPPORTED_DIMENSIONS, dimension
from pipeline.errors import InputError, PackingFileError
from pipeline.exchange import EXCHANGE_SUFFIXES, read_exchange, read_gsd, write_exchange
from pipeline.packing import (
    CONTACT_EXPONENT,
    Packing,
    check_contact_exponent,
    record_dim,
    validate_contacts,
    validate_geometry,
    validate_rattler,
)
from pipeline.storage import atomic_path, write_variables

logger = logging.getLogger(__name__)

__all__ = ["read_packing", "write_packing"]

#: Units attribute of lengths (positions, radii, box length).
LENGTH_UNITS = "1"
LENGTH_UNITS_NOTE = "length unit of the disk radii"

_NETCDF_SUFFIXES = {".nc", ".nc4", ".cdf", ".netcdf", ".h5", ".hdf5"}
_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_GSD_MAGIC = (0x65DF65DF65DF65DF).to_bytes(8, "little")  # the GSD file header's magic number
_TEXT_EXCHANGE_SUFFIXES = {".xyz", ".extxyz", ".data"}
_META_PREFIX = "meta_"
_FLOAT_ATTRS = ("pressure", "phi", "residual")
_INT_ATTRS = ("seed", "n_iterations")
_BOX_LINE = re.compile(r"^#\s*box_length\b\s*[:=]?\s*(.*?)\s*$")
_FIELD_LINE = re.compile(r"^#\s*(pressure|phi|residual|seed|n_iterations)\b\s*[:=]?\s*(.*?)\s*$")
#: The meta entry of the contact exponent (netCDF ``meta_contact_exponent``, text ``# contact_exponent``).
_EXPONENT_KEY = "contact_exponent"
_EXPONENT_LINE = re.compile(r"^#\s*contact_exponent\b\s*[:=]?\s*(.*?)\s*$")
#: The attribute (netCDF) and header line (text) of the dimension, written only when it is not 2.
_DIM_KEY = "dim"
_DIM_LINE = re.compile(r"^#\s*dim\b\s*[:=]?\s*(.*?)\s*$")
#: The coordinate dimension of ``position`` in a netCDF file, by d.
_COORD_DIM = {2: "xy", 3: "xyz"}
#: The columns of a text packing, by d.
_TEXT_COLUMNS = {2: "x y radius", 3: "x y z radius"}


# --------------------------------------------------------------------------- validation
def _file_exponent(value, where: str) -> float:
    """The contact exponent a file records, checked (PackingFileError naming the file, one line)."""
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(-1)[0]
    if isinstance(value, str):  # a text header
        try:
            value = float(value)
        except ValueError:
            pass  # refused below, with the text in the message
    try:
        return check_contact_exponent(value)
    except InputError as exc:
        raise PackingFileError(f"{where}: {exc}") from None


def _written_exponent(packing: Packing, where: str):
    """The contact exponent to write: None for a harmonic packing (alpha = 2 is what a file without one means)."""
    value = (packing.meta or {}).get(_EXPONENT_KEY)
    if value is None:
        return None
    try:
        alpha = check_contact_exponent(value)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
    return None if alpha == CONTACT_EXPONENT else alpha


def _file_dim(value, where: str) -> int:
    """The dimension a file records (its ``dim`` attribute or ``# dim`` line): 2 or 3, else PackingFileError."""
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(-1)[0]
    if isinstance(value, np.generic):
        value = value.item()
    try:
        d = int(value) if float(value) == int(float(value)) else None
    except (TypeError, ValueError, OverflowError):
        d = None
    if d not in SUPPORTED_DIMENSIONS:
        raise PackingFileError(f"{where}: dim must be 2 (disks) or 3 (spheres), got {value!r}")
    return d


def _dimension_name(d: int) -> str:
    return {2: "2D packing of disks", 3: "3D packing of spheres"}[d]


# --------------------------------------------------------------------------- reading
def read_packing(path, dim: int | None = None) -> Packing:
    """Read a packing file of either format (see the module docstring for the schema).

    Parameters
    ----------
    path : str or path-like
        netCDF, text or exchange-format packing file. The format is detected
        from the file's content in the order of the module docstring (netCDF
        or GSD signature bytes first), so a text file named ``.nc`` or a
        netCDF file named ``.dat`` is read correctly.
    dim : {2, 3}, optional
        The dimension the caller requires; None (the default) takes the
        file's (``Packing.dim`` says which).

    Returns
    -------
    Packing
        Positions wrapped into ``[0, box_length)``. Fields the file does not
        record are ``None`` (text files carry geometry only).

    Raises
    ------
    PackingFileError
        The file is missing, unreadable, not a packing, or malformed, or
        holds a packing of another dimension than ``dim``; the message names
        the file and the problem, in one line.
    InputError
        ``dim`` is neither None, 2 nor 3.
    """
    if dim is not None:
        dim = dimension(dim).d
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except FileNotFoundError:
        raise PackingFileError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise PackingFileError(f"{path}: is a directory, not a packing file") from None
    except OSError as exc:
        raise PackingFileError(f"{path}: cannot read file: {exc.strerror or exc}") from None
    if not head:
        raise PackingFileError(f"{path}: empty file, not a packing")
    suffix = path.suffix.lower()
    if _is_netcdf(head):
        packing = _read_netcdf(path)
    elif head.startswith(_GSD_MAGIC):
        packing = read_gsd(path)
    elif suffix in _NETCDF_SUFFIXES and not head.lstrip().startswith(b"#"):
        raise PackingFileError(
            f"{path}: corrupt or truncated netCDF file (no netCDF/HDF5 signature at the start)"
        )
    elif suffix == ".gsd":
        raise PackingFileError(f"{path}: corrupt or truncated GSD file (no GSD signature at the start)")
    elif suffix in _TEXT_EXCHANGE_SUFFIXES and not _first_line_is_comment(path):
        packing = read_exchange(path)
    else:
        packing = _read_text(path)
    if dim is not None and packing.dim != dim:
        raise PackingFileError(f"{path}: a {_dimension_name(packing.dim)}, where a "
                               f"{_dimension_name(dim)} is required")
    logger.debug("read %s: N=%d, d=%d, L=%g", path, packing.n_particles, packing.dim, packing.box_length)
    return packing


def _first_line_is_comment(path: Path) -> bool:
    """Whether the first non-blank line of ``path`` starts with ``#`` (a text packing's header)."""
    try:
        with open(path, "rb") as fh:
            for line in fh:
                line = line.strip().lstrip(b"\xef\xbb\xbf")  # a byte-order mark
                if line:
                    return line.startswith(b"#")
    except OSError as exc:
        raise PackingFileError(f"{path}: cannot read file: {exc.strerror or exc}") from None
    return False


def _is_netcdf(head: bytes) -> bool:
    return head.startswith(_HDF5_SIGNATURE) or (len(head) >= 4 and head[:3] == b"CDF" and head[3] in (1, 2, 5))


def _read_netcdf(path: Path) -> Packing:
    # netCDF4 directly, not xarray: reading a packing (info, convert, a study's tasks)
    # should not pay xarray's import
    import netCDF4

    try:
        with netCDF4.Dataset(path) as nc:
            nc.set_auto_scale(True)
            variables = {name: _values(var) for name, var in nc.variables.items()}
            attrs = {name: nc.getncattr(name) for name in nc.ncattrs()}
    except (OSError, RuntimeError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise PackingFileError(f"{path}: corrupt or truncated netCDF file ({exc})") from None
    where = str(path)
    for name, value in variables.items():
        if isinstance(value, np.ma.MaskedArray):
            raise PackingFileError(f"{where}: variable '{name}' has missing values ({int(value.mask.sum())} "
                                   "entries equal its _FillValue)")
    for name in ("position", "radius"):
        if name not in variables:
            present = ", ".join(sorted(variables)) or "none"
            raise PackingFileError(
                f"{where}: not a packing file: no variable '{name}' (variables present: {present})"
            )
    if "box_length" not in attrs:
        raise PackingFileError(f"{where}: missing global attribute 'box_length'")
    d = _file_dim(attrs[_DIM_KEY], where) if _DIM_KEY in attrs else DIM
    position, radius, box = validate_geometry(
        variables["position"], variables["radius"], _scalar(attrs["box_length"]), where, dim=d
    )
    n = radius.shape[0]
    contacts = variables.get("contacts")
    if contacts is not None:
        contacts = validate_contacts(contacts, n, where)
    rattler = variables.get("rattler")
    if rattler is not None:
        rattler = validate_rattler(rattler, n, where)
    fields = {}
    for key in _FLOAT_ATTRS + _INT_ATTRS:
        if key in attrs:
            kind, noun = (float, "a number") if key in _FLOAT_ATTRS else (int, "an integer")
            try:
                fields[key] = kind(_scalar(attrs[key]))
            except (TypeError, ValueError):
                raise PackingFileError(f"{where}: attribute '{key}' is not {noun}: {attrs[key]!r}") from None
    meta = {
        key[len(_META_PREFIX):]: _from_attr(value)
        for key, value in attrs.items()
        if key.startswith(_META_PREFIX)
    }
    if _EXPONENT_KEY in meta:
        meta[_EXPONENT_KEY] = _file_exponent(meta[_EXPONENT_KEY], where)
    return Packing(
        position=position,
        radius=radius,
        box_length=box,
        contacts=contacts,
        rattler=rattler,
        meta=meta,
        **fields,
    )


def _values(var):
    """A netCDF4 variable's values: missing floats as NaN (as xarray decodes them), else masked integers."""
    values = var[...]
    if isinstance(values, np.ma.MaskedArray):
        if not np.ma.count_masked(values):
            return np.asarray(values.data)
        if values.dtype.kind == "f":
            return values.filled(np.nan)
        return values
    return np.asarray(values)


def _scalar(value):
    """A netCDF attribute as a Python scalar (1-element arrays unpacked)."""
    if isinstance(value, np.ndarray):
        if value.size != 1:
            raise ValueError(f"expected a single value, got {value.size}")
        value = value.reshape(-1)[0]
    return value.item() if isinstance(value, np.generic) else value


def _from_attr(value):
    if isinstance(value, np.ndarray):
        return value.item() if value.ndim == 0 else value
    return value.item() if isinstance(value, np.generic) else value


def _read_text(path: Path) -> Packing:
    try:
        text = path.read_text(encoding="utf-8-sig")  # tolerate a byte-order mark
    except UnicodeDecodeError:
        raise PackingFileError(
            f"{path}: not a packing file: neither netCDF nor UTF-8 text"
        ) from None
    except OSError as exc:
        raise PackingFileError(f"{path}: cannot read file: {exc.strerror or exc}") from None
    box = None
    box_line = None
    rows = []
    header, header_lines = {}, {}
    meta = {}
    d = DIM
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            field = _FIELD_LINE.match(stripped)
            if field is not None:
                key, value = field.groups()
                if key in header_lines:
                    raise PackingFileError(
                        f"{path}, line {lineno}: {key} given twice (first on line {header_lines[key]})")
                header[key] = _text_field(path, lineno, key, value)
                header_lines[key] = lineno
                continue
            exponent = _EXPONENT_LINE.match(stripped)
            if exponent is not None:
                if _EXPONENT_KEY in header_lines:
                    raise PackingFileError(f"{path}, line {lineno}: {_EXPONENT_KEY} given twice "
                                           f"(first on line {header_lines[_EXPONENT_KEY]})")
                meta[_EXPONENT_KEY] = _file_exponent(exponent.group(1), f"{path}, line {lineno}")
                header_lines[_EXPONENT_KEY] = lineno
                continue
            dim_line = _DIM_LINE.match(stripped)
            if dim_line is not None:
                if _DIM_KEY in header_lines:
                    raise PackingFileError(f"{path}, line {lineno}: {_DIM_KEY} given twice "
                                           f"(first on line {header_lines[_DIM_KEY]})")
                if rows:
                    raise PackingFileError(f"{path}, line {lineno}: '# dim' must come before the particle lines")
                d = _file_dim(dim_line.group(1), f"{path}, line {lineno}")
                header_lines[_DIM_KEY] = lineno
                continue
            match = _BOX_LINE.match(stripped)
            if match is None:
                continue
            if box_line is not None:
                raise PackingFileError(
                    f"{path}, line {lineno}: box_length given twice (first on line {box_line})"
                )
            try:
                box = float(match.group(1))
            except ValueError:
                raise PackingFileError(
                    f"{path}, line {lineno}: box_length is not a number: {match.group(1)!r}"
                ) from None
            if not math.isfinite(box) or box <= 0:
                raise PackingFileError(
                    f"{path}, line {lineno}: box_length must be positive and finite, got {box}"
                )
            box_line = lineno
            continue
        fields = stripped.split()
        if len(fields) != d + 1:
            raise PackingFileError(
                f"{path}, line {lineno}: wrong column count: expected {d + 1} columns "
                f"'{_TEXT_COLUMNS[d]}', got {len(fields)}"
            )
        try:
            values = tuple(float(f) for f in fields)
        except ValueError:
            raise PackingFileError(
                f"{path}, line {lineno}: not a number in {stripped!r}"
            ) from None
        if not all(math.isfinite(v) for v in values):
            raise PackingFileError(f"{path}, line {lineno}: non-finite value (NaN or inf) in {stripped!r}")
        if values[-1] <= 0:
            raise PackingFileError(f"{path}, line {lineno}: negative or zero radius {values[-1]}")
        rows.append(values)
    if box is None:
        raise PackingFileError(
            f"{path}: missing box length: no '# box_length L' comment line "
            "(a text packing starts with '# box_length L', then one 'x y radius' line per particle)"
        )
    data = np.array(rows, dtype=np.float64).reshape(-1, d + 1)
    position, radius, box = validate_geometry(data[:, :d], data[:, d], box, str(path), dim=d)
    return Packing(position=position, radius=radius, box_length=box, meta=meta, **header)


def _text_field(path: Path, lineno: int, key: str, value: str):
    """The value of a ``# key value`` header line of a text packing (a float or an int field)."""
    kind, noun = (float, "a number") if key in _FLOAT_ATTRS else (int, "an integer")
    try:
        return kind(value)
    except ValueError:
        raise PackingFileError(f"{path}, line {lineno}: {key} is not {noun}: {value!r}") from None


# --------------------------------------------------------------------------- writing
def write_packing(packing: Packing, path) -> None:
    """Write ``packing`` to ``path`` atomically; the format chosen by the suffix.

    Parameters
    ----------
    packing : Packing
        Every field that is not ``None`` is recorded in netCDF (``.nc``,
        schema in the module docstring); the text format (any suffix that is
        neither netCDF nor an exchange format) records the geometry and the
        scalar fields in its header; ``.xyz``/``.extxyz``, ``.gsd`` and
        ``.data`` are written by :func:`pipeline.exchange.write_exchange`.
    path : str or path-like
        Destination. Written under a temporary name and renamed when
        complete (:func:`pipeline.storage.atomic_path`).

    Raises
    ------
    InputError
        The packing is inconsistent (shapes, non-finite values, radii <= 0),
        ``meta`` holds a value netCDF attributes cannot represent, or the
        file cannot be written (the destination is left untouched).
    """
    path = Path(path)
    where = f"cannot write {path}"
    # the exchange writers validate the dimension they write themselves (pipeline.exchange)
    d = record_dim(packing)
    position, radius, box = validate_geometry(packing.position, packing.radius, packing.box_length, where, dim=d)
    try:
        if path.suffix.lower() in _NETCDF_SUFFIXES:
            _write_netcdf(packing, position, radius, box, path, where)
        elif path.suffix.lower() in EXCHANGE_SUFFIXES:
            write_exchange(packing, path)
        else:
            _write_text(packing, position, radius, box, path)
    except OSError as exc:  # missing permissions, full disk, a directory in the way
        raise InputError(f"{where}: {exc.strerror or exc}") from None
    logger.info("wrote packing %s (N=%d)", path, radius.shape[0])


def _write_text(packing: Packing, position, radius, box, path: Path) -> None:
    d = position.shape[1]
    header = [f"# box_length {box:.17g}"]
    if d == DIM:
        header.append(f"# jamrheo packing: {radius.shape[0]} disks, columns: x y radius")
    else:
        header.append(f"# jamrheo packing: {radius.shape[0]} spheres, columns: {_TEXT_COLUMNS[d]}")
        header.append(f"# {_DIM_KEY} {d}")
    for key in _FLOAT_ATTRS + _INT_ATTRS:
        value = getattr(packing, key)
        value = None if value is None else float(value) if key in _FLOAT_ATTRS else int(value)
        if value is not None:
            header.append(f"# {key} {value!r}")
    alpha = _written_exponent(packing, f"cannot write {path}")
    if alpha is not None:
        header.append(f"# {_EXPONENT_KEY} {alpha!r}")
    if packing.rattler is not None:
        header.append(f"# rattlers {int(np.count_nonzero(packing.rattler))}")
    data = np.column_stack([position, radius])
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write("\n".join(header) + "\n")
            np.savetxt(fh, data, fmt="%.17g")


def _write_netcdf(packing: Packing, position, radius, box, path: Path, where: str) -> None:
    n = radius.shape[0]
    d = position.shape[1]
    disks = d == DIM  # the strings of a file of disks are what they were before d = 3
    length = {"units": LENGTH_UNITS, "comment": f"lengths in the {LENGTH_UNITS_NOTE}"}
    variables = {
        "position": (("particle", _COORD_DIM[d]), position,
                     {"long_name": "disk centre position" if disks else "sphere centre position", **length}),
        "radius": (("particle",), radius, {"long_name": "disk radius" if disks else "sphere radius", **length}),
    }
    if packing.contacts is not None:
        contacts = validate_contacts(packing.contacts, n, where)
        variables["contacts"] = (("contact", "pair"), contacts.astype(np.int32),
                                 {"long_name": "indices of contacting non-rattler pairs (0-based, i < j)",
                                  "units": "1"})
    if packing.rattler is not None:
        rattler = validate_rattler(packing.rattler, n, where)
        variables["rattler"] = (("particle",), rattler.astype(np.int8),
                                {"long_name": f"rattler flag (fewer than {d + 1} contacts after iterative removal)",
                                 "units": "1", "flag_values": np.array([0, 1], dtype=np.int8),
                                 "flag_meanings": "backbone rattler"})
    attrs = {
        "title": "jammed packing of soft disks in a periodic square box" if disks
        else "jammed packing of soft spheres in a periodic cube",
        "Conventions": "CF-1.8",
        "box_length": box,
        "box_length_units": LENGTH_UNITS_NOTE,
    }
    if not disks:
        attrs[_DIM_KEY] = np.int32(d)
    for key in _FLOAT_ATTRS:
        value = getattr(packing, key)
        if value is not None:
            attrs[key] = float(value)
    if packing.pressure is not None:
        attrs["pressure_units"] = "k (contact stiffness)"
    for key in _INT_ATTRS:
        value = getattr(packing, key)
        if value is not None:
            value = int(value)
            attrs[key] = value if -(2**63) <= value < 2**63 else str(value)
    alpha = _written_exponent(packing, where)
    for key, value in (packing.meta or {}).items():
        if key == _EXPONENT_KEY:
            # only a non-harmonic law is written (harmonic files keep their bytes)
            value = alpha
        converted = _to_attr(key, value, where)
        if converted is not None:
            attrs[_META_PREFIX + str(key)] = converted
    try:
        write_variables(path, variables, attrs)
    except (TypeError, ValueError) as exc:  # e.g. an attribute netCDF cannot store
        raise InputError(f"{where}: {exc}") from None


def _to_attr(key, value, where: str):
    """A ``meta`` value as a netCDF attribute (None -> omitted, bool -> 0/1)."""
    if value is None:
        logger.debug("meta entry %r is None: not written", key)
        return None
    if isinstance(value, (bool, np.bool_)):
        return np.int8(value)
    if isinstance(value, (str, int, float, np.integer, np.floating)):
        return value
    if isinstance(value, (list, tuple, np.ndarray)):
        array = np.asarray(value)
        if array.ndim == 1 and array.size and array.dtype.kind in "biufU":
            return array.astype(np.int8) if array.dtype.kind == "b" else (
                list(array.tolist()) if array.dtype.kind == "U" else array)
    raise InputError(
        f"{where}: meta entry {key!r} of type {type(value).__name__} cannot be stored as a "
        "netCDF attribute (use numbers, strings, or 1-d sequences of them)"
    )
