"""The pieces of the memory estimates, from the shapes alone (a leaf module: it imports no solver).

Every method's estimate is the ``memory`` of its spec (:class:`pipeline.registry.MethodSpec`),
written beside the method in :mod:`pipeline.response_methods`, :mod:`pipeline.modes_methods` and
:mod:`pipeline.dos_methods` from the pieces here; :mod:`pipeline.resources` reads the specs and
compares the estimate with the memory available. The formulas and how the constants were measured
are in the docstring of :mod:`pipeline.resources`. With ``n = 3 N + 1`` unknowns of the full model
(eq. osc_eom) and N the number of disks before rattler removal (an upper bound of N').
"""

from __future__ import annotations

import math

__all__ = ["FILL", "KRYLOV_BYTES", "DENSE_COPIES", "SPARSE_BYTES_PER_UNKNOWN", "DOS_BIN_BYTES", "SLQ_BIN_BYTES",
           "unknowns", "matrix_bytes", "sparse_factor_bytes", "dense_bytes"]

#: Fill of a nested-dissection factor of a 2d contact network (measured 7-8 at N = 1024..16384), rounded up.
FILL = 10.0
#: Bytes of ``krylov`` per unknown and frequency (measured 65), rounded up.
KRYLOV_BYTES = 80
#: Copies of an ``n_c x n_c`` matrix the dense eigendecomposition holds (measured 6.6), rounded up.
DENSE_COPIES = 7
#: Bytes of the sparse K and B per unknown: ~40 entries per row (value and index).
SPARSE_BYTES_PER_UNKNOWN = 2 * 40 * 12
#: Bytes per bin of a dos task beside its method's (bin edges, histogram, the dataset's six
#: float64 variables and the copies netCDF makes writing them): measured 120 at 3e6 bins (N = 64, dense).
DOS_BIN_BYTES = 160
#: ... and, for ``slq``, per probe and bin (the m- and m/2-step estimates, their difference and
#: temporaries): measured ~1000 bytes per bin with 30 probes.
SLQ_BIN_BYTES = 32


def unknowns(n_particles: int) -> int:
    """``3 N + 1``: the unknowns of the full model (eq. osc_eom), strain included.

    Examples
    --------
    >>> unknowns(1024)
    3073
    """
    return 3 * int(n_particles) + 1


def matrix_bytes(n_particles: int) -> int:
    """Bytes of the sparse stiffness and damping matrices of N disks (:data:`SPARSE_BYTES_PER_UNKNOWN` per unknown)."""
    return SPARSE_BYTES_PER_UNKNOWN * unknowns(n_particles)


def sparse_factor_bytes(n: int, complex_values: bool) -> float:
    """Bytes of a sparse LU of ``n`` unknowns: ``FILL * n log2 n`` entries, complex (2 x 16 B) or real (8 B)."""
    size = FILL * n * math.log2(max(n, 2))
    return size * (2 * 16 if complex_values else 8)


def dense_bytes(n_particles: int, copies: int) -> float:
    """Bytes of ``copies`` dense float64 ``n_c x n_c`` matrices, ``n_c = 2 N`` (eq. geneigprob)."""
    n_c = 2 * int(n_particles)
    return copies * 8.0 * n_c * n_c
