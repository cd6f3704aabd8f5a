r"""Exchange formats: packings in and out of ASE, HOOMD-blue and LAMMPS.

:func:`write_exchange` and :func:`read_exchange` choose the format by the
file suffix (:data:`EXCHANGE_SUFFIXES`, case-insensitive):

========================  ===========================  =====================================
suffix                    format                       read by
========================  ===========================  =====================================
``.xyz``, ``.extxyz``     extended XYZ                 ``ase.io.read``, OVITO, VMD, ...
``.gsd``                  HOOMD-blue GSD (one frame)   ``gsd.hoomd.open``, HOOMD-blue, OVITO
``.data``                 LAMMPS data, atom_style      LAMMPS ``read_data``, OVITO
                          sphere, 2d or 3d
========================  ===========================  =====================================

Every format holds disks (d = 2) and spheres (d = 3, issue 26); the schemas
below are written for disks, and *Spheres* at the end says what changes.
A file says its dimension and a reader returns a packing of that
dimension; ``read_exchange(path, dim=...)`` refuses, in one line, a file of
the other one.

What each keeps (the details are under each schema below):

* ``.xyz`` and ``.data``: positions, radii and box length exactly (decimal
  ``%.17g``), the scalar fields (pressure, phi, residual, seed, n_iterations)
  and the *scalar* entries of ``Packing.meta`` (numbers, bools, one-line
  strings) with their types. Lost: contacts and rattlers (recomputed by
  :func:`pipeline.packing.describe_packing`), non-scalar ``meta`` entries
  (lists, arrays; logged at INFO level when dropped).
* ``.gsd``: HOOMD's standard fields are float32, which loses precision (see
  below); by default the file also carries exact float64 copies of the
  geometry, the contacts, the rattlers and all JSON-representable metadata
  in ``log/jamrheo/*`` chunks, and :func:`read_gsd` uses them whenever they
  still describe the frame, so a .gsd written here reads back bit for bit.

Lengths are in the length unit of the radii; the pressure is in units of the
contact stiffness k (as in :mod:`pipeline.packing_io`). Every reader wraps
positions into ``[0, L)`` and raises :class:`~pipeline.errors.PackingFileError`
whose message names the file (and the line, for text) and the problem; every
writer writes atomically (:func:`pipeline.storage.atomic_path`) and raises
:class:`~pipeline.errors.InputError` for a packing it cannot write.

Metadata as key=value pairs (``.xyz`` comment line, ``.data`` header comments)
------------------------------------------------------------------------------
The grammar is ASE's extended-XYZ one: whitespace-separated ``key=value``;
a value is a bare token or a double-quoted string with ``\"`` and ``\\``
escapes. Written::

    pressure=0.001 phi=0.84 residual=3e-11 seed=12 n_iterations=4711
    protocol="enthalpy-FIRE2-Newton" meta_distribution="bidisperse"
    meta_z=4.02 meta_n_rattlers=5 meta_flag=T

* ``pressure``, ``phi``, ``residual``: floats (``repr``: shortest exact decimal,
  always with a ``.`` or an exponent, or ``nan``/``inf``); ``seed``,
  ``n_iterations``: integers (any size). Absent fields are not written.
* ``protocol``: ``meta["pressure_control"]`` (the protocol that made the
  packing) when it is a string; read back into ``meta["pressure_control"]``.
* ``meta_<key>``: every other scalar entry of ``meta``: bools as ``T``/``F``,
  integers, floats as above, strings always quoted. Entries that are ``None``,
  not scalars, strings with control or line-break characters, or keys with
  whitespace, ``=``, quotes or brackets are not written (logged at INFO level).
* On reading, bare ``T``/``F``/``True``/``False`` are bools, bare integers
  ints, other bare numbers floats, quoted values strings (even ``"12"``; ASE
  itself would turn that into an int); ``meta_`` is stripped; other keys that
  a foreign file carries (not ``Lattice``, ``Properties``, ``pbc``, ``Origin``)
  go into ``meta`` under their own name.

Extended XYZ (``.xyz``)
-----------------------
::

    3
    Lattice="L 0 0 0 L 0 0 0 Lz" Properties=species:S:1:pos:R:3:radius:R:1 pbc="T T F" pressure=...
    X  x  y  0  r
    ...

One species ``X`` (ASE's dummy element: ASE accepts only chemical symbols);
z = 0; ``Lz`` is the largest disk diameter (the thinnest slab that holds every
disk seen as a sphere: ASE and OVITO want a non-singular cell, and with
``pbc`` F along z its value is otherwise irrelevant). Read back: the last frame
of the file, ``Lattice`` required (its in-plane part must be a square
``L 0 0 / 0 L 0``), ``pbc`` if present must be periodic in x and y, the
Properties must hold ``pos`` (R:2 or R:3) and ``radius`` (R:1) columns in any
order among others, z must be the same for every particle, an ``Origin`` (as
OVITO writes) is subtracted.

HOOMD-blue GSD (``.gsd``)
-------------------------
One frame of the ``hoomd`` schema written with :mod:`gsd.hoomd`::

    configuration/step        uint64   0
    configuration/dimensions  uint8    2
    configuration/box         float32  [L, L, 0, 0, 0, 0]
    particles/N               uint32   N
    particles/types           ["A"]    (one type; typeid 0 for all)
    particles/position        float32  (N, 3): (x - L/2, y - L/2, 0), in [-L/2, L/2)
    particles/diameter        float32  (N,): 2 r
    log/jamrheo/position      float64  (N, 2): exact positions in [0, L)
    log/jamrheo/radius        float64  (N,):   exact radii
    log/jamrheo/box_length    float64  (1,):   exact L
    log/jamrheo/contacts      int64    (M, 2): optional, ``Packing.contacts``
    log/jamrheo/rattler       uint8    (N,):   optional, ``Packing.rattler`` as 0/1
    log/jamrheo/metadata      uint8    UTF-8 JSON object: pressure, phi, residual,
                                       seed, n_iterations (when set) and "meta": the
                                       JSON-representable entries of ``Packing.meta``

The ``log/jamrheo/*`` chunks are omitted with ``write_gsd(..., float64_copy=False)``
(plain HOOMD file), all but one: a packing of a contact law other than the
harmonic one (``meta["contact_exponent"]`` alpha != 2) always carries
``log/jamrheo/contact_exponent`` (float64, (1,)), so that a Hertzian packing
never reads back as a harmonic one, whichever fields are read. GSD stores any dtype in a chunk, but HOOMD-blue reads
float32 positions and diameters, so the standard fields stay float32.

*What float32 loses.* float32 has a 24-bit significand: a centred coordinate
``|x - L/2| <= L/2`` is rounded by up to ``2**-25 L`` (relative 6e-8 of the
coordinate), a diameter by a relative ``2**-24`` (6e-8), the box side too.
Overlaps in a jammed packing at pressure p are of order p (in units of the
diameter), so the rounding changes the contact forces by a relative ~
``L 1e-7 / p``, and the force balance of a Newton-polished packing is lost.
Measured (bidisperse, seed 1, float32 fields only, residual from
:func:`pipeline.packing.describe_packing`)::

    N     p      residual float64 -> float32   contacts, rattlers
    256   1e-2   4e-11 -> 2e-4                 unchanged
    256   1e-3   1e-11 -> 3e-3                 unchanged
    256   1e-4   9e-11 -> 2e-2                 unchanged
    256   1e-5   8e-10 -> 2e-1                 unchanged
    1024  1e-4   2e-10 -> 4e-2                 unchanged

(the virial pressure moves by a relative 1e-6 to 1e-3); near p ~ 1e-6 the
position error reaches the overlaps and the contact network changes. A
packing read from the float32 fields alone (a file from HOOMD, or one whose
``log/jamrheo/*`` copies no longer match its standard fields) therefore carries
``meta["position_precision"] = "float32"``, no contacts, rattlers or
metadata, and a WARNING is logged: minimise it again before computing a
response. The float64 copies are used only when rounding them as the writer
does reproduces the stored float32 box, positions and diameters exactly (a
HOOMD run that appends frames to the file leaves frame 0's log chunks, which
``gsd`` hands out for every frame, describing the wrong positions; this check
catches that). :func:`read_gsd` reads the last frame.

LAMMPS data (``.data``)
-----------------------
For ``atom_style sphere`` with ``dimension 2``::

    LAMMPS data file: jamrheo packing of N disks (atom_style sphere, dimension 2)
    # jamrheo: pressure=0.001       <- one key=value per comment line
    # jamrheo: seed=12

    N atoms
    1 atom types

    0 L xlo xhi
    0 L ylo yhi
    -d/2 d/2 zlo zhi                <- thin slab: d the largest diameter

    Atoms # sphere

    1 1 diameter density x y 0      <- id type diameter density x y z, ids 1..N
    ...

Numbers are written with ``%.17g``; ``density`` is 1 (LAMMPS makes the mass
``density * (4/3) pi r**3``; the model here is overdamped, so masses do not
enter, and the reader ignores the column). Every line is shorter than LAMMPS's
256-character line buffer; a metadata line that would not be is dropped
(logged). On reading, the first line is skipped (as LAMMPS does), ``#``
comments anywhere are ignored except the ``# jamrheo:`` header lines, header
keywords other than ``atoms``, ``xlo xhi``, ``ylo yhi``, ``xy xz yz`` (tilts
must be 0) are ignored, as are all sections but ``Atoms``; the ``Atoms``
section must hold exactly N lines of 7 columns, or 10 with image flags (as
``write_data`` writes them, ignored: positions are wrapped), in any id order
(sorted by id on reading); a style hint other than ``# sphere`` is an error.
Positions are taken relative to ``xlo``, ``ylo`` (exact when those are 0, as
here) and the box must be square.

Spheres (d = 3)
---------------
What changes for a packing of spheres in a periodic cube of side L:

* ``.xyz``: ``Lattice="L 0 0 0 L 0 0 0 L"``, ``pbc="T T T"`` and the z
  column. Read as spheres when the z coordinates differ (a disk packing has
  one z for every particle, whatever its ``pbc`` says: ASE writes disks with
  ``pbc="T T T"`` too); the cell must then be the cube and ``pbc``, if given,
  periodic in z.
* ``.gsd``: ``configuration/dimensions`` 3, ``box`` ``[L, L, L, 0, 0, 0]``,
  positions centred in all three coordinates, and ``log/jamrheo/position``
  of shape (N, 3). The reader takes the dimension from
  ``configuration/dimensions`` (a 3d frame must be in a cube).
* ``.data``: the title says ``dimension 3``, ``0 L zlo zhi`` and the z
  column (``dimension 3`` is the LAMMPS default). Read as spheres when the z
  coordinates differ; the box must then be a cube, z taken relative to ``zlo``.
"""

from __future__ import annotations

import json
import logging
import math
import re
import types
import unicodedata
from pathlib import Path

import numpy as np

from pipeline.errors import InputError, PackingFileError
from pipeline.packing import (
    CONTACT_EXPONENT,
    Packing,
    check_contact_exponent,
    contact_exponent_of,
    record_dim,
    validate_contacts,
    validate_geometry,
    validate_rattler,
)
from pipeline.storage import atomic_path

logger = logging.getLogger(__name__)

__all__ = [
    "EXCHANGE_SUFFIXES",
    "read_exchange",
    "write_exchange",
    "read_xyz",
    "write_xyz",
    "read_gsd",
    "write_gsd",
    "read_lammps_data",
    "write_lammps_data",
]

#: File suffix (lower case) -> exchange format name.
EXCHANGE_SUFFIXES = types.MappingProxyType({
    ".xyz": "extxyz",
    ".extxyz": "extxyz",
    ".gsd": "gsd",
    ".data": "lammps-data",
})

_FLOAT_FIELDS = ("pressure", "phi", "residual")
_INT_FIELDS = ("seed", "n_iterations")
_PROTOCOL_KEY = "protocol"
_PROTOCOL_META = "pressure_control"
_META_PREFIX = "meta_"
_XYZ_RESERVED = ("Lattice", "Properties", "pbc", "Origin")
_XYZ_SPECIES = "X"
_XYZ_PROPERTIES = "species:S:1:pos:R:3:radius:R:1"
_GSD_LOG = "jamrheo/"
_GSD_TYPE = "A"
#: precision flag set in ``meta`` of a packing read from float32 fields only
PRECISION_KEY = "position_precision"
_LAMMPS_META = "# jamrheo: "
_LAMMPS_MAX_LINE = 250  # LAMMPS reads lines into a 256-byte buffer
_LAMMPS_DENSITY = 1.0
_KEY = re.compile(r"[^\s=\"'\\{}\[\]]+")
_INT_TOKEN = re.compile(r"[+-]?\d+")
_BOOLS = {"T": True, "True": True, "true": True, "TRUE": True,
          "F": False, "False": False, "false": False, "FALSE": False}
_SKIP = object()


# --------------------------------------------------------------------------- dispatch
def _check_dim(packing: Packing, dim, path: Path) -> Packing:
    """``packing``, or PackingFileError if ``dim`` is given and the file holds another dimension."""
    if dim is not None and packing.dim != dim:
        what = {2: "disks", 3: "spheres"}
        raise PackingFileError(f"{path}: a {packing.dim}d packing ({what.get(packing.dim, '?')}), "
                               f"expected a {dim}d one ({what.get(dim, '?')})")
    return packing


def _format_of(path: Path, error):
    fmt = EXCHANGE_SUFFIXES.get(path.suffix.lower())
    if fmt is None:
        known = ", ".join(EXCHANGE_SUFFIXES)
        raise error(f"{path}: not an exchange format: suffix {path.suffix!r} (expected one of {known})")
    return fmt


def read_exchange(path, dim: int | None = None) -> Packing:
    """Read a packing from an exchange file, the format chosen by its suffix.

    Parameters
    ----------
    path : str or path-like
        ``.xyz``/``.extxyz`` (extended XYZ), ``.gsd`` (HOOMD-blue) or
        ``.data`` (LAMMPS data); see the module docstring for the schemas.
    dim : {2, 3}, optional
        The dimension the caller needs: a file of the other one is refused.
        None (default) returns the file's own.

    Returns
    -------
    Packing
        Positions wrapped into ``[0, box_length)``; fields the file does not
        record are ``None``.

    Raises
    ------
    PackingFileError
        Unknown suffix, the file is missing, unreadable or malformed, or not
        of dimension ``dim``; the message names the file and the problem.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> import numpy as np
    >>> from pipeline.packing import Packing
    >>> pk = Packing(position=np.array([[0.1, 0.2], [1.5, 2.5]]), radius=np.array([0.5, 0.7]),
    ...              box_length=4.0, pressure=1e-3, seed=7, meta={"distribution": "bidisperse"})
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "pk.xyz"
    >>> write_exchange(pk, out)
    >>> print(out.read_text(), end="")
    2
    Lattice="4 0 0 0 4 0 0 0 1.3999999999999999" Properties=species:S:1:pos:R:3:radius:R:1 pbc="T T F" \
pressure=0.001 seed=7 meta_distribution="bidisperse"
    X 0.10000000000000001 0.20000000000000001 0 0.5
    X 1.5 2.5 0 0.69999999999999996
    >>> back = read_exchange(out)
    >>> bool((back.position == pk.position).all() and (back.radius == pk.radius).all())
    True
    >>> back.box_length, back.pressure, back.seed, back.meta
    (4.0, 0.001, 7, {'distribution': 'bidisperse'})
    """
    path = Path(path)
    fmt = _format_of(path, PackingFileError)
    packing = _READERS[fmt](path)
    logger.debug("read %s (%s): N=%d, L=%g, d=%d", path, fmt, packing.n_particles, packing.box_length, packing.dim)
    return _check_dim(packing, dim, path)


def write_exchange(packing: Packing, path) -> None:
    """Write ``packing`` to an exchange file, the format chosen by the suffix.

    Parameters
    ----------
    packing : Packing
        The packing; what each format records is listed in the module docstring.
    path : str or path-like
        Destination, ``.xyz``/``.extxyz``, ``.gsd`` or ``.data``. Written
        under a temporary name and renamed when complete.

    Raises
    ------
    InputError
        Unknown suffix, an inconsistent packing (shapes, non-finite values,
        radii <= 0), or the file cannot be written (the destination is left
        untouched).
    """
    path = Path(path)
    fmt = _format_of(path, InputError)
    _WRITERS[fmt](packing, path)


# --------------------------------------------------------------------------- shared helpers
def _write_text(path: Path, text: str, where: str) -> None:
    try:
        with atomic_path(path) as tmp:
            with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
                fh.write(text)
    except OSError as exc:  # missing permissions, full disk, a directory in the way
        raise InputError(f"{where}: {exc.strerror or exc}") from None


def _read_lines(path: Path) -> list[str]:
    """The lines of a text file (universal newlines), with errors naming the file."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise PackingFileError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise PackingFileError(f"{path}: is a directory, not a packing file") from None
    except UnicodeDecodeError:
        raise PackingFileError(f"{path}: not a text file (not UTF-8)") from None
    except OSError as exc:
        raise PackingFileError(f"{path}: cannot read file: {exc.strerror or exc}") from None
    if not text.strip():
        raise PackingFileError(f"{path}: empty file, not a packing")
    lines = text.split("\n")
    while lines and not lines[-1].strip():
        lines.pop()
    return lines


def _float(token: str, where: str, what: str) -> float:
    try:
        value = float(token)
    except ValueError:
        raise PackingFileError(f"{where}: {what} is not a number: {token!r}") from None
    if "_" in token:  # float() accepts 1_0
        raise PackingFileError(f"{where}: {what} is not a number: {token!r}")
    return value


# --------------------------------------------------------------------------- key=value metadata
def _scalar(value):
    """``value`` as a bool, int, float or one-line str, or ``_SKIP``."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, (bool, int, float)):
        return value
    if isinstance(value, str):
        if any(unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp") for c in value):
            return _SKIP
        return value
    return _SKIP


def _metadata_items(packing: Packing, path: Path) -> list[tuple[str, object]]:
    """The scalar metadata of ``packing`` as (key, value) pairs, in the order written."""
    items = []
    for key in _FLOAT_FIELDS + _INT_FIELDS:
        value = getattr(packing, key)
        if value is not None:
            items.append((key, float(value) if key in _FLOAT_FIELDS else int(value)))
    meta = dict(packing.meta or {})
    protocol = _scalar(meta.get(_PROTOCOL_META))
    if isinstance(protocol, str):
        items.append((_PROTOCOL_KEY, protocol))
        del meta[_PROTOCOL_META]
    dropped = []
    for key, value in meta.items():
        value = _scalar(value)
        if not isinstance(key, str) or not _KEY.fullmatch(_META_PREFIX + key) or value is _SKIP:
            dropped.append(repr(key))
            continue
        items.append((_META_PREFIX + key, value))
    if dropped:
        logger.info("%s: meta entries %s are not scalars (or not representable as key=value) and are "
                    "not written", path, ", ".join(dropped))
    return items


def _format_value(value) -> str:
    if isinstance(value, bool):
        return "T" if value else "F"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _format_items(items) -> list[str]:
    return [f"{key}={_format_value(value)}" for key, value in items]


def _parse_key_values(text: str, where: str) -> dict[str, object]:
    """Parse ``key=value`` pairs (ASE's extended-XYZ grammar) into typed values."""
    pairs = {}
    i, n = 0, len(text)
    while i < n:
        if text[i].isspace():
            i += 1
            continue
        start = i
        while i < n and not text[i].isspace() and text[i] != "=":
            i += 1
        key = text[start:i]
        j = i
        while j < n and text[j].isspace():
            j += 1
        if j >= n or text[j] != "=":
            pairs[key] = True  # a bare key means True (ASE)
            continue
        i = j + 1
        while i < n and text[i].isspace():
            i += 1
        opening = text[i] if i < n else ""
        closing = {'"': '"', "'": "'", "{": "}", "[": "]"}.get(opening)
        chars = []
        if closing is not None:
            i += 1
            while i < n and text[i] != closing:
                if text[i] == "\\" and i + 1 < n:
                    i += 1
                chars.append(text[i])
                i += 1
            if i >= n:
                raise PackingFileError(f"{where}: unterminated {opening} in the value of {key!r}")
            i += 1
            pairs[key] = "".join(chars)
        else:
            while i < n and not text[i].isspace():
                if text[i] == "\\" and i + 1 < n:
                    i += 1
                chars.append(text[i])
                i += 1
            pairs[key] = _convert("".join(chars))
    return pairs


def _convert(token: str):
    """A bare key=value token as bool, int, float or (otherwise) str."""
    if token in _BOOLS:
        return _BOOLS[token]
    if _INT_TOKEN.fullmatch(token):
        return int(token)
    if "_" not in token:
        try:
            return float(token)
        except ValueError:
            pass
    return token


def _packing_fields(items: dict, where: str) -> dict:
    """Packing keyword arguments (scalar fields and ``meta``) from parsed key=value pairs."""
    fields, meta = {}, {}
    for key, value in items.items():
        if key in _FLOAT_FIELDS:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise PackingFileError(f"{where}: {key} is not a number: {value!r}")
            fields[key] = float(value)
        elif key in _INT_FIELDS:
            if isinstance(value, bool) or not isinstance(value, int):
                raise PackingFileError(f"{where}: {key} is not an integer: {value!r}")
            fields[key] = value
        elif key == _PROTOCOL_KEY:
            meta[_PROTOCOL_META] = value
        elif key.startswith(_META_PREFIX):
            meta[key[len(_META_PREFIX):]] = value
        else:
            meta[key] = value
    fields["meta"] = meta
    return fields


def _geometry_to_write(packing: Packing, where: str):
    """Validated (position, radius, box, d) of a packing to write, in its own dimension."""
    dim = record_dim(packing)
    return (*validate_geometry(packing.position, packing.radius, packing.box_length, where, dim=dim), dim)


def _slab(radius: np.ndarray) -> float:
    """Thickness of the z slab: the largest disk diameter."""
    return float(2.0 * radius.max())


# --------------------------------------------------------------------------- extended XYZ
def write_xyz(packing: Packing, path) -> None:
    """Write ``packing`` as an extended XYZ file that ``ase.io.read`` reads.

    Parameters
    ----------
    packing : Packing
        Geometry, scalar fields and scalar ``meta`` entries are written (schema
        in the module docstring).
    path : str or path-like
        Destination, written atomically.

    Raises
    ------
    InputError
        The packing is inconsistent or the file cannot be written.
    """
    path = Path(path)
    where = f"cannot write {path}"
    position, radius, box, dim = _geometry_to_write(packing, where)
    b = f"{box:.17g}"
    lz, pbc = (b, 'pbc="T T T"') if dim == 3 else (f"{_slab(radius):.17g}", 'pbc="T T F"')
    comment = [f'Lattice="{b} 0 0 0 {b} 0 0 0 {lz}"', f"Properties={_XYZ_PROPERTIES}", pbc]
    comment += _format_items(_metadata_items(packing, path))
    lines = [str(radius.shape[0]), " ".join(comment)]
    xyz = position if dim == 3 else np.column_stack([position, np.zeros(radius.shape[0])])
    lines += [f"{_XYZ_SPECIES} {x:.17g} {y:.17g} {z:.17g} {r:.17g}"
              for (x, y, z), r in zip(xyz.tolist(), radius.tolist())]
    _write_text(path, "\n".join(lines) + "\n", where)
    logger.info("wrote extended XYZ %s (N=%d)", path, radius.shape[0])


def read_xyz(path) -> Packing:
    """Read a packing from an extended XYZ file (the last frame).

    Parameters
    ----------
    path : str or path-like
        Extended XYZ with a square ``Lattice``, ``pos`` and ``radius``
        columns, as :func:`write_xyz` or ``ase.io.write`` write it.

    Returns
    -------
    Packing
        Geometry exact to the decimal digits in the file; metadata restored
        with their types (see the module docstring).

    Raises
    ------
    PackingFileError
        The file is missing, truncated or malformed (the message names the
        file and the line).
    """
    path = Path(path)
    lines = _read_lines(path)
    frames = []  # (line index of the count, N)
    i = 0
    while i < len(lines):
        token = lines[i].strip()
        if not token:
            i += 1
            continue
        if not _INT_TOKEN.fullmatch(token) or int(token) < 0:
            raise PackingFileError(
                f"{path}, line {i + 1}: expected the particle count of a frame, got {token[:40]!r} "
                "(wrong count on an earlier line, or not an XYZ file)")
        n = int(token)
        found = max(0, len(lines) - i - 2)
        if found < n:
            raise PackingFileError(
                f"{path}, line {i + 1}: truncated file: the count says {n} particles, "
                f"{'no comment line follows' if i + 1 >= len(lines) else f'only {found} particle lines follow'}")
        frames.append((i, n))
        i += 2 + n
    if not frames:
        raise PackingFileError(f"{path}: empty file, not a packing")
    if len(frames) > 1:
        logger.info("%s: %d frames, reading the last one", path, len(frames))
    first, n = frames[-1]
    where = f"{path}, line {first + 2}"
    info = _parse_key_values(lines[first + 1], where)
    if "Lattice" not in info:
        raise PackingFileError(f"{where}: missing box: no Lattice=\"...\" on the comment line")
    lattice = info.pop("Lattice")
    box = _xyz_box(lattice, where)
    periodic_z = _xyz_check_pbc(info.pop("pbc"), where) if "pbc" in info else None
    pos_col, pos_dim, rad_col, ncol = _xyz_properties(info.pop("Properties", "species:S:1:pos:R:3"), where)
    origin = np.zeros(3)
    if "Origin" in info:
        values = str(info.pop("Origin")).split()
        if len(values) != 3:
            raise PackingFileError(f"{where}: Origin must be three numbers, got {values!r}")
        origin = np.array([_float(v, where, "Origin") for v in values])
    data = np.empty((n, pos_dim + 1))
    for k in range(n):
        lineno = first + 3 + k
        tokens = lines[lineno - 1].split()
        if len(tokens) != ncol:
            raise PackingFileError(
                f"{path}, line {lineno}: wrong column count: Properties gives {ncol} columns, got {len(tokens)}")
        values = tokens[pos_col:pos_col + pos_dim] + [tokens[rad_col]]
        data[k] = [_float(v, f"{path}, line {lineno}", "column") for v in values]
    # a disk packing has one z for every particle (whatever its pbc says: ASE writes disks with pbc T T T too)
    dim = 3 if pos_dim == 3 and n and np.ptp(data[:, 2]) != 0 else 2
    if dim == 3:
        if periodic_z is False:
            raise PackingFileError(f"{where}: z coordinates differ (a 3d packing) but pbc is not periodic in z")
        _xyz_cube(lattice, box, where)
    origin = origin[:dim]
    position = data[:, :dim] - origin if origin.any() else data[:, :dim]
    position, radius, box = validate_geometry(position, data[:, -1], box, str(path), dim=dim)
    return Packing(position=position, radius=radius, box_length=box, **_packing_fields(info, where))


def _xyz_check_pbc(pbc, where: str) -> None:
    if isinstance(pbc, bool):  # a bare ``pbc`` or ``pbc=T``
        flags = [pbc] * 3
    else:
        flags = [_BOOLS.get(token, {"1": True, "0": False}.get(token)) for token in str(pbc).split()]
    if len(flags) != 3 or None in flags:
        raise PackingFileError(f"{where}: pbc must be three T/F flags, got {pbc!r}")
    if not (flags[0] and flags[1]):
        raise PackingFileError(f"{where}: not a periodic packing: pbc={pbc!r} (x and y must be T)")
    return flags[2]


def _xyz_box(lattice, where: str) -> float:
    values = str(lattice).split()
    if len(values) != 9:
        raise PackingFileError(f"{where}: Lattice must be 9 numbers, got {len(values)}")
    cell = np.array([_float(v, where, "Lattice entry") for v in values]).reshape(3, 3)
    a, b = cell[0], cell[1]
    if a[1] != 0 or a[2] != 0 or b[0] != 0 or b[2] != 0:
        raise PackingFileError(f"{where}: not a square box: Lattice vectors {a.tolist()}, {b.tolist()} "
                               "(expected 'L 0 0 0 L 0 ...')")
    if not (a[0] > 0 and math.isfinite(a[0])) or abs(b[1] - a[0]) > 1e-12 * a[0]:
        raise PackingFileError(f"{where}: not a square box: side lengths {a[0]} and {b[1]}")
    return float(a[0])


def _xyz_cube(lattice, box: float, where: str) -> None:
    """PackingFileError unless the Lattice of a 3d packing is the cube 'L 0 0 0 L 0 0 0 L'."""
    c = np.array([_float(v, where, "Lattice entry") for v in str(lattice).split()]).reshape(3, 3)[2]
    if c[0] != 0 or c[1] != 0 or abs(c[2] - box) > 1e-12 * box:
        raise PackingFileError(f"{where}: a 3d packing needs a cubic box 'L 0 0 0 L 0 0 0 L', "
                               f"got the third Lattice vector {c.tolist()} with L = {box}")


def _xyz_properties(properties, where: str):
    """Columns of ``pos`` and ``radius`` in a Properties string: (pos, pos_dim, radius, ncol)."""
    fields = str(properties).split(":")
    if len(fields) % 3:
        raise PackingFileError(f"{where}: malformed Properties {properties!r} (name:type:count triples)")
    column, pos, rad = 0, None, None
    for k in range(0, len(fields), 3):
        name, kind, count = fields[k:k + 3]
        if not count.isdigit() or kind not in ("S", "R", "I", "L"):
            raise PackingFileError(f"{where}: malformed Properties entry {':'.join(fields[k:k + 3])!r}")
        count = int(count)
        if name.lower() in ("pos", "position", "positions") and kind == "R" and count in (2, 3):
            pos = (column, count)
        elif name.lower() in ("radius", "radii") and kind == "R" and count == 1:
            rad = column
        column += count
    if pos is None:
        raise PackingFileError(f"{where}: Properties {properties!r} has no position column (pos:R:3)")
    if rad is None:
        raise PackingFileError(f"{where}: Properties {properties!r} has no radius column (radius:R:1): "
                               "a packing needs the disk radii")
    return pos[0], pos[1], rad, column


# --------------------------------------------------------------------------- HOOMD-blue GSD
def _import_gsd(where: str, error):
    try:
        import gsd.hoomd
    except ImportError:
        raise error(f"{where}: .gsd files need the 'gsd' package (pip install gsd)") from None
    return gsd.hoomd


def _hoomd_fields(position: np.ndarray, radius: np.ndarray, box: float):
    """HOOMD's float32 box side, (N, 3) centred positions in [-L/2, L/2) and diameters (z = 0 for disks)."""
    box32 = np.float32(box)
    half = box32 / np.float32(2)
    centred = (position - 0.5 * box).astype(np.float32)
    centred[centred >= half] -= box32
    centred[centred < -half] += box32
    xyz = np.zeros((position.shape[0], 3), dtype=np.float32)
    xyz[:, :position.shape[1]] = centred
    return box32, xyz, (2.0 * radius).astype(np.float32)


def _json_default(value):
    if isinstance(value, (np.ndarray, np.generic)):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def _json_value(value):
    """``value`` as JSON would give it back (arrays and tuples become lists), or ``_SKIP``."""
    try:
        return json.loads(json.dumps(value, default=_json_default))
    except (TypeError, ValueError, RecursionError):
        return _SKIP


def _gsd_metadata(packing: Packing, path: Path) -> bytes:
    """The ``log/jamrheo/metadata`` chunk: scalar fields and JSON-representable ``meta`` as UTF-8 JSON."""
    record = {}
    for key in _FLOAT_FIELDS + _INT_FIELDS:
        value = getattr(packing, key)
        if value is not None:
            record[key] = float(value) if key in _FLOAT_FIELDS else int(value)
    meta, dropped = {}, []
    for key, value in (packing.meta or {}).items():
        value = _json_value(value) if isinstance(key, str) else _SKIP
        if value is _SKIP:
            dropped.append(repr(key))
        else:
            meta[key] = value
    if dropped:
        logger.info("%s: meta entries %s cannot be stored as JSON and are not written", path, ", ".join(dropped))
    record["meta"] = meta
    return json.dumps(record, ensure_ascii=False).encode("utf-8")


def write_gsd(packing: Packing, path, *, float64_copy: bool = True) -> None:
    """Write ``packing`` as one frame of a HOOMD-blue GSD file.

    Parameters
    ----------
    packing : Packing
        The packing.
    path : str or path-like
        Destination, written atomically.
    float64_copy : bool, optional
        Also store exact float64 geometry, contacts, rattlers and metadata in
        ``log/jamrheo/*`` chunks (default). False writes the standard HOOMD
        fields only (float32: see the module docstring for what that loses).

    Raises
    ------
    InputError
        The packing is inconsistent, does not fit in float32, ``gsd`` is not
        installed, or the file cannot be written.
    """
    path = Path(path)
    where = f"cannot write {path}"
    hoomd = _import_gsd(where, InputError)
    position, radius, box, dim = _geometry_to_write(packing, where)
    n = radius.shape[0]
    box32, xyz, diameter = _hoomd_fields(position, radius, box)
    if not (np.isfinite(box32) and np.isfinite(diameter).all() and (diameter > 0).all()):
        raise InputError(f"{where}: box length or radii out of the float32 range HOOMD stores")
    frame = hoomd.Frame()
    frame.configuration.step = 0
    frame.configuration.dimensions = dim
    frame.configuration.box = np.array([box32, box32, box32 if dim == 3 else 0, 0, 0, 0], dtype=np.float32)
    frame.particles.N = n
    frame.particles.types = [_GSD_TYPE]
    frame.particles.typeid = np.zeros(n, dtype=np.uint32)
    frame.particles.position = xyz
    frame.particles.diameter = diameter
    if float64_copy:
        log = frame.log
        log[_GSD_LOG + "position"] = np.ascontiguousarray(position, dtype=np.float64)
        log[_GSD_LOG + "radius"] = np.ascontiguousarray(radius, dtype=np.float64)
        log[_GSD_LOG + "box_length"] = np.array([box], dtype=np.float64)
        if packing.contacts is not None:
            log[_GSD_LOG + "contacts"] = validate_contacts(packing.contacts, n, where)
        if packing.rattler is not None:
            log[_GSD_LOG + "rattler"] = validate_rattler(packing.rattler, n, where).astype(np.uint8)
        log[_GSD_LOG + "metadata"] = np.frombuffer(_gsd_metadata(packing, path), dtype=np.uint8)
    alpha = contact_exponent_of(packing)
    if alpha != CONTACT_EXPONENT:  # the contact law is physics, not precision: kept in a plain file too
        frame.log[_GSD_LOG + "contact_exponent"] = np.array([alpha], dtype=np.float64)
    try:
        with atomic_path(path) as tmp:
            with hoomd.open(tmp, "w") as trajectory:
                trajectory.append(frame)
    except (OSError, RuntimeError) as exc:
        raise InputError(f"{where}: {getattr(exc, 'strerror', None) or exc}") from None
    logger.info("wrote GSD %s (N=%d%s)", path, n, "" if float64_copy else ", float32 fields only")


def read_gsd(path) -> Packing:
    """Read a packing from the last frame of a HOOMD-blue GSD file.

    Parameters
    ----------
    path : str or path-like
        A ``hoomd``-schema GSD file: a 2d frame in a square box or a 3d one in a cube.

    Returns
    -------
    Packing
        Exact when the ``log/jamrheo/*`` float64 copies are present and match
        the frame; otherwise from the float32 fields, flagged with
        ``meta["position_precision"] = "float32"`` (see the module docstring).

    Raises
    ------
    PackingFileError
        The file is missing, not a GSD file, truncated, neither 2d in a square
        box nor 3d in a cube, or ``gsd`` is not installed.
    """
    path = Path(path)
    hoomd = _import_gsd(str(path), PackingFileError)
    if not path.exists():
        raise PackingFileError(f"{path}: no such file")
    if path.is_dir():
        raise PackingFileError(f"{path}: is a directory, not a packing file")
    try:
        with hoomd.open(path, "r") as trajectory:
            n_frames = len(trajectory)
            if n_frames == 0:
                raise PackingFileError(f"{path}: GSD file has no frames")
            frame = trajectory[n_frames - 1]
    except (OSError, RuntimeError, ValueError, KeyError) as exc:
        raise PackingFileError(f"{path}: cannot read as a HOOMD GSD file: {exc}") from None
    where = f"{path}, frame {n_frames - 1}"
    if n_frames > 1:
        logger.info("%s: %d frames, reading the last one", path, n_frames)
    d = int(frame.configuration.dimensions)
    if d not in (2, 3):
        raise PackingFileError(f"{where}: not a 2d or 3d frame (configuration.dimensions = {d})")
    box6 = np.asarray(frame.configuration.box, dtype=np.float32).reshape(-1)
    if box6.shape != (6,) or box6[3:].any():
        raise PackingFileError(f"{where}: tilted or malformed box {box6.tolist()} (tilts must be 0)")
    if box6[0] != box6[1]:
        raise PackingFileError(f"{where}: not a square box: Lx = {box6[0]}, Ly = {box6[1]}")
    if d == 3 and box6[2] != box6[0]:
        raise PackingFileError(f"{where}: not a cubic box: Lx = {box6[0]}, Lz = {box6[2]}")
    n = int(frame.particles.N)
    xyz = np.asarray(frame.particles.position, dtype=np.float32).reshape(n, 3)
    diameter = np.asarray(frame.particles.diameter, dtype=np.float32).reshape(n)
    if d == 2 and xyz[:, 2].any():
        raise PackingFileError(f"{where}: not a 2d frame: particles with z != 0")
    exact = _gsd_exact(frame.log, box6[0], xyz, diameter, where, d)
    if exact is not None:
        return exact
    box = float(box6[0])
    position = xyz[:, :d].astype(np.float64) + 0.5 * box
    position, radius, box = validate_geometry(position, 0.5 * diameter.astype(np.float64), box, where, dim=d)
    logger.warning("%s: positions and radii are float32 (relative error ~6e-8): the force balance of a "
                   "jammed packing is lost; minimise it again before computing a response", where)
    meta = {PRECISION_KEY: "float32"}
    if _GSD_LOG + "contact_exponent" in frame.log:
        meta["contact_exponent"] = _gsd_contact_exponent(frame.log, where)
    return Packing(position=position, radius=radius, box_length=box, meta=meta)


def _gsd_contact_exponent(log: dict, where: str) -> float:
    """The alpha of ``log/jamrheo/contact_exponent`` (PackingFileError unless one number in (1, 4])."""
    value = np.asarray(log[_GSD_LOG + "contact_exponent"]).reshape(-1)
    try:
        if value.size != 1:
            raise InputError(f"{value.size} values, not one")
        return check_contact_exponent(float(value[0]))
    except (InputError, TypeError, ValueError) as exc:
        raise PackingFileError(f"{where}: log/{_GSD_LOG}contact_exponent: {exc}") from None


def _gsd_exact(log: dict, box32, xyz, diameter, where: str, d: int) -> Packing | None:
    """The exact packing from ``log/jamrheo/*`` if those copies describe this frame, else None."""
    names = [_GSD_LOG + name for name in ("position", "radius", "box_length")]
    if not all(name in log for name in names):
        return None
    position, radius, box = (np.asarray(log[name]) for name in names)
    n = xyz.shape[0]
    consistent = (position.shape == (n, d) and radius.shape == (n,) and box.size == 1
                  and position.dtype == np.float64 and radius.dtype == np.float64)
    if consistent:
        box = float(box.reshape(-1)[0])
        with np.errstate(all="ignore"):
            box_c, xyz_c, diameter_c = _hoomd_fields(position, radius, box)
        consistent = (box_c == box32 and np.array_equal(xyz_c, xyz) and np.array_equal(diameter_c, diameter))
    if not consistent:
        logger.warning("%s: the float64 copies in log/%s* do not match the frame's HOOMD fields (the "
                       "frame was changed after jamrheo wrote it): using the float32 fields", where, _GSD_LOG)
        return None
    position, radius, box = validate_geometry(position, radius, box, where, dim=d)
    fields = {}
    if _GSD_LOG + "contacts" in log:
        fields["contacts"] = validate_contacts(np.asarray(log[_GSD_LOG + "contacts"]).reshape(-1, 2), n, where)
    if _GSD_LOG + "rattler" in log:
        fields["rattler"] = validate_rattler(np.asarray(log[_GSD_LOG + "rattler"]).reshape(-1), n, where)
    meta = {}
    if _GSD_LOG + "metadata" in log:
        raw = np.asarray(log[_GSD_LOG + "metadata"]).reshape(-1).astype(np.uint8).tobytes()
        try:
            record = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            raise PackingFileError(f"{where}: log/{_GSD_LOG}metadata is not UTF-8 JSON ({exc})") from None
        if not isinstance(record, dict):
            raise PackingFileError(f"{where}: log/{_GSD_LOG}metadata is not a JSON object")
        meta = record.pop("meta", {})
        if not isinstance(meta, dict):
            raise PackingFileError(f"{where}: log/{_GSD_LOG}metadata: 'meta' is not a JSON object")
        unknown = sorted(set(record) - set(_FLOAT_FIELDS + _INT_FIELDS))
        if unknown:
            raise PackingFileError(f"{where}: log/{_GSD_LOG}metadata: unknown keys {unknown}")
        fields.update(_packing_fields(record, where))
    fields["meta"] = meta
    return Packing(position=position, radius=radius, box_length=box, **fields)


# --------------------------------------------------------------------------- LAMMPS data
def write_lammps_data(packing: Packing, path) -> None:
    """Write ``packing`` as a LAMMPS data file for ``atom_style sphere``, 2d or 3d (the packing's own).

    Parameters
    ----------
    packing : Packing
        Geometry, scalar fields and scalar ``meta`` entries are written (schema
        in the module docstring).
    path : str or path-like
        Destination, written atomically.

    Raises
    ------
    InputError
        The packing is inconsistent or the file cannot be written.
    """
    path = Path(path)
    where = f"cannot write {path}"
    position, radius, box, dim = _geometry_to_write(packing, where)
    n = radius.shape[0]
    half = 0.5 * _slab(radius)
    what = "spheres" if dim == 3 else "disks"
    lines = [f"LAMMPS data file: jamrheo packing of {n} {what} (atom_style sphere, dimension {dim})"]
    dropped = []
    for key, value in _metadata_items(packing, path):
        line = f"{_LAMMPS_META}{key}={_format_value(value)}"
        if len(line.encode("utf-8")) > _LAMMPS_MAX_LINE:
            dropped.append(key)
        else:
            lines.append(line)
    if dropped:
        logger.info("%s: metadata %s too long for a LAMMPS header line, not written", path, ", ".join(dropped))
    b = f"{box:.17g}"
    z_bounds = f"0 {b} zlo zhi" if dim == 3 else f"{-half:.17g} {half:.17g} zlo zhi"
    lines += ["", f"{n} atoms", "1 atom types", "",
              f"0 {b} xlo xhi", f"0 {b} ylo yhi", z_bounds, "",
              "Atoms # sphere", ""]
    xyz = position if dim == 3 else np.column_stack([position, np.zeros(n)])
    lines += [f"{i} 1 {d:.17g} {_LAMMPS_DENSITY:.17g} {x:.17g} {y:.17g} {z:.17g}"
              for i, ((x, y, z), d) in enumerate(zip(xyz.tolist(), (2.0 * radius).tolist()), start=1)]
    _write_text(path, "\n".join(lines) + "\n", where)
    logger.info("wrote LAMMPS data %s (N=%d)", path, n)


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def read_lammps_data(path) -> Packing:
    """Read a packing from a LAMMPS data file (``atom_style sphere``, 2d or 3d).

    Parameters
    ----------
    path : str or path-like
        As :func:`write_lammps_data` or LAMMPS ``write_data`` write it (image
        flags, comments, other sections are tolerated).

    Returns
    -------
    Packing
        Atoms in the order of their ids; metadata from ``# jamrheo:`` lines.

    Raises
    ------
    PackingFileError
        The file is missing, truncated or malformed (the message names the
        file and the line).
    """
    path = Path(path)
    lines = _read_lines(path)
    items, header = {}, {}
    i = 1  # the first line is a title, skipped as LAMMPS does
    while i < len(lines):
        stripped = lines[i].strip()
        if stripped.startswith(_LAMMPS_META.strip()):
            items.update(_parse_key_values(stripped[len(_LAMMPS_META.strip()):], f"{path}, line {i + 1}"))
        content = lines[i].split("#", 1)[0].split()
        if content and not _is_number(content[0]):
            break  # first section keyword
        if content:
            numbers = [t for t in content if _is_number(t)]
            keyword = " ".join(t for t in content if not _is_number(t))
            header[keyword] = (numbers, i + 1)
        i += 1
    for keyword, what in (("atoms", "'N atoms'"), ("xlo xhi", "'xlo xhi'"), ("ylo yhi", "'ylo yhi'")):
        if keyword not in header:
            problem = "missing box" if keyword != "atoms" else "missing atom count"
            raise PackingFileError(f"{path}: {problem}: no {what} header line")
    numbers, lineno = header["atoms"]
    if len(numbers) != 1 or not _INT_TOKEN.fullmatch(numbers[0]) or int(numbers[0]) < 0:
        raise PackingFileError(f"{path}, line {lineno}: the atom count is not a non-negative integer: {numbers}")
    n = int(numbers[0])
    lo_hi = []
    for keyword in ("xlo xhi", "ylo yhi"):
        numbers, lineno = header[keyword]
        if len(numbers) != 2:
            raise PackingFileError(f"{path}, line {lineno}: '{keyword}' needs two numbers, got {numbers}")
        lo_hi.append([float(v) for v in numbers])
    if "xy xz yz" in header:
        numbers, lineno = header["xy xz yz"]
        if any(float(v) != 0 for v in numbers):
            raise PackingFileError(f"{path}, line {lineno}: triclinic box (tilts {numbers}): expected a square box")
    (xlo, xhi), (ylo, yhi) = lo_hi
    lx, ly = xhi - xlo, yhi - ylo
    if not (lx > 0 and math.isfinite(lx)) or abs(ly - lx) > 1e-12 * lx:
        raise PackingFileError(f"{path}: not a square box: x extent {lx}, y extent {ly}")
    ids, rows = _lammps_atoms(path, lines, i, n)
    order = np.argsort(ids, kind="stable")
    ids, rows = ids[order], rows[order]
    repeated = ids[1:][ids[1:] == ids[:-1]]
    if repeated.size:
        raise PackingFileError(f"{path}: atom id {int(repeated[0])} appears twice in the Atoms section")
    dim = 3 if n and np.ptp(rows[:, 3]) != 0 else 2  # a 2d packing has one z for every atom
    lo = np.array([xlo, ylo])
    if dim == 3:
        lo = np.append(lo, _lammps_cube(path, header, lx))
    position = rows[:, 1:1 + dim] - lo if lo.any() else rows[:, 1:1 + dim]
    position, radius, box = validate_geometry(position, 0.5 * rows[:, 0], lx, str(path), dim=dim)
    return Packing(position=position, radius=radius, box_length=box,
                   **_packing_fields(items, f"{path} (# jamrheo: header lines)"))


def _lammps_cube(path: Path, header: dict, lx: float) -> float:
    """The zlo of a 3d packing's box, after checking that 'zlo zhi' makes it a cube of side ``lx``."""
    if "zlo zhi" not in header:
        raise PackingFileError(f"{path}: z coordinates differ (a 3d packing) but there is no 'zlo zhi' header line")
    numbers, lineno = header["zlo zhi"]
    if len(numbers) != 2:
        raise PackingFileError(f"{path}, line {lineno}: 'zlo zhi' needs two numbers, got {numbers}")
    zlo, zhi = (float(v) for v in numbers)
    if abs((zhi - zlo) - lx) > 1e-12 * lx:
        raise PackingFileError(f"{path}: z coordinates differ (a 3d packing) but the box is not a cube: "
                               f"x extent {lx}, z extent {zhi - zlo}")
    return zlo


def _lammps_atoms(path: Path, lines: list[str], start: int, n: int):
    """Atom ids and rows (diameter, x, y, z) of the Atoms section, in file order."""
    section, atoms_line = None, None
    ids, rows = [], []
    for i in range(start, len(lines)):
        body, _, comment = lines[i].partition("#")
        tokens = body.split()
        if not tokens:
            continue
        where = f"{path}, line {i + 1}"
        if not _is_number(tokens[0]):
            section = " ".join(tokens)
            if section == "Atoms":
                if atoms_line is not None:
                    raise PackingFileError(f"{where}: a second Atoms section (the first is on line {atoms_line})")
                style = comment.split()[0] if comment.split() else None
                if style not in (None, "sphere"):
                    raise PackingFileError(
                        f"{where}: Atoms section is atom_style {style!r}, expected 'sphere' "
                        "(id type diameter density x y z)")
                atoms_line = i + 1
        elif section is None:
            raise PackingFileError(f"{where}: data line before any section keyword")
        elif section == "Atoms":
            if len(rows) == n:
                raise PackingFileError(f"{where}: wrong count: the Atoms section has more lines than the "
                                       f"{n} atoms the header gives")
            if len(tokens) not in (7, 10):
                raise PackingFileError(f"{where}: wrong column count: expected 7 columns 'id type diameter "
                                       f"density x y z' (+3 image flags), got {len(tokens)}")
            if not (_INT_TOKEN.fullmatch(tokens[0]) and _INT_TOKEN.fullmatch(tokens[1])):
                raise PackingFileError(f"{where}: atom id and type must be integers, got {tokens[:2]}")
            ids.append(int(tokens[0]))
            rows.append([_float(t, where, "column") for t in tokens[2:3] + tokens[4:7]])
    if atoms_line is None:
        raise PackingFileError(f"{path}: no Atoms section")
    if len(rows) != n:
        raise PackingFileError(f"{path}, line {atoms_line}: truncated file or wrong count: the header gives "
                               f"{n} atoms, the Atoms section has {len(rows)} lines")
    return np.array(ids, dtype=np.int64), np.array(rows, dtype=np.float64).reshape(-1, 4)


_READERS = {"extxyz": read_xyz, "gsd": read_gsd, "lammps-data": read_lammps_data}
_WRITERS = {"extxyz": write_xyz, "gsd": write_gsd, "lammps-data": write_lammps_data}
