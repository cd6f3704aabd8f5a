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
method names to the functions.  The methods are described in the module
docstring of :mod:`pipeline.modes`.

``dense``
    :func:`dense`: ``scipy.linalg.eigh(K_kk, S)``, all modes (the caller
    checks the size, :func:`pipeline.modes.check_dense_size`).
``shift-invert``
    :func:`shift_invert`: ARPACK Lanczos around sigma = 0.
``lobpcg``
    :func:`lobpcg`: scipy's LOBPCG with a pyamg preconditioner and a
    block-inverse-iteration polish.
"""

from __future__ import annotations

import dataclasses
import logging
import warnings

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pipeline.errors import ConvergenceError, InputError, SolverError
from pipeline.linalg import backend_names
from pipeline.matrices import LinearSystem, RotationCondensation, condensed_damping_operator

logger = logging.getLogger(__name__)

__all__ = ["EigenResult", "METHODS", "dense", "shift_invert", "lobpcg"]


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
    s = RotationCondensation(system).dense()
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
        self.k_u = system.stiffness_strain[:nd]
        self.w = self.lu.solve(self.k_u)
        self.schur = system.stiffness_corner - self.k_u @ self.w
        if not np.isfinite(self.schur) or self.schur == 0:
            raise SolverError("the strain Schur complement of K is singular (G0 = 0)")
        self.n = nd + 1

    def __call__(self, b):
        b = np.asarray(b, dtype=float)
        vec = b.ndim == 1
        b2 = b.reshape(self.n, -1)
        y = self.lu.solve(np.ascontiguousarray(b2[:-1]))
        xg = (b2[-1] - self.k_u @ y) / self.schur
        x = np.empty_like(b2)
        x[:-1] = y - self.w[:, None] * xg[None, :]
        x[-1] = xg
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
    cand = np.zeros((nd, 2))
    cand[0::2, 0] = 1.0 / scale[0:nd:2]
    cand[1::2, 1] = 1.0 / scale[1:nd:2]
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
    kv = np.asarray(kk @ v)
    sv = np.asarray(s_op.matmat(v))
    r = kv - sv * w[None, :]
    return np.linalg.norm(r, axis=0) / (np.linalg.norm(kv, axis=0) + np.abs(w) * np.linalg.norm(sv, axis=0))


#: Name -> eigensolver, in the order of the error messages (``dense``, ``lobpcg``, ``shift-invert``).
METHODS = {"dense": dense, "lobpcg": lobpcg, "shift-invert": shift_invert}
