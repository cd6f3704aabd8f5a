"""Tests of pipeline.response: dispatch of G*(omega) to independent methods, exact limits, failure handling."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import pipeline.response_methods
from pipeline.errors import InputError, JamrheoWarning, SolverError, UnjammedError
from pipeline.jamming import make_packing
from pipeline.matrices import linear_system
from pipeline.packing import contact_geometry
from pipeline.response import (
    RESPONSE_METHODS,
    check_omega,
    choose_method,
    complex_shear_modulus,
    frequency_grid,
    high_frequency_limits,
    quasistatic_limits,
)
from pipeline.response_methods import METHODS

OMEGA = np.geomspace(1e-5, 1e2, 12)


@pytest.fixture(scope="module")
def packing():
    return make_packing(64, 1e-2, seed=7)


@pytest.fixture(scope="module")
def geometry(packing):
    return contact_geometry(packing)


@pytest.mark.parametrize("beta", [1.0, 0.1])
@pytest.mark.parametrize("prestress", [False, True])
def test_methods_agree(geometry, beta, prestress):
    system = linear_system(geometry, beta=beta, prestress=prestress)
    ref = complex_shear_modulus(system, OMEGA, method="direct")
    assert np.all(ref.residual < 1e-12)
    # krylov under the residual rule (rtol=None) and under the certified error rule (the default)
    for method, rtol in (("amg", 1e-8), ("krylov", None), ("krylov", 1e-8)):
        res = complex_shear_modulus(system, OMEGA, method=method, on_failure="raise", rtol=rtol)
        assert not res.fallback.any()
        if method == "amg" or rtol is None:
            assert np.all(res.residual <= 1e-10)
        else:
            assert np.all(res.error_bound <= rtol) and np.all(res.loss_error_bound <= rtol)
        assert np.all(res.method == method)
        err = np.abs(res.modulus - ref.modulus) / np.abs(ref.modulus)
        assert err.max() < 1e-8, method
        assert res.iterations.min() >= 1


def test_spectral_delegation(geometry):
    system = linear_system(geometry, beta=1.0)
    ref = complex_shear_modulus(system, OMEGA, method="direct")
    res = complex_shear_modulus(system, OMEGA, method="spectral")
    assert np.max(np.abs(res.modulus - ref.modulus) / np.abs(ref.modulus)) < 1e-8
    assert np.all(res.method == "spectral") and not res.fallback.any()


def test_dispatch_reaches_the_registry(geometry, monkeypatch):
    assert RESPONSE_METHODS == (*METHODS, "auto")
    system = linear_system(geometry, beta=1.0)
    for name, solve in ((name, spec.function) for name, spec in METHODS.items()):
        res = complex_shear_modulus(system, OMEGA[:4], method=name)
        direct = solve(system, OMEGA[:4], tol=1e-10)
        assert res.requested == name and direct.method == name
        if name != "amg":  # amg is not deterministic run to run
            np.testing.assert_array_equal(res.modulus, direct.modulus)
            np.testing.assert_array_equal(res.residual, direct.residual)
    assert choose_method(system, OMEGA[:3]) == "direct"
    assert complex_shear_modulus(system, OMEGA, method="auto").requested == choose_method(system, OMEGA)
    np.testing.assert_array_equal(check_omega([1.0, 2.0]), [1.0, 2.0])


def test_unconverged_dense_methods(geometry, monkeypatch):
    """Below their round-off floor: spectral falls back to direct, which fails too and says so; direct always raises.

    (tests/test_response_failures.py forces a spectral failure that direct rescues.)
    """
    system = linear_system(geometry, beta=1.0)
    monkeypatch.setattr(pipeline.response_methods, "DIRECT_TOL", 1e-30)
    with pytest.raises(SolverError, match="spectral residual .*the direct fallback failed too: direct solve residual"):
        complex_shear_modulus(system, OMEGA, method="spectral", tol=1e-20)
    with pytest.raises(SolverError, match="spectral residual .*on_failure='fallback'"):
        complex_shear_modulus(system, OMEGA, method="spectral", tol=1e-20, on_failure="raise")
    for on_failure in ("fallback", "raise"):
        with pytest.raises(SolverError, match="direct solve residual"):
            complex_shear_modulus(system, OMEGA, method="direct", tol=1e-20, on_failure=on_failure)


@pytest.mark.parametrize("beta,prestress", [(1.0, False), (0.1, True), (0.0, True), (1e-3, False)])
def test_limits(geometry, beta, prestress):
    system = linear_system(geometry, beta=beta, prestress=prestress)
    g0, eta0 = quasistatic_limits(system)
    g_inf, eta_inf = high_frequency_limits(system)
    if not prestress:
        assert g0 > 0
    assert eta0 > 0 and eta_inf > 0
    assert eta_inf <= eta0 * (1 + 1e-12)  # the high-frequency field minimises dissipation
    low = complex_shear_modulus(system, [1e-9, 1e-8], method="direct")
    high = complex_shear_modulus(system, [1e8, 1e9], method="direct")
    # O(omega^2) and O(omega^-2) approach: the closer point is much closer
    for res, ref_g, ref_eta in ((low, g0, eta0), (high, g_inf, eta_inf)):
        g = res.storage_modulus
        eta = res.loss_modulus / res.omega
        assert np.abs(g - ref_g).min() < 1e-6 * abs(ref_g)
        assert np.abs(eta - ref_eta).min() < 1e-6 * ref_eta


def test_beta0_is_proportional_damping(geometry):
    system = linear_system(geometry, beta=0.0, prestress=False)
    g0, eta0 = quasistatic_limits(system)
    assert eta0 == pytest.approx(g0, rel=1e-10)
    for method in ("direct", "amg", "krylov"):
        res = complex_shear_modulus(system, OMEGA, method=method)
        expected = g0 * (1 + 1j * OMEGA)
        assert np.max(np.abs(res.modulus - expected) / np.abs(expected)) < 1e-10, method


def test_forced_nonconvergence_is_detected(geometry):
    system = linear_system(geometry, beta=1.0)
    ref = complex_shear_modulus(system, OMEGA, method="direct")
    res = complex_shear_modulus(system, OMEGA, method="amg", maxiter=1, restart=1)
    assert res.fallback.all()
    assert np.all(res.method == "direct")
    assert np.all(res.residual < 1e-12)
    assert np.allclose(res.modulus, ref.modulus, rtol=1e-12)
    assert "fallback_reason" in res.info
    with pytest.raises(SolverError, match="did not reach"):
        complex_shear_modulus(system, OMEGA, method="amg", maxiter=1, restart=1, on_failure="raise")


def test_bad_input(geometry):
    system = linear_system(geometry, beta=1.0)
    for omega in ([], [0.0, 1.0], [-1.0], [np.nan], [[1.0, 2.0]]):
        with pytest.raises(InputError):
            complex_shear_modulus(system, omega)
    with pytest.raises(InputError, match="unknown method"):
        complex_shear_modulus(system, OMEGA, method="lu")
    with pytest.raises(InputError, match="on_failure"):
        complex_shear_modulus(system, OMEGA, on_failure="ignore")
    with pytest.raises(InputError, match="LinearSystem"):
        complex_shear_modulus(geometry, OMEGA)
    with pytest.raises(InputError, match="beta"):
        linear_system(geometry, beta=-0.5)
    for lo, hi, n in ((0.0, 1.0, 4), (1.0, 0.5, 4), (1e-3, 1.0, 0), (1e-3, 1.0, 2.5), (1.0, 2.0, 1)):
        with pytest.raises(InputError):
            frequency_grid(lo, hi, n)


def test_singular_system_is_an_error(geometry):
    # a dangling particle held by one contact has a zero-stiffness sliding direction
    g = geometry
    n = g.n_particles
    radius = np.append(g.radius, g.radius[0])
    rij_new = np.array([[0.0, g.radius[0] + radius[-1] - 0.01]])
    extra = dict(
        particle=np.append(g.particle, g.particle.max() + 1), radius=radius,
        i=np.append(g.i, 0), j=np.append(g.j, n), rij=np.vstack([g.rij, rij_new]),
        distance=np.append(g.distance, np.linalg.norm(rij_new)),
        overlap=np.append(g.overlap, 0.01), force=np.append(g.force, 0.01),
    )
    try:
        bad = dataclasses.replace(g, **extra)
    except TypeError:  # geometry record with derived fields: fall back to a plain namespace
        import types

        bad = types.SimpleNamespace(box_length=g.box_length, **extra)
    system = linear_system(bad, beta=0.0)
    with pytest.raises(SolverError, match="singular"):
        complex_shear_modulus(system, OMEGA, method="direct")
    with pytest.raises(SolverError, match="singular"):
        quasistatic_limits(system)


def test_unjammed_geometry(geometry):
    g = geometry
    import types

    few = types.SimpleNamespace(
        radius=g.radius, i=g.i[:5], j=g.j[:5], rij=g.rij[:5], distance=g.distance[:5],
        force=g.force[:5], box_length=g.box_length,
    )
    with pytest.raises(UnjammedError):
        linear_system(few, beta=1.0)




def test_negative_g0_is_reported(geometry):
    """With pre-stress a packing may be unstable to shear; then G0 < 0 comes with a warning, not hidden."""
    system = linear_system(geometry, beta=1.0, prestress=True)
    # synthetic: lower K_gamma,gamma by 10 Omega (as a strong pre-stress would)
    scaled = dataclasses.replace(system, stiffness_corner=system.stiffness_corner - 10 * system.volume)
    with pytest.warns(JamrheoWarning, match="G0"):
        g0, _ = quasistatic_limits(scaled)
    assert g0 < 0


# ----------------------------------------------------------------------------- certified G* (krylov, rtol)

WIDE = np.geomspace(1e-6, 1e3, 28)


def _dense_reference(system, omega):
    """G* by dense LU, one refinement step, in the stationary form ``c + (a + r)^T x`` (error ~ r^T A^-1 r)."""
    k, b = system.stiffness.toarray(), system.damping.toarray()
    ks, bs = system.stiffness_strain, system.damping_strain
    out = []
    for w in omega:
        a_mat, a = k + 1j * w * b, ks + 1j * w * bs
        x = np.linalg.solve(a_mat, -a)
        x -= np.linalg.solve(a_mat, a_mat @ x + a)
        r = a_mat @ x + a
        out.append((system.stiffness_corner + 1j * w * system.damping_corner + (a + r) @ x) / system.volume)
    return np.array(out)


def _errors(g, ref):
    """Relative errors of G*, G', G'' (3, F)."""
    d = g - ref
    return np.vstack([np.abs(d) / np.abs(ref), np.abs(d.real) / np.abs(ref.real), np.abs(d.imag) / np.abs(ref.imag)])


@pytest.fixture(scope="module")
def jammed(packing_factory):
    return {p: contact_geometry(packing_factory(128, p, seed=3)) for p in (1e-2, 1e-4)}


@pytest.mark.slow  # fast tier under 60 s (#21 item 6): among its slowest
@pytest.mark.parametrize("pressure", [1e-2, 1e-4])
@pytest.mark.parametrize("beta", [0.01, 1.0, 100.0])
def test_krylov_error_bound_is_above_the_true_error(jammed, pressure, beta):
    """The certified bound of G*, G', G'' exceeds the error against a dense reference, for bases of every size.

    Small budgets (one shift, 2 .. 40 columns) give errors from O(1) down to
    round-off; the full run certifies rtol = 1e-8. Nine decades of omega.
    """
    system = linear_system(jammed[pressure], beta=beta)
    ref = _dense_reference(system, WIDE)
    for budget in (2, 6, 12, 24, 40, None):
        opts = {"max_basis": budget, "n_initial": 1, "depth": 1} if budget else {}
        res = pipeline.response_methods.krylov(system, WIDE, rtol=1e-8, **opts)
        err = _errors(res.modulus, ref)
        assert res.error_bound.shape == (3, WIDE.size)
        assert np.all(err <= res.error_bound), (budget, float(np.max(err / res.error_bound)))
        if budget is None:
            assert res.converged.all() and np.all(res.error_bound <= 1e-8) and np.all(err <= 1e-8)
    small = pipeline.response_methods.krylov(system, WIDE, rtol=1e-8, max_basis=2, n_initial=1, depth=1)
    assert not small.converged.all() and small.failure.startswith("krylov did not certify rtol 1.0e-08")


@pytest.mark.slow  # fast tier under 60 s (#21 item 6): among its slowest
@pytest.mark.parametrize("rtol", [1e-4, 1e-8])
def test_krylov_honours_rtol_on_g_star_and_the_loss_modulus(jammed, rtol):
    """The target rtol is met on G*, G' and G'' separately (G'' is the small one at low omega), and certified."""
    system = linear_system(jammed[1e-4], beta=1.0)
    ref = _dense_reference(system, WIDE)
    res = complex_shear_modulus(system, WIDE, method="krylov", rtol=rtol)
    err = _errors(res.modulus, ref)
    assert not res.fallback.any() and res.rtol == rtol
    for bound, e in zip((res.error_bound, res.storage_error_bound, res.loss_error_bound), err):
        assert np.all(bound <= rtol) and np.all(e <= bound)
    # a looser rtol takes fewer columns than the residual rule's 1e-10
    if rtol == 1e-4:
        old = complex_shear_modulus(system, WIDE, method="krylov", rtol=None)
        assert res.info["basis_size"] < old.info["basis_size"]
        assert np.all(np.isnan(old.error_bound)) and old.rtol is None and np.all(old.residual <= 1e-10)


def test_uncertified_frequencies_fall_back_to_direct(jammed):
    """A budget of 4 columns cannot certify 1e-8: those frequencies are solved by direct, with its estimate."""
    system = linear_system(jammed[1e-2], beta=1.0)
    ref = _dense_reference(system, WIDE)
    res = complex_shear_modulus(system, WIDE, method="krylov", rtol=1e-8, krylov_options={"max_basis": 4})
    assert res.fallback.any() and res.info["fallback_reason"].startswith("krylov did not certify rtol 1.0e-08")
    assert np.all(res.method[res.fallback] == "direct") and np.all(res.method[~res.fallback] == "krylov")
    err = _errors(res.modulus, ref)
    assert np.all(err.max(axis=0) <= 1e-8)
    assert np.all(np.isfinite(res.error_bound)) and np.all(res.loss_error_bound <= 1e-8)
    with pytest.raises(SolverError, match="krylov did not certify rtol"):
        complex_shear_modulus(system, WIDE, method="krylov", rtol=1e-8, krylov_options={"max_basis": 4},
                              on_failure="raise")
    for bad in (0.0, 1.0, float("nan"), "1e-8"):
        with pytest.raises(InputError, match="rtol"):
            complex_shear_modulus(system, WIDE, method="krylov", rtol=bad)


def test_direct_error_estimate_is_above_its_error(jammed):
    """The error_bound of direct (|a^T A^-1 r| with its LU, plus round-off) covers its error (dense reference)."""
    for beta in (0.01, 100.0):
        system = linear_system(jammed[1e-4], beta=beta)
        res = pipeline.response_methods.direct(system, WIDE)
        assert np.all(_errors(res.modulus, _dense_reference(system, WIDE)) <= res.error_bound)


def test_response_dataset_records_the_error_bounds_and_rtol(jammed):
    """The study's per-task file carries rtol and the per-frequency bounds of G* and G'' beside the residual."""
    from pipeline.datasets import response_dataset

    ds = response_dataset(jammed[1e-2], beta=1.0, omega_min=1e-5, omega_max=1e2, n_omega=12, method="krylov",
                          rtol=1e-6)
    assert ds.attrs["rtol"] == 1e-6 and ds.attrs["method"] == "krylov"
    for name in ("error_bound", "loss_error_bound"):
        assert ds[name].dims == ("omega",) and np.all(ds[name].values <= 1e-6) and ds[name].attrs["long_name"]
    assert np.all(ds["error_bound"].values > 0) and ds["residual"].values.max() < 1e-2
