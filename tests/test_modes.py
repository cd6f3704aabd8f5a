"""Tests of pipeline.modes: eigenrates (eqn:geneigprob), eqn:UR, eqn:J, eqn:Gamma, eqn:beta0."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

import pipeline.modes
from pipeline.datasets import modes_dataset
from pipeline.errors import ConvergenceError, InputError, SolverError
from pipeline.gallery import jittered_network
from pipeline.matrices import linear_system
from pipeline.modes import (
    DENSE_MAX_PARTICLES,
    MODES_METHODS,
    check_dense_size,
    compliance_from_modes,
    dense_size_limit,
    modal_compliance,
    relaxational_modes,
)
from pipeline.modes_methods import METHODS as EIGENSOLVERS
from pipeline.response import complex_shear_modulus, high_frequency_limits, quasistatic_limits
from pipeline.response_methods import spectral


def spectral_gstar(system, omega, *, modes=None):
    """G* and residual of the G* method ``spectral`` (eqn:J)."""
    res = spectral(system, omega, modes=modes)
    return res.modulus, res.residual

OMEGA = np.geomspace(1e-5, 1e2, 15)


@pytest.fixture(scope="module")
def geometry():
    return jittered_network(rows=8)


@pytest.fixture(scope="module")
def sparse_geometry():
    """144 particles, z ~ 4.1 (near isostatic, slowest rate ~ 2e-7): slow, strongly non-affine modes."""
    return jittered_network(rows=12, seed=0)


@pytest.mark.parametrize("prestress", [False, True])
@pytest.mark.parametrize("beta", [1.0, 0.1])
def test_dense_modes_solve_the_pencil(geometry, beta, prestress):
    system = linear_system(geometry, beta=beta, prestress=prestress)
    modes = relaxational_modes(system)
    n = system.n_particles
    assert len(modes) == 2 * n - 1 == modes.n_modes_total
    s = modes.eigenrate
    assert np.all(np.diff(s) >= 0)
    assert s[0] > 0  # a rigid, stable network: no zero or negative rates (rotations excluded)
    # backward-stable dense solve: absolute residual ~ eps ||K||, relative ~ eps / s for slow modes
    assert modes.residual.max() < 1e-8
    assert np.max(modes.residual * s / s.max()) < 1e-13
    # eqn:UR with the bordered matrices and the restored rotations
    assert modes.ur_residual.max() < 1e-8
    vb = modes.bordered_vectors(system)
    kb = system.bordered_stiffness()
    bb = system.bordered_damping()
    gram_b = vb.T @ (bb @ vb)
    gram_k = vb.T @ (kb @ vb)
    assert np.abs(gram_b - np.eye(s.size)).max() < 1e-10  # B-orthonormal
    assert np.abs(gram_k - np.diag(s)).max() < 1e-10 * s.max()
    # the rotations of a mode are the ones that relax the torque balance (rotational rows vanish)
    rot = system.rotation_slice
    assert np.abs((bb @ vb)[rot]).max() < 1e-10
    assert np.all(np.isfinite(modes.nonaffinity)) and np.all(modes.nonaffinity > 0)
    np.testing.assert_allclose(modes.shear_coupling, system.volume * vb[-1], rtol=1e-14)


def test_per_mode_quantities_from_definitions(geometry):
    """Gamma_n (eqn:Gamma) and eta_n = <B>/<sigma_hat>^2 from the contact vectors, not the code's operators.

    Per contact ``Delta u = u_j - u_i + gamma E r_ij`` with ``E = diag(1/2, -1/2)``,
    ``n = r_ij / |r_ij|``, ``t = (-n_y, n_x)``; ``2R`` of eqn:R at the mode's
    velocities is ``sum b_par (Delta u . n)^2 + beta (Delta u . t - rho_i theta_i - rho_j theta_j)^2``.
    """
    beta = 0.5
    system = linear_system(geometry, beta=beta)
    modes = relaxational_modes(system)
    vb = modes.bordered_vectors(system)
    n_p = geometry.n_particles
    r = np.asarray(geometry.rij, float)
    nrm = r / np.linalg.norm(r, axis=1)[:, None]
    tan = np.stack([-nrm[:, 1], nrm[:, 0]], axis=1)
    i, j, rho = geometry.i, geometry.j, geometry.radius
    for n in (0, 7, len(modes) - 1):
        q = system.to_full(vb[:, n])
        u, theta, gamma = q[: 2 * n_p].reshape(n_p, 2), q[2 * n_p: 3 * n_p], q[-1]
        du = u[j] - u[i] + gamma * r * np.array([0.5, -0.5])
        par, perp = np.sum(du * nrm, axis=1), np.sum(du * tan, axis=1)
        assert modes.nonaffinity[n] == pytest.approx(np.sqrt(np.mean(perp**2) / np.mean(par**2)), rel=1e-10)
        two_r = np.sum(par**2 + beta * (perp - rho[i] * theta[i] - rho[j] * theta[j]) ** 2)
        coupling = system.volume * gamma  # <s_n|sigma_hat>
        assert modes.mode_viscosity[n] == pytest.approx(two_r / coupling**2, rel=1e-10)


def test_beta_zero_every_rate_is_one_and_gstar_is_kelvin_voigt(geometry):
    system = linear_system(geometry, beta=0.0)
    modes = relaxational_modes(system)
    assert len(modes) == 2 * system.n_particles - 1
    assert np.abs(modes.eigenrate - 1.0).max() < 1e-10
    g0, _ = quasistatic_limits(system)
    g_spec, residual = spectral_gstar(system, OMEGA)
    expected = g0 * (1 + 1j * OMEGA)  # eqn:beta0 with tau0 = 1
    assert np.abs(g_spec / expected - 1).max() < 1e-10
    assert residual.max() < 1e-10


@pytest.mark.parametrize("beta", [1.0, 1e-3])
def test_sum_rules_match_closed_form_limits(geometry, beta):
    system = linear_system(geometry, beta=beta)
    modes = relaxational_modes(system)
    inv_eta = 1.0 / modes.mode_viscosity
    vol = system.volume
    g0, _ = quasistatic_limits(system)
    g_inf, eta_inf = high_frequency_limits(system)
    # J'(0) = 1/G0 = (1/Omega) sum 1/(eta_n s_n)
    assert vol / np.sum(inv_eta / modes.eigenrate) == pytest.approx(g0, rel=1e-9)
    # omega -> inf: G* = i omega / A1 + A2 / A1^2, A1 = sum 1/eta_n / Omega, A2 = sum s_n/eta_n / Omega
    a1 = np.sum(inv_eta) / vol
    a2 = np.sum(modes.eigenrate * inv_eta) / vol
    assert 1.0 / a1 == pytest.approx(eta_inf, rel=1e-9)
    assert a2 / a1**2 == pytest.approx(g_inf, rel=1e-9)


def test_slow_modes_are_non_affine(sparse_geometry):
    """Paper sec. IV B: Gamma grows as s falls (eqn:nonaff)."""
    system = linear_system(sparse_geometry, beta=1.0)
    modes = relaxational_modes(system)
    gam = modes.nonaffinity
    m = len(modes) // 10
    assert np.median(gam[:m]) > 3 * np.median(gam[-m:])
    # and the slowest modes are slow: far below the bare rate 1/tau0
    assert modes.eigenrate[0] < 1e-2


def test_lobpcg_nonconvergence_is_an_error_not_a_warning(sparse_geometry):
    system = linear_system(sparse_geometry, beta=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ConvergenceError, match="residual"):
            relaxational_modes(system, k=10, method="lobpcg", maxiter=2, tol=1e-12)


def test_bad_input(geometry, monkeypatch):
    system = linear_system(geometry, beta=1.0)
    n_modes = 2 * geometry.n_particles - 1
    with pytest.raises(InputError, match="exceeds"):
        relaxational_modes(system, k=n_modes + 1)
    with pytest.raises(InputError, match="positive integer"):
        relaxational_modes(system, k=0)
    with pytest.raises(InputError, match="unknown eigensolver"):
        relaxational_modes(system, method="arnoldi")
    with pytest.raises(InputError, match="pass k"):
        relaxational_modes(system, method="lobpcg")
    with pytest.raises(InputError, match="dense"):
        relaxational_modes(system, k=n_modes // 3, method="lobpcg")  # block too large for lobpcg
    # dense beyond the size limit: a clear error naming the sparse methods
    monkeypatch.setattr(pipeline.modes, "DENSE_MAX_PARTICLES", 10)
    with pytest.raises(SolverError, match="lobpcg"):
        relaxational_modes(system)
    assert relaxational_modes(system, method="shift-invert", k=3).method == "shift-invert"


# ----------------------------------------------------------------------------- real jammed packings


@pytest.mark.parametrize("prestress", [False, True])
def test_jammed_packing_modes_and_spectral_modulus(packing_factory, prestress):
    packing = packing_factory(128, 1e-3, seed=2)
    system = linear_system(packing, beta=1.0, prestress=prestress)
    modes = relaxational_modes(system)
    assert len(modes) == 2 * system.n_particles - 1
    assert modes.eigenrate[0] > 0  # jammed and force balanced: stable even with pre-stress
    assert modes.ur_residual.max() < 1e-8
    g_spec, residual = spectral_gstar(system, OMEGA, modes=modes)
    direct = complex_shear_modulus(system, OMEGA, method="direct")
    assert np.max(np.abs(g_spec / direct.modulus - 1)) < 1e-8
    assert residual.max() < 1e-10
    shift_invert = relaxational_modes(system, k=20, method="shift-invert")
    assert np.abs(shift_invert.eigenrate / modes.eigenrate[:20] - 1).max() < 1e-8


def test_nonaffinity_grows_as_rates_fall_at_low_pressure(packing_factory):
    """eqn:nonaff: slow modes slide (Gamma >> 1), fast ones do not; more so at lower p."""
    medians = {}
    for p in (1e-2, 1e-4):
        system = linear_system(packing_factory(128, p, seed=2), beta=1.0)
        modes = relaxational_modes(system)
        m = len(modes) // 10
        slow, fast = np.median(modes.nonaffinity[:m]), np.median(modes.nonaffinity[-m:])
        assert slow > 3 * fast
        medians[p] = slow
    assert medians[1e-4] > medians[1e-2]


def test_cli_modes_round_trip(packing_factory, tmp_path):
    import xarray as xr

    from pipeline.cli import main
    from pipeline.packing_io import write_packing

    packing = packing_factory(64, 1e-2, seed=1)
    src = tmp_path / "packing.nc"
    write_packing(packing, src)
    out = tmp_path / "modes.nc"
    assert main(["modes", str(src), "--beta", "0.5", "--k", "6", "--method", "shift-invert",
                 "--out", str(out)]) == 0
    with xr.open_dataset(out) as ds:
        assert ds.sizes["mode"] == 6
        assert ds.attrs["method"] == "shift-invert"
        assert ds.attrs["n_particles"] + ds.attrs["n_rattlers"] == packing.n_particles
        # jammed: more contacts than the isostatic 2N' - 1, i.e. Delta z = z - 4 > -2/N'
        assert ds.attrs["delta_z"] > -2.0 / ds.attrs["n_particles"]
        assert ds["eigenrate"].attrs["reduced_units"] == "1/tau0"
        direct = modes_dataset(packing, beta=0.5)
        np.testing.assert_allclose(ds["eigenrate"].values, direct["eigenrate"].values[:6], rtol=1e-8)
    assert main(["modes", str(src), "--beta", "1", "--k", "100000", "--out", str(tmp_path / "x.nc")]) == 1


def test_unstable_prestressed_network_reports_negative_rates(geometry):
    """Large contact forces without force balance: K indefinite, s < 0 reported, never hidden."""
    from pipeline.errors import JamrheoWarning

    loaded = dataclasses.replace(geometry, force=100 * geometry.force)  # forces ~ 1e-2 k
    system = linear_system(loaded, beta=1.0, prestress=True)
    with pytest.warns(JamrheoWarning, match="unstable"):
        modes = relaxational_modes(system)
    assert modes.eigenrate[0] < 0 and modes.info["n_unstable"] == np.sum(modes.eigenrate <= 0)
    assert modes.ur_residual.max() < 1e-8
    # the mode sum still solves the driven problem at omega > 0
    g_spec, residual = spectral_gstar(system, OMEGA)
    direct = complex_shear_modulus(system, OMEGA, method="direct")
    assert np.max(np.abs(g_spec / direct.modulus - 1)) < 1e-8
    # shift-invert returns the rates of smallest |s|
    with pytest.warns(JamrheoWarning):
        near = relaxational_modes(system, k=6, method="shift-invert")
    ref = modes.eigenrate[np.argsort(np.abs(modes.eigenrate))[:6]]
    np.testing.assert_allclose(np.sort(near.eigenrate), np.sort(ref), rtol=1e-8)


def test_method_names_and_dense_limit(geometry):
    assert MODES_METHODS == tuple(EIGENSOLVERS) == ("dense", "lobpcg", "shift-invert", "block-krylov", "windows")
    assert dense_size_limit() == DENSE_MAX_PARTICLES
    system = linear_system(geometry, beta=1.0)
    check_dense_size(system, "x", "y")  # small: no error


def test_modal_compliance_is_eqn_j(geometry):
    system = linear_system(geometry, beta=0.5)
    modes = relaxational_modes(system)
    weight = 1.0 / (system.volume * modes.mode_viscosity)
    np.testing.assert_allclose(modal_compliance(modes.eigenrate, weight, OMEGA),
                               compliance_from_modes(modes, OMEGA, system.volume), rtol=1e-12)
    # J'(0) = 1/G0 (eqn:J at omega = 0)
    g0, _ = quasistatic_limits(system)
    assert modal_compliance(modes.eigenrate, weight, 0.0)[0].real == pytest.approx(1.0 / g0, rel=1e-9)
