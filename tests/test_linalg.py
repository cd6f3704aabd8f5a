"""Tests of pipeline.linalg: the one sparse factorisation helper."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

import pipeline.linalg
from kernels.ordering import elimination_tree, postorder
from pipeline.errors import InputError, SolverError
from pipeline.gallery import jittered_network
from pipeline.linalg import Factorization, available_backends, check_finite, default_backend, factorize, use_backend
from pipeline.matrices import linear_system
from pipeline.modes_methods import shift_invert
from pipeline.response import high_frequency_limits, quasistatic_limits
from pipeline.response_methods import direct, krylov

needs_qdldl = pytest.mark.skipif("qdldl" not in available_backends(), reason="qdldl is not installed")


@pytest.fixture(scope="module")
def system():
    return linear_system(jittered_network(rows=8), beta=1.0)


def _residual(a, x, b):
    return np.linalg.norm(a @ x - b) / np.linalg.norm(b)


def _close(x, y):
    np.testing.assert_allclose(x, y, rtol=0, atol=1e-12 * np.abs(y).max())


INSTALLED = available_backends()


@pytest.mark.parametrize("backend", INSTALLED)
def test_real_solves_of_every_installed_backend_agree_with_superlu(system, backend):
    k, b = system.stiffness.tocsc(), system.damping.tocsc()
    a = (k + 0.5 * b).tocsc()
    rng = np.random.default_rng(0)
    rhs = rng.normal(size=k.shape[0])
    real = factorize(a, "K + B/2", backend=backend)
    assert isinstance(real, Factorization) and real.backend == backend and real.fallback_reason == ""
    assert real.shape == k.shape and real.dtype == np.float64
    assert _residual(a, real.solve(rhs), rhs) < 1e-12
    reference = factorize(a, "K + B/2", backend="superlu").solve(rhs)
    np.testing.assert_allclose(real.solve(rhs), reference, rtol=1e-10, atol=1e-12 * np.abs(reference).max())
    # several right-hand sides at once: column by column the same
    block = rng.normal(size=(k.shape[0], 3))
    x = real.solve(block)
    for c in range(3):
        _close(x[:, c], real.solve(np.ascontiguousarray(block[:, c])))
    # a complex right-hand side of a real factorisation: its real and imaginary parts
    z = real.solve(rhs + 2j * rhs[::-1])
    _close(z.real, real.solve(rhs))
    _close(z.imag, real.solve(np.ascontiguousarray(2 * rhs[::-1])))
    # the analysis serves another matrix of the same pattern
    other = (k + 7.0 * b).tocsc()
    again = real.analysis.factorize(other)
    assert again.backend == backend and _residual(other, again.solve(rhs), rhs) < 1e-12


def test_complex_symmetric_matrices_go_to_superlu_without_pivoting(system):
    k, b = system.stiffness.tocsc(), system.damping.tocsc()
    a = (k + 1j * 3.0 * b).tocsc()
    lu = factorize(a, "K + i omega B")
    assert lu.dtype.kind == "c" and lu.backend == "superlu"
    rhs = np.random.default_rng(1).normal(size=(k.shape[0], 2)) * (1 + 1j)
    assert _residual(a, lu.solve(rhs), rhs) < 1e-12
    other = (k + 1j * 7.0 * b).tocsc()  # same sparsity pattern: the analysis is reused
    reused = factorize(other, "reused", analysis=lu.analysis)
    fresh = factorize(other, "fresh")
    assert reused.analysis is lu.analysis
    np.testing.assert_allclose(reused.solve(rhs), fresh.solve(rhs), rtol=1e-12, atol=0)


def test_superlu_orderings_and_postorder_keep_the_minimum_degree_fill(system):
    a = (system.stiffness + system.damping).tocsc()
    rhs = np.random.default_rng(2).normal(size=a.shape[0])
    ref = spla.splu(a, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    lu = factorize(a, "K + B", backend="superlu")
    assert lu.ordering == "MMD_AT_PLUS_A+postorder"
    # the postorder is an equivalent reordering of the elimination tree: the same fill as SuperLU's own MMD
    assert lu._factor.L.nnz + lu._factor.U.nnz == ref.L.nnz + ref.U.nnz
    for ordering in ("COLAMD", "NATURAL"):
        other = factorize(a, "K + B", backend="superlu", ordering=ordering)
        assert other.ordering.startswith(ordering)
        np.testing.assert_allclose(other.solve(rhs), lu.solve(rhs), rtol=1e-10, atol=0)
    with pytest.raises(InputError, match="ordering"):
        factorize(a, "K", ordering="METIS")
    with pytest.raises(InputError, match="backend"):
        factorize(a, "K", backend="umfpack")


def test_postorder_is_a_postorder_of_the_elimination_tree():
    a = sp.random(40, 40, density=0.08, random_state=3)
    a = (a + a.T + sp.eye(40)).tocsc()
    parent = elimination_tree(a.indptr.astype(np.int64), a.indices.astype(np.int64), 40)
    # the parent of a column is the first row below the diagonal of its Cholesky factor column
    chol = np.linalg.cholesky((a + 40 * sp.eye(40)).toarray())
    for j in range(40):
        below = np.flatnonzero(np.abs(chol[j + 1:, j]) > 0)
        assert parent[j] == (j + 1 + below[0] if below.size else -1)
    post = postorder(parent)
    assert np.array_equal(np.sort(post), np.arange(40))
    rank = np.empty(40, int)
    rank[post] = np.arange(40)
    assert all(rank[j] < rank[parent[j]] for j in range(40) if parent[j] >= 0)  # children first


@pytest.mark.parametrize("backend", [b for b in INSTALLED if b not in ("superlu", "qdldl")])
def test_indefinite_matrix_falls_back_to_superlu(backend):
    a = sp.csc_matrix(np.array([[2.0, 1.0, 0.0], [1.0, -3.0, 1.0], [0.0, 1.0, 2.0]]))
    f = factorize(a, "an indefinite matrix", backend=backend)
    assert f.backend == "superlu" and "not positive definite" in f.fallback_reason
    rhs = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(a @ f.solve(rhs), rhs, rtol=1e-13)


def test_missing_backend_falls_back_without_error(system, monkeypatch):
    a = (system.stiffness + system.damping).tocsc()
    optional = [name for name in pipeline.linalg.BACKENDS if name != "superlu"]
    for name in optional:  # the import of every optional backend fails
        monkeypatch.setitem(pipeline.linalg.BACKENDS, name, f"jamrheo_missing_{name}")
    assert available_backends() == ("superlu",)
    monkeypatch.setattr(pipeline.linalg, "SMALL_BELOW", 10)
    for backend in ("auto", *optional):
        f = factorize(a, "K + B", backend=backend)
        assert f.backend == "superlu"
        rhs = np.ones(a.shape[0])
        assert _residual(a, f.solve(rhs), rhs) < 1e-12


def test_default_backend_from_context_and_environment(system, monkeypatch):
    a = (system.stiffness + system.damping).tocsc()
    assert a.shape[0] < pipeline.linalg.SMALL_BELOW and factorize(a, "K + B").backend == "superlu"  # small: superlu
    monkeypatch.setattr(pipeline.linalg, "SMALL_BELOW", 10)
    assert factorize(a, "K + B").backend == INSTALLED[0]  # the first installed of the preference list
    with use_backend("superlu"):
        assert default_backend() == "superlu" and factorize(a, "K + B").backend == "superlu"
    monkeypatch.setenv("JAMRHEO_LINALG_BACKEND", "superlu")
    assert factorize(a, "K + B").backend == "superlu"
    monkeypatch.setenv("JAMRHEO_LINALG_BACKEND", "lapack")
    with pytest.raises(InputError, match="lapack"):
        factorize(a, "K + B")


@pytest.mark.parametrize("backend", INSTALLED)
def test_singular_matrix_is_an_error(backend):
    a = sp.csc_matrix(np.array([[1.0, 1.0], [1.0, 1.0]]))
    with pytest.raises(SolverError, match=r"factorisation of a rank-one matrix failed .*: the system is singular"):
        factorize(a, "a rank-one matrix", backend=backend)
    with pytest.raises(SolverError, match="no good"):
        factorize(a, "it", reason="no good", backend=backend)


@pytest.mark.parametrize("backend", INSTALLED)
def test_krylov_gstar_of_every_backend_agrees_with_direct_and_records_it(system, backend):
    omega = np.geomspace(1e-4, 1e2, 12)
    ref = direct(system, omega)
    assert ref.info["backend"] == "superlu"
    with use_backend(backend):
        res = krylov(system, omega, tol=1e-10)
    assert res.info["backend"] == backend and np.all(res.converged)
    assert np.max(np.abs(res.modulus - ref.modulus) / np.abs(ref.modulus)) < 1e-8


def test_check_finite():
    x = np.ones(3)
    assert check_finite(x, "x") is x
    with pytest.raises(SolverError, match="non-finite"):
        check_finite(np.array([1.0, np.nan]), "a solve")


def test_system_factorizations_are_made_once_and_shared(system):
    fresh = linear_system(jittered_network(rows=8), beta=1.0)
    nd = fresh.n_displacement
    g0, eta0 = quasistatic_limits(fresh)  # factorises K_uu and B_phi,phi
    assert set(fresh.factors) == {"K_uu", "B_phi_phi"}
    k_uu = fresh.factors["K_uu"]
    shift_invert(fresh, 4)  # shift-invert reuses the quasistatic limit's K_uu
    assert fresh.factorization("K_uu") is k_uu and set(fresh.factors) == {"K_uu", "B_phi_phi"}
    rhs = fresh.stiffness_strain[:nd]
    assert _residual(fresh.stiffness[:nd, :nd], k_uu.solve(rhs), rhs) < 1e-12
    high_frequency_limits(fresh)
    b = fresh.factorization("B")
    assert _residual(fresh.damping, b.solve(fresh.damping_strain), fresh.damping_strain) < 1e-12
    # the shared factors give the same limits as a system that factorises afresh
    assert quasistatic_limits(linear_system(jittered_network(rows=8), beta=1.0)) == pytest.approx((g0, eta0), rel=1e-12)
    with pytest.raises(InputError, match="unknown block"):
        fresh.factorization("K")
    with pytest.raises(InputError, match="unknown block"):
        linear_system(jittered_network(rows=8), beta=0.0).factorization("B_phi_phi")


@pytest.mark.parametrize("order", ["F", "C"])
def test_basis_products_agree_with_numpy_and_update_in_place(order):
    rng = np.random.default_rng(3)
    v = np.asfortranarray(rng.standard_normal((500, 40)))
    w = np.asarray(rng.standard_normal((500, 3)), order=order)
    c = np.asfortranarray(rng.standard_normal((40, 3)))
    np.testing.assert_allclose(pipeline.linalg.tdot(v, w), v.T @ w, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(pipeline.linalg.gemm(v, c), v @ c, rtol=1e-13, atol=1e-12)
    expect = w - v @ c
    out = pipeline.linalg.gemm_sub(w, v, c)
    np.testing.assert_allclose(out, expect, rtol=1e-13, atol=1e-12)
    assert out is w  # in place in either order (one dgemm into a Fortran w)


def test_python_elimination_tree_and_postorder_are_the_kernels(packing_factory):
    """Below PYTHON_ORDERING_MAX_N the postorder comes from Python: the kernels' tree and order, exactly."""
    import pipeline.linalg as pl
    from pipeline.matrices import linear_system

    system = linear_system(packing_factory(128, 1e-3, seed=2), beta=1.0)
    rng = np.random.default_rng(5)
    for a in ((system.stiffness + system.damping).tocsc(), (sp.random(60, 60, density=0.05, random_state=4)
                                                              + sp.eye(60)).tocsc()):
        order = rng.permutation(a.shape[0])
        p = a[order][:, order]
        p = (p + p.T).tocsc()
        p.sort_indices()
        args = (p.indptr.astype(np.int64), p.indices.astype(np.int64), p.shape[0])
        parent = elimination_tree(*args)
        np.testing.assert_array_equal(pl._elimination_tree_python(*args), parent)
        np.testing.assert_array_equal(pl._postorder_python(parent), postorder(parent))
        assert (parent == -1).sum() >= 1 and a.shape[0] <= pl.PYTHON_ORDERING_MAX_N


# ----------------------------------------------------------------------------------------------
# qdldl: LDL^T without pivoting (AMD order), by name only


@pytest.fixture(scope="module")
def jammed(packing_factory):
    """The bordered interior K and B of a small jammed packing (the matrices of krylov and of slicing)."""
    system = linear_system(packing_factory(128, 1e-3, seed=1), beta=1.0)
    return system, system.stiffness.tocsc(), system.damping.tocsc()


def _probe_residual(a, f, rng, k=2):
    b = rng.standard_normal((a.shape[0], k))
    x = f.solve(b)
    return float(np.max(np.linalg.norm(a @ x - b, axis=0) / np.linalg.norm(b, axis=0)))


@needs_qdldl
def test_qdldl_solves_of_k_plus_sigma_b_agree_with_superlu_to_round_off(jammed):
    system, k, b = jammed
    rng = np.random.default_rng(7)
    rhs = rng.standard_normal((k.shape[0], 3))
    analysis = None
    for sigma in (1e-6, 1e-3, 1.0, 1e2):
        a = (k + sigma * b).tocsc()
        f = factorize(a, "K + sigma B", backend="qdldl", analysis=analysis)
        analysis = f.analysis
        assert f.backend == "qdldl" and f.fallback_reason == "" and f.ordering == "AMD"
        assert f.positive_definite and f.inertia() == (0, 0, a.shape[0])
        x, ref = f.solve(rhs), factorize(a, "K + sigma B", backend="superlu").solve(rhs)
        assert _residual(a, x, rhs) < 1e-12
        np.testing.assert_allclose(x, ref, rtol=0, atol=1e-10 * np.abs(ref).max())


@needs_qdldl
def test_qdldl_refuses_complex_matrices_and_auto_never_takes_it(jammed, monkeypatch):
    system, k, b = jammed
    a = (k + 1j * 0.3 * b).tocsc()
    lu = factorize(a, "K + i omega B", backend="qdldl")  # complex: resolved to superlu before any QDLDL call
    assert lu.backend == "superlu" and lu.dtype.kind == "c"
    rhs = np.ones(a.shape[0]) * (1 + 1j)
    assert _residual(a, lu.solve(rhs), rhs) < 1e-12
    real = factorize((k + 0.3 * b).tocsc(), "K + sigma B", backend="qdldl")
    with pytest.raises(InputError, match="qdldl backend factorises real matrices only"):
        real.analysis.factorize(a)
    monkeypatch.setattr(pipeline.linalg, "SMALL_BELOW", 10)
    assert "qdldl" in pipeline.linalg.BY_NAME_ONLY and "qdldl" not in pipeline.linalg.PREFERENCE
    assert factorize((k + 0.3 * b).tocsc(), "K + sigma B").backend != "qdldl"
    assert factorize((k - 0.3 * b).tocsc(), "K - sigma B", indefinite=True).backend != "qdldl"
    with use_backend("qdldl"):
        assert factorize((k + 0.3 * b).tocsc(), "K + sigma B").backend == "qdldl"


@needs_qdldl
def test_qdldl_zero_tiny_and_overflowed_pivots_go_to_superlu():
    # an exactly zero pivot in any order (singular), and a zero diagonal that needs a row swap
    for m in ([[1.0, 1.0], [1.0, 1.0]], [[0.0, 1.0], [1.0, 0.0]]):
        a = sp.csc_matrix(np.array(m))
        try:
            f = factorize(a, "a matrix", backend="qdldl")
        except SolverError as exc:  # superlu: singular
            assert "sparse LU" in str(exc)
        else:  # superlu pivoted: right solve, no inertia (a row swap)
            assert f.backend == "superlu" and "structurally zero" in f.fallback_reason
            np.testing.assert_allclose(a @ f.solve([1.0, 2.0]), [1.0, 2.0], rtol=1e-14)
            with pytest.raises(SolverError, match="swapped"):
                f.inertia()
    # a tiny pivot that overflows the next one (1 / 5e-324 = inf): QDLDL says nothing, its probe solve does
    a = sp.csc_matrix(np.array([[5e-324, 1.0, 0.0], [1.0, 1.0, 1.0], [0.0, 1.0, 3.0]]))
    f = factorize(a, "an overflowing elimination", backend="qdldl")
    assert f.backend == "superlu" and "backward error" in f.fallback_reason
    # growth from a small pivot: 1e-14, then 1 - 1e14 (backward error ~1e-4, 1e-16 with pivoting)
    a = sp.csc_matrix(np.array([[1e-14, 1.0, 0.0], [1.0, 1.0, 1.0], [0.0, 1.0, 3.0]]))
    f = factorize(a, "a grown elimination", backend="qdldl")
    assert f.backend == "superlu" and "cannot be factorised by LDL^T" in f.fallback_reason
    assert "backward error" in f.fallback_reason


def _pencil_counts(k, b, sigma, backend):
    """neg(K - sigma B) on the interior block, from ``backend``'s LDL^T (pivots below 1e-12 of their row refused)."""
    from pipeline.dos_methods import PIVOT_RTOL

    a = (k - sigma * b).tocsc()
    f = factorize(a, "K - sigma B", backend=backend, indefinite=True)
    assert f.backend == backend, f.fallback_reason
    neg, zero, pos = f.inertia(rtol=PIVOT_RTOL)
    return (neg, zero, pos), _probe_residual(a, f, np.random.default_rng(3))


@needs_qdldl
def test_qdldl_inertia_of_k_minus_sigma_b_equals_superlu_pardiso_and_dense(jammed):
    """Sylvester's counts of the indefinite pencil: QDLDL's pivots against SuperLU's, PARDISO's, eigvalsh."""
    _, k, b = jammed
    backends = [name for name in ("superlu", "pardiso") if name in INSTALLED]
    for sigma in (1e-4, 3e-3, 0.05, 0.7, 3.0, 20.0):
        m = (k - sigma * b).toarray()
        exact = int(np.count_nonzero(np.linalg.eigvalsh(m) < 0))
        counts, residual = _pencil_counts(k, b, sigma, "qdldl")
        assert counts[1] == 0 and counts[0] == exact, (sigma, counts, exact)
        assert residual < 1e-9, (sigma, residual)  # the probes of a certified count: M x = b to round-off
        for other in backends:
            assert _pencil_counts(k, b, sigma, other)[0] == counts, (sigma, other)


@needs_qdldl
def test_slicing_with_qdldl_counts_the_dense_histogram(jammed):
    """Spectrum slicing with QDLDL (by name, through use_backend) certifies the same counts as dense and SuperLU."""
    from pipeline.dos import dos_counts, dos_edges

    system = jammed[0]
    # no edge at 1: the model's degenerate rate s = 1/tau0 (pipeline.dos), split by rounding in the dense count
    edges = dos_edges(3e-6, 3e1, 7)
    dense = dos_counts(system, edges, method="dense")
    ref = dos_counts(system, edges, method="slicing", backend="superlu")
    with use_backend("qdldl"):
        res = dos_counts(system, edges, method="slicing", backend="auto")
    assert res.info["backend"] == "qdldl"
    named = dos_counts(system, edges, method="slicing", backend="qdldl")   # by name as well
    assert named.info["backend"] == "qdldl"
    np.testing.assert_array_equal(named.count, res.count)
    np.testing.assert_array_equal(res.count, dense.count)
    np.testing.assert_array_equal(res.count, ref.count)
    assert res.info["worst_probe_residual"] < 1e-9
