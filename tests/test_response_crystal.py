r"""An analytic reference for G*(omega): a crystal of equal disks, where the affine field is exact.

Derivation (eqs. V and R of the paper, pure shear ``E = diag(1/2, -1/2)``, k = tau0 = 1)
-----------------------------------------------------------------------------------------
Take a Bravais lattice of ``N = n_x n_y`` equal disks in the periodic square
box of side ``L``: rows of spacing ``h = L / n_y``, disks ``a = L / n_x``
apart along a row, odd rows shifted by ``a/2``. With radius ``rho`` such that
``a, l < 2 rho`` (``l = sqrt(a^2/4 + h^2)``) and every longer distance
``> 2 rho``, each disk has six contacts, along the bond vectors
``r_1 = (a, 0)``, ``r_2 = (a/2, h)``, ``r_3 = (-a/2, h)`` and their opposites;
there are ``3N`` contacts.

Every disk is a centre of inversion: under the affine field
``Delta u_ij = gamma E r_ij`` the contacts along ``+r`` and ``-r`` exert
opposite forces (damping forces too), so every particle is in force
balance; the sliding ``Delta u_perp = gamma t.E r`` of bonds 2 and 3 are
opposite (bond 1 has none), so the net torque vanishes with ``theta = 0``.
The affine field with ``theta = 0`` therefore solves eqn:osc_eom at every
omega, and G* is the affine value:

``G* Omega = d2U/dgamma2 + i omega d2R/dgamma-dot2`` summed over the ``3N`` bonds with
``n.E r = |r| cos(2 alpha) / 2`` and ``t.E r = -|r| sin(2 alpha) / 2``
(alpha the bond angle), and ``Omega = N a h``:

* bond 1: ``(n.E r)^2 = a^2/4``, no sliding;
* bonds 2, 3: ``(n.E r)^2 = (a^2/4 - h^2)^2 / (4 l^2)``, ``(t.E r)^2 = a^2 h^2 / (4 l^2)``;

hence

``G0 = [a^2/4 + (a^2/4 - h^2)^2 / (2 l^2)] / (a h)``,

``eta0 = G0 + beta a^2 h^2 / (2 l^2 a h)`` (``b_par = 1``, ``b_perp = beta``),

and with the pre-stress term ``-(f/r)(Delta u_perp)^2`` (``f = 2 rho - l``
on bonds 2, 3): ``G0 -> G0 - f a h / (2 l^3)``. ``G* = G0 + i omega eta0``
exactly, so ``G_inf = G0`` and ``eta_inf = eta0``. (For the perfect
triangular lattice, ``h = a sqrt(3)/2``, ``l = a``: ``G0 = sqrt(3)/4``, the
known shear modulus of a triangular spring network, and
``eta0 = sqrt(3)(1 + beta)/4``.) A square box holds only a nearly
triangular lattice: 7 x 8 disks, ``h = 7a/8``, ``l = 1.0078 a``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.gallery import jittered_network
from pipeline.matrices import linear_system
from pipeline.modes import relaxational_modes
from pipeline.packing import Packing, contact_geometry
from pipeline.response import complex_shear_modulus, high_frequency_limits, quasistatic_limits
from pipeline.response_methods import spectral

NX, NY, A, RHO = 7, 8, 1.0, 0.52
L = NX * A
H = L / NY
ELL = np.hypot(A / 2, H)
OMEGA = np.geomspace(1e-4, 1e2, 9)


def crystal() -> Packing:
    pos = np.array([((c + 0.5 * (r % 2)) * A, r * H) for r in range(NY) for c in range(NX)])
    return Packing(position=pos, radius=np.full(NX * NY, RHO), box_length=L)


def hand_values(beta, prestress):
    """G0 and eta0 of the module docstring."""
    normal = A**2 / 4 + (A**2 / 4 - H**2) ** 2 / (2 * ELL**2)
    g0 = normal / (A * H)
    if prestress:
        g0 -= (2 * RHO - ELL) * A * H / (2 * ELL**3)
    eta0 = (normal + beta * A**2 * H**2 / (2 * ELL**2)) / (A * H)
    return g0, eta0


@pytest.fixture(scope="module")
def geometry():
    return contact_geometry(crystal())


def test_crystal_is_the_lattice_of_the_derivation(geometry):
    assert geometry.n_particles == NX * NY and geometry.n_contacts == 3 * NX * NY
    lengths = np.sort(np.unique(np.round(geometry.distance, 12)))
    np.testing.assert_allclose(lengths, [A, ELL], rtol=1e-12)
    assert np.sum(np.isclose(geometry.distance, A)) == NX * NY  # one bond 1 per disk
    assert hand_values(0.0, False)[0] == pytest.approx(np.sqrt(3) / 4, rel=0.01)  # nearly triangular


@pytest.mark.parametrize("beta", [1.0, 0.3, 0.0])
@pytest.mark.parametrize("prestress", [False, True])
def test_g_star_of_the_crystal_is_g0_plus_i_omega_eta0(geometry, beta, prestress):
    system = linear_system(geometry, beta=beta, prestress=prestress)
    g0, eta0 = hand_values(beta, prestress)
    assert quasistatic_limits(system) == pytest.approx((g0, eta0), rel=1e-12)
    assert high_frequency_limits(system) == pytest.approx((g0, eta0), rel=1e-12)
    expected = g0 + 1j * OMEGA * eta0
    for method in ("direct", "krylov", "amg"):
        res = complex_shear_modulus(system, OMEGA, method=method, on_failure="raise")
        assert np.max(np.abs(res.modulus / expected - 1)) < 1e-12, method


@pytest.mark.parametrize("beta", [1.0, 0.0])
def test_spectral_on_the_crystal_is_exact_and_says_so(geometry, beta):
    """The affine field is exact, so ||a|| ~ 1e-16: the residual is read against the contacts' forces."""
    system = linear_system(geometry, beta=beta)
    g0, eta0 = hand_values(beta, False)
    res = spectral(system, OMEGA)
    np.testing.assert_allclose(res.modulus, g0 + 1j * OMEGA * eta0, rtol=1e-12)
    assert res.converged.all() and res.failure == ""
    assert np.all(res.residual < 1e-13)
    a = system.stiffness_strain + 1j * OMEGA[:, None] * system.damping_strain
    assert np.all(np.linalg.norm(a, axis=1) < 1e-12)  # the scale the other methods divide by vanishes here


def test_spectral_residual_agrees_with_the_other_methods_on_a_disordered_packing(packing_factory):
    """Where ||a|| does not vanish the residual is of the order of direct's (both at round-off)."""
    system = linear_system(packing_factory(64, 1e-2, seed=3), beta=1.0)
    res = spectral(system, OMEGA)
    ref = complex_shear_modulus(system, OMEGA, method="direct", on_failure="raise")
    np.testing.assert_allclose(res.modulus, ref.modulus, rtol=1e-9)
    assert res.converged.all() and np.all(res.residual < 1e-11)
    # and it still catches a wrong mode sum: every eigenrate 1% off
    modes = relaxational_modes(system, method="dense")
    wrong = spectral(system, OMEGA, modes=dataclasses.replace(modes, eigenrate=modes.eigenrate * 1.01))
    assert not wrong.converged.any() and np.all(wrong.residual > 1e-6)


# ----------------------------------------------------------------------------- jittered networks


def affine_moduli(geometry, beta):
    """G_affine and eta_affine from the contact vectors: sum_c (n.E r)^2 and sum_c [(n.E r)^2 + beta (t.E r)^2]."""
    r = np.asarray(geometry.rij, float)
    n = r / np.linalg.norm(r, axis=1)[:, None]
    er = r * np.array([0.5, -0.5])
    par = np.sum(n * er, axis=1)
    perp = -n[:, 1] * er[:, 0] + n[:, 0] * er[:, 1]
    volume = geometry.box_length**2
    return np.sum(par**2) / volume, np.sum(par**2 + beta * perp**2) / volume


@pytest.mark.parametrize("seed", [0, 3, 7, 11])  # 3 and 7 drew floppy networks, made rigid (pipeline.gallery)
def test_g0_is_below_the_affine_modulus_on_jittered_networks(seed):
    """Relaxing the non-affine displacements can only lower the energy: G0 <= G_affine, eta_inf <= eta_affine.

    ``G0 Omega = min_u Q^T K Q`` at gamma = 1 and ``eta_inf Omega = min Q^T B Q``
    (``pipeline.response``), both over fields that include the affine one
    (u = 0, theta = 0). The affine values are summed here from the contact
    vectors, independently of the matrices.
    """
    g = jittered_network(rows=8, seed=seed)
    system = linear_system(g, beta=0.5)
    g_aff, eta_aff = affine_moduli(g, 0.5)
    assert system.stiffness_corner / system.volume == pytest.approx(g_aff, rel=1e-12)
    assert system.damping_corner / system.volume == pytest.approx(eta_aff, rel=1e-12)
    g0, _ = quasistatic_limits(system)
    _, eta_inf = high_frequency_limits(system)
    assert 0 < g0 < 0.9 * g_aff  # disorder: a real non-affine relaxation, not rounding
    assert 0 < eta_inf < eta_aff
    low = complex_shear_modulus(system, OMEGA, method="direct")
    assert np.all(low.storage_modulus >= g0 * (1 - 1e-12))  # G' grows from G0 (Kelvin-Voigt modes in series)
