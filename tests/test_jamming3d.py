"""Tests of jammed sphere packings in a periodic cube: make_packing(..., dim=3) and its kernels (issue 26)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import pipeline.packing as pp
from kernels import jamming3d as jm3
from pipeline.errors import InputError, PackingFileError
from pipeline.jamming import INITIAL_PHI, enthalpy_system, free_spot, initial_state, make_packing
from pipeline.packing import (
    Packing,
    check_force_balance,
    contact_geometry,
    contact_state,
    describe_packing,
    remove_rattlers,
    validate_geometry,
)
from pipeline.packing_io import read_packing, write_packing

CASES = [(128, 1e-2, 1), (128, 1e-3, 2), (256, 1e-4, 3)]


def _bound(pk):
    """The protocol's tolerance, clamped to the recorded round-off floor."""
    return max(pk.meta["tolerance"], pk.meta["residual_floor"])


def _random_spheres(n, phi, seed):
    """Random (overlapping) spheres of the bidisperse mixture in a cube at packing fraction phi."""
    rng = np.random.default_rng(seed)
    radius = np.where(np.arange(n) < n // 2, 0.5, 0.7)
    box = float(np.cbrt(4.0 / 3.0 * np.pi * np.sum(radius ** 3) / phi))
    return rng.random((n, 3)) * box, radius, box


# --------------------------------------------------------------------------- made packings
@pytest.mark.parametrize("n, p, seed", CASES)
def test_sphere_packing_is_in_force_balance_at_the_target_pressure(packing_factory, n, p, seed):
    pk = packing_factory(n, p, seed, dim=3)
    assert pk.dim == 3 and pk.position.shape == (n, 3) and pk.radius.shape == (n,)
    assert np.all((pk.position >= 0) & (pk.position < pk.box_length))
    info = describe_packing(pk)  # recomputed from positions only
    assert info["residual"] < _bound(pk) and pk.residual < _bound(pk)
    assert check_force_balance(pk, tolerance=pk.meta["tolerance"]) == info["residual"]
    assert abs(info["pressure"] / p - 1) < 0.01
    assert info["pressure"] == pk.pressure
    # p = sum f r / (3 L^3), from the contacts themselves
    geo = contact_geometry(pk)
    assert np.sum(geo.force * geo.distance) / (3 * pk.box_length ** 3) == pytest.approx(pk.pressure, rel=1e-12)
    # the rattlers' forces too are released (none pushes on the backbone)
    st = contact_state(pk.position, pk.radius, pk.box_length)
    assert np.sqrt(np.sum(st.net_force ** 2, axis=1)).max() < _bound(pk) * st.mean_force
    # a minimum of the enthalpy, not a saddle: the dense spectrum agrees with the recorded inertia check
    hess = enthalpy_system(st, pk.radius, pk.box_length, p)[0].toarray()
    assert np.linalg.eigvalsh(hess)[0] > 0
    assert pk.meta["stability_check"].startswith("enthalpy Hessian: 0 negative")


def test_a_saddle_of_the_enthalpy_is_left_for_a_minimum(monkeypatch):
    """N = 128, p = 1e-4, seed 0, "ladder": Newton's first result is a saddle (one extended negative mode, ~ -p / 2).

    (A case of the "ladder" protocol: "ladder-stable", the spheres' default, takes another path from this seed.)

    The protocol steps off it along the negative mode and finds a minimum; without the escape
    (a step of zero) Newton returns to the saddle and the final check refuses it.
    """
    import pipeline.jamming as pj
    from pipeline.errors import ConvergenceError

    pk = make_packing(128, 1e-4, seed=0, dim=3, protocol="ladder")
    assert pk.meta["saddle_escapes"] == 1
    st = contact_state(pk.position, pk.radius, pk.box_length)
    assert np.linalg.eigvalsh(enthalpy_system(st, pk.radius, pk.box_length, 1e-4)[0].toarray())[0] > 0
    assert describe_packing(pk)["residual"] < _bound(pk)
    monkeypatch.setattr(pj, "SADDLE_STEP", 0.0)
    with pytest.raises(ConvergenceError, match="saddle of the enthalpy"):
        make_packing(128, 1e-4, seed=0, dim=3, protocol="ladder")


@pytest.mark.parametrize("n, p, seed", CASES)
def test_sphere_packing_is_jammed_with_four_contacts_per_non_rattler(packing_factory, n, p, seed):
    pk = packing_factory(n, p, seed, dim=3)
    n_prime = int(np.count_nonzero(~pk.rattler))
    count = np.bincount(pk.contacts.ravel(), minlength=n)
    assert count[~pk.rattler].min() >= 4  # no non-rattler with fewer than d + 1 contacts
    assert np.all(count[pk.rattler] == 0)
    assert pk.contacts.shape[0] >= 3 * n_prime - 3 + 1  # d N' - d + 1 at p > 0
    assert pk.meta["z"] == 2 * pk.contacts.shape[0] / n_prime >= pk.meta["z_iso"] == 6 - 4 / n_prime
    assert pk.meta["delta_z"] == pytest.approx(pk.meta["z"] - 6, abs=1e-12)
    # the rattlers are the 4-core's complement of every overlapping pair (rattlers' contacts included)
    st = contact_state(pk.position, pk.radius, pk.box_length)
    assert np.array_equal(remove_rattlers(np.column_stack([st.i, st.j]), n, dim=3), pk.rattler)
    assert not np.array_equal(remove_rattlers(np.column_stack([st.i, st.j]), n, min_contacts=7, dim=3),
                              pk.rattler)


def test_sphere_packings_approach_isostaticity_and_random_close_packing(packing_factory):
    """Delta z falls with p towards z_c = 6; phi near 0.64-0.66 (bidisperse 1.4 spheres near jamming)."""
    dz = [packing_factory(n, p, seed, dim=3).meta["delta_z"] for n, p, seed in CASES]
    assert dz[0] > dz[1] > dz[2] >= 0.0
    low = packing_factory(256, 1e-4, 3, dim=3)
    assert low.meta["z"] - 6.0 < 0.3
    assert 0.63 < low.phi < 0.66
    assert low.phi == pytest.approx(describe_packing(low)["phi"], rel=1e-15)
    assert low.phi < packing_factory(128, 1e-2, 1, dim=3).phi  # compressed above phi_c


def test_hertzian_sphere_packing(packing_factory):
    pk = packing_factory(128, 1e-3, 6, dim=3, contact_exponent=2.5)
    assert pk.meta["contact_exponent"] == 2.5 and pk.dim == 3
    info = describe_packing(pk)
    assert info["residual"] < _bound(pk) and abs(info["pressure"] / 1e-3 - 1) < 0.01
    geo = contact_geometry(pk)
    np.testing.assert_allclose(geo.force, geo.overlap ** 1.5, rtol=1e-14)
    assert pk.contacts.shape[0] >= 3 * int(np.count_nonzero(~pk.rattler)) - 2


def test_polydisperse_sphere_packing(packing_factory):
    pk = packing_factory(128, 1e-3, 3, dim=3, distribution="polydisperse")
    info = describe_packing(pk)
    assert info["residual"] < _bound(pk) and abs(info["pressure"] / 1e-3 - 1) < 0.01
    assert pk.meta["distribution"] == "polydisperse" and pk.radius.min() < pk.radius.max()
    count = np.bincount(pk.contacts.ravel(), minlength=128)
    assert count[~pk.rattler].min() >= 4
    assert pk.contacts.shape[0] >= 3 * int(np.count_nonzero(~pk.rattler)) - 2


def test_sphere_packing_is_deterministic_and_records_the_2d_protocol(packing_factory):
    """Spheres default to "ladder-stable": the disks' parameters, FIRE's sphere time step and step 6's."""
    import json

    import pipeline.jamming as pj

    pk = packing_factory(128, 1e-2, 1, dim=3)
    again = make_packing(128, 1e-2, seed=1, dim=3)
    assert np.array_equal(pk.position, again.position) and pk.box_length == again.box_length
    assert pk.meta["protocol"] == "ladder-stable" != pj.DEFAULT_PROTOCOL
    disks = json.loads(packing_factory(64, 1e-2, 1).meta["protocol_parameters"])
    # the parameters of disks, the spheres' FIRE time step, and those of step 6 (spheres only)
    assert json.loads(pk.meta["protocol_parameters"]) == {
        **disks, "sphere_fire_dt": pj.PROTOCOLS["ladder-stable"].sphere_fire_dt, "saddle_step": pj.SADDLE_STEP,
        "first_settle_budget": "continuation"}
    # asked for, "ladder" makes spheres with the disks' parameters (and step 6's)
    old = make_packing(128, 1e-2, seed=1, dim=3, protocol="ladder")
    assert json.loads(old.meta["protocol_parameters"]) == {**disks, "saddle_step": pj.SADDLE_STEP,
                                                           "first_settle_budget": "continuation"}
    state, _ = initial_state(128, seed=1, dim=3)
    assert state.reference.shape == (128, 3)
    assert 4 / 3 * np.pi * np.sum(state.radius ** 3) / state.box_reference ** 3 == pytest.approx(INITIAL_PHI)


# --------------------------------------------------------------------------- refused input
@pytest.mark.parametrize("dim", [1, 4, 2.5, "3", True])
def test_a_dimension_other_than_2_or_3_is_refused_in_one_line(dim):
    with pytest.raises(InputError) as info:
        make_packing(64, 1e-2, seed=1, dim=dim)
    assert "dimension d = " in str(info.value) and "\n" not in str(info.value)


def test_too_few_spheres_for_the_minimum_image_convention_are_refused():
    with pytest.raises(InputError, match="too small for the minimum image convention"):
        make_packing(16, 1e-2, seed=1, dim=3)


# --------------------------------------------------------------------------- kernels
@pytest.mark.parametrize("exponent", [2.0, 2.5])
def test_sphere_forces_and_virial_are_minus_the_gradients_of_the_energy(exponent):
    """Central differences of U = sum (k / alpha) delta^alpha against the kernel's forces and virial."""
    y, radius, box = _random_spheres(64, 0.75, seed=4)
    pi, pj = jm3.neighbour_pairs(y, radius, box, 1.0, 0.3)
    fy = np.empty_like(y)

    def energy(pos, scale=1.0):
        return jm3.verlet_forces(pos, radius, box, scale, pi, pj, np.empty_like(pos), exponent)[3]

    virial, _, nc, _ = jm3.verlet_forces(y, radius, box, 1.0, pi, pj, fy, exponent)
    assert nc > 64
    h = 1e-6
    for i in range(0, 64, 7):
        for a in range(3):
            plus, minus = y.copy(), y.copy()
            plus[i, a] += h
            minus[i, a] -= h
            fd = -(energy(plus) - energy(minus)) / (2 * h)
            assert fd == pytest.approx(fy[i, a], rel=1e-6, abs=1e-8), (i, a)
    # dU/d eps at fixed reference positions is -sum f r (the box force of the enthalpy)
    fd = (energy(y, math.exp(h)) - energy(y, math.exp(-h))) / (2 * h)
    assert fd == pytest.approx(-virial, rel=1e-6)
    # the net forces of the contacts kernel are the same forces
    ci, cj, rij, dist = jm3.contacts(y, radius, box)
    np.testing.assert_allclose(jm3.net_forces(64, ci, cj, rij, dist, radius, exponent), fy, rtol=1e-12,
                               atol=1e-14)


def test_sphere_contacts_are_every_overlapping_pair_and_numpy_agrees_with_the_kernel(monkeypatch):
    y, radius, box = _random_spheres(300, 0.6, seed=2)
    ci, cj, rij, dist = jm3.contacts(y, radius, box)
    # brute force over all pairs, minimum image
    d = y[None, :, :] - y[:, None, :]
    d -= box * np.round(d / box)
    r = np.sqrt(np.sum(d ** 2, axis=2))
    i, j = np.triu_indices(300, 1)
    touch = r[i, j] < radius[i] + radius[j]
    assert list(zip(ci.tolist(), cj.tolist())) == list(zip(i[touch].tolist(), j[touch].tolist()))
    np.testing.assert_allclose(rij, d[i[touch], j[touch]], rtol=0, atol=1e-13)
    # contact_state's numpy path (small N) and the kernels (large N) give the same harmonic state bit
    # for bit; Hertzian forces to the last bit of delta^1.5 (numpy's pow and LLVM's differ by an ulp)
    small = contact_state(y, radius, box)
    small_hertz = contact_state(y, radius, box, 2.5)
    monkeypatch.setattr(pp, "NUMPY_CONTACTS_MAX_N", 0)
    large = contact_state(y, radius, box)
    large_hertz = contact_state(y, radius, box, 2.5)
    for name in ("i", "j", "rij", "distance", "overlap", "force", "net_force", "rattler"):
        assert np.array_equal(getattr(small, name), getattr(large, name)), name
    assert small.pressure == large.pressure and small.dim == 3
    np.testing.assert_allclose(small_hertz.net_force, large_hertz.net_force, rtol=0, atol=1e-14)
    assert np.array_equal(small.rattler, remove_rattlers(np.column_stack([ci, cj]), 300, min_contacts=4))


def test_verlet_list_holds_every_pair_within_the_skin():
    y, radius, box = _random_spheres(400, 0.5, seed=7)
    scale, skin = 1.05, 0.3
    pi, pj = jm3.neighbour_pairs(y, radius, box, scale, skin)
    d = y[None, :, :] - y[:, None, :]
    d -= box * np.round(d / box)
    r = scale * np.sqrt(np.sum(d ** 2, axis=2))
    i, j = np.triu_indices(400, 1)
    near = r[i, j] < radius[i] + radius[j] + skin
    assert set(zip(pi.tolist(), pj.tolist())) == set(zip(i[near].tolist(), j[near].tolist()))
    assert np.all(pi < pj)


def test_enthalpy_hessian_of_spheres_is_the_derivative_of_the_generalised_forces(packing_factory):
    """Newton's bordered Hessian in d = 3 against central differences of its right-hand side."""
    pk = packing_factory(128, 1e-2, 1, dim=3)
    p = 1e-2
    # the backbone alone: the released rattlers sit 1e-9 from their cages (RATTLER_GAP), where a
    # finite difference would make contacts
    keep = ~pk.rattler
    x, radius, box = pk.position[keep], pk.radius[keep], pk.box_length
    st = contact_state(x, radius, box)
    assert not st.rattler.any() and st.i.shape[0] == pk.contacts.shape[0]
    hess, rhs, mi = enthalpy_system(st, radius, box, p)
    hess = hess.toarray()
    assert hess.shape == (3 * (int(np.count_nonzero(~st.rattler)) - 1) + 1,) * 2
    np.testing.assert_allclose(hess, hess.T, rtol=0, atol=1e-14)
    h = 1e-7

    def rhs_at(pos, b):
        s = contact_state(validate_geometry(pos, radius, b, dim=3)[0], radius, b)
        assert np.array_equal(s.i, st.i) and np.array_equal(s.j, st.j)  # no contact made or broken
        return enthalpy_system(s, radius, b, p)[1]

    for k in (0, 1, 2, 40, 41, 119):
        q, a = mi[k // 3], k % 3
        plus, minus = x.copy(), x.copy()
        plus[q, a] += h
        minus[q, a] -= h
        fd = -(rhs_at(plus, box) - rhs_at(minus, box)) / (2 * h)
        np.testing.assert_allclose(hess[:, k], fd, rtol=0, atol=1e-6 * np.abs(hess).max())
    fd = -(rhs_at(x * math.exp(h), box * math.exp(h)) - rhs_at(x * math.exp(-h), box * math.exp(-h))) / (2 * h)
    np.testing.assert_allclose(hess[:, -1], fd, rtol=1e-5, atol=1e-6 * np.abs(hess[:, -1]).max())


def test_free_spot_frees_a_sphere_squeezed_between_two_or_three_contacts():
    box = 10.0
    # two nearly collinear contacts: the nearest free spot is off the axis, on their exclusion circle
    radius = np.full(3, 0.5)
    x = np.array([[4.01, 5.0, 5.0], [5.99, 5.0, 5.0], [5.0, 5.0, 5.0 + 1e-6]])
    spot = free_spot(2, x, radius, box)
    gap = np.linalg.norm(x[:2] - spot, axis=1) - 1.0
    assert np.all(gap > 0) and np.all(gap < 1e-6)
    assert spot[2] - 5.0 == pytest.approx(math.sqrt(1 - 0.99 ** 2), rel=1e-6)
    # three coplanar contacts at 120 degrees: freed along the normal of their plane (a triple point)
    ring = [[5.0 + 0.99 * math.cos(t), 5.0 + 0.99 * math.sin(t), 5.0] for t in (0.0, 2.1, 4.2)]
    x = np.array(ring + [[5.0, 5.0, 5.0 - 1e-6]])
    spot = free_spot(3, x, np.full(4, 0.5), box)
    gap = np.linalg.norm(x[:3] - spot, axis=1) - 1.0
    assert np.all(gap > 0) and gap.min() < 1e-6
    assert spot[2] < 5.0 and np.hypot(spot[0] - 5.0, spot[1] - 5.0) < 0.1
    # a tight cage of 12 neighbours (cuboctahedron): no free spot within one radius
    shell = np.array([v for v in np.ndindex(3, 3, 3) if sum(abs(c - 1) for c in v) == 2], float) - 1.0
    cage = np.vstack([5.0 + 0.95 * shell / math.sqrt(2), [[5.0, 5.0, 5.0]]])
    assert free_spot(12, cage, np.full(13, 0.5), box) is None


# --------------------------------------------------------------------------- files
@pytest.mark.parametrize("name", ["p.nc", "p.txt"])
def test_sphere_packing_file_round_trip_keeps_the_dimension_bit_for_bit(tmp_path, packing_factory, name):
    pk = packing_factory(128, 1e-3, 6, dim=3, contact_exponent=2.5)
    write_packing(pk, tmp_path / name)
    back = read_packing(tmp_path / name)
    assert back.dim == 3 and read_packing(tmp_path / name, dim=3).dim == 3
    np.testing.assert_array_equal(back.position, pk.position)
    np.testing.assert_array_equal(back.radius, pk.radius)
    assert back.box_length == pk.box_length and back.pressure == pk.pressure and back.phi == pk.phi
    assert back.meta["contact_exponent"] == 2.5
    if name.endswith(".nc"):
        np.testing.assert_array_equal(back.contacts, pk.contacts)
        np.testing.assert_array_equal(back.rattler, pk.rattler)
        assert back.meta.keys() == pk.meta.keys()
        for key, value in pk.meta.items():
            np.testing.assert_array_equal(back.meta[key], value)
    assert describe_packing(back) == describe_packing(pk)
    # read where a 2D packing is required: refused, in one line
    with pytest.raises(PackingFileError) as info:
        read_packing(tmp_path / name, dim=2)
    assert str(info.value) == f"{tmp_path / name}: a 3D packing of spheres, where a 2D packing of disks is required"


def test_a_disk_file_read_as_spheres_is_refused_and_reads_as_before(tmp_path, packing_factory):
    import netCDF4

    pk = packing_factory(64, 1e-2, 1)
    write_packing(pk, tmp_path / "d.nc")
    with netCDF4.Dataset(tmp_path / "d.nc") as nc:
        assert "dim" not in nc.ncattrs() and nc["position"].dimensions == ("particle", "xy")
    back = read_packing(tmp_path / "d.nc", dim=2)
    assert back.dim == 2 and np.array_equal(back.position, pk.position)
    with pytest.raises(PackingFileError, match="a 2D packing of disks, where a 3D packing of spheres is required"):
        read_packing(tmp_path / "d.nc", dim=3)
    with pytest.raises(InputError, match="dimension d = 4"):
        read_packing(tmp_path / "d.nc", dim=4)


def test_sphere_file_with_a_bad_dim_attribute_is_refused(tmp_path, packing_factory):
    import netCDF4

    write_packing(packing_factory(128, 1e-2, 1, dim=3), tmp_path / "s.nc")
    with netCDF4.Dataset(tmp_path / "s.nc") as nc:
        assert int(nc.getncattr("dim")) == 3 and nc["position"].dimensions == ("particle", "xyz")
    with netCDF4.Dataset(tmp_path / "s.nc", "a") as nc:
        nc.setncattr("dim", 2)  # three columns, but the file says disks
    with pytest.raises(PackingFileError, match=r"position must have shape \(N, 2\), got \(128, 3\)"):
        read_packing(tmp_path / "s.nc")
    with netCDF4.Dataset(tmp_path / "s.nc", "a") as nc:
        nc.setncattr("dim", 4)
    with pytest.raises(PackingFileError, match="dim must be 2 .disks. or 3 .spheres., got 4"):
        read_packing(tmp_path / "s.nc")


def test_sphere_records_are_validated_as_spheres():
    x, r, box = _random_spheres(64, 0.3, seed=1)
    pk = Packing(position=x, radius=r, box_length=box)
    assert describe_packing(pk)["N"] == 64
    with pytest.raises(InputError, match=r"positions must have shape \(N, 3\)"):
        validate_geometry(x[:, :2], r, box, dim=3)
    with pytest.raises(InputError, match="dimension d = 5"):
        validate_geometry(x, r, box, dim=5)


# --------------------------------------------------------------------------- d = 2 untouched
def test_disk_packings_are_bit_for_bit_those_before_spheres():
    """tests/data/fire_protocol_reference.npz (the code before issue 22; 'ladder' is 'fire' up to N = 1024)."""
    ref = np.load(Path(__file__).parent / "data" / "fire_protocol_reference.npz")
    key = "n64_p0.001_seed1"
    for pk in (make_packing(64, 1e-3, seed=1), make_packing(64, 1e-3, seed=1, dim=2)):
        assert pk.dim == 2
        assert np.array_equal(pk.position, ref[key + "_position"])
        assert pk.box_length == float(ref[key + "_box"]) and pk.n_iterations == int(ref[key + "_steps"])
        assert pk.meta["newton_iterations"] == int(ref[key + "_newton"])


def test_ladder_stable_is_ladder_for_disks_and_a_stable_fire_step_for_spheres():
    """"ladder-stable" changes only the spheres' FIRE time step: disks bit for bit "ladder", spheres balanced."""
    import json

    from pipeline.jamming import FIRE_DT, PROTOCOLS, make_packing

    assert PROTOCOLS["ladder-stable"].fire_dt_at(2) == FIRE_DT == PROTOCOLS["ladder"].fire_dt_at(3)
    assert PROTOCOLS["ladder-stable"].fire_dt_at(3) < FIRE_DT
    a = make_packing(64, 1e-3, seed=2, protocol="ladder")
    b = make_packing(64, 1e-3, seed=2, protocol="ladder-stable")
    assert np.array_equal(a.position, b.position) and a.n_iterations == b.n_iterations
    assert b.meta["protocol"] == "ladder-stable"
    s = make_packing(64, 1e-3, seed=2, dim=3, protocol="ladder-stable")
    params = json.loads(s.meta["protocol_parameters"])
    assert params["sphere_fire_dt"] == PROTOCOLS["ladder-stable"].sphere_fire_dt
    assert check_force_balance(s) < 1e-8 and abs(s.pressure / 1e-3 - 1) < 0.01
    assert s.meta["stability_check"].startswith("enthalpy Hessian: 0 negative")
