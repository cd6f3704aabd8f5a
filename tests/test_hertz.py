"""Hertzian contacts in d = 2 (issue 26, the contact law): V = (k / alpha) delta^alpha with alpha = 5/2.

The contact exponent alpha is a field of the packing record (``meta["contact_exponent"]``,
stored only when it is not 2) and a parameter of :func:`pipeline.jamming.make_packing`;
the forces k delta^(alpha - 1), the stiffness (normal part (alpha - 1) k delta^(alpha - 2),
pre-stress -f/r along the tangent) and Newton's enthalpy Hessian follow from it. The
harmonic law (alpha = 2) stays the default, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from kernels import jamming as jm
from kernels.assembly import stiffness_triplets, stiffness_triplets_per_contact
from pipeline.errors import InputError, PackingFileError
from pipeline.jamming import enthalpy_system, make_packing
from pipeline.matrices import damping_matrix, linear_system, stiffness_matrix, stiffness_triplets_numpy
from pipeline.packing import (
    HERTZ_EXPONENT,
    check_contact_exponent,
    check_force_balance,
    contact_exponent_of,
    contact_geometry,
    contact_state,
    contact_stiffness,
    describe_packing,
)
from pipeline.packing_io import read_packing, write_packing

ALPHA = HERTZ_EXPONENT


@pytest.fixture(scope="module")
def hertz_small():
    """A small Hertzian packing (N = 32, p = 1e-2): the finite-difference Hessians."""
    return make_packing(32, 1e-2, seed=3, contact_exponent=ALPHA)


@pytest.fixture(scope="module")
def hertz_128():
    return make_packing(128, 1e-3, seed=1, contact_exponent=ALPHA)


def _forces_by_hand(pk, alpha):
    """Net forces, mean force and virial pressure of the law k delta^(alpha - 1), from positions only (numpy)."""
    x, r, box = pk.position, pk.radius, pk.box_length
    d = x[None, :, :] - x[:, None, :]
    d -= box * np.round(d / box)
    dist = np.hypot(d[..., 0], d[..., 1])
    overlap = r[:, None] + r[None, :] - dist
    i, j = np.nonzero(np.triu(overlap > 0, 1))
    f = overlap[i, j] ** (alpha - 1.0)
    nvec = d[i, j] / dist[i, j][:, None]
    net = np.zeros_like(x)
    np.add.at(net, i, -f[:, None] * nvec)
    np.add.at(net, j, f[:, None] * nvec)
    pressure = np.sum(f * dist[i, j]) / (2.0 * box ** 2)
    return net, f, i, j, pressure


# --------------------------------------------------------------------------- force balance
def test_hertzian_packing_is_in_force_balance_at_its_target_pressure(hertz_128):
    pk = hertz_128
    assert pk.meta["contact_exponent"] == ALPHA and contact_exponent_of(pk) == ALPHA
    net, f, i, j, pressure = _forces_by_hand(pk, ALPHA)
    backbone = ~(pk.rattler[i] | pk.rattler[j])
    residual = np.abs(net[~pk.rattler]).max() / f[backbone].mean()
    bound = max(pk.meta["tolerance"], pk.meta["residual_floor"])
    assert residual < 10 * bound  # the max-norm of components, by hand, against the recorded bound
    assert abs(pressure / 1e-3 - 1.0) < 0.01
    assert describe_packing(pk)["residual"] < bound
    assert check_force_balance(pk) < bound
    # the same positions under the harmonic law are far from balance: the law made the packing
    net2, f2, *_ = _forces_by_hand(pk, 2.0)
    assert np.abs(net2[~pk.rattler]).max() / f2.mean() > 1e3 * residual
    assert describe_packing(pk)["z"] == pytest.approx(pk.meta["z"])
    # the contact geometry carries the Hertzian forces
    g = contact_geometry(pk)
    assert g.contact_exponent == ALPHA
    np.testing.assert_allclose(g.force, g.overlap ** 1.5, rtol=1e-15)


def test_force_kernels_follow_the_hertzian_law(hertz_small):
    """The serial and parallel force kernels give the forces of k delta^(3/2) (and the energy delta^(5/2)/(5/2))."""
    pk = hertz_small
    y, r, box = pk.position.copy(), pk.radius, pk.box_length
    n = r.shape[0]
    net, f, *_ = _forces_by_hand(pk, ALPHA)
    pi, pj = jm.neighbour_pairs(y, r, box, 1.0, 0.2)
    fy = np.empty_like(y)
    virial, fsum, nc, energy = jm.verlet_forces(y, r, box, 1.0, pi, pj, fy, ALPHA)
    assert nc == f.size and fsum == pytest.approx(f.sum(), rel=1e-13)
    overlap = f ** (1.0 / 1.5)
    assert energy == pytest.approx(np.sum(overlap ** ALPHA) / ALPHA, rel=1e-13)
    # two summation orders of a disk's <= 8 contact forces: each off by <= 8^2 eps f_max (1e-14 f_max was too
    # tight: 1.1e-14 f_max on one machine's code generation)
    atol = 2 * 8 ** 2 * np.finfo(float).eps * f.max()
    np.testing.assert_allclose(fy, net, atol=atol)
    ci, cj, rij, dist = jm.contacts(y, r, box)  # the kernel contact_state uses above NUMPY_CONTACTS_MAX_N
    np.testing.assert_allclose(jm.net_forces(n, ci, cj, rij, dist, r, ALPHA), net, atol=atol)
    si, sj = jm.pairs_by_particle(n, pi, pj)
    slot = jm.incidence_table(n, si, sj)
    gx, gy, fd, ff = jm.pair_work(si.shape[0])
    sums = np.empty(((n + jm.BLOCK - 1) // jm.BLOCK, 6))
    fy2 = np.empty_like(y)
    out = jm.gather_forces(y, r, box, 1.0, si, sj, slot, gx, gy, fd, ff, fy2, np.zeros_like(y), sums, ALPHA)
    assert out[0] == pytest.approx(virial, rel=1e-13) and out[2] == nc
    np.testing.assert_allclose(fy2, fy, atol=atol)


# --------------------------------------------------------------------------- Hessians
def _energy(geometry, q, alpha, linear_distance):
    """U(Q) = sum_c (1/alpha) delta_c(Q)^alpha over the contacts of ``geometry`` (k = 1), Q in the full layout.

    ``delta_c = rho_i + rho_j - |r_ij + Delta u_ij|`` with ``Delta u = u_j - u_i + gamma E r_ij``,
    ``E = diag(1/2, -1/2)``; ``linear_distance``: ``|r_ij| + n . Delta u_ij`` in place of the
    distance (the energy whose Hessian is K without the pre-stress term).
    """
    n = geometry.n_particles
    u = q[:2 * n].reshape(n, 2)
    gamma = q[-1]
    i, j, rij, dist = geometry.i, geometry.j, geometry.rij, geometry.distance
    du = u[j] - u[i] + gamma * rij * np.array([0.5, -0.5])
    if linear_distance:
        new = dist + np.sum(du * rij, axis=1) / dist
    else:
        new = np.hypot(rij[:, 0] + du[:, 0], rij[:, 1] + du[:, 1])
    overlap = geometry.radius[i] + geometry.radius[j] - new
    return np.sum(overlap ** alpha) / alpha


def _fd_hessian(fun, size, h):
    """Central second differences: H_ab = [U(+a+b) - U(+a-b) - U(-a+b) + U(-a-b)] / (4 h^2)."""
    hess = np.zeros((size, size))
    e = np.eye(size) * h
    for a in range(size):
        for b in range(a, size):
            val = (fun(e[a] + e[b]) - fun(e[a] - e[b]) - fun(-e[a] + e[b]) + fun(-e[a] - e[b])) / (4 * h * h)
            hess[a, b] = hess[b, a] = val
    return hess


@pytest.mark.parametrize("prestress", [False, True])
def test_stiffness_is_the_finite_difference_hessian_of_the_hertzian_energy(hertz_small, prestress):
    """K (eqn:V at alpha = 5/2) against central differences of U, relative error < 1e-6 of max |K|.

    h = 1e-5 against overlaps 6e-3 ... 8e-2: truncation (h / delta)^2 <~ 3e-6, round-off
    eps U / h^2 ~ 1e-8 of the entries; measured 8e-9 (without pre-stress) and 1.3e-8
    (with), while the harmonic stiffness of the same contacts is off by 2.3 (relative).
    The rotation rows are zero (U does not depend on them) and are left out of the
    differences.
    """
    g = contact_geometry(hertz_small)
    n = g.n_particles
    k_full = stiffness_matrix(g, prestress=prestress).toarray()
    moving = np.r_[np.arange(2 * n), 3 * n]  # displacements and the strain
    size = 3 * n + 1

    def fun(dq):
        q = np.zeros(size)
        q[moving] = dq
        return _energy(g, q, ALPHA, linear_distance=not prestress)

    fd = _fd_hessian(fun, moving.size, 1e-5)
    block = k_full[np.ix_(moving, moving)]
    assert np.abs(block - fd).max() < 1e-6 * np.abs(block).max()
    assert not np.any(k_full[2 * n:3 * n])  # no rotational entries
    # the normal part: (alpha - 1) k delta^(alpha - 2) per contact, not k
    assert not np.allclose(block, stiffness_matrix(
        type(g)(**{**g.__dict__, "contact_exponent": 2.0, "force": g.overlap}), prestress=prestress)
        .toarray()[np.ix_(moving, moving)])


def test_per_contact_kernel_matches_numpy_and_the_harmonic_kernel(hertz_small):
    """The Numba per-contact stiffness kernel = its numpy twin; with all k_c = 1 it is the harmonic kernel."""
    g = contact_geometry(hertz_small)
    n = g.n_particles
    kc = contact_stiffness(g.overlap, ALPHA)
    for prestress in (False, True):
        a = stiffness_triplets_per_contact(g.i, g.j, g.rij, g.distance, g.force, kc, prestress, n)
        b = stiffness_triplets_numpy(g.i, g.j, g.rij, g.distance, g.force, kc, prestress, n)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
        ones = stiffness_triplets_per_contact(g.i, g.j, g.rij, g.distance, g.force, np.ones_like(kc), prestress, n)
        harm = stiffness_triplets(g.i, g.j, g.rij, g.distance, g.force, 1.0, prestress, n)
        for x, y in zip(ones, harm):
            np.testing.assert_array_equal(x, y)


def test_enthalpy_hessian_of_hertzian_contacts(hertz_small):
    """Newton's bordered Hessian: u-u block = pre-stressed K; the eps row/column by differences of its rhs.

    The rhs is -dH/d(u, eps) (forces and sum f r - 2 p L^2); its central differences in
    u and eps (h = 1e-6) give the Hessian columns to 1e-6 of max |H|.
    """
    pk = hertz_small
    st = contact_state(pk.position, pk.radius, pk.box_length, ALPHA)
    assert st.contact_exponent == ALPHA
    hess, rhs, mi = enthalpy_system(st, pk.radius, pk.box_length, 1e-2)
    hess = hess.toarray()
    x0, box0 = pk.position, pk.box_length

    def minus_gradient(step):
        x = x0.copy()
        x[mi] += step[:-1].reshape(-1, 2)
        scale = math.exp(step[-1])
        x, box = x * scale, box0 * scale
        s = contact_state(np.mod(x, box), pk.radius, box, ALPHA)
        out = np.empty(step.size)
        out[:-1] = s.net_force[mi].ravel()
        out[-1] = np.sum(s.force * s.distance) - 2 * 1e-2 * box * box
        return out

    h = 1e-6
    fd = np.empty_like(hess)
    for a in range(hess.shape[0]):
        e = np.zeros(hess.shape[0])
        e[a] = h
        fd[:, a] = -(minus_gradient(e) - minus_gradient(-e)) / (2 * h)
    assert np.abs(hess - fd).max() < 1e-6 * np.abs(hess).max()
    np.testing.assert_allclose(rhs, minus_gradient(np.zeros(hess.shape[0])), atol=1e-14)


# --------------------------------------------------------------------------- alpha = 2 is the default
def test_alpha_two_through_the_parameter_is_bit_identical_to_the_default():
    base = make_packing(64, 1e-3, seed=1)
    for alpha in (2, 2.0, np.float64(2.0)):
        pk = make_packing(64, 1e-3, seed=1, contact_exponent=alpha)
        assert np.array_equal(pk.position, base.position) and pk.box_length == base.box_length
        assert pk.meta == base.meta and "contact_exponent" not in pk.meta
        assert pk.n_iterations == base.n_iterations and pk.residual == base.residual
    g, g2 = contact_geometry(base), contact_geometry(pk)
    assert g2.contact_exponent == 2.0 and np.array_equal(g2.force, g.overlap)
    for prestress in (False, True):
        a, b = stiffness_matrix(g, prestress=prestress), stiffness_matrix(g2, prestress=prestress)
        assert np.array_equal(a.data, b.data) and np.array_equal(a.indices, b.indices)
        la, lb = linear_system(base, beta=1.0, prestress=prestress), linear_system(pk, beta=1.0, prestress=prestress)
        assert np.array_equal(la.stiffness.data, lb.stiffness.data)
        assert np.array_equal(la.stiffness_strain, lb.stiffness_strain)
    assert np.array_equal(damping_matrix(g, beta=1.0).data, damping_matrix(g2, beta=1.0).data)


def test_damping_does_not_depend_on_the_contact_law(hertz_small):
    """Eqn:R stays linear: B of a Hertzian packing is the B of the same contacts read as harmonic."""
    g = contact_geometry(hertz_small)
    harmonic = type(g)(**{**g.__dict__, "contact_exponent": 2.0, "force": g.overlap})
    assert np.array_equal(damping_matrix(g, beta=1.0).toarray(), damping_matrix(harmonic, beta=1.0).toarray())
    system = linear_system(hertz_small, beta=1.0)
    assert contact_exponent_of(system) == ALPHA  # through its geometry
    assert np.array_equal(system.damping.toarray(), linear_system(harmonic, beta=1.0).damping.toarray())


# --------------------------------------------------------------------------- input checks and files
@pytest.mark.parametrize("bad", [1, 1.0, 0.5, 4.0001, 5, -2.5, math.nan, math.inf, "2.5", True, None, [2.5]])
def test_contact_exponent_outside_one_to_four_is_refused_in_one_line(bad):
    with pytest.raises(InputError) as err:
        make_packing(16, 1e-2, seed=1, contact_exponent=bad)
    message = str(err.value)
    assert "\n" not in message and "contact_exponent must be a number in (1, 4]" in message


def test_contact_exponent_range_ends():
    assert check_contact_exponent(4) == 4.0 and check_contact_exponent(1.0001) == 1.0001
    with pytest.raises(InputError):
        check_contact_exponent(1.0)


def test_packing_files_round_trip_their_contact_exponent(hertz_small, tmp_path, packing_factory):
    pk = hertz_small
    for suffix in (".nc", ".txt"):
        path = tmp_path / f"hertz{suffix}"
        write_packing(pk, path)
        back = read_packing(path)
        assert back.meta["contact_exponent"] == ALPHA and contact_exponent_of(back) == ALPHA
        assert np.array_equal(back.position, pk.position)
        assert check_force_balance(back) < 1e-9  # in balance under its own law, as read
        np.testing.assert_array_equal(contact_geometry(back).force, contact_geometry(pk).force)
    # a harmonic packing writes no exponent (its files are what they were), and reads back as harmonic
    harm = packing_factory(64, 1e-2, 1)
    write_packing(harm, tmp_path / "h.txt")
    assert "contact_exponent" not in (tmp_path / "h.txt").read_text()
    explicit = type(harm)(**{**harm.__dict__, "meta": {**harm.meta, "contact_exponent": 2.0}})
    write_packing(explicit, tmp_path / "h2.txt")
    assert (tmp_path / "h2.txt").read_bytes() == (tmp_path / "h.txt").read_bytes()
    write_packing(explicit, tmp_path / "h.nc")
    assert "contact_exponent" not in read_packing(tmp_path / "h.nc").meta
    assert contact_exponent_of(read_packing(tmp_path / "h.nc")) == 2.0


def test_a_file_with_a_bad_contact_exponent_is_refused(hertz_small, tmp_path):
    path = tmp_path / "bad.txt"
    write_packing(hertz_small, path)
    path.write_text(path.read_text().replace("# contact_exponent 2.5", "# contact_exponent 7"))
    with pytest.raises(PackingFileError, match=r"bad.txt, line \d+: contact_exponent must be a number in \(1, 4\]"):
        read_packing(path)
    bad = type(hertz_small)(**{**hertz_small.__dict__, "meta": {**hertz_small.meta, "contact_exponent": 0.5}})
    with pytest.raises(InputError, match="contact_exponent"):
        write_packing(bad, tmp_path / "bad.nc")


# --------------------------------------------------------------------------- physics
def _static_modulus(pk):
    """G0 = (K_gg - k_s^T K_uu^-1 k_s) / Omega (beta = 0: displacements and strain only)."""
    ls = linear_system(pk, beta=0.0)
    x = spla.spsolve(sp.csc_matrix(ls.stiffness), ls.stiffness_strain)
    return (ls.stiffness_corner - ls.stiffness_strain @ x) / ls.volume


def test_hertzian_g0_over_k_eff_is_of_the_harmonic_order():
    """At about the same Delta z, Hertzian G0 / k_eff (k_eff = k <delta>^(1/2)) is of the order of harmonic G0 / k.

    Harmonic at p = 1e-2 and Hertzian at p = 1e-3 (both mean overlaps ~1e-2), N = 128, seeds 1-3.
    Measured (session 8): Delta z 0.53/0.48/0.48 (harmonic) against 0.47/0.37/0.44 (Hertzian);
    G0/k 0.116/0.105/0.117 against G0/k_eff 0.19/0.083/0.14, k_eff 0.097-0.098 (G0/k of
    the Hertzian packings 0.018/0.008/0.014, ten times smaller). No number is asserted: the
    rescaled Hertzian modulus must lie closer (in log) to the harmonic one than the raw one does.
    """
    harm, raw, rescaled = [], [], []
    for seed in (1, 2, 3):
        h = make_packing(128, 1e-2, seed=seed)
        z = make_packing(128, 1e-3, seed=seed, contact_exponent=ALPHA)
        k_eff = np.mean(contact_geometry(z).overlap) ** (ALPHA - 2.0)
        g_z = _static_modulus(z)
        harm.append(_static_modulus(h))
        raw.append(g_z)
        rescaled.append(g_z / k_eff)
    target = np.log(np.mean(harm))
    assert abs(np.log(np.mean(rescaled)) - target) < abs(np.log(np.mean(raw)) - target)


# --------------------------------------------------------------------------- a Hertzian study (the wiring)
#: A tiny Hertzian study: 2 pressures x 2 packings of 48 disks, G* by direct solves, D(s) by slicing (no modes).
HERTZ_STUDY = """
[study]
name = "hertz"
[ensemble]
n_particles = 48
pressures = [1e-2, 1e-3]
packings_per_pressure = 2
seed = 7
contact_exponent = 2.5
[response]
betas = [1.0]
omega_min = 1e-4
omega_max = 1e1
n_omega = 6
method = "direct"
[modes]
enabled = false
[dos]
n_bins = 10
s_min = 1e-6
s_max = 1e1
method = "slicing"
[analyses]
run = ["collapse", "dos"]
"""


@pytest.mark.slow  # a whole study, run and merged twice
def test_a_hertzian_study_runs_end_to_end_and_its_datasets_say_so(tmp_path):
    import xarray as xr

    from pipeline.config import parse_config
    from pipeline.datasets import merge_study
    from pipeline.study import run_study
    from pipeline.tasks import plan_tasks, study_dir

    cfg = parse_config(HERTZ_STUDY, "hertz.toml")
    assert cfg.ensemble.contact_exponent == ALPHA
    tasks = plan_tasks(cfg)
    assert {t.kind for t in tasks} == {"packing", "response", "dos"}
    summary = run_study(cfg, results_root=tmp_path)
    assert summary.failed == 0 and summary.done == len(tasks)
    root = study_dir(cfg, tmp_path)
    for name in ("gstar.nc", "dos.nc"):
        with xr.open_dataset(root / name) as ds:
            assert ds.attrs["contact_exponent"] == ALPHA, name
            if name == "gstar.nc":
                assert np.isfinite(ds["G0"].values).all() and (ds["G0"].values > 0).all()
                assert np.isfinite(ds["storage_modulus"].values).all()
            else:
                assert ds.attrs["dos_method"] == "slicing"
    for task in tasks:
        if task.kind == "response":
            with xr.open_dataset(root / task.relpath) as ds:
                assert ds.attrs["contact_exponent"] == ALPHA
        if task.kind != "packing":
            continue
        pk = read_packing(root / task.relpath)
        assert contact_exponent_of(pk) == ALPHA
        # in force balance under f = delta^(3/2), by hand, at its target pressure
        net, f, i, j, pressure = _forces_by_hand(pk, ALPHA)
        backbone = ~(pk.rattler[i] | pk.rattler[j])
        bound = max(pk.meta["tolerance"], pk.meta["residual_floor"])
        assert np.abs(net[~pk.rattler]).max() / f[backbone].mean() < 10 * bound
        assert abs(pressure / task.labels["pressure"] - 1.0) < 0.01
        assert check_force_balance(pk) < bound
    # k_eff / k = <(alpha - 1) delta^(alpha - 2)> over each packing's backbone contacts, the analyses' unit
    with xr.open_dataset(root / "gstar.nc") as ds:
        k_eff = ds["contact_stiffness"].transpose("pressure", "packing").values
        pressures = list(ds["pressure"].values)
    for task in tasks:
        if task.kind == "packing":
            geometry = contact_geometry(read_packing(root / task.relpath))
            expected = np.mean((ALPHA - 1.0) * geometry.overlap ** (ALPHA - 2.0))
            at = pressures.index(task.labels["pressure"]), task.labels["packing"]
            assert k_eff[at] == pytest.approx(expected, rel=1e-12)
    # the committed datasets alone (no task files) merge to the same k_eff: the ledger restores it
    for task in tasks:
        if task.kind == "response":
            (root / task.relpath).unlink()
    merge_study(cfg, results_root=tmp_path)
    with xr.open_dataset(root / "gstar.nc") as ds:
        np.testing.assert_array_equal(ds["contact_stiffness"].transpose("pressure", "packing").values, k_eff)


def test_harmonic_datasets_carry_no_contact_exponent(tiny_study, packing_factory):
    """A harmonic dataset holds the attributes it held before the contact law had an exponent."""
    from pipeline.datasets import contact_law_attributes, modes_dataset, response_dataset

    _, _, datasets = tiny_study
    for name, ds in datasets.items():
        assert "contact_exponent" not in ds.attrs, name
        assert "contact_stiffness" not in ds.variables, name
    pk = packing_factory(32, 1e-2, seed=3)
    assert contact_law_attributes(pk) == {}
    ds = response_dataset(pk, beta=1.0, omega_min=1e-2, omega_max=1.0, n_omega=3, method="direct")
    assert "contact_exponent" not in ds.attrs
    assert "contact_exponent" not in modes_dataset(pk, beta=1.0).attrs


def test_per_packing_datasets_name_a_hertzian_law(hertz_small):
    from pipeline.datasets import contact_law_attributes, modes_dataset, response_dataset

    assert contact_law_attributes(hertz_small) == {"contact_exponent": ALPHA}
    assert contact_law_attributes(contact_geometry(hertz_small)) == {"contact_exponent": ALPHA}
    ds = response_dataset(hertz_small, beta=1.0, omega_min=1e-2, omega_max=1.0, n_omega=3, method="direct")
    assert ds.attrs["contact_exponent"] == ALPHA
    assert modes_dataset(hertz_small, beta=1.0).attrs["contact_exponent"] == ALPHA
    from pipeline.dos import dos_dataset

    counts = dos_dataset(hertz_small, beta=1.0, s_min=1e-6, s_max=20.0, n_bins=6)
    assert counts.attrs["contact_exponent"] == ALPHA
    harmonic = dos_dataset(make_packing(32, 1e-2, seed=3), beta=1.0, s_min=1e-6, s_max=20.0, n_bins=6)
    assert "contact_exponent" not in harmonic.attrs


def test_contact_analyses_use_the_packings_law(hertz_small):
    """The contact-threshold analysis reads forces and <delta> of the packing's own law (not f = delta)."""
    from pipeline.analysis.contacts import contact_threshold_sensitivity, weak_contact_distribution

    r = contact_threshold_sensitivity({1e-2: [hertz_small]})
    assert r.max_residual < 1e-8                                   # force balance under the Hertzian law
    assert r.table["delta_z"].values[0, 0] == pytest.approx(describe_packing(hertz_small)["delta_z"], abs=1e-12)
    ov, _, mean = weak_contact_distribution(hertz_small)
    st = contact_state(hertz_small.position, hertz_small.radius, hertz_small.box_length, ALPHA)
    assert mean == pytest.approx(float(np.mean(st.overlap[st.backbone])), rel=1e-12)   # <delta>, not <f>
    assert np.mean(ov) == pytest.approx(1.0, rel=1e-12)


# --------------------------------------------------------------------------- the report of another contact law
def _entry(value, error):
    return {"value": value, "error": error, "error_statistical": error / 2, "error_systematic": error / 2}


def test_the_report_says_whether_the_exponents_are_the_harmonic_ones():
    from pipeline.report_text import contact_law_section

    harmonic = {"mu": _entry(1.0, 0.05), "lambda": _entry(1.9, 0.08)}
    same = {"mu": _entry(1.05, 0.05), "lambda": _entry(1.85, 0.1)}
    text = "\n".join(contact_law_section(2.5, same, harmonic, "ref/summary.json", (0.01, 0.2)))
    assert "alpha = 2.5" in text and "k_eff / k = 0.01 ... 0.2" in text
    assert "| mu | 1 ± 0.05" in text and "are the harmonic ones" in text
    # lambda 2.4 +- 0.05 against 1.9 +- 0.08: 5.3 sigma apart
    other = {"mu": _entry(1.05, 0.05), "lambda": _entry(2.4, 0.05)}
    text = "\n".join(contact_law_section(2.5, other, harmonic, "ref/summary.json"))
    assert "not harmonic (5.3 sigma)" in text and "are not the harmonic ones" in text and "lambda differ" in text
    no_error = {"mu": _entry(1.05, 0.05), "lambda": {"value": 1.9, "error": None}}
    assert "is not decided" in "\n".join(contact_law_section(2.5, no_error, harmonic, "ref/summary.json"))
    assert "not found" in "\n".join(contact_law_section(2.5, same, None, "ref/summary.json"))


@pytest.mark.slow  # a study and its report (about 30 s)
def test_a_hertzian_report_is_in_k_eff_units_and_compares_with_the_harmonic_reference(tmp_path):
    import json

    from pipeline.config import parse_config
    from pipeline.report import write_report
    from pipeline.study import run_study

    cfg = parse_config(HERTZ_STUDY.replace('run = ["collapse", "dos"]', 'run = ["collapse"]'), "hertz.toml")
    assert run_study(cfg, results_root=tmp_path).failed == 0
    (tmp_path / "paper").mkdir()
    (tmp_path / "paper" / "summary.json").write_text(json.dumps({"mu": _entry(1.0, 0.05),
                                                                  "lambda": _entry(1.9, 0.08)}))
    report = write_report(cfg, results_root=tmp_path, n_bootstrap=2).read_text()
    assert "Units k_eff, tau_eff" in report and "## The contact law" in report
    assert f"`{tmp_path / 'paper' / 'summary.json'}`" in report
