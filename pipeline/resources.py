"""Resources: the memory a request needs against what is available, and a reachable Dask scheduler.

A request that cannot fit is refused with one line naming the estimate and
the limit (:func:`check_memory`), before the kernel's out-of-memory killer
ends the process (and other jobs on a shared node with it) or NumPy raises a
MemoryError deep inside a solver.

The estimates are of the *extra* memory a computation allocates, from the
shapes alone: with ``n = 3 N + 1`` unknowns of the full model (eq. osc_eom)
and ``n_c = 2 N`` of the condensed one (eq. geneigprob), N the number of
disks before rattler removal (an upper bound of N')::

    sparse factor (complex LU)   2 * 16 * FILL * n log2 n        (direct, per frequency in turn)
    sparse factor (real)         8 * FILL * n log2 n             (krylov, shift-invert, packings)
    krylov                       KRYLOV_BYTES * n * n_omega      (every frequency at once)
    dense eigendecomposition     DENSE_COPIES * 8 * n_c**2        (modes "dense", G* "spectral")
    shift-invert, lobpcg         8 * n_c * 3 * max(2 k + 1, 20)  (Krylov / LOBPCG blocks)
    make_packing                 N * (2 kB + 400 B log2 N)

with ``FILL = 10`` (fill of a nested-dissection factor of a 2d contact
network, measured 7-8 at N = 1024..16384) and the constants measured as the
peak resident-set growth of each method at N = 256 and 1024 (krylov 65
bytes per unknown and frequency, dense modes 6.6 copies of an ``n_c x n_c``
matrix, spectral G* 5.1), rounded up. They are estimates: their use is to
refuse requests that cannot fit by far (``--n-omega 1e8`` would need
terabytes), not to pack a node to the last byte. A study's estimate is its
largest task times the number of tasks that run at once, plus the merge.

Spheres (``dim=3``, issue 26)
-----------------------------
Every estimate takes the dimension (``dim``; :func:`study_memory` reads
``config.ensemble.dim``); d = 2 is the default and its estimates are the
ones above, bit for bit. In d = 3 a sphere has 3 displacements and 3
rotations, so ``n = 6 N + 1`` and ``n_c = 3 N``
(:func:`pipeline.memory_model.unknowns`, :func:`~pipeline.memory_model.condensed_unknowns`);
it has ~2d = 6 contacts (z ~ 6 against 4), so K and B hold more entries per
row (:data:`~pipeline.memory_model.SPARSE_BYTES_PER_UNKNOWN_3D`); and the
fill of a sparse factor grows faster with n than in 2d: nested dissection
of a 3d network leaves a top separator of ~n^(2/3) unknowns, whose dense
block alone has n^(4/3) entries (against n log n in 2d), and the
minimum-degree order of SuperLU (every complex LU, ``direct``) does worse,
so the factor holds ``FILL_3D * n^(5/3)`` entries
(:data:`~pipeline.memory_model.FILL_3D`, :data:`~pipeline.memory_model.FILL_3D_EXPONENT`)
in place of ``FILL * n log2 n``; :func:`packing_memory` adds the factor
of Newton's Hessian.

Measured by ``benchmarks/fill3d_benchmark.py`` (``results/benchmarks/fill3d.json``)
on ``make_packing(N, 1e-3, seed=1, dim=3)`` at beta = 1, one BLAS thread:
SuperLU's nnz(L + U) of the full K + B (``splu``, ``MMD_AT_PLUS_A``, the
unit of ``benchmarks/scale_benchmark.py``) is 2.9e5, 1.3e6, 3.9e6, 1.28e7
and 4.0e7 at N = 200, 500, 1000, 2000 and 4000 (n = 6N + 1), and 1.32e8 at
N = 8000 (the same measurement, run once apart from the benchmark): 2.0-2.1
n^(5/3) at every size, while nnz / n^(4/3) rose from 23 to 76 (the disks of
the same N and seed: 5-7 n log2 n, the 2d FILL's 7-8); the interior K + B
that the solvers factorise fills the same (SuperLU of the linear system:
within 1 %), and PARDISO's nested-dissection nnz(L) of it is 14-21
n^(4/3) (23 at N = 8000), so with PARDISO a real factor is over-estimated
(~6x its values at N = 4000).
The peak resident growth of ``direct`` at 3 frequencies (its solvers run
once before), 20, 59, 168 and 495 MB at N = 200, 500, 1000 and 2000, is
below its estimate, 23, 99, 303 and 941 MB (1.14x to 1.9x the peak, which
is 2.4-4.4 times the 16-byte values of its LU); that of ``make_packing``,
3.3, 8.2, 15 and 78 MB, below :func:`packing_memory`, 4.1, 17, 51 and 156
MB; and the numpy assembly of the matrices peaked at 2030 bytes per unknown
(tracemalloc), below :data:`~pipeline.memory_model.SPARSE_BYTES_PER_UNKNOWN_3D`
(2880).

The method specs' ``memory`` functions count in the pieces of
:mod:`pipeline.memory_model` without a dimension; the functions here call
them inside :func:`pipeline.memory_model.estimating`, so that the pieces
count spheres. (A term a spec writes as ``2 * n_particles`` itself, not as
:func:`~pipeline.memory_model.condensed_unknowns`, still counts 2N: the
Krylov and LOBPCG blocks, the spectral G* sums.)

A dos task adds :data:`~pipeline.memory_model.DOS_BIN_BYTES` per bin (``slq``: its per-probe
estimates, :data:`~pipeline.memory_model.SLQ_BIN_BYTES` per probe and bin) to its method's.

Each method's estimate is the ``memory`` of its spec (:class:`pipeline.registry.MethodSpec`),
written beside the method from the pieces of :mod:`pipeline.memory_model` (where the constants
are); :func:`response_memory`, :func:`modes_memory` and :func:`dos_memory` read the tables
(``METHODS`` of :mod:`pipeline.response_methods`, :mod:`pipeline.modes_methods`,
:mod:`pipeline.dos_methods`) and refuse a method that is not in them.

Disk: the files a request writes are estimated from what they store, as
float64 values uncompressed plus :data:`FILE_OVERHEAD` per file (an upper
bound: :func:`pipeline.storage.write_dataset` compresses, a D(s) file of
3e6 bins took 12.7 bytes per bin against the 48 estimated), and refused
(:func:`check_disk`) when they exceed the free space of the output's file
system (:func:`available_disk`; :data:`DISK_LIMIT_VARIABLE`,
``JAMRHEO_DISK_LIMIT``, sets it explicitly). A study's estimate is every
task file and the merged datasets (:func:`task_disk`, :func:`merged_disk`)
against the free space plus what the study directory already holds (its
finished files count in the estimate).

The limit is the memory available to this process (:func:`available_memory`):
on Linux ``MemAvailable`` of ``/proc/meminfo``, lowered to what the cgroup
(v2 ``memory.max``, v1 ``memory.limit_in_bytes``) leaves; elsewhere
``os.sysconf`` (available or, lacking that, half of the physical pages);
where neither answers, a conservative :data:`FALLBACK_LIMIT`. The
environment variable :data:`LIMIT_VARIABLE` (``JAMRHEO_MEMORY_LIMIT``, bytes
or a number with ``K``, ``M``, ``G`` or ``T``) sets the limit explicitly.

:func:`check_scheduler` checks a ``--scheduler`` address and that something
answers there within seconds, before the (slow) import of :mod:`distributed`.
"""

from __future__ import annotations

import logging
import math
import os
import re
import shutil
from pathlib import Path

from pipeline.dimension import DIM, dimension
from pipeline.errors import InputError
from pipeline.memory_model import estimating, sparse_factor_bytes
from pipeline.registry import spec_of

logger = logging.getLogger(__name__)

__all__ = ["response_memory", "modes_memory", "packing_memory", "dos_memory", "study_memory",
           "available_memory", "check_memory", "dos_disk", "task_disk", "merged_disk", "available_disk",
           "check_disk", "format_bytes", "parse_bytes", "check_scheduler", "LIMIT_VARIABLE",
           "DISK_LIMIT_VARIABLE"]

#: Environment variable that sets the memory limit explicitly.
LIMIT_VARIABLE = "JAMRHEO_MEMORY_LIMIT"
#: Environment variable that sets the free disk space explicitly (bytes or with K, M, G, T).
DISK_LIMIT_VARIABLE = "JAMRHEO_DISK_LIMIT"
#: Bytes of a netCDF file beside its data (HDF5 structures, attributes, provenance): measured 19 kB
#: for a D(s) file of 10 bins, 50 kB for a packing file of 1024 disks (most of it data).
FILE_OVERHEAD = 64 * 2**10
#: The limit where the operating system tells nothing (bytes).
FALLBACK_LIMIT = 2 * 2**30
_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}


def _estimate(registry, methods: tuple[str, ...], what: str, *shape, dim: int = DIM) -> int:
    """The largest ``memory`` of the specs of ``methods`` in ``registry`` (InputError for an unregistered one).

    The specs count in the pieces of :mod:`pipeline.memory_model`, here in dimension ``dim``.
    """
    specs = [spec_of(registry, method, what) for method in methods]
    with estimating(dim):
        return max(int(spec.memory(*shape)) for spec in specs)


def response_memory(n_particles: int, n_omega: int, method: str = "auto", *, dim: int = DIM) -> int:
    """Estimated extra bytes of G*(omega) of one packing (eq. osc_eom), by method.

    The estimate is the method's spec's ``memory`` (:data:`pipeline.response_methods.METHODS`);
    ``auto`` takes the largest of the methods it may choose (:data:`pipeline.response_methods.AUTO`).
    ``dim``: 2 (disks) or 3 (spheres; module docstring).

    Raises
    ------
    InputError
        ``method`` is not registered (nor ``auto``).

    Examples
    --------
    >>> format_bytes(response_memory(1024, 2000, "krylov"))  # measured: 398 MiB
    '475 MiB'
    >>> response_memory(64, 10**8) > 10**12  # the issue's --n-omega 1e8
    True
    >>> response_memory(1024, 36, "direct", dim=3) > response_memory(1024, 36, "direct")  # spheres
    True
    """
    from pipeline.response_methods import AUTO, METHODS  # the solver stack: only when an estimate is asked for

    methods = AUTO.candidates if method == "auto" else (method,)
    return _estimate(METHODS, methods, "G* method", n_particles, n_omega, dim=dim)


def modes_memory(n_particles: int, k: int | None = None, method: str | None = None, *, dim: int = DIM) -> int:
    """Estimated extra bytes of the relaxational modes of one packing (eq. geneigprob).

    The estimate is the eigensolver's spec's ``memory`` (:data:`pipeline.modes_methods.METHODS`);
    ``method`` None is the default of :func:`pipeline.modes.relaxational_modes`
    (:data:`pipeline.modes_methods.AUTO`: dense for all modes, block-krylov for ``k``).
    ``dim``: 2 (disks) or 3 (spheres; module docstring).

    Raises
    ------
    InputError
        ``method`` is not registered.

    Examples
    --------
    >>> format_bytes(modes_memory(1024))  # measured: 213 MiB
    '227 MiB'
    >>> modes_memory(1024, 200) < modes_memory(1024)
    True
    """
    from pipeline.modes_methods import AUTO, METHODS

    if method is None:
        method = AUTO.choose(k)
    return _estimate(METHODS, (method,), "eigensolver", n_particles, k, dim=dim)


def packing_memory(n_particles: int, *, dim: int = DIM) -> int:
    """Estimated extra bytes of :func:`pipeline.jamming.make_packing` for N disks (or spheres, ``dim=3``).

    ``N (2 kB + 400 B log2 N)`` for disks. Spheres add the factor of Newton's enthalpy Hessian
    (3N displacements and the box, factorised by ``splu``: L and U, twice the real factor of
    :func:`pipeline.memory_model.sparse_factor_bytes`), whose 3d fill dominates from N ~ 500 on:
    measured 3.3, 8.2, 15 and 78 MB at N = 200, 500, 1000 and 2000 (p = 1e-3), estimated 4.1,
    17, 51 and 156 MB (the module docstring).

    Examples
    --------
    >>> format_bytes(packing_memory(4096))  # measured: 26 MiB at p = 1e-4
    '27 MiB'
    """
    n = int(n_particles)
    d = dimension(dim)
    per_particle = int(n * (2048 + 400 * math.log2(max(n, 2))))
    if d.d == 2:
        return per_particle
    return int(per_particle + 2 * sparse_factor_bytes(d.translations * n + 1, False, dim=d.d))


def dos_memory(n_particles: int, method: str, n_bins: int = 0, n_probe: int = 30, *, dim: int = DIM) -> int:
    """Estimated extra bytes of one dos task (:func:`pipeline.dos.dos_dataset`), ``method`` resolved.

    The counter's spec's ``memory`` (:data:`pipeline.dos_methods.METHODS`): ``dense``, the dense
    eigendecomposition; ``slicing`` and ``slq``, one real sparse factorisation (or Lanczos vectors)
    at a time, as shift-invert's; plus :data:`pipeline.memory_model.DOS_BIN_BYTES` per bin, and for
    ``slq`` :data:`pipeline.memory_model.SLQ_BIN_BYTES` per probe and bin (``n_probe``,
    :data:`pipeline.dos_methods.SLQ_PROBES` by default). ``auto`` (unresolved) takes the largest of
    the methods it may choose (:data:`pipeline.dos_methods.AUTO`). ``dim``: 2 (disks) or 3
    (spheres; module docstring).

    Raises
    ------
    InputError
        ``method`` is not registered (nor ``auto``).

    Examples
    --------
    >>> dos_memory(16384, "slicing") < dos_memory(4096, "dense")
    True
    >>> format_bytes(dos_memory(64, "dense", 10**8))  # the issue's --n-bins 1e8: measured 120 B per bin
    '15 GiB'
    """
    from pipeline.dos_methods import AUTO, METHODS

    methods = AUTO.candidates if method == "auto" else (method,)
    return _estimate(METHODS, methods, "D(s) method", n_particles, n_bins, n_probe, dim=dim)


def study_memory(config, workers: int = 1, *, dos_method: str | None = None) -> int:
    """Estimated peak bytes of running a study: its largest task times the tasks at once, plus the merge.

    Parameters
    ----------
    config : StudyConfig
        Its ``ensemble.dim`` is the dimension of every estimate (2: disks, 3: spheres).
    workers : int
        Tasks that run at once (local processes).
    dos_method : str, optional
        The resolved method of the study's dos tasks (None: it has none).
    """
    ens, resp, modes = config.ensemble, config.response, config.modes
    n, dim = ens.n_particles, getattr(ens, "dim", DIM)
    task = max(packing_memory(n, dim=dim), response_memory(n, resp.n_omega, resp.method, dim=dim))
    if dos_method is not None:
        dos = config.dos
        task = max(task, dos_memory(n, dos_method, dos.n_bins, dos.n_probe, dim=dim))
    n_packings = len(ens.pressures) * ens.packings_per_pressure
    betas = set(resp.betas) | set(config.beta_sweep.betas if config.beta_sweep is not None else ())
    merged = 4 * 8 * n_packings * len(betas) * (resp.n_omega * 3 + 4)  # gstar.nc: a few copies
    if modes.enabled:
        count = modes.count or None
        task = max(task, modes_memory(n, count, modes.method, dim=dim))
        n_modes = count or dimension(dim).translations * n  # every mode: d (N' - 1) + 1 <= d N
        merged += 4 * 8 * n_packings * len(betas) * n_modes * 4  # modes.nc: four fields
    return int(max(1, workers) * task + merged)


# ----------------------------------------------------------------------------- disk
def dos_disk(n_bins: int) -> int:
    """Bytes of a D(s) file of ``n_bins`` bins at most: six float64 variables per bin, uncompressed.

    Examples
    --------
    >>> format_bytes(dos_disk(10**8))  # the issue's file: 0.9 GB written (compressed)
    '4.5 GiB'
    """
    return int(FILE_OVERHEAD + 6 * 8 * int(n_bins))


def _modes_count(n_particles: int, params: dict, dim: int = DIM) -> int:
    """The modes of a modes task: its ``count``, or all of them, at most d N."""
    return int(params.get("count") or dimension(dim).translations * int(n_particles))


def task_disk(kind: str, n_particles: int, params: dict, *, dim: int = DIM) -> int:
    """Bytes of one task file of a study at most (:mod:`pipeline.tasks`: ``kind`` and its ``params``).

    Packing: positions, radius, rattler flag and forces of N disks (8 values each; spheres have
    one more coordinate, ``dim=3``); response: G', G'', residual and frequencies per frequency;
    modes: eigenrate, eta_n, Gamma_n, non-affinity and residual per mode (all modes: d N); dos:
    :func:`dos_disk`.
    """
    n = int(n_particles)
    if kind == "packing":
        data = 8 * (6 + dimension(dim).d) * n
    elif kind == "response":
        data = 8 * (6 * int(params["n_omega"]) + 16)
    elif kind == "modes":
        data = 8 * 6 * _modes_count(n, params, dim)
    elif kind == "dos":
        return dos_disk(params["n_bins"])
    else:
        raise ValueError(f"unknown task kind {kind!r}")
    return int(FILE_OVERHEAD + data)


def merged_disk(kind: str, n_particles: int, params: dict, *, dim: int = DIM) -> int:
    """Bytes one task adds to the merged datasets of its study (gstar.nc, modes.nc; dos.nc is per pressure).

    ``dim``: the dimension of the study's packings (all the modes of N spheres are 3N).
    """
    if kind == "response":
        return 8 * (3 * int(params["n_omega"]) + 8)
    if kind == "modes":
        return 8 * 4 * _modes_count(n_particles, params, dim)
    if kind == "dos":
        return 8 * 2 * int(params["n_bins"])
    return 8 * 4


def available_disk(path) -> tuple[int, str]:
    """Free bytes on the file system of ``path`` (its nearest existing directory), and where the number comes from."""
    explicit = os.environ.get(DISK_LIMIT_VARIABLE)
    if explicit:
        return parse_bytes(explicit, DISK_LIMIT_VARIABLE), f"${DISK_LIMIT_VARIABLE}"
    where = Path(path).expanduser().absolute()
    while not where.is_dir() and where != where.parent:  # a file is replaced by a new one beside it
        where = where.parent
    try:
        usage = shutil.disk_usage(where)
    except OSError:
        usage = None
    if usage is None or usage.total == 0:  # a pseudo file system (/proc): writing there fails on its own
        return 2**62, "unknown: the file system does not tell"
    return int(usage.free), f"free space on the file system of {where}"


def check_disk(estimate: int, path, what: str, *, held: int = 0) -> None:
    """Raise :class:`~pipeline.errors.InputError` if ``estimate`` bytes do not fit where ``path`` is written.

    ``held``: bytes the output already holds there (files the estimate
    counts that exist: a study's finished task files), added to the free space.
    The message names the request, the estimate and the limit with its source.
    """
    free, source = available_disk(path)
    limit = free + int(held)
    logger.debug("%s: estimated %s on disk, limit %s (%s)", what, format_bytes(estimate), format_bytes(limit),
                 source)
    if estimate > limit:
        have = f"the {format_bytes(free)} free" + (f" plus the {format_bytes(held)} it holds already" if held else "")
        raise InputError(f"{what} needs up to {format_bytes(estimate)} of disk space in {path} (estimate, "
                         f"uncompressed), more than {have} ({source}); set ${DISK_LIMIT_VARIABLE} to override")


# ----------------------------------------------------------------------------- the limit
def parse_bytes(text: str, variable: str = LIMIT_VARIABLE) -> int:
    """Bytes from ``"12G"``, ``"512M"``, ``"1e9"`` (binary units K, M, G, T).

    Examples
    --------
    >>> parse_bytes("1.5G"), parse_bytes("1e9")
    (1610612736, 1000000000)
    """
    match = re.fullmatch(r"\s*([0-9.eE+]+)\s*([KMGT]?)i?B?\s*", str(text), re.IGNORECASE)
    try:
        value = float(match.group(1)) * _UNITS[match.group(2).upper()] if match else math.nan
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"{variable}: not a size in bytes: {text!r} (e.g. 8G, 512M or bytes)")
    return int(value)


def _meminfo(path=Path("/proc/meminfo")) -> int | None:
    try:
        for line in path.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _read_int(path: Path) -> int | None:
    try:
        text = path.read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _cgroup_room(root=Path("/sys/fs/cgroup")) -> int | None:
    """Bytes the cgroup still allows (v2, then v1), None when unlimited or unknown."""
    for limit, usage in ((root / "memory.max", root / "memory.current"),
                         (root / "memory" / "memory.limit_in_bytes", root / "memory" / "memory.usage_in_bytes")):
        cap = _read_int(limit)
        if cap is not None and cap < 2**60:
            return max(0, cap - (_read_int(usage) or 0))
    return None


def _sysconf() -> int | None:
    try:
        page = os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None
    for name, share in (("SC_AVPHYS_PAGES", 1.0), ("SC_PHYS_PAGES", 0.5)):
        try:
            pages = os.sysconf(name)
        except (ValueError, OSError):
            continue
        if pages > 0:
            return int(pages * page * share)
    return None


def available_memory() -> tuple[int, str]:
    """Bytes available to this process, and where the number comes from (module docstring)."""
    explicit = os.environ.get(LIMIT_VARIABLE)
    if explicit:
        return parse_bytes(explicit), f"${LIMIT_VARIABLE}"
    found, source = _meminfo(), "available memory, /proc/meminfo"
    if found is None:
        found, source = _sysconf(), "available memory, os.sysconf"
    room = _cgroup_room()
    if room is not None and (found is None or room < found):
        found, source = room, "the cgroup's memory limit"
    if found is None:
        return FALLBACK_LIMIT, "a conservative default: the system does not tell"
    return found, source


def format_bytes(n: float) -> str:
    """``n`` bytes in binary units, 2-3 significant digits.

    Examples
    --------
    >>> format_bytes(512), format_bytes(3 * 2**30), format_bytes(1.5e15)
    ('512 B', '3.0 GiB', '1.3 PiB')
    """
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024:
            break
        n /= 1024
    else:
        unit = "PiB"
    return f"{n:.0f} {unit}" if unit == "B" or n >= 10 else f"{n:.1f} {unit}"


def check_memory(estimate: int, what: str) -> None:
    """Raise :class:`~pipeline.errors.InputError` if ``estimate`` bytes exceed the available memory.

    The message names the request, the estimate and the limit with its source.
    """
    limit, source = available_memory()
    logger.debug("%s: estimated %s, limit %s (%s)", what, format_bytes(estimate), format_bytes(limit), source)
    if estimate > limit:
        raise InputError(f"{what} needs about {format_bytes(estimate)} of memory (estimate), more than the "
                         f"{format_bytes(limit)} available ({source}); set ${LIMIT_VARIABLE} to override")


# ----------------------------------------------------------------------------- a Dask scheduler
#: Address schemes of Dask's comm layer.
SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx", "inproc")


def check_scheduler(address: str, *, timeout: float = 3.0) -> None:
    """Fail fast, with one line, if ``address`` is no Dask scheduler address or nothing listens there.

    The address is ``[scheme://]host:port`` (:data:`SCHEDULER_SCHEMES`,
    default ``tcp``); for the socket schemes a plain TCP connection is tried
    within ``timeout`` seconds, so an unreachable scheduler is reported in
    seconds, before :mod:`distributed` is even imported.

    Raises
    ------
    InputError
        Malformed address, unknown host, or no answer (refused, timed out).

    Examples
    --------
    >>> check_scheduler("tcp://scheduler")
    Traceback (most recent call last):
    ...
    pipeline.errors.InputError: --scheduler 'tcp://scheduler': not a Dask scheduler address \
([scheme://]host:port, e.g. tcp://node1:8786)
    """
    import socket

    match = re.fullmatch(r"(?:(?P<scheme>[a-z]+)://)?(?P<host>\[[0-9a-fA-F:.]+\]|[^:/\s]+):(?P<port>\d{1,5})/?",
                         address.strip())
    hint = "[scheme://]host:port, e.g. tcp://node1:8786"
    if match is None or not 0 < int(match["port"]) < 65536:
        raise InputError(f"--scheduler {address!r}: not a Dask scheduler address ({hint})")
    scheme = match["scheme"] or "tcp"
    if scheme not in SCHEDULER_SCHEMES:
        raise InputError(f"--scheduler {address!r}: unknown scheme {scheme!r} "
                         f"(known: {', '.join(SCHEDULER_SCHEMES)})")
    if scheme in ("tcp", "tls", "ws", "wss"):
        host = match["host"].strip("[]")
        try:
            socket.create_connection((host, int(match["port"])), timeout=timeout).close()
        except socket.gaierror as exc:
            raise InputError(f"--scheduler {address!r}: unknown host {host!r} ({exc.strerror})") from None
        except OSError as exc:
            why = "no answer" if isinstance(exc, TimeoutError) else exc.strerror or exc.__class__.__name__
            raise InputError(f"--scheduler {address!r}: cannot reach the Dask scheduler within {timeout:g} s "
                             f"({why})") from None
