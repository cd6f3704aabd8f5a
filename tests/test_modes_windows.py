"""Tests of pipeline.modes_windows: the eigensolver ``windows`` (eqn:geneigprob), windows certified by inertia."""

from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from pipeline import dos_methods, modes_windows
from pipeline.errors import ConvergenceError, InputError, SolverError
from pipeline.gallery import jittered_network
from pipeline.matrices import linear_system
from pipeline.modes_methods import EigenResult, block_krylov, dense
from pipeline.modes_windows import windows, windows_memory
from pipeline.pencil import CERTIFY_FACTOR, EDGE_SHIFTS, N_PROBES, PIVOT_RTOL, ShiftedPencil
from pipeline.registry import MethodSpec

EPS = np.finfo(float).eps


@pytest.fixture(scope="module", autouse=True)
def one_blas_thread():
    """Blocks of a few hundred rows: BLAS threads only contend (several times slower on a loaded machine)."""
    with threadpool_limits(limits=1):
        yield


@pytest.fixture(scope="module")
def geometry():
    """144 particles, z ~ 4.1 (near isostatic, slowest rate ~ 2e-7 at beta = 1): close and clustered rates."""
    return jittered_network(rows=12, seed=0)


@pytest.fixture(scope="module")
def systems(geometry):
    """The linear system and its dense spectrum (pipeline.modes_methods.dense) per beta."""
    out = {}
    for beta in (0.01, 1.0, 100.0):
        system = linear_system(geometry, beta=beta)
        out[beta] = (system, dense(system, None).eigenrate)
    return out


def condensed_residual(system, s, v):
    """``||K v - s S v|| / (||K v|| + |s| ||S v||)`` with the dense condensed matrices, per column."""
    kv = system.condensed_stiffness() @ v
    sv = system.condensed_damping() @ v
    return np.linalg.norm(kv - sv * s, axis=0) / (np.linalg.norm(kv, axis=0) + np.abs(s) * np.linalg.norm(sv, axis=0))


def bordered_residual(system, s, v):
    """The residual :func:`pipeline.modes.relaxational_modes` checks: rotations restored, bordered K and B."""
    vb = system.rotation_condensation().restore(v)
    kv = system.bordered_stiffness() @ vb
    bv = system.bordered_damping() @ vb
    return np.linalg.norm(kv - bv * s, axis=0) / (np.linalg.norm(kv, axis=0) + np.abs(s) * np.linalg.norm(bv, axis=0))


def check_against_dense(system, full, res, k, tol):
    """Rates = dense within tol (plus dense's own backward error), residuals <= tol, no mode twice, counts exact."""
    assert isinstance(res, EigenResult) and res.method == "windows"
    assert res.eigenrate.shape == (k,) and res.vectors.shape == (system.n_condensed, k)
    assert np.all(np.diff(res.eigenrate) >= 0)
    # dense eigh is backward stable: its rates carry an absolute error ~ n eps s_max (the slowest, ~1e-9 at
    # beta = 100, are known to it only to ~1e-7 relative)
    dense_error = system.n_condensed * EPS * full[-1]
    np.testing.assert_array_less(np.abs(res.eigenrate - full[:k]), tol * full[:k] + dense_error)
    assert condensed_residual(system, res.eigenrate, res.vectors).max() <= tol
    assert bordered_residual(system, res.eigenrate, res.vectors).max() <= tol
    # S-orthogonal: k distinct modes (a mode counted twice would have overlap ~ 1)
    v = res.vectors
    gram = v.T @ system.condensed_damping() @ v
    d = np.sqrt(np.diag(gram))
    assert np.abs(gram / np.outer(d, d) - np.eye(k)).max() < 1e-6
    # the certificate: the counts at the edges are those of the dense spectrum, and every window found its count
    info = res.info
    for edge, count in zip(info["edges"], info["counts"]):
        assert count == int(np.count_nonzero(full < edge)), (edge, count)
    assert info["counts"][0] == 0 and info["counts"][-1] >= k
    for w in info["windows"]:
        assert w["found"] == w["count"] == int(np.count_nonzero((full >= w["lower"]) & (full < w["upper"])))
        if w["count_below_shift"] is not None:
            assert w["count_below_shift"] == int(np.count_nonzero((full >= w["lower"]) & (full < w["shift"])))
        assert w["condensed_residual"] <= tol
    assert sum(w["count"] for w in info["windows"]) == info["n_found"] >= k
    assert info["worst_overlap"] < modes_windows.OVERLAP_MAX


@pytest.mark.parametrize("beta", [0.01, 1.0, 100.0])
@pytest.mark.parametrize("k, seed", [(6, 0), (30, 1), (60, 2)])
def test_windows_agree_with_dense(systems, beta, k, seed):
    system, full = systems[beta]
    res = windows(system, k, tol=1e-8, seed=seed)
    check_against_dense(system, full, res, k, 1e-8)
    assert len(res.info["windows"]) >= 2
    # an independent iterative method on the same physics: the slowest rates to 1e-8 relative
    ref = block_krylov(system, k, tol=1e-8, seed=seed).eigenrate
    assert np.abs(res.eigenrate / ref - 1).max() < 1e-8


@pytest.mark.parametrize("n_windows", [1, 3, 4])
def test_window_counts(systems, n_windows):
    system, full = systems[1.0]
    res = windows(system, 40, n_windows=n_windows, seed=3)
    check_against_dense(system, full, res, 40, 1e-8)
    assert len(res.info["windows"]) <= n_windows
    assert res.info["n_factorizations"] >= 1 + len(res.info["windows"])


@pytest.mark.parametrize("beta", [0.01, 1.0])
def test_edge_between_close_eigenrates(systems, beta):
    """Window edges put between the two closest rates of the slow band (relative gaps 1e-4 to 2e-3)."""
    system, full = systems[beta]
    gap = full[11:41] / full[10:40] - 1
    i = 10 + int(np.argmin(gap))  # the closest pair (full[i], full[i + 1])
    assert gap.min() < 3e-3
    first = np.sqrt(full[5] * full[6])
    edge = np.sqrt(full[i] * full[i + 1])
    k = i + 4
    top = np.sqrt(full[k + 1] * full[k + 2])
    res = windows(system, k, edges=[first, edge, top], seed=4)
    check_against_dense(system, full, res, k, 1e-8)
    assert res.info["counts"] == [0, 6, i + 1, k + 2]
    assert [w["count"] for w in res.info["windows"]] == [6, i - 5, k + 1 - i]


def test_packing(packing_factory):
    """A jammed packing (N = 128, p = 1e-3), k = 50."""
    system = linear_system(packing_factory(128, 1e-3, seed=2), beta=1.0)
    full = dense(system, None).eigenrate
    check_against_dense(system, full, windows(system, 50, seed=5), 50, 1e-8)


def test_too_few_iterations_fail(systems):
    """A window stopped before it converges is an error, never a shorter result."""
    system, _ = systems[1.0]
    with pytest.raises(ConvergenceError, match="did not converge"):
        windows(system, 40, maxiter=40, seed=1)


def test_wrong_counts_are_detected(systems, monkeypatch):
    """An inertia count off by one either way is found out by the windows (missing or surplus rates)."""
    system, full = systems[1.0]
    true_count = ShiftedPencil.count

    def shifted(offset, above):
        def count(self, sigma, shifts=EDGE_SHIFTS):
            res = true_count(self, sigma, shifts)
            if res.sigma > above:
                res.count += offset
            return res
        return count

    # one eigenrate more than there are below every edge: window 0 never finds it
    monkeypatch.setattr(ShiftedPencil, "count", shifted(+1, 0.0))
    with pytest.raises(ConvergenceError, match="inertia counts"):
        windows(system, 20, n_windows=2, seed=1)
    # one fewer below the first edge: window 0 has converged more rates below it than the count
    monkeypatch.setattr(ShiftedPencil, "count", shifted(-1, 0.0))
    with pytest.raises(SolverError, match="spurious pair or a wrong count"):
        windows(system, 20, n_windows=2, seed=1)
    # one fewer below the upper edge only: the top window holds a converged rate beyond its count
    edges = [np.sqrt(full[9] * full[10]), np.sqrt(full[24] * full[25])]
    monkeypatch.setattr(ShiftedPencil, "count", shifted(-1, edges[0] * 1.01))
    with pytest.raises(SolverError, match="more than the"):
        windows(system, 20, edges=edges, seed=1)


def test_options_and_registry_entry(systems):
    system, _ = systems[1.0]
    for bad in ({"k": 0}, {"k": system.n_condensed - 1}, {"k": 5, "block": 0}, {"k": 5, "n_windows": 9},
                {"k": 5, "edges": [0.1, 0.05]}):
        kw = dict(bad)
        with pytest.raises(InputError):
            windows(system, kw.pop("k"), **kw)
    # the edges given must hold k rates
    with pytest.raises(InputError, match="fewer than"):
        windows(system, 30, edges=[1e-4])
    # the spec the registry of pipeline.modes_methods takes: options are keyword parameters, an estimate
    spec = MethodSpec("windows", windows, options=("n_windows", "edges", "block", "sketch", "backend"), tol=1e-8,
                      spare_modes=2, memory=windows_memory)
    assert spec.problems({"windows": spec}) == []
    sizes = [windows_memory(n, k) for n, k in ((1024, 50), (1024, 200), (16384, 200))]
    assert all(isinstance(b, int) and b > 0 for b in sizes) and sizes[0] < sizes[1] < sizes[2]
    # the counts are certified as spectrum slicing certifies them: windows counts with pipeline.pencil's class
    assert modes_windows.ShiftedPencil is ShiftedPencil
    assert (PIVOT_RTOL, CERTIFY_FACTOR, N_PROBES, EDGE_SHIFTS) == (dos_methods.PIVOT_RTOL, dos_methods.CERTIFY_FACTOR,
                                                                   dos_methods.N_PROBES, dos_methods.EDGE_SHIFTS)


def test_empty_first_window(systems):
    """A first edge below the slowest rate leaves window 0 empty; the others still give the k slowest."""
    system, full = systems[1.0]
    res = windows(system, 12, edges=[0.5 * full[0], np.sqrt(full[12] * full[13])], seed=2)
    check_against_dense(system, full, res, 12, 1e-8)
    assert [w["count"] for w in res.info["windows"]] == [0, 13]


@pytest.mark.parametrize("n_windows", [1, 2])
def test_cluster_at_beta_zero(geometry, n_windows):
    """At beta = 0 without pre-stress every rate is 1 (S = tau0 K, eqn:beta0): a cluster, no gap for an edge.

    The cluster's edges certify that no rate lies below it and at least k in it.
    """
    system = linear_system(geometry, beta=0.0)
    res = windows(system, 10, n_windows=n_windows, seed=1)
    np.testing.assert_allclose(res.eigenrate, 1.0, rtol=1e-8)
    assert condensed_residual(system, res.eigenrate, res.vectors).max() <= 1e-8
    v = res.vectors
    gram = v.T @ system.condensed_damping() @ v
    d = np.sqrt(np.diag(gram))
    assert np.abs(gram / np.outer(d, d) - np.eye(10)).max() < 1e-6  # 10 independent modes of the cluster
    (window,) = res.info["windows"]
    assert window["cluster"] and window["found"] == 10
    assert window["count"] == res.info["counts"][-1] == system.n_condensed  # every rate is below 1 + 1e-6


def test_sphere_packing(packing_factory):
    """Spheres in d = 3 (N = 64, three rotations each condensed out): the same certificate."""
    system = linear_system(packing_factory(64, 1e-2, seed=1, dim=3), beta=1.0)
    full = dense(system, None).eigenrate
    check_against_dense(system, full, windows(system, 20, seed=0), 20, 1e-8)


@pytest.mark.parametrize("beta, k, maxiter", [(1.0, 20, 88), (100.0, 20, 88), (0.01, 30, 104)])
def test_first_window_stopped_by_maxiter_keeps_its_converged_prefix(systems, beta, k, maxiter):
    """Window 0 that has not converged its wanted pairs within maxiter (an error before): the slowest converged ones.

    Its edge goes in a gap among them, certified by the inertia count as for a converged window 0, and a
    later window finds the rest: the k slowest rates are still the dense ones.
    """
    system, full = systems[beta]
    res = windows(system, k, maxiter=maxiter, n_windows=1, seed=1)
    first = res.info["windows"][0]
    assert first["rescued"] == "prefix" and first["basis"] <= maxiter
    # fewer than the pairs it wanted: window 0 alone did not converge, as the ConvergenceError it raised before said
    assert first["found"] < first["wanted"] and first["found"] >= 1
    assert len(res.info["windows"]) == 2 and res.info["counts"][1] == first["count"] < k
    check_against_dense(system, full, res, k, 1e-8)


def test_first_window_goes_on_to_the_basis_of_all_k(systems, monkeypatch):
    """Without maxiter, window 0 short at its own limit goes on towards block-krylov's basis for k pairs, converges.

    (At most the basis windows_memory budgets for a window: 228 columns here, block-krylov's 240.)
    """
    system, full = systems[1.0]
    own_limit = modes_windows._window_limit
    calls = []

    def limit(count, block, n, maxiter):  # window 0's own limit (the first asked for) as small as 4 c
        calls.append(count)
        return min(own_limit(count, block, n, maxiter), 4 * count) if len(calls) == 1 else own_limit(
            count, block, n, maxiter)

    monkeypatch.setattr(modes_windows, "_window_limit", limit)
    res = windows(system, 40, n_windows=2, seed=1)
    first = res.info["windows"][0]
    assert first["rescued"] == "grown" and first["wanted"] == calls[0] == 22
    assert 4 * first["wanted"] < first["basis"] <= first["limit"] <= own_limit(40, 8, system.n_condensed, None)
    check_against_dense(system, full, res, 40, 1e-8)


def test_first_window_without_an_edge_says_so(systems):
    """Too few converged pairs for an edge: ConvergenceError naming no count (window 0 has no edge yet)."""
    system, _ = systems[1.0]
    with pytest.raises(ConvergenceError, match="no edge placed yet") as exc:
        windows(system, 20, maxiter=24, n_windows=1, seed=1)
    assert "inf" not in str(exc.value)
