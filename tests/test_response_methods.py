"""Tests of pipeline.response_methods: the G* methods behind one signature, the spectral G* of eqn:J."""

from __future__ import annotations

import numpy as np
import pytest

import pipeline.modes
from pipeline.errors import InputError, SolverError
from pipeline.gallery import jittered_network
from pipeline.matrices import linear_system
from pipeline.modes import compliance_from_modes, relaxational_modes
from pipeline.response import complex_shear_modulus
from pipeline.response_methods import (
    METHODS,
    MethodResult,
    amg,
    check_omega,
    direct,
    frequency_grid,
    krylov,
    spectral,
)

OMEGA = np.geomspace(1e-5, 1e2, 15)


@pytest.fixture(scope="module")
def geometry():
    return jittered_network(rows=8)


def test_registry_and_common_signature(geometry):
    assert list(METHODS) == ["direct", "amg", "krylov", "spectral"]
    assert METHODS["direct"].function is direct and METHODS["amg"].function is amg
    assert METHODS["krylov"].function is krylov and METHODS["spectral"].function is spectral
    system = linear_system(geometry, beta=1.0)
    ref = direct(system, OMEGA, tol=1e-10)
    for name, solve in ((name, spec.function) for name, spec in METHODS.items()):
        rule = {"rtol": None} if name == "krylov" else {}  # krylov's residual rule (its default certifies rtol)
        res = solve(system, OMEGA, tol=1e-10, **rule)
        assert isinstance(res, MethodResult) and res.method == name
        assert res.modulus.shape == res.residual.shape == res.converged.shape == res.iterations.shape == OMEGA.shape
        assert res.modulus.dtype == complex and res.iterations.dtype == np.int64
        assert res.converged.all() and res.failure == ""
        assert np.all(res.residual <= 1e-10)
        assert np.max(np.abs(res.modulus / ref.modulus - 1)) < 1e-8, name
    assert krylov(system, OMEGA, tol=1e-10).info["basis_size"] > 0


def test_unconverged_frequencies_are_reported_not_hidden(geometry):
    system = linear_system(geometry, beta=1.0)
    res = amg(system, OMEGA, tol=1e-10, maxiter=1, restart=1)
    assert not res.converged.any()
    assert res.failure.startswith(f"amg did not reach tol 1.0e-10 at {OMEGA.size} of {OMEGA.size}")
    assert len(res.info["failures"]) == OMEGA.size
    assert np.all(res.residual > 1e-10)


@pytest.mark.parametrize("solve", [direct, amg, krylov, spectral])
def test_input_is_validated(geometry, solve):
    system = linear_system(geometry, beta=1.0)
    for omega in ([], [0.0, 1.0], [-1.0], [np.nan], [[1.0, 2.0]]):
        with pytest.raises(InputError):
            solve(system, omega, tol=1e-10)
    with pytest.raises(InputError, match="tol"):
        solve(system, OMEGA, tol=2.0)
    with pytest.raises(InputError, match="LinearSystem"):
        solve(geometry, OMEGA, tol=1e-10)


def test_frequency_grid_and_check_omega():
    np.testing.assert_allclose(frequency_grid(1e-3, 1.0, 4), [1e-3, 1e-2, 1e-1, 1.0], rtol=1e-14)
    np.testing.assert_array_equal(frequency_grid(0.5, 0.5, 1), [0.5])
    np.testing.assert_array_equal(check_omega(2.0), [2.0])
    for lo, hi, n in ((0.0, 1.0, 4), (1.0, 0.5, 4), (1e-3, 1.0, 0), (1e-3, 1.0, 2.5), (1.0, 2.0, 1)):
        with pytest.raises(InputError):
            frequency_grid(lo, hi, n)


# ----------------------------------------------------------------------------- spectral G* (eqn:J)


@pytest.mark.parametrize("prestress", [False, True])
@pytest.mark.parametrize("beta", [1.0, 0.1])
def test_spectral_modulus_equals_direct_solve(geometry, beta, prestress):
    system = linear_system(geometry, beta=beta, prestress=prestress)
    res = spectral(system, OMEGA)
    g_spec, residual = res.modulus, res.residual
    ref = direct(system, OMEGA, tol=1e-10)
    rel = np.abs(g_spec - ref.modulus) / np.abs(ref.modulus)
    assert rel.max() < 1e-8
    assert residual.max() < 1e-10
    # the dispatch of pipeline.response reaches the same function
    via = complex_shear_modulus(system, OMEGA, method="spectral")
    np.testing.assert_allclose(via.modulus, g_spec, rtol=1e-12)
    # from a given set of modes (one decomposition reused)
    modes = relaxational_modes(system)
    reused = spectral(system, OMEGA, modes=modes)
    np.testing.assert_allclose(reused.modulus, g_spec, rtol=1e-10)
    # sign convention of eqn:J: J'' < 0
    j_star = compliance_from_modes(modes, OMEGA, system.volume)
    assert np.all(j_star.imag < 0)
    np.testing.assert_allclose(1.0 / j_star, g_spec, rtol=1e-10)


def test_spectral_bad_input(geometry, monkeypatch):
    system = linear_system(geometry, beta=1.0)
    with pytest.raises(InputError):
        spectral(system, [0.0, 1.0])
    some = relaxational_modes(system, k=5, method="shift-invert")
    with pytest.raises(InputError, match="all"):
        spectral(system, OMEGA, modes=some)
    # dense beyond the size limit: a clear error naming the sparse methods
    monkeypatch.setattr(pipeline.modes, "DENSE_MAX_PARTICLES", 10)
    with pytest.raises(SolverError, match="direct"):
        spectral(system, OMEGA)


def test_krylov_reports_the_residual_of_its_final_basis_at_every_frequency(packing_factory, monkeypatch):
    """Frequencies that converge in an early round report the residual of the final basis, not their round's.

    The basis is caught as krylov builds it; the residual ``||(K + i omega B) V y + a|| / ||a||`` is then
    recomputed from the sparse matrices and the Galerkin solution of the final basis, at every frequency.
    """
    import pipeline.response_methods as rm

    spaces = []

    class Spy(rm._ShiftedSpace):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            spaces.append(self)

    monkeypatch.setattr(rm, "_ShiftedSpace", Spy)
    system = linear_system(packing_factory(128, 1e-3, seed=1), beta=1.0)
    omega = np.geomspace(1e-6, 1e2, 25)
    res = krylov(system, omega, tol=1e-10, rtol=None)
    assert res.converged.all() and res.info["rounds"] >= 3  # several rounds: frequencies converge apart
    space = spaces[-1]
    y, _ = space.project(omega)
    x = space.basis.vt[: space.basis.m].T @ y
    r = space.k @ x + 1j * omega * (space.b @ x) + (space.ks[:, None] + 1j * omega * space.bs[:, None])
    a_norm = np.sqrt(space.ks @ space.ks + omega**2 * (space.bs @ space.bs))
    fresh = np.linalg.norm(r, axis=0) / a_norm
    np.testing.assert_allclose(res.residual, fresh, rtol=1e-3, atol=1e-16)
    # the case is one where it matters: the residuals span decades across the frequencies
    assert fresh.max() > 10 * fresh.min()


def test_amg_gives_the_same_bits_whatever_the_global_random_state(packing_factory):
    """With pyamg's default smoother (a random start vector from np.random) runs differed (~1e-4 in residuals).

    N = 256: below ~100 unknowns pyamg's spectral-radius estimate is exact (no random start).
    """
    system = linear_system(packing_factory(256, 1e-3, seed=1), beta=1.0)
    omega = np.geomspace(1e-4, 1e1, 3)
    runs, untouched = [], []
    for seed in (1, 2):
        np.random.seed(seed)
        before = np.random.get_state()[1].copy()
        runs.append(amg(system, omega, tol=1e-10))
        untouched.append(np.array_equal(np.random.get_state()[1], before))
    a, b = runs
    assert a.converged.all()
    assert np.array_equal(a.residual, b.residual) and np.array_equal(a.modulus, b.modulus)
    assert np.array_equal(a.iterations, b.iterations)
    assert all(untouched)  # nor does it move the user's generator
