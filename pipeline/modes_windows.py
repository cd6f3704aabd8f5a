"""The eigensolver ``windows``: the k slowest eigenrates of eqn:geneigprob in windows certified by inertia.

The condensed pencil ``K_kk v = s S v`` of eqn:geneigprob (:mod:`pipeline.modes`) is solved window by
window.  Sylvester's law of inertia counts the eigenrates below a shift ``sigma`` exactly: the
bordered ``M(sigma) = K_b - sigma B_b`` (rotations kept) is congruent to
``diag(-sigma B_phi,phi, K_kk - sigma S)``, so ``neg(M(sigma)) - N_rot`` eigenrates lie below
``sigma`` (:class:`pipeline.pencil.ShiftedPencil`, which also gives the counts of
:func:`pipeline.dos_methods.slicing_counts`, with the same scaling and certification).  :func:`windows` then

1. runs block shift-invert Lanczos at ``sigma = 0`` (``K_kk^-1`` from the factorisation of the
   grounded ``K_uu`` that ``shift-invert`` and ``block-krylov`` use, strain as a dense border) until the
   ``c_1 + g`` slowest pairs have converged (``c_1 = ceil(k / J)``), and puts the first edge
   ``sigma_1`` in the widest relative gap among the top ``g`` of them; its inertia count must equal
   the pairs found below it (more: the iteration goes on until it finds them; fewer: an error).
   If they have not converged within the window's basis limit, the iteration goes on (without
   ``maxiter``) to block-krylov's basis for all k, ``max(6 k, k + 20 block)``, at most what
   :func:`windows_memory` budgets; failing that (or with ``maxiter``), the converged slowest pairs
   before the first unconverged one are kept (at least two), ``sigma_1`` is put in a gap among
   them, certified by its count as above (more than they give: :class:`~pipeline.errors.ConvergenceError`,
   no room left to iterate on), and the rest is left to the later windows, of about ``c_1``
   each (one more window where needed);
2. finds an upper edge ``sigma_J`` whose count is ``>= k``: a power law ``N(s) ~ s^a`` fitted to the
   converged rates of the first window predicts it, and the count there corrects it (log-log secant,
   one factorisation per trial);
3. splits ``[sigma_1, sigma_J]`` into ``J - 1`` windows of about equal count (log-log interpolation of
   the counts known so far), each interior edge counted;
4. factorises ``K_kk - c S`` (through the bordered ``M(c)``) at the centre ``c`` of each window and
   runs block shift-invert Lanczos on ``T = (K_kk - c S)^-1 S`` (self-adjoint in the S inner
   product, full S-reorthogonalisation, BLAS-3) until exactly the window's count of Ritz pairs
   nearest ``c`` (largest ``|mu|``, ``s = c + 1/mu``) has converged inside the window.

Certificate: every count is certified as in spectrum slicing (pivots and probe residuals); a
window returns exactly its count of pairs, each with its Ritz value inside the window and its
relative residual ``||K x - s S x|| / (||K x|| + |s| ||S x||)`` on the condensed pencil ``<= tol / 10``
(``<= tol`` after the last allowed step), the next-nearest converged Ritz value of the window must
lie outside it (else the window holds more eigenrates than its count: :class:`~pipeline.errors.SolverError`), and
pairs of different windows must be S-orthogonal (none counted twice).  A window that does not
converge within its basis limit raises :class:`~pipeline.errors.ConvergenceError`: nothing is
returned silently.  The k slowest of the pairs found are returned; the counts per window are in
``info["windows"]``.

The method needs a stable packing (``K_kk`` positive definite) and gaps between the eigenrates for
its edges (at ``beta = 0`` without pre-stress every rate is ``1 / tau0``: use ``dense``).  Its cost
against ``block-krylov``, ``shift-invert`` and LOBPCG preconditioned by a factor of ``K + sigma B`` is
in ``results/benchmarks/modes_windows.json`` (``benchmarks/modes_windows_benchmark.py``): each window
needs a basis of about twice its count plus the 100-150 vectors a single shift-invert run also needs
(N = 1024: windows of 73 and 76 rates took 240 and 290 vectors, block-krylov 504 for all 200), and
its factorisations, so the start-up is paid once per window.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time

import numpy as np
import scipy.linalg

from pipeline import linalg
from pipeline.errors import ConvergenceError, InputError, SolverError
from pipeline.matrices import LinearSystem, check_system, condensed_damping_operator
from pipeline.memory_model import condensed_unknowns, matrix_bytes, sparse_factor_bytes, unknowns
from pipeline.pencil import ShiftedPencil

logger = logging.getLogger(__name__)

__all__ = ["windows", "windows_memory", "default_window_count", "OVERLAP_MAX"]

#: Largest S-overlap ``|x_i^T S x_j| / (||x_i||_S ||x_j||_S)`` of two pairs of different windows: above it they are one
#: mode counted twice.
OVERLAP_MAX = 0.1
#: Relative width below which converged rates of window 0 without a gap are a cluster (``_cluster_window``).
CLUSTER_WIDTH = 1e-6
#: Trials of an edge at most (one factorisation each).
UPPER_EDGE_TRIALS = 10
#: Margin, relative to the upper edge, by which a further converged Ritz value must lie inside a window to be taken as
#: a rate beyond the window's count (the rounding of a rate on an edge); the window's own rates lie strictly inside.
WINDOW_SLACK = 1e-10


def default_window_count(k: int) -> int:
    """Windows of :func:`windows` for ``k`` eigenrates: ``round(k / 64)``, at least 2 and at most 4.

    >>> default_window_count(50), default_window_count(200), default_window_count(1000)
    (2, 3, 4)
    """
    return int(min(4, max(2, round(k / 64))))


# ---------------------------------------------------------------------------------------------
# the factor at sigma = 0


class _StiffnessFactor:
    """``K_kk^-1`` from the factorisation of the grounded ``K_uu`` (shared with shift-invert), count 0 certified."""

    def __init__(self, system: LinearSystem):
        nd = system.n_displacement
        lu = system.factorization("K_uu")
        self.border = linalg.BorderedSolve(lu, system.stiffness_strain[:nd], system.stiffness_corner)
        if not (lu.positive_definite and self.border.schur > 0):
            raise SolverError("windows needs a stable packing (K_kk positive definite: no eigenrate below 0); "
                              "use method='block-krylov' or 'dense'")
        self.sigma, self.count, self.backend, self.residual = 0.0, 0, lu.backend, 0.0

    def solve(self, r):
        r = np.asarray(r, dtype=float)
        x = np.empty_like(r)
        x[:-1], x[-1] = self.border.solve(r)
        return x


# ---------------------------------------------------------------------------------------------
# block shift-invert Lanczos in one window


class _Operators:
    """``K_kk``, S and the seconds spent in each part of the iteration."""

    def __init__(self, system):
        self.kk = system.condensed_stiffness()
        self.s_op = condensed_damping_operator(system)
        self.n = system.n_condensed
        self.timers = {"factor": 0.0, "solve": 0.0, "s": 0.0, "orth": 0.0, "check": 0.0, "vectors": 0.0}

    def apply_s(self, x):
        t = time.perf_counter()
        out = np.asfortranarray(np.asarray(self.s_op.matmat(np.ascontiguousarray(x))))
        self.timers["s"] += time.perf_counter() - t
        return out


def _condensed_residual(kk, x, s, sx):
    """``||K x - s S x|| / (||K x|| + |s| ||S x||)`` of each column on the condensed pencil."""
    kx = np.asarray(kk @ x)
    r = kx - sx * s[None, :]

    def norm(a):
        return np.sqrt(np.einsum("ij,ij->j", a, a))

    return norm(r) / (norm(kx) + np.abs(s) * norm(sx))


@dataclasses.dataclass
class _Ritz:
    """Ritz pairs of a window's basis in order of ``|mu|`` descending (nearest the shift first)."""

    s: np.ndarray
    mu: np.ndarray
    y: np.ndarray
    estimate: np.ndarray


class _WindowLanczos:
    """Block Lanczos on ``T = (K_kk - c S)^-1 S`` in the S inner product, full reorthogonalisation.

    ``T V = V H + Q R E^T`` with V S-orthonormal and ``H = V^T S T V`` symmetric; each step one
    multi-right-hand-side solve of the stored ``S V_j``, two classical Gram-Schmidt passes against
    the whole basis (BLAS-3), one S application and an S-orthonormalisation of the new block.
    """

    def __init__(self, factor, ops, block, cap, rng, sketch):
        self.factor, self.ops, self.rng = factor, ops, rng
        n = ops.n
        self.b, self.cap = block, cap
        self.v = np.empty((n, cap), order="F")
        self.sv = np.empty((n, cap), order="F")
        self.h = np.zeros((cap + block, cap))
        self.omega = np.asfortranarray(rng.standard_normal((sketch, n)) / math.sqrt(sketch))
        self.osv = np.empty((sketch, cap))
        self.m = 0
        self.applications = self.steps = self.checks = self.refined = self.deflated = 0
        x0 = rng.standard_normal((n, block))
        self.q, self.sq, _ = self._orthonormalise(x0, ops.apply_s(x0), block)
        self.r, self.j0 = None, 0

    def reserve(self, cap):
        """Room for a basis of ``cap`` vectors: the arrays grown (their contents copied), never shrunk."""
        if cap <= self.cap:
            return
        m, b = self.m, self.b
        v, sv = np.empty((self.ops.n, cap), order="F"), np.empty((self.ops.n, cap), order="F")
        v[:, :m], sv[:, :m] = self.v[:, :m], self.sv[:, :m]
        h = np.zeros((cap + b, cap))
        h[:self.cap + b, :self.cap] = self.h
        osv = np.empty((self.osv.shape[0], cap))
        osv[:, :m] = self.osv[:, :m]
        self.v, self.sv, self.h, self.osv, self.cap = v, sv, h, osv, cap

    def _orthonormalise(self, w, sw, rank, floor=0.0):
        """S-orthonormal ``q`` (and ``S q``), ``w = q R``; directions at the rounding floor replaced by random ones.

        A direction whose squared S-norm is below ``floor`` or ``1e-24`` of the largest is at that floor.
        """
        gram = linalg.tdot(np.asfortranarray(w), np.asfortranarray(sw))
        lam, vec = np.linalg.eigh(0.5 * (gram + gram.T))
        lam, vec = lam[::-1][:rank], vec[:, ::-1][:, :rank]
        top = lam[0] if lam.size else 0.0
        if not np.isfinite(top) or (top <= 0 and np.any(w != 0)):
            raise SolverError("windows: the S-Gram matrix of a Krylov block is not positive: the condensed damping S "
                              "is not positive definite (floppy contact network or an unjammed packing)")
        good = lam > max(top * 1e-24, floor) if top > 0 else np.zeros(lam.size, dtype=bool)
        q = np.empty((w.shape[0], rank))
        sq = np.empty_like(q)
        r = np.zeros((rank, w.shape[1]))
        inv = 1.0 / np.sqrt(lam[good])
        q[:, good], sq[:, good] = w @ (vec[:, good] * inv), sw @ (vec[:, good] * inv)
        r[good] = np.sqrt(lam[good])[:, None] * vec[:, good].T
        bad = np.flatnonzero(~good)
        if bad.size:  # an invariant subspace: random directions S-orthogonal to the basis and the kept ones
            self.deflated += bad.size
            x = self.rng.standard_normal((w.shape[0], bad.size))
            for _ in range(2):
                x -= self.v[:, :self.m] @ (self.sv[:, :self.m].T @ x)
                x -= q[:, good] @ (sq[:, good].T @ x)
            q[:, bad], sq[:, bad] = x, self.ops.apply_s(x)
        for _ in range(2 if bad.size else 1):  # Cholesky QR of the nearly S-orthonormal q (CholQR2)
            g = q.T @ sq
            try:
                ell = np.linalg.cholesky(0.5 * (g + g.T))
            except np.linalg.LinAlgError:
                raise SolverError("windows: Cholesky-QR of a Krylov block failed: S is not positive definite") from None
            q = scipy.linalg.solve_triangular(ell, q.T, lower=True, check_finite=False).T
            sq = scipy.linalg.solve_triangular(ell, sq.T, lower=True, check_finite=False).T
            r = ell.T @ r
        return np.asfortranarray(q), np.asfortranarray(sq), r

    def step(self):
        """Append the new block to the basis and compute the next one (False: the basis spans the space)."""
        q, sq, ops = self.q, self.sq, self.ops
        m0, c = self.m, q.shape[1]
        self.v[:, m0:m0 + c], self.sv[:, m0:m0 + c] = q, sq
        self.osv[:, m0:m0 + c] = self.omega @ sq
        self.m = m = m0 + c
        t = time.perf_counter()
        w = np.asfortranarray(self.factor.solve(sq))
        ops.timers["solve"] += time.perf_counter() - t
        self.applications += c
        t = time.perf_counter()
        start = np.linalg.norm(w, axis=0)
        hcol = np.zeros((m, c))
        for npass in range(4):  # classical Gram-Schmidt in the S inner product, repeated while it removes much
            coef = linalg.tdot(self.sv[:, :m], w)
            linalg.gemm_sub(w, self.v[:, :m], coef)
            hcol += coef
            left = np.linalg.norm(w, axis=0)
            if npass and np.all(left >= 0.5 * start):
                break
            start = left
        ops.timers["orth"] += time.perf_counter() - t
        sw = ops.apply_s(w)
        # what is left of the T-image beyond 1e-10 of its S-norm (||hcol|| in the basis, V S-orthonormal) is the
        # rounding of the projection: the Krylov space is invariant there, and a random direction replaces it
        floor = 1e-20 * float(np.max(np.einsum("ij,ij->j", hcol, hcol) + np.einsum("ij,ij->j", w, sw)))
        self.steps += 1
        rank = min(c, ops.n - m)
        self.j0 = m0
        if rank <= 0:
            self.h[:m, m0:m] = hcol
            self.q = self.sq = self.r = None
            return False
        t = time.perf_counter()
        q, sq, r = self._orthonormalise(w, sw, rank, floor)
        for _ in range(3):  # the normalisation amplifies what is left of the basis in a small w: remove it
            coef = linalg.tdot(self.sv[:, :m], q)
            if np.abs(coef).max() <= 1e-14:
                break
            linalg.gemm_sub(q, self.v[:, :m], coef)
            q, sq, r2 = self._orthonormalise(q, ops.apply_s(q), rank)
            hcol += coef @ r  # w = q_old r = (V coef + q_new r2) r
            r = r2 @ r
        self.q, self.sq, self.r = q, sq, r
        self.h[:m, m0:m] = hcol
        self.h[m:m + rank, m0:m] = r
        ops.timers["orth"] += time.perf_counter() - t
        return True

    def ritz(self) -> _Ritz:
        """All Ritz pairs, nearest the shift first, with the estimated relative residuals of their purified vectors.

        For ``x = T V y / mu = V y + Q R E^T y / mu``, ``K x - s S x = -S Q R E^T y / mu^2`` with
        ``s = c + 1/mu`` (up to the backward error of the solves), so its relative residual is about
        ``||S Q z|| / (2 mu^2 |s| ||S V y||)``, ``z = R E^T y``, with ``||S V y||`` from a sketch.
        """
        t = time.perf_counter()
        self.checks += 1
        m = self.m
        mu, y = np.linalg.eigh(0.5 * (self.h[:m, :m] + self.h[:m, :m].T))
        order = np.argsort(-np.abs(mu))
        mu, y = mu[order], y[:, order]
        with np.errstate(divide="ignore"):
            s = self.factor.sigma + 1.0 / mu
        if self.q is None:
            est = np.zeros(m)
        else:
            z = self.r @ y[self.j0:m]
            gram = self.sq.T @ self.sq
            rz = np.sqrt(np.maximum(np.einsum("ij,ik,kj->j", z, gram, z), 0.0)) / mu**2
            sxn = np.linalg.norm(self.osv[:, :m] @ y, axis=0)
            est = rz / np.maximum(2.0 * np.abs(s) * sxn, 1e-300)
        self.ops.timers["check"] += time.perf_counter() - t
        return _Ritz(s, mu, y, est)

    def vectors(self, ritz: _Ritz, count: int, tol: float):
        """Purified Ritz vectors of the first ``count`` pairs, with ``S x``, their rates and true residuals.

        A pair above ``tol / 10`` gets one step of inverse iteration and its Rayleigh quotient.
        """
        t = time.perf_counter()
        ops = self.ops
        mu, y = ritz.mu[:count], ritz.y[:, :count]
        x = linalg.gemm(self.v[:, :self.m], np.asfortranarray(y))
        if self.q is not None:
            x = linalg.gemm_sub(x, self.q, np.asfortranarray(-(self.r @ y[self.j0:self.m]) / mu))
        x = np.ascontiguousarray(x)
        s = ritz.s[:count].copy()
        sx = ops.apply_s(x)
        true = _condensed_residual(ops.kk, x, s, sx)
        redo = np.flatnonzero(~(true <= 0.1 * tol))
        if redo.size:
            xr = np.ascontiguousarray(self.factor.solve(sx[:, redo]))
            self.applications += redo.size
            self.refined += redo.size
            sxr = ops.apply_s(xr)
            s[redo] = np.einsum("ij,ij->j", xr, np.asarray(ops.kk @ xr)) / np.einsum("ij,ij->j", xr, sxr)
            x[:, redo], sx[:, redo] = xr, sxr
            true[redo] = _condensed_residual(ops.kk, xr, s[redo], sxr)
        ops.timers["vectors"] += time.perf_counter() - t
        return x, s, np.ascontiguousarray(sx), true


@dataclasses.dataclass
class _WindowPairs:
    """The pairs of one window and how they were found (one entry of ``info["windows"]``)."""

    lower: float
    upper: float
    shift: float
    count: int  # the inertia's: eigenrates in [lower, upper)
    s: np.ndarray
    x: np.ndarray
    sx: np.ndarray
    residual: np.ndarray
    stats: dict

    def info(self) -> dict:
        return {"lower": self.lower, "upper": self.upper, "shift": self.shift, "count": int(self.count),
                "found": int(self.s.size), **self.stats,
                "condensed_residual": float(np.max(self.residual)) if self.residual.size else 0.0}


def _converge(lan, count, lo, hi, tol, limit, next_check, what):
    """Iterate ``lan`` until its ``count`` Ritz pairs nearest the shift have converged inside ``[lo, hi)``.

    Returns ``(s, x, sx, residual)``.

    Raises
    ------
    ConvergenceError
        Not within ``limit`` basis vectors (fewer converged in the window than its count).
    SolverError
        A further converged Ritz value inside the window: more eigenrates than its count.
    """
    target = 0.01 * tol
    slack = WINDOW_SLACK * hi if np.isfinite(hi) else 0.0
    history = []
    n = lan.ops.n
    lan.reserve(min(n, limit + lan.b))  # a window iterated on for more pairs may get a larger limit than its basis
    while True:
        more = lan.step()
        last = not more or lan.m + lan.b > limit
        if not last and lan.m < next_check(history, target, lan.b, count, n):
            continue
        ritz = lan.ritz()
        if ritz.s.size < count:
            history.append((lan.m, np.inf))
        else:
            worst = float(np.max(ritz.estimate[:count]))
            history.append((lan.m, worst))
            wanted = ritz.s[:count]
            inside = bool(np.all((wanted >= lo) & (wanted < hi)))  # strictly: a rate on an edge fails loudly
            logger.debug("windows: %s, basis %d, worst estimated residual %.2e, inside %s", what, lan.m, worst, inside)
            if worst <= target and inside:
                x, s, sx, true = lan.vectors(ritz, count, tol)
                if np.all(true <= 0.1 * tol) or (last and np.all(true <= tol)):
                    if (np.isfinite(lo) and count < ritz.s.size and ritz.estimate[count] <= target
                            and lo + slack <= ritz.s[count] < hi - slack):
                        raise SolverError(
                            f"windows: {what} holds more than the {count} eigenrates its inertia counts (a further "
                            f"converged rate {ritz.s[count]:.6g} in [{lo:.6g}, {hi:.6g})): the count or the "
                            "factorisation is wrong")
                    return s, x, sx, true
        if last:
            found = 0
            if ritz.s.size:
                ok = (ritz.estimate <= target) & (ritz.s >= lo - slack) & (ritz.s < hi + slack)
                found = int(np.count_nonzero(ok))
            if np.isfinite(lo) or np.isfinite(hi):
                wanted = f"{found} of the {count} eigenrates its inertia counts in [{lo:.6g}, {hi:.6g})"
            else:  # window 0 before its edge is placed: no count yet, the pairs it wants are the slowest
                wanted = f"{found} of the {count} slowest pairs it wants (no edge placed yet, so no inertia count)"
            raise ConvergenceError(
                f"windows: {what} did not converge: {wanted} reached the estimated residual {target:.1e} with a "
                f"basis of {lan.m} vectors (limit {limit}); raise maxiter or use method='block-krylov'")


def _next_check(history, target, block, count, n):
    """The basis size of a window's next check: as :func:`pipeline.modes_methods.next_check`, in finer steps.

    The first at ``count + max(block, count / 2)``; then the log of the worst estimate extrapolated
    linearly in the basis size to ``target`` (a quarter of the count ahead where it did not fall), in
    steps of 1 to ``max(2, count / (4 block))`` blocks: a window's check (a Ritz decomposition of its
    small projected matrix) costs little next to the basis vectors a late one wastes.
    """
    if not history:
        return min(n, count + max(block, count // 2))
    m_old, worst = history[-1]
    ahead = max(block, count // 4)
    if len(history) >= 2 and 0 < worst < history[-2][1] < np.inf:
        (m1, w1), (m2, w2) = history[-2], history[-1]
        ahead = (math.log(target) - math.log(worst)) / ((math.log(w2) - math.log(w1)) / (m2 - m1))
    return m_old + int(np.clip(math.ceil(ahead / block), 1, max(2, math.ceil(count / (4 * block))))) * block


def _gap_edge(s, first, last):
    """An edge ``sqrt(s_{i-1} s_i)`` in the widest relative gap for ``i`` in ``[first, last)``; returns ``(edge, i)``.

    ``s`` ascending (0-based: ``i`` rates lie below the edge).
    """
    i = np.arange(first, last)
    best = int(i[np.argmax(s[i] / s[i - 1])])
    return float(math.sqrt(s[best - 1] * s[best])), best


def _cluster_window(lan, pencil, s, k, tol, limit, next_check, ops):
    """Window 0 when its converged rates have no gap (a cluster, e.g. every rate ``1 / tau0`` at beta = 0).

    Edges just outside the cluster, ``s_1 (1 - CLUSTER_WIDTH)`` and ``s_max (1 + CLUSTER_WIDTH)``: no rate
    may lie below the first and at least k below the second, so any k converged S-orthonormal pairs inside
    are k slowest modes (their rates certified to the cluster's width).  Returns ``(s, x, sx, res, lo, hi)``.
    """
    t = time.perf_counter()
    lo = pencil.count(float(s[0]) * (1 - CLUSTER_WIDTH), shifts=())
    ops.timers["factor"] += time.perf_counter() - t
    if lo.count != 0:
        raise SolverError(f"windows: {lo.count} eigenrates below the cluster at s = {s[0]:.6g} that window 0 did "
                          "not find; use method='block-krylov'")
    if s.size < k:
        s, x, sx, res = _converge(lan, k, -np.inf, np.inf, tol, max(limit, k), next_check, "window 0 (a cluster)")
        order = np.argsort(s)
        s, x, sx, res = s[order], x[:, order], sx[:, order], res[order]
    else:
        s, x, sx, res = None, None, None, None
    return s, x, sx, res, lo


def _log_log(points, target):
    """The rate at which the count interpolates (or extrapolates, from the last two points) to ``target``.

    ``points``: (rate, count) pairs with counts > 0, in any order; log count linear in log rate.
    """
    pts = sorted({(float(s), int(c)) for s, c in points if c > 0})
    s = np.log([p[0] for p in pts])
    c = np.log([p[1] for p in pts])
    # one point per count (the largest rate with it): the counts are then strictly increasing
    keep = np.r_[c[1:] > c[:-1], True]
    s, c = s[keep], c[keep]
    lt = math.log(target)
    if c.size == 1:
        return float(math.exp(s[0] + (lt - c[0]) / 1.0))
    if lt <= c[-1]:
        return float(math.exp(np.interp(lt, c, s)))
    slope = (c[-1] - c[-2]) / (s[-1] - s[-2])
    slope = min(max(slope, 0.5), 4.0)  # D(s) of a jammed packing: N(s) ~ s^a, a ~ 1..2
    return float(math.exp(s[-1] + (lt - c[-1]) / slope))


def _find_edge(pencil, low, high, below, above, guess, points, trials):
    """A certified edge with ``low <= count <= high`` between ``below`` and ``above`` ((rate, count) or None).

    Bracketed (``above`` known), regula falsi on the count, linear in the rate, alternating with
    bisection (a cluster of rates makes the count steep); unbracketed, log-log extrapolation of
    ``points``.  Each trial (one factorisation) is appended to ``trials``; after
    :data:`UPPER_EDGE_TRIALS` of them the lowest edge seen with a count ``>= low`` is returned (None if none).
    """
    target = 0.5 * (low + high) if high < np.inf else low
    best = None
    for attempt in range(UPPER_EDGE_TRIALS):
        res = pencil.count(guess)
        trials.append({"sigma": res.sigma, "count": int(res.count)})
        points.append((res.sigma, res.count))
        if low <= res.count <= high:
            return res
        if res.count > high:
            above = (res.sigma, res.count)
            if best is None or res.sigma < best.sigma:
                best = res
        else:
            below = (res.sigma, res.count)
        if above is None:
            guess = max(_log_log(points, target), 1.1 * below[0])
        elif attempt % 2 == 0:
            f = (target - below[1]) / max(above[1] - below[1], 1)
            guess = below[0] + min(max(f, 0.05), 0.95) * (above[0] - below[0])
        else:
            guess = 0.5 * (below[0] + above[0])
    return best


def _upper_edge(pencil, k, points, lower):
    """A certified edge above ``lower`` with ``k`` to ``k + max(8, 0.15 k)`` eigenrates below it: ``(factor, trials)``.

    Starts from the log-log extrapolation of ``points`` (rate, count) to ``k + 5 %`` and corrects by the
    count at each trial (:func:`_find_edge`); a larger count is accepted only when no trial
    gave one in range.

    Raises
    ------
    SolverError
        No edge with ``k`` eigenrates below it within :data:`UPPER_EDGE_TRIALS` factorisations.
    """
    points = list(points)
    target = k + max(2, math.ceil(0.05 * k))
    below = max(((s, c) for s, c in points if c < k), default=(lower, 0))
    trials = []
    guess = max(_log_log(points, target), 1.05 * below[0])
    res = _find_edge(pencil, k, k + max(8, math.ceil(0.15 * k)), below, None, guess, points, trials)
    if res is None:
        raise SolverError(f"windows: no edge with {k} eigenrates below it after {UPPER_EDGE_TRIALS} trials "
                          f"({trials}); use method='block-krylov'")
    return res, trials


def _check_options(k, n, block, n_windows):
    for name, value, low in (("k", k, 1), ("block", block, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise InputError(f"windows: {name} must be an integer >= {low}, got {value!r}")
    if k > n - 2:
        raise InputError(f"windows needs k < 2N'-2 = {n - 1}; use method='dense' for all modes")
    if n_windows is None:
        return default_window_count(int(k))
    if isinstance(n_windows, bool) or not isinstance(n_windows, (int, np.integer)) or not 1 <= n_windows <= 8:
        raise InputError(f"windows: n_windows must be an integer in 1..8, got {n_windows!r}")
    return int(n_windows)


def _window_limit(count, block, n, maxiter):
    """Largest basis of a window: ``maxiter``, or block-krylov's default ``max(6 c, c + 20 block)``."""
    return int(min(n, maxiter if maxiter is not None else max(6 * count, count + 20 * block)))


def _first_window(system, ops, k, n_windows, b, maxiter, rng, sketch, tol, pencil, next_check, edge=None):
    """The window ``[0, sigma_1)`` by shift-invert at 0, its edge in a gap of its converged rates (step 1).

    With ``edge`` given, the window is ``[0, edge)``, its count from the inertia first.
    """
    n = ops.n
    t = time.perf_counter()
    kfac = _StiffnessFactor(system)
    at_edge = None if edge is None else pencil.count(edge)
    ops.timers["factor"] += time.perf_counter() - t
    c1 = min(k, math.ceil(k / n_windows))
    want = min(n - 2, c1 + max(2, c1 // 8)) if at_edge is None else at_edge.count
    if want == 0:  # a given first edge below the slowest rate: an empty window
        empty = np.zeros((n, 0))
        stats = {"basis": 0, "applications": 0, "steps": 0, "checks": 0, "refined": 0, "deflated": 0,
                 "count_below_shift": 0, "backend": kfac.backend}
        return _WindowPairs(0.0, at_edge.sigma, 0.0, 0, np.zeros(0), empty, empty, np.zeros(0), stats), at_edge, 0
    limit = _window_limit(want, b, n, maxiter)
    if limit < want:
        raise InputError(f"windows: maxiter = {maxiter} cannot give the {want} pairs of the first window")
    lan = _WindowLanczos(kfac, ops, b, min(n, limit + b), rng, sketch)
    lo, hi = (-np.inf, np.inf) if at_edge is None else (0.0, at_edge.sigma)
    partial = failure = None
    try:
        s, x, sx, res = _converge(lan, want, lo, hi, tol, limit, next_check, "window 0 (the slowest)")
    except ConvergenceError as exc:
        if at_edge is not None:
            raise
        failure = exc
        limit, (s, x, sx, res) = _first_window_rescue(lan, want, k, b, n, maxiter, tol, limit, next_check, exc)
        partial = s.size < want
    order = np.argsort(s)
    s, x, sx, res = s[order], x[:, order], sx[:, order], res[order]
    if partial:  # the converged slowest rates only: the edge in a gap among them, the rest to the later windows
        edge = _prefix_edge(s)
        if edge is None:
            raise failure
        t = time.perf_counter()
        at_edge = pencil.count(edge)
        ops.timers["factor"] += time.perf_counter() - t
        below = int(np.count_nonzero(s < edge))
        if at_edge.count > below:  # a slow mode missed, and no room left in the basis to iterate on for it
            raise ConvergenceError(
                f"windows: window 0 (the slowest) did not converge within its basis limit {limit}, and the inertia "
                f"counts {at_edge.count} eigenrates below s = {at_edge.sigma:.6g} where its {s.size} converged "
                f"pairs give {below}; raise maxiter or use method='block-krylov'") from failure
        logger.info("windows: window 0 converged %d of the %d slowest pairs it wants within a basis of %d: its edge "
                    "%.6g below %d of them, the rest to the later windows", s.size, want, lan.m, at_edge.sigma, below)
    elif at_edge is None:
        edge, _ = _gap_edge(s, c1, want)
        if not edge > s[0] * (1 + CLUSTER_WIDTH):  # no gap among the top ones: the widest below them
            edge, _ = _gap_edge(s, 1, want)
        if not edge > s[0] * (1 + CLUSTER_WIDTH):
            return _first_cluster(lan, pencil, s, x, sx, res, k, tol, limit, next_check, ops, kfac)
        t = time.perf_counter()
        at_edge = pencil.count(edge)
        ops.timers["factor"] += time.perf_counter() - t
    edge, count = at_edge.sigma, at_edge.count
    below = int(np.count_nonzero(s < edge))
    if count < below:
        raise SolverError(f"windows: {below} converged eigenrates below s = {edge:.6g}, the inertia counts {count}: "
                          "a spurious pair or a wrong count")
    if count > below:  # the Lanczos missed some slow modes (e.g. a multiple rate): iterate on, for all of them
        logger.info("windows: %d eigenrates below %.6g, %d found: iterating on", count, edge, below)
        s, x, sx, res = _converge(lan, count, 0.0, edge, tol, max(limit, _window_limit(count, b, n, maxiter)),
                                  next_check, "window 0 (the slowest)")
    keep = np.flatnonzero(s < edge)
    stats = {"basis": int(lan.m), "applications": int(lan.applications), "steps": lan.steps, "checks": lan.checks,
             "refined": lan.refined, "deflated": lan.deflated, "count_below_shift": 0, "backend": kfac.backend}
    if partial is not None:  # the rescue of a window 0 that did not converge within its own limit
        stats.update({"rescued": "prefix" if partial else "grown", "wanted": int(want), "limit": int(limit)})
    pairs = _WindowPairs(0.0, edge, 0.0, count, s[keep], x[:, keep], sx[:, keep], res[keep], stats)
    return pairs, at_edge, lan.applications


def _first_window_rescue(lan, want, k, b, n, maxiter, tol, limit, next_check, exc):
    """Window 0 without an edge that did not converge within ``limit``: ``(limit, (s, x, sx, residual))``.

    Without ``maxiter``, the iteration goes on to the basis block-krylov would use for all k pairs,
    ``max(6 k, k + 20 block)``, at most the columns :func:`windows_memory` budgets for a window
    (:func:`_budget_columns`); if that does not converge either (or ``maxiter`` is given), the
    converged prefix of the slowest pairs (:func:`_converged_prefix`) is returned, fewer than ``want``.
    The caller places the edge and certifies it by inertia as for a converged window.  (N = 16384,
    k = 50: window 0 of 28 pairs converged 12 within its 188 vectors; going on took it to 232 and the
    run 6.9 s, the prefix of 10 below its edge and two later windows 8.3 s, block-krylov 4.4 s; load 6-7.)

    Raises
    ------
    ConvergenceError
        ``exc``, fewer than two of the slowest pairs converged (no gap for an edge between them).
    """
    grown = min(_window_limit(k, b, n, maxiter), _budget_columns(k, n))
    if maxiter is None and grown > limit:
        logger.info("windows: window 0 did not converge within %d vectors: going on to %d (block-krylov's for k = %d)",
                    limit, grown, k)
        limit = grown
        try:
            return limit, _converge(lan, want, -np.inf, np.inf, tol, limit, next_check, "window 0 (the slowest)")
        except ConvergenceError as again:
            exc = again
    found = _converged_prefix(lan, tol)
    if found is None:
        raise exc
    return limit, found


def _converged_prefix(lan, tol):
    """The slowest Ritz pairs of a shift-invert basis at 0 that have converged, all before the first that has not.

    As :func:`_converge` accepts at its last step: estimated residual ``<= tol / 100``, true ``<= tol``
    (after one refinement step where it is above ``tol / 10``).  Returns ``(s, x, sx, residual)`` in
    Ritz order, or None if fewer than two.
    """
    ritz = lan.ritz()
    ok = ritz.estimate <= 0.01 * tol
    m = int(ok.size if ok.all() else np.argmin(ok))
    if m < 2:
        return None
    x, s, sx, true = lan.vectors(ritz, m, tol)
    good = true <= tol
    m = int(good.size if good.all() else np.argmin(good))
    if m < 2:
        return None
    return s[:m], x[:, :m], sx[:, :m], true[:m]


def _prefix_edge(s):
    """An edge in the widest relative gap among the top ``max(2, m / 8)`` of ``m`` converged rates, else among all.

    ``s`` ascending; None where no gap is wider than :data:`CLUSTER_WIDTH`.
    """
    m = s.size
    edge, _ = _gap_edge(s, max(1, m - max(2, m // 8)), m)
    if not edge > s[0] * (1 + CLUSTER_WIDTH):
        edge, _ = _gap_edge(s, 1, m)
    return edge if edge > s[0] * (1 + CLUSTER_WIDTH) else None


def _first_cluster(lan, pencil, s, x, sx, res, k, tol, limit, next_check, ops, kfac):
    """:func:`_first_window` for a cluster (:func:`_cluster_window`): the k slowest, the cluster's edges and counts."""
    found = _cluster_window(lan, pencil, s, k, tol, limit, next_check, ops)
    if found[0] is not None:
        s, x, sx, res = found[:4]
    lo = found[4]
    t = time.perf_counter()
    hi = pencil.count(float(s[k - 1]) * (1 + CLUSTER_WIDTH), shifts=())
    ops.timers["factor"] += time.perf_counter() - t
    if hi.count < k or not np.all(s[:k] > lo.sigma):
        raise SolverError(f"windows: a cluster of eigenrates at s = {s[0]:.6g} holds {hi.count} below "
                          f"{hi.sigma:.6g}, fewer than k = {k}; use method='block-krylov'")
    stats = {"basis": int(lan.m), "applications": int(lan.applications), "steps": lan.steps, "checks": lan.checks,
             "refined": lan.refined, "deflated": lan.deflated, "count_below_shift": 0, "backend": kfac.backend,
             "cluster": True, "cluster_edges": [lo.sigma, hi.sigma], "cluster_count": int(hi.count)}
    pairs = _WindowPairs(0.0, hi.sigma, 0.0, int(hi.count), s[:k], x[:, :k], sx[:, :k], res[:k], stats)
    return pairs, hi, lan.applications


def _inner_window(pencil, ops, lo, hi, counts, b, maxiter, rng, sketch, tol, next_check, index):
    """The pairs of ``[lo, hi)``, ``counts`` eigenrates below each edge, by shift-invert at its centre (step 4)."""
    n = ops.n
    count = counts[1] - counts[0]
    width = hi - lo
    t = time.perf_counter()
    for move in (0.0, 0.02, -0.02, 0.05):  # a centre on an eigenrate: its solves are still fine, but not certified
        centre = 0.5 * (lo + hi) + move * width
        fac = pencil.factor(centre)
        if fac.count is not None:
            break
    ops.timers["factor"] += time.perf_counter() - t
    limit = _window_limit(count, b, n, maxiter)
    if limit < count:
        raise InputError(f"windows: maxiter = {maxiter} cannot give the {count} pairs of window {index}")
    lan = _WindowLanczos(fac, ops, b, min(n, limit + b), rng, sketch)
    what = f"window {index} (shift {fac.sigma:.6g})"
    s, x, sx, res = _converge(lan, count, lo, hi, tol, limit, next_check, what)
    order = np.argsort(s)
    s, x, sx, res = s[order], x[:, order], sx[:, order], res[order]
    below_shift = None
    if fac.count is not None:  # a second certificate, free with the centre's factorisation
        below_shift = fac.count - counts[0]
        if below_shift != int(np.count_nonzero(s < fac.sigma)):
            raise SolverError(f"windows: {what} found {int(np.count_nonzero(s < fac.sigma))} eigenrates below its "
                              f"shift, the inertia there counts {below_shift}")
    stats = {"basis": int(lan.m), "applications": int(lan.applications), "steps": lan.steps, "checks": lan.checks,
             "refined": lan.refined, "deflated": lan.deflated, "count_below_shift": below_shift,
             "backend": fac.backend, "probe_residual": fac.residual}
    return _WindowPairs(lo, hi, fac.sigma, count, s, x, sx, res, stats), lan.applications


def _check_distinct(parts):
    """The worst S-overlap of pairs of different windows; above :data:`OVERLAP_MAX` one mode twice: SolverError."""
    worst = 0.0
    for i, a in enumerate(parts):
        na = np.sqrt(np.einsum("ij,ij->j", a.x, a.sx))
        for c in parts[i + 1:]:
            if not (a.s.size and c.s.size):
                continue
            nc = np.sqrt(np.einsum("ij,ij->j", c.x, c.sx))
            overlap = np.abs(a.x.T @ c.sx) / np.outer(na, nc)
            worst = max(worst, float(overlap.max()))
            if overlap.max() > OVERLAP_MAX:
                raise SolverError(f"windows: a mode of the window [{a.lower:.6g}, {a.upper:.6g}) is found again in "
                                  f"[{c.lower:.6g}, {c.upper:.6g}) (S-overlap {overlap.max():.2f}): counted twice")
    return worst


def _check_edges(edges):
    if edges is None:
        return None
    e = np.asarray(edges, dtype=float)
    if e.ndim != 1 or e.size < 1 or not (np.all(np.isfinite(e)) and e[0] > 0 and np.all(np.diff(e) > 0)):
        raise InputError("windows: edges must be a 1-d sequence of finite, positive, increasing rates")
    return e


def windows(system: LinearSystem, k: int, *, tol: float = 1e-8, maxiter=None, seed: int = 0,
            n_windows: int | None = None, edges=None, block: int = 8, sketch: int = 64, backend: str = "auto"):
    """The k slowest eigenrates of eqn:geneigprob in 2-4 windows whose counts are certified by inertia.

    The method is described in the module docstring (:mod:`pipeline.modes_windows`).

    Parameters
    ----------
    system : LinearSystem
        A stable packing (``K_kk`` positive definite).
    k : int
        Number of modes, ``k < 2N' - 2``.
    tol : float
        Target relative eigen-residual on the condensed pencil: a window stops at ``tol / 100``
        (estimated) and checks ``tol / 10`` (true).
    maxiter : int, optional
        Largest basis (operator applications) of each window; default ``max(6 c, c + 20 block)`` for a
        window of c pairs (window 0, if not converged within it: the same for k pairs, at most the
        columns :func:`windows_memory` budgets).  Window 0 stopped by it keeps its converged slowest
        pairs (module docstring, step 1).
    seed : int
        Seed of the random starting blocks, sketches and probe vectors.
    n_windows : int, optional
        Windows J (default :func:`default_window_count`); 1 is shift-invert at 0 with its count certified.
    edges : sequence of float, optional
        The upper edges of the windows, ascending (the first window is ``[0, edges[0])``), instead of
        steps 1-3; at least k eigenrates must lie below the last.  Each is counted by inertia (moved
        down slightly where its count cannot be certified); ``n_windows`` is then ignored.
    block : int
        Block size (vectors per solve and S application).
    sketch : int
        Rows of the Gaussian sketch that estimates ``||S x||``.
    backend : str
        Factorisation backend of the indefinite ``K - sigma B`` (``auto``, ``superlu``, ``pardiso``, ``qdldl``).

    Returns
    -------
    EigenResult
        ``iterations``: operator applications of all windows (refinement included); ``info``: ``windows``
        (per window: ``lower``, ``upper``, ``shift``, ``count`` from the inertia, ``found``,
        ``count_below_shift``, basis, applications, steps, checks, refined and deflated pairs,
        ``condensed_residual``; window 0 not converged within its own limit: ``rescued``, ``"grown"`` or
        ``"prefix"``, the ``wanted`` pairs and its last ``limit``), ``edges`` and ``counts`` (eigenrates
        below each edge), ``edge_trials`` (the trial edges of steps 2 and 3 and their counts), ``n_found``,
        ``n_factorizations`` (``K_uu`` included), ``worst_overlap`` between windows,
        ``condensed_residual``, ``times``, ``wall``, ``backend``.

    Raises
    ------
    InputError
        Bad ``k``, ``block``, ``n_windows`` or a ``maxiter`` below a window's count.
    SolverError
        An unstable packing, a count that cannot be certified, a window holding more eigenrates than its
        count, or a mode found in two windows.
    ConvergenceError
        A window did not converge within ``maxiter``.
    """
    # modes_methods registers this method, so its result type is imported when the method runs, not at import
    from pipeline.modes_methods import EigenResult

    t_start = time.perf_counter()
    system = check_system(system)
    n = system.n_condensed
    n_windows = _check_options(k, n, block, n_windows)
    b = int(min(block, n))
    rng = np.random.default_rng(seed)
    ops = _Operators(system)
    t = time.perf_counter()
    pencil = ShiftedPencil(system, backend, rng, label="windows", remedy="use method='block-krylov'")
    ops.timers["factor"] += time.perf_counter() - t
    given = _check_edges(edges)
    first, at_edge, applications = _first_window(system, ops, k, n_windows, b, maxiter, rng, sketch, tol, pencil,
                                                 _next_check, None if given is None else given[0])
    parts, edges, counts, trials = [first], [0.0, first.upper], [0, first.count], []
    if given is not None:
        t = time.perf_counter()
        for edge in given[1:]:
            res = pencil.count(edge)
            edges.append(res.sigma)
            counts.append(res.count)
        ops.timers["factor"] += time.perf_counter() - t
        if counts[-1] < k or np.any(np.diff(edges) <= 0):
            raise InputError(f"windows: the given edges count {counts[-1]} eigenrates below the last, fewer than "
                             f"k = {k} (or were moved out of order)")
    elif first.count < k:
        points = [(s, i + 1) for i, s in enumerate(first.s)] + [(first.upper, first.count)]
        t = time.perf_counter()
        top, trials = _upper_edge(pencil, k, points, first.upper)
        points += [(p["sigma"], p["count"]) for p in trials]
        trials = list(trials)
        later = n_windows - 1
        if first.stats.get("rescued") == "prefix":  # a short window 0: the later windows of about c_1 each, as planned
            later = max(later, math.ceil((k - first.count) / min(k, math.ceil(k / n_windows))))
        step = (top.count - first.count) / later
        for j in range(1, later):  # interior edges of about equal counts (within a quarter of one)
            target = first.count + step * j
            if not counts[-1] < target < top.count:
                continue
            guess = min(max(_log_log(points, target), edges[-1] * (1 + 1e-6)), top.sigma * (1 - 1e-6))
            res = _find_edge(pencil, math.floor(target - step / 4), math.ceil(target + step / 4),
                             (edges[-1], counts[-1]), (top.sigma, top.count), guess, points, trials)
            if res is not None and edges[-1] < res.sigma < top.sigma and counts[-1] < res.count < top.count:
                edges.append(res.sigma)
                counts.append(res.count)
        edges.append(top.sigma)
        counts.append(top.count)
        ops.timers["factor"] += time.perf_counter() - t
    for j in range(1, len(edges) - 1):
        if counts[j + 1] > counts[j] and counts[j] < k:
            part, apps = _inner_window(pencil, ops, edges[j], edges[j + 1], counts[j:j + 2], b, maxiter, rng,
                                       sketch, tol, _next_check, j)
            parts.append(part)
            applications += apps
    for part in parts:  # a cluster's window holds k of its count (_cluster_window)
        if part.s.size != (k if part.stats.get("cluster") else part.count):
            raise SolverError(f"windows: {part.s.size} pairs in [{part.lower:.6g}, {part.upper:.6g}), the inertia "
                              f"counts {part.count}")
    overlap = _check_distinct(parts)
    s = np.concatenate([p.s for p in parts])
    x = np.hstack([p.x for p in parts])
    res = np.concatenate([p.residual for p in parts])
    order = np.argsort(s)[:k]
    backends = [first.stats["backend"]] + [p.stats["backend"] for p in parts[1:]]
    info = {"n_windows": len(parts), "windows": [p.info() for p in parts], "edges": [float(e) for e in edges],
            "counts": [int(c) for c in counts], "edge_trials": trials, "n_found": int(s.size),
            "n_factorizations": 1 + pencil.factorizations, "worst_overlap": overlap,
            "condensed_residual": float(np.max(res[order])), "times": {a: round(v, 4) for a, v in ops.timers.items()},
            "wall": time.perf_counter() - t_start,
            "backend": _backends(backends, system)}
    logger.info("windows: %d eigenrates in %d windows (counts %s), %d factorisations, worst residual %.2e",
                k, len(parts), np.diff(counts).tolist(), info["n_factorizations"], info["condensed_residual"])
    return EigenResult("windows", s[order], np.ascontiguousarray(x[:, order]), int(applications), info)


def _backends(names, system):
    out = []
    for name in [*names, linalg.backend_names([system.factors.get("B_phi_phi")])]:
        if name and name not in out:
            out.append(name)
    return ",".join(out)


# ---------------------------------------------------------------------------------------------
# the memory estimate (pipeline.resources, through the spec of pipeline.modes_methods.METHODS)


def _budget_columns(k: int, n: int) -> int:
    """Basis columns :func:`windows_memory` budgets per window: ``max(6 c, c + 160)``, ``c = 1.5 k / J + 8`` (<= n)."""
    count = math.ceil(1.5 * k / default_window_count(k)) + 8
    return min(n, max(6 * count, count + 160))


def windows_memory(n_particles: int, k: int | None) -> int:
    """Bytes of :func:`windows`: the matrices, two sparse factors (``K_uu``, ``K - sigma B``), a window's basis.

    A window of ``c = 1.5 k / J`` pairs (J = :func:`default_window_count`) holds V and S V of up to
    ``max(6 c, c + 160)`` columns and its projected matrix; the pairs found (x and S x of up to 1.5 k + 8
    columns) are kept until the end.
    """
    k = int(k or 1)
    n_c = condensed_unknowns(n_particles)
    cols = _budget_columns(k, n_c)
    basis = 8.0 * 2 * n_c * cols + 8.0 * cols * cols
    found = 8.0 * 2 * n_c * (1.5 * k + 8)
    factors = 2 * sparse_factor_bytes(unknowns(n_particles), False)
    return int(matrix_bytes(n_particles) + factors + basis + found)
