"""Tests of pipeline.jamming: make_packing and its steps (issue 2, 8)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from kernels import jamming as jm
from kernels.assembly import stiffness_triplets
from pipeline.errors import ConvergenceError, InputError
from pipeline.jamming import (
    INITIAL_PHI,
    enthalpy_system,
    free_spot,
    initial_state,
    make_packing,
    pressure_ladder,
    sample_radii,
)
from pipeline.linalg import available_backends, use_backend
from pipeline.packing import Packing, contact_state, describe_packing

CASES = [(64, 1e-2, 1), (128, 1e-3, 2), (256, 1e-4, 3), (128, 1e-6, 4)]


def _residual_bound(packing):
    """Requested tolerance, clamped to the recorded round-off floor."""
    return max(packing.meta["tolerance"], packing.meta["residual_floor"])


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
    """The saddle of a disk pushed from two opposite sides, freed exactly.

    The net force is ~2e-6 of the contact forces, so steepest descent (and FIRE)
    barely moves it; the free spot is exact.
    """
    box = 10.0
    radius = np.full(3, 0.5)
    x = np.array([[4.01, 5.0], [5.99, 5.0], [5.0, 5.0 + 1e-6]])
    ci, cj, rij, dist = jm.contacts(x, radius, box)
    assert len(ci) == 2  # overlaps 0.01 with both walls
    force = jm.net_forces(3, ci, cj, rij, dist, radius)
    assert np.hypot(*force[2]) < 1e-5 * (1.0 - dist.min())
    spot = free_spot(2, x, radius, box)
    assert spot is not None
    gap = np.hypot(*(x[:2] - spot).T) - 1.0
    assert np.all(gap > 0) and np.all(gap < 1e-6)
    # the nearest free spot: on the side of the offset, sqrt(1 - 0.99^2) above the line
    assert spot[0] == pytest.approx(5.0, abs=1e-9)
    assert spot[1] - 5.0 == pytest.approx(math.sqrt(1 - 0.99 ** 2), rel=1e-6)
    # fully enclosed by a tight cage: no free spot within one radius
    cage = np.array([[5.0 + 0.95 * math.cos(t), 5.0 + 0.95 * math.sin(t)]
                     for t in np.linspace(0, 2 * np.pi, 7)[:-1]] + [[5.0, 5.0]])
    assert free_spot(6, cage, np.full(7, 0.5), box) is None


# --------------------------------------------------------------------------- steps
def test_sample_radii():
    rng = np.random.default_rng(0)
    radius, meta = sample_radii(9, "bidisperse", 0.2, rng)
    assert sorted(radius.tolist()) == [0.5] * 4 + [0.7] * 5
    assert meta == {"radius_ratio": pytest.approx(1.4), "radii": [0.5, 0.7]}
    radius, meta = sample_radii(1000, "polydisperse", 0.3, rng)
    assert radius.min() >= 0.5 * (1 - 0.15) and radius.max() <= 0.5 * (1 + 0.15)
    assert meta["polydispersity"] == 0.3 and meta["mean_radius"] == 0.5
    assert meta["radius_ratio"] == radius.max() / radius.min()
    with pytest.raises(InputError, match="distribution"):
        sample_radii(10, "tridisperse", 0.2, rng)


def test_pressure_ladder_goes_down_in_half_decades():
    ladder = pressure_ladder(1e-6)
    assert ladder[0] == 1e-2 and ladder[-1] == 1e-6
    np.testing.assert_allclose(np.diff(np.log10(ladder[:-1])), -0.5)
    assert ladder[-2] > 1e-6 * 10 ** 0.25
    assert pressure_ladder(0.1) == [0.1] and pressure_ladder(1e-2) == [1e-2]


def test_initial_state_is_where_make_packing_starts(packing_factory):
    pk = packing_factory(64, 1e-2, 1)
    state, meta = initial_state(64, seed=1)
    assert np.array_equal(state.radius, pk.radius)
    assert meta["radius_ratio"] == pk.meta["radius_ratio"]
    assert state.log_strain == 0.0 and state.fire_steps == 0 and state.newton_iterations == 0
    assert np.pi * np.sum(state.radius ** 2) / state.box_reference ** 2 == pytest.approx(INITIAL_PHI)
    x, box = state.configuration()
    assert box == state.box_reference and np.array_equal(x, state.reference)
    assert np.all((x >= 0) & (x < box))
    with pytest.raises(InputError, match="minimum image"):
        initial_state(6, seed=0)


def test_enthalpy_hessian_pair_blocks_agree_with_the_assembly_kernel(packing_factory):
    """Newton's u-u block is the pre-stressed stiffness of eqn:V that the kernel assembles."""
    pk = packing_factory(128, 1e-3, 2)
    assert pk.rattler.any()  # rattlers' contacts are left out of the variables
    n = pk.n_particles
    st = contact_state(pk.position, pk.radius, pk.box_length)
    hess, rhs, mi = enthalpy_system(st, pk.radius, pk.box_length, 1e-3)
    free = np.flatnonzero(~pk.rattler)
    assert np.array_equal(mi, free[1:]) and hess.shape == (2 * free.size - 1,) * 2
    assert abs(hess - hess.T).max() <= 1e-15 * abs(hess).max()  # duplicates summed in any order
    rows, cols, vals = stiffness_triplets(st.i, st.j, st.rij, st.distance, st.overlap, 1.0, True, n)
    dof = np.full(3 * n + 1, -1)
    dof[2 * mi] = np.arange(0, 2 * mi.size, 2)
    dof[2 * mi + 1] = np.arange(1, 2 * mi.size, 2)
    keep = (dof[rows] >= 0) & (dof[cols] >= 0)
    kernel = sp.csc_matrix((vals[keep], (dof[rows][keep], dof[cols][keep])), shape=hess.shape)
    block = hess.tolil()
    block[:, -1] = 0.0
    block[-1, :] = 0.0
    assert abs(block.tocsc() - kernel).max() <= 1e-14 * abs(kernel).max()
    # a force-balanced packing at its target pressure: the right-hand side is (almost) zero
    assert np.abs(rhs[:-1]).max() < _residual_bound(pk) * st.mean_force
    assert abs(rhs[-1]) <= 0.01 * 2 * 1e-3 * pk.box_length ** 2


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


# --------------------------------------------------------------------------- parallel FIRE (issue 11)
def _with_threads(n_threads, fn):
    """``fn()`` with Numba's thread count set to ``n_threads`` (restored after)."""
    import numba

    old = numba.get_num_threads()
    numba.set_num_threads(min(n_threads, numba.config.NUMBA_NUM_THREADS))
    try:
        return fn()
    finally:
        numba.set_num_threads(old)


def test_gather_forces_equal_the_serial_force_loop_bit_for_bit():
    state, _ = initial_state(700, seed=5)  # 3 blocks of BLOCK particles
    y, radius, box = state.reference, state.radius, state.box_reference
    scale = 0.97  # compressed: many contacts
    pi, pj = jm.neighbour_pairs(y, radius, box, scale, state.skin)
    slot = jm.incidence_table(700, pi, pj)
    npair = pi.shape[0]
    assert slot.shape[0] == 700 and np.all((slot >= 0) & (slot <= 2 * npair))
    # every pair once with each sign (P + 1 + p: first particle), the rest padding (P)
    signed = np.sort(slot[slot != npair])
    assert np.array_equal(signed, np.r_[np.arange(npair), npair + 1 + np.arange(npair)])
    fy, fy_gather = np.empty_like(y), np.empty_like(y)
    vy = np.random.default_rng(0).standard_normal(y.shape)
    virial, fsum, nc, _ = jm.verlet_forces(y, radius, box, scale, pi, pj, fy)
    out = jm.gather_forces(y, radius, box, scale, pi, pj, slot, *jm.pair_work(npair), fy_gather, vy,
                           np.empty((3, 6)))
    assert np.array_equal(fy, fy_gather)  # each particle adds its pairs in the list's order
    assert out[2] == nc > 700
    assert out[0] == pytest.approx(virial, rel=1e-13) and out[1] == pytest.approx(fsum, rel=1e-13)
    assert out[3] == pytest.approx(np.sum(fy * vy), rel=1e-12)
    assert out[4] == pytest.approx(np.sum(vy * vy), rel=1e-13)
    assert out[5] == np.max(np.sum(fy ** 2, axis=1))
    assert out[6] == pytest.approx(np.sum(fy ** 2), rel=1e-13)


def test_parallel_fire_does_not_depend_on_the_thread_count(monkeypatch):
    """The same seed gives a bit-identical packing with 1 and 2 Numba threads (parallel kernel forced)."""
    import pipeline.jamming as pj

    monkeypatch.setattr(pj, "PARALLEL_MIN_N", 0)
    assert pj.fire_kernel(600) is jm.fire_minimize_parallel
    one = _with_threads(1, lambda: make_packing(600, 1e-3, seed=2))
    two = _with_threads(2, lambda: make_packing(600, 1e-3, seed=2))
    assert np.array_equal(one.position, two.position) and one.box_length == two.box_length
    assert one.n_iterations == two.n_iterations
    assert one.meta["newton_iterations"] == two.meta["newton_iterations"]
    info = describe_packing(one)
    assert info["residual"] < _residual_bound(one) and abs(info["pressure"] / 1e-3 - 1) < 0.01


def test_parallel_fire_in_chunks_is_one_call(monkeypatch):
    """With its Verlet list carried between the calls, the parallel kernel's chunks are bit for bit one call."""
    import pipeline.jamming as pj

    monkeypatch.setattr(pj, "PARALLEL_MIN_N", 0)
    monkeypatch.setattr(pj, "FIRE_CHUNK_MIN", 1)
    packings = []
    for work in (256 * 37, 10 ** 12):  # chunks of 37 steps, one call per stage
        monkeypatch.setattr(pj, "FIRE_CHUNK_WORK", work)
        packings.append(make_packing(256, 1e-4, seed=7))
    a, b = packings
    assert a.n_iterations == b.n_iterations > 37
    assert np.array_equal(a.position, b.position) and a.box_length == b.box_length
    assert a.residual < _residual_bound(a)


def test_parallel_fire_kernel_minimises_like_the_serial_one():
    """Both kernels take the same state to the same residual; their trajectories differ only by round-off."""
    state, _ = initial_state(512, seed=3)
    runs = {}
    for kernel in (jm.fire_minimize, jm.fire_minimize_parallel):
        y, v, ctrl = state.reference.copy(), np.zeros_like(state.reference), np.zeros(6)
        out = _with_threads(2, lambda: kernel(y, state.radius, state.box_reference, 0.0, 1e-2, True,
                                              512.0, 1e-4, 1e-3, 0.05, 100_000, state.skin, v, ctrl))
        assert out[2] == jm.STATUS_CONVERGED and out[3] < 1e-4
        assert abs(out[4] / 1e-2 - 1) < 1e-3
        runs[kernel.__name__] = out
    a, b = runs["fire_minimize"], runs["fire_minimize_parallel"]
    assert a[0] == pytest.approx(b[0], abs=1e-4)  # the same box within the pressure tolerance


# --------------------------------------------------------------------------- protocols (issue 22)
SIZES = (16, 256, 1024, 4096, 16384, 65536, 10 ** 6)


def test_the_default_protocol_has_the_same_parameters_at_every_n():
    """One protocol for every N: its rung and hand-over residuals do not change with N; "fire"'s do."""
    import pipeline.jamming as pj

    default = pj.resolve_protocol(pj.DEFAULT_PROTOCOL)
    assert not default.depends_on_n()
    for p in (1e-2, 1e-4, 1e-7):
        assert len({default.rung_residual_at(n) for n in SIZES}) == 1
        assert len({default.handover_at(p, n) for n in SIZES}) == 1
    fire = pj.resolve_protocol("fire")
    assert fire.depends_on_n()
    # the baseline as it was: looser rungs from 16384 on, the hand-over x min(1, 1024 / N)
    assert fire.rung_residual_at(pj.LOOSE_RUNG_MIN_N - 1) == pj.FIRE_HANDOVER
    assert fire.rung_residual_at(pj.LOOSE_RUNG_MIN_N) == pj.LOOSE_RUNG_RESIDUAL
    assert fire.handover_at(1e-6, 4096) == pytest.approx(1e-5 / 4, rel=1e-12)
    assert fire.handover_at(1e-6, 1024) == default.handover_at(1e-6, 4096) == pytest.approx(1e-5, rel=1e-12)
    with pytest.raises(InputError, match="unknown jamming protocol 'nope'"):
        make_packing(64, 1e-2, seed=1, protocol="nope")


def test_fire_protocol_is_bit_identical_to_the_packings_before_issue_22():
    """tests/data/fire_protocol_reference.npz: packings of the code before issue 22 (commit 0721680)."""
    ref = np.load(Path(__file__).parent / "data" / "fire_protocol_reference.npz")
    for n, p, seed in [(64, 1e-3, 1), (128, 1e-5, 2), (256, 1e-4, 3), (200, 1e-6, 4)]:
        key = f"n{n}_p{p:g}_seed{seed}"
        pk = make_packing(n, p, seed=seed, protocol="fire")
        assert np.array_equal(pk.position, ref[key + "_position"]), key
        assert pk.box_length == float(ref[key + "_box"]) and pk.n_iterations == int(ref[key + "_steps"])
        assert pk.meta["newton_iterations"] == int(ref[key + "_newton"])


def test_packing_metadata_names_the_protocol_and_its_parameters(tmp_path, packing_factory):
    import json

    import pipeline.jamming as pj
    from pipeline.packing_io import read_packing, write_packing

    for name in ("fire", pj.DEFAULT_PROTOCOL):
        pk = packing_factory(64, 1e-3, 1, protocol=name)
        write_packing(pk, tmp_path / f"{name}.nc")
        back = read_packing(tmp_path / f"{name}.nc")
        assert back.meta["protocol"] == name
        params = json.loads(back.meta["protocol_parameters"])
        assert params == json.loads(json.dumps(pj.PROTOCOLS[name].parameters()))
        assert params["rung_residual"] == pj.PROTOCOLS[name].rung_residual
    assert "loose_rung_min_n" in json.loads(packing_factory(64, 1e-3, 1, protocol="fire").meta["protocol_parameters"])


def test_a_first_hand_over_outside_newtons_basin_is_retried_to_force_balance(monkeypatch, caplog):
    """Without the N-dependent factor, a large N's first Newton polish may fail: the retries of step 5 finish it.

    Simulated at N = 256 with a first hand-over at residual 0.3, where Newton
    cannot converge (contacts still change): FIRE continues 10x tighter and the
    packing is balanced at the target pressure, recomputed from its positions.
    """
    import logging

    import pipeline.jamming as pj

    loose = pj.Protocol("loose-handover", rung_residual=1e-3, handover=0.3, handover_sqrt_p=1e3)
    with caplog.at_level(logging.DEBUG, logger="pipeline.jamming"):
        pk = make_packing(256, 1e-4, seed=3, protocol=loose)
    assert any("Newton did not converge" in r.message for r in caplog.records)
    info = describe_packing(pk)
    assert info["residual"] < _residual_bound(pk) and abs(info["pressure"] / 1e-4 - 1) < 0.01
    assert pk.meta["protocol"] == "loose-handover"


@pytest.mark.slow  # 99 s in results/benchmarks/tests.txt
def test_thread_choice_switching_every_call_gives_the_same_packing(monkeypatch):
    """The parallel kernel's thread count and call lengths, however chosen, never change the packing."""
    import itertools

    import numba

    import pipeline.jamming as pj

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs two Numba threads")
    monkeypatch.setattr(pj, "PARALLEL_MIN_N", 0)
    ref = _with_threads(1, lambda: make_packing(600, 1e-3, seed=2))
    plans = itertools.cycle([(2, 37), (1, 5), (2, 200), (1, 91)])
    monkeypatch.setattr(pj.ThreadChoice, "plan", lambda self, chunk: next(plans))
    monkeypatch.setattr(pj.ThreadChoice, "for_this_process", classmethod(lambda cls: cls(2)))
    used = []
    real = pj.ThreadChoice.record
    monkeypatch.setattr(pj.ThreadChoice, "record", lambda self, t, s, w: (used.append(t), real(self, t, s, w)))
    mixed = _with_threads(2, lambda: make_packing(600, 1e-3, seed=2))
    assert set(used) == {1, 2}
    assert np.array_equal(ref.position, mixed.position) and ref.box_length == mixed.box_length
    assert ref.n_iterations == mixed.n_iterations


def test_thread_choice_drops_to_one_thread_when_two_are_slower_and_back():
    """With a busy core two threads are slower than one (measured up to ~30x): ThreadChoice moves, then returns."""
    from pipeline.jamming import ThreadChoice

    choice = ThreadChoice(2)
    per_step = {2: 65e-3, 1: 1.1e-3}  # s per step: GNU OpenMP spinning beside a busy core, one thread
    counts = []
    for call in range(60):
        if call == 30:
            per_step = {2: 0.30e-3, 1: 0.55e-3}  # the other process ended
        threads, steps = choice.plan(488)
        choice.record(threads, steps, per_step[threads] * steps)
        counts.append((threads, steps))
    assert counts[:2] == [(2, 61), (1, 61)]  # both measured first, in short calls
    # while two threads are slow they only run short probes, ever rarer
    probes = [k for k, (t, s) in enumerate(counts[:30]) if t == 2]
    assert all(counts[k][1] == 61 for k in probes) and np.all(np.diff(probes[1:]) > 2)
    # after the change, back to two threads at the next probe, one thread only in probes
    assert choice.current == 2 and all(s == 61 for t, s in counts[40:] if t == 1)
    assert ThreadChoice(1).plan(488) == (1, 488)


@pytest.mark.parametrize("backend", ["superlu", *[b for b in ("pardiso", "cvxopt") if b in available_backends()]])
def test_newton_through_linalg_reaches_the_splu_packing(monkeypatch, packing_factory, backend):
    """Newton's Hessian factorised by pipeline.linalg (the large-N path, forced) polishes to the same packing.

    Same FIRE trajectory, so the Newton iterations start from the same state and converge
    quadratically to the same minimum: positions agree to round-off, not bit for bit. The
    reference is the default path's packing, ``make_packing(256, 1e-3, seed=3)`` made once per
    session (packing_factory, deterministic; only read here) for every backend.
    """
    import pipeline.jamming as pj

    ref = packing_factory(256, 1e-3, seed=3)
    monkeypatch.setattr(pj, "LINALG_NEWTON_MIN_N", 0)
    with use_backend(backend):
        new = make_packing(256, 1e-3, seed=3)
    assert new.n_iterations == ref.n_iterations and new.meta["newton_iterations"] == ref.meta["newton_iterations"]
    d = new.position - ref.position
    d -= ref.box_length * np.round(d / ref.box_length)
    assert np.abs(d).max() < 1e-9 * ref.radius.min()
    assert new.box_length == pytest.approx(ref.box_length, rel=1e-12)
    assert new.residual < _residual_bound(new) and abs(describe_packing(new)["pressure"] / 1e-3 - 1) < 1e-6


def test_the_protocol_is_a_config_key_and_part_of_every_packing_task_key():
    """[ensemble] protocol reaches make_packing through the task parameters; another protocol, other tasks."""
    import pipeline.jamming as pj
    from pipeline.config import parse_config
    from pipeline.errors import ConfigError
    from pipeline.tasks import plan_tasks

    text = ('[study]\nname = "t"\n[ensemble]\npressures = [1e-3]\npackings_per_pressure = 1\n{}'
            '[modes]\nenabled = false\n')
    default, fire = (plan_tasks(parse_config(text.format(extra))) for extra in ("", 'protocol = "fire"\n'))
    packs = [[t for t in tasks if t.kind == "packing"] for tasks in (default, fire)]
    assert packs[0][0].params["protocol"] == pj.DEFAULT_PROTOCOL and packs[1][0].params["protocol"] == "fire"
    # a packing made with another protocol is never taken for this one (keys hash the parameters)
    assert {t.key for t in default}.isdisjoint(t.key for t in fire)
    with pytest.raises(ConfigError, match="ensemble.protocol"):
        parse_config(text.format('protocol = "nope"\n'))
