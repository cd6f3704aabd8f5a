"""Forced failures of every solver: each one's acceptance of its residual, its fallback and its message.

Every solver reports the true residual of the system it solved and counts a
frequency (or eigenpair) as converged only below its tolerance
(:mod:`pipeline.response_methods`, :mod:`pipeline.modes`). Here each solver
is driven just past its tolerance, honestly (a budget too small, a tolerance
below round-off, a factorisation or eigensolve of a slightly wrong matrix),
and the residual it reports is compared with one derived independently: by
hand in the docstring, or by a second computation of the same projection.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse.linalg as spla

import pipeline.modes
import pipeline.modes_methods
import pipeline.response_methods
from pipeline.errors import ConvergenceError, InputError, SolverError
from pipeline.gallery import jittered_network
from pipeline.linalg import factorize
from pipeline.matrices import RotationCondensation, linear_system
from pipeline.modes import relaxational_modes
from pipeline.modes_methods import EigenResult
from pipeline.response import complex_shear_modulus
from pipeline.response_methods import amg, direct, krylov, spectral

OMEGA = np.geomspace(1e-4, 1e1, 6)


@pytest.fixture(scope="module")
def system():
    return linear_system(jittered_network(rows=8), beta=1.0)


@pytest.fixture(scope="module")
def reference(system):
    return direct(system, OMEGA, tol=1e-10)


# ----------------------------------------------------------------------------- direct


def _lu_of_scaled_matrix(monkeypatch, eps):
    """Make ``direct`` factorise ``(1 + eps) A`` instead of ``A`` (an inaccurate LU)."""

    def inaccurate(matrix, what, **options):
        return factorize((1.0 + eps) * matrix, what, **options)

    monkeypatch.setattr(pipeline.response_methods, "factorize", inaccurate)


@pytest.mark.parametrize("eps", [1e-3, 0.5])
def test_direct_reports_the_residual_of_an_inaccurate_factorisation(system, reference, monkeypatch, eps):
    """An LU of ``(1 + eps) A``: the residual after one refinement step is ``(eps / (1 + eps))^2``.

    By hand: the LU solves ``(1 + eps) A y = r`` exactly, so ``x1 = x* / (1 + eps)``
    leaves ``r1 = b - A x1 = b eps / (1 + eps)``; the refinement ``x2 = x1 + y(r1)``
    leaves ``r2 = r1 - r1 / (1 + eps) = r1 eps / (1 + eps)``, i.e.
    ``||r2|| / ||b|| = (eps / (1 + eps))^2`` (9.98e-7 and 1/9). Both exceed
    ``DIRECT_TOL = 1e-8``: the frequencies fail, and ``complex_shear_modulus``
    raises whatever ``on_failure`` says (direct is the reference).
    """
    _lu_of_scaled_matrix(monkeypatch, eps)
    res = direct(system, OMEGA, tol=1e-10)
    expected = (eps / (1 + eps)) ** 2
    np.testing.assert_allclose(res.residual, expected, rtol=1e-6)
    assert not res.converged.any()
    assert res.failure == f"direct solve residual {expected:.2e} exceeds 1.0e-08 (ill-conditioned system)"
    # x2 = x* (1 - (eps/(1+eps))^2): G* = (c + a.x) / Omega is off too
    err = np.abs(res.modulus / reference.modulus - 1)
    assert np.all(err > 0.1 * expected)
    for on_failure in ("fallback", "raise"):  # direct is the reference: no fallback is even tried
        with pytest.raises(SolverError, match=r"^direct solve residual [^;]*$"):
            complex_shear_modulus(system, OMEGA, method="direct", on_failure=on_failure)


def test_direct_accepts_exactly_up_to_max_tol_direct_tol(system, monkeypatch):
    """Residual 9.98e-7 (eps = 1e-3, see above): converged at tol = 1e-6, not at tol = 9e-7 or 1e-10."""
    _lu_of_scaled_matrix(monkeypatch, 1e-3)
    assert direct(system, OMEGA, tol=1e-6).converged.all()
    assert not direct(system, OMEGA, tol=9e-7).converged.any()
    assert not direct(system, OMEGA, tol=1e-10).converged.any()


# ----------------------------------------------------------------------------- spectral


def _rates_off_by(monkeypatch, eps):
    """Make the dense eigensolver return its eigenrates multiplied by ``1 + eps`` (vectors exact)."""
    real = pipeline.response_methods.dense_modes

    def inaccurate(system, *args, **kwargs):
        pairs = real(system, *args, **kwargs)
        return EigenResult(pairs.method, pairs.eigenrate * (1 + eps), pairs.vectors, pairs.iterations, pairs.info)

    monkeypatch.setattr(pipeline.response_methods, "dense_modes", inaccurate)


def test_spectral_with_wrong_rates_fails_and_falls_back_to_direct(system, reference, monkeypatch):
    """Eigenrates 0.1 % off: the modal field no longer solves eqn:osc_eom, spectral says so, direct takes over.

    The README's promise (``on_failure="fallback"``): the frequencies that miss
    ``tol`` are solved by ``direct`` and marked ``fallback=True``; with
    ``on_failure="raise"`` a SolverError names spectral's residual.
    """
    _rates_off_by(monkeypatch, 1e-3)
    res = spectral(system, OMEGA, tol=1e-10)
    assert not res.converged.any()
    # the residual is that of the modal field with the wrong rates, gamma = 1 (the definition, recomputed)
    pairs = pipeline.response_methods.dense_modes(system)
    c = system.volume * pairs.vectors[-1]
    field = pairs.vectors @ (c[:, None] / (pairs.eigenrate[:, None] + 1j * OMEGA[None, :]))
    q = RotationCondensation(system).restore(field)
    q = q / q[-1]
    n = system.n_interior
    r = (system.bordered_stiffness() @ q)[:n] + 1j * OMEGA * (system.bordered_damping() @ q)[:n]
    a = system.stiffness_strain[:, None] + 1j * OMEGA * system.damping_strain[:, None]
    # divided by ||a|| or, where larger, the contacts' affine forces (spectral's docstring)
    scale = np.maximum(np.linalg.norm(a, axis=0),
                       np.sqrt(abs(system.stiffness_corner) + OMEGA**2 * system.damping_corner))
    np.testing.assert_allclose(res.residual, np.linalg.norm(r, axis=0) / scale, rtol=1e-6)
    assert np.all((res.residual > 1e-6) & (res.residual < 1.0))
    assert np.all(np.abs(res.modulus / reference.modulus - 1) > 1e-6)  # the values really are wrong
    fixed = complex_shear_modulus(system, OMEGA, method="spectral")
    assert fixed.fallback.all() and np.all(fixed.method == "direct") and fixed.requested == "spectral"
    np.testing.assert_allclose(fixed.modulus, reference.modulus, rtol=1e-12)
    assert np.all(fixed.residual < 1e-12)
    assert fixed.info["fallback_reason"].startswith("spectral residual")
    with pytest.raises(SolverError, match="spectral residual .* exceeds 1.0e-08"):
        complex_shear_modulus(system, OMEGA, method="spectral", on_failure="raise")


def test_spectral_accepts_exact_modes(system, reference):
    res = complex_shear_modulus(system, OMEGA, method="spectral", on_failure="raise")
    assert not res.fallback.any() and np.all(res.residual < 1e-10)
    np.testing.assert_allclose(res.modulus, reference.modulus, rtol=1e-9)


# ----------------------------------------------------------------------------- amg


def test_amg_just_above_and_below_its_tolerance(system, reference):
    """GMRES with a 5-step budget stops at some residual r; it has failed at tol = r/3 and converged at 3 r.

    The budget (``maxiter=1, restart=5``) fixes the iterate whatever ``tol``
    asks, so r does not depend on ``tol``: the acceptance is ``r <= tol``,
    not within a factor of it. A failed frequency falls back to ``direct``.
    """
    first = amg(system, OMEGA, tol=1e-10, maxiter=1, restart=5)
    r = first.residual
    assert np.all((r > 1e-10) & (r < 1.0))
    low = amg(system, OMEGA, tol=float(r.min()) / 3, maxiter=1, restart=5)
    assert not low.converged.any()
    np.testing.assert_allclose(low.residual, r, rtol=0.3)
    assert low.failure.startswith(f"amg did not reach tol {r.min() / 3:.1e} at {OMEGA.size} of {OMEGA.size}")
    high = amg(system, OMEGA, tol=min(0.99, 3 * float(r.max())), maxiter=1, restart=5)
    assert high.converged.all() and high.failure == ""
    rescued = complex_shear_modulus(system, OMEGA, method="amg", tol=float(r.min()) / 3, maxiter=1, restart=5)
    assert rescued.fallback.all() and np.all(rescued.method == "direct")
    np.testing.assert_allclose(rescued.modulus, reference.modulus, rtol=1e-12)



def test_amg_with_a_non_finite_iterate_fails_and_says_so(system, reference, monkeypatch):
    """GMRES (scipy) returning NaN: no value, residual inf, the message per frequency, direct takes over."""

    def nan_gmres(a, b, **kwargs):
        return np.full(b.shape, np.nan, complex), 0

    monkeypatch.setattr(pipeline.response_methods.spla, "gmres", nan_gmres)
    res = amg(system, OMEGA, tol=1e-10)
    assert not res.converged.any() and np.all(np.isinf(res.residual)) and np.all(res.modulus == 0)
    assert set(res.info["failures"].values()) == {"non-finite iterate"}
    out = complex_shear_modulus(system, OMEGA, method="amg")
    assert out.fallback.all()
    np.testing.assert_allclose(out.modulus, reference.modulus, rtol=1e-12)


def test_amg_failure_messages_name_the_residual(system):
    res = amg(system, OMEGA[:2], tol=1e-10, maxiter=1, restart=3)
    for w, r in zip(OMEGA[:2], res.residual):
        msg = res.info["failures"][float(w)]
        assert msg.startswith("GMRES info") and f"residual {r:.2e} > tol 1.0e-10" in msg

# ----------------------------------------------------------------------------- krylov


def _two_vector_galerkin(system, omega, shift):
    """G* and residual of the Galerkin projection on span{(K + shift B)^-1 [k_s, b_s]}, by dense algebra."""
    k, b = system.stiffness.toarray(), system.damping.toarray()
    ks, bs = system.stiffness_strain, system.damping_strain
    block = np.linalg.solve(k + shift * b, np.column_stack([ks, bs]))
    v, _ = np.linalg.qr(block)
    g, res = [], []
    for w in omega:
        a_mat = k + 1j * w * b
        a = ks + 1j * w * bs
        y = np.linalg.solve(v.T @ a_mat @ v, -(v.T @ a))
        x = v @ y
        res.append(np.linalg.norm(a_mat @ x + a) / np.linalg.norm(a))
        g.append((system.stiffness_corner + 1j * w * system.damping_corner + a @ x) / system.volume)
    return np.array(g), np.array(res)


def test_krylov_reports_the_true_residual_of_its_projection(system):
    """A basis of two vectors (one shift, one block): krylov's G* and residual equal a dense recomputation.

    One initial shift, ``depth=1`` and ``max_basis=2`` stop the method after
    its first block: the Galerkin projection on
    ``span{(K + sigma B)^-1 k_s, (K + sigma B)^-1 b_s}``, recomputed here with
    dense solves and a QR basis.
    """
    res = krylov(system, OMEGA, tol=1e-10, depth=1, max_basis=2, n_initial=1)
    assert res.info["basis_size"] == 2 and len(res.info["shifts"]) == 1
    shift = res.info["shifts"][0]
    assert OMEGA[0] < shift < OMEGA[-1]
    g, r = _two_vector_galerkin(system, OMEGA, shift)
    np.testing.assert_allclose(res.residual, r, rtol=1e-6)
    np.testing.assert_allclose(res.modulus, g, rtol=1e-10)
    assert not res.converged.any() and np.all(r > 1e-10)


def test_krylov_accepts_only_below_tol(system, reference):
    """With the two-vector basis (residuals r), tol = min(r)/3 fails everywhere, tol = 3 max(r) nowhere."""
    two = dict(depth=1, max_basis=2, n_initial=1, rtol=None)  # the residual rule
    r = krylov(system, OMEGA, tol=1e-10, **two).residual
    low = krylov(system, OMEGA, tol=float(r.min()) / 3, **two)
    assert not low.converged.any() and low.failure.startswith("krylov did not reach tol")
    high = krylov(system, OMEGA, tol=min(0.99, 3 * float(r.max())), **two)
    assert high.converged.all()


def test_krylov_below_round_off_falls_back_to_direct():
    """A tolerance of 1e-17 is below the round-off of any residual (~1e-16): krylov fails, direct rescues all."""
    small = linear_system(jittered_network(rows=6), beta=1.0)
    out = complex_shear_modulus(small, OMEGA, method="krylov", tol=1e-17, rtol=None)  # the residual rule
    assert out.requested == "krylov" and out.info["basis_size"] > 0
    assert out.fallback.all() and np.all(out.method == "direct")
    np.testing.assert_allclose(out.modulus, direct(small, OMEGA, tol=1e-10).modulus, rtol=1e-12)
    assert out.info["fallback_reason"].startswith(f"krylov did not reach tol 1.0e-17 at {OMEGA.size} of")


def test_krylov_basis_never_exceeds_the_dimension(system):
    """An orthonormal basis of the n interior DOFs has at most n columns, however tight the tolerance."""
    res = krylov(system, OMEGA, tol=1e-14, rtol=None)  # the residual rule
    assert res.info["basis_size"] <= system.n_interior
    assert res.residual.max() < 1e-12  # the whole space solves the system to round-off


# ----------------------------------------------------------------------------- mode solvers


def test_modes_acceptance_of_a_perturbed_pencil_solution(system, monkeypatch):
    """Exact vectors, rates ``(1 + eps) s``: the relative eigen-residual is ``eps / (2 + eps)`` for every mode.

    By hand: with ``K v = s B v`` (bordered, rotations restored),
    ``r = K v - (1 + eps) s B v = -eps K v`` and the denominator
    ``||K v|| + (1 + eps) s ||B v|| = (2 + eps) ||K v||``. The pairs are
    accepted exactly when that is ``<= tol``.
    """
    eps = 1e-3
    spec = pipeline.modes.EIGENSOLVERS["dense"]
    real = spec.function

    def off(system, k=None, **kwargs):
        pairs = real(system, k, **kwargs)
        return EigenResult("dense", pairs.eigenrate * (1 + eps), pairs.vectors, 0, pairs.info)

    monkeypatch.setitem(pipeline.modes.EIGENSOLVERS, "dense", dataclasses.replace(spec, function=off))
    expected = eps / (2 + eps)
    modes = relaxational_modes(system, method="dense", tol=1.01 * expected)
    np.testing.assert_allclose(modes.residual, expected, rtol=1e-6)
    with pytest.raises(ConvergenceError, match=f"dense: {len(modes)} of {len(modes)} eigenpairs miss the relative "
                                               f"residual tolerance {0.99 * expected:.1e}"):
        relaxational_modes(system, method="dense", tol=0.99 * expected)


def test_failed_dense_eigensolve_is_an_error():
    """A disk held by one contact at beta = 0: S is singular along its sliding direction, LAPACK's eigh fails."""
    g = jittered_network(rows=6)
    n = g.n_particles
    rij = np.array([[0.0, g.radius[0] + g.radius[1] - 0.01]])
    dangling = type(g)(
        particle=np.arange(n + 1), radius=np.append(g.radius, g.radius[1]), i=np.append(g.i, 0),
        j=np.append(g.j, n), rij=np.vstack([g.rij, rij]), distance=np.append(g.distance, np.linalg.norm(rij)),
        overlap=np.append(g.overlap, 0.01), force=np.append(g.force, 1e-6), box_length=g.box_length,
    )
    bad = linear_system(dangling, beta=0.0)
    with pytest.raises(SolverError, match="dense generalized eigh failed .* not positive definite"):
        relaxational_modes(bad, method="dense")


def test_arpack_non_convergence_is_an_error(system, monkeypatch):
    """ARPACK stopping short (its own ArpackNoConvergence) becomes a ConvergenceError naming the count."""

    def no_convergence(*args, **kwargs):
        k = kwargs["k"]
        raise spla.ArpackNoConvergence("ARPACK error -1: No convergence", np.ones(k - 2), np.ones((3, k - 2)))

    monkeypatch.setattr(pipeline.modes_methods.spla, "eigsh", no_convergence)
    with pytest.raises(ConvergenceError, match=r"did not converge: 3 of 5 eigenrates .* raise maxiter"):
        relaxational_modes(system, k=5, method="shift-invert")


def test_arpack_one_restart_on_a_tight_tolerance(system):
    """Honestly short of budget: one ARPACK restart and a small basis miss 1e-12 for the 20 slowest modes."""
    with pytest.raises(ConvergenceError, match="shift-invert Lanczos"):
        relaxational_modes(system, k=20, method="shift-invert", tol=1e-12, maxiter=1, ncv=22)


def test_lobpcg_below_round_off_is_an_error(system):
    """LOBPCG and its polish cannot reach a relative eigen-residual of 1e-17: the pairs are refused."""
    with pytest.raises(ConvergenceError, match="lobpcg: .* miss the relative residual tolerance 1.0e-17"):
        relaxational_modes(system, k=4, method="lobpcg", tol=1e-17, maxiter=20)


def test_dense_eigensolver_failure_from_lapack(system, monkeypatch):
    """LAPACK raising LinAlgError (as for an indefinite S) is reported as a SolverError, not a traceback."""

    def fails(*args, **kwargs):
        raise np.linalg.LinAlgError("the leading minor of order 3 of B is not positive definite")

    monkeypatch.setattr(pipeline.modes_methods.scipy.linalg, "eigh", fails)
    with pytest.raises(SolverError, match="leading minor of order 3"):
        relaxational_modes(system, method="dense")


def test_dispatch_validates_tol_picks_auto_and_times_itself(system):
    for tol in (0.0, 1.0, float("nan"), -1e-10, "1e-10"):
        with pytest.raises(InputError, match="tol must be in"):
            complex_shear_modulus(system, OMEGA, tol=tol)
    big = linear_system(jittered_network(rows=12), beta=1.0)  # n_interior > 200
    assert complex_shear_modulus(big, OMEGA, method="auto").requested == "krylov"
    assert complex_shear_modulus(big, OMEGA[:3], method="auto").requested == "direct"
    res = complex_shear_modulus(system, OMEGA, method="direct")
    assert 0 < res.wall_time < 60 and res.requested == "direct" and not res.fallback.any()
