"""D(s) counting methods behind one signature: the dense spectrum, spectrum slicing, stochastic Lanczos quadrature.

Every method is called as::

    method(system, edges, *, seed=0, **options) -> DOSCounts

with ``system`` a :class:`pipeline.matrices.LinearSystem` and ``edges`` the
ascending bin edges (> 0); the counts are of the eigenrates of the condensed
pencil ``K_kk v = s S v`` (eqn:geneigprob) per bin, ``e_i <= s < e_{i+1}``,
the last bin closed.  :data:`METHODS` maps the names to their specs (the
function, its options, its memory estimate), :data:`AUTO` is ``auto``'s choice
(:func:`choose_counter`); :func:`pipeline.dos.dos_counts` dispatches and warns about the
rates outside the range.  The methods, their certification and where they
fail are described in the module docstring of :mod:`pipeline.dos`.

``dense``
    :func:`dense_counts`: ``scipy.linalg.eigh(K_kk, S, eigvals_only=True)``, then a histogram.
``slicing``
    :func:`slicing_counts`: exact counts by Sylvester's law of inertia, one
    certified symmetric indefinite factorisation per bin edge.
``slq``
    :func:`slq_counts`: estimated counts with standard errors by stochastic
    Lanczos quadrature, one factorisation of B in all.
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

from pipeline import linalg, names
from pipeline.errors import InputError, JamrheoWarning, SolverError
from pipeline.matrices import (
    LinearSystem,
    check_system,
    relative_displacement_operators,
)
from pipeline.memory_model import DOS_BIN_BYTES, SLQ_BIN_BYTES
from pipeline.modes import check_dense_size
from pipeline.modes_methods import METHODS as EIGENSOLVERS
from pipeline.pencil import CERTIFY_FACTOR, EDGE_SHIFTS, N_PROBES, PIVOT_RTOL, ShiftedPencil
from pipeline.registry import AutoRule, MethodSpec, check_registry

logger = logging.getLogger(__name__)

__all__ = [
    "DOSCounts",
    "METHODS",
    "AUTO",
    "AUTO_DENSE_BELOW",
    "choose_counter",
    # the certification constants of pipeline.pencil, re-exported
    "EDGE_SHIFTS",
    "PIVOT_RTOL",
    "CERTIFY_FACTOR",
    "N_PROBES",
    "SLQ_PROBES",
    "SLQ_STEPS",
    "SLQ_MIN_NODES",
    "SLQ_CHANGE_SIGMAS",
    "SLQ_MEMORY",
    "SLQ_CALIBRATED_MODES",
    "check_edges",
    "dense_counts",
    "slicing_counts",
    "slq_counts",
    "probe_covariance_operator",
]

#: Default probe vectors of :func:`slq_counts`.
SLQ_PROBES = 30
#: Default Lanczos steps per probe of :func:`slq_counts`.
SLQ_STEPS = 150
#: A bin of :func:`slq_counts` is unresolved with fewer Ritz nodes per probe near it (:mod:`pipeline.dos`).
SLQ_MIN_NODES = 1.0
#: ... or when its m/2-step estimate differs from the m-step one by more than this many of its standard errors.
#: (Against the standard error of the difference itself, nearly every bulk bin fails at N = 1024: the m/2
#: rule is significantly worse there while the m-step estimates agree with the dense counts, rms z ~ 1.)
SLQ_CHANGE_SIGMAS = 2.0
#: Bytes :func:`slq_counts` may use for the Lanczos bases of a batch of probes.
SLQ_MEMORY = 256e6
#: ``auto`` (:func:`choose_counter`) uses ``dense`` below this many particles N' (after rattler removal) and
#: ``slicing`` from there on: dense is the faster at N = 512, slicing from N = 1024 on (60 bins, p = 1e-4,
#: beta = 1, one thread: the ``dense`` and ``slicing`` cases of ``results/benchmarks/dos.json``, section
#: ``crossover`` of ``benchmarks/dos_benchmark.py``).
AUTO_DENSE_BELOW = 768


@dataclasses.dataclass(frozen=True)
class DOSCounts:
    """Eigenrates of eqn:geneigprob per bin, from one method.

    Attributes
    ----------
    edges : (M + 1,) float64
        Bin edges, ascending (the nominal ones; moved edges are in ``info``).
    count : (M,) float64
        Modes per bin: ``e_i <= s < e_{i+1}``, the last bin closed.
    count_error : (M,) float64
        One standard error of ``count`` (0 where exact: ``dense``, ``slicing``).
    method : str
        The method that counted (a key of :data:`METHODS`).
    n_modes : int
        Number of nonzero-rate modes, ``2N' - 1`` (the length of the
        spectrum :func:`pipeline.modes.relaxational_modes` returns).
    info : dict
        ``backend``, ``wall_time``, ``n_below``, ``n_above`` and the method's
        details (``n_factorizations``, ``shifted_edges``, ``factorization_time``, ...).
    """

    edges: np.ndarray
    count: np.ndarray
    count_error: np.ndarray
    method: str
    n_modes: int
    info: dict = dataclasses.field(default_factory=dict)


# ---------------------------------------------------------------------------------------------
# input


def check_edges(edges) -> np.ndarray:
    """``edges`` as a float64 array, checked: 1-d, at least 2, finite, > 0, strictly increasing.

    Raises
    ------
    InputError
        Otherwise (one line naming the problem).
    """
    e = np.asarray(edges, dtype=float)
    if e.ndim != 1 or e.size < 2:
        raise InputError(f"edges must be a 1-d array of at least 2 bin edges, got shape {e.shape}")
    if not (np.all(np.isfinite(e)) and e[0] > 0 and np.all(np.diff(e) > 0)):
        raise InputError("edges must be finite, > 0 and strictly increasing")
    return e


# ---------------------------------------------------------------------------------------------
# dense


def dense_counts(system: LinearSystem, edges, *, seed: int = 0, driver: str = "gvd") -> DOSCounts:
    """All eigenrates by dense ``eigh(K_kk, S, eigvals_only=True)``, then a histogram (exact).

    Parameters
    ----------
    system : LinearSystem
    edges : (M + 1,) array
        Bin edges, ascending, > 0.
    seed : int
        Unused (the common signature).
    driver : str
        LAPACK driver of :func:`scipy.linalg.eigh`.

    Returns
    -------
    DOSCounts

    Raises
    ------
    SolverError
        Beyond the dense size limit, or S not positive definite.
    """
    t0 = time.perf_counter()
    system = check_system(system)
    edges = check_edges(edges)
    check_dense_size(system, "the dense DOS", "method='slicing'")
    kk = system.condensed_stiffness().toarray()
    s = system.rotation_condensation().dense()
    try:
        w = scipy.linalg.eigh(kk, s, eigvals_only=True, driver=driver, overwrite_a=True, overwrite_b=True,
                              check_finite=False)
    except np.linalg.LinAlgError as exc:
        raise SolverError(f"dense generalized eigh failed ({exc}): the condensed damping S is not positive "
                          "definite (floppy contact network or an unjammed packing)") from None
    count = np.histogram(w, bins=edges)[0].astype(float)
    n_below = int(np.count_nonzero(w < edges[0]))
    n_above = int(np.count_nonzero(w > edges[-1]))
    info = {"backend": linalg.backend_names([system.factors.get("B_phi_phi")]), "driver": driver,
            "n_below": n_below, "n_above": n_above, "wall_time": time.perf_counter() - t0}
    return DOSCounts(edges, count, np.zeros_like(count), "dense", int(w.size), info)


# ---------------------------------------------------------------------------------------------
# spectrum slicing


def slicing_counts(system: LinearSystem, edges, *, seed: int = 0, backend: str = "auto",
                   shifts=EDGE_SHIFTS) -> DOSCounts:
    """Exact bin counts by spectrum slicing (Sylvester's law of inertia; :mod:`pipeline.dos`).

    One certified factorisation of ``K_b - sigma B_b`` per edge (:meth:`pipeline.pencil.ShiftedPencil.factor`,
    counts only: ``solves=False``); an edge whose count is not certified is moved by ``shifts``.

    Parameters
    ----------
    system : LinearSystem
    edges : (M + 1,) array
        Bin edges, ascending, > 0.
    seed : int
        Seed of the probe vectors and of the norm estimates.
    backend : {"auto", "superlu", "pardiso"}
        The symmetric indefinite factorisation whose inertia is read
        (:meth:`pipeline.linalg.Factorization.inertia`): ``superlu`` (LDL^T
        without pivoting), ``pardiso`` (MKL, Bunch-Kaufman, where installed);
        ``auto`` as :func:`pipeline.linalg.analyze` with ``indefinite=True``
        chooses (pardiso for large systems if installed).  The Cholesky backends cannot
        factorise the indefinite ``K - sigma B``.
    shifts : sequence of float
        Relative moves of an edge whose count cannot be certified (:data:`pipeline.pencil.EDGE_SHIFTS`).

    Returns
    -------
    DOSCounts
        ``info``: ``backend``, ``ordering``, ``n_factorizations``,
        ``analysis_time``, ``factorization_time`` (total), ``shifted_edges``
        (one dict per moved edge: ``index``, ``nominal``, ``used``,
        ``delta``, ``reason``, ``n_on_edge``), ``worst_probe_residual``,
        ``n_below``, ``n_above``, ``wall_time``.

    Raises
    ------
    InputError
        Bad edges or backend.
    SolverError
        ``B_phi,phi`` or S is singular, or an edge's count cannot be certified
        with any of ``shifts``.
    """
    t0 = time.perf_counter()
    system = check_system(system)
    edges = check_edges(edges)
    if backend not in ("auto", "superlu", "pardiso", "qdldl"):
        raise InputError(f"slicing needs the inertia of an indefinite LDL^T: backend auto, superlu, pardiso or qdldl, "
                         f"got {backend!r}")
    rng = np.random.default_rng(seed)
    pencil = ShiftedPencil(system, backend, rng, solves=False, label="spectrum slicing")
    pencil.check_damping()
    n_modes = system.n_condensed
    last = edges.size - 1
    cumulative = np.zeros(edges.size, dtype=np.int64)
    used = edges.copy()
    shifted = []
    residuals = []
    for i, edge in enumerate(edges):
        res = pencil.factor(edge)
        if res.count is None:
            direction = 1.0 if i == last else -1.0  # numpy.histogram: [e_i, e_i+1), the last bin closed
            first_reason = res.reason
            for delta in shifts:
                sigma = edge * (1.0 + direction * delta)
                res = pencil.factor(sigma)
                logger.debug("edge %d (%.6g) moved by %+.0e: %s", i, edge, direction * delta,
                             res.reason or "certified")
                if res.count is not None:
                    other = pencil.factor(edge * (1.0 - direction * delta))
                    on_edge = abs(other.count - res.count) if other.count is not None else None
                    shifted.append({"index": i, "nominal": float(edge), "used": float(sigma),
                                    "delta": float(direction * delta), "reason": first_reason,
                                    "n_on_edge": on_edge})
                    used[i] = sigma
                    break
            else:
                raise SolverError(
                    f"spectrum slicing: the count at edge {i} (s = {edge:.6g}) cannot be certified even with the "
                    f"edge moved by {max(shifts):g} ({res.reason}; first: {first_reason}): an eigenrate cluster "
                    "on the edge or an unstable elimination; use method='dense' or other edges")
        cumulative[i] = res.count  # in 0..n_modes, else the pencil raised
        residuals.append(res.residual)
    if np.any(np.diff(used) <= 0) or np.any(np.diff(cumulative) < 0):
        raise SolverError("spectrum slicing: the counts at the edges are not monotonic (edges closer than the "
                          "edge moves, or an uncertified count); use fewer bins or method='dense'")
    count = np.diff(cumulative).astype(float)
    n_below, n_above = int(cumulative[0]), int(n_modes - cumulative[-1])
    for s in shifted:
        logger.info("slicing: edge %d moved from %.6g to %.6g (%d eigenrates within the move; %s)", s["index"],
                    s["nominal"], s["used"], -1 if s["n_on_edge"] is None else s["n_on_edge"], s["reason"])
    info = {
        "backend": ",".join(pencil.backends),
        "ordering": pencil.analysis.ordering,
        "n_factorizations": pencil.factorizations,
        "analysis_time": pencil.analysis_time,
        "factorization_time": pencil.factorization_time,
        "shifted_edges": shifted,
        "worst_probe_residual": float(np.nanmax(residuals)),
        "n_below": n_below, "n_above": n_above,
        "wall_time": time.perf_counter() - t0,
    }
    return DOSCounts(edges, count, np.zeros_like(count), "slicing", int(n_modes), info)


# ---------------------------------------------------------------------------------------------
# stochastic Lanczos quadrature


def probe_covariance_operator(system: LinearSystem):
    """``D`` and ``w`` with ``D^T diag(w) D`` the bordered damping B (eqn:R), for probes of covariance B.

    The Rayleigh dissipation is a sum of per-contact rank-one terms,
    ``R = 1/2 sum_c b_par (Delta u_par)^2 + b_perp (sliding)^2`` (eqn:R), so
    over bordered vectors ``B = par^T b_par par + slide^T b_perp slide`` with
    the maps of :func:`pipeline.matrices.relative_displacement_operators`
    (``b_par = k tau0 = 1``, ``b_perp = beta``, as :func:`pipeline.matrices.damping_matrix`).
    ``y = D^T diag(w)^(1/2) g`` with ``g ~ N(0, I)`` then has covariance exactly B.

    Parameters
    ----------
    system : LinearSystem

    Returns
    -------
    d : scipy.sparse.csr_matrix, (d M, n+1)
        The normal relative displacements (M rows), then the sliding ((d - 1) M rows: along the one
        tangent of each contact in d = 2, along ``t_1`` then ``t_2`` in d = 3).
    w : (d M,) float64
        ``b_par`` for the normal rows, ``b_perp`` for the sliding rows.
    """
    system = check_system(system)
    par, _, slide = relative_displacement_operators(system)
    d = sp.vstack([par, slide], format="csr")
    # M normal rows, (d - 1) M sliding rows (one per contact and tangent, d = 3: t_1 then t_2)
    w = np.concatenate([np.ones(par.shape[0]), np.full(slide.shape[0], float(system.beta))])
    return d, w


class _CondensedPencil:
    """The condensed pencil ``(K_kk, S)`` of eqn:geneigprob with S applied and inverted through B's factor.

    ``S^-1 = (B_b^-1)_kk`` (the inverse of a Schur complement is a block of
    the inverse), so one factorisation of the interior B
    (:meth:`LinearSystem.factorization`) and its scalar strain Schur complement
    invert S; ``S x`` is :meth:`RotationCondensation.operator`.
    """

    def __init__(self, system: LinearSystem):
        self.system = system
        self.keep = system.condensed_index
        self.n = self.keep.size
        self.k_kk = system.condensed_stiffness().tocsr()
        self.s_op = system.rotation_condensation().operator()
        self.factor = system.factorization("B")
        self.border = linalg.BorderedSolve(self.factor, np.asarray(system.damping_strain, dtype=float),
                                           system.damping_corner)
        if not self.border.schur > PIVOT_RTOL * abs(system.damping_corner):
            raise SolverError("the damping matrix B is not positive definite on the strain (a floppy damping "
                              "network): stochastic Lanczos quadrature needs S > 0")

    def solve_bordered(self, y: np.ndarray) -> np.ndarray:
        """``B_b^-1 y`` for a block ``y`` of bordered vectors, (n+1, k)."""
        x, xg = self.border.solve(np.ascontiguousarray(y))
        return np.vstack([x, xg[None, :]])

    def solve_s(self, r: np.ndarray) -> np.ndarray:
        """``S^-1 r`` for a block of condensed vectors, (2N'-1, k)."""
        y = np.zeros((self.system.n_interior + 1, r.shape[1]))
        y[self.keep] = r
        return self.solve_bordered(y)[self.keep]

    def apply_s(self, x: np.ndarray) -> np.ndarray:
        """``S x`` for a block of condensed vectors."""
        return np.asarray(self.s_op.matmat(np.ascontiguousarray(x))).reshape(x.shape)


def _lanczos_block(pencil: _CondensedPencil, v: np.ndarray, steps: int):
    """``steps`` Lanczos steps on ``S^-1 K_kk`` in the S inner product from each column of ``v``.

    Full reorthogonalisation (one classical Gram-Schmidt pass in the S inner
    product after the three-term recurrence, against every earlier vector).

    Returns
    -------
    alpha : (k, steps) ; beta : (k, steps - 1) ; length : (k,) int
        The tridiagonals ``T`` of the probes and how many steps each ran
        (fewer where the Krylov space became invariant: ``beta`` below
        ``1e-10`` of the largest ``|alpha|``).
    orthogonality_loss : float
        ``max |Q^T S Q - I|`` over the probes.
    """
    n, k = v.shape
    q_basis = np.zeros((k, steps, n))
    p_basis = np.zeros((k, steps, n))  # S q
    sv = pencil.apply_s(v)
    norm = np.sqrt(np.einsum("ik,ik->k", v, sv))
    q, p = v / norm, sv / norm
    alpha = np.zeros((k, steps))
    beta = np.zeros((k, steps))
    length = np.full(k, steps)
    active = np.ones(k, dtype=bool)
    scale = np.zeros(k)
    for j in range(steps):
        q_basis[:, j], p_basis[:, j] = q.T, p.T
        r = np.asarray(pencil.k_kk @ q)
        alpha[:, j] = np.einsum("ik,ik->k", q, r)
        scale = np.maximum(scale, np.abs(alpha[:, j]))
        if j == steps - 1:
            break
        w = pencil.solve_s(r) - q * alpha[:, j]
        if j:
            w -= q_basis[:, j - 1].T * beta[:, j - 1]
        wt = np.ascontiguousarray(w.T)
        c = np.matmul(p_basis[:, : j + 1], wt[:, :, None])  # <q_i, w>_S = (S q_i)^T w, (k, j+1, 1)
        wt -= np.matmul(c.transpose(0, 2, 1), q_basis[:, : j + 1])[:, 0]
        w = wt.T
        sw = pencil.apply_s(w)
        b = np.sqrt(np.maximum(np.einsum("ik,ik->k", w, sw), 0.0))
        stop = active & ~(b > 1e-10 * scale)
        length[stop] = j + 1
        active &= ~stop
        beta[:, j] = np.where(active, b, 0.0)
        inv = np.where(active, 1.0 / np.where(b > 0, b, 1.0), 0.0)
        q, p = w * inv, sw * inv
    gram = np.matmul(q_basis, p_basis.transpose(0, 2, 1))
    loss = 0.0
    for i in range(k):
        m = length[i]
        loss = max(loss, float(np.max(np.abs(gram[i, :m, :m] - np.eye(m)))))
    return alpha, beta[:, : steps - 1], length, loss


def _gauss_nodes(alpha, beta, m):
    """Nodes and weights of the m-point Gauss rule of one probe: eigenpairs of its leading m x m T."""
    if m == 1:
        return alpha[:1].copy(), np.ones(1)
    theta, u = scipy.linalg.eigh_tridiagonal(alpha[:m], beta[: m - 1])
    return theta, u[0] ** 2


#: Modes (2N' - 1) up to which slq's errors were found calibrated (N = 256-1024 tested; wrong by 6 errors at 16384)
SLQ_CALIBRATED_MODES = 2048


def slq_counts(system: LinearSystem, edges, *, seed: int = 0, n_probe: int = SLQ_PROBES,
               lanczos_steps: int = SLQ_STEPS, memory: float = SLQ_MEMORY) -> DOSCounts:
    """Bin counts by stochastic Lanczos quadrature (Hutchinson + Gauss), with their errors (:mod:`pipeline.dos`).

    Parameters
    ----------
    system : LinearSystem
    edges : (M + 1,) array
        Bin edges, ascending, > 0.
    seed : int
        Seed of the probes (a result is reproducible for a seed).
    n_probe : int
        Probe vectors (>= 2: the error is their standard error).
    lanczos_steps : int
        Lanczos steps per probe, m (at most ``2N' - 1``; >= 4).
    memory : float
        Bytes for the Lanczos bases; the probes run in batches that fit.

    Returns
    -------
    DOSCounts
        ``count`` and ``count_error`` NaN in the bins the quadrature cannot
        resolve; ``info``: ``n_probe``, ``lanczos_steps``, ``seed``,
        ``unresolved`` (bin indices), ``unresolved_below`` (the upper edge
        of the highest unresolved bin below the resolved bin with the most
        modes, NaN if none), ``unresolved_above`` (the lower edge of the
        lowest unresolved bin above it), ``coverage`` (mean Ritz nodes per
        probe near each bin), ``nodes_in_bin``, ``half_step_change`` and its
        ``half_step_change_error``, ``sample_error`` (over probes) and
        ``error_floor`` (``count_error`` is the larger),
        ``orthogonality_loss``, ``n_below``, ``n_above`` (rounded
        estimates) with ``n_below_estimate``, ``n_above_estimate`` and their
        errors, ``backend``, ``wall_time``.

    Notes
    -----
    ``count_error`` is the spread over probes (with the Hutchinson floor); it
    does not include the bias of the m-node Gauss rule. At N = 256-1024 the
    errors are calibrated, but at N = 16384 (``results/benchmarks/dos.json``)
    a resolved bulk bin was 6 errors from the exact count: treat the estimates
    as indicative and use ``slicing`` for numbers with error bars.

    Raises
    ------
    InputError
        Bad edges, ``n_probe`` or ``lanczos_steps``.
    SolverError
        B or S not positive definite.
    """
    t0 = time.perf_counter()
    system = check_system(system)
    edges = check_edges(edges)
    for name, value, low in (("n_probe", n_probe, 2), ("lanczos_steps", lanczos_steps, 4)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise InputError(f"{name} must be an integer >= {low}, got {value!r}")
    pencil = _CondensedPencil(system)
    n = pencil.n
    if n > SLQ_CALIBRATED_MODES:
        # measured: at N = 16384 a resolved bulk bin was 6 errors off (results/benchmarks/dos.json)
        warnings.warn(f"slq on {n} modes: above {SLQ_CALIBRATED_MODES} its errors were not found calibrated "
                      f"(they omit the Gauss-rule bias); treat the counts as indicative, or use method='slicing'",
                      JamrheoWarning, stacklevel=2)
    steps = int(min(lanczos_steps, n))
    rng = np.random.default_rng(seed)
    d, w = probe_covariance_operator(system)
    g = rng.standard_normal((d.shape[0], n_probe))
    y = np.asarray(d.T @ (np.sqrt(w)[:, None] * g))  # covariance B_b
    v = pencil.solve_bordered(y)[pencil.keep]  # covariance (B_b^-1)_kk = S^-1
    batch = int(max(1, min(n_probe, memory // (2 * 8 * n * steps))))
    n_bins = edges.size - 1
    lo = edges[:-1] ** 2 / edges[1:]  # the bin widened by its own (log) width on each side
    hi = edges[1:] ** 2 / edges[:-1]
    est = np.zeros((2, n_probe, n_bins))  # m steps, m/2 steps
    below = np.zeros((2, n_probe))
    above = np.zeros((2, n_probe))
    nodes_near = np.zeros(n_bins)
    nodes_in = np.zeros(n_bins)
    loss = 0.0
    lengths = []
    for start in range(0, n_probe, batch):
        cols = slice(start, min(start + batch, n_probe))
        alpha, beta, length, lost = _lanczos_block(pencil, v[:, cols], steps)
        loss = max(loss, lost)
        lengths.extend(length.tolist())
        for b, i in enumerate(range(cols.start, cols.stop)):
            for level, m in enumerate((length[b], max(1, length[b] // 2))):
                theta, tau2 = _gauss_nodes(alpha[b], beta[b], int(m))
                weight = n * tau2  # the probe normalised to ||v||_S^2 = n (pipeline.dos docstring)
                est[level, i] = np.histogram(theta, bins=edges, weights=weight)[0]
                below[level, i] = weight[theta < edges[0]].sum()
                above[level, i] = weight[theta > edges[-1]].sum()
                if level == 0:
                    nodes = np.sort(theta)
                    nodes_near += np.searchsorted(nodes, hi, "right") - np.searchsorted(nodes, lo, "left")
                    nodes_in += np.histogram(theta, bins=edges)[0]
    count = est[0].mean(axis=0)
    sample_error = est[0].std(axis=0, ddof=1) / math.sqrt(n_probe)
    c = np.clip(count, 0.0, n)
    floor = np.sqrt(2.0 * c * (n - c) / (n + 2.0) / n_probe)  # exact quadrature, probes uniform on the sphere
    error = np.maximum(sample_error, floor)
    diff = est[0] - est[1]
    change = np.abs(diff.mean(axis=0))
    change_error = diff.std(axis=0, ddof=1) / math.sqrt(n_probe)
    coverage = nodes_near / n_probe
    unresolved = (coverage < SLQ_MIN_NODES) | (nodes_in == 0) | (change > SLQ_CHANGE_SIGMAS * error)
    count[unresolved] = np.nan
    error[unresolved] = np.nan
    idx = np.flatnonzero(unresolved)
    resolved = np.flatnonzero(~unresolved)
    peak = int(resolved[np.argmax(count[resolved])]) if resolved.size else n_bins  # the bulk of the spectrum
    low, high = idx[idx < peak], idx[idx > peak]
    n_below, n_above = float(below[0].mean()), float(above[0].mean())
    info = {
        "backend": linalg.backend_names([pencil.factor]),
        "n_probe": int(n_probe), "lanczos_steps": steps, "seed": int(seed), "batch": batch,
        "lanczos_lengths": lengths,
        "unresolved": idx.tolist(),
        "unresolved_below": float(edges[low[-1] + 1]) if low.size else float("nan"),
        "unresolved_above": float(edges[high[0]]) if high.size else float("nan"),
        "coverage": coverage, "nodes_in_bin": nodes_in / n_probe, "half_step_change": change,
        "half_step_change_error": change_error, "sample_error": sample_error, "error_floor": floor,
        "orthogonality_loss": loss,
        "n_below": int(round(n_below)), "n_above": int(round(n_above)),
        "n_below_estimate": n_below, "n_above_estimate": n_above,
        "n_below_error": float(below[0].std(ddof=1) / math.sqrt(n_probe)),
        "n_above_error": float(above[0].std(ddof=1) / math.sqrt(n_probe)),
        "n_factorizations": 1,
        "wall_time": time.perf_counter() - t0,
    }
    if idx.size:
        logger.info("slq: %d of %d bins unresolved by %d Lanczos steps (below s = %.3g, above s = %.3g)",
                    idx.size, n_bins, steps, info["unresolved_below"], info["unresolved_above"])
    return DOSCounts(edges, count, error, "slq", int(n), info)


# ---------------------------------------------------------------------------------------------
# the memory estimates (pipeline.resources) and auto's choice, read from the table below


def _dense_counts_memory(n_particles: int, n_bins: int, n_probe: int) -> int:
    """The dense eigendecomposition (the estimate of the eigensolver ``dense``) and the bins."""
    return int(EIGENSOLVERS["dense"].memory(n_particles, None) + DOS_BIN_BYTES * int(n_bins))


def _slicing_memory(n_particles: int, n_bins: int, n_probe: int) -> int:
    """One real sparse factorisation at a time (the estimate of ``shift-invert`` for one mode) and the bins."""
    return int(EIGENSOLVERS["shift-invert"].memory(n_particles, 1) + DOS_BIN_BYTES * int(n_bins))


def _slq_memory(n_particles: int, n_bins: int, n_probe: int) -> int:
    """As slicing's (one factorisation, the Lanczos vectors), and per bin the estimates of every probe."""
    per_bin = DOS_BIN_BYTES + SLQ_BIN_BYTES * int(n_probe)
    return int(EIGENSOLVERS["shift-invert"].memory(n_particles, 1) + per_bin * int(n_bins))


def choose_counter(n_particles: int, dense_below: int = AUTO_DENSE_BELOW) -> str:
    """The counting method ``auto`` stands for at ``n_particles``: ``dense`` below ``dense_below``, else ``slicing``.

    Never ``slq``: ``auto`` is exact. :func:`pipeline.dos.resolve_method` passes the
    ``AUTO_DENSE_BELOW`` of :mod:`pipeline.dos` (this module's value, re-exported there, where a
    benchmark or a test may set it).

    >>> choose_counter(256), choose_counter(4096), choose_counter(256, dense_below=0)
    ('dense', 'slicing', 'slicing')
    """
    return "dense" if n_particles < dense_below else "slicing"


#: Name -> counting method spec (:class:`pipeline.registry.MethodSpec`; :data:`pipeline.dos.DOS_METHODS`): the
#: options each takes through :func:`pipeline.dos.dos_counts` and its memory estimate
#: (:func:`pipeline.resources.dos_memory`).
METHODS = {
    "dense": MethodSpec("dense", dense_counts, options=("driver",), dense=True, memory=_dense_counts_memory),
    "slicing": MethodSpec("slicing", slicing_counts, options=("backend", "shifts"), memory=_slicing_memory),
    "slq": MethodSpec("slq", slq_counts, options=("n_probe", "lanczos_steps", "memory"), memory=_slq_memory),
}
#: ``auto``: :func:`choose_counter` (:func:`pipeline.dos.resolve_method`), which takes ``dense`` or ``slicing``.
AUTO = AutoRule(choose_counter, candidates=("dense", "slicing"))
check_registry(METHODS, names.DOS_COUNTERS, "pipeline.dos_methods.METHODS", auto=AUTO)
