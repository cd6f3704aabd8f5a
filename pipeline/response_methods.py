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
names to their specs (the function, its options, its fallback, its memory
estimate); :data:`AUTO` is ``auto``'s choice (:func:`choose_method`). The
methods are described in the module docstring of :mod:`pipeline.response`.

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

from pipeline import names
from pipeline.errors import InputError, SolverError
from pipeline.linalg import backend_names, check_finite, factorize, gemm, gemm_sub, tdot
from pipeline.matrices import LinearSystem, check_system
from pipeline.memory_model import (
    KRYLOV_BYTES,
    condensed_unknowns,
    dense_bytes,
    matrix_bytes,
    sparse_factor_bytes,
    unknowns,
)
from pipeline.modes import Modes, check_dense_size, modal_compliance
from pipeline.modes_methods import dense as dense_modes
from pipeline.registry import AutoRule, MethodSpec, check_registry

logger = logging.getLogger(__name__)

__all__ = [
    "METHODS",
    "AUTO",
    "choose_method",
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
        ``shifts``, ``basis_size``, ``rounds``, ``certifications`` (``krylov``).
    error_bound : (3, F) float64 or None
        Relative error bounds on G*, G' and G'' per frequency: certified
        (``krylov`` with ``rtol``), an estimate (``direct``: the correction
        ``|a^T A^-1 r|`` one more solve with its LU would make), or None.
    """

    method: str
    modulus: np.ndarray
    residual: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    failure: str = ""
    info: dict = dataclasses.field(default_factory=dict)
    error_bound: np.ndarray | None = None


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


def _exactly_affine(system: LinearSystem, omega: np.ndarray, name: str) -> MethodResult | None:
    """The exact G* of a system whose strain column is exactly zero, else None (``direct``, ``krylov``, ``amg``).

    With ``k_s = b_s = 0`` (an exactly affine packing: a centrosymmetric
    crystal, where the forces of the ``+r`` and ``-r`` contacts of an affine
    shear cancel, e.g. the FCC crystal of ``tests/test_matrices3d.py``),
    ``A x = -a`` has the solution ``x = 0`` at every omega and
    ``G* = (k_c + i omega b_c) / Omega``. The relative residual
    ``||A x + a|| / ||a||`` is 0/0 there; it is reported as 0, since
    ``A x + a = 0`` exactly, and the error bound is the rounding of that
    expression. A disordered packing never has an exactly zero column.
    """
    if np.any(system.stiffness_strain) or np.any(system.damping_strain):
        return None
    modulus = (system.stiffness_corner + 1j * omega * system.damping_corner) / system.volume
    size = omega.size
    return MethodResult(name, modulus, np.zeros(size), np.ones(size, bool), np.zeros(size, np.int64), "",
                        {"exactly_affine": True}, error_bound=np.full((3, size), 4 * np.finfo(float).eps))


#: Round-off unit of the residual ``r = A x + a`` (about 14 products per row) and of the sums of
#: the stationary form of G* (``_stationary_gstar``): ``|delta r| <= ROUNDOFF (|A| |x| + |a|)`` elementwise,
#: the standard bound for inner products of that length.
ROUNDOFF = 16 * np.finfo(float).eps


def _stationary_gstar(mats, omega, xr, xi, rr, ri, volume):
    """G* in the stationary form and the round-off floor of its real and imaginary parts.

    ``Omega G*(x) = c + 2 a^T x + x^T A x = c + (a + r)^T x`` with the
    residual ``r = A x + a`` differs from the exact ``Omega G*`` by
    ``r^T A^-1 r`` for any ``x`` (A complex symmetric): second order in the
    residual, where ``c + a^T x`` errs by ``a^T A^-1 r``, first order (which
    at low omega swamps the small G'').  The floor is the effect of the
    round-off of ``r`` on the sum, ``ROUNDOFF |x|^T (|A| |x| + |a|)`` taken
    part by part (G' and G''), with the absolute values of the matrices.

    Parameters
    ----------
    mats : tuple
        ``(|K|, |B|, k_s, b_s, k_c, b_c)``.
    omega : (F,)
    xr, xi, rr, ri : (n, F)
        Real and imaginary parts of the fields and of their residuals.

    Returns
    -------
    modulus : (F,) complex
    floor : (2, F)
        Round-off of G' and G'' (units of G).
    """
    k_abs, b_abs, ks, bs, kc, bc = mats
    f = omega.size

    def dot(u, v):
        return np.einsum("ij,ij->j", u, v)

    pr, pi = ks[:, None] + rr, omega[None, :] * bs[:, None] + ri  # a + r
    value = kc + 1j * omega * bc + dot(pr, xr) - dot(pi, xi) + 1j * (dot(pr, xi) + dot(pi, xr))
    ax = np.abs(np.hstack([xr, xi]))
    kx, bx = np.asarray(k_abs @ ax), np.asarray(b_abs @ ax)
    axr, axi, kxr, kxi, bxr, bxi = ax[:, :f], ax[:, f:], kx[:, :f], kx[:, f:], bx[:, :f], bx[:, f:]
    aks, abs_ = np.abs(ks), np.abs(bs)
    re = (abs(kc) + dot(axr, kxr) + dot(axi, kxi) + 2 * omega * dot(axr, bxi)
          + 2 * (aks @ axr + omega * (abs_ @ axi)))
    im = (omega * abs(bc) + 2 * dot(axr, kxi) + omega * (dot(axr, bxr) + dot(axi, bxi))
          + 2 * (aks @ axi + omega * (abs_ @ axr)))
    return value / volume, ROUNDOFF * np.vstack([re, im]) / volume


def _relative_error(err, modulus, floor=None) -> np.ndarray:
    """Relative errors (3, F) of G*, G' and G'' from a bound ``err`` on ``|Delta G*|`` (inf where a part is 0).

    ``floor`` (2, F): the round-off of the real and imaginary parts, added.
    """
    floor = np.zeros((2, np.size(modulus))) if floor is None else floor
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.vstack([(err + np.hypot(*floor)) / np.abs(modulus), (err + floor[0]) / np.abs(modulus.real),
                          (err + floor[1]) / np.abs(modulus.imag)])


# ----------------------------------------------------------------------------------------------
# direct


def _direct_one(k, b, ks, bs, w, analysis=None):
    a_mat = (k + 1j * w * b).tocsc()
    lu = factorize(a_mat, f"K + i omega B at omega = {w:g}", analysis=analysis)
    rhs = -(ks + 1j * w * bs)
    x = lu.solve(rhs)
    x = x + lu.solve(rhs - a_mat @ x)  # one step of iterative refinement
    x = check_finite(x, f"direct solve at omega = {w:g}")
    return x, lu, a_mat @ x - rhs


def direct(system: LinearSystem, omega, *, tol: float = 1e-10) -> MethodResult:
    """G* by a sparse LU of ``A(omega) = K + i omega B`` per frequency (the reference method).

    SuperLU without pivoting (:func:`pipeline.linalg.factorize`, complex
    symmetric), one step of iterative refinement; the symbolic analysis of
    the first frequency is reused for the others (the sparsity pattern does
    not depend on omega).  ``error_bound`` is an estimate, not a
    certificate: the error ``|a^T A^-1 r|`` of ``G* = (c + a^T x) / Omega``
    for the residual r, with the LU held, plus the round-off floor of
    G* in its stationary form (:data:`ROUNDOFF`).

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
    if (affine := _exactly_affine(system, omega, "direct")) is not None:
        return affine
    k, b, ks, bs, kc, bc = _blocks(system)
    out = np.empty(omega.size, complex)
    res = np.empty(omega.size)
    analysis = None  # the sparsity pattern of K + i omega B is the same for every omega > 0
    err, floor = np.empty(omega.size), np.empty((2, omega.size))
    mats = (abs(k), abs(b), ks, bs, kc, bc)
    for n, w in enumerate(omega):
        x, lu, r = _direct_one(k, b, ks, bs, w, analysis)
        analysis = lu.analysis
        out[n] = _gstar(kc, bc, ks, bs, w, x, system.volume)
        # Omega Delta G* = a^T A^-1 r exactly for any x (A symmetric), estimated with the LU held
        err[n] = abs((ks + 1j * w * bs) @ lu.solve(r)) / system.volume
        _, fl = _stationary_gstar(mats, np.array([w]), x.real[:, None], x.imag[:, None], r.real[:, None],
                                  r.imag[:, None], system.volume)
        floor[:, n] = fl[:, 0]
        res[n] = _relres(k, b, ks, bs, w, x)
    limit = max(tol, DIRECT_TOL)
    ok = res <= limit
    failure = "" if np.all(ok) else (
        f"direct solve residual {res.max():.2e} exceeds {limit:.1e} (ill-conditioned system)")
    return MethodResult("direct", out, res, ok, np.zeros(omega.size, np.int64), failure,
                        {"backend": analysis.backend}, error_bound=_relative_error(err, out, floor))


# ----------------------------------------------------------------------------------------------
# amg


def _candidates(system):
    """Near-null-space candidates of ``K + omega B`` for the aggregation (:func:`amg`).

    The d rigid translations (the displacements along each axis, stored particle by particle) and,
    for beta > 0, the uniform (rescaled) rotation about each of the d (d - 1) / 2 axes: one column in
    d = 2, three in d = 3 (the rotations of sphere p at ``3 p + a``).
    """
    nd = system.n_displacement
    d, nr = system.dim.d, system.dim.rotations
    cand = np.zeros((system.n_interior, d + nr if system.n_rotation else d))
    for axis in range(d):
        cand[axis:nd:d, axis] = 1.0
    if system.n_rotation:
        rot = system.rotation_slice
        for a in range(nr):
            cand[rot.start + a:rot.stop:nr, d + a] = 1.0
    return cand


#: Prolongation smoother of the smoothed-aggregation hierarchy: pyamg's Jacobi with its default omega
#: and row-wise (Gershgorin) weights, which need no random start vector (:func:`amg`).
AMG_SMOOTH = ("jacobi", {"omega": 4.0 / 3.0, "weighting": "local"})


def _amg_one(k, b, ks, bs, w, cand, tol, maxiter, restart):
    import pyamg  # 0.4-1 s to import: only when a pyamg method runs

    real = (k + w * b).tocsr()
    # 'local' (Gershgorin) weights of the Jacobi prolongation smoother: the default ('diagonal') scales
    # by a spectral radius that pyamg estimates from np.random.rand, so runs differed (amg's docstring)
    ml = pyamg.smoothed_aggregation_solver(real, B=cand, symmetry="hermitian", max_coarse=300,
                                         coarse_solver="splu", smooth=AMG_SMOOTH)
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

    Deterministic: the same system gives the same bits in every run. pyamg's
    default Jacobi prolongation smoother (``weighting="diagonal"``) scales
    by a spectral radius that :func:`pyamg.util.linalg.approximate_spectral_radius`
    estimates from a start vector of ``np.random.rand`` (numpy's global
    generator, seeded differently in every process): the hierarchies, and
    the residual histories (~1e-4 relative at N = 256), differed from run to
    run. The smoother here uses row-wise (Gershgorin) weights
    (:data:`AMG_SMOOTH`), which need no random numbers and leave the global
    generator untouched; GMRES (scipy) and the ``splu`` coarse solve are
    deterministic. GMRES iterations summed over 8 frequencies (p = 1e-3,
    beta = 1): N = 256 1052 against 986 with the default, N = 1024 839
    against 853.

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
    if (affine := _exactly_affine(system, omega, "amg")) is not None:
        return affine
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

#: Certification passes of ``krylov`` (all frequencies each) before the uncertified ones are reported.
MAX_CERTIFICATIONS = 4


class _ReducedBasis:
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

    def residual_parts(self, omega, y, ks, bs):
        """Real and imaginary parts of the true residual ``A(omega) V y + a(omega)``, each (n, F), and ``V y``.

        ``V y`` as one (n, 2F) array, real parts then imaginary parts.
        """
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
        return re, im, x

    def residuals(self, omega, y, ks, bs):
        """True ||A(omega) V y + a(omega)|| for each column of y (m, F)."""
        re, im, _ = self.residual_parts(omega, y, ks, bs)
        return np.sqrt(np.einsum("ij,ij->j", re, re) + np.einsum("ij,ij->j", im, im))


@dataclasses.dataclass(eq=False)
class _Shift:
    """One real shift sigma of the rational Krylov basis and where its block sequence stands.

    Attributes
    ----------
    sigma : float
    factor : pipeline.linalg.Factorization
        Of ``K + sigma B`` (real, symmetric positive definite for a stable packing).
    last : ndarray or None
        B times the newest orthonormal columns of this shift (the next block
        solves ``(K + sigma B) x = B q``); None before the first block, which
        solves for ``[k_s, b_s]``.
    blocks : int
        Blocks added so far.
    history : list of (int, float)
        (blocks, worst estimate of its nearest frequencies) at each round it
        was chosen (:func:`_krylov_steps`).
    rate : float or None
        The last fall of that estimate per block, kept when the history is
        restarted (a new kind of estimate: same rate, another scale).
    """

    sigma: float
    factor: object
    last: np.ndarray | None = None
    blocks: int = 0
    history: list = dataclasses.field(default_factory=list)
    rate: float | None = None


class _ShiftedSpace:
    """The algebra of ``krylov``: shifts, their factorisations and the basis they span, projected solves.

    Parameters
    ----------
    k, b, ks, bs, kc, bc :
        The blocks of the bordered system (:func:`_blocks`).
    volume : float
    """

    def __init__(self, k, b, ks, bs, kc, bc, volume):
        self.k, self.b, self.ks, self.bs = k, b, ks, bs
        self.kc, self.bc, self.volume = kc, bc, volume
        self.mats = (abs(k), abs(b), ks, bs, kc, bc)
        self.rhs0 = np.asfortranarray(np.column_stack([ks, bs]))
        self.basis = _ReducedBasis(k, b)
        self.shifts: dict[float, _Shift] = {}
        self.analysis = None  # one symbolic analysis for every shift (same pattern)

    def open(self, sigma: float) -> _Shift:
        """Factorise ``K + sigma B`` and register the shift (no block yet)."""
        lu = factorize((self.k + sigma * self.b).tocsc(), f"K + sigma B at sigma = {sigma:g}", analysis=self.analysis)
        self.analysis = lu.analysis
        self.shifts[sigma] = _Shift(sigma, lu)
        return self.shifts[sigma]

    def extend(self, steps: dict) -> int:
        """Extend shift s by ``steps[s]`` blocks, all shifts' blocks orthogonalised together; columns added."""
        total = 0
        going = dict(steps)
        while going:
            keys = list(going)
            blocks = [self.shifts[s].factor.solve(self.rhs0 if self.shifts[s].last is None else self.shifts[s].last)
                      for s in keys]
            for s, (q, bq) in zip(keys, self.basis.extend(blocks)):
                going[s] -= 1
                if q.shape[1] == 0:
                    going[s] = 0
                    continue
                total += q.shape[1]
                self.shifts[s].last = np.ascontiguousarray(bq)
                self.shifts[s].blocks += 1
            going = {s: left for s, left in going.items() if left > 0}
        return total

    def project(self, omega):
        """Galerkin solution ``y`` (m, F) of ``V^T A V y = -V^T a`` and G* at every frequency at once."""
        basis = self.basis
        m = basis.m
        kr, br = basis.kr[:m, :m], basis.br[:m, :m]
        ksr, bsr = tdot(basis.vt[:m].T, self.rhs0).T  # V^T k_s, V^T b_s: one read of V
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
        # G* in the stationary form Omega G* = c + 2 a^T x + x^T A x (= c + a^T x at the projected
        # solution): the round-off of y enters quadratically, not linearly (at p = 1e-4, omega = 1e-5,
        # N = 256: 1e-13 against 4e-12 from c + a^T x)
        terms = 2 * (ksr[:, None] + 1j * omega[None, :] * bsr[:, None]) * y + y * (kr @ y + 1j * omega * (br @ y))
        return y, (self.kc + 1j * omega * self.bc + terms.sum(axis=0)) / self.volume

    def certify(self, omega, y, psd_stiffness):
        """G* of the fields ``x = V y`` with a certified bound on its error, and the relative residuals.

        G* is evaluated in the stationary form of :func:`_stationary_gstar`,
        whose error is ``r^T A^-1 r`` exactly for the residual ``r = A x + a``
        of the computed ``x``.  With ``M = K + omega B`` (positive definite),
        ``M^-1/2 A M^-1/2 = C + i (I - C)`` with ``C = M^-1/2 K M^-1/2`` symmetric:
        normal, with eigenvalues ``kappa + i (1 - kappa)`` of modulus
        ``>= 1/sqrt 2`` for every real kappa.  Hence
        ``|Omega Delta G*| <= sqrt 2 r^H M^-1 r``, and
        ``M^-1 <= max(1, sigma/omega) (K + sigma B)^-1`` for a shift sigma
        with ``K + sigma B`` positive definite (``B >= 0``; for
        ``sigma > omega`` also ``K >= 0``: ``psd_stiffness``).  The bound is
        the smaller of those from the nearest valid shifts below and above
        omega: one multi-column solve per shift with the factor it holds.

        Returns
        -------
        modulus : (F,) complex
        floor : (2, F)
            Round-off of G' and G'' (:func:`_stationary_gstar`).
        bound : (F,)
            Bound on ``|Delta G*|`` from the residual (inf where no shift is valid).
        residual : (F,)
            ``||r|| / ||a||``.
        """
        re, im, x = self.basis.residual_parts(omega, y, self.ks, self.bs)
        f = omega.size
        modulus, floor = _stationary_gstar(self.mats, omega, x[:, :f], x[:, f:], re, im, self.volume)
        a_norm = np.sqrt(self.ks @ self.ks + omega**2 * (self.bs @ self.bs))
        residual = np.sqrt(np.einsum("ij,ij->j", re, re) + np.einsum("ij,ij->j", im, im)) / a_norm
        bound = np.full(f, np.inf)
        keys = np.array(sorted(s for s, sh in self.shifts.items() if sh.factor.positive_definite))
        pos = np.searchsorted(keys, omega, side="right")  # keys[pos - 1] <= omega < keys[pos]
        for idx in (pos - 1, pos) if psd_stiffness else (pos - 1,):
            for i in np.unique(idx[(idx >= 0) & (idx < keys.size)]):
                cols = np.flatnonzero(idx == i)
                sigma, c = float(keys[i]), cols.size
                z = self.shifts[sigma].factor.solve(np.ascontiguousarray(np.hstack([re[:, cols], im[:, cols]])))
                quad = np.einsum("ij,ij->j", re[:, cols], z[:, :c]) + np.einsum("ij,ij->j", im[:, cols], z[:, c:])
                b = np.sqrt(2.0) * np.maximum(1.0, sigma / omega[cols]) * np.abs(quad) / self.volume
                bound[cols] = np.minimum(bound[cols], b)
        return modulus, floor, bound, residual


def _stiffness_is_semidefinite(system) -> bool:
    """Whether K >= 0, as the bound of :meth:`_ShiftedSpace.certify` needs for shifts above omega.

    Without pre-stress K is a sum of ``k a a^T`` over the contacts; with it,
    K has no rotational entries, so K >= 0 exactly when its displacement
    block ``K_uu`` is positive definite (grounded: no translations), which
    the system's shared factorisation of ``K_uu`` tells (its pivots).
    """
    if not system.prestress:
        return True
    try:
        return bool(system.factorization("K_uu").positive_definite)
    except SolverError:  # singular K_uu: not positive definite
        return False


def _krylov_steps(shift, worst, tol, growth):
    """Blocks to add to a shift: extrapolated from the geometric fall of its worst residual with its blocks.

    ``shift.history`` lists (blocks, worst residual) of the earlier rounds of
    this shift (appended to).  With two points the rate per block predicts
    the blocks that bring ``worst`` to ``tol / 4``; with one, the last rate
    of an earlier history (``shift.rate``) if any; the step is kept between
    1 and the blocks so far; otherwise ``growth`` times the blocks so far.
    The same extrapolation serves an error estimate in place of the residual.
    """
    history, blocks = shift.history, shift.blocks
    steps = max(1, int(growth * blocks))
    if not np.isfinite(worst):  # no estimate yet (the first round of the error rule): grow, record nothing
        return int(min(steps, max(blocks, 1)))
    history.append((blocks, worst))
    if len(history) >= 2:
        (b0, r0), (b1, r1) = history[-2], history[-1]
        if b1 > b0 and 0 < r1 < r0:
            shift.rate = (r1 / r0) ** (1.0 / (b1 - b0))
            steps = int(np.ceil(np.log(0.25 * tol / r1) / np.log(shift.rate)))
    elif shift.rate is not None and 0 < worst:
        steps = int(np.ceil(np.log(0.25 * tol / worst) / np.log(shift.rate)))
    return int(min(max(steps, 1), max(blocks, 1)))


def _krylov_plan(shifts, omega_bad, worst_bad, target, *, spacing, max_shifts, growth):
    """The shift policy of ``krylov``: open a shift, or how many blocks each shift gets.

    Parameters
    ----------
    shifts : dict float -> _Shift
    omega_bad, worst_bad : (B,) arrays
        The frequencies that miss the target and their residuals or error estimates.
    target : float

    Returns
    -------
    new_shift : float or None
        A frequency to open a shift at: the worst one if it lies farther than
        ``spacing`` from every shift and the budget allows.
    steps : dict float -> int
        Otherwise, blocks for each shift nearest to a bad frequency
        (:func:`_krylov_steps` on that shift's worst value).
    """
    keys = np.array(sorted(shifts))
    dist = np.abs(np.log(omega_bad[:, None] / keys[None, :]))
    iw = int(np.argmax(worst_bad))
    if dist[iw].min() > np.log(spacing) and len(shifts) < max_shifts:
        return float(omega_bad[iw]), {}
    nearest = np.argmin(dist, axis=1)
    steps = {}
    for i in np.unique(nearest):
        sh = shifts[float(keys[i])]
        steps[sh.sigma] = _krylov_steps(sh, float(worst_bad[nearest == i].max()), target, growth)
    return None, steps


class _ResidualRule:
    """Stop rule ``rtol=None``: the true relative residual at most ``tol`` at every frequency.

    Residuals are computed each round for the frequencies not yet below
    ``tol``, and once more for all of them with the final basis.
    """

    def __init__(self, space, omega, tol):
        self.space, self.omega, self.tol = space, omega, tol
        self.a_norm = np.sqrt(space.ks @ space.ks + omega**2 * (space.bs @ space.bs))
        self.residual = np.full(omega.size, np.inf)
        self.at = np.full(omega.size, -1)  # basis size each residual was computed with
        self.active = np.ones(omega.size, bool)
        self.final = True  # True when the residuals about to be computed cover every frequency

    def _residuals(self, idx, y):
        sp_ = self.space
        self.residual[idx] = sp_.basis.residuals(self.omega[idx], y[:, idx], sp_.ks, sp_.bs) / self.a_norm[idx]
        self.at[idx] = sp_.basis.m

    def pending(self, y, out):
        """(frequencies to refine, their residuals, target), or None to evaluate the same basis again."""
        act = np.flatnonzero(self.active)
        self._residuals(act, y)
        if not np.all(np.isfinite(self.residual[act])):
            raise SolverError("rational Krylov produced non-finite values (singular system)")
        self.active = self.residual > self.tol
        if not self.active.any() and not self.final:
            self.final = True  # re-check every frequency with the final basis
            self.active[:] = True
            return None
        self.final = False
        bad = np.flatnonzero(self.active)
        return bad, self.residual[bad], self.tol

    def finish(self, y, out):
        """G*, residuals of the final basis everywhere, converged flags, no error bound, failure line."""
        stale = np.flatnonzero(self.at != self.space.basis.m)
        if stale.size:  # the budget ended the loop: residuals of earlier bases are not the final basis's
            self._residuals(stale, y)
        ok = self.residual <= self.tol
        return out, self.residual, ok, None, _missed("krylov", self.tol, self.residual, ok)


class _ErrorRule:
    """Stop rule ``rtol``: a certified relative error of G*, G' and G'' at most ``rtol`` at every frequency.

    Each round estimates the error at every frequency without touching an
    n-vector: by the change of G* since the previous round (the error falls
    geometrically with the blocks, so the change measures the previous
    round's error).  Once every estimate is below ``rtol``, the bound of
    :meth:`_ShiftedSpace.certify` is evaluated at all frequencies (the
    certification).  The frequencies it does not certify are refined on the
    quadratic model ``bound ~ c residual^2`` calibrated by it (the error is
    quadratic in the residual), from the residuals of those frequencies only,
    and certified again, at most :data:`MAX_CERTIFICATIONS` times.
    """

    def __init__(self, space, omega, rtol, psd_stiffness):
        self.space, self.omega, self.rtol, self.psd = space, omega, rtol, psd_stiffness
        self.modulus = None  # G* of the last certification
        self.previous = None  # G* of the previous round
        self.change = None  # its change from the round before
        self.sizes = []  # basis size of each round
        self.calibration = None  # c per frequency once a certification failed somewhere
        self.certified_at = -1  # basis size of the last certification
        self.passes = 0
        self.bound = np.full((3, omega.size), np.inf)
        self.residual = np.full(omega.size, np.inf)
        self.a_norm = np.sqrt(space.ks @ space.ks + omega**2 * (space.bs @ space.bs))

    def _certify(self, y):
        self.modulus, floor, bound, self.residual = self.space.certify(self.omega, y, self.psd)
        if not np.all(np.isfinite(self.residual)):
            raise SolverError("rational Krylov produced non-finite values (singular system)")
        self.bound = _relative_error(bound, self.modulus, floor)
        worst = self.bound.max(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            self.calibration = worst / self.residual**2
        self.certified_at = self.space.basis.m
        self.passes += 1
        for sh in self.space.shifts.values():  # the estimates that follow are of another kind
            sh.history.clear()
        return worst

    def _estimate(self, y, out):
        if self.calibration is None:
            # the change since the previous round is about that round's error; the error of this
            # one is extrapolated from the fall of the change with the basis size
            self.sizes.append(self.space.basis.m)
            est = np.full(self.omega.size, np.inf)
            if self.previous is not None:
                change = _relative_error(np.abs(out - self.previous), out).max(axis=0)
                est = change.copy()
                if self.change is not None and len(self.sizes) >= 3:
                    m0, m1, m2 = self.sizes[-3:]
                    with np.errstate(divide="ignore", invalid="ignore"):
                        ratio = change / self.change
                    fall = (ratio < 1) & (m1 > m0)
                    est[fall] = change[fall] * ratio[fall] ** ((m2 - m1) / max(m1 - m0, 1))
                self.change = change
            self.previous = out
            return est
        todo = np.flatnonzero(~(self.bound.max(axis=0) <= self.rtol))
        est = np.zeros(self.omega.size)
        sp_ = self.space
        res = sp_.basis.residuals(self.omega[todo], y[:, todo], sp_.ks, sp_.bs) / self.a_norm[todo]
        est[todo] = self.calibration[todo] * res**2
        return est

    def pending(self, y, out):
        """(frequencies to refine, their error estimates, target); none left when done or out of passes."""
        if not np.all(np.isfinite(out)):
            raise SolverError("rational Krylov produced non-finite values (singular system)")
        est = self._estimate(y, out)
        margin = 1.0 if self.calibration is None else 0.5  # the model is a model: certify a little below
        if np.all(est <= margin * self.rtol):
            est = self._certify(y)
        bad = np.flatnonzero(~(est <= self.rtol))  # NaN (no shift to certify with) counts as bad
        if self.passes >= MAX_CERTIFICATIONS:
            bad = bad[:0]
        return bad, est[bad], self.rtol

    def finish(self, y, out):
        """Certify the final basis (unless just done): G*, residuals, converged flags, bounds, failure line."""
        if self.certified_at != self.space.basis.m:
            self._certify(y)
        worst = self.bound.max(axis=0)
        ok = worst <= self.rtol
        bad = np.flatnonzero(~ok)
        failure = "" if not bad.size else (
            f"krylov did not certify rtol {self.rtol:.1e} at {bad.size} of {ok.size} frequencies "
            f"(worst relative error bound {np.max(worst[bad]):.2e})")
        return self.modulus, self.residual, ok, self.bound, failure


def krylov(system: LinearSystem, omega, *, tol: float = 1e-10, rtol: float | None = 1e-8, depth: int = 3,
           max_shifts: int = 24, max_basis: int = 800, spacing: float = 1e4, n_initial: int | None = None,
           growth: float = 0.5) -> MethodResult:
    """G* by adaptive block rational Krylov (moment matching) from real shifts, with a certified error.

    Each shift sigma carries a block Krylov sequence: its first block is
    ``(K + sigma B)^-1 [k_s, b_s]``, each further block
    ``(K + sigma B)^-1 B`` applied to the newest orthonormalised columns of
    that shift (so the sequence does not collapse onto the dominant
    eigenvectors); the blocks of all shifts are orthogonalised against the
    basis together (``_ShiftedSpace``).  Greedy loop: the
    Galerkin-projected bordered system is solved for every frequency at
    once (eigendecomposition of the small pencil); while a frequency misses
    the stop rule, every shift nearest to such a frequency is extended by a
    number of blocks extrapolated from the geometric fall of its estimate
    (``_krylov_plan``), and a new shift (one more real factorisation)
    is opened only at a frequency farther than a factor ``spacing`` from
    every shift.  One symbolic analysis serves every shift.

    Stop rules:

    * ``rtol`` (default): the relative errors of G*, G' and G'' at most
      ``rtol``, certified at the end by the bound
      ``|Omega Delta G*| <= sqrt 2 max(1, sigma/omega) r^H (K + sigma B)^-1 r``
      (``_ShiftedSpace.certify``: with a real basis the error is
      ``r^T A^-1 r``, quadratic in the residual r, so a residual near
      ``sqrt(rtol)`` suffices); see ``_ErrorRule``.  ``info["error_bound"]``.
    * ``rtol=None``: the residual rule of earlier versions, the true relative
      residual ``||A x + a|| / ||a|| <= tol`` at every frequency, no bound.

    The bound includes the round-off floor of evaluating G*
    (in its stationary form, :data:`ROUNDOFF`), ~1e-12 .. 1e-10 of G'' at low omega near
    jamming: an ``rtol`` below it is not certified there, and those
    frequencies fall back to ``direct`` in :func:`pipeline.response.complex_shear_modulus`.

    Parameters
    ----------
    system : LinearSystem
    omega : array_like
        Frequencies > 0.
    tol : float
        Target relative residual at every frequency (``rtol=None`` only).
    rtol : float or None
        Target relative error of G*, G' and G''; None for the residual rule.
    depth : int
        Krylov blocks of a new shift.
    max_shifts, max_basis : int
        Budget: shifts (real factorisations) and basis columns.
    spacing : float
        A new shift opens at an unconverged frequency farther than this
        factor from every shift.
    n_initial : int, optional
        Initial shifts, log-spaced inside the frequency range (default: 2 if
        it spans more than three decades, else 1).  With ``rtol`` and a K
        that is not positive semidefinite (``_stiffness_is_semidefinite``),
        one more at the lowest frequency: the bound then needs a shift at or
        below each frequency.
    growth : float
        Blocks added to a shift per round, as a fraction of its blocks (at least one).

    Returns
    -------
    MethodResult
        ``converged``: certified (``rtol``) or below ``tol``; ``error_bound``
        (3, F) relative bounds on G*, G', G'' (``rtol``; None otherwise);
        ``info``: ``shifts``, ``basis_size``, ``rounds``, ``certifications``,
        ``backend``.

    Raises
    ------
    InputError
        ``rtol`` not None and not in (0, 1).
    SolverError
        A singular ``K + sigma B`` or non-finite projected solutions.
    """
    system, omega = _validated(system, omega, tol)
    if rtol is not None and not (isinstance(rtol, (int, float)) and np.isfinite(rtol) and 0 < rtol < 1):
        raise InputError(f"rtol must be None or in (0, 1), got {rtol!r}")
    if (affine := _exactly_affine(system, omega, "krylov")) is not None:
        return affine
    k, b, ks, bs, kc, bc = _blocks(system)
    lo, hi = float(omega.min()), float(omega.max())
    space = _ShiftedSpace(k, b, ks, bs, kc, bc, system.volume)
    if n_initial is None:
        n_initial = 2 if hi > 1e3 * lo else 1
    initial = [float(s) for s in (np.geomspace(lo, hi, n_initial + 2)[1:-1] if hi > lo else [lo])]
    psd = rtol is not None and _stiffness_is_semidefinite(system)
    if rtol is not None and not psd and min(initial) > lo:
        initial.insert(0, lo)  # the bound then needs a shift at or below each frequency
    for s in initial:
        space.open(s)
    space.extend({s: depth for s in initial})
    if rtol is None:
        rule = _ResidualRule(space, omega, tol)
    else:
        rule = _ErrorRule(space, omega, rtol, psd_stiffness=psd)
    n_rounds = 0
    while True:
        n_rounds += 1
        y, out = space.project(omega)
        todo = rule.pending(y, out)
        if todo is None:
            continue
        bad, worst, target = todo
        if bad.size == 0 or space.basis.m >= min(max_basis, system.n_interior):  # at most n columns
            break
        new, steps = _krylov_plan(space.shifts, omega[bad], worst, target, spacing=spacing,
                                  max_shifts=max_shifts, growth=growth)
        if new is not None:
            space.open(new)
            steps = {new: depth}
        if space.extend(steps) == 0:
            break
    modulus, residual, ok, bound, failure = rule.finish(y, out)
    its = np.full(omega.size, space.basis.m, np.int64)
    info = {"shifts": sorted(space.shifts), "basis_size": int(space.basis.m), "rounds": n_rounds,
            "backend": backend_names([sh.factor for sh in space.shifts.values()])}
    if rtol is not None:
        info["certifications"] = rule.passes
    return MethodResult("krylov", modulus, residual, ok, its, failure, info, error_bound=bound)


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
    q = system.rotation_condensation().restore(v.astype(complex) @ coeff)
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


# ----------------------------------------------------------------------------------------------
# the memory estimates (pipeline.resources) and auto's choice, read from the table below


def _gstar_memory(n_particles: int, n_omega: int, own: float) -> int:
    """``own`` bytes of a method plus what every method holds: the sparse matrices and the result arrays."""
    return int(matrix_bytes(n_particles) + 64 * int(n_omega) + own)


def _direct_memory(n_particles: int, n_omega: int) -> int:
    """One complex sparse LU at a time (frequency by frequency) and its solves."""
    n = unknowns(n_particles)
    return _gstar_memory(n_particles, n_omega, sparse_factor_bytes(n, True) + 16 * n * 4)


def _amg_memory(n_particles: int, n_omega: int) -> int:
    """~120 complex vectors (the GMRES basis of ``restart`` = 100 and its work) and the AMG hierarchy (~10 matrices)."""
    n = unknowns(n_particles)
    return _gstar_memory(n_particles, n_omega, 16 * n * 120 + 10 * matrix_bytes(n_particles))


def _krylov_memory(n_particles: int, n_omega: int) -> int:
    """One real sparse LU per shift at a time, and the basis and projected solves at every frequency at once."""
    n = unknowns(n_particles)
    return _gstar_memory(n_particles, n_omega, sparse_factor_bytes(n, False) + KRYLOV_BYTES * n * int(n_omega))


def _spectral_memory(n_particles: int, n_omega: int) -> int:
    """The dense eigendecomposition (6 copies of ``n_c x n_c``) and the modal sums at every frequency."""
    return _gstar_memory(n_particles, n_omega,
                         dense_bytes(n_particles, 6) + 16 * condensed_unknowns(n_particles) * int(n_omega))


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


#: Name -> G* method spec (:class:`pipeline.registry.MethodSpec`), in the order of the error messages: the
#: options each takes through :func:`pipeline.response.complex_shear_modulus`, where its unconverged
#: frequencies go (``direct``, the reference, raises) and its memory estimate
#: (:func:`pipeline.resources.response_memory`).
METHODS = {
    "direct": MethodSpec("direct", direct, memory=_direct_memory),
    "amg": MethodSpec("amg", amg, options=("maxiter", "restart"), when_unconverged="direct", memory=_amg_memory),
    "krylov": MethodSpec("krylov", krylov, when_unconverged="direct", memory=_krylov_memory,
                         options=("rtol", "depth", "max_shifts", "max_basis", "spacing", "n_initial", "growth")),
    "spectral": MethodSpec("spectral", spectral, options=("modes",), when_unconverged="direct", dense=True,
                           memory=_spectral_memory),
}
#: ``auto``: :func:`choose_method`, which takes ``direct`` or ``krylov``.
AUTO = AutoRule(choose_method, candidates=("direct", "krylov"))
check_registry(METHODS, names.RESPONSE_SOLVERS, "pipeline.response_methods.METHODS", auto=AUTO,
               dense=names.DENSE_RESPONSE_SOLVERS)
