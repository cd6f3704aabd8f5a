"""The pieces of the memory estimates, from the shapes alone (a leaf module: it imports no solver).

Every method's estimate is the ``memory`` of its spec (:class:`pipeline.registry.MethodSpec`),
written beside the method in :mod:`pipeline.response_methods`, :mod:`pipeline.modes_methods` and
:mod:`pipeline.dos_methods` from the pieces here; :mod:`pipeline.resources` reads the specs and
compares the estimate with the memory available. The formulas and how the constants were measured
are in the docstring of :mod:`pipeline.resources`. With ``n = (d + d(d-1)/2) N + 1`` unknowns of
the full model (eq. osc_eom; ``3 N + 1`` for disks, ``6 N + 1`` for spheres) and N the number of
particles before rattler removal (an upper bound of N').

The dimension
-------------
Every piece takes ``dim`` (2 or 3, :mod:`pipeline.dimension`); left out (None) it is the
dimension of the estimate being made, :data:`pipeline.dimension.DIM` (disks) unless :func:`estimating` says
otherwise. The method specs' ``memory`` functions call the pieces without a dimension, so that
:mod:`pipeline.resources` estimates spheres by calling them inside ``with estimating(3):``;
outside such a block every piece returns, bit for bit, the disk estimate it always did.
"""

from __future__ import annotations

import contextlib
import contextvars
import math

from pipeline.dimension import DIM, dimension

__all__ = ["FILL", "FILL_3D", "FILL_3D_EXPONENT", "KRYLOV_BYTES", "DENSE_COPIES", "SPARSE_BYTES_PER_UNKNOWN",
           "SPARSE_BYTES_PER_UNKNOWN_3D", "DOS_BIN_BYTES", "SLQ_BIN_BYTES", "estimating", "estimate_dimension",
           "unknowns", "condensed_unknowns", "matrix_bytes", "sparse_factor_bytes", "dense_bytes"]

#: Fill of a nested-dissection factor of a 2d contact network, nnz(L + U) / (n log2 n)
#: (measured 7-8 at N = 1024..16384), rounded up.
FILL = 10.0
#: Fill of the factor of a 3d contact network, nnz(L + U) / n^FILL_3D_EXPONENT: measured 2.00-2.13
#: for SuperLU's minimum-degree factor of the full K + B of ``make_packing(N, 1e-3, seed=1, dim=3)``,
#: N = 200..8000 (``benchmarks/fill3d_benchmark.py``, ``results/benchmarks/fill3d.json``; the
#: module docstring of :mod:`pipeline.resources`), raised so that the estimate of ``direct``
#: bounds its measured peak memory (x 1.14 at N = 200 to x 1.9 at N = 2000).
FILL_3D = 4.5
#: The exponent of n in the 3d fill. Nested dissection (METIS, PARDISO's order) fills a 3d network
#: as n^(4/3) asymptotically (a top separator of ~n^(2/3) unknowns, a dense block of n^(4/3)
#: entries), but the minimum-degree order of SuperLU, which every complex LU (``direct``) and the
#: real ones without PARDISO or CHOLMOD use, fills as n^(5/3) over the sizes measured: its
#: nnz(L + U) / n^(4/3) rose from 23 to 76 between N = 200 and 8000, nnz(L + U) / n^(5/3) stayed
#: 2.0-2.1. An n^(4/3) law with 1.5x the largest constant at N <= 2000 (70) falls below SuperLU's
#: fill at N = 8000 (76).
FILL_3D_EXPONENT = 5.0 / 3.0
#: Bytes of ``krylov`` per unknown and frequency (measured 65), rounded up.
KRYLOV_BYTES = 80
#: Copies of an ``n_c x n_c`` matrix the dense eigendecomposition holds (measured 6.6), rounded up.
DENSE_COPIES = 7
#: Bytes of the sparse K and B of disks per unknown: ~40 entries per row (value and index).
SPARSE_BYTES_PER_UNKNOWN = 2 * 40 * 12
#: ... and of spheres: ~120 entries per row, 40 x 2.75 (K + B of N = 2000 spheres hold 41.6 entries
#: per row of the interior unknowns, disks 15.1); the numpy assembly of
#: :func:`pipeline.matrices.linear_system` peaked at 2030 bytes per unknown (tracemalloc, N = 200..1000).
SPARSE_BYTES_PER_UNKNOWN_3D = 2 * 120 * 12
#: Bytes per bin of a dos task beside its method's (bin edges, histogram, the dataset's six
#: float64 variables and the copies netCDF makes writing them): measured 120 at 3e6 bins (N = 64, dense).
DOS_BIN_BYTES = 160
#: ... and, for ``slq``, per probe and bin (the m- and m/2-step estimates, their difference and
#: temporaries): measured ~1000 bytes per bin with 30 probes.
SLQ_BIN_BYTES = 32

#: The dimension of the estimate being made (:func:`estimating`); the pieces' default.
_DIMENSION = contextvars.ContextVar("jamrheo_memory_dimension", default=DIM)


@contextlib.contextmanager
def estimating(dim: int):
    """Make ``dim`` the dimension of the pieces called without one, inside the ``with`` block.

    Raises
    ------
    InputError
        ``dim`` is not a supported dimension (:func:`pipeline.dimension.dimension`).

    Examples
    --------
    >>> with estimating(3):
    ...     unknowns(1024)
    6145
    >>> unknowns(1024)
    3073
    """
    token = _DIMENSION.set(dimension(dim).d)
    try:
        yield
    finally:
        _DIMENSION.reset(token)


def estimate_dimension(dim: int | None = None) -> int:
    """``dim`` itself (checked), or, for None, the dimension of the estimate being made (:func:`estimating`)."""
    return _DIMENSION.get() if dim is None else dimension(dim).d


def unknowns(n_particles: int, dim: int | None = None) -> int:
    """``(d + d(d-1)/2) N + 1``: the unknowns of the full model (eq. osc_eom), strain included.

    ``3 N + 1`` for disks (two displacements and one rotation each), ``6 N + 1`` for spheres.

    Examples
    --------
    >>> unknowns(1024), unknowns(1024, dim=3)
    (3073, 6145)
    """
    return dimension(estimate_dimension(dim)).full_dof_count(int(n_particles))


def condensed_unknowns(n_particles: int, dim: int | None = None) -> int:
    """``n_c = d N``: the unknowns of the condensed problem (eq. geneigprob; an upper bound of d (N' - 1) + 1).

    Examples
    --------
    >>> condensed_unknowns(1024), condensed_unknowns(1024, dim=3)
    (2048, 3072)
    """
    return dimension(estimate_dimension(dim)).translations * int(n_particles)


def matrix_bytes(n_particles: int, dim: int | None = None) -> int:
    """Bytes of the sparse stiffness and damping matrices of N particles, per unknown.

    :data:`SPARSE_BYTES_PER_UNKNOWN` for disks, :data:`SPARSE_BYTES_PER_UNKNOWN_3D` for spheres.
    """
    d = estimate_dimension(dim)
    per_unknown = SPARSE_BYTES_PER_UNKNOWN if d == 2 else SPARSE_BYTES_PER_UNKNOWN_3D
    return per_unknown * unknowns(n_particles, d)


def sparse_factor_bytes(n: int, complex_values: bool, dim: int | None = None) -> float:
    """Bytes of a sparse LU of ``n`` unknowns, complex (2 x 16 B per entry) or real (8 B).

    The entries are ``FILL * n log2 n`` in d = 2 and ``FILL_3D * n^(5/3)`` in d = 3
    (:data:`FILL_3D_EXPONENT`; the fill of 3d networks grows faster with n).

    Examples
    --------
    >>> sparse_factor_bytes(12289, False) < sparse_factor_bytes(12289, False, dim=3)
    True
    """
    if estimate_dimension(dim) == 2:
        size = FILL * n * math.log2(max(n, 2))
    else:
        size = FILL_3D * float(max(n, 2)) ** FILL_3D_EXPONENT
    return size * (2 * 16 if complex_values else 8)


def dense_bytes(n_particles: int, copies: int, dim: int | None = None) -> float:
    """Bytes of ``copies`` dense float64 ``n_c x n_c`` matrices, ``n_c = d N`` (eq. geneigprob)."""
    n_c = condensed_unknowns(n_particles, dim)
    return copies * 8.0 * n_c * n_c
