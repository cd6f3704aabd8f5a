"""Tests of jammed packings: pipeline.packing and kernels.jamming (issue 2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kernels import jamming as jm
from pipeline.errors import ConvergenceError, InputError, UnjammedError
from pipeline.packing import (
    Packing,
    contact_geometry,
    describe_packing,
    make_packing,
    remove_rattlers,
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
def test_made_packing_is_balanced_at_target_pressure(packing_factory, n, p, seed):
    pk = packing_factory(n, p, seed)
    assert isinstance(pk, Packing)
    assert pk.position.shape == (n, 2) and pk.radius.shape == (n,)
    assert np.all((pk.position >= 0) & (pk.position < pk.box_length))
    info = describe_packing(pk)  # recomputed from positions only
    assert info["residual"] < _residual_bound(pk)
    assert pk.residual < _residual_bound(pk)
    assert abs(info["pressure"] / p - 1) < 0.01
    # the round-off floor only matters at low pressure
    if p >= 1e-3:
        assert info["residual"] < 1e-10
    for key in ("distribution", "radius_ratio", "target_pressure", "z", "delta_z", "z_iso",
                "n_rattlers", "n_contacts", "pressure_control"):
        assert key in pk.meta
    assert pk.seed == seed and pk.n_iterations > 0
    assert pk.meta["radius_ratio"] == pytest.approx(1.4)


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


@pytest.mark.parametrize("n, p, seed", CASES)
def test_non_rattlers_have_at_least_three_contacts_and_z_above_isostatic(packing_factory,
                                                                         n, p, seed):
    pk = packing_factory(n, p, seed)
    count = np.bincount(pk.contacts.ravel(), minlength=n)
    assert np.all(count[~pk.rattler] >= 3)
    assert np.all(count[pk.rattler] == 0)
    info = describe_packing(pk)
    # at least the Goodrich et al. minimum d N' - d + 1 contacts, strictly more at p >= 1e-4
    assert info["contacts"] >= 2 * (n - info["rattlers"]) - 1
    if p >= 1e-4:
        assert info["z"] > info["z_iso"]


def test_same_seed_same_packing_other_seed_differs(packing_factory):
    a = packing_factory(64, 1e-2, 1)
    b = make_packing(64, 1e-2, seed=1)
    assert np.array_equal(a.position, b.position) and np.array_equal(a.radius, b.radius)
    assert a.box_length == b.box_length and a.n_iterations == b.n_iterations
    c = make_packing(64, 1e-2, seed=2)
    assert not np.allclose(a.position, c.position)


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


def test_polydisperse_packing():
    pk = make_packing(64, 1e-3, seed=7, distribution="polydisperse", polydispersity=0.3)
    assert pk.radius.min() >= 0.5 * (1 - 0.15) and pk.radius.max() <= 0.5 * (1 + 0.15)
    assert len(np.unique(pk.radius)) == 64
    assert pk.meta["polydispersity"] == 0.3 and pk.meta["distribution"] == "polydisperse"
    info = describe_packing(pk)
    assert info["residual"] < 1e-10 and abs(info["pressure"] / 1e-3 - 1) < 0.01


# Seeds on which the previous maker raised ConvergenceError: Newton's model kept a rattler
# squeezed between two nearly collinear contacts (or a loaded rattler cluster) as a fixed wall,
# the rattler release could not free it, and FIRE attempts stopped short of the tolerance.
REGRESSION_CASES = [(128, 4e-3, 17), (128, 1e-2, 53), (256, 4e-3, 54)]


@pytest.mark.parametrize("n, p, seed", REGRESSION_CASES)
def test_polydisperse_seeds_with_squeezed_rattlers_converge(n, p, seed):
    pk = make_packing(n, p, seed=seed, distribution="polydisperse", polydispersity=0.2)
    info = describe_packing(pk)
    bound = _residual_bound(pk)
    assert info["residual"] < bound and abs(info["pressure"] / p - 1) < 0.01
    # every force, rattlers' included, is balanced: no rattler is left pushing on the backbone
    ci, cj, rij, dist = jm.contacts(pk.position, pk.radius, pk.box_length)
    force = jm.net_forces(n, ci, cj, rij, dist, pk.radius)
    fmean = np.mean((pk.radius[ci] + pk.radius[cj] - dist)[~(pk.rattler[ci] | pk.rattler[cj])])
    assert np.sqrt((force ** 2).sum(1)).max() < bound * fmean
    assert info["z"] > info["z_iso"]


def test_free_spot_frees_a_disk_squeezed_between_collinear_contacts():
    """The saddle of a disk pushed from two opposite sides: the net force is ~2e-6 of the
    contact forces, so steepest descent (and FIRE) barely moves it; the free spot is exact."""
    from pipeline.packing import _free_spot
    box = 10.0
    radius = np.full(3, 0.5)
    x = np.array([[4.01, 5.0], [5.99, 5.0], [5.0, 5.0 + 1e-6]])
    ci, cj, rij, dist = jm.contacts(x, radius, box)
    assert len(ci) == 2  # overlaps 0.01 with both walls
    force = jm.net_forces(3, ci, cj, rij, dist, radius)
    assert np.hypot(*force[2]) < 1e-5 * (1.0 - dist.min())
    spot = _free_spot(2, x, radius, box)
    assert spot is not None
    gap = np.hypot(*(x[:2] - spot).T) - 1.0
    assert np.all(gap > 0) and np.all(gap < 1e-6)
    # the nearest free spot: on the side of the offset, sqrt(1 - 0.99^2) above the line
    assert spot[0] == pytest.approx(5.0, abs=1e-9)
    assert spot[1] - 5.0 == pytest.approx(math.sqrt(1 - 0.99 ** 2), rel=1e-6)
    # fully enclosed by a tight cage: no free spot within one radius
    cage = np.array([[5.0 + 0.95 * math.cos(t), 5.0 + 0.95 * math.sin(t)]
                     for t in np.linspace(0, 2 * np.pi, 7)[:-1]] + [[5.0, 5.0]])
    assert _free_spot(6, cage, np.full(7, 0.5), box) is None


# --------------------------------------------------------------------------- physics
@pytest.fixture(scope="module")
def ensemble():
    """Delta z and phi averaged over seeds for N = 128 at a range of pressures."""
    pressures = np.array([1e-3, 2e-3, 5e-3, 1e-2, 3e-2, 1e-1])
    seeds = range(6)
    packs = [[make_packing(128, p, seed=s) for s in seeds] for p in pressures]
    delta_z = np.array([np.mean([k.meta["delta_z"] for k in row]) for row in packs])
    phi = np.array([np.mean([k.phi for k in row]) for row in packs])
    return pressures, delta_z, phi


def test_delta_z_grows_like_square_root_of_pressure(ensemble):
    pressures, delta_z, _ = ensemble
    assert np.all(np.diff(delta_z) > 0)
    exponent = np.polyfit(np.log(pressures), np.log(delta_z), 1)[0]
    assert abs(exponent - 0.5) < 0.1, exponent


def test_phi_extrapolates_to_phi_c(ensemble):
    pressures, _, phi = ensemble
    low = pressures <= 1e-2  # p ~ (phi - phi_c) for harmonic disks
    slope, phi_c = np.polyfit(pressures[low], phi[low], 1)
    assert 0.835 <= phi_c <= 0.848, phi_c
    assert slope > 0


# --------------------------------------------------------------------------- bad inputs
@pytest.mark.parametrize("n", [3, 0, -5, 2.5, "16"])
def test_bad_n_rejected(n):
    with pytest.raises(InputError, match="N"):
        make_packing(n, 1e-2, seed=0)


@pytest.mark.parametrize("p", [0.0, -1e-3, math.nan, math.inf, -math.inf, 2.0])
def test_bad_pressure_rejected(p):
    with pytest.raises(InputError, match="pressure"):
        make_packing(16, p, seed=0)


def test_bad_options_rejected():
    with pytest.raises(InputError, match="distribution"):
        make_packing(16, 1e-2, seed=0, distribution="tridisperse")
    with pytest.raises(InputError, match="polydispersity"):
        make_packing(16, 1e-2, seed=0, distribution="polydisperse", polydispersity=-0.1)
    with pytest.raises(InputError, match="tolerance"):
        make_packing(16, 1e-2, seed=0, tolerance=0.0)


@pytest.mark.parametrize("seed", [None, -1, 1.5, "1"])
def test_bad_seed_rejected(seed):
    with pytest.raises(InputError, match="seed"):
        make_packing(16, 1e-2, seed=seed)


def test_box_too_small_for_minimum_image_rejected():
    with pytest.raises(InputError, match="minimum image"):
        make_packing(6, 1e-2, seed=0)


def test_too_few_steps_raise_convergence_error():
    with pytest.raises(ConvergenceError, match="did not converge"):
        make_packing(64, 1e-4, seed=0, max_steps=50)


def test_describe_rejects_bad_geometry():
    with pytest.raises(InputError):
        describe_packing(Packing(position=np.zeros((4, 3)), radius=np.ones(4), box_length=10.0))
    with pytest.raises(InputError):
        describe_packing(Packing(position=np.zeros((4, 2)), radius=-np.ones(4), box_length=10.0))
    with pytest.raises(InputError):
        describe_packing(Packing(position=np.zeros((4, 2)), radius=np.ones(4), box_length=3.0))
