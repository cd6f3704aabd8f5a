"""Relaxational modes of an overdamped packing and the spectral G* (paper sec. IV).

Eigenproblem (eqn:geneigprob)
-----------------------------
Without driving the Laplace-transformed equation of motion is
``(K + s B) v = 0``.  With the paper's sign convention ``s_n > 0`` is the
absolute relaxation rate, i.e. ``K v = s B v``, over the bordered DOFs of
:class:`pipeline.matrices.LinearSystem` (interior DOFs and the strain
``gamma``: stress-free relaxation, ``sigma = 0``).

* The two translations are removed exactly by grounding particle 0
  (:func:`pipeline.matrices.linear_system`).
* K has no rotational entries, so (K, B) has N' exact zero rates along the
  rotations.  They are eliminated exactly, never found and thrown away: the
  rotational rows of eqn:geneigprob read ``s (B_phi,k v_k + B_phi,phi phi) = 0``,
  so for ``s != 0`` ``phi = -B_phi,phi^-1 B_phi,k v_k`` and the nonzero rates
  are those of the *condensed pencil* ``K_kk v = s S v`` with
  ``S = B_kk - B_k,phi B_phi,phi^-1 B_phi,k`` over k = (displacements of
  particles 1..N'-1, gamma), size ``2N' - 1`` (:meth:`LinearSystem.condensed_stiffness`,
  :meth:`LinearSystem.condensed_damping`).  At beta = 0 the rotations are
  absent and S is the bordered B.  S is positive definite for a rigid
  contact network; K_kk is positive definite for a stable packing
  (with pre-stress it may be indefinite: negative rates mean an unstable
  packing; they are reported with a :class:`~pipeline.errors.JamrheoWarning`).

Eigenvectors are S-normalised, ``v^T S v = <s_n|B|s_n> = 1``, stored in the
condensed layout; :meth:`Modes.bordered_vectors` restores the rotations
(bordered layout of :class:`LinearSystem`).

Per-mode quantities
-------------------
``shear_coupling``   ``<s_n|sigma_hat> = Omega v_gamma``.
``mode_viscosity``   ``eta_n = k <s_n|B|s_n> / |<s_n|sigma_hat>|^2`` (text after eqn:J).
``nonaffinity``      ``Gamma_n``, ``Gamma_n^2 = mean_c (Delta u_perp)^2 / mean_c (Delta u_par)^2``
                     over all contacts (eqn:Gamma), affine part ``gamma E r_ij`` included.
``ur_residual``      ``|s_n - <K>/<B>| / |s_n|`` with the bordered K and B and the
                     restored rotations (eqn:UR).
``residual``         ``||K v - s B v|| / (||K v|| + |s| ||B v||)`` with the bordered
                     sparse matrices (the condensed residual plus the rotational rows).

Complex compliance (eqn:J)
--------------------------
Expanding the response to ``sigma sigma_hat`` in the modes::

    J*(omega) = (1/Omega) sum_n |<s_n|sigma_hat>|^2 / (<s_n|B|s_n> (s_n + i omega))
              = (1/Omega) sum_n 1 / (eta_n (s_n + i omega)),

so ``J'' < 0`` as in the paper, and ``G* = 1/J*``: a series circuit of
Kelvin-Voigt elements, one per mode (fig. circuit).  At omega -> 0,
``J'(0) = 1/G0 = (1/Omega) sum_n 1/(eta_n s_n)``; at beta = 0 without
pre-stress ``S = tau0 K`` so every rate is ``1/tau0`` and ``G* = G0 (1 + i omega tau0)``
(eqn:beta0).

Methods (:func:`relaxational_modes`)
------------------------------------
``dense``
    ``scipy.linalg.eigh(K_kk, S, driver="gvd")``: all ``2N' - 1`` modes;
    refused beyond :data:`pipeline.config.DENSE_MAX_PARTICLES` particles.
``shift-invert``
    ARPACK Lanczos (``scipy.sparse.linalg.eigsh``) on ``S v = mu K v`` with
    ``mu = 1/s``, largest mu, i.e. shift-invert around sigma = 0: ``K_kk^-1``
    from one sparse LU of the grounded displacement block with the strain
    as a dense border (Schur complement), S as a matrix-free operator
    (bordered B applied after restoring the rotations with a sparse LU of
    ``B_phi,phi``).  Returns the k
    rates of smallest ``|s|``: for an unstable packing (negative rates) these
    need not be the algebraically smallest that ``dense`` and ``lobpcg`` give.
``lobpcg``
    ``scipy.sparse.linalg.lobpcg`` on the Jacobi-scaled pencil
    ``D K_kk D y = s D S D y`` (``D = diag(B_kk)^-1/2``: the strain DOF has
    ``B ~ N``), smallest, S as the operator, preconditioned by a pyamg
    smoothed-aggregation V-cycle of the sparse displacement block
    ``K_uu + shift B_uu`` (strain entry by its diagonal); a block of
    ``k + guard`` vectors (guard = min(k, 20), at least 4) with scipy's soft
    locking; rounds of warm restarts whose absolute tolerance is tightened
    to the relative target from the current Ritz values, stopped on
    stagnation.  For rates << 1 scipy's Gram matrices hit their roundoff
    floor before the relative target (it reports "Failed at iteration"),
    so unconverged blocks are finished by block inverse iteration with
    Rayleigh-Ritz on ``[V, K^-1 S V]`` (one sparse LU of K, as for
    shift-invert; ``info["polish_sweeps"]``).  scipy's warnings are caught
    and recorded in ``info["rounds"]``.  The benchmark
    (``benchmarks/modes_benchmark.py``) shows shift-invert 5-100x faster.

Every method's pairs are checked on the bordered sparse matrices; a pair
whose relative residual exceeds ``tol`` raises
:class:`~pipeline.errors.ConvergenceError` (never returned silently).
"""

from __future__ import annotations

import dataclasses
import logging
import time
import warnings

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pipeline.errors import ConvergenceError, InputError, JamrheoWarning, SolverError
from pipeline.matrices import LinearSystem, condensed_damping_operator, linear_system

logger = logging.getLogger(__name__)

__all__ = [
    "MODE_METHODS",
    "Modes",
    "relaxational_modes",
    "spectral_complex_shear_modulus",
    "modes_dataset",
    "dense_size_limit",
]

MODE_METHODS = ("dense", "lobpcg", "shift-invert")
_LU_OPTIONS = dict(permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
_DEFAULT_TOL = {"dense": 1e-8, "lobpcg": 1e-8, "shift-invert": 1e-8}


def dense_size_limit() -> int:
    """Largest N' for dense eigensolves (:data:`pipeline.config.DENSE_MAX_PARTICLES`)."""
    from pipeline.config import DENSE_MAX_PARTICLES

    return int(DENSE_MAX_PARTICLES)


@dataclasses.dataclass
class Modes:
    """Relaxational modes of one packing (eqn:geneigprob), slowest first.

    Attributes
    ----------
    eigenrate : (m,) float64
        ``s_n`` ascending (units 1/tau0); rotational and translational zero
        modes excluded by construction.  Negative values: unstable packing.
    vectors : (2N'-1, m) float64
        S-normalised eigenvectors in the condensed layout (displacements of
        particles 1..N'-1 as (x, y) pairs, then gamma); see
        :meth:`bordered_vectors`.
    shear_coupling : (m,) float64
        ``<s_n|sigma_hat> = Omega v_gamma`` (units: length^2 per unit B-norm).
    mode_viscosity : (m,) float64
        ``eta_n = k <s_n|B|s_n> / |<s_n|sigma_hat>|^2`` (inf for modes that do
        not couple to shear).
    nonaffinity : (m,) float64
        ``Gamma_n`` of eqn:Gamma.
    ur_residual : (m,) float64
        ``|s_n - <K>/<B>| / |s_n|`` (eqn:UR).
    residual : (m,) float64
        Relative eigen-residual ``||K v - s B v|| / (||K v|| + |s| ||B v||)``.
    method : str
    iterations : int
        Solver iterations (LOBPCG iterations summed over rounds, ARPACK
        operator applications; 0 for dense).
    wall_time : float
        Seconds (solve and diagnostics).
    n_modes_total : int
        ``2N' - 1``, the number of nonzero-rate modes of the packing.
    info : dict
    """

    eigenrate: np.ndarray
    vectors: np.ndarray
    shear_coupling: np.ndarray
    mode_viscosity: np.ndarray
    nonaffinity: np.ndarray
    ur_residual: np.ndarray
    residual: np.ndarray
    method: str
    iterations: int
    wall_time: float
    n_modes_total: int
    info: dict = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.eigenrate.size)

    def bordered_vectors(self, system: LinearSystem) -> np.ndarray:
        """Eigenvectors in the bordered layout of ``system`` (rotations restored, ``(n+1, m)``)."""
        return _to_bordered(system, self.vectors)


# ---------------------------------------------------------------------------------------------
# validation and layout helpers


def _check_system(system) -> LinearSystem:
    if not isinstance(system, LinearSystem):
        raise InputError(
            f"expected a LinearSystem (pipeline.matrices.linear_system), got {type(system).__name__}"
        )
    return system


def _n_condensed(system: LinearSystem) -> int:
    return system.n_displacement + 1


def _keep(system: LinearSystem) -> np.ndarray:
    return np.r_[np.arange(system.n_displacement), system.n_interior]


def _check_dense_size(system: LinearSystem, what: str, sparse_methods: str) -> None:
    limit = dense_size_limit()
    if system.n_particles > limit:
        n = _n_condensed(system)
        raise SolverError(
            f"{what} needs dense {n} x {n} matrices ({2 * 8 * n * n / 2**30:.1f} GiB) for "
            f"N' = {system.n_particles} particles, above the dense limit of {limit}; "
            f"use {sparse_methods}"
        )


class _RotationRestorer:
    """phi = -B_phi,phi^-1 B_phi,k v_k: the rotations of a mode (or any stress-free field)."""

    def __init__(self, system: LinearSystem):
        self.system = system
        if system.n_rotation:
            bb = system.bordered_damping()
            rot = np.arange(system.n_displacement, system.n_interior)
            self.b_rk = bb[rot][:, _keep(system)].tocsr()
            try:
                self.lu = spla.splu(bb[rot][:, rot].tocsc(), **_LU_OPTIONS)
            except RuntimeError as exc:
                raise SolverError(f"the rotational block of B is singular: {exc}") from None

    def __call__(self, vk: np.ndarray) -> np.ndarray:
        system = self.system
        vk = np.asarray(vk)
        out = np.zeros((system.n_interior + 1,) + vk.shape[1:], dtype=vk.dtype)
        out[_keep(system)] = vk
        if system.n_rotation:
            rhs = np.asarray(self.b_rk @ vk)
            if np.iscomplexobj(rhs):
                sol = self.lu.solve(np.ascontiguousarray(rhs.real)) + 1j * self.lu.solve(
                    np.ascontiguousarray(rhs.imag))
            else:
                sol = self.lu.solve(np.ascontiguousarray(rhs))
            out[system.rotation_slice] = -sol
        return out


def _to_bordered(system: LinearSystem, vk: np.ndarray) -> np.ndarray:
    return _RotationRestorer(system)(vk)


def _condensed_damping_operator(system: LinearSystem) -> spla.LinearOperator:
    """S as an operator: ``S x = (B_bordered (x, phi(x)))_k`` with the rotations restored.

    Exact because the rotational rows of ``B_bordered (x, phi(x))`` vanish by
    construction of ``phi``; same S as :func:`pipeline.matrices.condensed_damping_operator`,
    but with a minimum-degree (``MMD_AT_PLUS_A``) LU of the rotational block,
    ~2x less fill and solve time than COLAMD at N = 16384 (and block solves).
    """
    if not system.n_rotation:
        return condensed_damping_operator(system)
    restore = _RotationRestorer(system)
    bb = system.bordered_damping()
    keep = _keep(system)
    b_k = bb[keep].tocsr()  # rows k, all bordered columns
    n = keep.size

    def apply(x):
        x = np.asarray(x)
        return np.asarray(b_k @ restore(x.reshape(n, -1))).reshape(x.shape)

    return spla.LinearOperator((n, n), matvec=apply, matmat=apply, rmatvec=apply, dtype=float)


def _relative_displacement_operators(system: LinearSystem):
    """Sparse maps from condensed vectors to per-contact ``Delta u_par`` and ``Delta u_perp``.

    ``Delta u = u_j - u_i + gamma E r_ij`` (eqn:V), grounded particle 0 has
    ``u = 0``; rotations do not enter either component.
    """
    g = system.geometry
    n = system.n_particles
    i = np.asarray(g.i, dtype=np.int64)
    j = np.asarray(g.j, dtype=np.int64)
    rij = np.asarray(g.rij, dtype=float).reshape(-1, 2)
    dist = np.asarray(g.distance, dtype=float)
    nrm = rij / dist[:, None]
    tng = np.stack([-nrm[:, 1], nrm[:, 0]], axis=1)
    erij = rij * np.array([0.5, -0.5])
    m = i.size
    ncols = _n_condensed(system)
    gcol = ncols - 1
    ops = []
    for e in (nrm, tng):
        rows, cols, vals = [], [], []
        for part, sign in ((j, 1.0), (i, -1.0)):
            free = part != system.grounded
            # particle p >= 1 has its displacement at 2 (p - 1) + axis (particle 0 grounded)
            idx = np.where(part > system.grounded, part - 1, part)
            for axis in (0, 1):
                rows.append(np.flatnonzero(free))
                cols.append(2 * idx[free] + axis)
                vals.append(sign * e[free, axis])
        rows.append(np.arange(m))
        cols.append(np.full(m, gcol))
        vals.append(np.sum(e * erij, axis=1))
        ops.append(sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                 shape=(m, ncols)))
    assert n == system.n_particles
    return ops[0], ops[1]


def _diagnostics(system: LinearSystem, s: np.ndarray, vk: np.ndarray):
    """Bordered-matrix checks and per-mode quantities of S-normalised condensed pairs."""
    vb = _to_bordered(system, vk)
    kb = system.bordered_stiffness()
    bb = system.bordered_damping()
    kv = np.asarray(kb @ vb)
    bv = np.asarray(bb @ vb)
    r = kv - bv * s[None, :]
    denom = np.linalg.norm(kv, axis=0) + np.abs(s) * np.linalg.norm(bv, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        residual = np.linalg.norm(r, axis=0) / denom
        vkv = np.einsum("ij,ij->j", vb, kv)
        vbv = np.einsum("ij,ij->j", vb, bv)
        ur = np.abs(s - vkv / vbv) / np.abs(s)
    coupling = system.volume * vk[-1]
    with np.errstate(divide="ignore"):
        eta = vbv / coupling**2
    d_par, d_perp = _relative_displacement_operators(system)
    par2 = np.mean(np.asarray(d_par @ vk) ** 2, axis=0)
    perp2 = np.mean(np.asarray(d_perp @ vk) ** 2, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        gamma_n = np.sqrt(perp2 / par2)
    return dict(residual=residual, ur_residual=ur, shear_coupling=coupling, mode_viscosity=eta,
                nonaffinity=gamma_n, vbv=vbv)


# ---------------------------------------------------------------------------------------------
# solvers


def _dense_pencil(system: LinearSystem):
    """Dense (K_kk, S); S as in :meth:`LinearSystem.condensed_damping`, built with sparse solves.

    ``S = B_kk - B_k,phi (B_phi,phi^-1 B_phi,k)``: one sparse LU of the
    rotational block and a sparse-times-dense product (O(N'^2) work instead of
    the O(N'^3) of dense Cholesky solves).
    """
    k = system.condensed_stiffness().toarray()
    bb = system.bordered_damping()
    keep = _keep(system)
    s = bb[keep][:, keep].toarray()
    if system.n_rotation:
        restore = _RotationRestorer(system)
        b_rk = restore.b_rk
        x = restore.lu.solve(np.asarray(b_rk.toarray()))
        s -= np.asarray(b_rk.T @ x)
        s = 0.5 * (s + s.T)
    return k, s


def _solve_dense(system: LinearSystem, driver: str = "gvd"):
    _check_dense_size(system, "the dense eigensolver", "method='lobpcg' or 'shift-invert' with k")
    k, s = _dense_pencil(system)
    try:
        w, v = scipy.linalg.eigh(k, s, driver=driver, overwrite_a=True, overwrite_b=True, check_finite=False)
    except np.linalg.LinAlgError as exc:
        raise SolverError(
            f"dense generalized eigh failed ({exc}): the condensed damping S is not positive definite "
            f"(floppy contact network or an unjammed packing)"
        ) from None
    return w, v, 0, {"driver": driver}


class _BorderedStiffnessSolve:
    """x = K_kk^-1 b with one sparse LU of the grounded block K_uu and the strain as a dense border."""

    def __init__(self, system: LinearSystem):
        nd = system.n_displacement
        k_uu = system.stiffness[:nd, :nd].tocsc()
        try:
            self.lu = spla.splu(k_uu, **_LU_OPTIONS)
        except RuntimeError as exc:
            raise SolverError(f"sparse LU of K_uu failed ({exc}): K is singular (floppy modes or an "
                              f"unjammed packing); shift-invert around 0 needs an invertible K") from None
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


def _solve_shift_invert(system: LinearSystem, k: int, tol: float, maxiter, seed, ncv=None):
    n = _n_condensed(system)
    kinv = _BorderedStiffnessSolve(system)
    s_op = _condensed_damping_operator(system)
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
    try:
        w, v = spla.eigsh(kk, k=k, M=s_op, sigma=0.0, which="LM", OPinv=opinv, v0=v0, ncv=ncv,
                          tol=tol * 1e-2, maxiter=maxiter if maxiter is not None else max(300, 10 * n // max(ncv, 1)))
    except spla.ArpackNoConvergence as exc:
        raise ConvergenceError(
            f"shift-invert Lanczos (ARPACK) did not converge: {len(exc.eigenvalues)} of {k} eigenrates "
            f"after {counter[0]} operator applications; raise maxiter or use method='dense'"
        ) from None
    order = np.argsort(w)
    return w[order], v[:, order], counter[0], {"ncv": int(ncv)}


def _lobpcg_preconditioner(system: LinearSystem, shift: float, scale: np.ndarray):
    """Preconditioner of the Jacobi-scaled pencil: T ~ (D K_kk D)^-1, D = diag(scale)."""
    import pyamg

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


def _solve_lobpcg(system: LinearSystem, k: int, tol: float, maxiter, seed, guard=None, shift=0.0,
                  rounds: int = 6):
    n = _n_condensed(system)
    if guard is None:
        guard = max(4, min(k, 20))
    m = k + guard
    if 5 * m > n:
        raise InputError(
            f"lobpcg with a block of {m} vectors needs at least {5 * m} condensed DOFs, the packing has "
            f"{n}: use method='dense' for this size"
        )
    kk0 = system.condensed_stiffness()
    s_op0 = _condensed_damping_operator(system)
    # Jacobi scaling by diag(B_kk): the strain DOF has B ~ N, the displacements O(1)
    bb = system.bordered_damping()
    keep = _keep(system)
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
    if not np.all(rel[:k] <= 0.5 * tol):
        # LOBPCG stalls at the roundoff floor of its own Gram matrices for rates << 1: finish with
        # block inverse iteration + Rayleigh-Ritz on [V, K^-1 S V] (one sparse LU of K)
        kinv = _BorderedStiffnessSolve(system)
        while polish < 4 and not np.all(rel[:k] <= 0.5 * tol):
            sv = np.asarray(s_op0.matmat(v))
            w, v = _rayleigh_ritz(kk0, s_op0, np.hstack([v, kinv(sv)]), m)
            rel = _condensed_residual(kk0, s_op0, w, v)
            polish += 1
    return w[:k], v[:, :k], total, {
        "block": m, "amg_levels": levels, "rounds": history, "shift": shift, "preconditioner": "amg",
        "polish_sweeps": polish}


def _rayleigh_ritz(kk, s_op, basis, m):
    """m smallest Ritz pairs of (K, S) on span(basis), S-orthonormal."""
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
    sv = np.asarray(s_op.matmat(v)) if hasattr(s_op, "matmat") else np.asarray(s_op @ v)
    r = kv - sv * w[None, :]
    return np.linalg.norm(r, axis=0) / (np.linalg.norm(kv, axis=0) + np.abs(w) * np.linalg.norm(sv, axis=0))


def _check_k(k, n_total):
    if k is None:
        return None
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise InputError(f"k (number of slowest modes) must be a positive integer, got {k!r}")
    if k > n_total:
        raise InputError(f"k = {k} exceeds the number of relaxational modes 2N'-1 = {n_total}")
    return int(k)


def relaxational_modes(
    system: LinearSystem,
    *,
    k: int | None = None,
    method: str | None = None,
    tol: float | None = None,
    maxiter: int | None = None,
    seed: int = 0,
    driver: str = "gvd",
    lobpcg_shift: float = 0.0,
    ncv: int | None = None,
) -> Modes:
    """Eigenrates and modes of eqn:geneigprob (see the module docstring).

    Parameters
    ----------
    system : LinearSystem
        From :func:`pipeline.matrices.linear_system`.
    k : int, optional
        Number of slowest modes; None = all ``2N' - 1`` (dense).
    method : {"dense", "lobpcg", "shift-invert"}, optional
        Default: ``dense`` if ``k`` is None, else ``shift-invert`` (5-100x
        faster than ``lobpcg`` at equal accuracy in ``results/benchmarks/modes.json``:
        scipy's LOBPCG stalls when rates are << 1).  ``dense`` with
        ``k`` returns the k slowest of the full decomposition.
    tol : float, optional
        Largest accepted relative eigen-residual
        ``||K v - s B v|| / (||K v|| + |s| ||B v||)`` of every returned pair
        (default 1e-8).
    maxiter : int, optional
        LOBPCG iterations per round (default 500) or ARPACK restarts.
    seed : int
        Seed of the random starting block (numpy Generator).
    driver : str
        LAPACK driver of the dense solve (``gvd``; ``gv``/``gvx`` are much slower).
    lobpcg_shift : float
        Preconditioner matrix ``K_uu + shift B_uu`` (use > 0 if K is indefinite).
    ncv : int, optional
        ARPACK basis size (default ``max(2k+1, k+32)``).

    Returns
    -------
    Modes

    Raises
    ------
    InputError
        Bad k, method or tol.
    SolverError
        Dense beyond the size limit, singular S (or singular K for shift-invert).
    ConvergenceError
        A returned pair misses ``tol``.
    """
    t0 = time.perf_counter()
    system = _check_system(system)
    n_total = _n_condensed(system)
    k = _check_k(k, n_total)
    if method is None:
        method = "dense" if k is None else "shift-invert"
    if method not in MODE_METHODS:
        raise InputError(f"unknown eigensolver {method!r}; choose one of {', '.join(MODE_METHODS)}")
    if k is None and method != "dense":
        raise InputError(f"method {method!r} computes the k slowest modes: pass k (or use method='dense')")
    if tol is None:
        tol = _DEFAULT_TOL[method]
    if not (isinstance(tol, (int, float)) and np.isfinite(tol) and 0 < tol < 1):
        raise InputError(f"tol must be in (0, 1), got {tol!r}")
    if method == "shift-invert" and k is not None and k >= n_total - 1:
        raise InputError(f"shift-invert needs k < 2N'-2 = {n_total - 1}; use method='dense' for all modes")

    if method == "dense":
        w, v, its, info = _solve_dense(system, driver=driver)
        if k is not None:
            w, v = w[:k], v[:, :k]
    elif method == "shift-invert":
        w, v, its, info = _solve_shift_invert(system, k, tol, maxiter, seed, ncv=ncv)
    else:
        w, v, its, info = _solve_lobpcg(system, k, tol, maxiter, seed, shift=lobpcg_shift)
    if not np.all(np.isfinite(w)):
        raise SolverError(f"{method} eigensolver returned non-finite eigenrates")

    d = _diagnostics(system, w, v)
    # S-normalise (dense eigh already is; iterative solvers to rounding), sign fixed by v_gamma >= 0;
    # residuals, eta_n and Gamma_n are invariant under v -> c v, the coupling scales with c
    factor = np.where(v[-1] < 0, -1.0, 1.0) / np.sqrt(d["vbv"])
    v = v * factor[None, :]
    d["shear_coupling"] = d["shear_coupling"] * factor
    bad = np.flatnonzero(~(d["residual"] <= tol))
    if bad.size:
        raise ConvergenceError(
            f"{method}: {bad.size} of {w.size} eigenpairs miss the relative residual tolerance {tol:.1e} "
            f"(worst {np.nanmax(d['residual']):.2e} at s = {w[bad[0]]:.3e}); "
            + ("raise maxiter" if method != "dense" else "the pencil is ill-conditioned")
        )
    n_neg = int(np.sum(w <= 0))
    if n_neg:
        msg = (f"{n_neg} non-positive eigenrates (slowest {w[0]:.3e}): the packing is unstable "
               f"(prestress={system.prestress})")
        logger.warning(msg)
        warnings.warn(msg, JamrheoWarning, stacklevel=2)
        info["n_unstable"] = n_neg
    wall = time.perf_counter() - t0
    logger.info("%d eigenrates by %s in %.3g s (slowest %.3e, worst residual %.2e)",
                w.size, method, wall, w[0], float(np.max(d["residual"])))
    return Modes(
        eigenrate=w, vectors=v, shear_coupling=d["shear_coupling"], mode_viscosity=d["mode_viscosity"],
        nonaffinity=d["nonaffinity"], ur_residual=d["ur_residual"], residual=d["residual"],
        method=method, iterations=int(its), wall_time=wall, n_modes_total=n_total, info=info,
    )


# ---------------------------------------------------------------------------------------------
# spectral G*


def compliance_from_modes(modes: Modes, omega, volume: float) -> np.ndarray:
    """J*(omega) of eqn:J from (a subset of) modes: ``(1/Omega) sum 1/(eta_n (s_n + i omega))``."""
    w = np.atleast_1d(np.asarray(omega, float))
    weight = modes.shear_coupling**2 / (volume * _vbv_of(modes))
    return (weight[None, :] / (modes.eigenrate[None, :] + 1j * w[:, None])).sum(axis=1)


def _vbv_of(modes: Modes) -> np.ndarray:
    return modes.mode_viscosity * modes.shear_coupling**2


def spectral_complex_shear_modulus(system: LinearSystem, omega, *, modes: Modes | None = None):
    """G*(omega) = 1/J*(omega) from all modes (eqn:J; the series Kelvin-Voigt circuit).

    Parameters
    ----------
    system : LinearSystem
    omega : array_like
        Frequencies > 0.
    modes : Modes, optional
        All ``2N' - 1`` modes of ``system`` (e.g. from :func:`relaxational_modes`
        with ``method="dense"``), to reuse one decomposition; computed if None.

    Returns
    -------
    modulus : (F,) complex128
        G*(omega).
    residual : (F,) float64
        ``||A x + a|| / ||a||`` of the strain-controlled bordered system that
        :mod:`pipeline.response` reports for every method (``A = K + i omega B``
        over the interior DOFs, ``a = k_s + i omega b_s``, gamma = 1), with
        ``x`` the modal field ``Q(omega) = sum_n v_n <v_n|sigma_hat> / (s_n + i omega)``
        rescaled to gamma = 1, rotations restored: the proof that the mode sum
        solves eqn:osc_eom.  (The tuple is what
        :func:`pipeline.response.complex_shear_modulus` with ``method="spectral"``
        unpacks into its :class:`~pipeline.response.ShearModulusResult`.)

    Raises
    ------
    SolverError
        N' above the dense limit (use the sparse G* methods), singular S.
    """
    system = _check_system(system)
    from pipeline.response import _check_omega

    omega = _check_omega(omega)
    if modes is None:
        _check_dense_size(system, "spectral G*", "method='direct', 'amg' or 'krylov'")
        w, v, _, _ = _solve_dense(system)
    else:
        if len(modes) != _n_condensed(system):
            raise InputError(f"spectral G* needs all {_n_condensed(system)} modes, got {len(modes)}")
        w, v = modes.eigenrate, modes.vectors
    coupling = system.volume * v[-1]
    # J* = (1/Omega) sum c_n^2 / (s_n + i omega), S-normalised v
    denom = w[:, None] + 1j * omega[None, :]
    coeff = coupling[:, None] / denom  # (modes, F): modal amplitudes at sigma = 1
    j_star = (coupling[:, None] * coeff).sum(axis=0) / system.volume
    g_star = 1.0 / j_star
    # residual: Q = V C in the bordered layout, rescaled to gamma = 1
    q = _to_bordered(system, v.astype(complex) @ coeff)
    q = q / q[-1][None, :]
    kq = system.bordered_stiffness() @ q
    bq = system.bordered_damping() @ q
    n = system.n_interior
    r = kq[:n] + 1j * omega[None, :] * bq[:n]
    a = system.stiffness_strain[:, None] + 1j * omega[None, :] * system.damping_strain[:, None]
    residual = np.linalg.norm(r, axis=0) / np.linalg.norm(a, axis=0)
    return g_star, residual


# ---------------------------------------------------------------------------------------------
# dataset


def modes_dataset(packing, *, beta: float, prestress: bool = False, k: int | None = None,
                  method: str | None = None, tol: float | None = None, seed: int = 0):
    """Relaxational modes of one packing as an xarray Dataset (the ``modes`` CLI contract).

    Parameters
    ----------
    packing : Packing or ContactGeometry
        Rattlers are removed first.
    beta : float
        Damping ratio ``b_perp / b_par >= 0``.
    prestress : bool
        Pre-stress term of eqn:V.
    k, method, tol, seed :
        Passed to :func:`relaxational_modes`.

    Returns
    -------
    xarray.Dataset
        Coordinate ``mode`` (0 = slowest); float64 ``eigenrate``,
        ``mode_viscosity``, ``shear_coupling``, ``nonaffinity``, ``residual``,
        ``ur_residual`` (mode); attributes ``method, beta, prestress,
        n_particles`` (after rattler removal), ``n_rattlers``, ``delta_z``
        (``z - 4`` over the non-rattlers, the paper's Delta z = z - z_c, as in
        :func:`pipeline.packing.describe_packing` and ``response_dataset``; it can be
        slightly negative at finite N, where z_iso = 4 - 2/N'),
        ``pressure, n_modes_total, iterations, wall_time``.
    """
    import xarray as xr


    system = linear_system(packing, beta=beta, prestress=prestress)
    n_total = getattr(packing, "n_particles", system.n_particles)
    n_total = int(n_total() if callable(n_total) else n_total)
    n_rattlers = n_total - system.n_particles
    logger.info("removed %d rattlers: %d of %d particles remain", n_rattlers, system.n_particles, n_total)
    modes = relaxational_modes(system, k=k, method=method, tol=tol, seed=seed)
    pressure = getattr(packing, "pressure", None)
    mode = np.arange(len(modes), dtype=np.int64)

    def var(values, units, long_name):
        return ("mode", np.asarray(values, dtype=np.float64), {"units": units, "long_name": long_name})

    return xr.Dataset(
        {
            "eigenrate": var(modes.eigenrate, "1/tau0", "relaxation rate s_n of (K + s B) v = 0"),
            "mode_viscosity": var(modes.mode_viscosity, "k tau0",
                                  "mode viscosity eta_n = k <s_n|B|s_n> / |<s_n|sigma_hat>|^2"),
            "shear_coupling": var(modes.shear_coupling, "L^2 (B-normalised mode)",
                                  "coupling to shear <s_n|sigma_hat>"),
            "nonaffinity": var(modes.nonaffinity, "1",
                               "non-affinity Gamma_n = sqrt(mean (Delta u_perp)^2 / mean (Delta u_par)^2)"),
            "residual": var(modes.residual, "1", "relative eigen-residual ||K v - s B v|| / (||K v|| + s ||B v||)"),
            "ur_residual": var(modes.ur_residual, "1", "relative deviation of s_n from <K>/<B> (eq. UR)"),
        },
        coords={"mode": ("mode", mode, {"units": "1", "long_name": "mode index, slowest first"})},
        attrs={
            "method": modes.method, "beta": float(beta), "prestress": int(bool(prestress)),
            "n_particles": int(system.n_particles), "n_rattlers": int(n_rattlers),
            "delta_z": system.delta_z,
            "pressure": float(pressure) if pressure is not None else float("nan"),
            "n_modes_total": int(modes.n_modes_total), "iterations": int(modes.iterations),
            "wall_time": float(modes.wall_time),
        },
    )


__all__.append("compliance_from_modes")
