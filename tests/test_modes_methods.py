"""Tests of pipeline.modes_methods: the eigensolvers of eqn:geneigprob behind one signature."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from pipeline.errors import ConvergenceError, InputError, JamrheoWarning, SolverError
from pipeline.gallery import jittered_network
from pipeline.matrices import linear_system
from pipeline.modes import relaxational_modes
from pipeline.modes_methods import METHODS, EigenResult, block_krylov, dense, lobpcg, shift_invert
from pipeline.modes_windows import windows


@pytest.fixture(scope="module")
def sparse_geometry():
    """144 particles, z ~ 4.1 (near isostatic, slowest rate ~ 2e-7): slow, strongly non-affine modes."""
    return jittered_network(rows=12, seed=0)


@pytest.mark.parametrize("beta", [1.0, 0.0])
def test_common_signature_and_registry(sparse_geometry, beta):
    assert {name: spec.function for name, spec in METHODS.items()} == {
        "dense": dense, "lobpcg": lobpcg, "shift-invert": shift_invert, "block-krylov": block_krylov,
        "windows": windows}
    system = linear_system(sparse_geometry, beta=beta)
    full = dense(system, None, tol=1e-8)
    assert isinstance(full, EigenResult) and full.method == "dense" and full.iterations == 0
    assert full.eigenrate.shape == (system.n_condensed,) and full.vectors.shape == (system.n_condensed,) * 2
    assert np.all(np.diff(full.eigenrate) >= 0)
    # dense eigenvectors are S-normalised: V^T S V = 1, V^T K V = diag(s)
    s = system.condensed_damping()
    kc = system.condensed_stiffness().toarray()
    v = full.vectors
    assert np.abs(v.T @ s @ v - np.eye(v.shape[1])).max() < 1e-9
    assert np.abs(v.T @ kc @ v - np.diag(full.eigenrate)).max() < 1e-9 * full.eigenrate.max()
    k = 6
    for name, solve in ((name, spec.function) for name, spec in METHODS.items()):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            res = solve(system, k, tol=1e-8, maxiter=None, seed=1)
        assert res.method == name and res.eigenrate.shape == (k,) and res.vectors.shape == (system.n_condensed, k)
        assert np.abs(res.eigenrate / full.eigenrate[:k] - 1).max() < 1e-7, name
        # the pencil's relative residual with the condensed matrices
        kv, sv = kc @ res.vectors, s @ res.vectors
        rel = np.linalg.norm(kv - sv * res.eigenrate, axis=0) / (
            np.linalg.norm(kv, axis=0) + np.abs(res.eigenrate) * np.linalg.norm(sv, axis=0))
        assert rel.max() < 1e-7, name
    assert shift_invert(system, k, tol=1e-8, ncv=40).info["ncv"] == 40
    info = dense(system, 3, driver="gv").info
    assert info["driver"] == "gv"
    assert info["backend"] == (system.factorization("B_phi_phi").backend if beta else "")


def test_lobpcg_block_too_large(sparse_geometry):
    system = linear_system(sparse_geometry, beta=1.0)
    with pytest.raises(InputError, match="dense"):
        lobpcg(system, system.n_condensed // 3, tol=1e-8)


@pytest.mark.parametrize("method", ["shift-invert", "lobpcg", "block-krylov"])
@pytest.mark.parametrize("beta", [1.0, 1e-3])
def test_sparse_eigensolvers_agree_with_dense(sparse_geometry, method, beta):
    system = linear_system(sparse_geometry, beta=beta)
    dense = relaxational_modes(system)
    k = 12
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # scipy's lobpcg warnings must not leak
        sparse = relaxational_modes(system, k=k, method=method, seed=1)
    assert sparse.method == method and len(sparse) == k
    ref = dense.eigenrate[:k]
    assert np.abs(sparse.eigenrate / ref - 1).max() < 1e-8
    assert sparse.residual.max() < 1e-8
    # same modes: couplings agree (non-degenerate slow modes, sign fixed by v_gamma >= 0)
    np.testing.assert_allclose(np.abs(sparse.shear_coupling), np.abs(dense.shear_coupling[:k]),
                               rtol=1e-5, atol=1e-6 * np.abs(dense.shear_coupling[:k]).max())


# ----------------------------------------------------------------------------- block-krylov


def _condensed_residual(system, rates, vectors):
    s = system.condensed_damping()
    kc = system.condensed_stiffness().toarray()
    kv, sv = kc @ vectors, s @ vectors
    scale = np.linalg.norm(kv, axis=0) + np.abs(rates) * np.linalg.norm(sv, axis=0)
    return np.linalg.norm(kv - sv * rates, axis=0) / scale


@pytest.fixture(scope="module")
def jammed_system(packing_factory):
    """A real jammed packing, N = 256 at p = 1e-3 (condensed size ~ 480)."""
    return linear_system(packing_factory(256, 1e-3, seed=3), beta=1.0)


@pytest.mark.parametrize("block", [8, 16])
def test_block_krylov_matches_dense_on_a_jammed_packing(jammed_system, block):
    system = jammed_system
    full = dense(system, None)
    k = 60
    res = block_krylov(system, k, tol=1e-8, seed=2, block=block)
    assert res.method == "block-krylov" and res.eigenrate.shape == (k,) and np.all(np.diff(res.eigenrate) >= 0)
    np.testing.assert_allclose(res.eigenrate, full.eigenrate[:k], rtol=1e-10)
    true = _condensed_residual(system, res.eigenrate, res.vectors)
    assert true.max() < 1e-9
    # the reported residuals are the true ones, and the estimate (Krylov part or rounding floor) is honest
    assert res.info["condensed_residual"] == pytest.approx(true.max(), rel=1e-3)
    assert res.info["refined"] or true.max() <= 10 * res.info["estimated_residual"] <= 1e-8
    # iterations are operator applications: the basis plus the refined pairs
    assert res.iterations == res.info["basis"] + res.info["refined"]
    # the same seed gives the same pairs; the vectors are S-orthogonal
    again = block_krylov(system, k, tol=1e-8, seed=2, block=block)
    np.testing.assert_array_equal(again.eigenrate, res.eigenrate)
    s = system.condensed_damping()
    gram = res.vectors.T @ s @ res.vectors
    d = np.sqrt(np.diag(gram))
    assert np.abs(gram / np.outer(d, d) - np.eye(k)).max() < 1e-8


def test_block_krylov_estimate_is_honest(jammed_system, sparse_geometry):
    """Stopped on its estimate at a loose tolerance, the true residual is of the estimated size."""
    # near-isostatic network: stops at an estimate <= 1e-4 while the Krylov residual dominates
    system = linear_system(sparse_geometry, beta=1.0)
    res = block_krylov(system, 40, tol=1e-2, seed=0, block=8)
    true = _condensed_residual(system, res.eigenrate, res.vectors).max()
    est = res.info["estimated_residual"]
    assert res.info["refined"] == 0 and 1e-8 < true <= 1e-4
    assert est / 3 <= true <= 3 * est
    # jammed packing: the rounding floor of the slowest rates dominates, and is estimated too
    res = block_krylov(jammed_system, 40, tol=1e-2, seed=0, block=8)
    true = _condensed_residual(jammed_system, res.eigenrate, res.vectors).max()
    est = res.info["estimated_residual"]
    assert res.info["refined"] == 0 and est / 10 <= true <= 10 * est


@pytest.mark.parametrize("beta", [1.0, 1e-3, 0.0])
def test_block_krylov_k_at_the_limits(sparse_geometry, beta):
    """At the limits: k = 1, a block larger than needed, k = 2N' - 1 (the basis spans the whole space)."""
    system = linear_system(sparse_geometry, beta=beta)
    n = system.n_condensed
    full = dense(system, None)
    for k, block in [(1, 1), (1, 32), (n - 1, 32), (n, 24)]:
        res = block_krylov(system, k, tol=1e-8, seed=1, block=block)
        assert res.eigenrate.shape == (k,)
        # dense (backward stable) knows each rate to a few eps times the largest rate (~1): the slowest
        # here (~2e-7) only to ~3e-9 relative with one BLAS thread (7e-16 absolute), 3e-10 with two
        floor = 10 * np.finfo(float).eps * full.eigenrate[-1]
        np.testing.assert_allclose(res.eigenrate, full.eigenrate[:k], rtol=2e-9, atol=floor)
        assert _condensed_residual(system, res.eigenrate, res.vectors).max() < 2e-9
        if k >= n - 1:
            assert res.info["basis"] == n


def test_block_krylov_beta_zero_degenerate_rates(packing_factory):
    """At beta = 0 (no rotations, S = tau0 K, every rate 1/tau0) the first block is exactly invariant."""
    system = linear_system(packing_factory(64, 1e-2, seed=1), beta=0.0)
    assert system.n_rotation == 0
    res = block_krylov(system, 20, tol=1e-8, seed=0, block=8)
    full = dense(system, None)
    np.testing.assert_allclose(res.eigenrate, full.eigenrate[:20], rtol=1e-9)
    np.testing.assert_allclose(res.eigenrate, res.eigenrate[0], rtol=1e-9)
    assert _condensed_residual(system, res.eigenrate, res.vectors).max() < 1e-9
    modes = relaxational_modes(system, k=20, method="block-krylov")
    assert modes.residual.max() < 1e-8


def test_block_krylov_failures(sparse_geometry):
    system = linear_system(sparse_geometry, beta=1.0)
    with pytest.raises(ConvergenceError, match="block-krylov did not converge.*maxiter"):
        block_krylov(system, 20, tol=1e-12, maxiter=40, block=8)
    with pytest.raises(ConvergenceError, match="block-krylov"):  # through the caller, the same error
        relaxational_modes(system, k=20, method="block-krylov", maxiter=40)
    with pytest.raises(InputError, match="maxiter"):
        block_krylov(system, 20, maxiter=10)
    with pytest.raises(InputError, match="block"):
        block_krylov(system, 5, block=0)
    # singular K (the stiffness of one contact network dropped): a SolverError, never pairs
    floppy = dataclasses.replace(system, stiffness=system.stiffness * 0.0, factors={})
    with pytest.raises(SolverError):
        block_krylov(floppy, 5)


def test_block_krylov_unstable_packing_smallest_abs_rates(sparse_geometry):
    """K indefinite (pre-stress, overloaded forces): the rates of smallest |s|, as shift-invert."""
    loaded = dataclasses.replace(sparse_geometry, force=100 * sparse_geometry.force)
    system = linear_system(loaded, beta=1.0, prestress=True)
    full = dense(system, None).eigenrate
    ref = np.sort(full[np.argsort(np.abs(full))[:8]])
    res = block_krylov(system, 8, tol=1e-8, seed=0, block=4)
    assert res.eigenrate.min() < 0
    np.testing.assert_allclose(res.eigenrate, ref, rtol=1e-8)
    with pytest.warns(JamrheoWarning, match="unstable"):
        relaxational_modes(system, k=8, method="block-krylov")


@pytest.mark.parametrize("k", [60, 120])
def test_block_krylov_partial_reorthogonalisation(jammed_system, k):
    """Skipping the test after two orthogonalised blocks changes neither the rates nor the residuals."""
    system = jammed_system
    full = dense(system, None).eigenrate[:k]
    runs = {skip: block_krylov(system, k, tol=1e-8, seed=2, block=8, skip=skip) for skip in (True, False)}
    assert runs[False].info["skipped_tests"] == 0 and runs[True].info["skipped_tests"] > 0
    for res in runs.values():
        np.testing.assert_allclose(res.eigenrate, full, rtol=1e-10)
        assert _condensed_residual(system, res.eigenrate, res.vectors).max() < 1e-9
        # the untested blocks did not cost the Ritz vectors their S-orthogonality
        s = system.condensed_damping()
        gram = res.vectors.T @ s @ res.vectors
        d = np.sqrt(np.diag(gram))
        assert np.abs(gram / np.outer(d, d) - np.eye(k)).max() < 1e-8
