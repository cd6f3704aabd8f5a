"""What every benchmark script records and does: machine, load, thread pinning, git state, JSON.

The scripts in ``benchmarks/`` import this module as ``_harness`` (it sits
next to them; they are run as ``python benchmarks/<name>.py``). A record
starts from :func:`run_info` and is written with :func:`write_json`; call
:func:`pin_threads` first thing in ``main`` so that the machine record shows
the pinned thread counts.
"""

from __future__ import annotations

import contextlib
import datetime
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: environment variables that fix the thread counts of BLAS, OpenMP, Numba and XLA
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
#: the code a benchmark measures: git changes under these folders are recorded
CODE_FOLDERS = ("kernels/", "pipeline/", "benchmarks/")


def pin_threads(n: int | None = None):
    """Pin the thread pools to ``n`` threads (default: ``$OMP_NUM_THREADS``, else 1).

    The BLAS and OpenMP pools of the libraries loaded already are limited at
    run time (threadpoolctl); the environment variables in
    ``THREAD_VARIABLES`` (unless set) and jax's XLA flags (CPU only, one
    intra-op thread) are set for the libraries imported later and for
    subprocesses. Numba's own thread count only matters for parallel
    kernels, which jamrheo has none of.

    Parameters
    ----------
    n : int, optional
        Number of threads.

    Returns
    -------
    context manager
        The active limits (``threadpoolctl.threadpool_limits``), restored on
        exit; a do-nothing context without threadpoolctl.
    """
    if n is None:
        n = int(os.environ.get("OMP_NUM_THREADS", "1"))
    numba = sys.modules.get("numba")
    for var in THREAD_VARIABLES:
        if var == "NUMBA_NUM_THREADS" and numba is not None:
            # numba read its pool size at import: a changed variable makes its next compile
            # raise ("Cannot set NUMBA_NUM_THREADS ... once the threads have been launched")
            continue
        os.environ.setdefault(var, str(n))
    if numba is not None:
        numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))
    os.environ.setdefault("XLA_FLAGS",
                          f"--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads={n}")
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency of the benchmarks
        return contextlib.nullcontext()
    return threadpool_limits(limits=n)


def load_average() -> list[float]:
    """The 1, 5 and 15 minute load averages (as ``uptime`` shows them)."""
    return list(os.getloadavg())


def machine_info() -> dict:
    """Platform, CPU model, core counts, thread settings and the live thread pools."""
    info = {"platform": platform.platform(), "python": sys.version.split()[0],
            "nproc": os.cpu_count(),
            "threads": {v: os.environ.get(v) for v in (*THREAD_VARIABLES, "XLA_FLAGS", "JAX_PLATFORMS")}}
    try:
        info["nproc_available"] = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        pass
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    info["cpu"] = line.split(":", 1)[1].strip()
                    break
    except OSError:  # pragma: no cover - not on Linux
        info["cpu"] = platform.processor() or platform.machine()
    try:
        from threadpoolctl import threadpool_info
    except ImportError:  # pragma: no cover
        pass
    else:
        info["threadpools"] = [{k: d.get(k) for k in ("internal_api", "num_threads", "version")}
                               for d in threadpool_info()]
    return info


def package_versions(names=("numpy", "scipy", "numba")) -> dict:
    """Python's version and the installed version of each package (None if absent)."""
    out = {"python": sys.version.split()[0]}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def git_state() -> dict:
    """Commit of the checkout and the files changed under ``CODE_FOLDERS``."""
    def run(*args):
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout

    # porcelain v1: two status letters, a space, the path ("-> new" for renames)
    changed = [line[3:].split(" -> ")[-1] for line in run("status", "--porcelain").splitlines()]
    return {"commit": run("rev-parse", "HEAD").strip(),
            "dirty_files": [p for p in changed if p.startswith(CODE_FOLDERS)]}


def utc_now() -> str:
    """The current UTC time, ISO 8601 to the second."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def run_info(packages=("numpy", "scipy", "numba")) -> dict:
    """The head of a benchmark record: command, date, git state, machine, versions, load.

    Parameters
    ----------
    packages : sequence of str
        Packages whose versions are recorded.

    Returns
    -------
    dict
        Keys ``command``, ``date_utc``, ``git``, ``machine``, ``versions``,
        ``loadavg_start``.
    """
    return {"command": " ".join([Path(sys.executable).name, *sys.argv]), "date_utc": utc_now(),
            "git": git_state(), "machine": machine_info(), "versions": package_versions(packages),
            "loadavg_start": load_average()}


def write_json(record: dict, path) -> None:
    """Write ``record`` to ``path`` as indented JSON, atomically (temporary file, then rename).

    NumPy scalars and other number-like values are written as floats.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(record, indent=1, default=float))
    tmp.replace(path)
