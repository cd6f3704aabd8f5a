"""The one sparse factorisation interface: analyse a pattern once, factorise per shift, solve many right-hand sides.

Every sparse direct solve of the project goes through :func:`analyze` and
:func:`factorize`: the complex ``K + i omega B`` of the ``direct`` G*
method, the real shifted ``K + sigma B`` of ``krylov``, the grounded
stiffness block ``K_uu`` of the quasistatic limit and of shift-invert, the
damping block of the high-frequency limit and the rotational block
``B_phi,phi`` of the rotation condensation
(:class:`pipeline.matrices.RotationCondensation`).

All these matrices are symmetric: the real ones are positive definite once
the translations are grounded (``K + sigma B``, ``K_uu`` without
pre-stress, ``B``, ``B_phi,phi``), ``K + i omega B`` is complex symmetric
with a stable diagonal (``e^{-i pi/4} (K + i omega B)`` has positive
definite Hermitian part).  So a real matrix is factorised by sparse
Cholesky where a Cholesky library is installed, a complex one (or a real
one that turns out indefinite, e.g. ``K_uu`` with pre-stress) by LU
without pivoting.

An :class:`Analysis` holds what depends only on the sparsity pattern (the
fill-reducing order and the backend's symbolic factorisation); its
:meth:`Analysis.factorize` makes a numeric :class:`Factorization` of any
matrix with that pattern (one per Krylov shift or frequency).

Backends
--------
``superlu``
    :func:`scipy.sparse.linalg.splu` (always available; real or complex):
    a minimum-degree order of ``A + A^T`` (SuperLU's ``MMD_AT_PLUS_A``,
    obtained from an incomplete factorisation that drops everything, so it
    costs O(nnz)), postordered by the elimination tree
    (:mod:`kernels.ordering`), then LU without pivoting in that order
    (``permc_spec="NATURAL"``, ``diag_pivot_thresh=0``).  The postorder is
    what makes it fast: SuperLU in ``SymmetricMode`` does not postorder, so
    the chains of the elimination tree of a minimum-degree order are
    scattered and SuperLU's relaxed supernodes (which assume a postordered
    tree) span unrelated columns; postordered, the same fill is factorised
    faster, the more so the larger the system (``results/benchmarks/scale.json``,
    section ``linalg``: SuperLU before and after the postorder at N = 4096 and
    16384, ``benchmarks/scale_benchmark.py``).
``cvxopt``
    CHOLMOD's supernodal Cholesky in the ``cvxopt`` wheel (``pip install
    cvxopt``; GPL-3), AMD order computed once per pattern.
``pardiso``
    MKL PARDISO (``pip install pypardiso``, which brings the ``mkl`` wheel;
    Intel Simplified Software License), real SPD type, METIS order; one
    analysis serves every numeric factor of the pattern.
``cholmod``
    CHOLMOD through scikit-sparse (``pip install scikit-sparse`` after
    ``apt-get install libsuitesparse-dev``; an optional extra, never
    required).
``qdldl``
    QDLDL (``pip install qdldl``; Apache-2.0, the bundled AMD BSD-3): a
    scalar (not supernodal, no BLAS) LDL^T without pivoting in an AMD order,
    permissive and wheel-only.  Mathematically the factorisation ``superlu``
    makes here (symmetric order, diagonal pivots, ``D`` read for the
    inertia), real matrices only, one right-hand side per library call.
    QDLDL is written for quasi-definite matrices ``[[H, A^T], [A, -G]]``
    (H, G positive definite), which have an LDL^T in every symmetric order;
    the positive definite ``K + sigma B`` of ``krylov`` is one (G empty), and
    for it the elimination is as stable as Cholesky's.  Never chosen by
    ``auto`` (not in :data:`PREFERENCE`):
    ``benchmarks/backend_benchmark.py`` (``results/benchmarks/backends.json``,
    timed under load) finds the same inertia counts as PARDISO and SuperLU and
    backward errors at round-off (~1e-15, 2-4x SuperLU's), but a numeric
    factor 1.8x (N = 4096) to 2.3x (N = 16384) slower than ``superlu``'s and
    10-17x slower than PARDISO's.  Its Python wrapper recomputes the AMD order for every
    numeric factor (its ``update`` skips QDLDL's zero-pivot check and trusts
    the pattern blindly, so it is not used).  A zero pivot, or a factor whose
    probe solve has a normwise backward error above ``1e-8`` (a tiny pivot
    that overflowed or grew the elimination), hands the matrix to ``superlu``
    (logged, ``fallback_reason``).

Symmetric indefinite matrices (``indefinite=True``: the ``K - sigma B``
of spectrum slicing, :mod:`pipeline.dos`) are factorised by ``pardiso`` as
real symmetric indefinite (mtype -2, Bunch-Kaufman pivots), by ``superlu``
or by ``qdldl``; :meth:`Factorization.inertia` gives their inertia
(Sylvester's law), from PARDISO's report or from the pivots of SuperLU or
QDLDL.  K - sigma B is not quasi-definite: its rotational block
``-sigma B_phi,phi`` is negative definite, but its translational block
``K_uu - sigma B_uu`` is indefinite for every sigma inside the spectrum
(above the slowest eigenrate at the latest), so QDLDL's guarantee does not hold for it and, as for
``superlu``, a count is only as good as the certification that spectrum
slicing makes of it (pivot sizes, probe residuals).

``backend="auto"`` (the default, see :data:`PREFERENCE`) takes the first
installed backend of the preference list for a real matrix of at least
:data:`SMALL_BELOW` unknowns, and ``superlu`` for a smaller or a complex
one; a missing optional backend is skipped silently, and a
Cholesky factorisation that finds the matrix not positive definite is
redone by ``superlu`` (logged).  :func:`use_backend` (or the environment
variable ``JAMRHEO_LINALG_BACKEND``) changes the default for a block of
code, e.g. a benchmark of each backend.  The backend that made a
factorisation is recorded in the ``backend`` of its :class:`Factorization`; the solvers
report it in their ``info["backend"]`` and the datasets in the attribute
``linalg_backend``.
"""

from __future__ import annotations

import contextlib
import contextvars
import ctypes
import importlib
import logging
import os

import numpy as np
import scipy.linalg.blas as blas
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pipeline.errors import InputError, SolverError

logger = logging.getLogger(__name__)

__all__ = [
    "BACKENDS",
    "PREFERENCE",
    "BY_NAME_ONLY",
    "SMALL_BELOW",
    "ORDERINGS",
    "Analysis",
    "Factorization",
    "BorderedSolve",
    "analyze",
    "factorize",
    "available_backends",
    "default_backend",
    "use_backend",
    "backend_names",
    "check_finite",
    "tdot",
    "gemm",
    "gemm_sub",
]

#: Factorisation backends, with the module each needs (``superlu``: scipy, always there).
BACKENDS = {"cholmod": "sksparse.cholmod", "pardiso": "pypardiso", "cvxopt": "cvxopt.cholmod", "superlu": "scipy",
            "qdldl": "qdldl"}
#: Order in which ``backend="auto"`` tries the backends for a real matrix, fastest first
#: (``benchmarks/scale_benchmark.py``, ``results/benchmarks/scale.json``: at N = 16384 one numeric
#: factorisation of K + sigma B takes ~0.08 s with PARDISO, ~0.12 s with cvxopt's CHOLMOD, 0.2-0.5 s
#: with Debian's CHOLMOD (OpenBLAS or netlib BLAS) and ~0.3 s with the postordered SuperLU).
PREFERENCE = ("pardiso", "cvxopt", "cholmod", "superlu")
#: Backends used only when asked for by name (:func:`use_backend`, ``backend=``), never by ``auto``:
#: ``qdldl`` is as accurate as ``superlu`` and ~2x slower from N = 4096 on (``results/benchmarks/backends.json``).
BY_NAME_ONLY = ("qdldl",)
#: Unknowns below which ``backend="auto"`` uses ``superlu`` without importing any optional backend
SMALL_BELOW = 2000
#: Fill-reducing orders of the ``superlu`` backend (``auto`` = ``MMD_AT_PLUS_A``), each
#: postordered by the elimination tree; ``NATURAL`` keeps the matrix as given.
ORDERINGS = ("auto", "MMD_AT_PLUS_A", "COLAMD", "NATURAL")
#: Environment variable naming the default backend (``auto`` or a key of :data:`BACKENDS`).
BACKEND_VARIABLE = "JAMRHEO_LINALG_BACKEND"

_SUPERLU_OPTIONS = dict(diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
_SINGULAR = "the system is singular (floppy modes or an unjammed packing)"
_DEFAULT = contextvars.ContextVar("jamrheo_linalg_backend", default=None)
_MODULES = {}


# ----------------------------------------------------------------------------------------------
# choosing a backend


def _module(name):
    """The imported module of backend ``name``, or None if it is not installed (imported once per module path)."""
    path = BACKENDS[name]
    if path not in _MODULES:
        try:
            mod = importlib.import_module(path)
            if name == "pardiso":
                mod = _MklPardiso(mod)
        except (ImportError, OSError) as exc:  # OSError: a wheel without its shared library
            logger.debug("linalg backend %s unavailable: %s", name, exc)
            mod = None
        _MODULES[path] = mod
    return _MODULES[path]


def available_backends() -> tuple:
    """The installed backends, in the order of :data:`PREFERENCE`, then those of :data:`BY_NAME_ONLY`.

    The first is what ``auto`` takes for a large real matrix.

    Examples
    --------
    >>> "superlu" in available_backends()
    True
    """
    return tuple(name for name in (*PREFERENCE, *BY_NAME_ONLY) if _module(name) is not None)


def _check_backend(name):
    if name != "auto" and name not in BACKENDS:
        raise InputError(f"unknown linear-algebra backend {name!r}; choose auto or one of {', '.join(BACKENDS)}")
    return name


def default_backend() -> str:
    """What ``backend="auto"`` means now: :func:`use_backend`'s, else ``$JAMRHEO_LINALG_BACKEND``, else ``auto``."""
    name = _DEFAULT.get()
    if name is None:
        name = os.environ.get(BACKEND_VARIABLE, "").strip() or "auto"
    return _check_backend(name)


@contextlib.contextmanager
def use_backend(name: str):
    """Make ``name`` the default backend inside a ``with`` block (``auto`` restores the preference list).

    Examples
    --------
    >>> import scipy.sparse as sp
    >>> with use_backend("superlu"):
    ...     factorize(sp.eye(3, format="csc"), "an identity").backend
    'superlu'
    """
    token = _DEFAULT.set(_check_backend(name))
    try:
        yield
    finally:
        _DEFAULT.reset(token)


def _resolve(backend, complex_matrix, n, indefinite=False):
    """The backend that will factorise: ``superlu`` for complex matrices, else the request or the preference.

    ``auto`` takes ``superlu`` below :data:`SMALL_BELOW` unknowns (milliseconds for every backend:
    no optional library is imported), else the first backend of :data:`PREFERENCE` that imports
    (the later ones are not probed); for an ``indefinite`` matrix ``pardiso`` or ``superlu``.
    ``qdldl`` is taken only by name, for definite and indefinite matrices alike (an LDL^T).
    """
    backend = _check_backend(backend)
    if backend == "auto":
        backend = default_backend()
    if complex_matrix:
        return "superlu"
    if indefinite and backend in ("cvxopt", "cholmod"):
        logger.info("linalg backend %s factorises positive definite matrices only; using superlu", backend)
        return "superlu"
    if backend == "auto":
        if n < SMALL_BELOW:
            return "superlu"
        if indefinite:
            return "pardiso" if _module("pardiso") is not None else "superlu"
        return next(name for name in PREFERENCE if _module(name) is not None)
    if _module(backend) is None:
        logger.info("linalg backend %s is not installed (%s); using superlu", backend, BACKENDS[backend])
        return "superlu"
    return backend


def backend_names(factorizations) -> str:
    """The distinct backends of some factorisations, comma-separated in order of first use (for ``info``).

    Examples
    --------
    >>> import scipy.sparse as sp
    >>> a = factorize(sp.eye(2, format="csc") * (1 + 1j), "complex")
    >>> backend_names([a, a])
    'superlu'
    """
    names = []
    for f in factorizations:
        if f is not None and f.backend not in names:
            names.append(f.backend)
    return ",".join(names)


# ----------------------------------------------------------------------------------------------
# the interface


class Factorization:
    """A numeric sparse factorisation, made by :meth:`Analysis.factorize` or :func:`factorize`.

    Attributes
    ----------
    backend : str
        The library that factorised the matrix (a key of :data:`BACKENDS`).
    ordering : str
        The fill-reducing order used (``MMD_AT_PLUS_A+postorder``, ``AMD``, ``METIS``, ...).
    analysis : Analysis
        The symbolic analysis, reusable for another matrix of the same pattern.
    shape : tuple of int
    dtype : numpy.dtype
        Float or complex, that of the factorised matrix.
    fallback_reason : str
        Why ``superlu`` made it although another backend was asked for ("" if none).
    positive_definite : bool or None
        Whether the (real symmetric) matrix is positive definite: True for a
        Cholesky factorisation, the sign of the pivots for ``superlu`` (LU
        without pivoting: ``diag(U)`` is the D of ``L D L^T``) and ``qdldl``
        (its D), None if complex.
    """

    def __init__(self, analysis, numeric, dtype, fallback_reason=""):
        self.analysis = analysis
        self.backend = analysis.backend
        self.ordering = analysis.ordering
        self.shape = analysis.shape
        self.dtype = np.dtype(dtype)
        self.fallback_reason = fallback_reason
        self._factor = numeric

    @property
    def positive_definite(self):
        """Whether the matrix is positive definite (class docstring)."""
        if self.dtype.kind == "c":
            return None
        if self.backend == "qdldl":
            return bool(np.all(self._factor.pivots() > 0))
        if self.backend != "superlu":
            return True
        return bool(np.all(self._factor.lu.U.diagonal() > 0))

    def inertia(self, rtol: float = 0.0) -> tuple[int, int, int]:
        """Sylvester's inertia ``(n_negative, n_zero, n_positive)`` of the factorised real symmetric matrix.

        ``superlu`` factorises ``P^T A P = L U`` without pivoting in a
        symmetric order, so ``U = D L^T`` with ``D = diag(U)`` the pivots of
        ``L D L^T``, a congruence: the signs of the pivots are the signs of
        the eigenvalues of A (Sylvester's law of inertia).  That holds only if
        SuperLU kept the diagonal pivots: it swaps rows (with
        ``diag_pivot_thresh = 0``) only where a pivot is exactly zero, and then
        the row order differs from the column order; this raises
        :class:`~pipeline.errors.SolverError`.  ``qdldl`` factorises ``P^T A P
        = L D L^T`` without pivoting in an AMD order, the same congruence: its D
        gives the inertia (an exactly zero pivot never reaches here, the matrix
        went to ``superlu``).  A Cholesky backend factorises
        positive definite matrices only (an indefinite one falls back to
        ``superlu``, :meth:`Analysis.factorize`), so its inertia is ``(0, 0, n)``.
        ``pardiso`` of an ``indefinite`` analysis reports the inertia of its
        Bunch-Kaufman factor (``iparm(22)``, ``iparm(23)``); if it had to
        perturb pivots (``iparm(14) > 0``) the factor is of a perturbed matrix and
        this raises :class:`~pipeline.errors.SolverError`.

        Parameters
        ----------
        rtol : float, optional
            A ``superlu`` pivot ``d_j`` with ``|d_j| <= rtol * max_k |A_jk|`` (the
            largest entry of its row of A) counts as zero (default 0: only exact
            zeros).  A tiny pivot means A is nearly singular or the elimination
            without pivoting grew: its sign is not to be trusted.  The same for
            a ``qdldl`` pivot; unused by ``pardiso``.

        Returns
        -------
        tuple of int

        Raises
        ------
        InputError
            Complex matrix (inertia is defined for real symmetric ones here).
        SolverError
            SuperLU swapped rows (an exactly zero pivot); PARDISO perturbed pivots;
            a QDLDL pivot is not finite.

        Examples
        --------
        >>> import scipy.sparse as sp
        >>> a = sp.csc_matrix([[2.0, 1.0, 0.0], [1.0, -3.0, 0.0], [0.0, 0.0, 1.0]])
        >>> factorize(a, "an indefinite example", backend="superlu").inertia()
        (1, 0, 2)
        """
        if self.dtype.kind == "c":
            raise InputError("inertia is defined here for real symmetric matrices; the factorised matrix is complex")
        n = self.shape[0]
        if self.backend in ("superlu", "qdldl") or isinstance(self._factor, _PardisoFactor) and self._factor.inertia:
            return self._factor.inertia_of(rtol, self.analysis.what)
        return 0, 0, n

    def solve(self, rhs) -> np.ndarray:
        """Solve ``A x = rhs`` for one right-hand side ``(n,)`` or several ``(n, k)``.

        A complex right-hand side of a real factorisation is solved as its
        real and imaginary parts (two solves, each bitwise that of the part alone).
        """
        rhs = np.asarray(rhs)
        if rhs.shape[0] != self.shape[0]:
            raise InputError(f"right-hand side of length {rhs.shape[0]} for a matrix of order {self.shape[0]}")
        if np.iscomplexobj(rhs) and self.dtype.kind != "c":
            return self._solve(np.ascontiguousarray(rhs.real)) + 1j * self._solve(np.ascontiguousarray(rhs.imag))
        if self.dtype.kind != "c":
            rhs = rhs.astype(float, copy=False)
        return self._solve(rhs)

    def _solve(self, rhs):
        vec = rhs.ndim == 1
        b = rhs.reshape(rhs.shape[0], -1)
        x = self.analysis.solve(self._factor, b)
        return x.ravel() if vec else x


class BorderedSolve:
    """Solves with a symmetric bordered matrix ``M = [[A, a], [a^T, c]]`` from a factorisation of A alone.

    The strain of :class:`pipeline.matrices.LinearSystem` is such a dense
    border of a sparse interior block.  Block elimination with the scalar
    Schur complement: ``w = A^-1 a``, ``schur = c - a^T w``, and for a
    right-hand side ``(b, beta)``: ``y = A^-1 b``, ``x_g = (beta - a^T y) /
    schur``, ``x = y - w x_g``.  M is singular exactly when ``schur`` is 0
    (for nonsingular A), and ``neg(M) = neg(A) + [schur < 0]`` (Haynsworth);
    the caller checks ``schur`` as its problem requires.

    Parameters
    ----------
    factor : Factorization
        Of the interior block A.
    a : (n,) float64
        The border column.
    c : float
        The corner.
    w : (n,) float64, optional
        ``A^-1 a`` when the caller has solved it already (together with
        other right-hand sides); else solved here.

    Attributes
    ----------
    factor, a, w, schur :
        As above.

    Examples
    --------
    >>> import scipy.sparse as sp
    >>> m = np.array([[4.0, 1.0, 1.0], [1.0, 3.0, 2.0], [1.0, 2.0, 5.0]])
    >>> border = BorderedSolve(factorize(sp.csc_matrix(m[:2, :2]), "an example"), m[:2, 2], m[2, 2])
    >>> x, xg = border.solve(np.array([[1.0], [2.0], [3.0]]))
    >>> bool(np.allclose(m @ np.r_[x[:, 0], xg], [1.0, 2.0, 3.0]))
    True
    """

    def __init__(self, factor: Factorization, a, c, w=None):
        self.factor = factor
        self.a = a
        self.w = factor.solve(a) if w is None else w
        self.schur = c - a @ self.w

    def finish(self, y, beta):
        """``(x, x_g)``, ``(n, k)`` and ``(k,)``, for right-hand sides ``(b, beta)`` with ``y = A^-1 b`` solved."""
        xg = (beta - self.a @ y) / self.schur
        return y - self.w[:, None] * xg[None, :], xg

    def solve(self, rhs):
        """``(x, x_g)``: ``M^-1 rhs`` for ``rhs`` ``(n + 1, k)``, split into interior ``(n, k)`` and border ``(k,)``."""
        return self.finish(self.factor.solve(rhs[:-1]), rhs[-1])


class Analysis:
    """Symbolic analysis of one sparsity pattern for one backend; made by :func:`analyze`.

    Attributes
    ----------
    backend : str
    ordering : str
    shape : tuple of int
    what : str
        What the matrix is, for error messages.
    """

    #: what a failed numeric factorisation (``_numeric`` returned a str) says of the matrix
    FAILED = "is not positive definite"

    def __init__(self, backend, ordering, shape, what, reason):
        self.backend = backend
        self.ordering = ordering
        self.shape = shape
        self.what = what
        self.reason = reason

    def factorize(self, matrix) -> Factorization:
        """Numeric factorisation of ``matrix`` (same sparsity pattern as the analysed one).

        Raises
        ------
        SolverError
            The matrix is singular.
        """
        a = _csc(matrix, self.shape)
        if np.iscomplexobj(a.data) and self.backend != "superlu":
            raise InputError(f"the {self.backend} backend factorises real matrices only ({self.what} is complex)")
        numeric = self._numeric(a)  # a str: a Cholesky backend found the matrix not positive definite
        if isinstance(numeric, str):  # (or QDLDL met a zero pivot)
            why = f"{self.backend}: {self.what} {self.FAILED} ({numeric})"
            logger.info("%s; factorising it with superlu (LU without pivoting) instead", why)
            lu = analyze(a, self.what, backend="superlu", reason=self.reason).factorize(a)
            lu.fallback_reason = why
            return lu
        return Factorization(self, numeric, a.dtype)

    def _fail(self, detail):
        raise SolverError(f"sparse factorisation of {self.what} failed ({detail}): {self.reason}") from None


def _csc(matrix, shape=None):
    a = sp.csc_matrix(matrix)
    if a.shape[0] != a.shape[1]:
        raise InputError(f"expected a square matrix, got shape {a.shape}")
    if shape is not None and a.shape != shape:
        raise InputError(f"matrix of shape {a.shape} for an analysis of shape {shape}")
    a.sum_duplicates()
    a.sort_indices()
    return a


def analyze(matrix, what: str, *, backend: str = "auto", ordering: str = "auto", reason: str = _SINGULAR,
            indefinite: bool = False) -> Analysis:
    """Symbolic analysis of a sparse symmetric matrix's pattern (see the module docstring).

    Parameters
    ----------
    matrix : scipy.sparse matrix, (n, n)
        Real or complex, structurally symmetric; only its pattern (and
        whether it is complex) matters.
    what : str
        What the matrix is, for the error messages (``"K_uu"``, ...).
    backend : {"auto", "cholmod", "pardiso", "cvxopt", "superlu", "qdldl"}, optional
        ``auto``: :func:`default_backend`, i.e. the first installed backend of
        :data:`PREFERENCE` for a real matrix, ``superlu`` for a complex one.
        A backend that is not installed is replaced by ``superlu`` (logged).
    ordering : {"auto", "MMD_AT_PLUS_A", "COLAMD", "NATURAL"}, optional
        Fill-reducing order of the ``superlu`` backend (the Cholesky backends
        use their own: AMD, METIS, CHOLMOD's choice).
    reason : str, optional
        End of the error message when a factorisation fails.
    indefinite : bool, optional
        The real symmetric matrices may be indefinite (e.g. ``K - sigma B``
        of spectrum slicing, :mod:`pipeline.dos`): ``pardiso`` then factorises
        them as real symmetric indefinite (mtype -2: Bunch-Kaufman pivoting
        inside the supernodes, the inertia reported), ``superlu`` and ``qdldl``
        as always (LDL^T without pivoting, the inertia from the pivots), and the
        Cholesky backends, which cannot, are replaced by ``superlu``.

    Returns
    -------
    Analysis

    Raises
    ------
    InputError
        Unknown backend or ordering, a matrix that is not square.
    """
    if ordering not in ORDERINGS:
        raise InputError(f"unknown ordering {ordering!r}; choose one of {', '.join(ORDERINGS)}")
    a = _csc(matrix)
    name = _resolve(backend, np.iscomplexobj(a.data), a.shape[0], indefinite)
    cls = {"superlu": _SuperLU, "cvxopt": _Cvxopt, "pardiso": _Pardiso, "cholmod": _Cholmod, "qdldl": _Qdldl}[name]
    if indefinite and name == "pardiso":
        cls = _PardisoIndefinite
    return cls(a, what, reason, ordering)


def factorize(matrix, what: str, *, backend: str = "auto", ordering: str = "auto", analysis: Analysis | None = None,
              reason: str = _SINGULAR, indefinite: bool = False) -> Factorization:
    """Factorise a sparse symmetric matrix once, for many solves: ``analyze(...).factorize(matrix)``.

    Parameters
    ----------
    matrix : scipy.sparse matrix, (n, n)
        Real or complex; converted to CSC.
    what : str
        What the matrix is, for the error message (``"K_uu"``, ...).
    backend, ordering, reason : str, optional
        As for :func:`analyze`; ignored when ``analysis`` is given.
    indefinite : bool, optional
        As for :func:`analyze`; ignored when ``analysis`` is given.
    analysis : Analysis, optional
        A previous analysis of a matrix with the same sparsity pattern
        (the ``analysis`` of a :class:`Factorization`), to skip the symbolic step.

    Returns
    -------
    Factorization

    Raises
    ------
    InputError
        Unknown backend or ordering.
    SolverError
        The matrix is singular: ``"sparse factorisation of {what} failed (...): {reason}"``.

    Examples
    --------
    >>> import scipy.sparse as sp
    >>> a = sp.csc_matrix([[4.0, 1.0], [1.0, 3.0]])
    >>> lu = factorize(a, "a 2 x 2 example")
    >>> lu.backend in available_backends(), lu.solve([1.0, 2.0]).round(6).tolist()
    (True, [0.090909, 0.636364])
    >>> factorize(2 * a, "its double", analysis=lu.analysis).solve([1.0, 2.0]).round(6).tolist()
    [0.045455, 0.318182]
    """
    if analysis is None:
        analysis = analyze(matrix, what, backend=backend, ordering=ordering, reason=reason, indefinite=indefinite)
    return analysis.factorize(matrix)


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


# ----------------------------------------------------------------------------------------------
# dense products with a tall basis (the Krylov methods' orthogonalisation)
#
# V^T W, V C and W -= V C with V tall (n x m, m up to ~10^3) and W, C narrow are memory-bound: one
# read of V.  numpy's ``@`` on these shapes takes about twice as long as the one dgemm call
# (N = 16384, n = 46834, m = 132, two columns: 12.5 against 6.5 ms, reading V alone 5.3 ms), and
# ``w -= a @ c`` adds a temporary; so the Krylov methods call BLAS directly.  Every operand is
# float64 and Fortran-ordered (a basis stored by rows, ``vt``, is Fortran-ordered as ``vt.T``);
# BLAS would copy a C-ordered operand first.


def tdot(a, w):
    """``a^T w`` in one dgemm call (``a`` tall and Fortran-ordered, ``w`` Fortran-ordered).

    Examples
    --------
    >>> a = np.asfortranarray(np.arange(6.0).reshape(3, 2))
    >>> tdot(a, np.ones((3, 1), order="F")).ravel().tolist()
    [6.0, 9.0]
    """
    return blas.dgemm(1.0, a, w, trans_a=1)


def gemm(a, c, *, trans_a=False, trans_c=False):
    """``a c`` (``a^T``, ``c^T`` with ``trans_a``, ``trans_c``) in one dgemm call, Fortran-ordered result.

    ``gemm(y, v, trans_a=True, trans_c=True)`` is ``(v y)^T`` as a Fortran array, i.e. ``v y`` in C
    order (the layout scipy's sparse products take without a copy).

    Examples
    --------
    >>> a = np.asfortranarray(np.arange(6.0).reshape(3, 2))
    >>> gemm(a, np.ones((2, 1), order="F")).ravel().tolist()
    [1.0, 5.0, 9.0]
    >>> gemm(np.ones((2, 1), order="F"), a, trans_a=True, trans_c=True).T.flags.c_contiguous
    True
    """
    return blas.dgemm(1.0, a, c, trans_a=int(trans_a), trans_b=int(trans_c))


def gemm_sub(w, a, c):
    """``w -= a c`` in place; returns ``w``.

    One dgemm with ``beta = 1`` writing into ``w`` when ``w`` is a Fortran-ordered float64 array;
    otherwise ``a c`` is formed and subtracted (a temporary of ``w``'s size).

    Examples
    --------
    >>> w = np.ones((3, 1), order="F")
    >>> out = gemm_sub(w, np.asfortranarray(np.eye(3)[:, :1]), np.ones((1, 1), order="F"))
    >>> out is w, w.ravel().tolist()
    (True, [0.0, 1.0, 1.0])
    """
    if w.dtype == np.float64 and w.flags.f_contiguous:
        out = blas.dgemm(-1.0, a, c, 1.0, w, overwrite_c=1)
        if out is w:
            return w
    w -= blas.dgemm(1.0, a, c)
    return w


# ----------------------------------------------------------------------------------------------
# superlu


#: Up to this order the elimination tree and its postorder are computed in Python (the algorithms of
#: :mod:`kernels.ordering`, the same result: 0.06 s at n = 11887, nnz = 1.8e5), above by the Numba
#: kernels: a G* or modes command on a packing of up to ~4096 disks does not import Numba.
PYTHON_ORDERING_MAX_N = 16384


def _elimination_tree_python(indptr, indices, n):
    """:func:`kernels.ordering.elimination_tree` (Liu's algorithm with path compression) on Python lists."""
    parent, ancestor = [-1] * n, [-1] * n
    ip, ix = indptr.tolist(), indices.tolist()
    for j in range(n):
        for p in range(ip[j], ip[j + 1]):
            i = ix[p]
            while i != -1 and i < j:
                nxt = ancestor[i]
                ancestor[i] = j
                if nxt == -1:
                    parent[i] = j
                i = nxt
    return np.array(parent, dtype=np.int64)


def _postorder_python(parent):
    """:func:`kernels.ordering.postorder` (depth first, children in index order) on Python lists."""
    n = parent.shape[0]
    par = parent.tolist()
    head, nxt = [-1] * n, [-1] * n
    for j in range(n - 1, -1, -1):
        if par[j] != -1:
            nxt[j], head[par[j]] = head[par[j]], j
    post = []
    for r in range(n):
        if par[r] != -1:
            continue
        stack = [r]
        while stack:
            p = stack[-1]
            c = head[p]
            if c == -1:
                post.append(stack.pop())
            else:
                head[p] = nxt[c]
                stack.append(c)
    return np.array(post, dtype=np.int64)


def _postordered(a, order):
    """``order`` followed by the postorder of the elimination tree of ``a[order][:, order]``."""
    p = a[order][:, order]
    p = (p + p.T).tocsc()  # the pattern of A + A^T (the matrices are structurally symmetric anyway)
    p.sort_indices()
    if p.shape[0] <= PYTHON_ORDERING_MAX_N:
        etree, post = _elimination_tree_python, _postorder_python
    else:
        from kernels.ordering import elimination_tree as etree  # Numba, only here
        from kernels.ordering import postorder as post
    parent = etree(p.indptr.astype(np.int64), p.indices.astype(np.int64), p.shape[0])
    return order[post(parent)]


class _SuperLU(Analysis):
    """SuperLU without pivoting in a postordered minimum-degree order (module docstring)."""

    def __init__(self, a, what, reason, ordering):
        spec = "MMD_AT_PLUS_A" if ordering == "auto" else ordering
        n = a.shape[0]
        if spec == "NATURAL":
            order, label = np.arange(n), "NATURAL"
        else:
            # SuperLU's column order without its factorisation: an ILU that drops every entry
            pattern = a.copy()
            pattern.data = np.ones_like(pattern.data, dtype=float)
            pattern = pattern + sp.eye(n, format="csc") * (2.0 * np.diff(a.indptr).max() + 1.0)
            try:
                ilu = spla.spilu(pattern.tocsc(), drop_tol=1e300, fill_factor=1.0, permc_spec=spec,
                                 **_SUPERLU_OPTIONS)
            except RuntimeError as exc:  # pragma: no cover - a diagonally dominant pattern matrix
                self._fail(exc)
            order, label = _postordered(a, np.argsort(ilu.perm_c)), spec + "+postorder"
        super().__init__("superlu", label, a.shape, what, reason)
        self.order = order
        self.inverse = np.argsort(order)

    def _numeric(self, a):
        p = a[self.order][:, self.order].tocsc()
        try:
            return _SuperLUFactor(spla.splu(p, permc_spec="NATURAL", **_SUPERLU_OPTIONS), p)
        except RuntimeError as exc:
            self._fail(f"sparse LU: {exc}")

    def solve(self, f, b):
        return f.lu.solve(np.ascontiguousarray(b[self.order]))[self.inverse]


class _SuperLUFactor:
    """A SuperLU factor and the row scale of the factorised (ordered) matrix, for :meth:`Factorization.inertia`."""

    def __init__(self, lu, p):
        self.lu = lu
        self.p = p  # the ordered matrix, for the row scale of inertia (computed only there)

    def __getattr__(self, name):  # L, U, perm_r, perm_c, solve, ... of the SuperLU object
        return getattr(self.__dict__["lu"], name)

    def inertia_of(self, rtol, what):
        lu = self.lu
        if not np.array_equal(lu.perm_r, lu.perm_c):
            swapped = int(np.count_nonzero(lu.perm_r != lu.perm_c))
            raise SolverError(f"inertia of {what}: SuperLU swapped {swapped} rows (an exactly zero pivot): "
                              "the matrix is singular or its elimination without pivoting broke down")
        d = lu.U.diagonal()
        if rtol:
            scale = np.empty_like(d)
            # largest |entry| per column of the symmetric p = its row scale; Pr p Pc = L U, so
            # U[perm_c[i], perm_c[i]] is the pivot of p's row i
            scale[lu.perm_c] = np.asarray(abs(self.p).max(axis=0).toarray()).ravel()
            zero = np.abs(d) <= rtol * scale
        else:
            zero = d == 0
        neg = int(np.count_nonzero((d < 0) & ~zero))
        n_zero = int(np.count_nonzero(zero))
        return neg, n_zero, int(d.size) - neg - n_zero


# ----------------------------------------------------------------------------------------------
# cvxopt (CHOLMOD in the cvxopt wheel)


class _Cvxopt(Analysis):
    """CHOLMOD supernodal Cholesky of the cvxopt wheel, AMD order once per pattern."""

    def __init__(self, a, what, reason, ordering):
        super().__init__("cvxopt", "AMD", a.shape, what, reason)
        self.cvxopt = importlib.import_module("cvxopt")
        self.cholmod = _module("cvxopt")
        self.amd = importlib.import_module("cvxopt.amd")
        self.perm = self.amd.order(self._lower(a))

    def _lower(self, a):
        cv = self.cvxopt
        low = sp.tril(a, format="csc")
        low.sort_indices()
        cols = np.repeat(np.arange(low.shape[0], dtype=np.int64), np.diff(low.indptr))
        return cv.spmatrix(cv.matrix(np.ascontiguousarray(low.data, dtype=float)),
                           cv.matrix(low.indices.astype(np.int64)), cv.matrix(cols), low.shape)

    def _numeric(self, a):
        s = self._lower(a)
        f = self.cholmod.symbolic(s, p=self.perm, uplo="L")  # one symbolic object per live factor
        try:
            self.cholmod.numeric(s, f)
        except ArithmeticError as exc:
            return str(exc) or "non-positive pivot"
        return f

    def solve(self, f, b):
        x = self.cvxopt.matrix(np.asfortranarray(b, dtype=float))
        self.cholmod.solve(f, x)
        return np.asarray(x).reshape(b.shape)


# ----------------------------------------------------------------------------------------------
# pardiso (MKL PARDISO, loaded by pypardiso)


class _MklPardiso:
    """MKL's ``pardiso`` C function, from the ``mkl_rt`` that pypardiso finds (its public ``libmkl``)."""

    def __init__(self, pypardiso):
        lib = pypardiso.PyPardisoSolver().libmkl
        fn = lib.pardiso
        i32 = ctypes.POINTER(ctypes.c_int32)
        fn.argtypes = [ctypes.POINTER(ctypes.c_int64), i32, i32, i32, i32, i32, ctypes.c_void_p, i32, i32, i32,
                       i32, i32, i32, ctypes.c_void_p, ctypes.c_void_p, i32]
        fn.restype = None
        self.pardiso = fn


class _Pardiso(Analysis):
    """MKL PARDISO, real symmetric positive definite (mtype 2), METIS order; one analysis, many factors."""

    MTYPE = 2

    MAX_FACTORS = 64  # PARDISO's maxfct: numeric factors that share the analysis
    _ERRORS = {-4: "zero pivot", -2: "not enough memory", -3: "reordering problem"}

    def __init__(self, a, what, reason, ordering):
        super().__init__("pardiso", "METIS", a.shape, what, reason)
        self.lib = _module("pardiso")
        up = sp.triu(a, format="csr")
        up.sort_indices()
        self.ia = (up.indptr + 1).astype(np.int32)
        self.ja = (up.indices + 1).astype(np.int32)
        # the analysed pattern, and where each entry of its upper triangle (CSR) sits in a CSC matrix's data
        self.indptr, self.indices = a.indptr.copy(), a.indices.copy()
        where = sp.csc_matrix((np.arange(1, a.nnz + 1, dtype=float), a.indices, a.indptr), shape=a.shape)
        where = sp.triu(where, format="csr")
        where.sort_indices()
        self.upper = where.data.astype(np.int64) - 1
        self.next = None  # the analysis that takes the factors beyond MAX_FACTORS
        self.pt = np.zeros(64, np.int64)
        self.iparm = np.zeros(64, np.int32)
        self.iparm[0] = 1  # iparm given
        self.iparm[1] = 2  # METIS nested dissection
        self.iparm[9] = 8  # pivot perturbation 1e-8 (not used by a positive definite matrix)
        self.iparm[17] = -1  # report nnz(L)
        if self.MTYPE == -2:
            self.iparm[20] = 1  # symmetric indefinite: 1x1 and 2x2 Bunch-Kaufman pivots
        self.perm = np.zeros(a.shape[0], np.int32)
        self.used = 0  # numeric factors made (PARDISO's mnum of the next one)
        self._call(11, 1, up.data, np.zeros((a.shape[0], 1), order="F"))

    def _call(self, phase, mnum, data, b):
        i32 = ctypes.POINTER(ctypes.c_int32)
        x = np.zeros_like(b)
        err = ctypes.c_int32(0)
        ref = ctypes.byref

        def c(v):
            return ref(ctypes.c_int32(v))

        self.lib.pardiso(self.pt.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)), c(self.MAX_FACTORS), c(mnum),
                         c(self.MTYPE), c(phase), c(self.shape[0]), data.ctypes.data, self.ia.ctypes.data_as(i32),
                         self.ja.ctypes.data_as(i32), self.perm.ctypes.data_as(i32), c(b.shape[1]),
                         self.iparm.ctypes.data_as(i32), c(0), b.ctypes.data, x.ctypes.data, ref(err))
        if err.value == -4 and phase == 22:
            return "PARDISO error -4, zero or negative pivot"
        if err.value:
            self._fail(f"PARDISO error {err.value}: {self._ERRORS.get(err.value, 'see the MKL documentation')}")
        return x

    def _upper_data(self, a):
        """The upper triangle of ``a`` (CSC, sorted) in the analysed CSR pattern, entries outside it refused."""
        if np.array_equal(a.indptr, self.indptr) and np.array_equal(a.indices, self.indices):
            return np.ascontiguousarray(a.data[self.upper], dtype=float)
        n = self.shape[0]  # a sub-pattern (e.g. an entry that cancelled exactly and was dropped): scatter
        ref = np.repeat(np.arange(n, dtype=np.int64), np.diff(self.indptr)) * n + self.indices
        lin = np.repeat(np.arange(n, dtype=np.int64), np.diff(a.indptr)) * n + a.indices
        pos = np.minimum(np.searchsorted(ref, lin), ref.size - 1)
        if not np.array_equal(ref[pos], lin):
            raise InputError(f"{self.what}: the matrix has entries outside the analysed sparsity pattern")
        full = np.zeros(ref.size)
        full[pos] = a.data
        return np.ascontiguousarray(full[self.upper])

    def _numeric(self, a):
        if self.used >= self.MAX_FACTORS:  # PARDISO's maxfct reached: the next analysis takes the next factors
            if self.next is None:
                self.next = type(self)(a, self.what, self.reason, "auto")
            return self.next._numeric(a)
        data = self._upper_data(a)
        self.used += 1
        failed = self._call(22, self.used, data, np.zeros((a.shape[0], 1), order="F"))
        if isinstance(failed, str):
            return failed
        factor = _PardisoFactor(self, self.used, data)
        if self.MTYPE == -2:  # inertia and perturbed pivots of this numeric factorisation
            factor.inertia = (int(self.iparm[22]), int(self.shape[0] - self.iparm[21] - self.iparm[22]),
                              int(self.iparm[21]))
            factor.perturbed = int(self.iparm[13])
        return factor

    def solve(self, factor, b):
        return np.ascontiguousarray(factor.owner._call(33, factor.mnum, factor.data, np.asfortranarray(b, dtype=float)))

    def __del__(self):
        with contextlib.suppress(Exception):  # at interpreter shutdown there is nothing left to free
            if self.pt.any():
                self._call(-1, 1, np.zeros(1), np.zeros((self.shape[0], 1), order="F"))


class _PardisoIndefinite(_Pardiso):
    """MKL PARDISO, real symmetric indefinite (mtype -2, Bunch-Kaufman), METIS order; reports the inertia."""

    MTYPE = -2


class _PardisoFactor:
    """Numeric factor ``mnum`` of a PARDISO analysis; its memory is released with it (phase 0)."""

    inertia = None  # (negative, zero, positive) of an indefinite (mtype -2) factorisation
    perturbed = 0

    def __init__(self, owner, mnum, data):
        self.owner, self.mnum, self.data = owner, mnum, data

    def inertia_of(self, rtol, what):
        if self.perturbed:
            raise SolverError(f"inertia of {what}: PARDISO perturbed {self.perturbed} pivots (the factor is of a "
                              "perturbed matrix): the matrix is singular or nearly so")
        return self.inertia

    def __del__(self):
        with contextlib.suppress(Exception):  # interpreter shutdown: nothing left to free
            self.owner._call(0, self.mnum, self.data, np.zeros((self.owner.shape[0], 1), order="F"))


# ----------------------------------------------------------------------------------------------
# cholmod (scikit-sparse, optional: needs libsuitesparse-dev)


class _Cholmod(Analysis):
    """CHOLMOD through scikit-sparse: its analysis (ordering and supernodes) once, a copy per factor."""

    def __init__(self, a, what, reason, ordering):
        self.mod = _module("cholmod")
        self.symbolic = self.mod.analyze(a, mode="supernodal")
        super().__init__("cholmod", "CHOLMOD", a.shape, what, reason)

    def _numeric(self, a):
        f = self.symbolic.copy()
        try:
            f.cholesky_inplace(a)
        except self.mod.CholmodNotPositiveDefiniteError as exc:
            return str(exc)
        return f

    def solve(self, f, b):
        return np.asarray(f.solve_A(b)).reshape(b.shape)


# ----------------------------------------------------------------------------------------------
# qdldl (QDLDL of the OSQP project: LDL^T without pivoting, AMD order)


class _Qdldl(Analysis):
    """QDLDL's LDL^T without pivoting in its AMD order, one ``qdldl.Solver`` per numeric factor.

    The wrapper computes the AMD order, the elimination tree and the numeric
    factor in one call, and offers no way to reuse the first two safely:
    ``Solver.update`` ignores QDLDL's status (a zero pivot goes unreported)
    and takes the new values in the order of the old pattern without checking
    it (another pattern gives NaN or a wrong factor, silently).  So every
    factor is a new ``Solver``; the AMD order is O(nnz), a small part of it.
    """

    FAILED = "cannot be factorised by LDL^T without pivoting (singular, or the elimination broke down or grew)"
    #: largest normwise backward error of the probe solve that a factor must pass
    BACKWARD_TOL = 1e-8

    def __init__(self, a, what, reason, ordering):
        super().__init__("qdldl", "AMD", a.shape, what, reason)
        self.qdldl = _module("qdldl")
        # the probe right-hand side of every factor of this pattern (fixed: the same matrix, the same verdict)
        self.probe = np.random.default_rng(0).standard_normal(a.shape[0])

    def _numeric(self, a):
        up = sp.triu(a, format="csc")
        up.sort_indices()
        # QDLDL's elimination tree needs every diagonal entry stored (the last of its upper-triangular column):
        # a structurally zero diagonal entry is refused there as "not upper triangular"; here a zero pivot
        last = np.maximum(up.indptr[1:] - 1, 0)
        if not np.all((np.diff(up.indptr) > 0) & (up.indices[last] == np.arange(a.shape[0]))):
            return "a diagonal entry is structurally zero"
        try:
            solver = self.qdldl.Solver(up, upper=True)
        except (RuntimeError, ValueError) as exc:  # "not quasi-definite": QDLDL met an exactly zero pivot
            return str(exc)
        # QDLDL reports exactly zero pivots only: a tiny one gives an overflowed (inf) or grown factor without a
        # word.  One probe solve measures the normwise backward error ||r - A x|| / (||A|| ||x|| + ||r||) (inf
        # norms), ~1e-16 for a stable elimination however ill-conditioned A is; ~2% of a factorisation's cost.
        x = solver.solve(self.probe)
        norm_a = float(abs(a).sum(axis=0).max())
        err = float(np.abs(self.probe - a @ x).max() / (norm_a * np.abs(x).max() + np.abs(self.probe).max()))
        if not err <= self.BACKWARD_TOL:  # also NaN: a non-finite factor
            return f"backward error {err:.1e} of a probe solve"
        return _QdldlFactor(solver, a)

    def solve(self, f, b):
        # the wrapper solves one right-hand side per call (qdldl-python issue 11, open since 2020)
        out = np.empty(b.shape, dtype=float)
        for j in range(b.shape[1]):
            out[:, j] = f.solver.solve(np.ascontiguousarray(b[:, j]))
        return out


class _QdldlFactor:
    """A ``qdldl.Solver`` and the factorised matrix (for the row scale of :meth:`Factorization.inertia`)."""

    def __init__(self, solver, a):
        self.solver = solver
        self.a = a
        self._pivots = None
        self._perm = None

    def pivots(self):
        """D of ``P^T A P = L D L^T``, in factor order (copied out of the wrapper once, with L)."""
        if self._pivots is None:
            _, d, p = self.solver.factors()  # A = P (I + L) D (I + L)^T P^T with P[p[k], k] = 1
            self._pivots, self._perm = np.asarray(d, dtype=float), np.asarray(p, dtype=np.int64)
        return self._pivots

    def inertia_of(self, rtol, what):
        d = self.pivots()
        if not np.all(np.isfinite(d)):
            raise SolverError(f"inertia of {what}: QDLDL produced non-finite pivots (the elimination without "
                              "pivoting overflowed: the matrix is singular or nearly so)")
        if rtol:
            # pivot k eliminates row perm[k] of A; its scale is the largest |entry| of that row (A symmetric)
            scale = np.asarray(abs(self.a).max(axis=0).toarray()).ravel()[self._perm]
            zero = np.abs(d) <= rtol * scale
        else:
            zero = d == 0
        neg = int(np.count_nonzero((d < 0) & ~zero))
        n_zero = int(np.count_nonzero(zero))
        return neg, n_zero, int(d.size) - neg - n_zero
