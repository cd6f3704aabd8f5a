"""Tests of pipeline.dimension: the counts, strain and contact frame of d = 2 and d = 3, and the modules that ask it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.dimension import DIM, SUPPORTED_DIMENSIONS, Dimension, dimension, dimension_of
from pipeline.errors import InputError
from pipeline.matrices import full_dof_count, linear_system, stiffness_matrix
from pipeline.packing import contact_geometry, contact_state, describe_packing, remove_rattlers, z_isostatic


def test_disk_counts():
    dim = dimension()
    assert (DIM, SUPPORTED_DIMENSIONS) == (2, (2, 3))
    assert dim == dimension(2) == Dimension(2)
    assert (dim.translations, dim.rotations, dim.z_c, dim.rattler_threshold) == (2, 1, 4, 3)
    assert [dim.full_dof_count(n) for n in (1, 10)] == [4, 31]
    assert dim.strain_index(10) == 30 and dim.rotation_offset(10) == 20 and dim.grounded_displacements(10) == 18
    assert dim.displacement_index(np.array([0, 3]), 1).tolist() == [1, 7]
    assert dim.isostatic_contacts(10) == 19 and dim.rigid_contacts(10) == 18


@pytest.mark.parametrize("d", [4, 1, 0, 2.0, True, "2"])
def test_unbuilt_dimension_refused(d):
    with pytest.raises(InputError, match="is not built"):
        Dimension(d)


def test_dimension_of_reads_dim():
    class Record:
        dim = 3

    class Bad:
        dim = 4

    assert dimension_of(None) == dimension()
    assert dimension_of(Record()) == dimension(3)
    with pytest.raises(InputError, match="d = 4"):
        dimension_of(Bad())


@pytest.mark.parametrize("n", [1, 2, 3, 100, 237, 1024])
def test_z_isostatic_is_gln(n):
    dim = dimension()
    # z_iso = 2d - 2(d-1)/N' (Goodrich, Liu & Nagel 2012), the same value as packing.z_isostatic
    assert dim.z_isostatic(n) == pytest.approx(2 * dim.d - 2 * (dim.d - 1) / n, rel=1e-15)
    assert dim.z_isostatic(n) == z_isostatic(n)
    assert math.isnan(dim.z_isostatic(0)) and math.isnan(z_isostatic(-1))


def test_pure_shear():
    dim = dimension()
    e = dim.strain_tensor
    assert np.array_equal(e, np.diag([0.5, -0.5])) and np.trace(e) == 0
    e[0, 0] = 9.0  # a copy: the next caller gets E again
    assert dim.strain_tensor[0, 0] == 0.5


def test_contact_frame_against_tensors():
    rng = np.random.default_rng(1)
    rij = rng.normal(size=(50, 2))
    dist = np.sqrt(np.sum(rij * rij, axis=1))
    dim = dimension()
    n, (t,), en, (et,) = dim.contact_frame(rij, dist)
    np.testing.assert_allclose(np.sum(n * n, axis=1), 1.0, rtol=1e-14)
    np.testing.assert_allclose(np.sum(n * t, axis=1), 0.0, atol=1e-15)
    np.testing.assert_allclose(n[:, 0] * t[:, 1] - n[:, 1] * t[:, 0], 1.0, rtol=1e-14)  # t = z x n
    e = dim.strain_tensor
    np.testing.assert_allclose(en, np.einsum("ma,ab,mb->m", n, e, rij), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(et, np.einsum("ma,ab,mb->m", t, e, rij), rtol=1e-13, atol=1e-15)


def test_box_volume_and_pressure():
    dim = dimension()
    for box in (1.0, 3.7, 31.25, 123.456789):
        assert dim.volume(box) == box ** 2 and dim.volume_by_products(box) == box * box
        assert dim.virial_pressure(5.0, box) == 5.0 / (2.0 * box * box)
    radius = np.array([0.5, 0.7, 0.7])
    assert dim.packing_fraction(radius, 4.0) == float(np.pi * np.sum(radius ** 2) / 4.0 ** 2)
    assert dim.side_of_volume(dim.volume(2.5)) == 2.5


def test_packing_and_matrices_ask_the_dimension(packing_factory):
    pk = packing_factory(64, 1e-2, seed=1)
    dim = dimension()
    desc = describe_packing(pk)
    n_prime = desc["N"] - desc["rattlers"]
    assert desc["z"] == dim.coordination(desc["contacts"], n_prime)
    assert desc["delta_z"] == desc["z"] - dim.z_c and desc["z_iso"] == dim.z_isostatic(n_prime)
    assert desc["contacts"] >= dim.isostatic_contacts(n_prime)
    st = contact_state(pk.position, pk.radius, pk.box_length)
    pairs = np.stack([st.i, st.j], axis=1)
    assert np.array_equal(remove_rattlers(pairs, pk.n_particles),
                          remove_rattlers(pairs, pk.n_particles, min_contacts=dim.rattler_threshold))
    assert np.array_equal(st.rattler, remove_rattlers(pairs, pk.n_particles))
    g = contact_geometry(pk)
    assert stiffness_matrix(g).shape == (dim.full_dof_count(g.n_particles),) * 2
    assert full_dof_count(g.n_particles) == dim.full_dof_count(g.n_particles)
    for beta in (0.0, 1.0):
        s = linear_system(g, beta=beta)
        assert s.dim == dim and s.n_displacement == dim.grounded_displacements(g.n_particles)
        assert s.n_rotation == (dim.rotations * g.n_particles if beta else 0)
        assert s.dof_index[-1] == dim.strain_index(g.n_particles) and s.volume == dim.volume(g.box_length)
        assert s.delta_z == desc["delta_z"]


def test_sphere_counts():
    dim = dimension(3)
    assert (dim.translations, dim.rotations, dim.z_c, dim.rattler_threshold) == (3, 3, 6, 4)
    assert dim.full_dof_count(10) == 61 and dim.strain_index(10) == 60 and dim.rotation_offset(10) == 30
    # d N' - d + 1 contacts at p > 0 (Goodrich, Liu & Nagel 2012): z_iso = 6 - 4 / N'
    assert dim.isostatic_contacts(10) == 28 and dim.z_isostatic(100) == pytest.approx(6 - 4 / 100, rel=1e-15)
    assert np.array_equal(dim.strain_tensor, np.diag([0.5, -0.5, 0.0]))
    # unit ball 4 pi / 3: one sphere of radius 1 in a box of side (4 pi / 3)^(1/3) fills it
    side = dim.side_of_volume(4 * math.pi / 3)
    assert dim.packing_fraction(np.array([1.0]), side) == pytest.approx(1.0, rel=1e-14)
    assert dim.side_of_volume(dim.volume(1.7)) == pytest.approx(1.7, rel=1e-15)


def test_sphere_contact_frame_against_tensors():
    rng = np.random.default_rng(3)
    rij = rng.normal(size=(200, 3))
    rij[:5] = [[0, 0, 1], [0, 0, -2], [1e-9, 0, 1], [1, 0, 0], [0, 1, 0.9]]  # along the axes and near the switch
    dist = np.linalg.norm(rij, axis=1)
    dim = dimension(3)
    n, (t1, t2), en, (e1, e2) = dim.contact_frame(rij, dist)
    e_r = rij @ dim.strain_tensor.T
    # an orthonormal right-handed frame (t1, t2, n), whichever axis t1 was built from
    for a, b, want in ((n, n, 1), (t1, t1, 1), (t2, t2, 1), (n, t1, 0), (n, t2, 0), (t1, t2, 0)):
        assert np.allclose(np.einsum("ij,ij->i", a, b), want, atol=1e-14)
    assert np.allclose(np.cross(t1, t2), n, atol=1e-14)
    # the projector on the tangent plane is the frame's sum t1 t1^T + t2 t2^T = 1 - n n^T
    proj = np.einsum("ij,ik->ijk", t1, t1) + np.einsum("ij,ik->ijk", t2, t2)
    assert np.allclose(proj, np.eye(3) - np.einsum("ij,ik->ijk", n, n), atol=1e-14)
    assert np.allclose(en, np.einsum("ij,ij->i", n, e_r), atol=1e-14)
    assert np.allclose(e1, np.einsum("ij,ij->i", t1, e_r)) and np.allclose(e2, np.einsum("ij,ij->i", t2, e_r))
    # sliding of eqn:R: t_k . (theta x n) = theta . (n x t_k), for any rotation vector theta
    theta = rng.normal(size=(200, 3))
    for t, axis in zip((t1, t2), dim.rotation_axes(n, (t1, t2))):
        assert np.allclose(np.einsum("ij,ij->i", t, np.cross(theta, n)), np.einsum("ij,ij->i", theta, axis))
        assert np.allclose(np.einsum("ij,ij->i", axis, n), 0, atol=1e-14)  # the spin about n is not damped


def test_disk_rotation_axes_are_the_paper_sign():
    # eqn:R in d = 2: Delta u_perp - rho_i theta_i - rho_j theta_j, i.e. t . (theta z x n) = theta
    dim = dimension()
    n, t, _, _ = dim.contact_frame(np.array([[0.3, -1.2]]), np.array([np.hypot(0.3, 1.2)]))
    (axis,) = dim.rotation_axes(n, t)
    z_cross_n = np.array([[-n[0, 1], n[0, 0]]])
    assert axis.shape == (1, 1) and axis[0, 0] == 1.0 and np.allclose(z_cross_n, t[0])
