"""Tests of block-krylov's inertia certificate (pipeline.modes_methods): no eigenrate below the k-th is missed.

The eigenrates of eqn:geneigprob below a shift are counted by Sylvester inertia, as the ``windows``
method counts its windows.
"""

from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from pipeline import modes_methods
from pipeline.errors import SolverError
from pipeline.gallery import jittered_network
from pipeline.matrices import linear_system
from pipeline.modes_methods import block_krylov, dense, inertia_certificate
from pipeline.pencil import ShiftedPencil


@pytest.fixture(scope="module", autouse=True)
def one_blas_thread():
    """Small blocks: BLAS threads only contend on a loaded machine."""
    with threadpool_limits(limits=1):
        yield


@pytest.fixture(scope="module")
def systems():
    """144 particles, z ~ 4.1 (near isostatic, slowest rate ~ 2e-7 at beta = 1): the system and its dense rates."""
    geometry = jittered_network(rows=12, seed=0)
    out = {}
    for beta in (0.01, 1.0, 100.0):
        system = linear_system(geometry, beta=beta)
        out[beta] = (system, dense(system, None).eigenrate)
    return out


@pytest.mark.parametrize("beta", [0.01, 1.0, 100.0])
@pytest.mark.parametrize("k", [12, 40])
def test_certificate_counts_k_and_only_adds_a_check(systems, beta, k):
    system, full = systems[beta]
    res = block_krylov(system, k, seed=1)
    cert = res.info["certificate"]
    assert cert["status"] == "certified" and cert["certified"]
    assert cert["count"] == cert["found"] == k
    # the shift lies between s_k and s_{k+1} of the dense spectrum, and the count agrees with it
    assert res.eigenrate[-1] < cert["shift"] < full[k]
    assert int(np.count_nonzero(full < cert["shift"])) == k
    assert cert["shift"] <= res.eigenrate[-1] * (1 + modes_methods.CERTIFY_MARGIN) * (1 + 1e-15)
    assert cert["factorizations"] >= 1 and cert["time"] > 0 and res.info["times"]["certificate"] > 0
    # the certificate only adds a check: the pairs are bit-identical without it
    plain = block_krylov(system, k, seed=1, certify=False)
    assert plain.info["certificate"] is None and "certificate" not in plain.info["times"]
    assert np.array_equal(plain.eigenrate, res.eigenrate) and np.array_equal(plain.vectors, res.vectors)
    assert plain.iterations == res.iterations
    # the dense rates' rounding, eps ||K|| / ||S||, is above 1e-8 of the slowest rates at beta = 100
    np.testing.assert_allclose(res.eigenrate, full[:k], rtol=1e-8, atol=1e-10 * full[k])


def test_cluster_at_s_k_is_certified_below_the_cluster():
    # beta = 0 without pre-stress: every rate is 1 / tau0, one cluster of all 2N' - 1 rates
    system = linear_system(jittered_network(rows=8, seed=0), beta=0.0)
    res = block_krylov(system, 6, seed=1)
    cert = res.info["certificate"]
    assert cert["status"] == "cluster" and cert["certified"]
    assert cert["cluster"]["count"] > cert["cluster"]["found"] == 6
    lower = cert["tries"][-1]
    assert lower["count"] == lower["found"] == 0 and lower["sigma"] < res.eigenrate.min()
    assert cert["count"] > cert["found"] == 6 and cert["shift"] > res.eigenrate.max()


def test_broken_rates_are_detected(systems):
    system, full = systems[1.0]
    k = 12
    rates = block_krylov(system, k, seed=1).eigenrate
    pencil = ShiftedPencil(system, "auto", np.random.default_rng(0))
    assert inertia_certificate(pencil, rates)["status"] == "certified"
    for broken in (rates[1:], np.delete(rates, 5)):  # a mode missed below s_k
        cert = inertia_certificate(pencil, broken, next_rate=full[k])
        assert cert["status"] == "missed" and not cert["certified"] and cert["count"] == cert["found"] + 1
    # the k-th rate replaced by a rate above s_{k+1}: s_k missed
    cert = inertia_certificate(pencil, np.r_[rates[:-1], 0.5 * (full[k] + full[k + 1])])
    assert cert["status"] == "missed" and not cert["certified"]
    # a mode counted twice: more rates below the shift than eigenrates
    cert = inertia_certificate(pencil, np.sort(np.r_[rates, rates[3]]))
    assert cert["status"] == "spurious" and cert["count"] == cert["found"] - 1


def _skipping_slowest(monkeypatch, only_for=None):
    """Make the Ritz extraction of block-krylov skip the slowest mode (for ``only_for`` wanted pairs, or always)."""
    wanted = modes_methods._wanted_ritz

    def skip(h, k):
        if only_for is not None and k != only_for:
            return wanted(h, k)
        mu, y = wanted(h, k + 1)
        return mu[1:], y[:, 1:]

    monkeypatch.setattr(modes_methods, "_wanted_ritz", skip)


def test_missed_mode_is_never_returned_silently(systems, monkeypatch):
    system, full = systems[1.0]
    k = 12
    _skipping_slowest(monkeypatch)
    # without the certificate the broken result comes back with every residual small
    broken = block_krylov(system, k, seed=1, certify=False)
    assert broken.info["condensed_residual"] < 1e-9
    np.testing.assert_allclose(broken.eigenrate, full[1:k + 1], rtol=1e-8)
    with pytest.raises(SolverError, match="inertia certificate failed .missed.: 13 eigenrates"):
        block_krylov(system, k, seed=1)


def test_missed_mode_is_found_by_iterating_on(systems, monkeypatch):
    system, full = systems[1.0]
    k = 12
    _skipping_slowest(monkeypatch, only_for=k)  # iterating on for 13 pairs finds the slowest again
    res = block_krylov(system, k, seed=1)
    cert = res.info["certificate"]
    assert cert["status"] == "certified" and cert["refined_pairs"] == 1 and cert["count"] == cert["found"] == k + 1
    np.testing.assert_allclose(res.eigenrate, full[:k], rtol=1e-8)
    assert res.eigenrate.shape == (k,) and res.vectors.shape == (system.n_condensed, k)


def test_certificate_in_three_dimensions(packing_factory):
    system = linear_system(packing_factory(64, 1e-2, seed=1, dim=3), beta=1.0)
    k = 10
    res = block_krylov(system, k, seed=1)
    cert = res.info["certificate"]
    assert cert["status"] == "certified" and cert["count"] == k
    full = dense(system, None).eigenrate
    assert full[k - 1] < cert["shift"] < full[k]


def test_certify_is_an_option_of_relaxational_modes(systems):
    from pipeline.modes import relaxational_modes

    system, full = systems[1.0]
    default = relaxational_modes(system, k=8, seed=1)
    assert default.method == "block-krylov" and default.info["certificate"]["status"] == "certified"
    plain = relaxational_modes(system, k=8, seed=1, options={"certify": False})
    assert plain.info["certificate"] is None
    assert np.array_equal(plain.eigenrate, default.eigenrate) and np.array_equal(plain.vectors, default.vectors)
