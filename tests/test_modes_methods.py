"""Tests of pipeline.modes_methods: the eigensolvers of eqn:geneigprob behind one signature."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.gallery import jittered_network
from pipeline.matrices import linear_system
from pipeline.modes import relaxational_modes
from pipeline.modes_methods import METHODS, EigenResult, dense, lobpcg, shift_invert


@pytest.fixture(scope="module")
def sparse_geometry():
    """144 particles, z ~ 4.1 (near isostatic, slowest rate ~ 2e-7): slow, strongly non-affine modes."""
    return jittered_network(rows=12, seed=0)


@pytest.mark.parametrize("beta", [1.0, 0.0])
def test_common_signature_and_registry(sparse_geometry, beta):
    assert METHODS == {"dense": dense, "lobpcg": lobpcg, "shift-invert": shift_invert}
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
    for name, solve in METHODS.items():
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


@pytest.mark.parametrize("method", ["shift-invert", "lobpcg"])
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
