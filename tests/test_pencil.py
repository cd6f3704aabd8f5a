"""Tests of pipeline.pencil: the shifted pencil K_b - sigma B_b of eqn:geneigprob, its inertia counts and solves.

The reference is the dense spectrum of the condensed pencil ``K_kk v = s S v``: the certified count
at a shift between two rates must be the number of dense rates below it.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from threadpoolctl import threadpool_limits

from pipeline import dos_methods, modes_windows
from pipeline.errors import SolverError
from pipeline.matrices import linear_system
from pipeline.pencil import CERTIFY_FACTOR, EDGE_SHIFTS, N_PROBES, PIVOT_RTOL, ShiftedPencil


@pytest.fixture(scope="module", autouse=True)
def one_blas_thread():
    """Blocks of ~200 rows: BLAS threads only contend."""
    with threadpool_limits(limits=1):
        yield


def _dense_rates(system):
    kk = system.condensed_stiffness().toarray()
    s = system.rotation_condensation().dense()
    return scipy.linalg.eigh(kk, s, eigvals_only=True)


def _shifts_in_gaps(rates, picks):
    """Shifts ``sqrt(s_{i-1} s_i)`` in relative gaps > 1e-3 near the picked indices: ``[(sigma, i), ...]``."""
    out = []
    for want in picks:
        for i in range(max(want, 1), rates.size):
            if rates[i - 1] > 0 and rates[i] > rates[i - 1] * (1 + 1e-3):
                out.append((float(np.sqrt(rates[i - 1] * rates[i])), i))
                break
    return out


@pytest.fixture(scope="module")
def systems(packing_factory):
    packing = packing_factory(64, 1e-2, seed=1)
    out = {}
    for beta, prestress in ((1.0, False), (1.0, True), (10.0, True)):
        system = linear_system(packing, beta=beta, prestress=prestress)
        out[beta, prestress] = (system, _dense_rates(system))
    return out


@pytest.mark.parametrize("case", [(1.0, False), (1.0, True), (10.0, True)])
def test_inertia_count_equals_the_dense_count(systems, case):
    system, rates = systems[case]
    shifts = _shifts_in_gaps(rates, [1, 5, 20, 60, 100, rates.size - 1])
    assert len(shifts) >= 4
    for solves in (True, False):
        pencil = ShiftedPencil(system, "superlu", np.random.default_rng(0), solves=solves)
        pencil.check_damping()
        for sigma, below in shifts:
            f = pencil.factor(sigma)
            assert f.count == below == int(np.count_nonzero(rates < sigma)), (sigma, f.reason)
            assert f.reason == "" and f.residual < 1.0 / (CERTIFY_FACTOR * np.sqrt(pencil.n))
        assert pencil.factorizations == len(shifts) + 1 and pencil.backends == ["superlu"]


def test_solves_with_the_condensed_shifted_pencil(systems):
    """``ShiftedFactor.solve`` is ``(K_kk - sigma S)^-1`` on the condensed vectors."""
    system, rates = systems[1.0, False]
    sigma, _ = _shifts_in_gaps(rates, [30])[0]
    f = ShiftedPencil(system, "auto", np.random.default_rng(1)).factor(sigma)
    r = np.random.default_rng(2).standard_normal((system.n_condensed, 3))
    x = f.solve(r)
    m = system.condensed_stiffness().toarray() - sigma * system.rotation_condensation().dense()
    assert np.linalg.norm(m @ x - r) <= 1e-8 * np.linalg.norm(m) * np.linalg.norm(x)


def test_the_order_of_the_checks_changes_nothing_where_every_count_is_certified(systems):
    """``solves`` only decides what an uncertified factor still does: certified counts draw the same probes."""
    system, rates = systems[1.0, True]
    shifts = [s for s, _ in _shifts_in_gaps(rates, [2, 10, 40, 80])]
    got = []
    for solves in (True, False):
        pencil = ShiftedPencil(system, "superlu", np.random.default_rng(7), solves=solves)
        got.append([(f.count, f.residual) for f in map(pencil.factor, shifts)])
    assert got[0] == got[1]


def test_an_uncertified_count_names_its_caller(systems):
    """At s = 1/tau0 (every mode without sliding, beta = 1, no pre-stress) no count is certified."""
    system, rates = systems[1.0, False]
    assert np.count_nonzero(np.abs(rates - 1.0) < 1e-9) > system.n_particles / 4
    pencil = ShiftedPencil(system, "superlu", np.random.default_rng(0), solves=False, label="spectrum slicing")
    f = pencil.factor(1.0)
    assert f.count is None and f.reason
    with pytest.raises(SolverError, match="^spectrum slicing: the eigenrate count at s = 1 cannot") as exc:
        pencil.count(1.0, shifts=())
    assert "windows" not in str(exc.value)
    if np.isnan(f.residual) and "Schur" not in f.reason:  # returned before the probes: no solves either
        with pytest.raises(SolverError, match="no solves"):
            f.solve(np.ones(system.n_condensed))


def test_both_callers_use_the_one_pencil(systems):
    """Spectrum slicing and ``windows`` count with this class and its constants (one implementation)."""
    assert modes_windows.ShiftedPencil is ShiftedPencil
    assert (dos_methods.PIVOT_RTOL, dos_methods.CERTIFY_FACTOR, dos_methods.N_PROBES, dos_methods.EDGE_SHIFTS) == (
        PIVOT_RTOL, CERTIFY_FACTOR, N_PROBES, EDGE_SHIFTS)
    system, rates = systems[1.0, True]
    edges = np.array([s for s, _ in _shifts_in_gaps(rates, [3, 30, 90])])
    sliced = dos_methods.slicing_counts(system, edges, seed=0, backend="superlu")
    # the slicing counts are the pencil's counts at the edges (the damping check draws no probe)
    pencil = ShiftedPencil(system, "superlu", np.random.default_rng(0))
    np.testing.assert_array_equal(sliced.count, np.diff([pencil.factor(e).count for e in edges]))
    np.testing.assert_array_equal(sliced.count, np.histogram(rates, bins=edges)[0])
    # windows counts its windows with it: its k slowest rates are the dense ones
    stable, stable_rates = systems[1.0, False]
    res = modes_windows.windows(stable, 20, seed=0)
    assert res.info["counts"][-1] >= 20
    np.testing.assert_allclose(res.eigenrate, stable_rates[:20], rtol=1e-7)
