"""Which jamrheo this is: the version, and whether it is a release or a development build.

The version is static (``[project] version`` in ``pyproject.toml``, read from the installed
distribution's metadata). What it does not say, the git checkout does: code run from a checkout
(an editable install, ``pip install -e .``) is a development build, named by its commit and
whether the tree has uncommitted changes, unless its HEAD is the clean release tag
``v<version>``. An installed wheel or sdist has no checkout: it is the release of its version.
The datasets record the commit as ``git_commit`` (:func:`pipeline.storage.provenance`).
"""

from __future__ import annotations

import functools
import importlib.metadata
import subprocess
from pathlib import Path

#: the package directory: a checkout is development code only if it holds this very file
_PACKAGE = Path(__file__).resolve().parent


def version() -> str:
    """The installed distribution's version (``0+unknown`` when run from a tree never installed)."""
    try:
        return importlib.metadata.version("jamrheo")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - only from a bare tree
        return "0+unknown"


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=_PACKAGE, capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


@functools.lru_cache(maxsize=1)
def git_commit() -> str | None:
    """The commit of the git checkout this package runs from, or None.

    None when the package is not inside a git work tree, or when the work tree that contains it
    does not hold it as its own ``pipeline/`` (a wheel installed into a virtual environment that
    happens to lie inside some repository is not that repository's code). Asked once per process
    (one ``git`` call): later commits are not the code it runs.
    """
    out = _git("rev-parse", "--show-toplevel", "HEAD")
    if out is None or len(out.split("\n")) != 2:
        return None
    top, commit = out.split("\n")
    return commit if (Path(top) / "pipeline").resolve() == _PACKAGE else None


def describe() -> str:
    """One line: ``jamrheo VERSION (release | development build: git COMMIT[, uncommitted changes])``.

    Examples
    --------
    >>> describe().startswith(f"jamrheo {version()} (")
    True
    """
    v = version()
    commit = git_commit()
    if commit is None:
        return f"jamrheo {v} (release: installed package, not a git checkout)"
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no"))
    if not dirty and f"v{v}" in (_git("tag", "--points-at", "HEAD") or "").split():
        return f"jamrheo {v} (release: git tag v{v}, {commit[:12]})"
    changes = ", with uncommitted changes" if dirty else ""
    return f"jamrheo {v} (development build: git {commit[:12]}{changes})"
