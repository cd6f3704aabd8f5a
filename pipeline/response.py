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

Methods (implemented in :mod:`pipeline.response_methods`)
---------------------------------------------------------
``direct``
    Sparse LU without pivoting (:func:`pipeline.linalg.factorize`: SuperLU in a postordered
    minimum-degree order) of ``A(omega)`` per frequency, one step of iterative refinement; the
    symbolic analysis of the first frequency is reused for the others (same sparsity pattern).
    The reference method.
``amg``
    GMRES on the complex system, preconditioned by a smoothed-aggregation
    pyamg V-cycle of the real SPD matrix ``K + omega B`` (cycled separately on
    real and imaginary parts; near-null-space candidates: the d rigid
    translations, and for beta > 0 the uniform rotation about each of the
    d (d - 1) / 2 axes); a new hierarchy per frequency.  With the exact inverse of that matrix the preconditioned
    spectrum lies on the segment [1, i]; the V-cycle is much weaker near
    jamming (~200 GMRES steps at low omega, N = 1024, p = 1e-3:
    ``results/benchmarks/response.json``).  GMRES is restarted from its iterate while the true
    residual misses ``tol``; non-convergence is detected on the true residual.
``krylov``
    Adaptive block rational Krylov (moment matching) from real shifts:
    one real SPD LU ``K + sigma_j B`` per shift, a real orthonormal basis
    ``V`` of ``(K + sigma_j B)^-1 [k_s, b_s]`` and its continuation by
    ``(K + sigma_j B)^-1 B``, and G* at every frequency from the Galerkin
    projection of the bordered system (exact at the shifts, variational
    elsewhere).  Shifts are opened or extended greedily where the estimated
    error of G* is worst until the relative errors of G*, G' and G'' are
    below ``rtol`` (default 1e-8), certified at the end by a bound from the
    true residual r: ``|Omega Delta G*| <= sqrt 2 max(1, sigma/omega) r^H (K + sigma B)^-1 r``
    (the error is quadratic in r), recorded in ``error_bound``; with
    ``rtol=None``, the residual rule of earlier versions (``||A x + a|| / ||a|| <= tol``)
    (:func:`pipeline.response_methods.krylov`).  Fastest method in the benchmark at every size
    (``results/benchmarks/response.json``).
``spectral``
    Generalised eigendecomposition (all modes, :mod:`pipeline.modes`) and
    the Kelvin-Voigt series (eqn:J); dense, refused beyond
    :data:`pipeline.modes.DENSE_MAX_PARTICLES` particles.
``auto``
    The fastest method accurate on the benchmark for this size (the rule of the table,
    :data:`pipeline.response_methods.AUTO`: :func:`pipeline.response_methods.choose_method`).

An exactly affine system (strain column ``k_s = b_s = 0``, e.g. a
centrosymmetric crystal such as the FCC one of ``tests/test_matrices3d.py``)
has ``x = 0`` and ``G* = (k_c + i omega b_c) / Omega`` exactly; ``direct``,
``krylov`` and ``amg`` return that with residual 0 instead of dividing by
``||a|| = 0`` (:mod:`pipeline.response_methods`).

Where ``amg``, ``krylov`` or ``spectral`` miss ``tol`` (``krylov``: do not certify ``rtol``) at some frequencies,
:func:`complex_shear_modulus` solves those with ``direct`` (``on_failure="fallback"``:
marked in ``fallback``, the reason in ``info["fallback_reason"]``) or raises;
``direct`` is the reference and always raises.

Closed-form limits (:func:`quasistatic_limits`, :func:`high_frequency_limits`)
follow from the block structure; the beta -> infinity limit of eta_inf, a
constrained minimisation, is :func:`no_sliding_viscosity`.

Dimension
---------
Every method and limit works on the bordered system of either dimension
(:class:`pipeline.matrices.LinearSystem`: disks, d = 2, or spheres, d = 3,
with ``Omega = L^3``, three displacements and three rotations per sphere);
nothing here depends on d but ``amg``'s near-null-space candidates, which are
built per axis. ``tests/test_methods3d.py`` checks every method on sphere
packings against ``direct``, the limits against the modal sums of eqn:J and
eqn:beta0 (harmonic contacts: with Hertzian ones the damping stays linear, so
``B != tau0 K`` and eqn:beta0 does not hold). The memory estimates and
``auto``'s rule were measured on disks (:mod:`pipeline.memory_model` counts
``3 N + 1`` unknowns; a sphere system has about ``6 N``).
"""

from __future__ import annotations

import dataclasses
import logging
import time
import warnings

import numpy as np

from pipeline.errors import InputError, JamrheoWarning, SolverError
from pipeline.linalg import check_finite, factorize
from pipeline.matrices import (
    LinearSystem,
    check_system,
    linear_system,
    relative_displacement_operators,
)
from pipeline.response_methods import AUTO, METHODS, check_omega, choose_method, frequency_grid

logger = logging.getLogger(__name__)

__all__ = [
    "RESPONSE_METHODS",
    "ShearModulusResult",
    "complex_shear_modulus",
    "quasistatic_limits",
    "high_frequency_limits",
    "NoSlidingLimit",
    "no_sliding_viscosity",
    "choose_method",
    "check_omega",
    "frequency_grid",
]

#: Names of the G* methods of :func:`complex_shear_modulus`, ``auto`` included.
RESPONSE_METHODS = (*METHODS, "auto")
_ON_FAILURE = ("fallback", "raise", "fail")
#: Default target relative error of G*, G' and G'' (``krylov``'s stop rule, :func:`complex_shear_modulus`).
DEFAULT_RTOL = 1e-8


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
    error_bound, storage_error_bound, loss_error_bound : (F,) float64
        Relative error bounds on G*, G' and G'': certified by ``krylov`` with
        ``rtol`` (:func:`pipeline.response_methods.krylov`), the first-order
        estimate of ``direct`` (also at fallback frequencies), NaN where a
        method gives none (``amg``, ``spectral``, ``krylov`` with ``rtol=None``).
    rtol : float or None
        The target relative error asked for (None: the residual rule).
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
    error_bound: np.ndarray | None = None
    storage_error_bound: np.ndarray | None = None
    loss_error_bound: np.ndarray | None = None
    rtol: float | None = None

    @property
    def storage_modulus(self) -> np.ndarray:
        """G'(omega)."""
        return self.modulus.real

    @property
    def loss_modulus(self) -> np.ndarray:
        """G''(omega)."""
        return self.modulus.imag


# ----------------------------------------------------------------------------------------------
# dispatch


def complex_shear_modulus(
    system: LinearSystem,
    omega,
    *,
    method: str = "auto",
    tol: float = 1e-10,
    rtol: float | None = DEFAULT_RTOL,
    on_failure: str = "fallback",
    maxiter: int = 10,
    restart: int = 100,
    krylov_depth: int = 3,
    krylov_options: dict | None = None,
    options: dict | None = None,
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
        Target relative residual ``||A x + a|| / ||a||`` for ``amg`` (and
        ``krylov`` with ``rtol=None``); also the threshold above which the
        residual of ``direct`` or ``spectral`` counts as failed.
    rtol : float or None
        Target relative error of G*, G' and G'' for ``krylov``, certified by
        an error bound (recorded in ``error_bound``); None restores the
        residual rule (``tol``) of earlier versions.
    on_failure : {"fallback", "raise", "fail"}
        What to do where ``amg``, ``krylov`` or ``spectral`` do not reach
        ``tol`` (``krylov``: do not certify ``rtol``): solve those
        frequencies with ``direct`` (recorded in ``fallback``), or
        (``"raise"`` or its CLI synonym ``"fail"``) raise :class:`~pipeline.errors.SolverError`.
    maxiter, restart : int
        GMRES restarts and restart length (``amg``; at most
        ``maxiter * restart`` iterations).
    krylov_depth : int
        Krylov vectors per shift and right-hand side (``krylov``).
    krylov_options : dict, optional
        ``options`` for ``krylov`` alone (ignored by the other methods), kept for earlier callers.
    options : dict, optional
        Options of the method, checked against its spec
        (:data:`pipeline.response_methods.METHODS`: e.g. ``max_basis``, ``max_shifts`` of ``krylov``,
        ``modes`` of ``spectral``); they override the keywords above. ``maxiter``, ``restart``,
        ``krylov_depth`` and ``rtol`` reach the methods whose spec lists them
        (``maxiter``, ``restart``, ``depth``, ``rtol``).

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
    omega = check_omega(omega)
    if method != "auto" and method not in METHODS:
        raise InputError(f"unknown method {method!r}; choose one of {', '.join((*METHODS, 'auto'))}")
    if on_failure not in _ON_FAILURE:
        raise InputError(f"on_failure must be one of {_ON_FAILURE}, got {on_failure!r}")
    if not (isinstance(tol, (int, float)) and np.isfinite(tol) and 0 < tol < 1):
        raise InputError(f"tol must be in (0, 1), got {tol!r}")
    if rtol is not None and not (isinstance(rtol, (int, float)) and np.isfinite(rtol) and 0 < rtol < 1):
        raise InputError(f"rtol must be None or in (0, 1), got {rtol!r}")
    system = check_system(system)
    requested = AUTO.choose(system, omega) if method == "auto" else method
    spec = METHODS[requested]
    keywords = {"maxiter": maxiter, "restart": restart, "depth": krylov_depth, "rtol": rtol}
    chosen = {**{key: value for key, value in keywords.items() if key in spec.options},
              **(spec.accept(krylov_options) if requested == "krylov" else {}), **spec.accept(options)}
    result = spec.function(system, omega, tol=tol, **chosen)
    g, res, its = result.modulus.copy(), result.residual.copy(), result.iterations.copy()
    bound = np.full((3, omega.size), np.nan) if result.error_bound is None else np.array(result.error_bound, float)
    used = np.array([requested] * omega.size, dtype=object)
    fallback = np.zeros(omega.size, bool)
    info = dict(result.info)
    bad = np.flatnonzero(~result.converged)
    if bad.size:
        policy = spec.when_unconverged
        msg = result.failure
        if policy == "raise":
            raise SolverError(msg)
        if on_failure != "fallback":
            raise SolverError(msg + f"; use method={policy!r} or on_failure='fallback'")
        logger.warning("%s; falling back to %s there", msg, policy)
        info["fallback_reason"] = msg
        rescue = METHODS[policy].function(system, omega[bad], tol=tol)
        if not rescue.converged.all():
            raise SolverError(f"{msg}; the {policy} fallback failed too: {rescue.failure}")
        g[bad], res[bad] = rescue.modulus, rescue.residual
        bound[:, bad] = rescue.error_bound
        used[bad] = policy
        fallback[bad] = True
    wall = time.perf_counter() - t0
    finite = bound[np.isfinite(bound)]
    logger.info("G*(omega) at %d frequencies by %s in %.3g s (max residual %.2e%s)", omega.size, requested, wall,
                float(np.max(res)), f", max relative error bound {finite.max():.2e}" if finite.size else "")
    return ShearModulusResult(
        omega=omega, modulus=np.asarray(g, complex), residual=np.asarray(res, float),
        iterations=np.asarray(its, np.int64), method=used.astype(str), fallback=fallback,
        requested=requested, wall_time=wall, info=info,
        error_bound=bound[0], storage_error_bound=bound[1], loss_error_bound=bound[2], rtol=rtol,
    )


# ----------------------------------------------------------------------------------------------
# limits


def quasistatic_limits(system: LinearSystem):
    """G0 = lim G' and eta0 = lim G''/omega as omega -> 0.

    ``G0 Omega = k_c - k_u^T K_uu^-1 k_u = Q0^T K Q0`` with the quasistatic
    field ``Q0 = (-K_uu^-1 k_u, gamma = 1)`` (K alone; rotations do not enter
    K).  To first order in omega, ``eta0 Omega = min_theta Q^T B Q`` at
    ``Q = (Q0, theta)``: the dissipation of the quasistatic field with the
    rotations relaxed, ``Q0^T S Q0`` with the condensed damping S
    (:meth:`pipeline.matrices.RotationCondensation.quadratic_form`).  The
    factorisations of ``K_uu`` and ``B_phi,phi`` are the system's own
    (:meth:`pipeline.matrices.LinearSystem.factorization`), shared with
    shift-invert and every other user.

    Returns
    -------
    G0, eta0 : float
        Units k and k tau0.  ``G0 < 0`` (a packing unstable to shear, possible
        with pre-stress) is returned with a :class:`~pipeline.errors.JamrheoWarning`.
    """
    nd = system.n_displacement
    k_u = system.stiffness_strain[:nd]
    x0 = check_finite(system.factorization("K_uu").solve(-k_u), "quasistatic solve")
    g0 = (system.stiffness_corner + k_u @ x0) / system.volume
    eta0 = system.rotation_condensation().quadratic_form(np.append(x0, 1.0)) / system.volume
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
    B = tau0 K, so ``G_inf = G0`` (eqn:beta0).  One factorisation of B per
    system (:meth:`pipeline.matrices.LinearSystem.factorization`).

    Returns
    -------
    G_inf, eta_inf : float
    """
    y = check_finite(system.factorization("B").solve(-system.damping_strain), "high-frequency solve")
    eta_inf = (system.damping_corner + system.damping_strain @ y) / system.volume
    q = np.append(y, 1.0)
    g_inf = float(q @ (system.bordered_stiffness() @ q)) / system.volume
    return float(g_inf), float(eta_inf)


# ----------------------------------------------------------------------------------------------
# the beta -> infinity limit of eta_inf


@dataclasses.dataclass(frozen=True)
class NoSlidingLimit:
    """The exact beta -> infinity limit of the high-frequency viscosity of one packing.

    ``viscosity`` is ``eta_inf(beta -> inf)`` in k tau0 (NaN if no field
    without sliding exists: then eta_inf grows without bound, ~ beta);
    ``sliding_residual`` the largest ``|sliding|`` of the minimising field
    relative to its largest ``|normal|`` relative displacement (the check that
    the constraint holds), ``n_contacts`` the constraints, ``n_unknowns`` the
    displacements and rotations (3N' - 2; 6N' - 3 for spheres), ``iterations`` those of the
    method of multipliers.
    """

    viscosity: float
    sliding_residual: float
    n_contacts: int
    n_unknowns: int
    iterations: int


def no_sliding_viscosity(packing_or_system, *, penalty=1e6, tol=1e-12, max_iter=100) -> NoSlidingLimit:
    """``eta_inf`` as beta -> infinity: the dissipation of the best field that does not slide at any contact.

    At high frequency the response minimises the dissipation R of eqn:R at
    unit strain rate (:func:`pipeline.response.high_frequency_limits`):
    ``eta_inf(beta) Omega = min_y |P y + p|^2 + beta |S y + s|^2`` over the
    displacements and rotations ``y`` (strain gamma = 1), ``P`` the normal
    relative motion and ``S`` the sliding of every contact. It increases
    with beta and, when a field without sliding exists, saturates at

    ``eta_inf(inf) Omega = min |P y + p|^2  subject to  S y + s = 0``

    (with rotations there are 3N' - 2 unknowns and about 2N' constraints, so
    such fields exist below z ~ 6; for spheres, d = 3, there are 6N' - 3
    unknowns and 2M constraints, more than the unknowns as soon as M exceeds the
    isostatic count 3N' - 2, so a jammed sphere packing generically has none:
    the viscosity is NaN and eta_inf grows ~ beta). On the feasible set the objective equals
    ``Q(y) = |P y + p|^2 + |S y + s|^2``, which is positive definite (the
    damping form at beta = 1), and the constrained minimum is found exactly by
    the method of multipliers (augmented Lagrangian): with one sparse
    factorisation of ``P^T P + (1 + r) S^T S`` (r = ``penalty``,
    :func:`pipeline.linalg.factorize`), repeat
    ``y = -(P^T P + (1 + r) S^T S)^-1 (P^T p + (1 + r) S^T s + S^T lam)``,
    ``lam += r (S y + s)`` until the sliding is below ``tol`` relative to the
    normal motion. This is the limit itself, not an extrapolation in beta:
    the multipliers converge to the constrained minimiser for any r > 0
    (r only sets the speed), redundant constraints included.

    Parameters
    ----------
    packing_or_system : Packing, ContactGeometry or LinearSystem
        A LinearSystem is rebuilt at beta = 1 from its geometry (its pre-stress
        flag is irrelevant here: the damping does not contain it).

    Raises
    ------
    SolverError
        The damping form is singular (a floppy cluster that neither slides nor
        compresses: not a rigid packing).
    """
    geometry = packing_or_system.geometry if isinstance(packing_or_system, LinearSystem) else packing_or_system
    system = linear_system(geometry, beta=1.0)   # rotations stored as phi = rho theta at beta = 1
    n = system.n_interior
    par, _, slide = relative_displacement_operators(system)
    par, slide = par.tocsc(), slide.tocsc()
    P, p_g = par[:, :n], np.asarray(par[:, n].toarray()).ravel()
    S, s_g = slide[:, :n], np.asarray(slide[:, n].toarray()).ravel()
    w = 1.0 + float(penalty)
    lu = factorize((P.T @ P + w * (S.T @ S)).tocsc(), "P^T P + (1 + r) S^T S (no-sliding limit)")
    base = P.T @ p_g + w * (S.T @ s_g)
    lam = np.zeros(S.shape[0])
    residual = float("inf")
    for it in range(1, max_iter + 1):
        y = -lu.solve(base + S.T @ lam)
        sliding = S @ y + s_g
        normal = P @ y + p_g
        residual = float(np.max(np.abs(sliding))) / max(float(np.max(np.abs(normal))), 1e-300)
        if residual < tol:
            break
        lam += penalty * sliding
    eta = float(np.sum(normal * normal)) / system.volume   # numpy's sum, not BLAS ddot: the same on every CPU
    if residual > 1e-8:   # the multipliers diverge or stall: no field without sliding exists
        logger.warning("no_sliding_viscosity: no field without sliding (residual %.2g): eta_inf grows ~ beta",
                       residual)
        eta = float("nan")
    return NoSlidingLimit(eta, residual, int(S.shape[0]), int(n), it)
