"""The shifted pencil ``M(sigma) = K_b - sigma B_b`` of eqn:geneigprob: factorised, counted by inertia, certified.

Sylvester's law of inertia counts the eigenrates of the condensed pencil ``K_kk v = s S v``
(eqn:geneigprob) below a shift ``sigma > 0``: the bordered ``M(sigma)`` (rotations kept) is congruent
to ``diag(-sigma B_phi,phi, K_kk - sigma S)``, so ``neg(M(sigma)) - N_rot`` eigenrates lie below
``sigma`` (:class:`ShiftedPencil`, each factorisation a :class:`ShiftedFactor`).  The count is
certified by the pivots of the factorisation and the residuals of random probe solves.

One implementation for its users: spectrum slicing (:func:`pipeline.dos_methods.slicing_counts`,
the D(s) bin counts), the eigensolver ``windows`` (:func:`pipeline.modes_windows.windows`, its
window edges and shift-invert solves) and the inertia certificate of ``block-krylov``
(:func:`pipeline.modes_methods.inertia_certificate`).  A leaf module: it imports neither of them,
so both sides of the import chain ``dos_methods -> modes -> modes_methods -> modes_windows`` can
use it.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import scipy.sparse as sp

from pipeline import linalg
from pipeline.errors import SolverError
from pipeline.matrices import LinearSystem

logger = logging.getLogger(__name__)

__all__ = ["ShiftedPencil", "ShiftedFactor", "PIVOT_RTOL", "CERTIFY_FACTOR", "N_PROBES", "EDGE_SHIFTS"]

#: A pivot of the LDL^T below this fraction of the largest entry of its row counts as zero.
PIVOT_RTOL = 1e-13
#: A count is certified when the probes' relative residual is below 1 / (CERTIFY_FACTOR sqrt(n)) (:mod:`pipeline.dos`).
CERTIFY_FACTOR = 1e3
#: Random probe vectors per factorisation.
N_PROBES = 2
#: Relative moves of an edge whose count cannot be certified, tried in turn
#: (:meth:`ShiftedPencil.count`, :func:`pipeline.dos_methods.slicing_counts`).
EDGE_SHIFTS = (1e-9, 1e-7, 1e-5, 1e-3)


def _on_pattern(pattern: sp.csc_matrix, a) -> np.ndarray:
    """The entries of ``a`` at the positions of ``pattern`` (CSC, sorted; a's pattern inside it)."""
    a = sp.coo_matrix(a)
    n = pattern.shape[0]
    lin_p = np.repeat(np.arange(n, dtype=np.int64), np.diff(pattern.indptr)) * n + pattern.indices
    lin_a = a.col.astype(np.int64) * n + a.row
    out = np.zeros(pattern.nnz)
    np.add.at(out, np.searchsorted(lin_p, lin_a), a.data)
    return out


class ShiftedFactor:
    """One factorisation of ``M(sigma) = K_b - sigma B_b``: its certified count and solves with ``K_kk - sigma S``.

    Attributes
    ----------
    sigma : float
        The shift.
    count : int or None
        Eigenrates of eqn:geneigprob below ``sigma``, ``neg(M(sigma)) - N_rot`` (None: not
        certified, see ``reason``).
    reason : str
        Why the count is not certified ("" if it is).
    residual : float
        Worst relative residual of the probe solves (NaN where they were not made).
    backend : str
        The factorisation backend ("" if the factorisation failed).
    """

    def __init__(self, sigma, count, reason, residual, backend, solver=None):
        self.sigma = float(sigma)
        self.count = count
        self.reason = reason
        self.residual = residual
        self.backend = backend
        self._solver = solver

    def solve(self, r: np.ndarray) -> np.ndarray:
        """``(K_kk - sigma S)^-1 r`` for a block ``r`` of condensed vectors, ``(2N'-1, m)``.

        Raises
        ------
        SolverError
            The factorisation failed, or was made for its count only (``solves=False``) and its
            inertia was not certified.
        """
        if self._solver is None:
            raise SolverError(f"no solves with K_kk - sigma S at s = {self.sigma:.6g}: {self.reason}")
        return self._solver(r)


class ShiftedPencil:
    """``M(sigma) = K_b - sigma B_b`` over the bordered DOFs, scaled, factorised per sigma, counted, certified.

    What is factorised is the congruent ``M^ = D M D`` (same inertia): the rotations scaled by
    ``1/sqrt(sigma)`` (their block becomes ``-B_phi,phi``, O(1) at any sigma, so the rotational
    eigenvalues ``~ -sigma`` do not look like a near-singular M at small sigma), then every DOF by
    ``1 / sqrt(P_ii)``, ``P_ii = |K_ii| + sigma (D_rot B_b D_rot)_ii`` (unit diagonal of the positive
    companion: the strain border, ``~ N``, is O(1) too).  Eliminating the rotations from
    ``M(sigma)`` leaves ``K_kk - sigma S``, so the condensed part of ``M(sigma)^-1 (r, 0)`` is
    ``(K_kk - sigma S)^-1 r`` (:meth:`ShiftedFactor.solve`).

    A count is certified when the factorisation has no pivot below :data:`PIVOT_RTOL` of its row,
    its strain Schur complement is nonzero and :data:`N_PROBES` random probe solves have a relative
    residual below ``1 / (CERTIFY_FACTOR sqrt(n))``.

    Parameters
    ----------
    system : LinearSystem
    backend : str
        Factorisation backend of the indefinite ``M(sigma)`` (``auto``, ``superlu``, ``pardiso``, ``qdldl``).
    rng : numpy.random.Generator
        Of the probe vectors.
    solves : bool
        True (``windows``, ``block-krylov``): every factor is kept for its solves, so its probes are
        solved and its residual measured even where its inertia cannot be certified.  False (spectrum
        slicing, which wants the counts only): a factor whose inertia cannot be read or has zero
        pivots is returned at once, before the probes (no probe drawn from ``rng``, no solves).
    label : str
        Names the caller in error messages (``"windows"``, ``"spectrum slicing"``).
    remedy : str
        Appended to the message of a count that no edge move certifies (:meth:`count`), e.g.
        ``"use method='block-krylov'"``.

    Attributes
    ----------
    analysis : pipeline.linalg.Analysis
        Of the pattern of ``K_b + B_b``, made once.
    analysis_time, factorization_time : float
        Seconds of the analysis and of all numeric factorisations.
    factorizations : int
        Numeric factorisations made (:meth:`check_damping` included).
    backends : list of str
        The backends of the factorisations of ``M(sigma)``, in order of first use.
    """

    def __init__(self, system: LinearSystem, backend: str, rng, *, solves: bool = True,
                 label: str = "shifted pencil", remedy: str = ""):
        k_in, b_in = system.stiffness.tocsc(), system.damping.tocsc()
        pattern = (abs(k_in) + abs(b_in)).tocsc()
        pattern.sum_duplicates()
        pattern.sort_indices()
        self.indices, self.indptr, self.shape = pattern.indices, pattern.indptr, pattern.shape
        self.columns = np.repeat(np.arange(self.shape[0], dtype=np.int64), np.diff(self.indptr))
        self.k_data, self.b_data = _on_pattern(pattern, k_in), _on_pattern(pattern, b_in)
        self.rot = np.zeros(self.shape[0], dtype=bool)
        self.rot[system.rotation_slice] = True
        self.k_diag, self.b_diag = k_in.diagonal(), b_in.diagonal()
        self.k_s, self.b_s = system.stiffness_strain, system.damping_strain
        self.k_c, self.b_c = system.stiffness_corner, system.damping_corner
        self.nd, self.n_rot = system.n_displacement, system.n_rotation
        self.solves, self.label, self.remedy = bool(solves), label, remedy
        t0 = time.perf_counter()
        self.analysis = linalg.analyze(pattern, "K - sigma B", backend=backend, indefinite=True,
                                       reason="sigma is an eigenrate or the packing is floppy")
        self.analysis_time = time.perf_counter() - t0
        self.rng = rng
        self.n = self.shape[0] + 1
        self.factorizations = 0
        self.factorization_time = 0.0
        self.backends = []

    def scaled(self, sigma):
        """``(A^, a^, c^, d, d_g)``: the interior block, strain column and corner of ``D M(sigma) D``, and D.

        ``d`` is the diagonal of D on the interior DOFs, ``d_g`` its strain entry.
        """
        rot_scale = np.where(self.rot, 1.0 / math.sqrt(sigma), 1.0)
        # |K_ii|: with pre-stress a diagonal entry of K can be negative; any positive scaling is a congruence
        d = rot_scale / np.sqrt((np.abs(self.k_diag) + sigma * self.b_diag) * rot_scale**2)
        d_g = 1.0 / math.sqrt(abs(self.k_c) + sigma * self.b_c)
        data = (self.k_data - sigma * self.b_data) * d[self.indices] * d[self.columns]
        a_mat = sp.csc_matrix((data, self.indices, self.indptr), shape=self.shape)
        a = (self.k_s - sigma * self.b_s) * d * d_g  # K has no strain-rotation coupling
        return a_mat, a, (self.k_c - sigma * self.b_c) * d_g**2, d, d_g

    def check_damping(self) -> None:
        """Refuse a bordered damping that is not positive definite: Sylvester's count needs S and B_phi,phi > 0.

        One factorisation of the Jacobi-scaled interior B with the same analysis, and its strain Schur complement.

        Raises
        ------
        SolverError
            B is not positive definite on the grounded DOFs.
        """
        d = 1.0 / np.sqrt(self.b_diag)
        data = self.b_data * d[self.indices] * d[self.columns]
        bhat = sp.csc_matrix((data, self.indices, self.indptr), shape=self.shape)
        why = ("the damping matrix B is not positive definite on the grounded DOFs (a floppy damping network or a "
               f"bipartite contact network, B_phi,phi singular): {self.label} cannot count eigenrates")
        if not np.all(self.b_diag > 0):
            raise SolverError(why)
        try:
            f = self.analysis.factorize(bhat)
            neg, zero, _ = f.inertia(rtol=PIVOT_RTOL)
        except SolverError:
            raise SolverError(why) from None
        finally:
            self.factorizations += 1
        border = linalg.BorderedSolve(f, self.b_s * d, self.b_c)
        if neg or zero or not border.schur > PIVOT_RTOL * self.b_c:
            raise SolverError(why)

    @staticmethod
    def _inertia(f):
        """``(neg, "")`` of a factor, or ``(None, reason)`` where its inertia cannot be read or has zero pivots."""
        try:
            neg, zero, _ = f.inertia(rtol=PIVOT_RTOL)
        except SolverError as exc:
            return None, str(exc)
        if zero:
            return None, f"{zero} pivots below {PIVOT_RTOL:g} of their row"
        return neg, ""

    def factor(self, sigma: float) -> ShiftedFactor:
        """Factorise ``M(sigma)`` (``sigma > 0``); the count is None where it cannot be certified.

        Raises
        ------
        SolverError
            A certified count outside ``0..2N'-1``: the rotational damping block is not positive definite.
        """
        a_mat, a, c, d, d_g = self.scaled(sigma)
        t1 = time.perf_counter()
        try:
            f = self.analysis.factorize(a_mat)
        except SolverError as exc:
            return ShiftedFactor(sigma, None, f"factorisation failed ({exc})", math.nan, "")
        finally:
            self.factorizations += 1
            self.factorization_time += time.perf_counter() - t1
        if f.backend not in self.backends:
            self.backends.append(f.backend)
        if not self.solves:  # the count only: an unreadable inertia needs no probes
            neg, why = self._inertia(f)
            if neg is None:
                return ShiftedFactor(sigma, None, why, math.nan, f.backend)
        # probes: x = M^-1 b through the bordered solve; r = M x - b = -E x for the factorised M + E
        b = self.rng.standard_normal((self.n, N_PROBES))
        solved = f.solve(np.column_stack([a, b[:-1]]))  # A^-1 a with the probes: one multi-RHS solve
        border = linalg.BorderedSolve(f, a, c, w=solved[:, 0])
        nd = self.nd

        def solve(r):
            r = np.asarray(r, dtype=float).reshape(nd + 1, -1)
            rhs = np.zeros((self.n, r.shape[1]))
            rhs[:nd] = r[:-1] * d[:nd, None]
            rhs[-1] = r[-1] * d_g
            x, xg = border.solve(rhs)
            out = np.empty_like(r)
            out[:-1] = x[:nd] * d[:nd, None]
            out[-1] = xg * d_g
            return out

        if not (np.isfinite(border.schur) and border.schur != 0):
            return ShiftedFactor(sigma, None, "the strain Schur complement is zero", math.nan, f.backend, solve)
        x_in, xg = border.finish(solved[:, 1:], b[-1])
        r = np.vstack([a_mat @ x_in + a[:, None] * xg[None, :], (a @ x_in + c * xg)[None, :]]) - b
        residual = float(np.max(np.linalg.norm(r, axis=0) / np.linalg.norm(b, axis=0)))
        if self.solves:
            neg, why = self._inertia(f)
            if neg is None:
                return ShiftedFactor(sigma, None, why, residual, f.backend, solve)
        if not residual < 1.0 / (CERTIFY_FACTOR * math.sqrt(self.n)):
            return ShiftedFactor(sigma, None, f"probe residual {residual:.1e}: sigma within the resolution of an "
                                 "eigenrate, or growth without pivoting", residual, f.backend, solve)
        count = int(neg + (border.schur < 0)) - self.n_rot
        if not 0 <= count <= nd + 1:
            raise SolverError(f"{self.label}: {count} eigenrates below s = {sigma:.6g} is outside 0..{nd + 1}: the "
                              "rotational damping block is not positive definite")
        return ShiftedFactor(sigma, count, "", residual, f.backend, solve)

    def count(self, sigma: float, shifts=EDGE_SHIFTS) -> ShiftedFactor:
        """A certified count at ``sigma``, or at ``sigma`` moved down by the first of ``shifts`` that certifies.

        Raises
        ------
        SolverError
            No move certifies the count.
        """
        res = self.factor(sigma)
        first = res.reason
        for delta in shifts:
            if res.count is not None:
                return res
            res = self.factor(sigma * (1.0 - delta))
        if res.count is not None:
            return res
        remedy = f"; {self.remedy}" if self.remedy else ""
        raise SolverError(f"{self.label}: the eigenrate count at s = {sigma:.6g} cannot be certified even with the "
                          f"edge moved by {max(shifts, default=0.0):g} ({res.reason}; first: {first}): a cluster of "
                          f"eigenrates there or an unstable elimination{remedy}")
