"""jamrheo: linear viscoelastic response of jammed soft-disk packings.

Everything that is not a Numba kernel lives here: packings and their files,
stiffness and damping matrices, the response solvers, configs, orchestration,
storage, analysis and the command line (``python -m pipeline``).
"""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("jamrheo")
except PackageNotFoundError:  # pragma: no cover - only when run from a bare tree
    __version__ = "0+unknown"
