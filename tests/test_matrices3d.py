r"""K, B and the linear system of sphere packings (d = 3, issue 26): against the energy and dissipation.

The geometries are built here by hand: a random set of overlapping spheres in
a periodic cube (not in force balance: K is the Hessian of the contact energy
at any configuration, so a generic state tests the algebra more severely)
and a face-centred cubic crystal, whose G* is derived below.

FCC crystal (eqn:V, eqn:R, eqn:Gstar; k = tau0 = b_par = 1, b_perp = beta)
---------------------------------------------------------------------------
``n^3`` cubic cells of side ``a`` in the periodic cube ``L = n a``, four
spheres per cell (``N = 4 n^3``, ``Omega = N a^3 / 4``), radius ``rho`` with
``a / sqrt(2) < 2 rho < a``: each sphere touches its 12 nearest neighbours at
``r = (a / 2)(+-1, +-1, 0)`` and permutations, ``l = |r| = a / sqrt(2)``, with
overlap ``delta = 2 rho - l``, force ``f = delta^(alpha - 1)`` and normal
stiffness ``k_c = (alpha - 1) delta^(alpha - 2)``; there are ``6 N`` contacts.

Every sphere is a centre of inversion, so under the affine field
``Delta u = gamma E r`` (``E = diag(1/2, -1/2, 0)``) the forces of the
contacts along ``+r`` and ``-r`` cancel (damping forces too). The torque of
the sliding at ``theta = 0`` on a sphere is ``rho sum_c n x (E r) =
rho l sum_c (n_y n_z / 2, n_x n_z / 2, -n_x n_y)``, zero by the mirror
symmetries of the cube. So the affine field with ``u = theta = 0`` solves
eqn:osc_eom at every omega and ``G* Omega`` is the sum over the contacts of
``k_c (n.E r)^2 - (f / l) |(1 - n n^T) E r|^2 + i omega [(n.E r)^2 +
beta |(1 - n n^T) E r|^2]``. Per sphere, six contacts (one of each pair
``+-r``):

* ``n = (1, +-1, 0) / sqrt(2)``: ``n.E n = 0``, ``|E n|^2 = 1/4``, so
  ``(n.E r)^2 = 0`` and ``|(1 - n n^T) E r|^2 = l^2 / 4`` (two contacts);
* ``n = (1, 0, +-1) / sqrt(2)`` and ``(0, 1, +-1) / sqrt(2)``:
  ``n.E n = +-1/4``, ``|E n|^2 = 1/8``, so ``(n.E r)^2 = l^2 / 16`` and
  ``|(1 - n n^T) E r|^2 = l^2 (1/8 - 1/16) = l^2 / 16`` (four contacts).

The sums are ``l^2 / 4`` (normal) and ``3 l^2 / 4`` (tangential) per
sphere; with ``Omega / N = a^3 / 4`` and ``l^2 = a^2 / 2``:

``G0 = k_c / (2 a) - 3 f / (sqrt(2) a^2)`` (the second term with the
pre-stress only), ``eta0 = (1 + 3 beta) / (2 a)``,

and ``G*(omega) = G0 + i omega eta0`` exactly. (Harmonic, no pre-stress:
``G0 = k / (2 a) = (c11 - c12) / 2`` of the nearest-neighbour FCC spring
network, whose ``c11 = 2 k / a``, ``c12 = k / a``.)
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from pipeline.errors import SolverError
from pipeline.matrices import (
    damping_matrix,
    linear_system,
    relative_displacement_operators,
    stiffness_matrix,
)
from pipeline.packing import ContactGeometry, contact_force
from pipeline.response import complex_shear_modulus

E3 = np.diag([0.5, -0.5, 0.0])
OMEGA = np.geomspace(1e-3, 1e2, 7)


def sphere_geometry(position, radius, box, alpha=2.0) -> ContactGeometry:
    """Every overlapping pair (minimum image, brute force) of spheres in a periodic cube, as a ContactGeometry."""
    n = radius.size
    i, j = np.triu_indices(n, 1)
    rij = position[j] - position[i]
    rij -= box * np.round(rij / box)
    dist = np.linalg.norm(rij, axis=1)
    keep = dist < radius[i] + radius[j]
    i, j, rij, dist = i[keep], j[keep], rij[keep], dist[keep]
    overlap = radius[i] + radius[j] - dist
    return ContactGeometry(particle=np.arange(n), radius=radius.astype(float), i=i.astype(np.int64),
                           j=j.astype(np.int64), rij=rij, distance=dist, overlap=overlap,
                           force=np.asarray(contact_force(overlap, alpha), dtype=float).copy(),
                           box_length=float(box), contact_exponent=float(alpha))


def random_spheres(n=32, seed=0, alpha=2.0) -> ContactGeometry:
    """Random overlapping spheres in a periodic cube of side 4 (z ~ 10, overlaps up to ~ a radius)."""
    rng = np.random.default_rng(seed)
    box = 4.0 * (n / 40) ** (1 / 3)
    return sphere_geometry(rng.uniform(0, box, size=(n, 3)), rng.uniform(0.7, 0.9, size=n), box, alpha)


FCC_CELLS, FCC_A, FCC_RHO = 3, 1.0, 0.36


def fcc(alpha=2.0) -> ContactGeometry:
    """The FCC crystal of the module docstring: 3^3 cells, 108 spheres, 648 contacts."""
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    cells = np.array([(x, y, z) for x in range(FCC_CELLS) for y in range(FCC_CELLS) for z in range(FCC_CELLS)])
    pos = FCC_A * (cells[:, None, :] + basis[None, :, :]).reshape(-1, 3)
    return sphere_geometry(pos, np.full(pos.shape[0], FCC_RHO), FCC_CELLS * FCC_A, alpha)


def fcc_hand_values(alpha, beta, prestress):
    """G0 and eta0 of the module docstring."""
    delta = 2 * FCC_RHO - FCC_A / np.sqrt(2)
    g0 = (alpha - 1) * delta ** (alpha - 2) / (2 * FCC_A)
    if prestress:
        g0 -= 3 * delta ** (alpha - 1) / (np.sqrt(2) * FCC_A**2)
    return g0, (1 + 3 * beta) / (2 * FCC_A)


# ----------------------------------------------------------------------------- energy and dissipation


def _unpack(g, q):
    """(u, theta, gamma) of full-layout vector(s) q, (6N+1,) or (6N+1, m): displacements, rotations, strain."""
    n = g.n_particles
    u = q[: 3 * n].reshape((n, 3) + q.shape[1:])
    theta = q[3 * n: 6 * n].reshape((n, 3) + q.shape[1:])
    return u, theta, q[6 * n]


def exact_energy(g, q):
    """U = sum_c (1/alpha) delta_c^alpha of the affinely sheared, displaced spheres (contact list frozen)."""
    u, _, gamma = _unpack(g, q)
    d = g.rij @ (np.eye(3) + gamma * E3).T + u[g.j] - u[g.i]
    ov = g.radius[g.i] + g.radius[g.j] - np.linalg.norm(d, axis=1)
    return np.sum(ov ** g.contact_exponent) / g.contact_exponent


def exact_gradient(g, q):
    """dU/dQ of :func:`exact_energy`: dU/dd_c = -f_c d_c / ``|d_c|`` with f = delta^(alpha - 1)."""
    u, _, gamma = _unpack(g, q)
    d = g.rij @ (np.eye(3) + gamma * E3).T + u[g.j] - u[g.i]
    r = np.linalg.norm(d, axis=1)
    ov = g.radius[g.i] + g.radius[g.j] - r
    dd = -(ov ** (g.contact_exponent - 1) / r)[:, None] * d
    gu = np.zeros_like(u)
    np.add.at(gu, g.j, dd)
    np.add.at(gu, g.i, -dd)
    grad = np.zeros_like(q)
    grad[: 3 * g.n_particles] = gu.ravel()
    grad[6 * g.n_particles] = np.sum(dd * (g.rij @ E3.T))
    return grad


def dissipation(g, qdot, beta):
    """Rayleigh function eqn:R of full-layout velocities (6N+1, m), from the contact points' velocities.

    The contact point of i at ``r_i + rho_i n`` moves with
    ``udot_i + omega_i x (rho_i n)``, that of j at ``r_j - rho_j n`` with
    ``udot_j - omega_j x (rho_j n)``; the sliding is the part of their
    difference (plus the affine ``gammadot E r``) in the tangent plane,
    taken with the projector ``1 - n n^T`` (no tangent frame).
    """
    u, w, gamma = _unpack(g, qdot)
    n = (g.rij / g.distance[:, None])[:, :, None]
    affine = (g.rij @ E3.T)[:, :, None] * gamma
    rel_centre = u[g.j] - u[g.i] + affine
    vi = u[g.i] + np.cross(w[g.i], g.radius[g.i][:, None, None] * n, axis=1)
    vj = u[g.j] - np.cross(w[g.j], g.radius[g.j][:, None, None] * n, axis=1)
    slip = vj - vi + affine
    par = np.sum(rel_centre * n, axis=1)
    slip_perp = slip - np.sum(slip * n, axis=1)[:, None, :] * n
    return 0.5 * np.sum(par**2 + beta * np.sum(slip_perp**2, axis=1), axis=0)


@pytest.fixture(scope="module", params=[2.0, 2.5], ids=["harmonic", "hertz"])
def spheres(request):
    return random_spheres(alpha=request.param)


def test_random_spheres_are_a_generic_3d_network(spheres):
    g = spheres
    assert g.dim == 3 and g.n_particles == 32
    z = 2 * g.n_contacts / g.n_particles
    assert 7 < z < 16
    assert g.overlap.min() > 0 and g.overlap.max() > 0.3  # large, unequal overlaps: k_c varies at alpha != 2


@pytest.mark.parametrize("prestress", [True, False])
def test_stiffness_is_the_finite_difference_hessian(spheres, prestress):
    """K(prestress=True) is d2U/dQ2 of the exact 3D energy; K(False) lacks exactly -(f/r)|(1 - n n^T) Delta u|^2."""
    g = spheres
    n = g.n_particles
    size = 6 * n + 1
    k = stiffness_matrix(g, prestress=prestress).toarray()
    assert k.shape == (size, size)
    q0 = np.zeros(size)
    h = 1e-6
    fd = np.empty((size, size))
    for c in range(size):
        e = np.zeros(size)
        e[c] = h
        fd[:, c] = (exact_gradient(g, q0 + e) - exact_gradient(g, q0 - e)) / (2 * h)
    if not prestress:
        # the pre-stress term from the projector, written without the two tangents of the assembly
        nrm = g.rij / g.distance[:, None]
        proj = np.eye(3) - nrm[:, :, None] * nrm[:, None, :]
        vec = np.zeros((g.n_contacts, 3, size))
        rows = np.arange(g.n_contacts)
        for a in range(3):
            vec[rows, :, 3 * g.j + a] += proj[:, :, a]
            vec[rows, :, 3 * g.i + a] -= proj[:, :, a]
        vec[:, :, -1] = np.einsum("cab,cb->ca", proj, g.rij @ E3.T)
        fd += np.einsum("c,cak,cal->kl", g.force / g.distance, vec, vec)
    scale = np.abs(k).max()
    assert np.abs(k - fd).max() < 1e-7 * scale
    assert np.all(k[3 * n: 6 * n] == 0) and np.all(k[:, 3 * n: 6 * n] == 0)  # no rotational stiffness
    if prestress:  # the gradient itself against the energy, along a random direction
        v = np.random.default_rng(1).normal(size=size)
        v[3 * n: 6 * n] = 0.0
        s = 1e-4
        e = [exact_energy(g, q0 + m * s * v) for m in (-2, -1, 0, 1, 2)]
        d2 = (-e[0] + 16 * e[1] - 30 * e[2] + 16 * e[3] - e[4]) / (12 * s**2)
        assert abs(d2 - v @ k @ v) < 1e-5 * abs(v @ k @ v)


@pytest.mark.parametrize("beta", [0.0, 1.0])
def test_damping_is_the_finite_difference_hessian_of_the_dissipation(beta):
    """B_ab = R(h e_a + h e_b) - R(h e_a) - R(h e_b) + R(0) over h^2: the second difference of R, exact for a quadratic.

    R is evaluated from the contact points' velocities (:func:`dissipation`), with
    h = 1 (any h gives B up to round-off). The damping does not depend on the
    contact law (eqn:R stays linear), so one geometry serves.
    """
    g = random_spheres()
    b = damping_matrix(g, beta=beta).toarray()
    size = b.shape[0]
    assert size == 6 * g.n_particles + 1
    eye = np.eye(size)
    single = dissipation(g, eye, beta)
    fd = np.empty((size, size))
    for a in range(size):  # row a: R(e_a + e_b) for every b >= a, one batch
        pair = dissipation(g, eye[:, [a]] + eye[:, a:], beta)
        fd[a, a:] = fd[a:, a] = pair - single[a] - single[a:]
    assert dissipation(g, np.zeros((size, 1)), beta)[0] == 0.0
    assert np.abs(b - fd).max() < 1e-12 * np.abs(b).max()
    qdot = np.random.default_rng(2).normal(size=(size, 3))
    for b_beta in (beta, 0.3):
        b = damping_matrix(g, beta=b_beta).toarray()
        np.testing.assert_allclose(0.5 * np.einsum("ka,ka->a", qdot, b @ qdot), dissipation(g, qdot, b_beta),
                                   rtol=1e-12)


def test_symmetry_semidefiniteness_and_zero_modes(spheres):
    g = spheres
    n = g.n_particles
    kp = stiffness_matrix(g, prestress=True)
    k0 = stiffness_matrix(g)
    b = damping_matrix(g, beta=0.5)
    for m in (kp, k0, b):
        assert abs(m - m.T).max() < 1e-14 * abs(m).max()
    for axis in range(3):  # the three rigid translations
        trans = np.zeros(6 * n + 1)
        trans[axis: 3 * n: 3] = 1.0
        for m in (kp, k0, b):
            assert np.abs(m @ trans).max() < 1e-12 * abs(m).max()
    assert np.linalg.eigvalsh(b.toarray()).min() > -1e-12 * abs(b).max()
    assert np.linalg.eigvalsh(k0.toarray()).min() > -1e-12 * abs(k0).max()
    # the rotations have no stiffness but are damped; B's rotational block is positive definite here
    rot = np.zeros(6 * n + 1)
    rot[3 * n: 6 * n] = np.random.default_rng(3).normal(size=3 * n)
    assert np.abs(kp @ rot).max() == 0.0
    b_tt = b.toarray()[3 * n: 6 * n, 3 * n: 6 * n]
    assert np.linalg.eigvalsh(b_tt).min() > 1e-3 * np.linalg.eigvalsh(b_tt).max()


def test_one_contact_does_not_damp_the_spin_about_its_normal():
    """At one contact only rho_i theta_i + rho_j theta_j in the tangent plane slides (eqn:R): the null modes."""
    g = sphere_geometry(np.array([[1.0, 1.0, 1.0], [1.6, 1.9, 1.3]]), np.array([0.55, 0.65]), 4.0)
    assert g.n_contacts == 1
    b = damping_matrix(g, beta=1.0).toarray()
    n = g.rij[0] / g.distance[0]
    spin = np.zeros(13)
    spin[6:9] = n / g.radius[0]  # each sphere spinning about the normal, independently
    spin[9:12] = 0.3 * n / g.radius[1]
    assert abs(spin @ b @ spin) < 1e-14
    gear = np.zeros(13)  # counter-rotating about an axis in the tangent plane: rolling without slip
    axis = np.cross(n, [0.0, 0.0, 1.0])
    gear[6:9] = axis / g.radius[0]
    gear[9:12] = -axis / g.radius[1]
    assert abs(gear @ b @ gear) < 1e-14
    gear[9:12] *= -1.0  # co-rotating: the contact points slide by 2 |axis| (2 R = b_perp * 4 |axis|^2)
    assert gear @ b @ gear == pytest.approx(4.0 * axis @ axis, rel=1e-12)
    # rank of the rotational block: 2 sliding directions; of B: 1 normal + 2 sliding
    assert np.linalg.matrix_rank(b[6:12, 6:12]) == 2 and np.linalg.matrix_rank(b) == 3


# ----------------------------------------------------------------------------- the reduced system and G*


def _gstar_full(g, omega, beta, prestress):
    """G* from the unreduced (6N'+1) system by minimum-norm least squares (singular interior block)."""
    n = g.n_particles
    a = (stiffness_matrix(g, prestress=prestress) + 1j * omega * damping_matrix(g, beta=beta)).toarray()
    inner, col, corner = a[:-1, :-1], a[:-1, -1], a[-1, -1]
    if beta == 0:  # the rotations are exactly decoupled and undetermined
        keep = np.arange(3 * n)
        inner, col = inner[np.ix_(keep, keep)], col[keep]
    x = scipy.linalg.lstsq(inner, -col)[0]
    return (corner + col @ x) / g.box_length**3


@pytest.mark.parametrize("beta,prestress", [(0.0, False), (1.0, False), (0.3, True)])
def test_reduced_system_is_exact(spheres, beta, prestress):
    g = spheres
    n = g.n_particles
    system = linear_system(g, beta=beta, prestress=prestress)
    assert system.dim.d == 3 and system.volume == g.box_length**3
    assert system.n_displacement == 3 * n - 3 and system.n_rotation == (3 * n if beta > 0 else 0)
    assert system.n_condensed == 3 * n - 2
    p = np.zeros((6 * n + 1, system.n_interior + 1))
    p[system.dof_index, np.arange(system.n_interior + 1)] = system.dof_scale
    kf = stiffness_matrix(g, prestress=prestress).toarray()
    bf = damping_matrix(g, beta=beta).toarray()
    np.testing.assert_allclose(system.bordered_stiffness().toarray(), p.T @ kf @ p, rtol=0, atol=1e-13)
    np.testing.assert_allclose(system.bordered_damping().toarray(), p.T @ bf @ p, rtol=0, atol=1e-13)
    res = complex_shear_modulus(system, OMEGA, method="direct", on_failure="raise")
    full = np.array([_gstar_full(g, w, beta, prestress) for w in OMEGA])
    assert np.max(np.abs(res.modulus / full - 1)) < 1e-9
    if beta > 0:  # the rotational block is O(1) after the sqrt(beta) rho rescaling, and positive definite
        b_pp = system.damping[system.rotation_slice, system.rotation_slice].toarray()
        assert 0.5 < np.median(np.diag(b_pp)) < 20
        ev = np.linalg.eigvalsh(b_pp)
        assert ev.min() > 1e-3 * ev.max()


def test_beta_zero_is_g0_times_one_plus_i_omega_tau0():
    """Harmonic, no pre-stress, beta = 0: B = K (b_par = k tau0), so G* = G0 (1 + i omega tau0) exactly."""
    g = random_spheres(seed=4)
    system = linear_system(g, beta=0.0)
    assert abs(system.bordered_damping() - system.bordered_stiffness()).max() == 0.0
    res = complex_shear_modulus(system, OMEGA, method="direct", on_failure="raise")
    g0 = res.modulus[0].real
    assert g0 > 1e-3
    np.testing.assert_allclose(res.modulus, g0 * (1 + 1j * OMEGA), rtol=1e-11)
    # and G0 is the quasistatic modulus: the Schur complement of the grounded K over the strain
    kb = system.bordered_stiffness().toarray()
    schur = kb[-1, -1] - kb[-1, :-1] @ np.linalg.solve(kb[:-1, :-1], kb[:-1, -1])
    assert g0 == pytest.approx(schur / system.volume, rel=1e-10)


def test_relative_displacement_operators_in_3d(spheres):
    g = spheres
    beta = 0.5
    system = linear_system(g, beta=beta)
    rng = np.random.default_rng(5)
    q = rng.normal(size=system.n_interior + 1)
    full = system.to_full(q)
    assert np.all(full[:3] == 0)  # the grounded sphere
    par, perp, slide = relative_displacement_operators(system)
    m = g.n_contacts
    assert par.shape == (m, q.size) and perp.shape == slide.shape == (2 * m, q.size)
    u, w, gamma = _unpack(g, full)
    nrm = g.rij / g.distance[:, None]
    du = u[g.j] - u[g.i] + gamma * (g.rij @ E3.T)
    np.testing.assert_allclose(par @ q, np.sum(du * nrm, axis=1), rtol=1e-12, atol=1e-13)
    # the two tangential rows of a contact: the tangent-plane part of Delta u and of the slip
    proj = np.eye(3) - nrm[:, :, None] * nrm[:, None, :]
    du_perp = np.einsum("cab,cb->ca", proj, du)
    slip = du - np.cross(g.radius[g.i, None] * w[g.i] + g.radius[g.j, None] * w[g.j], nrm)
    for op, ref in ((perp, du_perp), (slide, np.einsum("cab,cb->ca", proj, slip))):
        pair = (op @ q).reshape(2, m)
        np.testing.assert_allclose(np.sum(pair**2, axis=0), np.sum(ref**2, axis=1), rtol=1e-10, atol=1e-13)
    # the damping is their quadratic form: 2 R = b_par |par|^2 + b_perp |slide|^2
    assert q @ (system.bordered_damping() @ q) == pytest.approx(
        np.sum((par @ q) ** 2) + beta * np.sum((slide @ q) ** 2), rel=1e-12)


# ----------------------------------------------------------------------------- the FCC crystal


@pytest.fixture(scope="module", params=[2.0, 2.5], ids=["harmonic", "hertz"])
def crystal(request):
    return fcc(request.param)


def test_fcc_is_the_crystal_of_the_derivation(crystal):
    g = crystal
    assert g.n_particles == 4 * FCC_CELLS**3 and g.n_contacts == 6 * g.n_particles
    np.testing.assert_allclose(g.distance, FCC_A / np.sqrt(2), rtol=1e-12)
    assert np.all(np.bincount(np.r_[g.i, g.j]) == 12)


def _gstar_bordered(system, omega):
    """G* = (c - a^T A^-1 a) / Omega from the bordered K and B by a dense solve (eqn:osc_eom)."""
    kb, bb = system.bordered_stiffness().toarray(), system.bordered_damping().toarray()
    out = []
    for w in omega:
        a = kb + 1j * w * bb
        out.append((a[-1, -1] - a[-1, :-1] @ np.linalg.solve(a[:-1, :-1], a[:-1, -1])) / system.volume)
    return np.array(out)


@pytest.mark.parametrize("beta", [0.0, 1.0, 0.3])
@pytest.mark.parametrize("prestress", [False, True])
def test_g_star_of_the_fcc_crystal_is_g0_plus_i_omega_eta0(crystal, beta, prestress):
    from pipeline.response import high_frequency_limits, quasistatic_limits

    g = crystal
    system = linear_system(g, beta=beta, prestress=prestress)
    g0, eta0 = fcc_hand_values(g.contact_exponent, beta, prestress)
    np.testing.assert_allclose(_gstar_bordered(system, OMEGA), g0 + 1j * OMEGA * eta0, rtol=1e-12)
    # the affine field is exact: no force or torque on any interior DOF
    assert np.abs(system.stiffness_strain).max() < 1e-12 and np.abs(system.damping_strain).max() < 1e-12
    assert quasistatic_limits(system) == pytest.approx((g0, eta0), rel=1e-12)
    assert high_frequency_limits(system) == pytest.approx((g0, eta0), rel=1e-12)
    res = complex_shear_modulus(system, OMEGA, method="spectral", on_failure="raise")
    np.testing.assert_allclose(res.modulus, g0 + 1j * OMEGA * eta0, rtol=1e-12)
    if beta > 0:  # the rotational block is positive definite (no undamped spins in the crystal)
        ev = np.linalg.eigvalsh(system.damping[system.rotation_slice, system.rotation_slice].toarray())
        assert ev.min() > 1e-2 * ev.max()


@pytest.mark.parametrize("method", ["direct", "krylov", "amg"])
def test_the_iterative_and_direct_methods_on_the_exactly_affine_fcc_crystal(method):
    """In d = 3 the FCC crystal's strain column is exactly zero (the sums of the +r and -r contacts cancel)."""
    system = linear_system(fcc(), beta=1.0)
    assert not np.any(system.stiffness_strain) and not np.any(system.damping_strain)
    g0, eta0 = fcc_hand_values(2.0, 1.0, False)
    with np.errstate(invalid="ignore"):
        res = complex_shear_modulus(system, OMEGA, method=method, on_failure="raise")
    np.testing.assert_allclose(res.modulus, g0 + 1j * OMEGA * eta0, rtol=1e-12)
    assert np.all(np.isfinite(res.residual)) and np.all(res.residual < 1e-10)


# ----------------------------------------------------------------------------- a jammed sphere packing


@pytest.fixture(scope="module", params=[2.0, 2.5], ids=["harmonic", "hertz"])
def jammed(request, packing_factory):
    return packing_factory(64, 1e-2, seed=1, dim=3, contact_exponent=request.param)


def test_jammed_sphere_packing_has_positive_definite_rotational_damping(jammed):
    """B_phi,phi > 0: no rotation of a jammed sphere packing is undamped (module docstring of matrices).

    Its null vectors would need rho_i theta_i + rho_j theta_j parallel to n_ij at all
    2 M = z N' > 3 N' tangential conditions; the smallest eigenvalue is far from round-off.
    """
    system = linear_system(jammed, beta=1.0)
    assert system.dim.d == 3 and system.delta_z > 0
    counts = np.bincount(np.r_[system.geometry.i, system.geometry.j])
    assert counts.min() >= 4  # rattlers (fewer than d + 1 contacts) are removed
    ev = np.linalg.eigvalsh(system.damping[system.rotation_slice, system.rotation_slice].toarray())
    assert ev.min() > 1e-2 * ev.max()
    system.factorization("B_phi_phi")  # and the condensation's factorisation succeeds


@pytest.mark.parametrize("beta,prestress", [(1.0, False), (0.1, True), (0.0, False)])
def test_direct_and_krylov_agree_on_a_jammed_sphere_packing(jammed, beta, prestress):
    system = linear_system(jammed, beta=beta, prestress=prestress)
    omega = np.geomspace(1e-4, 1e2, 9)
    direct = complex_shear_modulus(system, omega, method="direct", on_failure="raise")
    krylov = complex_shear_modulus(system, omega, method="krylov", on_failure="raise")
    assert not krylov.fallback.any() and np.all(krylov.method == "krylov")  # krylov's own values, not direct's
    assert np.all(direct.residual < 1e-10)
    assert np.max(np.abs(krylov.modulus / direct.modulus - 1)) < 1e-8
    # G' rises from G0 > 0 and G'' / omega falls from eta0: the viscoelastic response of a damped packing
    assert np.all(direct.modulus.real > 0) and np.all(np.diff(direct.modulus.real) >= -1e-12)
    assert np.all(np.diff(direct.modulus.imag / omega) <= 1e-12 * direct.modulus.imag[0] / omega[0])


def test_undamped_rotations_of_a_simple_cubic_crystal_are_refused():
    """A simple-cubic crystal has 3 n rotational null vectors of B (n^3 spheres): refused, not condensed.

    At every contact along x, rho (theta_i + theta_j) must be parallel to x: spins about x of
    opposite sign on neighbours along y and z, any amplitude per plane x = const. The LU of such a
    B_phi,phi succeeds with pivots at round-off; the condition check of the factorisation catches it.
    """
    n = 4
    pos = np.array([(x, y, z) for x in range(n) for y in range(n) for z in range(n)], dtype=float)
    g = sphere_geometry(pos, np.full(n**3, 0.52), float(n))
    assert g.n_contacts == 3 * n**3
    system = linear_system(g, beta=1.0)
    ev = np.linalg.eigvalsh(system.damping[system.rotation_slice, system.rotation_slice].toarray())
    assert np.sum(ev < 1e-12 * ev.max()) == 3 * n
    with pytest.raises(SolverError, match="rotations are not damped"):
        system.condensed_damping()
    # while the FCC crystal's passes the same check
    linear_system(fcc(), beta=1.0).factorization("B_phi_phi")


@pytest.mark.parametrize("prestress", [False, True])
def test_the_sparse_products_equal_the_triplets(spheres, prestress):
    """K and B of d = 3 by contact_maps' one sparse product equal the per-contact triplets of the numpy path."""
    import scipy.sparse as sp

    from pipeline.matrices import damping_triplets_numpy, stiffness_triplets_numpy
    from pipeline.packing import contact_stiffness

    g = spheres
    n = g.n_particles
    size = 6 * n + 1
    kc = contact_stiffness(g.overlap, g.contact_exponent)
    for built, triplets in (
            (stiffness_matrix(g, prestress=prestress),
             stiffness_triplets_numpy(g.i, g.j, g.rij, g.distance, g.force, kc, prestress, n)),
            (damping_matrix(g, beta=0.4),
             damping_triplets_numpy(g.i, g.j, g.rij, g.distance, g.radius, 1.0, 0.4, n))):
        rows, cols, vals = triplets
        ref = sp.coo_matrix((vals, (rows, cols)), shape=(size, size)).tocsr()
        assert abs(built - ref).max() < 1e-14 * abs(ref).max()


@pytest.mark.parametrize("beta", [0.0, 0.3])
def test_the_rotation_condensation_in_3d_has_the_nonzero_eigenrates(beta):
    """Three rotations per sphere eliminated through B_phi,phi: (K_kk, S) has the nonzero rates of (K, B).

    And S = B_kk - B_k,phi B_phi,phi^-1 B_phi,k three ways (dense, matrix-free, quadratic form
    ``min_phi Q^T B Q``) against a dense Schur complement.
    """
    from pipeline.matrices import condensed_damping_operator

    g = random_spheres(seed=6)
    system = linear_system(g, beta=beta)
    kc = system.condensed_stiffness().toarray()
    s = system.condensed_damping()
    assert s.shape == (3 * g.n_particles - 2,) * 2
    rates = np.sort(scipy.linalg.eigh(kc, s, eigvals_only=True))
    kb, bb = system.bordered_stiffness().toarray(), system.bordered_damping().toarray()
    full = np.sort(scipy.linalg.eigh(kb, bb, eigvals_only=True))  # B > 0 over the bordered DOFs
    nonzero = full[np.abs(full) > 1e-9 * full.max()]
    assert nonzero.size == rates.size and np.all(rates > 0)
    np.testing.assert_allclose(nonzero, rates, rtol=1e-8)
    keep, rot = system.condensed_index, np.arange(system.n_displacement, system.n_interior)
    ref = bb[np.ix_(keep, keep)]
    if beta > 0:
        ref = ref - bb[np.ix_(keep, rot)] @ np.linalg.solve(bb[np.ix_(rot, rot)], bb[np.ix_(rot, keep)])
    np.testing.assert_allclose(s, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    x = np.random.default_rng(7).normal(size=s.shape[0])
    np.testing.assert_allclose(condensed_damping_operator(system) @ x, ref @ x, rtol=1e-10)
    assert system.rotation_condensation().quadratic_form(x) == pytest.approx(x @ ref @ x, rel=1e-10)
    # the restored rotations balance the torques: the rotational rows of B (v_k, phi) vanish
    if beta > 0:
        q = system.rotation_condensation().restore(x)
        assert np.abs((bb @ q)[rot]).max() < 1e-12 * np.abs(bb).max() * np.abs(x).max()


@pytest.mark.parametrize("alpha", [2.0, 2.5])
def test_a_planar_layer_of_spheres_has_the_disks_matrices(alpha):
    """Spheres with their centres in the plane z = 0 carry the 2D K and B on (u_x, u_y, theta_z, gamma).

    In the plane ``E = diag(1/2, -1/2, 0)`` is the 2D strain; the tangent-plane projector restricted to
    x-y is ``t t^T`` with the disks' tangent ``t = z x n``, and ``theta_z`` enters the sliding along t
    through ``-rho (n x t)_z = -rho``: the 3D assembly (frame, rotation axes, layout) meets the 2D one,
    which is built by other code (the Numba kernels' arithmetic), to round-off.
    """
    import dataclasses

    from pipeline.gallery import jittered_network

    g2 = jittered_network(6, 0, force_scale=1.0)
    g2 = dataclasses.replace(g2, contact_exponent=alpha, force=np.asarray(contact_force(g2.overlap, alpha)))
    g3 = dataclasses.replace(g2, rij=np.column_stack([g2.rij, np.zeros(g2.n_contacts)]))
    assert g3.dim == 3
    n = g2.n_particles
    pick = np.r_[np.column_stack([3 * np.arange(n), 3 * np.arange(n) + 1]).ravel(),
                 3 * n + 3 * np.arange(n) + 2, 6 * n]
    rest = np.setdiff1d(np.arange(6 * n + 1), pick)
    pairs = [(stiffness_matrix(g2, prestress=p), stiffness_matrix(g3, prestress=p)) for p in (False, True)]
    pairs.append((damping_matrix(g2, beta=0.7), damping_matrix(g3, beta=0.7)))
    for m2, m3 in pairs:
        m2, m3 = m2.toarray(), m3.toarray()
        np.testing.assert_allclose(m3[np.ix_(pick, pick)], m2, rtol=0, atol=1e-14 * np.abs(m2).max())
        # and the out-of-plane motion is decoupled from the in-plane one
        assert np.abs(m3[np.ix_(rest, pick)]).max() < 1e-14 * np.abs(m2).max()
