"""Complex shear modulus G*(omega) of one packing (paper eqn:Gstar, eqn:osc_eom).

For a stress oscillating at frequency omega the DOFs solve
``(K + i omega B) Q = sigma sigma_hat`` (eqn:osc_eom) and
``G* = sigma / gamma``.  With the strain kept as a border of the reduced
system (:class:`pipeline.matrices.LinearSystem`), and ``gamma = 1``::

    A(omega) x = -a(omega),   A = K + i omega B,  a = k_s + i omega b_s
    G*(omega) = (c(omega) + a(omega)^T x) / Omega,   c = k_c + i omega b_c

``A`` is complex symmetric (not Hermitian); ``e^{-i pi/4} A`` has positive
definite Hermitian part ``(K + omega B)/sqrt 2`` once the translations are
removed, so LU without pivoting is stable.  The residual reported for every
method and frequency is the relative residual of the system actually solved,
``||A x + a|| / ||a||``, computed with the sparse matrices (never a solver's
internal estimate).

Methods
-------
``direct``
    Sparse LU (SuperLU, ``permc_spec="MMD_AT_PLUS_A"``, ``"COLAMD"`` above
    2e4 DOFs, ``diag_pivot_thresh=0``, ``SymmetricMode``) of ``A(omega)`` per frequency, one step of iterative
    refinement; the fill-reducing ordering of the first frequency is reused
    for the others (same sparsity pattern).  The reference method.
``amg``
    GMRES on the complex system, preconditioned by a smoothed-aggregation
    pyamg V-cycle of the real SPD matrix ``K + omega B`` (cycled separately on
    real and imaginary parts; near-null-space candidates: the two rigid
    translations, and for beta > 0 the uniform rotation); a new hierarchy per
    frequency.  With the exact inverse of that matrix the preconditioned
    spectrum lies on the segment [1, i]; the V-cycle is much weaker near
    jamming (~200 GMRES steps at low omega, N = 1024, p = 1e-3; see the
    benchmark).  GMRES is restarted from its iterate while the true
    residual misses ``tol``; non-convergence is detected on the true residual.
``krylov``
    Adaptive block rational Krylov (moment matching) from real shifts:
    one real SPD LU ``K + sigma_j B`` per shift, a real orthonormal basis
    ``V`` of ``(K + sigma_j B)^-1 [k_s, b_s]`` and its continuation by
    ``(K + sigma_j B)^-1 B``, and G* at every frequency from the Galerkin
    projection of the bordered system (exact at the shifts, variational
    elsewhere).  Shifts are opened or extended greedily where the true
    residual is worst until every residual is below ``tol``
    (:func:`_solve_krylov`).  Fastest method in the benchmark at every size.
``spectral``
    Generalised eigendecomposition and the Kelvin-Voigt series (eqn:J),
    implemented by :func:`pipeline.modes.spectral_complex_shear_modulus`.
``auto``
    The fastest method accurate on the benchmark for this size (see
    :func:`choose_method`).

Closed-form limits (:func:`quasistatic_limits`, :func:`high_frequency_limits`)
follow from the block structure.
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

from pipeline.errors import InputError, JamrheoWarning, SolverError
from pipeline.matrices import LinearSystem, linear_system

logger = logging.getLogger(__name__)

__all__ = [
    "METHODS",
    "ShearModulusResult",
    "complex_shear_modulus",
    "quasistatic_limits",
    "high_frequency_limits",
    "response_dataset",
    "choose_method",
    "frequency_grid",
]

METHODS = ("direct", "amg", "krylov", "spectral", "auto")
_ON_FAILURE = ("fallback", "raise", "fail")
_LU_OPTIONS = dict(permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
_COLAMD_ABOVE = 20000


@dataclasses.dataclass
class ShearModulusResult:
    """G*(omega) with per-frequency diagnostics.

    Attributes
    ----------
    omega : (F,) float64
        Angular frequencies (units 1/tau0).
    modulus : (F,) complex128
        G* = G' + i G'' (units k, per unit length in 2d).
    residual : (F,) float64
        ``||A x + a|| / ||a||`` of the system solved at each frequency.
    iterations : (F,) int64
        Krylov iterations (GMRES steps for ``amg``, basis size for ``krylov``,
        0 for ``direct``/``spectral``).
    method : (F,) str
        Method that produced each value (``direct`` after a fallback).
    fallback : (F,) bool
        True where the requested iterative method failed and ``direct`` was used.
    requested : str
        The method asked for (``auto`` resolved to its choice).
    wall_time : float
        Seconds spent.
    info : dict
        Method details (shifts used by ``krylov``, failure messages, ...).
    """

    omega: np.ndarray
    modulus: np.ndarray
    residual: np.ndarray
    iterations: np.ndarray
    method: np.ndarray
    fallback: np.ndarray
    requested: str
    wall_time: float = 0.0
    info: dict = dataclasses.field(default_factory=dict)

    @property
    def storage_modulus(self) -> np.ndarray:
        """G'(omega)."""
        return self.modulus.real

    @property
    def loss_modulus(self) -> np.ndarray:
        """G''(omega)."""
        return self.modulus.imag


# ----------------------------------------------------------------------------------------------
# helpers


def _check_omega(omega) -> np.ndarray:
    try:
        w = np.atleast_1d(np.asarray(omega, dtype=float))
    except (TypeError, ValueError):
        raise InputError(f"omega must be an array of numbers, got {omega!r}") from None
    if w.ndim != 1 or w.size == 0:
        raise InputError("omega must be a non-empty 1-d array of frequencies")
    if not np.all(np.isfinite(w)) or np.any(w <= 0):
        bad = w[~(np.isfinite(w) & (w > 0))]
        raise InputError(f"frequencies must be finite and > 0, got {bad[0]!r}")
    return w


def frequency_grid(omega_min, omega_max, n_omega) -> np.ndarray:
    """Log-spaced grid of ``n_omega`` frequencies from ``omega_min`` to ``omega_max`` (inclusive)."""
    try:
        lo, hi = float(omega_min), float(omega_max)
    except (TypeError, ValueError):
        raise InputError("omega_min and omega_max must be numbers") from None
    if isinstance(n_omega, bool) or int(n_omega) != n_omega or int(n_omega) < 1:
        raise InputError(f"n_omega must be a positive integer, got {n_omega!r}")
    n_omega = int(n_omega)
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo <= 0:
        raise InputError(f"omega_min must be finite and > 0, got {omega_min}")
    if n_omega == 1:
        if hi != lo:
            raise InputError("with n_omega = 1, omega_min and omega_max must be equal")
        return np.array([lo])
    if hi <= lo:
        raise InputError(f"omega_max ({omega_max}) must exceed omega_min ({omega_min})")
    return np.geomspace(lo, hi, n_omega)


def _blocks(system: LinearSystem):
    return (
        system.stiffness.tocsc(),
        system.damping.tocsc(),
        system.stiffness_strain,
        system.damping_strain,
        system.stiffness_corner,
        system.damping_corner,
    )


def _splu(matrix, what, order=None):
    """SuperLU factorisation without pivoting (SymmetricMode), optionally reusing an ordering.

    ``order`` (from a previous :class:`_LU` with the same sparsity pattern)
    skips the MMD ordering: the matrix is permuted symmetrically and
    factorised in natural order, which gives the same factors.
    """
    return _LU(matrix, what, order)


class _LU:
    def __init__(self, matrix, what, order=None):
        a = sp.csc_matrix(matrix)
        try:
            if order is None:
                # MMD_AT_PLUS_A gives the least fill, but above ~2e4 DOFs its factors have small
                # supernodes: COLAMD factorises 3x faster at N = 16384 (1.4 s vs 4.1 s, real)
                spec = "COLAMD" if a.shape[0] > _COLAMD_ABOVE else _LU_OPTIONS["permc_spec"]
                self.lu = spla.splu(a, **dict(_LU_OPTIONS, permc_spec=spec))
                self.order = np.argsort(self.lu.perm_c)  # symmetric fill-reducing order, reusable
                self.q = None
            else:
                self.order = order
                self.q = order
                opts = dict(_LU_OPTIONS, permc_spec="NATURAL")
                self.lu = spla.splu(a[order][:, order].tocsc(), **opts)
        except RuntimeError as exc:
            raise SolverError(f"sparse LU of {what} failed ({exc}): the system is singular "
                              f"(floppy modes or an unjammed packing)") from None

    def solve(self, rhs):
        if self.q is None:
            return self.lu.solve(rhs)
        sol = self.lu.solve(rhs[self.q])
        out = np.empty_like(sol)
        out[self.q] = sol
        return out


def _finite(x, what):
    if not np.all(np.isfinite(x)):
        raise SolverError(f"{what} produced non-finite values (singular or badly conditioned system)")
    return x


def _relres(k, b, ks, bs, w, x):
    a = ks + 1j * w * bs
    r = k @ x + 1j * w * (b @ x) + a
    return float(np.linalg.norm(r) / np.linalg.norm(a))


def _gstar(kc, bc, ks, bs, w, x, volume):
    a = ks + 1j * w * bs
    return (kc + 1j * w * bc + a @ x) / volume


# ----------------------------------------------------------------------------------------------
# direct


def _direct_one(k, b, ks, bs, w, order=None):
    a_mat = (k + 1j * w * b).tocsc()
    lu = _splu(a_mat, f"K + i omega B at omega = {w:g}", order)
    rhs = -(ks + 1j * w * bs)
    x = lu.solve(rhs)
    x = x + lu.solve(rhs - a_mat @ x)  # one step of iterative refinement
    return _finite(x, f"direct solve at omega = {w:g}"), lu.order


def _solve_direct(system, omega):
    k, b, ks, bs, kc, bc = _blocks(system)
    out = np.empty(omega.size, complex)
    res = np.empty(omega.size)
    order = None  # the sparsity pattern of K + i omega B is the same for every omega > 0
    for n, w in enumerate(omega):
        x, order = _direct_one(k, b, ks, bs, w, order)
        out[n] = _gstar(kc, bc, ks, bs, w, x, system.volume)
        res[n] = _relres(k, b, ks, bs, w, x)
    return out, res, np.zeros(omega.size, np.int64)


# ----------------------------------------------------------------------------------------------
# amg


def _candidates(system):
    nd = system.n_displacement
    cand = np.zeros((system.n_interior, 3 if system.n_rotation else 2))
    cand[0:nd:2, 0] = 1.0
    cand[1:nd:2, 1] = 1.0
    if system.n_rotation:
        cand[system.rotation_slice, 2] = 1.0
    return cand


def _amg_one(k, b, ks, bs, w, cand, tol, maxiter, restart):
    import pyamg

    real = (k + w * b).tocsr()
    ml = pyamg.smoothed_aggregation_solver(real, B=cand, symmetry="hermitian", max_coarse=300,
                                         coarse_solver="splu")
    prec_real = ml.aspreconditioner(cycle="V")

    def prec(r):
        r = np.asarray(r).reshape(-1)
        return prec_real @ np.ascontiguousarray(r.real) + 1j * (prec_real @ np.ascontiguousarray(r.imag))

    n = real.shape[0]
    m_op = spla.LinearOperator((n, n), matvec=prec, dtype=complex)
    a_mat = (k + 1j * w * b).tocsr()
    rhs = -(ks + 1j * w * bs)
    count = [0]

    def cb(_):
        count[0] += 1

    # GMRES stops on its (preconditioned) estimate; restart from x while the true residual
    # misses tol and the iteration budget maxiter * restart is not used up
    x = np.zeros(n, complex)
    rnorm = np.linalg.norm(rhs)
    info = 0
    for _ in range(3):
        left = maxiter * restart - count[0]
        if left <= 0:
            break
        x, info = spla.gmres(a_mat, rhs, x0=x, rtol=0.1 * tol, atol=0.0, restart=min(restart, left),
                             maxiter=max(1, left // restart), M=m_op, callback=cb, callback_type="pr_norm")
        if not np.all(np.isfinite(x)) or np.linalg.norm(a_mat @ x - rhs) <= tol * rnorm:
            break
    return x, int(info), count[0], len(ml.levels)


def _solve_amg(system, omega, tol, maxiter, restart):
    k, b, ks, bs, kc, bc = _blocks(system)
    cand = _candidates(system)
    out = np.empty(omega.size, complex)
    res = np.empty(omega.size)
    its = np.zeros(omega.size, np.int64)
    ok = np.ones(omega.size, bool)
    msgs = {}
    for n, w in enumerate(omega):
        x, info, it, _ = _amg_one(k, b, ks, bs, w, cand, tol, maxiter, restart)
        its[n] = it
        if not np.all(np.isfinite(x)):
            ok[n] = False
            msgs[float(w)] = "non-finite iterate"
            res[n] = np.inf
            out[n] = 0.0
            continue
        res[n] = _relres(k, b, ks, bs, w, x)
        out[n] = _gstar(kc, bc, ks, bs, w, x, system.volume)
        if res[n] > tol:
            ok[n] = False
            msgs[float(w)] = f"GMRES info {info} after {it} iterations, residual {res[n]:.2e} > tol {tol:.1e}"
    return out, res, its, ok, msgs


# ----------------------------------------------------------------------------------------------
# rational Krylov


class _Basis:
    """Growing orthonormal real basis V with K V, B V and the projections V^T K V, V^T B V."""

    def __init__(self, k, b, ks, bs, capacity=64):
        self.k, self.b, self.ks, self.bs = k, b, ks, bs
        n = k.shape[0]
        self.m = 0
        self.v = np.empty((n, capacity))
        self.kv = np.empty((n, capacity))
        self.bv = np.empty((n, capacity))
        self.kr = np.empty((capacity, capacity))
        self.br = np.empty((capacity, capacity))

    def _grow(self, need):
        cap = self.v.shape[1]
        if need <= cap:
            return
        new = max(need, 2 * cap)
        for name in ("v", "kv", "bv"):
            arr = np.empty((self.v.shape[0], new))
            arr[:, : self.m] = getattr(self, name)[:, : self.m]
            setattr(self, name, arr)
        for name in ("kr", "br"):
            arr = np.empty((new, new))
            arr[: self.m, : self.m] = getattr(self, name)[: self.m, : self.m]
            setattr(self, name, arr)

    def extend(self, block, drop=1e-13):
        """Orthonormalise the columns of ``block`` against V (block CGS, twice) and append them.

        Columns whose remainder is below ``drop`` of their norm are dropped
        (rank-revealing pivoted QR of the remainder).  Returns the new
        orthonormal columns (possibly none).
        """
        w = np.array(block, dtype=float, copy=True).reshape(block.shape[0], -1)
        norms0 = np.linalg.norm(w, axis=0)
        keep = norms0 > 0
        w, norms0 = w[:, keep], norms0[keep]
        if w.shape[1] == 0:
            return w
        w /= norms0
        v = self.v[:, : self.m]
        for _ in range(2):
            if self.m:
                w -= v @ (v.T @ w)
        q, r, _ = scipy.linalg.qr(w, mode="economic", pivoting=True)
        rank = int(np.sum(np.abs(np.diag(r)) > drop))
        if rank == 0:
            return w[:, :0]
        q = q[:, :rank]
        m0, m1 = self.m, self.m + rank
        self._grow(m1)
        self.v[:, m0:m1] = q
        kq = np.asarray(self.k @ q)
        bq = np.asarray(self.b @ q)
        self.kv[:, m0:m1] = kq
        self.bv[:, m0:m1] = bq
        vall = self.v[:, :m1]
        proj = vall.T @ np.hstack([kq, bq])
        kr_new, br_new = proj[:, :rank], proj[:, rank:]
        self.kr[:m1, m0:m1] = kr_new
        self.kr[m0:m1, :m1] = kr_new.T
        self.br[:m1, m0:m1] = br_new
        self.br[m0:m1, :m1] = br_new.T
        self.m = m1
        return q

    def residuals(self, omega, y, ks, bs):
        """True ||A(omega) V y + a(omega)|| for each column of y (m, F), from the stored K V and B V."""
        m = self.m
        kv, bv = self.kv[:, :m], self.bv[:, :m]
        yr, yi = np.ascontiguousarray(y.real), np.ascontiguousarray(y.imag)
        kyr, kyi, byr, byi = kv @ yr, kv @ yi, bv @ yr, bv @ yi
        re = kyr - omega[None, :] * byi + ks[:, None]
        im = kyi + omega[None, :] * byr + omega[None, :] * bs[:, None]
        return np.sqrt(np.sum(re * re, axis=0) + np.sum(im * im, axis=0))


def _solve_krylov(system, omega, tol, depth=2, max_shifts=24, max_basis=800, spacing=30.0,
                  n_initial=1):
    """Adaptive rational Krylov (see the module docstring).

    Each shift sigma carries a block Krylov sequence: its first block is
    ``(K + sigma B)^-1 [k_s, b_s]``, each further block
    ``(K + sigma B)^-1 B`` applied to the newest orthonormalised columns of
    that shift (so the sequence does not collapse onto the dominant
    eigenvectors).  Greedy loop: the Galerkin-projected bordered system is
    solved for every frequency at once (eigendecomposition of the small
    pencil), and the true residual ``||K V y + i omega B V y + a||`` is
    evaluated for the frequencies not yet converged (for all of them before
    returning); while some exceed ``tol``, a new real shift is opened at the
    worst frequency if no shift lies within a factor ``spacing``, else every
    shift nearest to an unconverged frequency is extended.
    """
    k, b, ks, bs, kc, bc = _blocks(system)
    vol = system.volume
    lo, hi = float(omega.min()), float(omega.max())
    shifts = {}  # shift -> [lu, newest orthonormal columns or None]
    rhs0 = np.column_stack([ks, bs])
    basis = _Basis(k, b, ks, bs)

    def extend(s, steps):
        total = 0
        for _ in range(steps):
            lu, last = shifts[s]
            block = lu.solve(rhs0) if last is None else lu.solve(np.asarray(b @ last))
            q = basis.extend(block)
            if q.shape[1] == 0:
                break
            total += q.shape[1]
            shifts[s][1] = q
        return total

    order = [None]

    def add_shift(s):
        lu = _splu((k + s * b).tocsc(), f"K + sigma B at sigma = {s:g}", order[0])
        order[0] = lu.order
        shifts[s] = [lu, None]
        return extend(s, depth)

    initial = np.geomspace(lo, hi, n_initial + 2)[1:-1] if hi > lo else [lo]
    for s in initial:
        add_shift(float(s))
    n_rounds = 0
    a_norm = np.sqrt(ks @ ks + omega**2 * (bs @ bs))  # ||a(omega)||, a = k_s + i omega b_s real parts
    res = np.full(omega.size, np.inf)
    active = np.ones(omega.size, bool)
    final = True  # True when the residuals about to be computed cover every frequency
    while True:
        n_rounds += 1
        m = basis.m
        v = basis.v[:, :m]
        kr, br = basis.kr[:m, :m], basis.br[:m, :m]
        ksr = v.T @ ks
        bsr = v.T @ bs
        # projected pencil: V^T K V z = lam V^T B V z (B positive definite), so that
        # (kr + i w br)^-1 = Z diag(1 / (lam + i w)) Z^T for every frequency at once
        try:
            lam, z = scipy.linalg.eigh(kr, br, driver="gvd")
            zk, zb = z.T @ ksr, z.T @ bsr
            y = -z @ ((zk[:, None] + 1j * omega[None, :] * zb[:, None]) / (lam[:, None] + 1j * omega[None, :]))
        except np.linalg.LinAlgError:
            mats = kr[None, :, :] + 1j * omega[:, None, None] * br[None, :, :]
            rhs = -(ksr[None, :] + 1j * omega[:, None] * bsr[None, :])
            y = np.linalg.solve(mats, rhs[:, :, None])[:, :, 0].T  # (m, F)
        out = (kc + 1j * omega * bc
               + np.einsum("mf,mf->f", ksr[:, None] + 1j * omega[None, :] * bsr[:, None], y)) / vol
        # true residuals, for the frequencies not yet converged (all of them on the last pass)
        act = np.flatnonzero(active)
        res[act] = basis.residuals(omega[act], y[:, act], ks, bs) / a_norm[act]
        if not np.all(np.isfinite(res[act])):
            raise SolverError("rational Krylov produced non-finite values (singular system)")
        active = res > tol
        if not active.any() and not final:
            final = True  # re-check every frequency with the final basis
            active[:] = True
            continue
        bad = np.flatnonzero(active)
        if bad.size == 0 or m >= max_basis:
            break
        final = False
        keys = np.array(sorted(shifts))
        dist = np.abs(np.log(omega[bad][:, None] / keys[None, :]))
        iw = int(np.argmax(res[bad]))
        if dist[iw].min() > np.log(spacing) and len(shifts) < max_shifts:
            added = add_shift(float(omega[bad][iw]))
        else:
            steps = 2 if res[bad].max() > 1e4 * tol else 1
            added = sum(extend(float(keys[i]), steps) for i in np.unique(np.argmin(dist, axis=1)))
        if added == 0:
            break
    its = np.full(omega.size, basis.m, np.int64)
    ok = res <= tol
    info = {"shifts": sorted(shifts), "basis_size": int(basis.m), "rounds": n_rounds}
    return out, res, its, ok, info


# ----------------------------------------------------------------------------------------------
# dispatch


def choose_method(system: LinearSystem, omega) -> str:
    """The method ``auto`` picks: ``krylov``, except ``direct`` for <= 3 frequencies or tiny systems.

    From ``benchmarks/response_benchmark.py`` (``results/benchmarks/response.json``):
    on 36 frequencies the rational Krylov method was the fastest method
    within 1e-8 of ``direct`` at every size (N = 256 .. 16384), both
    pressures and both beta; one complex LU is cheaper than building a basis
    when only a few frequencies are asked for.
    """
    omega = np.atleast_1d(omega)
    if omega.size <= 3 or system.n_interior < 200:
        return "direct"
    return "krylov"


def complex_shear_modulus(
    system: LinearSystem,
    omega,
    *,
    method: str = "auto",
    tol: float = 1e-10,
    on_failure: str = "fallback",
    maxiter: int = 10,
    restart: int = 100,
    krylov_depth: int = 3,
) -> ShearModulusResult:
    """G*(omega) = sigma / gamma solving eqn:osc_eom (eqn:Gstar).

    Parameters
    ----------
    system : LinearSystem
        From :func:`pipeline.matrices.linear_system`.
    omega : array_like
        Frequencies > 0 (units 1/tau0).
    method : {"auto", "direct", "amg", "krylov", "spectral"}
        See the module docstring.
    tol : float
        Target relative residual ``||A x + a|| / ||a||`` for the iterative
        methods (``amg``, ``krylov``); also the threshold above which any
        method's result counts as failed.
    on_failure : {"fallback", "raise", "fail"}
        What to do where ``amg`` or ``krylov`` do not reach ``tol``: solve
        those frequencies with ``direct`` (recorded in ``fallback``), or
        (``"raise"`` or its CLI synonym ``"fail"``) raise :class:`~pipeline.errors.SolverError`.
    maxiter, restart : int
        GMRES restarts and restart length (``amg``; at most
        ``maxiter * restart`` iterations).
    krylov_depth : int
        Krylov vectors per shift and right-hand side (``krylov``).

    Returns
    -------
    ShearModulusResult

    Raises
    ------
    InputError
        Unknown method, bad ``omega``/``tol``/``on_failure``.
    SolverError
        Singular system, or failure with ``on_failure="raise"``.
    """
    t0 = time.perf_counter()
    omega = _check_omega(omega)
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; choose one of {', '.join(METHODS)}")
    if on_failure not in _ON_FAILURE:
        raise InputError(f"on_failure must be one of {_ON_FAILURE}, got {on_failure!r}")
    if not (isinstance(tol, (int, float)) and np.isfinite(tol) and 0 < tol < 1):
        raise InputError(f"tol must be in (0, 1), got {tol!r}")
    if not isinstance(system, LinearSystem):
        raise InputError(f"expected a LinearSystem (pipeline.matrices.linear_system), got {type(system).__name__}")
    requested = choose_method(system, omega) if method == "auto" else method
    used = np.array([requested] * omega.size, dtype=object)
    fallback = np.zeros(omega.size, bool)
    info: dict = {}
    its = np.zeros(omega.size, np.int64)

    if requested == "direct":
        g, res, its = _solve_direct(system, omega)
        ok = res <= max(tol, 1e-8)
        if not np.all(ok):
            raise SolverError(
                f"direct solve residual {res.max():.2e} exceeds {max(tol, 1e-8):.1e} (ill-conditioned system)"
            )
    elif requested == "spectral":
        try:
            from pipeline.modes import spectral_complex_shear_modulus
        except ImportError:
            raise InputError(
                "method 'spectral' needs pipeline.modes.spectral_complex_shear_modulus, which is not "
                "available yet; use 'direct', 'amg' or 'krylov'"
            ) from None
        g, res = spectral_complex_shear_modulus(system, omega)
        g = np.asarray(g, complex)
        res = np.asarray(res, float)
        ok = res <= max(tol, 1e-8)
        if not np.all(ok):
            msg = f"spectral residual {res.max():.2e} exceeds {max(tol, 1e-8):.1e}"
            if on_failure != "fallback":
                raise SolverError(msg)
            info["failure"] = msg
    else:
        if requested == "amg":
            g, res, its, ok, msgs = _solve_amg(system, omega, tol, maxiter, restart)
            if msgs:
                info["failures"] = msgs
        else:
            g, res, its, ok, kinfo = _solve_krylov(system, omega, tol, depth=krylov_depth)
            info.update(kinfo)
        bad = np.flatnonzero(~ok)
        if bad.size:
            msg = (f"{requested} did not reach tol {tol:.1e} at {bad.size} of {omega.size} frequencies "
                   f"(worst residual {np.max(res[bad]):.2e})")
            if on_failure != "fallback":
                raise SolverError(msg + "; use method='direct' or on_failure='fallback'")
            logger.warning("%s; falling back to direct there", msg)
            info["fallback_reason"] = msg
            gd, rd, _ = _solve_direct(system, omega[bad])
            g[bad], res[bad] = gd, rd
            used[bad] = "direct"
            fallback[bad] = True
    wall = time.perf_counter() - t0
    logger.info("G*(omega) at %d frequencies by %s in %.3g s (max residual %.2e)",
                omega.size, requested, wall, float(np.max(res)))
    return ShearModulusResult(
        omega=omega, modulus=np.asarray(g, complex), residual=np.asarray(res, float),
        iterations=np.asarray(its, np.int64), method=used.astype(str), fallback=fallback,
        requested=requested, wall_time=wall, info=info,
    )


# ----------------------------------------------------------------------------------------------
# limits


def _rotation_minimised(bb, q, system):
    """q^T B q minimised over the rotations (exact Schur complement), q with zero rotations."""
    val = float(q @ (bb @ q))
    if system.n_rotation == 0:
        return val
    rot = np.arange(system.n_displacement, system.n_interior)
    g = np.asarray(bb @ q)[rot]
    b_rr = bb[rot][:, rot]
    lu = _splu(b_rr, "the rotational block of B")
    return val - float(g @ lu.solve(g))


def quasistatic_limits(system: LinearSystem):
    """G0 = lim G' and eta0 = lim G''/omega as omega -> 0.

    ``G0 Omega = k_c - k_u^T K_uu^-1 k_u = Q0^T K Q0`` with the quasistatic
    field ``Q0 = (-K_uu^-1 k_u, gamma = 1)`` (K alone; rotations do not enter
    K).  To first order in omega, ``eta0 Omega = min_theta Q^T B Q`` at
    ``Q = (Q0, theta)``: the dissipation of the quasistatic field with the
    rotations relaxed (the condensed damping S of the module docstring of
    :mod:`pipeline.matrices`).

    Returns
    -------
    G0, eta0 : float
        Units k and k tau0.  ``G0 < 0`` (a packing unstable to shear, possible
        with pre-stress) is returned with a :class:`JamrheoWarning`.
    """
    nd = system.n_displacement
    k_uu = system.stiffness[:nd, :nd]
    k_u = system.stiffness_strain[:nd]
    x0 = _finite(_splu(k_uu, "K_uu (quasistatic limit)").solve(-k_u), "quasistatic solve")
    g0 = (system.stiffness_corner + k_u @ x0) / system.volume
    q = np.zeros(system.n_interior + 1)
    q[:nd] = x0
    q[-1] = 1.0
    eta0 = _rotation_minimised(system.bordered_damping(), q, system) / system.volume
    if g0 <= 0:
        warnings.warn(
            f"quasistatic shear modulus G0 = {g0:.6g} <= 0: the packing is unstable to shear "
            f"(prestress={system.prestress})", JamrheoWarning, stacklevel=2,
        )
    return float(g0), float(eta0)


def high_frequency_limits(system: LinearSystem):
    """G_inf = lim G' and eta_inf = lim G''/omega as omega -> infinity.

    Expanding ``A^-1 = (i omega B + K)^-1`` in 1/omega: the field minimises
    dissipation, ``Q_inf = (-B^-1 b_s, gamma = 1)`` over the interior DOFs
    (rotations included; B is positive definite there), and
    ``eta_inf Omega = b_c - b_s^T B^-1 b_s = Q_inf^T B Q_inf``,
    ``G_inf Omega = Q_inf^T K Q_inf``.  Q_inf is affine only if B does not
    couple the strain to the displacements; at beta = 0 without pre-stress
    B = tau0 K, so ``G_inf = G0`` (eqn:beta0).

    Returns
    -------
    G_inf, eta_inf : float
    """
    y = _finite(_splu(system.damping, "B (high-frequency limit)").solve(-system.damping_strain),
                "high-frequency solve")
    eta_inf = (system.damping_corner + system.damping_strain @ y) / system.volume
    q = np.append(y, 1.0)
    g_inf = float(q @ (system.bordered_stiffness() @ q)) / system.volume
    return float(g_inf), float(eta_inf)


# ----------------------------------------------------------------------------------------------
# dataset


def response_dataset(
    packing,
    *,
    beta: float,
    omega_min: float,
    omega_max: float,
    n_omega: int,
    prestress: bool = False,
    method: str = "auto",
    on_failure: str = "fallback",
    tol: float = 1e-10,
):
    """G*(omega) of one packing as an xarray Dataset (the ``response`` CLI contract).

    Parameters
    ----------
    packing : Packing or ContactGeometry
        Rattlers are removed (:func:`pipeline.packing.contact_geometry`).
    beta : float
        Damping ratio ``b_perp / b_par >= 0``.
    omega_min, omega_max, n_omega :
        Log-spaced frequency grid (:func:`frequency_grid`).
    prestress : bool
        Pre-stress term of eqn:V.
    method, on_failure, tol :
        Passed to :func:`complex_shear_modulus`.

    Returns
    -------
    xarray.Dataset
        Coordinate ``omega``; float64 ``storage_modulus``, ``loss_modulus``,
        ``residual`` (omega), ``iterations`` (int), ``fallback`` (0/1) and
        ``solver`` (str) per frequency; attributes ``G0, eta0, G_inf,
        eta_inf, method, beta, prestress, n_particles`` (after rattler
        removal), ``n_rattlers``, ``delta_z`` (``2 M / N' - 4``).
    """
    import xarray as xr

    omega = frequency_grid(omega_min, omega_max, n_omega)
    system = linear_system(packing, beta=beta, prestress=prestress)
    n_total = getattr(packing, "n_particles", system.n_particles)
    n_total = int(n_total() if callable(n_total) else n_total)
    n_rattlers = n_total - system.n_particles
    logger.info("removed %d rattlers: %d of %d particles remain", n_rattlers, system.n_particles, n_total)
    result = complex_shear_modulus(system, omega, method=method, tol=tol, on_failure=on_failure)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", JamrheoWarning)
        g0, eta0 = quasistatic_limits(system)
    for w in caught:  # re-issue so the caller sees it once, from here
        warnings.warn(str(w.message), JamrheoWarning, stacklevel=2)
    g_inf, eta_inf = high_frequency_limits(system)
    ds = xr.Dataset(
        {
            "storage_modulus": ("omega", result.storage_modulus.astype(np.float64),
                                {"units": "k", "long_name": "storage modulus G'"}),
            "loss_modulus": ("omega", result.loss_modulus.astype(np.float64),
                             {"units": "k", "long_name": "loss modulus G''"}),
            "residual": ("omega", result.residual.astype(np.float64),
                         {"units": "1", "long_name": "relative residual ||(K + i omega B) Q - sigma|| / ||sigma||"}),
            "iterations": ("omega", result.iterations.astype(np.int64),
                           {"units": "1", "long_name": "Krylov iterations (0 for direct)"}),
            "fallback": ("omega", result.fallback.astype(np.int8),
                         {"units": "1", "long_name": "1 where the iterative method failed and direct was used"}),
            "solver": ("omega", result.method.astype(str),
                       {"units": "1", "long_name": "method that produced the value"}),
        },
        coords={"omega": ("omega", omega, {"units": "1/tau0", "long_name": "angular frequency"})},
        attrs={
            "G0": g0, "eta0": eta0, "G_inf": g_inf, "eta_inf": eta_inf,
            "method": result.requested, "beta": float(beta), "prestress": int(bool(prestress)),
            "n_particles": int(system.n_particles), "n_rattlers": int(n_rattlers),
            "delta_z": system.delta_z, "tol": float(tol),
            "G0_units": "k", "eta0_units": "k tau0",
        },
    )
    return ds
