"""The G*(omega) methods (paper eqn:Gstar, eqn:osc_eom) behind one signature.

Every method is called as::

    method(system, omega, *, tol, **options) -> MethodResult

with ``system`` a :class:`pipeline.matrices.LinearSystem`, ``omega`` the
frequencies (> 0) and ``tol`` the relative residual ``||A x + a|| / ||a||``
the method must reach to count as converged at a frequency (see
:mod:`pipeline.response` for the bordered system ``A x = -a``).  The
:class:`MethodResult` holds G*, the true residual and a converged flag per
frequency; what happens where a method did not converge (fall back to
``direct``, keep and flag, or raise) is decided once, by
:func:`pipeline.response.complex_shear_modulus`.  :data:`METHODS` maps the
names to the functions; the methods are described in the module docstring
of :mod:`pipeline.response`.

``direct``
    :func:`direct`: a sparse LU of ``K + i omega B`` per frequency, the reference.
``amg``
    :func:`amg`: GMRES with a smoothed-aggregation V-cycle of ``K + omega B``.
``krylov``
    :func:`krylov`: adaptive block rational Krylov from real shifts.
``spectral``
    :func:`spectral`: all modes and the Kelvin-Voigt series of eqn:J.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import scipy.linalg
import scipy.sparse.linalg as spla

from pipeline.errors import InputError, SolverError
from pipeline.linalg import backend_names, check_finite, factorize, gemm, gemm_sub, tdot
from pipeline.matrices import LinearSystem, RotationCondensation, check_system
from pipeline.modes import Modes, check_dense_size, modal_compliance
from pipeline.modes_methods import dense as dense_modes

logger = logging.getLogger(__name__)

__all__ = [
    "METHODS",
    "MethodResult",
    "direct",
    "amg",
    "krylov",
    "spectral",
    "check_omega",
    "frequency_grid",
]

#: Residual a dense or direct solve must reach whatever the ``tol`` asked for.
DIRECT_TOL = 1e-8


@dataclasses.dataclass(frozen=True)
class MethodResult:
    """G*(omega) from one method, with per-frequency diagnostics.

    Attributes
    ----------
    method : str
        Name of the method (a key of :data:`METHODS`).
    modulus : (F,) complex128
        G*(omega) (0 where the method produced no value).
    residual : (F,) float64
        ``||A x + a|| / ||a||`` of the bordered system at each frequency
        (``inf`` where there is no value).
    converged : (F,) bool
        True where the method reached its tolerance.
    iterations : (F,) int64
        GMRES steps (``amg``), basis size (``krylov``), 0 otherwise.
    failure : str
        One-line account of the frequencies that did not converge ("" if none).
    info : dict
        Method details: ``failures`` (per-frequency messages, ``amg``),
        ``shifts``, ``basis_size``, ``rounds`` (``krylov``).
    """

    method: str
    modulus: np.ndarray
    residual: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    failure: str = ""
    info: dict = dataclasses.field(default_factory=dict)


# ----------------------------------------------------------------------------------------------
# input


def check_omega(omega) -> np.ndarray:
    """Validate frequencies: a non-empty 1-d float array of finite ``omega > 0``.

    Raises
    ------
    InputError
        Empty, not 1-d, not numbers, or a frequency that is not finite and positive.

    Examples
    --------
    >>> check_omega(0.5)
    array([0.5])
    """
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
    """Log-spaced grid of ``n_omega`` frequencies from ``omega_min`` to ``omega_max`` (inclusive).

    Raises
    ------
    InputError
        Bounds that are not finite, ``omega_min <= 0``, an empty range, or a
        count that is not a positive integer.

    Examples
    --------
    >>> frequency_grid(1e-2, 1.0, 3)
    array([0.01, 0.1 , 1.  ])
    """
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


def _validated(system, omega, tol):
    system = check_system(system)
    omega = check_omega(omega)
    if not (isinstance(tol, (int, float)) and np.isfinite(tol) and 0 < tol < 1):
        raise InputError(f"tol must be in (0, 1), got {tol!r}")
    return system, omega


def _missed(name, tol, res, ok):
    """The failure line of an iterative method (``""`` where every frequency converged)."""
    bad = np.flatnonzero(~ok)
    if not bad.size:
        return ""
    return (f"{name} did not reach tol {tol:.1e} at {bad.size} of {ok.size} frequencies "
            f"(worst residual {np.max(res[bad]):.2e})")


# ----------------------------------------------------------------------------------------------
# shared


def _blocks(system: LinearSystem):
    return (
        system.stiffness.tocsc(),
        system.damping.tocsc(),
        system.stiffness_strain,
        system.damping_strain,
        system.stiffness_corner,
        system.damping_corner,
    )


def _relres(k, b, ks, bs, w, x):
    a = ks + 1j * w * bs
    r = k @ x + 1j * w * (b @ x) + a
    return float(np.linalg.norm(r) / np.linalg.norm(a))


def _gstar(kc, bc, ks, bs, w, x, volume):
    a = ks + 1j * w * bs
    return (kc + 1j * w * bc + a @ x) / volume


# ----------------------------------------------------------------------------------------------
# direct


def _direct_one(k, b, ks, bs, w, analysis=None):
    a_mat = (k + 1j * w * b).tocsc()
    lu = factorize(a_mat, f"K + i omega B at omega = {w:g}", analysis=analysis)
    rhs = -(ks + 1j * w * bs)
    x = lu.solve(rhs)
    x = x + lu.solve(rhs - a_mat @ x)  # one step of iterative refinement
    return check_finite(x, f"direct solve at omega = {w:g}"), lu


def direct(system: LinearSystem, omega, *, tol: float = 1e-10) -> MethodResult:
    """G* by a sparse LU of ``A(omega) = K + i omega B`` per frequency (the reference method).

    SuperLU without pivoting (:func:`pipeline.linalg.factorize`, complex
    symmetric), one step of iterative refinement; the symbolic analysis of
    the first frequency is reused for the others (the sparsity pattern does
    not depend on omega).

    Parameters
    ----------
    system : LinearSystem
    omega : array_like
        Frequencies > 0.
    tol : float
        Converged where the residual is at most ``max(tol, DIRECT_TOL)``.

    Returns
    -------
    MethodResult

    Raises
    ------
    SolverError
        ``A(omega)`` is singular.
    """
    system, omega = _validated(system, omega, tol)
    k, b, ks, bs, kc, bc = _blocks(system)
    out = np.empty(omega.size, complex)
    res = np.empty(omega.size)
    analysis = None  # the sparsity pattern of K + i omega B is the same for every omega > 0
    for n, w in enumerate(omega):
        x, lu = _direct_one(k, b, ks, bs, w, analysis)
        analysis = lu.analysis
        out[n] = _gstar(kc, bc, ks, bs, w, x, system.volume)
        res[n] = _relres(k, b, ks, bs, w, x)
    limit = max(tol, DIRECT_TOL)
    ok = res <= limit
    failure = "" if np.all(ok) else (
        f"direct solve residual {res.max():.2e} exceeds {limit:.1e} (ill-conditioned system)")
    return MethodResult("direct", out, res, ok, np.zeros(omega.size, np.int64), failure,
                        {"backend": analysis.backend})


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
    import pyamg  # 0.4-1 s to import: only when a pyamg method runs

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


def amg(system: LinearSystem, omega, *, tol: float = 1e-10, maxiter: int = 10, restart: int = 100) -> MethodResult:
    """G* by GMRES preconditioned with a smoothed-aggregation V-cycle of ``K + omega B``.

    A new pyamg hierarchy per frequency; GMRES is restarted from its iterate
    while the true residual misses ``tol`` (at most ``maxiter * restart``
    iterations).

    Parameters
    ----------
    system : LinearSystem
    omega : array_like
        Frequencies > 0.
    tol : float
        Target relative residual.
    maxiter, restart : int
        GMRES restarts and restart length.

    Returns
    -------
    MethodResult
        ``info["failures"]``: a message per frequency that missed ``tol``.
    """
    system, omega = _validated(system, omega, tol)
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
    return MethodResult("amg", out, res, ok, its, _missed("amg", tol, res, ok), {"failures": msgs} if msgs else {})


# ----------------------------------------------------------------------------------------------
# rational Krylov


class _Basis:
    """Growing orthonormal real basis V (stored by rows, ``vt = V^T``) with ``V^T K V`` and ``V^T B V``."""

    def __init__(self, k, b, capacity=64):
        self.k, self.b = k.tocsr(), b.tocsr()  # CSR: fast products with blocks of vectors
        self.m = 0
        self.vt = np.empty((capacity, k.shape[0]))
        self.kr = np.empty((capacity, capacity))
        self.br = np.empty((capacity, capacity))

    def _grow(self, need):
        cap = self.vt.shape[0]
        if need <= cap:
            return
        new = max(need, 2 * cap)
        vt = np.empty((new, self.vt.shape[1]))
        vt[: self.m] = self.vt[: self.m]
        self.vt = vt
        for name in ("kr", "br"):
            arr = np.empty((new, new))
            arr[: self.m, : self.m] = getattr(self, name)[: self.m, : self.m]
            setattr(self, name, arr)

    def extend(self, blocks, drop=1e-13):
        """Orthonormalise the columns of each block against V and the blocks before it, and append them.

        The blocks (one per shift) are orthogonalised against V together
        (block classical Gram-Schmidt, twice: four passes over V for all of
        them), then one after the other against the new columns of the
        blocks before them; columns whose remainder is below ``drop`` of
        their norm are dropped (rank-revealing pivoted QR).  Returns, for each
        block, its new orthonormal columns (possibly none) and B times them.
        """
        sizes = [blk.shape[1] for blk in blocks]
        w = np.asfortranarray(np.hstack(blocks), dtype=float)
        norms = np.linalg.norm(w, axis=0)
        w /= np.where(norms > 0, norms, 1.0)
        v = self.vt[: self.m].T  # V, Fortran-ordered: one dgemm per product (pipeline.linalg.tdot)
        for _ in range(2):
            if self.m:
                w = gemm_sub(w, v, tdot(v, w))
        out, done = [], []
        start = 0
        room = self.vt.shape[1] - self.m  # an orthonormal basis of R^n has at most n columns
        for size in sizes:
            wi = w[:, start:start + size]
            start += size
            for _ in range(2):
                for q in done:
                    wi = wi - q @ (q.T @ wi)
            q, r, _ = scipy.linalg.qr(wi, mode="economic", pivoting=True)
            rank = int(np.sum(np.abs(np.diag(r)) > drop)) if r.size else 0
            rank = min(rank, room - sum(d.shape[1] for d in done))
            q = q[:, :rank]
            if rank and np.abs(r[rank - 1, rank - 1]) < 1e-6:
                # a column that was nearly in span(V) is mostly round-off once normalised:
                # orthogonalise the normalised columns once more ("twice is enough" again)
                if self.m:
                    q = gemm_sub(np.asfortranarray(q), v, tdot(v, np.asfortranarray(q)))
                for d in done:
                    q = q - d @ (d.T @ q)
                q, r2 = np.linalg.qr(q)
                keep = np.abs(np.diag(r2)) > 0.5  # columns that were round-off through and through go
                q = q[:, keep]
                rank = q.shape[1]
            out.append(q)
            if rank:
                done.append(q)
        if not done:
            return [(q, q) for q in out]
        q = np.hstack(done)
        rank = q.shape[1]
        m0, m1 = self.m, self.m + rank
        self._grow(m1)
        self.vt[m0:m1] = q.T
        bq = np.asarray(self.b @ q)
        proj = tdot(self.vt[:m1].T, np.asfortranarray(np.hstack([np.asarray(self.k @ q), bq])))
        kr_new, br_new = proj[:, :rank], proj[:, rank:]
        self.kr[:m1, m0:m1] = kr_new
        self.kr[m0:m1, :m1] = kr_new.T
        self.br[:m1, m0:m1] = br_new
        self.br[m0:m1, :m1] = br_new.T
        self.m = m1
        result, start = [], 0
        for qi in out:
            result.append((qi, bq[:, start:start + qi.shape[1]]))
            start += qi.shape[1]
        return result

    def residuals(self, omega, y, ks, bs):
        """True ||A(omega) V y + a(omega)|| for each column of y (m, F)."""
        f = y.shape[1]
        # x = V [Re y, Im y], formed as a C-ordered array (no copy before the sparse products)
        x = gemm(np.asfortranarray(np.hstack([y.real, y.imag])), self.vt[: self.m].T, trans_a=True, trans_c=True).T
        kx, bx = np.asarray(self.k @ x), np.asarray(self.b @ x)
        bx[:, :f] += bs[:, None]
        bx *= np.concatenate([omega, omega])[None, :]
        re, im = kx[:, :f], kx[:, f:]  # in place: kx is ours
        re -= bx[:, f:]
        re += ks[:, None]
        im += bx[:, :f]
        return np.sqrt(np.einsum("ij,ij->j", re, re) + np.einsum("ij,ij->j", im, im))


def _krylov_steps(history, blocks, worst, tol, growth):
    """Blocks to add to a shift: extrapolated from the geometric fall of its worst residual with its blocks.

    ``history`` lists (blocks, worst residual) of the earlier rounds of this
    shift (appended to).  With two points the rate per block predicts the
    blocks that bring ``worst`` to ``tol / 4``; the step is kept between 1
    and the blocks so far; otherwise ``growth`` times the blocks so far.
    """
    history.append((blocks, worst))
    steps = max(1, int(growth * blocks))
    if len(history) >= 2:
        (b0, r0), (b1, r1) = history[-2], history[-1]
        if b1 > b0 and 0 < r1 < r0:
            rate = (r1 / r0) ** (1.0 / (b1 - b0))
            steps = int(np.ceil(np.log(0.25 * tol / r1) / np.log(rate)))
    return int(min(max(steps, 1), max(blocks, 1)))


def krylov(system: LinearSystem, omega, *, tol: float = 1e-10, depth: int = 3, max_shifts: int = 24,
           max_basis: int = 800, spacing: float = 1e4, n_initial: int | None = None,
           growth: float = 0.5) -> MethodResult:
    """G* by adaptive block rational Krylov (moment matching) from one or two real shifts.

    Each shift sigma carries a block Krylov sequence: its first block is
    ``(K + sigma B)^-1 [k_s, b_s]``, each further block
    ``(K + sigma B)^-1 B`` applied to the newest orthonormalised columns of
    that shift (so the sequence does not collapse onto the dominant
    eigenvectors); the blocks of all shifts are orthogonalised against the
    basis together.  Greedy loop: the Galerkin-projected bordered system is
    solved for every frequency at once (eigendecomposition of the small
    pencil), and the true residual ``||K V y + i omega B V y + a||`` is
    evaluated for the frequencies not yet converged (for all of them before
    returning); while some exceed ``tol``, every shift nearest to an
    unconverged frequency is extended by ``growth`` times its blocks so far
    (the residual falls geometrically with the blocks, so few rounds are
    needed), and a new shift (one more real factorisation) is opened only at
    a frequency farther than a factor ``spacing`` from every shift.  One
    factorisation per shift: the symbolic analysis is shared.

    Parameters
    ----------
    system : LinearSystem
    omega : array_like
        Frequencies > 0.
    tol : float
        Target relative residual at every frequency.
    depth : int
        Krylov blocks of a new shift.
    max_shifts, max_basis : int
        Budget: shifts (real factorisations) and basis columns.
    spacing : float
        A new shift opens at an unconverged frequency farther than this
        factor from every shift.
    n_initial : int, optional
        Initial shifts, log-spaced inside the frequency range (default: 2 if
        it spans more than three decades, else 1).
    growth : float
        Blocks added to a shift per round, as a fraction of its blocks (at least one).

    Returns
    -------
    MethodResult
        ``info``: ``shifts``, ``basis_size``, ``rounds``, ``backend``.

    Raises
    ------
    SolverError
        A singular ``K + sigma B`` or non-finite projected solutions.
    """
    system, omega = _validated(system, omega, tol)
    k, b, ks, bs, kc, bc = _blocks(system)
    vol = system.volume
    lo, hi = float(omega.min()), float(omega.max())
    shifts = {}  # shift -> [factorisation, B times its newest orthonormal columns or None, blocks so far]
    rhs0 = np.asfortranarray(np.column_stack([ks, bs]))
    basis = _Basis(k, b)
    analysis = [None]
    factors = []

    def extend(steps):
        """Extend shift s by steps[s] blocks, all shifts' blocks orthogonalised together."""
        total = 0
        going = dict(steps)
        while going:
            keys = list(going)
            blocks = []
            for s in keys:
                lu, b_last, _ = shifts[s]
                blocks.append(lu.solve(rhs0 if b_last is None else b_last))
            for s, (q, bq) in zip(keys, basis.extend(blocks)):
                going[s] -= 1
                if q.shape[1] == 0:
                    going[s] = 0
                    continue
                total += q.shape[1]
                shifts[s][1] = np.ascontiguousarray(bq)  # the next block solves (K + sigma B) x = B q
                shifts[s][2] += 1
            going = {s: left for s, left in going.items() if left > 0}
        return total

    def add_shift(s):
        lu = factorize((k + s * b).tocsc(), f"K + sigma B at sigma = {s:g}", analysis=analysis[0])
        analysis[0] = lu.analysis
        factors.append(lu)
        shifts[s] = [lu, None, 0]

    if n_initial is None:
        n_initial = 2 if hi > 1e3 * lo else 1
    initial = np.geomspace(lo, hi, n_initial + 2)[1:-1] if hi > lo else [lo]
    for s in initial:
        add_shift(float(s))
    extend({float(s): depth for s in initial})
    n_rounds = 0
    history = {}  # shift -> [(blocks, worst residual of the frequencies nearest to it)]
    a_norm = np.sqrt(ks @ ks + omega**2 * (bs @ bs))  # ||a(omega)||, a = k_s + i omega b_s real parts
    res = np.full(omega.size, np.inf)
    active = np.ones(omega.size, bool)
    final = True  # True when the residuals about to be computed cover every frequency
    while True:
        n_rounds += 1
        m = basis.m
        kr, br = basis.kr[:m, :m], basis.br[:m, :m]
        ksr, bsr = tdot(basis.vt[:m].T, rhs0).T  # V^T k_s, V^T b_s: one read of V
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
        if bad.size == 0 or m >= min(max_basis, system.n_interior):  # an orthonormal basis has at most n columns
            break
        final = False
        keys = np.array(sorted(shifts))
        dist = np.abs(np.log(omega[bad][:, None] / keys[None, :]))
        iw = int(np.argmax(res[bad]))
        if dist[iw].min() > np.log(spacing) and len(shifts) < max_shifts:
            s_new = float(omega[bad][iw])
            add_shift(s_new)
            added = extend({s_new: depth})
        else:
            nearest = np.argmin(dist, axis=1)
            steps = {}
            for i in np.unique(nearest):
                s = float(keys[i])
                worst = float(res[bad][nearest == i].max())
                steps[s] = _krylov_steps(history.setdefault(s, []), shifts[s][2], worst, tol, growth)
            added = extend(steps)
        if added == 0:
            break
    its = np.full(omega.size, basis.m, np.int64)
    ok = res <= tol
    info = {"shifts": sorted(shifts), "basis_size": int(basis.m), "rounds": n_rounds,
            "backend": backend_names(factors)}
    return MethodResult("krylov", out, res, ok, its, _missed("krylov", tol, res, ok), info)


# ----------------------------------------------------------------------------------------------
# spectral


def spectral(system: LinearSystem, omega, *, tol: float = 1e-10, modes: Modes | None = None) -> MethodResult:
    """G*(omega) = 1/J*(omega) from all modes (eqn:J; the series Kelvin-Voigt circuit).

    Parameters
    ----------
    system : LinearSystem
    omega : array_like
        Frequencies > 0.
    tol : float
        Converged where the residual is at most ``max(tol, DIRECT_TOL)``.
    modes : Modes, optional
        All ``2N' - 1`` modes of ``system`` (e.g. from
        :func:`pipeline.modes.relaxational_modes` with ``method="dense"``), to
        reuse one decomposition; computed by the dense eigensolver if None.

    Returns
    -------
    MethodResult
        ``residual`` is ``||A x + a|| / max(||a||, f)`` of the
        strain-controlled bordered system (``A = K + i omega B`` over the
        interior DOFs, ``a = k_s + i omega b_s``, gamma = 1), with ``x`` the
        modal field ``Q(omega) = sum_n v_n <v_n|sigma_hat> / (s_n + i omega)``
        rescaled to gamma = 1, rotations restored: the proof that the mode
        sum solves eqn:osc_eom. ``||a||``, the affine forces summed at the
        particles, is what the other methods divide by; it vanishes where
        the affine field is exact (a centro-symmetric crystal: ~1e-16, and the
        mode sum's round-off ~1e-15 then read as a residual ~27).
        ``f = sqrt(|k_c| + omega^2 b_c)`` (``k_c``, ``b_c`` the affine corners,
        k = b_par = 1) is the norm of the affine forces the contacts carry
        before that sum (exactly, at beta 0 or 1), which vanishes only without
        contacts; on disordered packings ``||a||`` and ``f`` are of one order
        (N = 128: 5.3 and 6.9 at omega = 1e-4, 679 and 98 at omega = 100).

    Raises
    ------
    InputError
        ``modes`` is not the full set.
    SolverError
        N' above the dense limit (use the sparse G* methods), singular S.
    """
    system, omega = _validated(system, omega, tol)
    if modes is None:
        check_dense_size(system, "spectral G*", "method='direct', 'amg' or 'krylov'")
        pairs = dense_modes(system)
        w, v = pairs.eigenrate, pairs.vectors
    else:
        if len(modes) != system.n_condensed:
            raise InputError(f"spectral G* needs all {system.n_condensed} modes, got {len(modes)}")
        w, v = modes.eigenrate, modes.vectors
    coupling = system.volume * v[-1]
    # J* = (1/Omega) sum c_n^2 / (s_n + i omega), S-normalised v
    g_star = 1.0 / modal_compliance(w, coupling**2 / system.volume, omega)
    coeff = coupling[:, None] / (w[:, None] + 1j * omega[None, :])  # (modes, F): modal amplitudes at sigma = 1
    # residual: Q = V C in the bordered layout, rescaled to gamma = 1
    q = RotationCondensation(system).restore(v.astype(complex) @ coeff)
    q = q / q[-1][None, :]
    kq = system.bordered_stiffness() @ q
    bq = system.bordered_damping() @ q
    n = system.n_interior
    r = kq[:n] + 1j * omega[None, :] * bq[:n]
    a = system.stiffness_strain[:, None] + 1j * omega[None, :] * system.damping_strain[:, None]
    # the contacts' affine forces, which do not cancel where the particles' sum a does (docstring)
    contact_forces = np.sqrt(abs(system.stiffness_corner) + omega**2 * system.damping_corner)
    residual = np.linalg.norm(r, axis=0) / np.maximum(np.linalg.norm(a, axis=0), contact_forces)
    limit = max(tol, DIRECT_TOL)
    ok = residual <= limit
    failure = "" if np.all(ok) else f"spectral residual {residual.max():.2e} exceeds {limit:.1e}"
    return MethodResult("spectral", g_star, residual, ok, np.zeros(omega.size, np.int64), failure)


#: Name -> G* method, in the order of the error messages.
METHODS = {"direct": direct, "amg": amg, "krylov": krylov, "spectral": spectral}
