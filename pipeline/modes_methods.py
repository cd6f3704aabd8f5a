"""Eigensolvers of the condensed pencil ``K_kk v = s S v`` (paper eqn:geneigprob) behind one signature.

Every method is called as::

    method(system, k, *, tol, maxiter=None, seed=0, **options) -> EigenResult

with ``system`` a :class:`pipeline.matrices.LinearSystem`, ``k`` the number
of slowest modes (``None``: all ``2N' - 1``, ``dense`` only) and ``tol`` the
relative eigen-residual the caller will accept.  The pairs are returned in
the condensed layout (displacements of particles 1..N'-1, gamma), rates
ascending; :func:`pipeline.modes.relaxational_modes` validates the
arguments, normalises the vectors, checks every pair on the bordered sparse
matrices and computes the per-mode quantities.  :data:`METHODS` maps the
method names to their specs (the function, its default tolerance, options and
memory estimate); :data:`AUTO` is the method taken when none is named
(:func:`default_eigensolver`).  The methods are described in the module
docstring of :mod:`pipeline.modes`.

``dense``
    :func:`dense`: ``scipy.linalg.eigh(K_kk, S)``, all modes (the caller
    checks the size, :func:`pipeline.modes.check_dense_size`).
``shift-invert``
    :func:`shift_invert`: ARPACK Lanczos around sigma = 0.
``lobpcg``
    :func:`lobpcg`: scipy's LOBPCG with a pyamg preconditioner and a
    block-inverse-iteration polish.
``block-krylov``
    :func:`block_krylov`: block shift-invert Lanczos with partial
    S-reorthogonalisation against the whole basis, multi-right-hand-side solves, BLAS-3.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
import warnings

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pipeline import names
from pipeline.errors import ConvergenceError, InputError, SolverError
from pipeline.linalg import BorderedSolve, backend_names, gemm, gemm_sub, tdot
from pipeline.matrices import LinearSystem, condensed_damping_operator
from pipeline.memory_model import (
    DENSE_COPIES,
    condensed_unknowns,
    dense_bytes,
    matrix_bytes,
    sparse_factor_bytes,
    unknowns,
)
from pipeline.modes_windows import windows, windows_memory
from pipeline.pencil import ShiftedPencil
from pipeline.registry import AutoRule, MethodSpec, check_registry

logger = logging.getLogger(__name__)

__all__ = ["EigenResult", "METHODS", "AUTO", "default_eigensolver", "dense", "shift_invert", "lobpcg", "block_krylov",
           "ReorthState", "reorth_step", "next_check", "inertia_certificate", "CERTIFY_MARGIN", "CERTIFY_CLUSTER"]

#: Largest relative margin above the k-th rate of the shift whose inertia count certifies block-krylov's
#: pairs (:func:`inertia_certificate`; the shift is the geometric mean of ``s_k`` and the next Ritz rate
#: where that is nearer).
CERTIFY_MARGIN = 1e-2
#: Smallest relative margin of that shift: far above the error of a converged rate (quadratic in its
#: residual) and the rounding of the count, below which rates next to ``s_k`` are taken as one cluster.
CERTIFY_CLUSTER = 1e-6


@dataclasses.dataclass(frozen=True)
class EigenResult:
    """Eigenpairs of the condensed pencil from one method.

    Attributes
    ----------
    method : str
        Name of the method (a key of :data:`METHODS`).
    eigenrate : (m,) float64
        Rates ``s_n``, ascending.
    vectors : (2N'-1, m) float64
        Eigenvectors in the condensed layout (not yet normalised: dense
        eigenvectors are S-normalised, iterative ones to rounding or not).
    iterations : int
        Solver iterations (0 for dense, ARPACK operator applications,
        LOBPCG iterations summed over rounds).
    info : dict
        Method details (``driver``, ``ncv``, ``block``, ``rounds``, ...).
    """

    method: str
    eigenrate: np.ndarray
    vectors: np.ndarray
    iterations: int
    info: dict = dataclasses.field(default_factory=dict)


# ---------------------------------------------------------------------------------------------
# dense


def dense(system: LinearSystem, k: int | None = None, *, tol: float = 1e-8, maxiter=None, seed: int = 0,
          driver: str = "gvd") -> EigenResult:
    """All ``2N' - 1`` modes by dense ``scipy.linalg.eigh(K_kk, S)``, the k slowest if ``k`` is given.

    Parameters
    ----------
    system : LinearSystem
    k : int, optional
        Keep the k slowest modes of the full decomposition.
    tol, maxiter, seed :
        Unused (the dense solve is backward stable); part of the common signature.
    driver : str
        LAPACK driver (``gvd``; ``gv``/``gvx`` are much slower).

    Returns
    -------
    EigenResult
        S-normalised eigenvectors.

    Raises
    ------
    SolverError
        S is not positive definite.
    """
    kk = system.condensed_stiffness().toarray()
    s = system.rotation_condensation().dense()
    try:
        w, v = scipy.linalg.eigh(kk, s, driver=driver, overwrite_a=True, overwrite_b=True, check_finite=False)
    except np.linalg.LinAlgError as exc:
        raise SolverError(
            f"dense generalized eigh failed ({exc}): the condensed damping S is not positive definite "
            f"(floppy contact network or an unjammed packing)"
        ) from None
    if k is not None:
        w, v = w[:k], v[:, :k]
    backend = backend_names([system.factors.get("B_phi_phi")])
    return EigenResult("dense", w, v, 0, {"driver": driver, "backend": backend})


# ---------------------------------------------------------------------------------------------
# shift-invert


class _BorderedStiffnessSolve:
    """x = K_kk^-1 b with one sparse factorisation of the grounded block K_uu and the strain as a dense border."""

    def __init__(self, system: LinearSystem):
        nd = system.n_displacement
        self.lu = system.factorization("K_uu")  # shared with the quasistatic limit
        self.border = BorderedSolve(self.lu, system.stiffness_strain[:nd], system.stiffness_corner)
        if not np.isfinite(self.border.schur) or self.border.schur == 0:
            raise SolverError("the strain Schur complement of K is singular (G0 = 0)")
        self.n = nd + 1

    def __call__(self, b):
        b = np.asarray(b, dtype=float)
        vec = b.ndim == 1
        b2 = b.reshape(self.n, -1)
        x = np.empty_like(b2)
        x[:-1], x[-1] = self.border.solve(b2)
        return x.ravel() if vec else x


def shift_invert(system: LinearSystem, k: int, *, tol: float = 1e-8, maxiter=None, seed: int = 0,
                 ncv: int | None = None) -> EigenResult:
    """The k rates of smallest ``|s|`` by ARPACK Lanczos in shift-invert mode around 0.

    ``S v = mu K v`` with ``mu = 1/s``, largest mu: ``K_kk^-1`` from one
    sparse factorisation of ``K_uu`` with the strain as a dense border, S matrix-free.

    Parameters
    ----------
    system : LinearSystem
    k : int
        Number of modes, ``k < 2N' - 2``.
    tol : float
        Target relative eigen-residual; ARPACK runs at ``tol / 100``.
    maxiter : int, optional
        ARPACK restarts (default ``max(300, 10 n / ncv)``).
    seed : int
        Seed of the start vector.
    ncv : int, optional
        ARPACK basis size (default ``max(2k+1, k+32)``).

    Returns
    -------
    EigenResult

    Raises
    ------
    SolverError
        K (or its strain Schur complement) is singular.
    ConvergenceError
        ARPACK did not converge.
    """
    n = system.n_condensed
    kinv = _BorderedStiffnessSolve(system)
    s_op = condensed_damping_operator(system)
    counter = [0]

    def op(x):
        counter[0] += 1
        return kinv(x)

    kk = system.condensed_stiffness()
    opinv = spla.LinearOperator((n, n), matvec=op, dtype=float)
    rng = np.random.default_rng(seed)
    v0 = rng.standard_normal(n)
    if ncv is None:
        ncv = min(n - 1, max(2 * k + 1, k + 32))
    maxiter = maxiter if maxiter is not None else max(300, 10 * n // max(ncv, 1))
    try:
        w, v = spla.eigsh(kk, k=k, M=s_op, sigma=0.0, which="LM", OPinv=opinv, v0=v0, ncv=ncv,
                          tol=tol * 1e-2, maxiter=maxiter)
    except spla.ArpackNoConvergence as exc:
        raise ConvergenceError(
            f"shift-invert Lanczos (ARPACK) did not converge: {len(exc.eigenvalues)} of {k} eigenrates "
            f"after {counter[0]} operator applications; raise maxiter or use method='dense'"
        ) from None
    order = np.argsort(w)
    return EigenResult("shift-invert", w[order], v[:, order], counter[0],
                       {"ncv": int(ncv), "backend": backend_names([kinv.lu, system.factors.get("B_phi_phi")])})


# ---------------------------------------------------------------------------------------------
# lobpcg


def _lobpcg_preconditioner(system: LinearSystem, shift: float, scale: np.ndarray):
    """Preconditioner of the Jacobi-scaled pencil: T ~ (D K_kk D)^-1, D = diag(scale)."""
    import pyamg  # 0.4-1 s to import: only when a pyamg method runs

    nd = system.n_displacement
    n = nd + 1

    mat = system.stiffness[:nd, :nd]
    if shift:
        mat = mat + shift * system.damping[:nd, :nd]
    d = sp.diags(scale[:nd])
    mat = (d @ mat @ d).tocsr()
    # the d rigid translations (displacements stored particle by particle, d per particle)
    dim = system.dim.d
    cand = np.zeros((nd, dim))
    for axis in range(dim):
        cand[axis::dim, axis] = 1.0 / scale[axis:nd:dim]
    ml = pyamg.smoothed_aggregation_solver(mat, B=cand, symmetry="hermitian", max_coarse=500)
    prec = ml.aspreconditioner(cycle="V")
    cdiag = (system.stiffness_corner + shift * system.damping_corner) * scale[-1] ** 2

    def apply(x):
        x = np.asarray(x).reshape(n, -1)
        y = np.empty_like(x)
        for c in range(x.shape[1]):
            y[:-1, c] = prec @ np.ascontiguousarray(x[:-1, c])
        y[-1] = x[-1] / cdiag
        return y

    return spla.LinearOperator((n, n), matvec=apply, matmat=apply, dtype=float), len(ml.levels)


def lobpcg(system: LinearSystem, k: int, *, tol: float = 1e-8, maxiter=None, seed: int = 0, shift: float = 0.0,
           guard: int | None = None, rounds: int = 6) -> EigenResult:
    """The k smallest rates by LOBPCG on the Jacobi-scaled pencil (see :mod:`pipeline.modes`).

    Parameters
    ----------
    system : LinearSystem
    k : int
        Number of modes.
    tol : float
        Target relative eigen-residual (rounds stop at ``tol / 2``).
    maxiter : int, optional
        LOBPCG iterations per round (default 500).
    seed : int
        Seed of the random starting block.
    shift : float
        Preconditioner matrix ``K_uu + shift B_uu`` (use > 0 if K is indefinite).
    guard : int, optional
        Extra block vectors (default ``max(4, min(k, 20))``).
    rounds : int
        Warm restarts at most.

    Returns
    -------
    EigenResult
        ``info``: block size, AMG levels, per-round history, polish sweeps.

    Raises
    ------
    InputError
        The block is too large for the packing (fewer than 5 condensed DOFs per vector).
    """
    n = system.n_condensed
    if guard is None:
        guard = max(4, min(k, 20))
    m = k + guard
    if 5 * m > n:
        raise InputError(
            f"lobpcg with a block of {m} vectors needs at least {5 * m} condensed DOFs, the packing has "
            f"{n}: use method='dense' for this size"
        )
    kk0 = system.condensed_stiffness()
    s_op0 = condensed_damping_operator(system)
    # Jacobi scaling by diag(B_kk): the strain DOF has B ~ N, the displacements O(1)
    bb = system.bordered_damping()
    keep = system.condensed_index
    scale = 1.0 / np.sqrt(bb.diagonal()[keep])
    dmat = sp.diags(scale)
    kk = (dmat @ kk0 @ dmat).tocsr()

    def s_mv(x):
        x = np.asarray(x)
        shape = x.shape
        x2 = x.reshape(n, -1)
        return (scale[:, None] * np.asarray(s_op0.matmat(scale[:, None] * x2))).reshape(shape)

    s_op = spla.LinearOperator((n, n), matvec=s_mv, matmat=s_mv, dtype=float)
    prec, levels = _lobpcg_preconditioner(system, shift, scale)
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, m))
    maxiter = 500 if maxiter is None else int(maxiter)
    total = 0
    abs_tol = tol  # first round: residual of S-normalised vectors, scale O(1)
    history = []
    w = v = None
    for rnd in range(rounds):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            w, v, lam_hist = spla.lobpcg(kk, x, B=s_op, M=prec, tol=abs_tol, maxiter=maxiter,
                                         largest=False, retLambdaHistory=True)
        its = len(lam_hist) - 1
        total += its
        order = np.argsort(w)
        w, v = w[order], v[:, order]
        rel = _condensed_residual(kk, s_op, w, v)
        history.append({"round": rnd, "iterations": its, "abs_tol": abs_tol,
                        "worst_rel_residual_k": float(np.max(rel[:k])),
                        "warnings": [str(c.message).splitlines()[0][:120] for c in caught][:2]})
        logger.debug("lobpcg round %d: %d iterations, worst relative residual %.2e", rnd, its, rel[:k].max())
        if np.all(rel[:k] <= 0.5 * tol):
            break
        if rnd and history[-1]["worst_rel_residual_k"] > 0.5 * history[-2]["worst_rel_residual_k"]:
            break  # stagnation (scipy's Gram matrices at their roundoff floor): polish below
        x = v
        smallest = float(np.min(np.abs(w[:k]))) if np.all(np.isfinite(w)) else 1.0
        abs_tol = max(min(abs_tol, 0.3 * tol * max(smallest, 1e-300)), 1e-15 * max(smallest, 1e-300))
    v = scale[:, None] * v
    polish = 0
    rel = _condensed_residual(kk0, s_op0, w, v)
    if not np.all(rel[:k] <= 0.2 * tol):
        # LOBPCG stalls at the roundoff floor of its own Gram matrices for rates << 1: finish with
        # block inverse iteration + Rayleigh-Ritz on [V, K^-1 S V] (one sparse factorisation of K)
        kinv = _BorderedStiffnessSolve(system)
        while polish < 10 and not np.all(rel[:k] <= 0.2 * tol):
            sv = np.asarray(s_op0.matmat(v))
            w, v = _rayleigh_ritz(kk0, s_op0, np.hstack([v, kinv(sv)]), m)
            rel = _condensed_residual(kk0, s_op0, w, v)
            polish += 1
    return EigenResult("lobpcg", w[:k], v[:, :k], total, {
        "block": m, "amg_levels": levels, "rounds": history, "shift": shift, "preconditioner": "amg",
        "polish_sweeps": polish,
        "backend": backend_names([system.factors.get("K_uu") if polish else None, system.factors.get("B_phi_phi")])})


def _rayleigh_ritz(kk, s_op, basis, m):
    """The m smallest Ritz pairs of (K, S) on span(basis), S-orthonormal."""
    q, _ = np.linalg.qr(basis)
    sq = np.asarray(s_op.matmat(q))
    ks = q.T @ np.asarray(kk @ q)
    ss = q.T @ sq
    ks = 0.5 * (ks + ks.T)
    ss = 0.5 * (ss + ss.T)
    w, y = scipy.linalg.eigh(ks, ss, subset_by_index=[0, m - 1])
    return w, q @ y


def _condensed_residual(kk, s_op, w, v):
    """:func:`_pencil_residual` of the pairs ``(w, v)``, S applied by the operator ``s_op``."""
    return _pencil_residual(kk, v, w, np.asarray(s_op.matmat(v)))



# ---------------------------------------------------------------------------------------------
# block-krylov


class _SOrthonormalBasis:
    """Growing S-orthonormal basis ``V`` with ``S V`` stored beside it (Fortran order: column blocks contiguous)."""

    def __init__(self, n, capacity):
        self.n = n
        self.v = np.empty((n, capacity), order="F")
        self.sv = np.empty((n, capacity), order="F")
        self.m = 0

    def append(self, v, sv):
        c = v.shape[1]
        if self.m + c > self.v.shape[1]:
            cap = min(self.n, max(2 * self.v.shape[1], self.m + c))
            for name in ("v", "sv"):
                new = np.empty((self.n, cap), order="F")
                new[:, :self.m] = getattr(self, name)[:, :self.m]
                setattr(self, name, new)
        self.v[:, self.m:self.m + c] = v
        self.sv[:, self.m:self.m + c] = sv
        self.m += c


def _project_out(basis, w, lo, hi):
    """One classical Gram-Schmidt pass in the S inner product: ``w -= V C``, ``C = (S V)^T w`` over columns lo:hi."""
    c = tdot(basis.sv[:, lo:hi], w)
    gemm_sub(w, basis.v[:, lo:hi], c)
    return c


def _sym(a):
    return 0.5 * (a + a.T)


def _cholqr_step(w, sw, ell):
    """``q = w L^-T``, ``S q = S w L^-T`` and ``R = L^T`` for the Cholesky factor L of ``w^T S w``."""
    inv = scipy.linalg.solve_triangular(ell, np.eye(ell.shape[0]), lower=True, check_finite=False).T
    return gemm(w, inv), gemm(sw, inv), ell.T.copy()  # Fortran: appended to the basis


def _s_orthonormalise(w, sw, rank, rng, basis):
    """S-orthonormal ``Q`` (and ``S Q``) with ``w = Q R`` for a block already S-orthogonal to the basis.

    An eigen-decomposition of the S-Gram matrix keeps the ``rank`` leading directions (fewer columns
    than ``w`` only where the basis is about to span the whole space), followed by one Cholesky-QR
    pass (CholQR2).  A direction at the roundoff floor of the Gram matrix (an exactly invariant
    subspace, e.g. ``S = tau0 K`` at beta = 0) is replaced by a random one S-orthogonalised
    against the basis, with a zero row in R.  Returns ``q, sq, r, kappa`` (kappa: condition number
    of the kept part of ``w``), or raises :class:`SolverError` if S is not positive definite.
    """
    gram = tdot(w, sw)
    gram = 0.5 * (gram + gram.T)
    if rank == w.shape[1]:  # fast path: Cholesky QR twice (CholQR2) of a well-conditioned block
        try:
            ell = np.linalg.cholesky(gram)
            d = np.diag(ell)
            if d.min() > 1e-3 * d.max():
                q, sq, r = _cholqr_step(w, sw, ell)
                ell2 = np.linalg.cholesky(_sym(tdot(q, sq)))
                q, sq, r2 = _cholqr_step(q, sq, ell2)
                return q, sq, r2 @ r, float(d.max() / d.min()), 0
        except np.linalg.LinAlgError:
            pass
    lam, vec = np.linalg.eigh(gram)
    lam, vec = lam[::-1][:rank], vec[:, ::-1][:, :rank]
    top = lam[0] if lam.size else 0.0
    if not np.isfinite(top) or (top <= 0 and np.any(np.diag(gram) != 0)):
        raise SolverError("block-krylov: the S-Gram matrix of a Krylov block is not positive: the condensed damping "
                          "S is not positive definite (floppy contact network or an unjammed packing)")
    floor = max(top, 0.0) * 1e-24
    good = lam > floor
    r = np.zeros((rank, w.shape[1]))
    q = np.empty((w.shape[0], rank))
    sq = np.empty_like(q)
    inv = 1.0 / np.sqrt(lam[good])
    q[:, good] = w @ (vec[:, good] * inv)
    sq[:, good] = sw @ (vec[:, good] * inv)
    r[good] = np.sqrt(lam[good])[:, None] * vec[:, good].T
    bad = np.flatnonzero(~good)
    if bad.size:  # deflation: random directions, S-orthogonal to the basis and to the kept ones
        x = rng.standard_normal((w.shape[0], bad.size))
        for _ in range(2):
            _project_out(basis, x, 0, basis.m)
            x -= q[:, good] @ (sq[:, good].T @ x)
        q[:, bad] = x
        sq[:, bad] = basis.apply_s(x)
        # Cholesky-QR of the random part (its R does not enter the Krylov relation)
        g = q[:, bad].T @ sq[:, bad]
        ell = np.linalg.cholesky(0.5 * (g + g.T))
        q[:, bad] = scipy.linalg.solve_triangular(ell, q[:, bad].T, lower=True).T
        sq[:, bad] = scipy.linalg.solve_triangular(ell, sq[:, bad].T, lower=True).T
    # second pass: Cholesky QR of the (nearly S-orthonormal) q
    g = q.T @ sq
    try:
        ell = np.linalg.cholesky(0.5 * (g + g.T))
    except np.linalg.LinAlgError:
        raise SolverError("block-krylov: Cholesky-QR of a Krylov block failed: S is not positive definite "
                          "(floppy contact network or an unjammed packing)") from None
    q = scipy.linalg.solve_triangular(ell, q.T, lower=True, check_finite=False).T
    sq = scipy.linalg.solve_triangular(ell, sq.T, lower=True, check_finite=False).T
    r = ell.T @ r
    kept = lam[good]
    kappa = float(np.sqrt(kept[0] / kept[-1])) if kept.size else 1.0
    return q, sq, r, kappa, int(bad.size)


def _wanted_ritz(h, k):
    """The k Ritz pairs of the symmetric ``h`` of largest ``|mu|``, ``|mu|`` descending."""
    m = h.shape[0]
    kk = min(k, m)
    if kk < m:
        mu, y = scipy.linalg.eigh(h, subset_by_index=[m - kk, m - 1], check_finite=False)
        # no eigenvalue below -mu_k (an unstable packing): H + |mu_k| I positive definite
        try:
            np.linalg.cholesky(h + (abs(mu[0]) * (1 + 1e-12)) * np.eye(m))
        except np.linalg.LinAlgError:
            mu, y = scipy.linalg.eigh(h, check_finite=False)
    else:
        mu, y = scipy.linalg.eigh(h, check_finite=False)
    order = np.argsort(-np.abs(mu))[:kk]
    y = y[:, order]
    # the components of converged vectors along the newest blocks decay to subnormal numbers, which make
    # every product with them ~15x slower (BLAS at N = 16384): below 1e-200 of a unit vector they are nothing
    y[np.abs(y) < 1e-200] = 0.0
    return mu[order], y


def _pencil_residual(kk, x, s, sx):
    """Relative residual ``||K x - s S x|| / (||K x|| + |s| ||S x||)`` of each column on the condensed pencil."""
    kx = np.asarray(kk @ x)
    r = kx - sx * s[None, :]

    def norm(a):
        return np.sqrt(np.einsum("ij,ij->j", a, a))

    return norm(r) / (norm(kx) + np.abs(s) * norm(sx))


@dataclasses.dataclass(frozen=True)
class ReorthState:
    """Where the partial S-reorthogonalisation of :func:`block_krylov` stands between two blocks.

    The state of :func:`reorth_step`, which never changes it in place.

    Attributes
    ----------
    prev_cleaned : bool
        The previous block was orthogonalised against the whole basis, and not as the forced second
        block of a pair (the next block is then orthogonalised whatever its loss, completing a pair).
    after_skip : bool
        The previous block's test was skipped.
    may_skip : bool
        Skipping is still allowed (False for good once a test after a single skip found the loss
        above ``10 reorth``).
    skip_left : int
        Tests still to skip in the current run.
    span : int
        Tests to skip in the next run (1 or 2).
    run : int
        Tests skipped in the last run (1 or 2).
    """

    prev_cleaned: bool = False
    after_skip: bool = False
    may_skip: bool = True
    skip_left: int = 0
    span: int = 1
    run: int = 1

    @property
    def skips_test(self) -> bool:
        """Whether the next block's test is skipped (its loss is then not measured)."""
        return self.skip_left > 0


def reorth_step(state: ReorthState, loss: float | None, *, reorth: float, skip: bool = True
                ) -> tuple[bool, ReorthState]:
    """The partial S-reorthogonalisation schedule of :func:`block_krylov`: one block's decision, pure.

    The coefficients of a new block against the whole basis measure its loss of S-orthogonality
    (largest coefficient over the block's S-norm, ``loss``).  The block is orthogonalised against
    the whole basis where the loss exceeds ``reorth``, and always in the block after such a pass
    (Simon's partial reorthogonalisation, per block).  With two consecutive blocks orthogonal to
    the basis the three-term recurrence passes only rounding on to the next block, whose test is
    then skipped (``skip``) if the second of the two had lost less than ``reorth`` itself, and the
    following block's too once the first test after a single skip found less than
    ``reorth / 10``; a test after a double skip that finds more than ``10 reorth`` goes back to
    single skips, after a single skip it ends the skipping (at N = 16384, k = 200: 27 of 75 tests
    skipped, the loss never above 2.2e-11, the same 30 passes as without skipping).  The loss must
    stay far below semi-orthogonality (sqrt(eps)): the pencil residual of a slow pair amplifies an
    error of its vector by about ``||K|| / s`` (``reorth = 1e-8`` did not converge at N = 16384,
    1e-10 needed 33 refinements against 2-3 at 1e-12).

    Parameters
    ----------
    state : ReorthState
        The schedule after the previous block (``ReorthState()`` before the first).
    loss : float or None
        The block's loss of S-orthogonality before any global pass; None, and only then, when
        ``state.skips_test`` (the test is skipped and the loss not measured).
    reorth : float
        The loss above which a block is orthogonalised against the whole basis.
    skip : bool
        Whether tests may be skipped at all.

    Returns
    -------
    orthogonalise : bool
        Whether the block gets (at least) one global pass.
    state : ReorthState
        The schedule for the next block.

    Examples
    --------
    Two orthogonalised blocks, then a test skipped:

    >>> state, plan = ReorthState(), []
    >>> for loss in [2e-12, 1e-13, None, 1e-13]:
    ...     orth, state = reorth_step(state, loss, reorth=1e-12)
    ...     plan.append("skip" if loss is None else "orth" if orth else "keep")
    >>> plan
    ['orth', 'orth', 'skip', 'keep']
    """
    if (loss is None) != state.skips_test:
        raise InputError("reorth_step: loss must be None exactly when the state skips the test")
    if loss is None:
        return False, dataclasses.replace(state, prev_cleaned=False, after_skip=True, skip_left=state.skip_left - 1)
    span, may_skip = state.span, state.may_skip
    if state.after_skip and loss > 10 * reorth:  # the skips let the loss grow: fewer, or none
        if state.run == 1:
            may_skip = False
        span = 1
    elif state.after_skip and state.run == 1 and loss <= 0.1 * reorth:
        span = 2
    orthogonalise = state.prev_cleaned or not loss <= reorth
    skip_left, run, prev_cleaned = state.skip_left, state.run, orthogonalise
    if orthogonalise and state.prev_cleaned:
        # the forced block's own loss came from one uncleaned block two back: below ``reorth``, one step
        # of growth from rounding stays below it too (where every block loses more, nothing is skipped)
        if may_skip and skip and loss <= reorth:
            skip_left = run = span
        prev_cleaned = False
    return orthogonalise, ReorthState(prev_cleaned, False, may_skip, skip_left, span, run)


def next_check(history: list, target: float, block: int, k: int, n: int) -> int:
    """The basis size at which :func:`block_krylov` next estimates its residuals, pure.

    Parameters
    ----------
    history : list of (int, float)
        (basis size, worst estimated Krylov residual) of each check so far, oldest first.
    target : float
        The estimated residual the iteration stops at.
    block : int
        Block size: checks fall at the end of a block.
    k : int
        Number of wanted pairs.
    n : int
        Size of the pencil.

    Returns
    -------
    int
        Without a check yet, ``min(n, k + max(block, 3k/4))``.  Otherwise the log of the worst
        estimate is extrapolated linearly in the basis size from the last two checks (where it
        fell) to ``target``, a quarter of k (at least two blocks) further where it did not; the
        step is 1 to ``max(4, 96 / block)`` blocks (k = 200: the check 2 blocks on was wasted).
    """
    if not history:
        return min(n, k + max(block, (3 * k) // 4))
    m_old, worst = history[-1]
    ahead = max(2 * block, k // 4)
    if len(history) >= 2 and 0 < worst < history[-2][1] < np.inf:
        (m1, w1), (m2, w2) = history[-2], history[-1]
        slope = (np.log(w2) - np.log(w1)) / (m2 - m1)
        ahead = (np.log(target) - np.log(worst)) / slope
    return m_old + int(np.clip(np.ceil(ahead / block), 1, max(4, 96 // block))) * block


@dataclasses.dataclass
class _KrylovCounts:
    """What :func:`block_krylov` counts (its ``iterations`` and ``info``); see its Returns section."""

    applications: int = 0
    steps: int = 0
    checks: int = 0
    extra_passes: int = 0
    deflated: int = 0
    refined: int = 0
    global_passes: int = 0
    skipped_tests: int = 0
    worst_loss: float = 0.0

    def info(self) -> dict:
        """The counts of ``info``, in its order (operator applications are ``iterations``)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "applications"}


class _TimedOperators:
    """``K_kk^-1`` and S of :func:`block_krylov`, with the seconds spent in each part of it."""

    def __init__(self, system):
        self.timers = {"factor": 0.0, "solve": 0.0, "s": 0.0, "orth": 0.0, "check": 0.0, "vectors": 0.0}
        t = time.perf_counter()
        self.kinv = _BorderedStiffnessSolve(system)
        self.s_op = condensed_damping_operator(system)
        self.kk = system.condensed_stiffness()
        self.timers["factor"] = time.perf_counter() - t

    def apply_s(self, x, fortran=True):
        t0 = time.perf_counter()
        out = np.asarray(self.s_op.matmat(x))
        if fortran:  # a block: updated in place by gemm_sub
            out = np.asfortranarray(out)
        self.timers["s"] += time.perf_counter() - t0
        return out

    def solve_k(self, x):
        t0 = time.perf_counter()
        out = self.kinv(x)
        self.timers["solve"] += time.perf_counter() - t0
        return out


class _Sketches:
    """Gaussian sketches ``Omega S V`` and ``Omega V`` of the basis, for the norms ``||S x||`` and ``||x||``."""

    def __init__(self, rng, rows, n, capacity):
        self.omega = np.asfortranarray(rng.standard_normal((rows, n)) / np.sqrt(rows))
        self.osv = np.empty((rows, capacity))
        self.ov = np.empty((rows, capacity))
        self.done = 0  # columns of V whose sketches are in osv, ov

    def update(self, basis):
        # the columns added since the last check, in one product each (per block, the product read all
        # of omega for 8 columns: about 1 s of 9 at N = 16384)
        m = basis.m
        self.osv[:, self.done:m] = gemm(self.omega, basis.sv[:, self.done:m])
        self.ov[:, self.done:m] = gemm(self.omega, basis.v[:, self.done:m])
        self.done = m


@dataclasses.dataclass(frozen=True)
class _NewBlock:
    """The next Krylov block ``q`` (S-orthonormal, with ``S q``) and its place in the relation T V = V H + q R E^T."""

    q: np.ndarray
    sq: np.ndarray
    r: np.ndarray | None  # None: rank 0, the basis spans the space
    j0: int  # first column of the block whose T-image gave q
    rank: int


def _global_passes(ops, basis, w, sw, hcol, schedule, counts, reorth, skip):
    """S-orthogonalise ``w`` against the whole basis as :func:`reorth_step` decides; ``hcol`` updated in place.

    Returns ``w, sw``, the schedule for the next block and whether this block's test was skipped.
    """
    m_old = basis.m
    if schedule.skips_test:
        counts.skipped_tests += 1
        return w, sw, reorth_step(schedule, None, reorth=reorth, skip=skip)[1], True
    for npass in range(4):
        c_glob = tdot(basis.sv[:, :m_old], w)
        wnorm = np.sqrt(np.maximum(np.einsum("ij,ij->j", w, sw), 0.0))
        loss = np.abs(c_glob).max(axis=0) / np.maximum(wnorm, 1e-300)
        if npass == 0:
            step_loss = float(loss.max())
            counts.worst_loss = max(counts.worst_loss, step_loss)
            orthogonalise, after = reorth_step(schedule, step_loss, reorth=reorth, skip=skip)
            if schedule.may_skip and not after.may_skip:
                logger.info("block-krylov: loss of S-orthogonality %.1e after a skipped test; testing every block "
                            "from here", step_loss)
            if not orthogonalise:
                break
        elif np.all(loss <= reorth):
            break
        gemm_sub(w, basis.v[:, :m_old], c_glob)
        hcol += c_glob
        counts.global_passes += 1
        if np.all(loss <= 1e-3):  # "twice is enough": a pass that removed little leaves w orthogonal
            gemm_sub(sw, basis.sv[:, :m_old], c_glob)  # a small correction: its roundoff is negligible
            break
        sw = ops.apply_s(w)  # afresh: an update by S V C would carry the roundoff of the larger w
        counts.extra_passes += 1
    return w, sw, after, False


def _lanczos_step(ops, basis, hmat, block, lo, schedule, counts, rng, *, reorth, skip):
    """Append ``block`` to the basis and compute the next one: ``(_NewBlock, schedule)``; H filled in place.

    One multi-right-hand-side K solve of the stored ``S V_j``, classical Gram-Schmidt against the
    two newest blocks (from column ``lo``: the three-term recurrence), one S application, the global
    passes of :func:`reorth_step` and the S-orthonormalisation, once more where it was ill-conditioned.
    """
    basis.append(block.q, block.sq)
    m_old = basis.m  # the T-image of the newest block [j0, m_old) is computed in this step
    j0 = m_old - block.q.shape[1]
    w = ops.solve_k(basis.sv[:, j0:m_old])
    counts.applications += m_old - j0
    t = time.perf_counter()
    hcol = np.zeros((m_old, w.shape[1]))
    hcol[lo:] = _project_out(basis, w, lo, m_old)  # local: the two newest blocks (three-term recurrence)
    ops.timers["orth"] += time.perf_counter() - t
    sw = ops.apply_s(w)
    t = time.perf_counter()
    w, sw, schedule, skipped = _global_passes(ops, basis, w, sw, hcol, schedule, counts, reorth, skip)
    rank = min(w.shape[1], basis.n - m_old)
    q, sq, r = block.q, block.sq, None
    if rank > 0:
        q, sq, r, kappa, nbad = _s_orthonormalise(w, sw, rank, rng, basis)
        counts.deflated += nbad
        # an ill-conditioned block: its normalisation amplified the roundoff against V (by up to kappa;
        # a block whose test was skipped is trusted only when well conditioned)
        if kappa > (1e2 if skipped else 1e4):
            c = _project_out(basis, q, 0, m_old)
            sq = ops.apply_s(q)  # afresh: q = w M carried the roundoff of S w amplified by kappa
            q, sq, r2, _, _ = _s_orthonormalise(q, sq, rank, rng, basis)
            hcol += c @ r  # w = q_old r = (V c + q_new r2) r
            r = r2 @ r
            counts.extra_passes += 1
        hmat[m_old:m_old + rank, j0:m_old] = r
    hmat[:m_old, j0:m_old] = hcol
    ops.timers["orth"] += time.perf_counter() - t
    counts.steps += 1
    return _NewBlock(q, sq, r, j0, rank), schedule


@dataclasses.dataclass(frozen=True)
class _RitzCheck:
    """The wanted Ritz pairs ``(mu, y)`` of one check and their estimated residuals (:func:`_ritz_check`)."""

    mu: np.ndarray
    y: np.ndarray
    rb: np.ndarray | None  # R_{j+1} E_j^T y (None: rank 0)
    krylov: np.ndarray  # the Krylov part of the estimate
    krylov_worst: float
    estimate: np.ndarray  # the larger of it and the rounding floor


def _ritz_check(ops, basis, hmat, sketches, new, k, k_norm):
    """The k wanted Ritz pairs of the basis and their estimated relative residuals.

    From the block-Lanczos relation ``T V = V H + V_{j+1} R_{j+1} E_j^T``: for a Ritz pair
    ``(mu, y)`` the purified vector ``x = T V y / mu = V y + V_{j+1} R_{j+1} E_j^T y / mu``
    (ARPACK's mode-3 purification) has ``K x - s S x = -s^2 S V_{j+1} R_{j+1} E_j^T y`` up to the
    backward error of the K solves, so its relative residual is about
    ``s ||S V_{j+1} R_{j+1} E_j^T y|| / (2 ||S x||)``, with ``||S x||`` from the sketch of ``S V``;
    the estimate is at least the rounding floor of the vector of a slow rate.
    """
    m_old = basis.m
    sketches.update(basis)
    h = hmat[:m_old, :m_old]
    mu, y = _wanted_ritz(0.5 * (h + h.T), k)
    rb = new.r @ y[new.j0:m_old] if new.rank > 0 else None
    if rb is not None:
        # s ||S V_{j+1} R E^T y|| through the Gram matrix of S V_{j+1} (b x b): the (n x k) product took
        # 0.1 s per check at N = 16384 (it can be full of subnormal numbers: converged pairs' rb ~ 1e-300)
        gram = tdot(new.sq, new.sq)
        sz = np.sqrt(np.maximum(np.einsum("ij,ik,kj->j", rb, gram, rb), 0.0)) / np.abs(mu)
        sxn = np.linalg.norm(sketches.osv[:, :m_old] @ y, axis=0)
        est = sz / np.maximum(2.0 * sxn - sz, 1e-300)
    else:
        sxn = np.linalg.norm(sketches.osv[:, :m_old] @ y, axis=0)
        est = np.zeros(mu.size)  # the basis spans the space: exact up to rounding
    # the rounding floor of a vector of a slow rate: K applied to the roundoff eps |x| of x
    # (sqrt(m) terms of the sum V y): stopping ignores it, the refinement of _ritz_vectors removes it
    floor = (np.finfo(float).eps * np.sqrt(m_old) * k_norm * np.linalg.norm(sketches.ov[:, :m_old] @ y, axis=0)
             * np.abs(mu) / (2 * sxn))
    krylov_worst = float(np.max(est)) if est.size else np.inf
    return _RitzCheck(mu, y, rb, est, krylov_worst, np.maximum(est, floor))


def _ritz_vectors(ops, basis, new, check, tol, counts):
    """Purified Ritz vectors ``x``, rates ``s`` and their true relative residuals; one inverse iteration where needed.

    A pair above ``tol / 10`` (a vector at the rounding floor of a very slow rate) gets one step
    of inverse iteration.
    """
    mu = check.mu
    x = gemm(basis.v[:, :basis.m], check.y)
    if check.rb is not None:
        x = gemm_sub(x, new.q, -check.rb / mu)
    # C order for the sparse products and the element-wise residual (mixed orders took 0.3 s of it)
    x = np.ascontiguousarray(x)
    s_out = 1.0 / mu
    # S applied afresh: (S V) y carries the rounding of S on every basis vector, up to eps cond(S)
    # relative to S x where V y cancels (beta = 1e-3: the true residuals missed tol with it)
    sx = ops.apply_s(x, fortran=False)
    true = _pencil_residual(ops.kk, x, s_out, sx)
    redo = np.flatnonzero(~(true <= tol * 0.1))
    if redo.size:  # at the rounding floor of a very slow rate: one step of inverse iteration
        xr = ops.solve_k(sx[:, redo]) * (1.0 / mu[redo])[None, :]
        counts.applications += redo.size
        counts.refined += redo.size
        x[:, redo] = xr
        true[redo] = _pencil_residual(ops.kk, xr, s_out[redo], ops.apply_s(xr))
    return x, s_out, true


def _try(pencil, rates, sigma):
    """One inertia count at ``sigma``: ``(count or None, rates below sigma, the record of the try)``."""
    f = pencil.factor(sigma)
    found = int(np.count_nonzero(rates < f.sigma))
    return f.count, found, {"sigma": f.sigma, "count": f.count, "found": found, "reason": f.reason,
                            "probe_residual": f.residual, "backend": f.backend}


def inertia_certificate(pencil: ShiftedPencil, rates, *, next_rate: float = np.inf, shift: float | None = None
                        ) -> dict:
    """Certify by Sylvester inertia that no eigenrate of eqn:geneigprob below the largest of ``rates`` is missing.

    ``rates`` are converged eigenrates (each with a small residual).  The number of eigenrates below a
    shift ``sigma`` just above ``s_k = max(rates)`` is read from one factorisation of ``K_b - sigma B_b``
    (:class:`pipeline.pencil.ShiftedPencil`, as in spectrum slicing); it must equal the number of
    ``rates`` below ``sigma``.  The shift is ``s_k min(sqrt(next_rate / s_k), 1 + CERTIFY_MARGIN)``
    (between ``s_k`` and the next Ritz rate, which lies above the next eigenrate, so this may be above
    it), then ``s_k (1 + CERTIFY_CLUSTER)`` if that count was larger or not certified.  Where both counts
    exceed the rates found, the rates within ``CERTIFY_CLUSTER`` of ``s_k`` are a cluster if the count just
    below it, at ``s_c (1 - CERTIFY_CLUSTER)``, equals the rates found there: every eigenrate below the
    cluster is then found, and the returned rates are the slowest up to the cluster's width.

    Parameters
    ----------
    pencil : ShiftedPencil
        Of the system the rates belong to.
    rates : (m,) float
        The converged rates.
    next_rate : float
        The next Ritz rate above ``s_k`` (inf: unknown).
    shift : float, optional
        Count at this shift only (a refined run re-checks the shift that failed).

    Returns
    -------
    dict
        ``status`` (``certified``, ``cluster``, ``missed``: more eigenrates below the shift than
        rates, ``spurious``: fewer, ``uncertified``: no count could be certified, ``not applicable``:
        a rate ``<= 0``), ``certified`` (bool), ``shift``, ``count``, ``found`` (rates below the shift),
        ``tries`` (every count made), ``factorizations``, ``time``.
    """
    t0, f0 = time.perf_counter(), pencil.factorizations
    rates = np.sort(np.asarray(rates, dtype=float))
    out = {"status": "not applicable", "certified": False, "shift": None, "count": None, "found": int(rates.size),
           "tries": []}

    def done(status, sigma=None, count=None, found=None):
        out.update(status=status, certified=status in ("certified", "cluster"), shift=sigma, count=count,
                   found=found, factorizations=pencil.factorizations - f0, time=time.perf_counter() - t0)
        return out

    if not (rates.size and rates[0] > 0):  # negative rates (an unstable packing): the count at sigma > 0 only
        return done("not applicable")
    s_k = float(rates[-1])
    if shift is not None:
        shifts = [float(shift)]
    else:
        shifts = [s_k * (1 + CERTIFY_CLUSTER)]
        if next_rate > s_k * (1 + 2 * CERTIFY_CLUSTER) ** 2:
            shifts.insert(0, s_k * min(math.sqrt(next_rate / s_k), 1 + CERTIFY_MARGIN))
    over = None  # the nearest certified count above the rates found
    for sigma in shifts:
        count, found, rec = _try(pencil, rates, sigma)
        out["tries"].append(rec)
        if count is None:
            continue
        if count == found:
            return done("certified", rec["sigma"], count, found)
        if count < found:
            return done("spurious", rec["sigma"], count, found)
        over = rec
    if over is None:
        return done("uncertified")
    if shift is not None:  # a re-check of the shift that failed: no cluster search above it
        return done("missed", over["sigma"], over["count"], over["found"])
    # more eigenrates below the shift than found: a cluster at s_k (some of its rates not returned) or a miss
    s_c = float(rates[np.searchsorted(rates, s_k * (1 - CERTIFY_CLUSTER))])
    count, found, rec = _try(pencil, rates, s_c * (1 - CERTIFY_CLUSTER))
    out["tries"].append(rec)
    if count is not None and count == found:
        out["cluster"] = {"lower": rec["sigma"], "upper": over["sigma"], "count": over["count"] - count,
                          "found": int(rates.size) - found}
        return done("cluster", over["sigma"], over["count"], over["found"])
    return done("missed", over["sigma"], over["count"], over["found"])


def _next_ritz_rate(hmat, m, want):
    """The rate ``1 / mu`` of the ``want + 1``-th largest Ritz value of the projected H (inf: none or ``mu <= 0``)."""
    if want >= m:
        return np.inf
    h = hmat[:m, :m]
    mu = float(scipy.linalg.eigvalsh(0.5 * (h + h.T), subset_by_index=[m - want - 1, m - want - 1],
                                     check_finite=False)[0])
    return 1.0 / mu if mu > 0 else np.inf


class _Certifier:
    """The inertia certificate of :func:`block_krylov` and its verdict: return, iterate on for more pairs, or raise."""

    def __init__(self, system, seed):
        self.system, self.seed = system, seed
        self.pencil = None
        self.record = None
        self.time = 0.0

    def check(self, hmat, m, s_out, want, k, last, limit):
        """True: certified (``self.record``); else the number of pairs to iterate on for.

        Raises
        ------
        SolverError
            Fewer eigenrates than pairs below the shift, a count that cannot be certified, or a miss
            that iterating on for more pairs did not repair.
        ConvergenceError
            A miss, and no room in the basis to iterate on.
        """
        t = time.perf_counter()
        if self.pencil is None:  # its own generator: the pairs do not depend on whether they are certified
            self.pencil = ShiftedPencil(self.system, "auto", np.random.default_rng(self.seed), label="block-krylov")
        refined = self.record is not None
        shift = self.record["shift"] if refined else None
        rec = inertia_certificate(self.pencil, s_out, shift=shift,
                                  next_rate=np.inf if refined else _next_ritz_rate(hmat, m, want))
        rec["refined_pairs"] = want - k
        self.record = rec
        self.time += time.perf_counter() - t
        rec["time"] = self.time
        status = rec["status"]
        logger.debug("block-krylov: inertia certificate %s (%s)", status, rec["tries"])
        if status in ("certified", "cluster"):
            return True
        if status == "not applicable":
            logger.info("block-krylov: a rate <= 0 (an unstable packing): the pairs are not certified by inertia")
            return True
        where = f"below s = {rec['shift']:.6g}" if rec["shift"] is not None else f"above s_k = {np.max(s_out):.6g}"
        if status == "missed" and not refined and not last and rec["count"] <= limit:
            logger.info("block-krylov: the inertia counts %d eigenrates %s, %d found: iterating on for all of them",
                        rec["count"], where, rec["found"])
            return int(rec["count"])
        if status == "missed" and not refined:
            raise ConvergenceError(
                f"block-krylov: the inertia counts {rec['count']} eigenrates {where}, the converged pairs hold "
                f"{rec['found']} (a mode the Lanczos missed), and the basis limit {limit} leaves no room to iterate "
                f"on; raise maxiter or use method='windows' or 'dense'")
        raise SolverError(
            f"block-krylov: inertia certificate failed ({status}): {rec['count']} eigenrates {where}, "
            f"{rec['found']} converged pairs there{' after iterating on for them' if refined else ''} "
            f"(counts tried: {[(t['sigma'], t['count']) for t in rec['tries']]}); use method='windows' or 'dense'")


def _krylov_sizes(n, k, block, maxiter):
    """The block size and the largest basis of :func:`block_krylov` (its ``InputError`` checks)."""
    if isinstance(block, bool) or not isinstance(block, (int, np.integer)) or block < 1:
        raise InputError(f"block-krylov: block must be a positive integer, got {block!r}")
    b = int(min(block, n))
    limit = int(min(n, max(6 * k, k + 20 * b))) if maxiter is None else int(min(n, maxiter))
    if limit < k:
        raise InputError(f"block-krylov: maxiter = {maxiter} operator applications cannot give {k} eigenpairs")
    return b, limit


def _krylov_result(system, ops, basis, b, counts, check, true, s_out, x, k, certifier, t_start):
    """The :class:`EigenResult` of :func:`block_krylov`: the k slowest converged pairs, ascending, and its info."""
    order = np.argsort(s_out)[:k]
    if certifier is not None:
        ops.timers["certificate"] = certifier.time
    info = {"block": b, "basis": int(basis.m), **counts.info(),
            "estimated_residual": float(np.max(check.estimate[order])),
            "condensed_residual": float(np.max(true[order])),
            "times": {a: round(v, 4) for a, v in ops.timers.items()}, "wall": time.perf_counter() - t_start,
            "backend": backend_names([ops.kinv.lu, system.factors.get("B_phi_phi")]),
            "certificate": None if certifier is None else certifier.record}
    return EigenResult("block-krylov", s_out[order], x[:, order], counts.applications, info)


def block_krylov(system: LinearSystem, k: int, *, tol: float = 1e-8, maxiter=None, seed: int = 0,
                 block: int = 8, sketch: int = 64, reorth: float = 1e-12, skip: bool = True,
                 certify: bool = True) -> EigenResult:
    """The k rates of smallest ``|s|`` by block shift-invert Lanczos with partial S-reorthogonalisation.

    The pencil ``K_kk v = s S v`` of eqn:geneigprob is solved as the largest-``|mu|``
    eigenproblem of ``T = K_kk^-1 S`` (``mu = 1/s``), self-adjoint in the S inner
    product.  From a seeded random block of ``block`` vectors, each step applies
    ``K_kk^-1`` (one multi-right-hand-side solve with the factorisation of
    ``shift-invert``) to the stored ``S V_j`` of the newest block, S-orthogonalises
    the result against the two newest blocks, applies S once to it, S-orthogonalises
    it against the whole basis where needed and S-orthonormalises it (Gram
    eigen-decomposition, then Cholesky QR).  So each step costs one K solve and one S
    application on a block and memory-bound BLAS products with the basis; the
    projected matrix ``H = V^T S K^-1 S V`` is symmetric.

    The global S-orthogonalisation is partial (Simon's partial reorthogonalisation,
    per block): the coefficients of the new block against the whole basis measure its
    loss of S-orthogonality, removed where it exceeds ``reorth``; the schedule, and
    when a test is skipped, is :func:`reorth_step`.

    Convergence is estimated from the block-Lanczos relation
    ``T V = V H + V_{j+1} R_{j+1} E_j^T``: the purified Ritz vector
    ``x = V y + V_{j+1} R_{j+1} E_j^T y / mu`` (ARPACK's mode-3 purification) has the
    relative residual ``s ||S V_{j+1} R_{j+1} E_j^T y|| / (2 ||S x||)`` up to the backward
    error of the K solves, with ``||S x||`` from a random sketch of ``S V``.  Checks are
    scheduled by extrapolating the worst estimate (:func:`next_check`).
    When the k wanted pairs' estimates reach ``tol / 100`` (as ARPACK in
    ``shift-invert``) their Ritz vectors are formed and their true relative
    residuals on the condensed pencil computed (one S application); a pair above
    ``tol / 10`` (a vector at the rounding floor of very slow rates) gets one step of
    inverse iteration, and if any is still above, the iteration goes on.

    Certificate (``certify``): a Lanczos method may skip a mode whose component in the start block
    is tiny, so the converged pairs are checked by one Sylvester inertia count
    (:func:`inertia_certificate`, a factorisation of ``K_b - sigma B_b`` as the ``windows`` method
    makes) at a shift just above ``s_k``: it must count exactly the k rates found (or, for a cluster
    at ``s_k``, every rate below the cluster).  Where it counts more, the iteration goes on until that
    many pairs have converged, which must then match the count at the same shift; otherwise
    (fewer rates than pairs, a count that cannot be certified, a mode still missing) nothing is
    returned: :class:`~pipeline.errors.SolverError` or :class:`~pipeline.errors.ConvergenceError`.

    Parameters
    ----------
    system : LinearSystem
    k : int
        Number of modes, ``k <= 2N' - 1``.
    tol : float
        Target relative eigen-residual; the iteration stops at ``tol / 100`` (estimated)
        and checks ``tol / 10`` (true).
    maxiter : int, optional
        Largest basis (operator applications), default ``min(n, max(6 k, k + 20 block))``.
    seed : int
        Seed of the random starting block and sketch.
    block : int
        Block size (vectors per K solve and S application).  Smaller blocks need a
        smaller basis (N = 16384, k = 200: 608 vectors at 8, 704 at 16, 896 at 32),
        larger ones cheaper solves per vector; 8 was fastest at N = 4096 and 16384.
    sketch : int
        Rows of the Gaussian sketches that estimate ``||S x||`` and ``||x||``.
    reorth : float
        Loss of S-orthogonality of a new block (its largest coefficient against the
        basis over its S-norm) above which it is orthogonalised against the whole basis.
    skip : bool
        Skip the tests of the one or two blocks after two consecutive orthogonalised
        ones (:func:`reorth_step`); False tests every block.
    certify : bool
        Certify the pairs by an inertia count (one indefinite sparse factorisation); False skips it
        (the pairs are the same).

    Returns
    -------
    EigenResult
        ``iterations``: operator applications (one vector through ``K_kk^-1`` each,
        refinement included); ``info``: block, basis size, steps, checks, extra
        orthogonalisation passes, deflated directions, refined pairs, global passes,
        skipped tests, the worst measured loss of S-orthogonality, the worst
        estimated and true condensed residuals, time per part, and ``certificate`` (the record of
        :func:`inertia_certificate`: ``status``, ``shift``, ``count``, ``found``, ``tries``,
        ``time``; None when ``certify`` is False).

    Raises
    ------
    InputError
        A bad ``block`` or a ``maxiter`` below k.
    SolverError
        K (or its strain Schur complement) is singular, or S is not positive definite; the inertia
        certificate failed.
    ConvergenceError
        The k pairs (or the pairs the certificate asked for) did not converge within ``maxiter``
        operator applications.
    """
    t_start = time.perf_counter()
    n = system.n_condensed
    b, limit = _krylov_sizes(n, k, block, maxiter)
    ops = _TimedOperators(system)
    target = tol * 1e-2
    rng = np.random.default_rng(seed)
    cap = min(n, limit + b)
    basis = _SOrthonormalBasis(n, cap)
    basis.apply_s = ops.apply_s
    sketches = _Sketches(rng, sketch, n, cap)
    k_norm = float(abs(ops.kk).sum(axis=0).max())  # ||K||_1 >= ||K||_2 (symmetric)
    x0 = rng.standard_normal((n, b))
    q, sq, _, _, _ = _s_orthonormalise(x0, ops.apply_s(x0), b, rng, basis)
    new = _NewBlock(q, sq, None, 0, b)
    hmat = np.zeros((cap, cap))
    counts, schedule, history = _KrylovCounts(), ReorthState(), []
    check = true = None
    lo, converged, want = 0, False, k
    certifier = _Certifier(system, seed) if certify else None
    while True:
        new, schedule = _lanczos_step(ops, basis, hmat, new, lo, schedule, counts, rng, reorth=reorth, skip=skip)
        lo = new.j0
        last = new.rank == 0 or basis.m + new.rank > limit
        if not (last or basis.m >= next_check(history, target, b, want, n)):
            continue
        t = time.perf_counter()
        counts.checks += 1
        check = _ritz_check(ops, basis, hmat, sketches, new, want, k_norm)
        ops.timers["check"] += time.perf_counter() - t
        history.append((basis.m, check.krylov_worst))
        logger.debug("block-krylov: basis %d, %d applications, worst estimated residual %.2e", basis.m,
                     counts.applications, float(np.max(check.estimate)) if check.estimate.size else np.inf)
        if check.mu.size == want and check.krylov_worst <= target:
            t = time.perf_counter()
            x, s_out, true = _ritz_vectors(ops, basis, new, check, tol, counts)
            ops.timers["vectors"] += time.perf_counter() - t
            if np.all(true <= tol * 0.1) or (last and np.all(true <= tol)):
                verdict = True if certifier is None else certifier.check(hmat, basis.m, s_out, want, k, last, limit)
                if verdict is True:
                    converged = True
                    break
                want = verdict  # the inertia counts more rates below its shift: iterate on for all of them
                history.clear()
                continue
            logger.info("block-krylov: %d of %d pairs above %.1e after refinement; iterating on",
                        int(np.sum(~(true <= tol * 0.1))), want, tol * 0.1)
        if last:
            break
    if not converged:
        nconv = int(np.sum(check.krylov <= target)) if check is not None else 0
        raise ConvergenceError(
            f"block-krylov did not converge: {nconv} of {want} eigenpairs reached the estimated residual {target:.1e} "
            f"after {counts.applications} operator applications (basis {basis.m} of {n}); raise maxiter or use "
            f"method='dense'"
        )
    return _krylov_result(system, ops, basis, b, counts, check, true, s_out, x, k, certifier, t_start)


# ---------------------------------------------------------------------------------------------
# the memory estimates (pipeline.resources) and the default method, read from the table below


def _dense_memory(n_particles: int, k: int | None = None) -> int:
    """The dense eigendecomposition: :data:`pipeline.memory_model.DENSE_COPIES` copies of ``n_c x n_c``."""
    return int(matrix_bytes(n_particles) + dense_bytes(n_particles, DENSE_COPIES))


def _iterative_memory(n_particles: int, k: int, factor: float, block: float) -> int:
    """The matrices, a factorisation (or AMG hierarchy), the vector block and the k x k projected problems."""
    return int(matrix_bytes(n_particles) + factor + block + 8.0 * k * k * 4)


def _arpack_block(n_particles: int, k: int) -> float:
    """The ARPACK / LOBPCG block: 3 max(2k + 1, 20) vectors of length n_c."""
    return 8.0 * condensed_unknowns(n_particles) * 3 * max(2 * k + 1, 20)


def _lobpcg_memory(n_particles: int, k: int | None) -> int:
    """The LOBPCG block and the AMG hierarchy of the preconditioner (~10 matrices)."""
    k = int(k or 1)
    return _iterative_memory(n_particles, k, 10 * matrix_bytes(n_particles), _arpack_block(n_particles, k))


def _shift_invert_memory(n_particles: int, k: int | None) -> int:
    """One real sparse LU of the stiffness and the ARPACK basis."""
    k = int(k or 1)
    return _iterative_memory(n_particles, k, sparse_factor_bytes(unknowns(n_particles), False),
                             _arpack_block(n_particles, k))


def _block_krylov_memory(n_particles: int, k: int | None) -> int:
    """One real sparse LU, V and S V of up to max(6k, k + 160) columns, and the projected matrix."""
    k = int(k or 1)
    n_c = condensed_unknowns(n_particles)
    cols = min(n_c, max(6 * k, k + 160))
    block = 8.0 * 2 * n_c * cols + 8.0 * cols * cols
    return _iterative_memory(n_particles, k, sparse_factor_bytes(unknowns(n_particles), False), block)


def default_eigensolver(k: int | None) -> str:
    """The eigensolver :func:`pipeline.modes.relaxational_modes` takes when none is named.

    ``dense`` for all modes (``k`` None), ``block-krylov`` for the ``k`` slowest (the fastest in the
    benchmarks: the module docstring of :mod:`pipeline.modes`).

    >>> default_eigensolver(None), default_eigensolver(200)
    ('dense', 'block-krylov')
    """
    return "dense" if k is None else "block-krylov"


#: Name -> eigensolver spec (:class:`pipeline.registry.MethodSpec`), in the order of the error messages: the
#: default relative eigen-residual, the options each takes through :func:`pipeline.modes.relaxational_modes`,
#: whether it may return every mode (``k`` None), how many it must leave (ARPACK: k < 2N' - 2) and its memory
#: estimate (:func:`pipeline.resources.modes_memory`).
METHODS = {
    "dense": MethodSpec("dense", dense, options=("driver",), tol=1e-8, dense=True, all_modes=True,
                        memory=_dense_memory),
    "lobpcg": MethodSpec("lobpcg", lobpcg, options=("shift", "guard", "rounds"), tol=1e-8, memory=_lobpcg_memory),
    "shift-invert": MethodSpec("shift-invert", shift_invert, options=("ncv",), tol=1e-8, spare_modes=2,
                               memory=_shift_invert_memory),
    "block-krylov": MethodSpec("block-krylov", block_krylov, options=("block", "sketch", "reorth", "skip", "certify"),
                               tol=1e-8,
                               memory=_block_krylov_memory),
    "windows": MethodSpec("windows", windows, options=("n_windows", "edges", "block", "sketch", "backend"), tol=1e-8,
                          spare_modes=2, memory=windows_memory),
}
#: ``method=None``: :func:`default_eigensolver`.
AUTO = AutoRule(default_eigensolver, candidates=("dense", "block-krylov"))
check_registry(METHODS, names.MODES_METHODS, "pipeline.modes_methods.METHODS", auto=AUTO,
               dense=names.DENSE_MODES_METHODS)
