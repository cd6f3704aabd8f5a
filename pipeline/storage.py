"""Files on disk: atomic writes and self-describing netCDF datasets.

Every file jamrheo writes goes through :func:`atomic_path`: it is written
under a temporary name in the destination directory and renamed into place
only when complete, so an interrupted run never leaves a partial file under
the final name. (The one exception is a study's ``run_log.jsonl``, to which
each run appends one line; its reader skips a line that is incomplete.)
Datasets are written by :func:`write_dataset`, which adds the
:func:`provenance` attributes, compresses every numeric variable of at least
:data:`COMPRESS_MIN_BYTES` losslessly (zlib level 4 with the shuffle filter,
:data:`DEFAULT_COMPRESSION`) and
stores a SHA-256 checksum of the file's data in the global attribute
:data:`CHECKSUM_ATTR` (:func:`data_checksum`); :func:`verify_checksum`
recomputes it, so a file whose bytes changed after it was written (a flipped
bit, a partial copy) is detected before it is used.

Temporary files are named ``.<name>.<host>~<pid>.<random>.tmp``: a run that
was killed (``kill -9``) leaves one behind, and :func:`clean_stale_temporaries`
removes those whose process is gone. :func:`exclusive_lock` is the per-task
lock of concurrent runs: an ``O_EXCL`` lock file holding the owner's host
and PID; a lock whose process on this host is gone is stale and broken.
A path that cannot be written (a directory in the way, no permission, no
such parent) raises :class:`~pipeline.errors.InputError` naming it.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import importlib.metadata
import json
import logging
import os
import re
import socket
import tempfile
import time
from pathlib import Path

import numpy

import pipeline
from pipeline.errors import InputError
from pipeline.version import git_commit

logger = logging.getLogger(__name__)

#: Global attribute holding the SHA-256 of a file's data (see :func:`data_checksum`).
CHECKSUM_ATTR = "data_sha256"
#: Encoding :func:`write_dataset` gives every numeric variable of at least :data:`COMPRESS_MIN_BYTES`.
DEFAULT_COMPRESSION = {"zlib": True, "complevel": 4, "shuffle": True}
#: Smaller variables are stored contiguous and uncompressed: the chunk index that compression
#: needs costs ~2 kB per variable, more than zlib saves below ~1000 float64 values (measured).
COMPRESS_MIN_BYTES = 8192
# encoding keys of a variable that describe its values, not its storage layout: kept from
# ``variable.encoding`` (compression, chunks and contiguity are chosen by write_dataset)
_VALUE_ENCODINGS = ("_FillValue", "dtype", "units", "calendar", "scale_factor", "add_offset",
                    "missing_value")


#: Temporaries older than this (seconds) whose owner cannot be checked (another host) are stale.
STALE_AGE = 24 * 3600
_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.(?P<host>[^.~/]*)~(?P<pid>\d+)\.[^.]+\.tmp$")


def _owner() -> str:
    """``<host>~<pid>`` of this process (dots in the host name replaced), as temporaries record it."""
    return f"{socket.gethostname().replace('.', '_')}~{os.getpid()}"


def _cannot_write(path: Path, exc: OSError) -> InputError:
    if isinstance(exc, IsADirectoryError) or path.is_dir():
        return InputError(f"cannot write {path}: it is a directory (give a file name)")
    return InputError(f"cannot write {path}: {exc.strerror or exc}")


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it to ``path`` on success.

    The parent directory is created if missing. On an exception the
    temporary file is removed and ``path`` is untouched.

    Raises
    ------
    InputError
        ``path`` is a directory, or its directory cannot be created or
        written (the message names the path and the reason).

    Examples
    --------
    >>> import pathlib, tempfile
    >>> target = pathlib.Path(tempfile.mkdtemp()) / "a.txt"
    >>> with atomic_path(target) as tmp:
    ...     _ = tmp.write_text("done")
    >>> target.read_text()
    'done'
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"cannot write {path}: it is a directory (give a file name)")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{_owner()}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise _cannot_write(path, exc) from None
    os.close(fd)
    tmp = Path(tmp)
    # mkstemp creates 0600 files; give the result the permissions a plain open() would
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield tmp
        try:
            os.replace(tmp, path)
        except OSError as exc:
            raise _cannot_write(path, exc) from None
    finally:
        if tmp.exists():
            tmp.unlink()


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    except OSError:
        return True
    return True


def clean_stale_temporaries(directory, *, max_age: float = STALE_AGE) -> list[Path]:
    """Remove the temporaries that interrupted writes left under ``directory``; return them.

    A temporary of :func:`atomic_path` is stale when its process, on this
    host, is gone; one from another host (or without an owner, written by an
    older version) when it is older than ``max_age`` seconds. Temporaries of
    live writers are kept.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return []
    host, now, removed = _owner().split("~")[0], time.time(), []
    for tmp in directory.rglob(".*.tmp"):
        match = _TEMPORARY.match(tmp.name)
        try:
            if match and match["host"] == host:
                stale = not _process_alive(int(match["pid"]))
            else:
                stale = now - tmp.stat().st_mtime > max_age
            if stale:
                tmp.unlink()
                removed.append(tmp)
        except OSError:  # gone meanwhile, or not ours to remove
            continue
    if removed:
        logger.info("removed %d stale temporary files under %s", len(removed), directory)
    return removed


def lock_owner(lock) -> dict | None:
    """The ``{"host", "pid", "started"}`` record of a lock file, None if absent or unreadable."""
    try:
        record = json.loads(Path(lock).read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def _lock_is_stale(record: dict | None, lock: Path, max_age: float) -> bool:
    if record is None:  # being written, or garbage: stale only when old
        try:
            return time.time() - lock.stat().st_mtime > max_age
        except OSError:
            return True
    if record.get("host") == socket.gethostname():
        return not _process_alive(int(record.get("pid", -1)))
    return time.time() - float(record.get("started", 0)) > max_age


@contextlib.contextmanager
def exclusive_lock(lock, *, max_age: float = STALE_AGE):
    """Hold the lock file ``lock`` for the block; yield True, or False if another process holds it.

    The lock is created with ``O_CREAT | O_EXCL`` (its directory too, if
    missing) and records this
    process's host, PID and start time (:func:`lock_owner`); it is removed
    when the block ends. A lock of a process that is gone (same host), or
    older than ``max_age`` seconds (another host, where the PID cannot be
    checked), is stale: it is broken and taken.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> lock = pathlib.Path(tempfile.mkdtemp()) / "task.lock"
    >>> with exclusive_lock(lock) as mine:
    ...     with exclusive_lock(lock) as again:
    ...         mine, again, lock.exists()
    (True, False, True)
    >>> lock.exists()
    False
    """
    lock = Path(lock)
    record = {"host": socket.gethostname(), "pid": os.getpid(), "started": time.time()}
    acquired = False
    for _ in range(2):  # the second attempt after breaking a stale lock
        try:
            lock.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            held = lock_owner(lock)
            if not _lock_is_stale(held, lock, max_age):
                break
            logger.warning("breaking the stale lock %s (%s)", lock, held or "unreadable")
            with contextlib.suppress(FileNotFoundError):
                lock.unlink()
            continue
        except OSError as exc:
            raise _cannot_write(lock, exc) from None
        with os.fdopen(fd, "w") as fh:
            json.dump(record, fh)
        acquired = True
        break
    try:
        yield acquired
    finally:
        if acquired and lock_owner(lock) == record:
            with contextlib.suppress(FileNotFoundError):
                lock.unlink()


def _version(distribution: str) -> str:
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def _git_commit() -> str:
    """The commit of the code this process runs (:func:`pipeline.version.git_commit`), or ``unknown``."""
    return git_commit() or "unknown"


def provenance() -> dict:
    """Provenance attributes: jamrheo version, git commit, library versions, creation time.

    Every dataset that :func:`write_dataset` writes carries them.

    Examples
    --------
    >>> sorted(provenance())  # doctest: +NORMALIZE_WHITESPACE
    ['created', 'git_commit', 'jamrheo_version', 'numba_version', 'numpy_version',
     'pyamg_version', 'scipy_version']
    """
    # versions from the installed distributions' metadata: a writer need not import
    # pyamg (0.4 s) or scipy just to name their versions
    return {
        "jamrheo_version": pipeline.__version__,
        "git_commit": _git_commit(),
        "numpy_version": numpy.__version__,
        "scipy_version": _version("scipy"),
        "numba_version": _version("numba"),
        "pyamg_version": _version("pyamg"),
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def write_dataset(ds, path, *, encoding=None, checksum: bool = True) -> None:
    """Write an xarray Dataset to netCDF atomically, with provenance, compression and a checksum.

    Parameters
    ----------
    ds : xarray.Dataset
        Not modified. Attributes already set on ``ds`` win over
        :func:`provenance`'s; boolean attributes are stored as 0/1 and None
        attributes are dropped (netCDF has neither).
    path : str or path-like
        Destination, written under a temporary name and renamed when
        complete (:func:`atomic_path`).
    encoding : dict, optional
        ``{variable name: {netCDF4 encoding key: value}}``, merged over the
        defaults per variable: every numeric variable of at least
        :data:`COMPRESS_MIN_BYTES` gets :data:`DEFAULT_COMPRESSION`
        (lossless: the values read back are bit for bit those written),
        smaller ones are stored contiguous and uncompressed, e.g. ``{"eigenrate":
        {"chunksizes": (1, 1, 2, 512)}}`` keeps zlib and sets the chunks,
        ``{"x": {"zlib": False}}`` stores ``x`` uncompressed. Of a variable's
        own ``.encoding`` only the keys that describe its values
        (``_FillValue``, ``dtype``, ``units``, ...) are kept; the storage
        layout comes from the defaults and ``encoding``.
    checksum : bool
        Store the SHA-256 of the file's data (:func:`data_checksum`) in the
        global attribute :data:`CHECKSUM_ATTR`, computed from the complete
        temporary file before it is renamed into place.

    Examples
    --------
    >>> import pathlib, tempfile, numpy, xarray
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "d.nc"
    >>> write_dataset(xarray.Dataset({"x": ("i", numpy.zeros(100_000))}), path)
    >>> path.stat().st_size < 0.1 * 800_000, verify_checksum(path)  # 800 kB of float64
    (True, True)
    """
    ds = ds.copy()
    ds.attrs = _global_attributes(ds.attrs)
    encoding = dict(encoding or {})
    unknown = set(encoding) - set(ds.variables)
    if unknown:
        raise ValueError(f"encoding given for variables not in the dataset: {', '.join(sorted(unknown))}")
    full = {}
    for name, variable in ds.variables.items():
        enc = {k: v for k, v in variable.encoding.items() if k in _VALUE_ENCODINGS}
        if variable.dtype.kind in "biuf" and variable.ndim >= 1 and variable.nbytes >= COMPRESS_MIN_BYTES:
            enc.update(DEFAULT_COMPRESSION)
        enc.update(encoding.get(name, {}))
        full[name] = enc
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="netcdf4", encoding=full)
        if checksum:
            _store_checksum(tmp)
    logger.info("wrote %s", path)


def _global_attributes(attrs: dict) -> dict:
    """``attrs`` with the provenance added (``attrs`` win), the old checksum dropped, bool -> 0/1, None dropped."""
    out = dict(attrs)
    for key, value in provenance().items():
        out.setdefault(key, value)
    out.pop(CHECKSUM_ATTR, None)  # a dataset read from a file carries the old one
    # netCDF attributes cannot be bool or None
    for key, value in list(out.items()):
        if isinstance(value, bool):
            out[key] = int(value)
        elif value is None:
            del out[key]
    return out


def _store_checksum(path: Path) -> None:
    import netCDF4

    digest = data_checksum(path)
    with netCDF4.Dataset(path, "a") as nc:
        nc.setncattr(CHECKSUM_ATTR, digest)


def write_variables(path, variables: dict, attrs: dict, *, checksum: bool = True) -> None:
    """Write plain arrays to netCDF atomically, as :func:`write_dataset` does, without xarray.

    For files of a small fixed schema (packings), whose writers should not
    pay xarray's import: the same provenance, attribute cleaning,
    compression rule (:data:`DEFAULT_COMPRESSION` from
    :data:`COMPRESS_MIN_BYTES` up) and checksum. No fill values are
    declared: every value is written.

    Parameters
    ----------
    path : str or path-like
    variables : dict
        ``{name: (dimension names, array, attributes)}``; arrays of numeric
        dtypes; a dimension's length is taken from the first array that has it.
    attrs : dict
        Global attributes (numbers, strings, 1-d numeric arrays; bool -> 0/1, None dropped).

    Raises
    ------
    ValueError
        Inconsistent dimension lengths, or a non-numeric array.

    Examples
    --------
    >>> import pathlib, tempfile, numpy, netCDF4
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "v.nc"
    >>> write_variables(path, {"x": (("i",), numpy.arange(3.0), {"units": "1"})}, {"title": "t"})
    >>> with netCDF4.Dataset(path) as nc:
    ...     nc["x"][:].tolist(), nc.title, verify_checksum(path)
    ([0.0, 1.0, 2.0], 't', True)
    """
    import netCDF4

    sizes: dict[str, int] = {}
    for name, (dims, data, _) in variables.items():
        data = numpy.asarray(data)
        if data.dtype.kind not in "biuf" or data.ndim != len(dims):
            raise ValueError(f"variable {name!r}: need a numeric array with dimensions {dims}, "
                             f"got {data.dtype} of shape {data.shape}")
        for dim, size in zip(dims, data.shape):
            if sizes.setdefault(dim, size) != size:
                raise ValueError(f"variable {name!r}: dimension {dim!r} has length {size}, not {sizes[dim]}")
    with atomic_path(path) as tmp:
        with netCDF4.Dataset(tmp, "w", format="NETCDF4") as nc:
            for dim, size in sizes.items():
                nc.createDimension(dim, size)
            for name, (dims, data, vattrs) in variables.items():
                data = numpy.asarray(data)
                layout = dict(DEFAULT_COMPRESSION) if data.nbytes >= COMPRESS_MIN_BYTES and data.ndim else {}
                if not layout and data.ndim and data.size:  # (HDF5 has no contiguous empty variables)
                    layout = {"contiguous": True}
                var = nc.createVariable(name, data.dtype, dims, fill_value=False, **layout)
                var.setncatts(dict(vattrs))
                var[...] = data
            nc.setncatts(_global_attributes(attrs))
        if checksum:
            _store_checksum(tmp)
    logger.info("wrote %s", path)


def _hash_attributes(digest, obj) -> None:
    for name in sorted(obj.ncattrs()):
        if name == CHECKSUM_ATTR:
            continue
        value = obj.getncattr(name)
        digest.update(b"\0attr\0" + name.encode())
        if isinstance(value, str):
            digest.update(b"s" + value.encode("utf-8", "surrogatepass"))
        else:
            array = numpy.asarray(value)
            digest.update(array.dtype.str.encode() + repr(array.shape).encode())
            digest.update(numpy.ascontiguousarray(array).tobytes())


def data_checksum(path) -> str:
    """SHA-256 (hex) of a netCDF file's data: dimensions, variables and attributes.

    Every variable's name, type, dimensions, attributes and values as stored
    (no masking, scaling or decoding) are hashed in name order, then the
    global attributes except :data:`CHECKSUM_ATTR`. The digest does not
    depend on the compression or chunking, only on what a reader gets back.

    Raises whatever :mod:`netCDF4` raises for a file that cannot be read.
    """
    import netCDF4

    digest = hashlib.sha256()
    with netCDF4.Dataset(path) as nc:
        nc.set_auto_maskandscale(False)
        nc.set_auto_chartostring(False)
        for name in sorted(nc.dimensions):
            digest.update(f"\0dim\0{name}\0{len(nc.dimensions[name])}".encode())
        for name in sorted(nc.variables):
            var = nc.variables[name]
            digest.update(f"\0var\0{name}\0{var.dtype}\0{var.dimensions}".encode())
            _hash_attributes(digest, var)
            values = var[...]
            if var.dtype is str or numpy.asarray(values).dtype.kind == "O":
                for item in numpy.asarray(values, dtype=object).reshape(-1):
                    digest.update(str(item).encode("utf-8", "surrogatepass") + b"\0")
            else:
                digest.update(numpy.ascontiguousarray(values).tobytes())
        _hash_attributes(digest, nc)
    return digest.hexdigest()


def verify_checksum(path) -> bool | None:
    """Whether a netCDF file's data still match the checksum stored in it.

    Returns
    -------
    True or False
        The recomputed :func:`data_checksum` does or does not match the
        :data:`CHECKSUM_ATTR` attribute.
    None
        The file has no checksum (written by another tool, or before
        checksums were stored): it cannot be verified.

    Raises whatever :mod:`netCDF4` raises for a file that cannot be read
    (truncated, not netCDF, or data that no longer decompress).
    """
    import netCDF4

    with netCDF4.Dataset(path) as nc:
        stored = getattr(nc, CHECKSUM_ATTR, None)
    if stored is None:
        return None
    return data_checksum(path) == str(stored)
