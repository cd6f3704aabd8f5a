"""Relaxational modes of an overdamped packing and their compliance (paper sec. IV).

Eigenproblem (eqn:geneigprob)
-----------------------------
Without driving the Laplace-transformed equation of motion is
``(K + s B) v = 0``.  With the paper's sign convention ``s_n > 0`` is the
absolute relaxation rate, i.e. ``K v = s B v``, over the bordered DOFs of
:class:`pipeline.matrices.LinearSystem` (interior DOFs and the strain
``gamma``: stress-free relaxation, ``sigma = 0``).

* The two translations (d in d dimensions) are removed exactly by grounding particle 0
  (:func:`pipeline.matrices.linear_system`).
* K has no rotational entries, so (K, B) has N' exact zero rates along the
  rotations (3N' for spheres, d = 3: three rotations each).  They are
  eliminated exactly, never found and thrown away: the rotational rows of
  eqn:geneigprob read ``s (B_phi,k v_k + B_phi,phi phi) = 0``,
  so for ``s != 0`` ``phi = -B_phi,phi^-1 B_phi,k v_k`` and the nonzero rates
  are those of the *condensed pencil* ``K_kk v = s S v`` with
  ``S = B_kk - B_k,phi B_phi,phi^-1 B_phi,k`` over k = (displacements of
  particles 1..N'-1, gamma), size ``2N' - 1`` (``3N' - 2`` in d = 3;
  :attr:`~pipeline.matrices.LinearSystem.n_condensed`,
  :meth:`~pipeline.matrices.LinearSystem.condensed_stiffness`,
  :class:`pipeline.matrices.RotationCondensation`).  At beta = 0 the rotations are
  absent and S is the bordered B.  S is positive definite for a rigid
  contact network; K_kk is positive definite for a stable packing
  (with pre-stress it may be indefinite: negative rates mean an unstable
  packing; they are reported with a :class:`~pipeline.errors.JamrheoWarning`).

Eigenvectors are S-normalised, ``v^T S v = <s_n|B|s_n> = 1``, stored in the
condensed layout; :meth:`Modes.bordered_vectors` restores the rotations
(bordered layout of :class:`~pipeline.matrices.LinearSystem`).

Per-mode quantities
-------------------
``shear_coupling``
    ``<s_n|sigma_hat> = Omega v_gamma``.
``mode_viscosity``
    ``eta_n = k <s_n|B|s_n> / |<s_n|sigma_hat>|^2`` (text after eqn:J).
``nonaffinity``
    ``Gamma_n``, ``Gamma_n^2 = mean_c (Delta u_perp)^2 / mean_c (Delta u_par)^2``
    over all contacts (eqn:Gamma), affine part ``gamma E r_ij`` included.  In
    d = 3 the tangential relative displacement of a contact is a 2-vector and
    ``(Delta u_perp)^2 = |Delta u - (n . Delta u) n|^2``, the sum over the two
    tangents ``t_1``, ``t_2`` (which does not depend on their choice).
``ur_residual``
    ``|s_n - <K>/<B>| / |s_n|`` with the bordered K and B and the
    restored rotations (eqn:UR).
``residual``
    ``||K v - s B v|| / (||K v|| + |s| ||B v||)`` with the bordered
    sparse matrices (the condensed residual plus the rotational rows).

Complex compliance (eqn:J)
--------------------------
Expanding the response to ``sigma sigma_hat`` in the modes::

    J*(omega) = (1/Omega) sum_n |<s_n|sigma_hat>|^2 / (<s_n|B|s_n> (s_n + i omega))
              = (1/Omega) sum_n 1 / (eta_n (s_n + i omega)),

so ``J'' < 0`` as in the paper, and ``G* = 1/J*``: a series circuit of
Kelvin-Voigt elements, one per mode (fig. circuit; :func:`modal_compliance`,
:func:`compliance_from_modes`; the G* method ``spectral`` of
:mod:`pipeline.response_methods` sums all modes).  At omega -> 0,
``J'(0) = 1/G0 = (1/Omega) sum_n 1/(eta_n s_n)``; at beta = 0 without
pre-stress ``S = tau0 K`` so every rate is ``1/tau0`` and ``G* = G0 (1 + i omega tau0)``
(eqn:beta0).

Methods (:func:`relaxational_modes`; implemented in :mod:`pipeline.modes_methods`)
----------------------------------------------------------------------------------
``dense``
    ``scipy.linalg.eigh(K_kk, S, driver="gvd")``: all ``2N' - 1`` modes;
    refused beyond :data:`DENSE_MAX_PARTICLES` particles.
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
    and recorded in ``info["rounds"]``.  Shift-invert is much faster for
    the k slowest modes (``results/benchmarks/modes.json``, made by
    ``benchmarks/modes_benchmark.py``).
``block-krylov``
    Block shift-invert Lanczos on ``T = K_kk^-1 S`` (self-adjoint in the S
    inner product) with the factorisations of ``shift-invert``: one
    multi-right-hand-side K solve and one S application per block of
    vectors, S-orthogonalisation against the whole basis (BLAS-3) where the
    measured loss of S-orthogonality asks for it, the relative residuals
    estimated from the block-Lanczos relation and checked on the condensed
    pencil before return (:func:`pipeline.modes_methods.block_krylov`).
    Faster than ``shift-invert`` for k = 200 with every backend, its pairs
    converged less tightly (both within ``tol``); the times and residuals
    are in ``results/benchmarks/modes_eig.json`` (N = 4096,
    ``benchmarks/modes_benchmark.py --eig``) and ``scale.json`` (section
    ``modes``, N = 16384, ``benchmarks/scale_benchmark.py``).  The default
    for ``k``. Its result is certified by one inertia count just above the
    k-th rate (``certify=True``, :func:`pipeline.modes_methods.inertia_certificate`;
    ``info["certificate"]``): a missed mode is iterated for, a spurious one
    raises, never returned silently.
``windows``
    The wanted band split into 2-4 windows whose counts are certified by
    inertia (Sylvester's law, as D(s) slicing counts them): one
    factorisation and a block shift-invert Lanczos per window, for exactly
    the window's count of pairs; no mode missed, none counted twice
    (:func:`pipeline.modes_windows.windows`). Certified but slower than
    block-krylov at N <= 1024 (``results/benchmarks/modes_windows.json``).

Every method's pairs are checked on the bordered sparse matrices; a pair
whose relative residual exceeds ``tol`` raises
:class:`~pipeline.errors.ConvergenceError` (never returned silently).

Every method works on sphere packings (d = 3: ``3N' - 2`` modes; ``lobpcg``'s
aggregation takes the three translations as candidates); ``tests/test_methods3d.py``
checks them, eta_n and Gamma_n against ``dense`` and against the full-layout
fields. :data:`DENSE_MAX_PARTICLES` counts particles in either dimension (a
sphere system's dense matrices are (3/2)^2 those of as many disks).
"""

from __future__ import annotations

import dataclasses
import logging
import time
import warnings

import numpy as np

from pipeline.dimension import DIM, dimension
from pipeline.errors import ConvergenceError, InputError, JamrheoWarning, SolverError
from pipeline.matrices import (
    LinearSystem,
    check_system,
    relative_displacement_operators,
)
from pipeline.modes_methods import AUTO as DEFAULT_EIGENSOLVER
from pipeline.modes_methods import METHODS as EIGENSOLVERS

logger = logging.getLogger(__name__)

__all__ = [
    "DENSE_MAX_PARTICLES",
    "MODES_METHODS",
    "Modes",
    "relaxational_modes",
    "compliance_from_modes",
    "modal_compliance",
    "dense_size_limit",
    "check_dense_size",
]

#: Largest number of particles for which the dense (spectral) methods are allowed (the dense
#: eigensolver here and the G* method ``spectral``): a dense complex (3N+1)^2 eigenproblem beyond
#: this does not fit the 24 GiB machines.
DENSE_MAX_PARTICLES = 8192
#: Names of the eigensolvers of :func:`relaxational_modes`.
MODES_METHODS = tuple(EIGENSOLVERS)


def dense_size_limit(dim: int = DIM) -> int:
    """Largest N' for dense eigensolves: :data:`DENSE_MAX_PARTICLES` disks, or spheres of as large matrices.

    (:meth:`pipeline.dimension.Dimension.largest_dense`: 5461 spheres.)
    """
    return dimension(dim).largest_dense(DENSE_MAX_PARTICLES)


def check_dense_size(system: LinearSystem, what: str, sparse_methods: str) -> None:
    """Raise :class:`~pipeline.errors.SolverError` if ``system`` is too large for dense matrices.

    Parameters
    ----------
    system : LinearSystem
    what : str
        What needs the dense matrices (starts the message).
    sparse_methods : str
        The methods to use instead (ends the message).
    """
    limit = dense_size_limit(system.dim.d)
    if system.n_particles > limit:
        n = system.n_condensed
        raise SolverError(
            f"{what} needs dense {n} x {n} matrices ({2 * 8 * n * n / 2**30:.1f} GiB) for "
            f"N' = {system.n_particles} particles, above the dense limit of {limit}; "
            f"use {sparse_methods}"
        )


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
        return system.rotation_condensation().restore(self.vectors)


# ---------------------------------------------------------------------------------------------
# diagnostics


def _diagnostics(system: LinearSystem, s: np.ndarray, vk: np.ndarray):
    """Bordered-matrix checks and per-mode quantities of condensed pairs (see the module docstring)."""
    condensation = system.rotation_condensation()
    vb = condensation.restore(vk)
    kb = system.bordered_stiffness()
    bb = condensation.bordered_damping
    kv = np.asarray(kb @ vb)
    bv = np.asarray(bb @ vb)
    r = kv - bv * s[None, :]

    def norms(a):  # column norms (einsum: ~3x np.linalg.norm(axis=0) on these C-ordered blocks)
        return np.sqrt(np.einsum("ij,ij->j", a, a))

    denom = norms(kv) + np.abs(s) * norms(bv)
    with np.errstate(divide="ignore", invalid="ignore"):
        residual = norms(r) / denom
        vkv = np.einsum("ij,ij->j", vb, kv)
        vbv = np.einsum("ij,ij->j", vb, bv)
        ur = np.abs(s - vkv / vbv) / np.abs(s)
    coupling = system.volume * vk[-1]
    with np.errstate(divide="ignore"):
        eta = vbv / coupling**2
    d_par, d_perp, _ = relative_displacement_operators(system)
    par2 = np.mean(np.asarray(d_par @ vb) ** 2, axis=0)
    # |Delta u_perp|^2 per contact: the d - 1 tangential components (rows k M + c) summed, then the
    # mean over the M contacts (d = 2: one component, the sum of one term is exact)
    tangential = np.asarray(d_perp @ vb).reshape(system.dim.d - 1, d_par.shape[0], -1)
    perp2 = np.mean(np.sum(tangential**2, axis=0), axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        gamma_n = np.sqrt(perp2 / par2)
    return dict(residual=residual, ur_residual=ur, shear_coupling=coupling, mode_viscosity=eta,
                nonaffinity=gamma_n, vbv=vbv)


def _mode_count_formula(dim, spare: int = 1) -> str:
    """``dN'-c``, the number of relaxational modes d (N' - 1) + 1 less ``spare - 1``, as messages write it."""
    return f"{dim.d}N'-{dim.d - 1 + spare - 1}"


def _check_k(k, n_total, dim):
    if k is None:
        return None
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise InputError(f"k (number of slowest modes) must be a positive integer, got {k!r}")
    if k > n_total:
        raise InputError(f"k = {k} exceeds the number of relaxational modes {_mode_count_formula(dim)} = {n_total}")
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
    options: dict | None = None,
) -> Modes:
    """Eigenrates and modes of eqn:geneigprob (see the module docstring).

    Parameters
    ----------
    system : LinearSystem
        From :func:`pipeline.matrices.linear_system`.
    k : int, optional
        Number of slowest modes; None = all ``2N' - 1`` (dense).
    method : {"dense", "lobpcg", "shift-invert", "block-krylov", "windows"}, optional
        Default (:func:`pipeline.modes_methods.default_eigensolver`, the table's rule
        :data:`pipeline.modes_methods.AUTO`): ``dense`` if ``k`` is None, else ``block-krylov`` (the fastest
        in the benchmark at every size and backend measured, k = 200:
        ``results/benchmarks/modes_eig.json`` and ``scale.json``; ``shift-invert``
        is much faster than ``lobpcg``, ``modes.json``: scipy's LOBPCG stalls
        when rates are << 1).  ``dense`` with ``k`` returns the k slowest of
        the full decomposition.
    tol : float, optional
        Largest accepted relative eigen-residual
        ``||K v - s B v|| / (||K v|| + |s| ||B v||)`` of every returned pair
        (default 1e-8).
    maxiter : int, optional
        LOBPCG iterations per round (default 500), ARPACK restarts, or the
        largest block-krylov basis (operator applications).
    seed : int
        Seed of the random starting block (numpy Generator).
    driver : str
        LAPACK driver of the dense solve (``gvd``; ``gv``/``gvx`` are much slower).
    lobpcg_shift : float
        Preconditioner matrix ``K_uu + shift B_uu`` (use > 0 if K is indefinite).
    ncv : int, optional
        ARPACK basis size (default ``max(2k+1, k+32)``).
    options : dict, optional
        Options of the eigensolver, checked against its spec (:data:`pipeline.modes_methods.METHODS`:
        e.g. ``block``, ``sketch`` of ``block-krylov``, ``guard``, ``rounds`` of ``lobpcg``); they
        override the keywords above. ``driver``, ``lobpcg_shift`` and ``ncv`` reach the eigensolver
        whose spec lists them (``driver``, ``shift``, ``ncv``).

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
    system = check_system(system)
    n_total = system.n_condensed
    k = _check_k(k, n_total, system.dim)
    if method is None:
        method = DEFAULT_EIGENSOLVER.choose(k)
    if method not in EIGENSOLVERS:
        raise InputError(f"unknown eigensolver {method!r}; choose one of {', '.join(EIGENSOLVERS)}")
    spec = EIGENSOLVERS[method]
    if k is None and not spec.all_modes:
        raise InputError(f"method {method!r} computes the k slowest modes: pass k (or use method='dense')")
    if tol is None:
        tol = spec.tol
    if not (isinstance(tol, (int, float)) and np.isfinite(tol) and 0 < tol < 1):
        raise InputError(f"tol must be in (0, 1), got {tol!r}")
    if spec.spare_modes and k is not None and k > n_total - spec.spare_modes:
        raise InputError(f"{method} needs k < {_mode_count_formula(system.dim, spec.spare_modes)} = "
                         f"{n_total - spec.spare_modes + 1}; "
                         "use method='dense' for all modes")

    if spec.dense:
        check_dense_size(system, "the dense eigensolver", "method='lobpcg' or 'shift-invert' with k")
    keywords = {"driver": driver, "ncv": ncv, "shift": lobpcg_shift}
    chosen = {**{key: value for key, value in keywords.items() if key in spec.options}, **spec.accept(options)}
    pairs = spec.function(system, k, tol=tol, maxiter=maxiter, seed=seed, **chosen)
    w, v, its, info = pairs.eigenrate, pairs.vectors, pairs.iterations, dict(pairs.info)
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
            + ("the pencil is ill-conditioned" if spec.dense else "raise maxiter")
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
# complex compliance


def modal_compliance(eigenrate, weight, omega) -> np.ndarray:
    """J*(omega) = sum_n weight_n / (s_n + i omega): the series Kelvin-Voigt circuit of eqn:J.

    Parameters
    ----------
    eigenrate : (m,) array
        Rates ``s_n``.
    weight : (m,) array
        ``|<s_n|sigma_hat>|^2 / (Omega <s_n|B|s_n>) = 1 / (Omega eta_n)``.
    omega : array_like
        Frequencies (``>= 0``; 0 gives ``J'(0) = 1/G0`` from all modes).

    Returns
    -------
    (F,) complex128

    Examples
    --------
    >>> modal_compliance(np.array([2.0]), np.array([1.0]), [0.0, 2.0])  # one element, G_n = 2, eta_n = 1
    array([0.5 +0.j  , 0.25-0.25j])
    """
    w = np.atleast_1d(np.asarray(omega, float))
    return (weight[None, :] / (eigenrate[None, :] + 1j * w[:, None])).sum(axis=1)


def compliance_from_modes(modes: Modes, omega, volume: float) -> np.ndarray:
    """J*(omega) of eqn:J from (a subset of) modes: ``(1/Omega) sum 1/(eta_n (s_n + i omega))``."""
    weight = modes.shear_coupling**2 / (volume * _vbv_of(modes))
    return modal_compliance(modes.eigenrate, weight, omega)


def _vbv_of(modes: Modes) -> np.ndarray:
    return modes.mode_viscosity * modes.shear_coupling**2
