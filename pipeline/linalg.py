"""The one sparse factorisation helper: factorise once, solve many right-hand sides.

Every sparse direct solve of the project goes through :func:`factorize`:
the complex ``K + i omega B`` of the ``direct`` G* method, the real shifted
``K + sigma B`` of ``krylov``, the grounded stiffness block ``K_uu`` of the
quasistatic limit and of shift-invert, the damping block of the
high-frequency limit and the rotational block ``B_phi,phi`` of the
rotation condensation (:class:`pipeline.matrices.RotationCondensation`).

All these matrices are symmetric (complex symmetric for ``K + i omega B``)
with a stable diagonal (``e^{-i pi/4} (K + i omega B)`` has positive definite
Hermitian part once the translations are grounded), so the factorisation is
an LU without pivoting in a symmetric fill-reducing order.

Backends
--------
``superlu``
    :func:`scipy.sparse.linalg.splu` with ``diag_pivot_thresh=0`` and
    ``SymmetricMode``; the column ordering is ``MMD_AT_PLUS_A`` (least fill),
    or ``COLAMD`` above :data:`COLAMD_ABOVE` unknowns where MMD's small
    supernodes make it ~3x slower (``ordering="auto"``).  The symmetric
    order of one factorisation can be reused for another matrix of the same
    sparsity pattern (``order=``): the matrix is permuted and factorised in
    natural order, which gives the same factors without a new ordering.

The backend that made a factorisation is recorded in
:attr:`Factorization.backend`.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pipeline.errors import InputError, SolverError

logger = logging.getLogger(__name__)

__all__ = ["BACKENDS", "COLAMD_ABOVE", "ORDERINGS", "Factorization", "factorize", "check_finite"]

#: Factorisation backends (the name recorded in :attr:`Factorization.backend`).
BACKENDS = ("superlu",)
#: Column orderings: ``auto`` picks MMD_AT_PLUS_A, or COLAMD above :data:`COLAMD_ABOVE` unknowns.
ORDERINGS = ("auto", "MMD_AT_PLUS_A", "COLAMD", "NATURAL")
#: Unknowns above which ``ordering="auto"`` uses COLAMD: MMD_AT_PLUS_A gives the least fill, but
#: above ~2e4 DOFs its factors have small supernodes and COLAMD factorises 3x faster at
#: N = 16384 (1.4 s vs 4.1 s, real).
COLAMD_ABOVE = 20000

_SUPERLU_OPTIONS = dict(diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
_SINGULAR = "the system is singular (floppy modes or an unjammed packing)"


class Factorization:
    """A sparse LU factorisation without pivoting; made by :func:`factorize`.

    Attributes
    ----------
    backend : str
        The library that factorised the matrix (one of :data:`BACKENDS`).
    ordering : str
        The column ordering used (``NATURAL`` after a reused ``order``).
    order : (n,) int64
        Symmetric fill-reducing order of the unknowns, reusable (``order=``
        of :func:`factorize`) for any matrix with the same sparsity pattern.
    shape : tuple of int
    dtype : numpy.dtype
        Float or complex, that of the factorised matrix.
    """

    def __init__(self, lu, *, backend: str, ordering: str, order: np.ndarray, permutation, shape, dtype):
        self._lu = lu
        self._permutation = permutation  # None: the backend permutes internally
        self.backend = backend
        self.ordering = ordering
        self.order = order
        self.shape = shape
        self.dtype = np.dtype(dtype)

    def solve(self, rhs) -> np.ndarray:
        """Solve ``A x = rhs`` for one right-hand side ``(n,)`` or several ``(n, k)``.

        A complex right-hand side of a real factorisation is solved as its
        real and imaginary parts.
        """
        rhs = np.asarray(rhs)
        if np.iscomplexobj(rhs) and self.dtype.kind != "c":
            return self._solve(np.ascontiguousarray(rhs.real)) + 1j * self._solve(np.ascontiguousarray(rhs.imag))
        return self._solve(rhs)

    def _solve(self, rhs):
        if self._permutation is None:
            return self._lu.solve(rhs)
        q = self._permutation
        sol = self._lu.solve(rhs[q])
        out = np.empty_like(sol)
        out[q] = sol
        return out


def factorize(matrix, what: str, *, ordering: str = "auto", order=None, reason: str = _SINGULAR) -> Factorization:
    """Factorise a sparse square matrix once, for many solves (see the module docstring).

    Parameters
    ----------
    matrix : scipy.sparse matrix, (n, n)
        Real or complex; converted to CSC.
    what : str
        What the matrix is, for the error message (``"K_uu"``, ...).
    ordering : {"auto", "MMD_AT_PLUS_A", "COLAMD", "NATURAL"}, optional
        Fill-reducing column ordering (``auto``: MMD_AT_PLUS_A, COLAMD above
        :data:`COLAMD_ABOVE` unknowns).  Ignored when ``order`` is given.
    order : (n,) int array, optional
        :attr:`Factorization.order` of a previous factorisation of a matrix
        with the same sparsity pattern, to skip the ordering step.
    reason : str, optional
        End of the error message when the factorisation fails.

    Returns
    -------
    Factorization

    Raises
    ------
    InputError
        Unknown ``ordering``.
    SolverError
        The matrix is singular: ``"sparse LU of {what} failed (...): {reason}"``.

    Examples
    --------
    >>> import scipy.sparse as sp
    >>> a = sp.csc_matrix([[4.0, 1.0], [1.0, 3.0]])
    >>> lu = factorize(a, "a 2 x 2 example")
    >>> lu.backend, lu.solve([1.0, 2.0]).round(6).tolist()
    ('superlu', [0.090909, 0.636364])
    >>> factorize(2 * a, "its double", order=lu.order).solve([1.0, 2.0]).round(6).tolist()
    [0.045455, 0.318182]
    """
    if order is None and ordering not in ORDERINGS:
        raise InputError(f"unknown ordering {ordering!r}; choose one of {', '.join(ORDERINGS)}")
    a = sp.csc_matrix(matrix)
    try:
        if order is None:
            spec = ordering
            if ordering == "auto":
                spec = "COLAMD" if a.shape[0] > COLAMD_ABOVE else "MMD_AT_PLUS_A"
            lu = spla.splu(a, permc_spec=spec, **_SUPERLU_OPTIONS)
            perm, permutation = np.argsort(lu.perm_c), None  # symmetric fill-reducing order, reusable
        else:
            spec, perm = "NATURAL", order
            permutation = order
            lu = spla.splu(a[order][:, order].tocsc(), permc_spec=spec, **_SUPERLU_OPTIONS)
    except RuntimeError as exc:
        raise SolverError(f"sparse LU of {what} failed ({exc}): {reason}") from None
    return Factorization(lu, backend="superlu", ordering=spec, order=perm, permutation=permutation,
                         shape=a.shape, dtype=a.dtype)


def check_finite(x, what: str):
    """Return ``x``, or raise :class:`~pipeline.errors.SolverError` if it has non-finite entries.

    Examples
    --------
    >>> check_finite([1.0, 2.0], "a solve")
    [1.0, 2.0]
    """
    if not np.all(np.isfinite(x)):
        raise SolverError(f"{what} produced non-finite values (singular or badly conditioned system)")
    return x
