"""Files on disk: atomic writes and self-describing netCDF datasets.

Every file jamrheo writes goes through :func:`atomic_path`: it is written
under a temporary name in the destination directory and renamed into place
only when complete, so an interrupted run never leaves a partial file under
the final name. (The one exception is a study's ``run_log.jsonl``, to which
each run appends one line; its reader skips a line that is incomplete.)
Datasets are written by :func:`write_dataset`, which adds the
:func:`provenance` attributes.
"""

from __future__ import annotations

import contextlib
import datetime
import logging
import os
import subprocess
import tempfile
from pathlib import Path

import numba
import numpy
import scipy

import pipeline

logger = logging.getLogger(__name__)


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it to ``path`` on success.

    On an exception the temporary file is removed and ``path`` is untouched.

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
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    # mkstemp creates 0600 files; give the result the permissions a plain open() would
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def provenance() -> dict:
    """Provenance attributes: jamrheo version, git commit, library versions, creation time.

    Every dataset that :func:`write_dataset` writes carries them.

    Examples
    --------
    >>> sorted(provenance())  # doctest: +NORMALIZE_WHITESPACE
    ['created', 'git_commit', 'jamrheo_version', 'numba_version', 'numpy_version',
     'pyamg_version', 'scipy_version']
    """
    # imported here, not at the top: only writers need its version, and reading
    # a packing (``info``) should not pay the 0.4 s that importing pyamg takes
    import pyamg

    return {
        "jamrheo_version": pipeline.__version__,
        "git_commit": _git_commit(),
        "numpy_version": numpy.__version__,
        "scipy_version": scipy.__version__,
        "numba_version": numba.__version__,
        "pyamg_version": pyamg.__version__,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def write_dataset(ds, path) -> None:
    """Write an xarray Dataset to netCDF atomically, adding provenance attributes.

    Attributes already set on ``ds`` win over :func:`provenance`'s; boolean
    attributes are stored as 0/1 and None attributes are dropped (netCDF has
    neither). ``ds`` itself is not modified.
    """
    ds = ds.copy()
    for key, value in provenance().items():
        ds.attrs.setdefault(key, value)
    # netCDF attributes cannot be bool or None
    for key, value in list(ds.attrs.items()):
        if isinstance(value, bool):
            ds.attrs[key] = int(value)
        elif value is None:
            del ds.attrs[key]
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="netcdf4")
    logger.info("wrote %s", path)
