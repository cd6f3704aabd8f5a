"""Tests of pipeline.linalg: the one sparse factorisation helper."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import pipeline.linalg
from pipeline.errors import InputError, SolverError
from pipeline.gallery import jittered_network
from pipeline.linalg import BACKENDS, Factorization, check_finite, factorize
from pipeline.matrices import linear_system


@pytest.fixture(scope="module")
def system():
    return linear_system(jittered_network(rows=8), beta=1.0)


def _residual(a, x, b):
    return np.linalg.norm(a @ x - b) / np.linalg.norm(b)


def test_real_and_complex_solves(system):
    k, b = system.stiffness.tocsc(), system.damping.tocsc()
    rng = np.random.default_rng(0)
    rhs = rng.normal(size=k.shape[0])
    real = factorize(k + 0.5 * b, "K + B/2")
    assert isinstance(real, Factorization) and real.backend in BACKENDS and real.backend == "superlu"
    assert real.ordering == "MMD_AT_PLUS_A" and real.shape == k.shape and real.dtype == np.float64
    assert _residual(k + 0.5 * b, real.solve(rhs), rhs) < 1e-12
    # several right-hand sides at once, column by column the same
    block = rng.normal(size=(k.shape[0], 3))
    x = real.solve(block)
    for c in range(3):
        np.testing.assert_array_equal(x[:, c], real.solve(np.ascontiguousarray(block[:, c])))
    # a complex right-hand side of a real factorisation: real and imaginary parts
    z = real.solve(rhs + 2j * rhs[::-1])
    np.testing.assert_array_equal(z.real, real.solve(rhs))
    np.testing.assert_array_equal(z.imag, real.solve(np.ascontiguousarray(2 * rhs[::-1])))
    # complex symmetric K + i omega B, no pivoting
    a = (k + 1j * 3.0 * b).tocsc()
    lu = factorize(a, "K + i omega B")
    assert lu.dtype.kind == "c"
    crhs = rhs + 1j * rng.normal(size=rhs.size)
    assert _residual(a, lu.solve(crhs), crhs) < 1e-12


def test_reused_order_gives_the_same_solution(system):
    k, b = system.stiffness.tocsc(), system.damping.tocsc()
    rhs = np.random.default_rng(1).normal(size=k.shape[0]) * (1 + 1j)
    first = factorize((k + 1j * b).tocsc(), "first")
    assert np.array_equal(np.sort(first.order), np.arange(k.shape[0]))
    other = (k + 1j * 7.0 * b).tocsc()  # same sparsity pattern
    reused = factorize(other, "reused", order=first.order)
    fresh = factorize(other, "fresh")
    assert reused.ordering == "NATURAL" and np.array_equal(reused.order, first.order)
    np.testing.assert_allclose(reused.solve(rhs), fresh.solve(rhs), rtol=1e-12, atol=0)
    assert _residual(other, reused.solve(rhs), rhs) < 1e-12


def test_orderings(system, monkeypatch):
    k = (system.stiffness + system.damping).tocsc()
    assert factorize(k, "K", ordering="COLAMD").ordering == "COLAMD"
    assert factorize(k, "K", ordering="NATURAL").ordering == "NATURAL"
    monkeypatch.setattr(pipeline.linalg, "COLAMD_ABOVE", 10)  # "auto" switches on size
    assert factorize(k, "K").ordering == "COLAMD"
    with pytest.raises(InputError, match="ordering"):
        factorize(k, "K", ordering="METIS")


def test_singular_matrix_is_an_error():
    a = sp.csc_matrix(np.array([[1.0, 1.0], [1.0, 1.0]]))
    with pytest.raises(SolverError, match=r"sparse LU of a rank-one matrix failed .*: the system is singular"):
        factorize(a, "a rank-one matrix")
    with pytest.raises(SolverError, match="no good"):
        factorize(a, "it", reason="no good")


def test_check_finite():
    x = np.ones(3)
    assert check_finite(x, "x") is x
    with pytest.raises(SolverError, match="non-finite"):
        check_finite(np.array([1.0, np.nan]), "a solve")
