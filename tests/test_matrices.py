"""Tests of pipeline.matrices: K and B against the energy and dissipation they derive from, condensations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg

from pipeline.errors import InputError, UnjammedError
from pipeline.gallery import jittered_network
from pipeline.matrices import (
    LinearSystem,
    RotationCondensation,
    check_system,
    condensed_damping_operator,
    damping_matrix,
    linear_system,
    relative_displacement_operators,
    stiffness_matrix,
)

E = np.diag([0.5, -0.5])


def overlapping_disks(rows=6, seed=0):
    """A disordered, not force-balanced contact network (forces = overlaps).

    K is the Hessian of the contact energy at any configuration, so a generic
    state tests the algebra more severely than a force-balanced packing.
    """
    return jittered_network(rows, seed, force_scale=1.0)


def _unpack(g, q):
    n = g.n_particles
    u = q[: 2 * n].reshape(n, 2)
    theta = q[2 * n: 3 * n]
    gamma = q[3 * n]
    return u, theta, gamma


def exact_gradient(g, q):
    """Gradient of the exact harmonic contact energy of the affinely sheared, displaced packing.

    Box deformed by (I + gamma E), positions mapped affinely and displaced by
    u; contact list frozen; U = 1/2 sum (rho_i + rho_j - |d_ij|)^2.
    """
    u, theta, gamma = _unpack(g, q)
    d = g.rij @ (np.eye(2) + gamma * E).T + u[g.j] - u[g.i]
    r = np.linalg.norm(d, axis=1)
    ov = g.radius[g.i] + g.radius[g.j] - r
    dd = -(ov / r)[:, None] * d  # dU/dd per contact
    grad = np.zeros_like(q)
    gu = np.zeros_like(u)
    np.add.at(gu, g.j, dd)
    np.add.at(gu, g.i, -dd)
    grad[: 2 * g.n_particles] = gu.ravel()
    grad[3 * g.n_particles] = np.sum(dd * (g.rij @ E.T))
    return grad


def exact_energy(g, q):
    u, theta, gamma = _unpack(g, q)
    d = g.rij @ (np.eye(2) + gamma * E).T + u[g.j] - u[g.i]
    r = np.linalg.norm(d, axis=1)
    return 0.5 * np.sum((g.radius[g.i] + g.radius[g.j] - r) ** 2)


def dissipation(g, qdot, beta):
    """Rayleigh function eqn:R from contact-point velocities (disks rotating counter-clockwise)."""
    u, theta, gamma = _unpack(g, qdot)
    n = g.rij / g.distance[:, None]
    t = np.stack([-n[:, 1], n[:, 0]], axis=1)
    # contact point of i at r_i + rho_i n, of j at r_j - rho_j n; omega x (rho e) = rho*omega*(z x e)
    vi = u[g.i] + (g.radius[g.i] * theta[g.i])[:, None] * t
    vj = u[g.j] - (g.radius[g.j] * theta[g.j])[:, None] * t
    affine = gamma * (g.rij @ E.T)
    rel_centre = u[g.j] - u[g.i] + affine
    slip = vj - vi + affine
    par = np.sum(rel_centre * n, axis=1)
    perp_slip = np.sum(slip * t, axis=1)
    return 0.5 * np.sum(par**2 + beta * perp_slip**2)


@pytest.fixture(scope="module")
def geometry():
    return overlapping_disks()


def test_stiffness_is_finite_difference_hessian_with_prestress(geometry):
    g = geometry
    k = stiffness_matrix(g, prestress=True).toarray()
    size = 3 * g.n_particles + 1
    q0 = np.zeros(size)
    h = 1e-6
    fd = np.empty((size, size))
    for c in range(size):
        e = np.zeros(size)
        e[c] = h
        fd[:, c] = (exact_gradient(g, q0 + e) - exact_gradient(g, q0 - e)) / (2 * h)
    scale = np.abs(k).max()
    assert np.abs(k - fd).max() < 1e-7 * scale
    # the gradient itself against the energy, along a random direction (second derivative too)
    rng = np.random.default_rng(1)
    v = rng.normal(size=size)
    s = 1e-4
    e = [exact_energy(g, q0 + m * s * v) for m in (-2, -1, 0, 1, 2)]
    d2 = (-e[0] + 16 * e[1] - 30 * e[2] + 16 * e[3] - e[4]) / (12 * s**2)
    assert abs(d2 - v @ k @ v) < 1e-5 * abs(v @ k @ v)
    # without pre-stress the difference is exactly the pre-stress term, which is not small
    k0 = stiffness_matrix(g, prestress=False).toarray()
    assert np.abs(k - k0).max() > 1e-3 * scale


@pytest.mark.parametrize("beta", [0.0, 0.1, 1.0])
def test_damping_reproduces_dissipation(geometry, beta):
    g = geometry
    b = damping_matrix(g, beta=beta)
    rng = np.random.default_rng(2)
    for _ in range(3):
        qdot = rng.normal(size=b.shape[0])
        assert 0.5 * qdot @ (b @ qdot) == pytest.approx(dissipation(g, qdot, beta), rel=1e-12)


def test_symmetry_and_null_modes(geometry):
    g = geometry
    n = g.n_particles
    k = stiffness_matrix(g, prestress=True)
    b = damping_matrix(g, beta=0.5)
    for m in (k, b):
        assert abs(m - m.T).max() < 1e-14 * abs(m).max()
    for axis in (0, 1):
        trans = np.zeros(3 * n + 1)
        trans[axis: 2 * n: 2] = 1.0
        assert np.abs(k @ trans).max() < 1e-12
        assert np.abs(b @ trans).max() < 1e-12
    rot = np.zeros(3 * n + 1)
    rot[2 * n: 3 * n] = np.random.default_rng(3).normal(size=n)
    assert np.abs(k @ rot).max() == 0.0
    assert np.abs(b @ rot).max() > 0.1
    # counter-rotating "gears" do not slip: rho_i thetadot_i = -rho_j thetadot_j on one contact
    c = 0
    gear = np.zeros(3 * n + 1)
    gear[2 * n + g.i[c]] = 1.0 / g.radius[g.i[c]]
    gear[2 * n + g.j[c]] = -1.0 / g.radius[g.j[c]]
    one = dataclasses.replace(g, i=g.i[:1], j=g.j[:1], rij=g.rij[:1], distance=g.distance[:1])
    assert abs(gear @ (damping_matrix(one, beta=1.0) @ gear)) < 1e-14
    gear[2 * n + g.j[c]] *= -1.0  # co-rotating disks slip by 2 at the contact: 2R = b_perp * 4
    assert gear @ (damping_matrix(one, beta=1.0) @ gear) == pytest.approx(4.0, rel=1e-12)
    # B is positive semidefinite; K without pre-stress too
    assert np.linalg.eigvalsh(b.toarray()).min() > -1e-10
    assert np.linalg.eigvalsh(stiffness_matrix(g).toarray()).min() > -1e-10


def _gstar_full(g, omega, beta, prestress):
    """G* from the unreduced (3N'+1) system by minimum-norm least squares (singular interior block)."""
    n = g.n_particles
    a = (stiffness_matrix(g, prestress=prestress) + 1j * omega * damping_matrix(g, beta=beta)).toarray()
    inner, col, corner = a[:-1, :-1], a[:-1, -1], a[-1, -1]
    if beta == 0:  # rotations are exactly decoupled and undetermined
        keep = np.arange(2 * n)
        inner, col = inner[np.ix_(keep, keep)], col[keep]
    x = scipy.linalg.lstsq(inner, -col)[0]
    return (corner + col @ x) / g.box_length**2


def _gstar_reduced(system, omega):
    kb = system.bordered_stiffness().toarray() + 1j * omega * system.bordered_damping().toarray()
    x = np.linalg.solve(kb[:-1, :-1], -kb[:-1, -1])
    return (kb[-1, -1] + kb[-1, :-1] @ x) / system.volume


@pytest.mark.parametrize("beta,prestress", [(0.0, False), (0.0, True), (1.0, False), (0.1, True)])
def test_reduced_system_is_exact(geometry, beta, prestress):
    g = geometry
    system = linear_system(g, beta=beta, prestress=prestress)
    n = g.n_particles
    assert system.n_displacement == 2 * n - 2
    assert system.n_rotation == (n if beta > 0 else 0)
    # bordered matrices are P^T K P
    p = np.zeros((3 * n + 1, system.n_interior + 1))
    p[system.dof_index, np.arange(system.n_interior + 1)] = system.dof_scale
    kf = stiffness_matrix(g, prestress=prestress).toarray()
    bf = damping_matrix(g, beta=beta).toarray()
    assert np.allclose(system.bordered_stiffness().toarray(), p.T @ kf @ p, rtol=0, atol=1e-13)
    assert np.allclose(system.bordered_damping().toarray(), p.T @ bf @ p, rtol=0, atol=1e-13)
    for omega in (1e-3, 0.3, 10.0):
        full = _gstar_full(g, omega, beta, prestress)
        red = _gstar_reduced(system, omega)
        assert abs(red - full) < 1e-9 * abs(full)
    # the rotational block is O(1) after the sqrt(beta) rho rescaling
    if beta > 0:
        diag = system.damping.diagonal()[system.rotation_slice]
        assert 0.5 < np.median(diag) < 20


@pytest.mark.parametrize("beta", [0.0, 0.3])
def test_condensed_pencil_has_the_nonzero_eigenrates(geometry, beta):
    g = geometry
    system = linear_system(g, beta=beta)
    kc = system.condensed_stiffness().toarray()
    s = system.condensed_damping()
    rates = np.sort(scipy.linalg.eigh(kc, s, eigvals_only=True))
    # full pencil over the bordered DOFs, rotations kept: K v = lambda B v with B positive definite
    kb = system.bordered_stiffness().toarray()
    bb = system.bordered_damping().toarray()
    full = np.sort(scipy.linalg.eigh(kb, bb, eigvals_only=True))
    nonzero = full[np.abs(full) > 1e-9 * full.max()]
    assert nonzero.size == rates.size
    assert np.allclose(nonzero, rates, rtol=1e-8, atol=0)
    assert np.all(rates > 0)
    if beta > 0:
        op = condensed_damping_operator(system)
        x = np.random.default_rng(4).normal(size=s.shape[0])
        assert np.allclose(op @ x, s @ x, rtol=1e-10, atol=1e-12)


def test_relative_displacements_and_to_full(geometry):
    g = geometry
    system = linear_system(g, beta=0.5)
    rng = np.random.default_rng(5)
    q = rng.normal(size=system.n_interior + 1) + 1j * rng.normal(size=system.n_interior + 1)
    full = system.to_full(q)
    n = g.n_particles
    assert np.all(full[:2] == 0)  # grounded particle
    par, perp, slide = system.relative_displacements(q, sliding=True)
    u, theta, gamma = full[: 2 * n].reshape(n, 2), full[2 * n: 3 * n], full[3 * n]
    nrm = g.rij / g.distance[:, None]
    t = np.stack([-nrm[:, 1], nrm[:, 0]], axis=1)
    du = u[g.j] - u[g.i] + gamma * (g.rij @ E.T)
    assert np.allclose(par, np.sum(du * nrm, axis=1))
    assert np.allclose(perp, np.sum(du * t, axis=1))
    assert np.allclose(slide, perp - g.radius[g.i] * theta[g.i] - g.radius[g.j] * theta[g.j])
    # quadratic forms agree: 2R = b_par |par|^2 + b_perp |slide|^2 for real vectors
    qr = q.real
    par, perp, slide = system.relative_displacements(qr, sliding=True)
    assert qr @ (system.bordered_damping() @ qr) == pytest.approx(
        np.sum(par**2) + 0.5 * np.sum(slide**2), rel=1e-12
    )


def test_bad_input(geometry):
    with pytest.raises(InputError, match="beta"):
        linear_system(geometry, beta=-1.0)
    with pytest.raises(InputError, match="beta"):
        damping_matrix(geometry, beta=float("nan"))
    with pytest.raises(InputError, match="ContactGeometry"):
        linear_system(object(), beta=1.0)
    sparse = dataclasses.replace(
        geometry, i=geometry.i[:10], j=geometry.j[:10], rij=geometry.rij[:10],
        distance=geometry.distance[:10], overlap=geometry.overlap[:10], force=geometry.force[:10],
    )
    with pytest.raises(UnjammedError, match="not rigid"):
        linear_system(sparse, beta=1.0)
    bad = dataclasses.replace(geometry, distance=np.zeros_like(geometry.distance))
    with pytest.raises(InputError, match="distances"):
        stiffness_matrix(bad)


def _schur_reference(system):
    """S = B_kk - B_k,phi B_phi,phi^-1 B_phi,k by dense Cholesky solves (independent of the sparse LU)."""
    bb = system.bordered_damping().toarray()
    keep = np.r_[np.arange(system.n_displacement), system.n_interior]
    if system.n_rotation == 0:
        return bb[np.ix_(keep, keep)]
    rot = np.arange(system.n_displacement, system.n_interior)
    b_kr = bb[np.ix_(keep, rot)]
    cho = scipy.linalg.cho_factor(bb[np.ix_(rot, rot)])
    return bb[np.ix_(keep, keep)] - b_kr @ scipy.linalg.cho_solve(cho, b_kr.T)


@pytest.mark.parametrize("beta", [0.0, 1.0])
def test_rotation_condensation_is_the_exact_schur_complement(geometry, beta):
    system = linear_system(geometry, beta=beta)
    ref = _schur_reference(system)
    condensation = RotationCondensation(system)
    s = condensation.dense()
    assert np.abs(s - ref).max() < 1e-12 * np.abs(ref).max()
    if beta > 0:
        assert np.array_equal(s, s.T)  # symmetrised after the rotational solve
    np.testing.assert_array_equal(system.condensed_damping(), s)
    op = condensed_damping_operator(system)
    assert np.abs(op.matmat(np.eye(ref.shape[0])) - ref).max() < 1e-12 * np.abs(ref).max()
    assert np.abs(condensation.operator().matmat(np.eye(ref.shape[0])) - ref).max() < 1e-12 * np.abs(ref).max()
    x = np.random.default_rng(6).normal(size=system.n_condensed)
    assert condensation.quadratic_form(x) == pytest.approx(x @ ref @ x, rel=1e-12)
    # restored rotations relax the torque balance: the rotational rows of B (x, phi) vanish
    q = condensation.restore(x)
    assert q.shape == (system.n_interior + 1,)
    np.testing.assert_array_equal(q[system.condensed_index], x)
    bq = system.bordered_damping() @ q
    assert np.abs(bq[system.rotation_slice]).max(initial=0.0) < 1e-12 * np.abs(bq).max()
    np.testing.assert_allclose(bq[system.condensed_index], ref @ x, rtol=1e-10, atol=1e-12 * np.abs(bq).max())
    # and minimise the dissipation over the rotations
    if beta > 0:
        other = q.copy()
        other[system.rotation_slice] += 1e-3 * np.random.default_rng(7).normal(size=system.n_rotation)
        assert other @ (system.bordered_damping() @ other) > q @ bq
    # blocks and complex vectors
    block = np.random.default_rng(8).normal(size=(system.n_condensed, 3))
    cb = condensation.restore(block + 1j * block[:, ::-1])
    np.testing.assert_array_equal(cb.real, condensation.restore(block))
    np.testing.assert_array_equal(cb.imag, condensation.restore(block[:, ::-1]))


def test_condensed_layout(geometry):
    system = linear_system(geometry, beta=0.5)
    assert system.n_condensed == 2 * geometry.n_particles - 1
    np.testing.assert_array_equal(system.condensed_index,
                                  np.r_[np.arange(system.n_displacement), system.strain_index])
    kc = system.condensed_stiffness().toarray()
    kb = system.bordered_stiffness().toarray()
    np.testing.assert_array_equal(kc, kb[np.ix_(system.condensed_index, system.condensed_index)])


def test_relative_displacement_operators(geometry):
    system = linear_system(geometry, beta=0.5)
    par, perp, slide = relative_displacement_operators(system)
    for op in (par, perp, slide):
        assert op.shape == (geometry.n_contacts, system.n_interior + 1)
    rng = np.random.default_rng(9)
    block = rng.normal(size=(system.n_interior + 1, 4))
    for c in range(4):
        p1, p2, p3 = system.relative_displacements(block[:, c], sliding=True)
        np.testing.assert_array_equal((par @ block)[:, c], p1)
        np.testing.assert_array_equal((slide @ block)[:, c], p3)
    # rotations enter the sliding only; at beta = 0 sliding and Delta u_perp coincide
    rot = np.zeros(system.n_interior + 1)
    rot[system.rotation_slice] = 1.0
    assert np.abs(par @ rot).max() == 0 and np.abs(perp @ rot).max() == 0 and np.abs(slide @ rot).max() > 0
    s0 = linear_system(geometry, beta=0.0)
    _, perp0, slide0 = relative_displacement_operators(s0)
    assert (perp0 != slide0).nnz == 0
    with pytest.raises(InputError, match="one vector"):
        system.relative_displacements(block)
    with pytest.raises(InputError, match="bordered vector"):
        system.relative_displacements(block[:-1, 0])


def test_check_system(geometry):
    system = linear_system(geometry, beta=1.0)
    assert check_system(system) is system
    assert isinstance(system, LinearSystem)
    with pytest.raises(InputError, match="LinearSystem"):
        check_system(geometry)


@pytest.mark.parametrize("prestress", [False, True])
@pytest.mark.parametrize("beta", [0.0, 0.7])
def test_numpy_assembly_equals_the_numba_kernels(packing_factory, monkeypatch, beta, prestress):
    """Up to NUMPY_ASSEMBLY_MAX_N particles K and B come from numpy: the kernels' triplets, bit for bit.

    Same triplets in the same order, hence the same CSR matrices; checked on a
    jammed packing with rattlers removed, against the kernels forced by a threshold of 0.
    """
    import pipeline.matrices as pm
    from kernels.assembly import damping_triplets, stiffness_triplets
    from pipeline.packing import contact_geometry

    g = contact_geometry(packing_factory(128, 1e-3, seed=2))
    n = int(g.radius.size)
    i, j = np.ascontiguousarray(g.i, np.int64), np.ascontiguousarray(g.j, np.int64)
    rij, dist = np.ascontiguousarray(g.rij, float).reshape(-1, 2), np.ascontiguousarray(g.distance, float)
    force, radius = np.ascontiguousarray(g.force, float), np.ascontiguousarray(g.radius, float)
    for a, b in ((stiffness_triplets(i, j, rij, dist, force, 1.0, prestress, n),
                  pm.stiffness_triplets_numpy(i, j, rij, dist, force, 1.0, prestress, n)),
                 (damping_triplets(i, j, rij, dist, radius, 1.0, beta, n),
                  pm.damping_triplets_numpy(i, j, rij, dist, radius, 1.0, beta, n))):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    assert n <= pm.NUMPY_ASSEMBLY_MAX_N
    by_numpy = pm.linear_system(g, beta=beta, prestress=prestress)
    monkeypatch.setattr(pm, "NUMPY_ASSEMBLY_MAX_N", 0)
    by_kernels = pm.linear_system(g, beta=beta, prestress=prestress)
    for name in ("stiffness", "damping"):
        assert (getattr(by_numpy, name) != getattr(by_kernels, name)).nnz == 0
    np.testing.assert_array_equal(by_numpy.stiffness_strain, by_kernels.stiffness_strain)
    np.testing.assert_array_equal(by_numpy.damping_strain, by_kernels.damping_strain)


def test_the_rotation_condensation_is_built_once_per_system(geometry, monkeypatch):
    """The modes, eta0 and the condensed damping of one system share one condensation (issue 21 item 4).

    Built twice, or once per caller, it would construct a second RotationCondensation: counted here.
    """
    import pipeline.matrices as matrices
    from pipeline.modes import relaxational_modes
    from pipeline.response import quasistatic_limits

    built = []
    real = matrices.RotationCondensation.__init__

    def counting(self, system):
        built.append(system)
        real(self, system)

    monkeypatch.setattr(matrices.RotationCondensation, "__init__", counting)
    system = linear_system(geometry, beta=1.0)
    assert system.rotation_condensation() is system.rotation_condensation()
    dense = system.condensed_damping()
    relaxational_modes(system, method="dense")
    quasistatic_limits(system)
    condensed_damping_operator(system).matmat(np.eye(system.n_condensed))
    assert built == [system]
    np.testing.assert_array_equal(dense, RotationCondensation(system).dense())  # the same numbers afresh
