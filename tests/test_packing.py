"""Tests of pipeline.packing: records, the geometry validator, contacts and rattlers (issue 2, 8)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from kernels import jamming as jm
from pipeline.errors import InputError, PackingFileError, UnjammedError
from pipeline.packing import (
    ContactState,
    Packing,
    contact_geometry,
    contact_state,
    describe_packing,
    remove_rattlers,
    validate_geometry,
    wrap_positions,
    z_isostatic,
)

CASES = [(64, 1e-2, 1), (128, 1e-3, 2), (256, 1e-4, 3), (128, 1e-6, 4)]


def _residual_bound(packing):
    """Requested tolerance, clamped to the recorded round-off floor."""
    return max(packing.meta["tolerance"], packing.meta["residual_floor"])


def _brute_contacts(x, radius, box):
    n = len(radius)
    pairs = []
    for i in range(n):
        d = x[i + 1:] - x[i]
        d -= box * np.round(d / box)
        dist = np.sqrt((d ** 2).sum(1))
        for k in np.flatnonzero(dist < radius[i] + radius[i + 1:]):
            pairs.append((i, i + 1 + k))
    return set(pairs)


# --------------------------------------------------------------------------- kernels
@pytest.mark.parametrize("n, phi", [(12, 0.8), (300, 0.9), (300, 0.3)])
def test_contacts_match_brute_force(n, phi):
    """Cell list (and its all-pairs fallback for small boxes) finds every overlap."""
    rng = np.random.default_rng(5)
    radius = rng.uniform(0.4, 0.7, n)
    box = math.sqrt(np.pi * np.sum(radius ** 2) / phi)
    x = rng.random((n, 2)) * box
    ci, cj, rij, dist = jm.contacts(x, radius, box)
    assert set(zip(ci.tolist(), cj.tolist())) == _brute_contacts(x, radius, box)
    assert np.all(ci < cj)
    np.testing.assert_allclose(np.hypot(rij[:, 0], rij[:, 1]), dist, rtol=1e-14)
    d = x[cj] - x[ci]
    d -= box * np.round(d / box)
    np.testing.assert_allclose(rij, d, atol=1e-12)


def test_verlet_list_contains_all_pairs_within_skin():
    rng = np.random.default_rng(6)
    n = 400
    radius = np.where(rng.random(n) < 0.5, 0.5, 0.7)
    box = math.sqrt(np.pi * np.sum(radius ** 2) / 0.8)
    x = rng.random((n, 2)) * box
    pi, pj = jm.neighbour_pairs(x, radius, box, 1.0, 0.3)
    grown = radius + 0.15  # rho_i + rho_j + 0.3
    assert set(zip(pi.tolist(), pj.tolist())) == _brute_contacts(x, grown, box)


def test_remove_rattlers_is_iterative():
    """Removing a rattler can make its neighbour a rattler: K4 + a dangling chain."""
    k4 = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    chain = [(4, 0), (4, 1), (4, 5)]  # 4 has 3 contacts, but 5 has 1
    rattler = remove_rattlers(np.array(k4 + chain), 7)
    assert rattler.tolist() == [False] * 4 + [True] * 3  # 6 has no contact at all
    assert not remove_rattlers(np.array(k4), 4).any()
    with pytest.raises(InputError):
        remove_rattlers(np.array([(0, 9)]), 4)


def test_z_isostatic_goodrich():
    assert z_isostatic(100) == pytest.approx(4 - 2 / 100)
    assert z_isostatic(1) == pytest.approx(2.0)  # d N - d + 1 = 1 contact, z = 2


# --------------------------------------------------------------------------- made packings
@pytest.mark.parametrize("n, p, seed", CASES)
def test_describe_agrees_with_recorded_fields(packing_factory, n, p, seed):
    pk = packing_factory(n, p, seed)
    info = describe_packing(pk)
    assert list(info) == ["N", "rattlers", "phi", "pressure", "z", "delta_z", "z_iso",
                          "contacts", "residual"]
    assert info["N"] == n
    assert info["rattlers"] == int(pk.rattler.sum()) == pk.meta["n_rattlers"]
    assert info["contacts"] == len(pk.contacts) == pk.meta["n_contacts"]
    assert info["phi"] == pytest.approx(pk.phi, rel=1e-14)
    assert info["pressure"] == pytest.approx(pk.pressure, rel=1e-12)
    assert info["z"] == pytest.approx(pk.meta["z"])
    assert info["delta_z"] == pytest.approx(info["z"] - 4)
    assert info["z_iso"] == pytest.approx(4 - 2 / (n - info["rattlers"]))
    # the rattler mask and contact list recomputed by the contact kernel
    ci, cj, _, _ = jm.contacts(pk.position, pk.radius, pk.box_length)
    assert np.array_equal(remove_rattlers(np.stack([ci, cj], 1), n), pk.rattler)
    recorded = set(map(tuple, pk.contacts.tolist()))
    assert recorded == {(a, b) for a, b in zip(ci.tolist(), cj.tolist())
                        if not (pk.rattler[a] or pk.rattler[b])}
    # a packing made elsewhere: only positions, radii and box length
    bare = Packing(position=pk.position.copy(), radius=pk.radius.copy(),
                   box_length=pk.box_length)
    assert describe_packing(bare) == info


def test_contact_geometry_consistency(packing_factory):
    pk = packing_factory(256, 1e-4, 3)
    g = contact_geometry(pk)
    n1 = int((~pk.rattler).sum())
    assert g.n_particles == n1 and g.n_contacts == len(pk.contacts)
    assert np.array_equal(g.particle, np.flatnonzero(~pk.rattler))
    assert np.all(g.i < g.j) and g.i.min() >= 0 and g.j.max() < n1
    assert np.all(g.overlap > 0)
    np.testing.assert_allclose(g.force, g.overlap)
    np.testing.assert_allclose(g.distance, np.hypot(g.rij[:, 0], g.rij[:, 1]), rtol=1e-14)
    np.testing.assert_allclose(g.overlap, g.radius[g.i] + g.radius[g.j] - g.distance)
    # r_ij = r_j - r_i (minimum image)
    d = pk.position[g.particle[g.j]] - pk.position[g.particle[g.i]]
    d -= pk.box_length * np.round(d / pk.box_length)
    np.testing.assert_allclose(g.rij, d, atol=1e-12)
    # virial pressure p = sum_c f_c r_c / (2 L^2) = trace of the stress / 2
    stress = np.einsum("c,ca,cb->ab", g.force / g.distance, g.rij, g.rij) / g.box_length ** 2
    assert np.trace(stress) / 2 == pytest.approx(pk.pressure, rel=1e-10)
    # force balance of the non-rattler network alone (rattlers carry no force)
    n_hat = g.rij / g.distance[:, None]
    net = np.zeros((n1, 2))
    np.add.at(net, g.i, -g.force[:, None] * n_hat)
    np.add.at(net, g.j, g.force[:, None] * n_hat)
    assert np.abs(net).max() / g.force.mean() < _residual_bound(pk)


def test_contact_geometry_of_unjammed_packing_raises():
    rng = np.random.default_rng(0)
    n = 50
    radius = np.full(n, 0.5)
    box = math.sqrt(np.pi * np.sum(radius ** 2) / 0.05)
    gas = Packing(position=rng.random((n, 2)) * box, radius=radius, box_length=box)
    with pytest.raises(UnjammedError, match="unjammed"):
        contact_geometry(gas)
    info = describe_packing(gas)
    assert info["rattlers"] == n and info["contacts"] == 0 and info["residual"] == math.inf


# --------------------------------------------------------------------------- validation
def test_describe_rejects_bad_geometry():
    with pytest.raises(InputError):
        describe_packing(Packing(position=np.zeros((4, 3)), radius=np.ones(4), box_length=10.0))
    with pytest.raises(InputError):
        describe_packing(Packing(position=np.zeros((4, 2)), radius=-np.ones(4), box_length=10.0))
    with pytest.raises(InputError):
        describe_packing(Packing(position=np.zeros((4, 2)), radius=np.ones(4), box_length=3.0))


MEMORY_CASES = [
    (np.zeros((4, 3)), np.ones(4), 10.0,
     "positions must have shape (N, 2) matching N radii, got (4, 3) and (4,)"),
    (np.zeros((4, 2)), np.ones(3), 10.0,
     "positions must have shape (N, 2) matching N radii, got (4, 2) and (3,)"),
    (np.zeros((4, 2)), np.ones(4), math.nan, "box_length must be finite and > 0, got nan"),
    (np.zeros((4, 2)), np.ones(4), -2.0, "box_length must be finite and > 0, got -2.0"),
    (np.array([[0.0, 0.0], [1.0, math.inf]]), np.ones(2), 10.0, "positions and radii must be finite"),
    (np.zeros((2, 2)), np.array([0.5, math.nan]), 10.0, "positions and radii must be finite"),
    (np.zeros((2, 2)), np.array([0.5, 0.0]), 10.0, "radii must be > 0"),
    (np.zeros((2, 2)), np.ones(2), 3.0,
     "box_length 3 is too small for the minimum image convention (need L/2 > largest diameter 2)"),
]


@pytest.mark.parametrize("position, radius, box, message", MEMORY_CASES)
def test_validate_geometry_of_arrays_raises_input_error(position, radius, box, message):
    with pytest.raises(InputError) as info:
        validate_geometry(position, radius, box)
    assert str(info.value) == message
    assert not isinstance(info.value, PackingFileError)


FILE_CASES = [
    (np.zeros((2, 2)), np.ones(2), "x", "f.nc: box_length is not a number: 'x'"),
    (np.zeros((2, 2)), np.ones(2), math.inf, "f.nc: box_length is not finite: inf"),
    (np.zeros((2, 2)), np.ones(2), 0.0, "f.nc: box_length must be positive, got 0.0"),
    (np.zeros((2, 3)), np.ones(2), 10.0, "f.nc: position must have shape (N, 2), got (2, 3)"),
    (np.zeros((2, 2)), np.ones((2, 1)), 10.0, "f.nc: radius must have shape (N,), got (2, 1)"),
    (np.zeros((3, 2)), np.ones(2), 10.0,
     "f.nc: mismatched array shapes: 3 positions but 2 radii"),
    (np.zeros((1, 2)), np.ones(1), 10.0, "f.nc: fewer than 2 particles (found 1)"),
    (np.zeros((2, 2)), np.array(["a", "b"]), 10.0, "f.nc: position and radius must be numeric"),
    (np.array([[0.0, 0.0], [math.nan, 1.0]]), np.ones(2), 10.0,
     "f.nc: non-finite position (NaN or inf) of particle 1: [nan, 1.0] (1 particle(s) affected)"),
    (np.zeros((2, 2)), np.array([0.5, math.inf]), 10.0,
     "f.nc: non-finite radius (NaN or inf) of particle 1: inf"),
    (np.zeros((3, 2)), np.array([0.5, -1.0, 0.0]), 10.0,
     "f.nc: negative or zero radius -1.0 of particle 1 (2 particle(s) affected)"),
]


@pytest.mark.parametrize("position, radius, box, message", FILE_CASES)
def test_validate_geometry_of_a_file_names_the_file(position, radius, box, message):
    with pytest.raises(PackingFileError) as info:
        validate_geometry(position, radius, box, where="f.nc")
    assert str(info.value) == message


def test_validate_geometry_of_a_file_accepts_any_box_width():
    """Files may hold geometries the contact kernels cannot handle; computations may not."""
    position, radius, box = validate_geometry(np.zeros((2, 2)), np.ones(2), 3.0, where="f.nc")
    assert box == 3.0 and radius.tolist() == [1.0, 1.0]
    with pytest.raises(InputError, match="minimum image"):
        validate_geometry(np.zeros((2, 2)), np.ones(2), 3.0)


def test_validate_geometry_returns_new_wrapped_c_arrays():
    box = 5.0
    position = np.asfortranarray([[5.5, -0.5], [1.0, 1.0], [-0.0, 4.0]])
    radius = np.array([0.5, 0.5, 0.5], dtype=np.float32)
    x, r, b = validate_geometry(position, radius, box)
    assert x.flags.c_contiguous and r.flags.c_contiguous
    assert x.dtype == np.float64 and r.dtype == np.float64 and b == 5.0
    assert x.tolist() == [[0.5, 4.5], [1.0, 1.0], [0.0, 4.0]]
    assert position[0, 0] == 5.5  # the input is left alone
    inside = np.array([[0.25, 1.0], [-0.0, 4.75]])
    x, _, _ = validate_geometry(inside, np.full(2, 0.5), box)
    assert x is not inside and x.tobytes() == inside.tobytes()  # bit for bit, -0.0 included


def test_wrap_positions_never_returns_the_box_length():
    box = 7.3
    x = np.array([[-1e-300, box], [3 * box + 0.25, -2 * box - 0.5]])
    w = wrap_positions(x, box)
    assert np.all((w >= 0) & (w < box))
    assert w[0].tolist() == [0.0, 0.0]
    inside = np.array([[0.0, 1.0]])
    assert wrap_positions(inside, box) is inside


def test_contact_state_agrees_with_the_packing_record(packing_factory):
    pk = packing_factory(128, 1e-3, 2)
    st = contact_state(pk.position, pk.radius, pk.box_length)
    assert isinstance(st, ContactState)
    with pytest.raises(dataclasses.FrozenInstanceError):
        st.pressure = 0.0
    assert np.array_equal(st.rattler, pk.rattler)
    assert np.array_equal(st.backbone, ~(pk.rattler[st.i] | pk.rattler[st.j]))
    assert np.array_equal(np.stack([st.i[st.backbone], st.j[st.backbone]], 1), pk.contacts)
    np.testing.assert_array_equal(st.overlap, pk.radius[st.i] + pk.radius[st.j] - st.distance)
    assert st.pressure == pk.pressure and st.residual == pk.residual
    assert st.mean_force == pytest.approx(np.mean(st.overlap[st.backbone]), rel=1e-15)
    assert st.net_force.shape == (128, 2)
    assert np.sqrt((st.net_force[~st.rattler] ** 2).sum(1)).max() == pytest.approx(
        st.residual * st.mean_force, rel=1e-15)


def test_contact_state_rejects_coincident_disks():
    x = np.array([[1.0, 1.0], [1.0, 1.0], [3.0, 3.0]])
    with pytest.raises(InputError, match="same position"):
        contact_state(x, np.full(3, 0.5), 10.0)


@pytest.mark.parametrize("n,p,seed", [(16, 1e-2, 1), (64, 1e-2, 1), (256, 1e-4, 1), (200, 1e-3, 4)])
def test_numpy_contacts_forces_and_rattlers_are_the_kernels(packing_factory, n, p, seed):
    """Below NUMPY_CONTACTS_MAX_N contact_state runs on numpy: the kernels' contacts (same order), forces, rattlers.

    Bit for bit, so that make_packing (which calls contact_state) is unchanged; N = 16 takes the kernel's
    all-pairs branch, the others its cell list.
    """
    import pipeline.packing as pp

    pk = packing_factory(n, p, seed=seed)
    x = np.ascontiguousarray(pk.position, float)
    r = np.ascontiguousarray(pk.radius, float)
    a = jm.contacts(x, r, pk.box_length)
    b = pp._contacts_numpy(x, r, pk.box_length)
    for u, v in zip(a, b):
        np.testing.assert_array_equal(u, v)
    np.testing.assert_array_equal(jm.net_forces(n, *a, r), pp._net_forces_numpy(n, *a, r))
    np.testing.assert_array_equal(jm.remove_rattlers(n, a[0], a[1], 3), pp._remove_rattlers_numpy(n, a[0], a[1], 3))
    assert n <= pp.NUMPY_CONTACTS_MAX_N and a[0].size > n
