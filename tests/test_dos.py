"""D(s) from bin counts (pipeline.dos): spectrum slicing against the dense spectrum, bin by bin.

The reference is the spectrum of :func:`pipeline.modes.relaxational_modes` (dense, all modes):
slicing must give the same count in every bin, the same numbers below and above the range and
the same total. Bin edges avoid s = 1 (the degenerate rate 1/tau0 of the modes without sliding
at any contact: there the dense histogram splits the cluster by rounding), except in the test
that puts an edge there on purpose.
"""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import numpy as np
import pytest
import scipy.sparse as sp
import xarray as xr

from pipeline.datasets import density_of_states
from pipeline.dos import (
    AUTO_DENSE_BELOW,
    DOS_METHODS,
    check_dos_request,
    dos_counts,
    dos_dataset,
    dos_edges,
    probe_covariance_operator,
    slq_counts,
)
from pipeline.errors import InputError, JamrheoWarning, SolverError
from pipeline.linalg import available_backends, factorize
from pipeline.matrices import RotationCondensation, linear_system
from pipeline.modes import relaxational_modes
from pipeline.packing_io import write_packing

#: log-spaced edges from 1e-7 to 20 (no edge at 1: 7 * 40 / log10(2e8) is not an integer)
EDGES = dos_edges(1e-7, 20.0, 40)


def _counted(system, edges, method):
    """dos_counts with its JamrheoWarning recorded: (result, [messages])."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", JamrheoWarning)
        result = dos_counts(system, edges, method=method)
    return result, [str(w.message) for w in caught if issubclass(w.category, JamrheoWarning)]


def _spectrum(system):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", JamrheoWarning)  # an unstable pre-stressed packing
        return relaxational_modes(system, method="dense").eigenrate


def _assert_same_counts(result, rates, edges):
    np.testing.assert_array_equal(result.count, np.histogram(rates, bins=edges)[0])
    assert result.n_modes == rates.size
    assert result.info["n_below"] == np.count_nonzero(rates < edges[0])
    assert result.info["n_above"] == np.count_nonzero(rates > edges[-1])
    assert result.count.sum() + result.info["n_below"] + result.info["n_above"] == rates.size
    np.testing.assert_array_equal(result.count_error, 0.0)


@pytest.mark.parametrize("n, pressure", [(64, 1e-2), (128, 1e-3), (256, 1e-4)])
@pytest.mark.parametrize("beta", [0.0, 1.0, 10.0])
@pytest.mark.parametrize("prestress", [False, True])
def test_slicing_counts_equal_the_dense_spectrum_in_every_bin(packing_factory, n, pressure, beta, prestress):
    system = linear_system(packing_factory(n, pressure, seed=2), beta=beta, prestress=prestress)
    rates = _spectrum(system)
    results = {}
    for method in ("slicing", "dense"):
        result, warned = _counted(system, EDGES, method)
        assert result.method == method
        _assert_same_counts(result, rates, EDGES)
        outside = result.info["n_below"] + result.info["n_above"]
        assert bool(warned) == bool(outside), warned  # warned exactly when modes fall outside
        results[method] = result
    sliced = results["slicing"]  # the counts checked above (a second slicing run is the same deterministic run)
    assert sliced.info["backend"] == "superlu"
    assert sliced.info["n_factorizations"] >= EDGES.size + 1  # every edge and the damping check


@pytest.mark.skipif("pardiso" not in available_backends(), reason="pypardiso (MKL PARDISO) not installed")
@pytest.mark.parametrize("beta, prestress", [(0.0, True), (1.0, False), (10.0, True)])
def test_slicing_with_pardiso_counts_as_superlu_and_dense(packing_factory, beta, prestress):
    system = linear_system(packing_factory(256, 1e-4, seed=2), beta=beta, prestress=prestress)
    rates = _spectrum(system)
    result, _ = _counted_with(system, EDGES, backend="pardiso")
    assert result.info["backend"] == "pardiso"
    _assert_same_counts(result, rates, EDGES)


def _counted_with(system, edges, **options):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", JamrheoWarning)
        result = dos_counts(system, edges, method="slicing", **options)
    return result, [str(w.message) for w in caught]


@pytest.mark.slow  # N = 1024
def test_slicing_counts_equal_dense_at_n1024(packing_factory):
    system = linear_system(packing_factory(1024, 1e-2, seed=0), beta=1.0)
    edges = dos_edges(1e-7, 20.0, 30)
    dense = dos_counts(system, edges, method="dense")
    sliced = dos_counts(system, edges, method="slicing")
    np.testing.assert_array_equal(sliced.count, dense.count)
    assert sliced.n_modes == dense.n_modes == 2 * system.n_particles - 1


def test_slicing_counts_below_a_range_that_cuts_the_spectrum(packing_factory):
    system = linear_system(packing_factory(128, 1e-3, seed=2), beta=1.0)
    rates = _spectrum(system)
    edges = dos_edges(np.quantile(rates, 0.1), np.quantile(rates, 0.35), 7)
    result, warned = _counted(system, edges, "slicing")
    _assert_same_counts(result, rates, edges)
    assert result.info["n_below"] > 0 and result.info["n_above"] > 0
    assert len(warned) == 1 and "below" in warned[0] and "above" in warned[0]


# ----------------------------------------------------------------------------- inertia


INDEFINITE_BACKENDS = ["superlu"] + (["pardiso"] if "pardiso" in available_backends() else [])


@pytest.mark.parametrize("backend", INDEFINITE_BACKENDS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_inertia_of_a_random_symmetric_matrix_matches_eigvalsh(seed, backend):
    rng = np.random.default_rng(seed)
    n = 120
    r = sp.random(n, n, density=0.05, random_state=rng, data_rvs=rng.standard_normal)
    a = (r + r.T + sp.diags(rng.standard_normal(n) * 2.0)).tocsc()
    eig = np.linalg.eigvalsh(a.toarray())
    assert np.min(np.abs(eig)) > 1e-8  # a generic matrix: no eigenvalue at zero
    f = factorize(a, "a random symmetric matrix", backend=backend, indefinite=True)
    assert f.backend == backend
    neg, zero, pos = f.inertia()
    assert (neg, zero, pos) == (np.count_nonzero(eig < 0), 0, np.count_nonzero(eig > 0))
    assert 0 < neg < n  # indefinite: the test can fail


def test_inertia_refuses_a_row_swap_and_counts_tiny_pivots():
    swap = sp.csc_matrix([[0.0, 1.0], [1.0, 0.0]])  # zero first pivot: SuperLU must swap rows
    with pytest.raises(SolverError, match="swapped"):
        factorize(swap, "a zero pivot", backend="superlu").inertia()
    # the second pivot 1 - 1/(1 - 4e-15) = -4e-15 is a cancellation, tiny against its row's entries
    tiny = sp.csc_matrix([[1.0 - 4e-15, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 3.0]])
    f = factorize(tiny, "a tiny pivot", backend="superlu")
    assert f.inertia() == (1, 0, 2)
    assert f.inertia(rtol=1e-12) == (0, 1, 2)
    assert factorize(sp.csc_matrix(np.diag([1.0, -1e-15])), "a small diagonal", backend="superlu").inertia(
        rtol=1e-12) == (1, 0, 1)  # small, but not against its own row: its sign is exact


@pytest.mark.skipif("cvxopt" not in available_backends() and "pardiso" not in available_backends(),
                    reason="no Cholesky backend installed")
def test_inertia_of_a_cholesky_factor_is_positive_definite():
    backend = "cvxopt" if "cvxopt" in available_backends() else "pardiso"
    a = sp.csc_matrix(sp.diags([2.0, 3.0, 4.0]) + sp.eye(3, k=1) * 0.5 + sp.eye(3, k=-1) * 0.5)
    f = factorize(a, "an SPD matrix", backend=backend)
    assert f.backend == backend and f.inertia() == (0, 0, 3)
    indefinite = factorize(sp.csc_matrix(np.diag([1.0, -2.0, 3.0])), "indefinite", backend=backend)
    assert indefinite.backend == "superlu" and indefinite.inertia() == (1, 0, 2)  # the Cholesky fell back


# ----------------------------------------------------------------------------- edges on eigenrates


def _isolated_rate(rates):
    """A simple eigenrate in the middle of the spectrum, far (relative gap > 1e-3) from its neighbours and 1."""
    gaps = np.minimum(np.diff(rates)[:-1], np.diff(rates)[1:]) / rates[1:-1]
    ok = np.flatnonzero((gaps > 1e-3) & (np.abs(rates[1:-1] - 1) > 1e-2) & (rates[1:-1] > 1e-3)) + 1
    return rates[ok[ok.size // 2]]


@pytest.mark.parametrize("beta, prestress", [(1.0, False), (10.0, True)])
def test_an_edge_exactly_on_an_eigenrate_counts_it_in_the_bin_above(packing_factory, beta, prestress):
    system = linear_system(packing_factory(128, 1e-3, seed=2), beta=beta, prestress=prestress)
    rates = _spectrum(system)
    s_k = _isolated_rate(rates)
    lo = min(1e-7, rates[0] / 2) if rates[0] > 0 else 1e-7
    edges = np.concatenate([np.geomspace(lo, s_k, 5)[:-1], [s_k], np.geomspace(s_k, 20.0, 5)[1:]])
    i = int(np.flatnonzero(edges == s_k)[0])
    try:
        result, _ = _counted(system, edges, "slicing")
    except SolverError as exc:  # the documented alternative: a clear refusal, never a wrong count
        assert "cannot be certified" in str(exc)
        return
    _assert_same_counts(result, rates, edges)  # numpy.histogram: the rate on edge i is in bin i
    moved = {s["index"]: s for s in result.info["shifted_edges"]}
    assert i in moved and moved[i]["used"] < s_k and moved[i]["n_on_edge"] == 1


def test_the_last_edge_on_an_eigenrate_keeps_it_in_the_last_bin(packing_factory):
    system = linear_system(packing_factory(64, 1e-2, seed=2), beta=1.0)
    rates = _spectrum(system)
    s_k = _isolated_rate(rates)
    edges = np.geomspace(1e-7, s_k, 9)
    result, _ = _counted(system, edges, "slicing")
    _assert_same_counts(result, rates, edges)  # the last bin is closed: s_k counts in it
    assert result.info["shifted_edges"][-1]["used"] > s_k


def test_an_edge_on_the_degenerate_rate_one_counts_the_whole_cluster_above(packing_factory):
    # without pre-stress the ~3N' - M modes without sliding relax at exactly s = 1/tau0 = 1
    system = linear_system(packing_factory(64, 1e-2, seed=2), beta=1.0)
    rates = _spectrum(system)
    cluster = np.count_nonzero(np.abs(rates - 1.0) < 1e-9)
    assert cluster > system.n_particles / 4
    edges = np.array([1e-7, 0.5, 1.0, 2.0, 20.0])
    result, _ = _counted(system, edges, "slicing")
    strictly = np.histogram(rates[np.abs(rates - 1.0) >= 1e-9], bins=edges)[0]
    np.testing.assert_array_equal(result.count, strictly + np.array([0, 0, cluster, 0]))
    moved = {s["index"]: s for s in result.info["shifted_edges"]}
    assert moved[2]["n_on_edge"] == cluster


# ----------------------------------------------------------------------------- the dataset


def test_dataset_normalisation_equals_density_of_states_and_obeys_the_sum_rule(packing_factory):
    packing = packing_factory(128, 1e-3, seed=2)
    s_min, s_max, n_bins = 3e-3, 0.5, 9  # cuts the spectrum on both sides
    with pytest.warns(JamrheoWarning, match="outside the DOS range"):
        ds = dos_dataset(packing, beta=1.0, s_min=s_min, s_max=s_max, n_bins=n_bins, method="slicing")
    rates = _spectrum(linear_system(packing, beta=1.0))
    ref_in = xr.DataArray(rates.reshape(1, 1, 1, -1), dims=("pressure", "packing", "beta", "mode"),
                          coords={"pressure": [1e-3], "beta": [1.0]})
    with pytest.warns(JamrheoWarning):
        ref = density_of_states(ref_in, n_bins, s_min, s_max)
    np.testing.assert_allclose(ds["dos"].values, ref["dos"].values[0, 0], rtol=1e-14)
    np.testing.assert_array_equal(ds["count"].values, ref["mode_count"].values[0, 0])
    np.testing.assert_array_equal(ds["s"].values, ref["s"].values)
    np.testing.assert_array_equal(ds["s_lower"].values, ref["s_lower"].values)
    np.testing.assert_array_equal(ds["s_upper"].values, ref["s_upper"].values)
    inside = np.count_nonzero((rates >= s_min) & (rates <= s_max))
    width = ds["s_upper"] - ds["s_lower"]
    assert float((ds["dos"] * width).sum()) == pytest.approx(inside / rates.size, rel=1e-13)
    assert 0 < inside < rates.size
    assert ds.attrs["n_modes"] == rates.size == 2 * ds.attrs["n_particles"] - 1
    assert ds.attrs["n_below"] + ds.attrs["n_above"] == rates.size - inside
    np.testing.assert_array_equal(ds["dos_error"].values, 0.0)
    for name in ("method", "beta", "prestress", "n_particles", "delta_z", "Conventions", "linalg_backend"):
        assert name in ds.attrs
    assert ds.attrs["method"] == "slicing"


def test_dataset_removes_rattlers_as_modes_dataset_does(packing_factory):
    packing = packing_factory(128, 1e-4, seed=3)
    assert packing.rattler is not None and packing.rattler.any()  # the test needs rattlers
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", JamrheoWarning)
        ds = dos_dataset(packing, beta=1.0, s_min=1e-9, s_max=20.0, n_bins=5, method="dense")
    n_prime = packing.n_particles - int(packing.rattler.sum())
    assert ds.attrs["n_particles"] == n_prime and ds.attrs["n_rattlers"] == int(packing.rattler.sum())
    assert ds.attrs["n_modes"] == 2 * n_prime - 1


def test_auto_is_dense_for_small_systems_and_slicing_above(packing_factory):
    small = linear_system(packing_factory(64, 1e-2, seed=2), beta=1.0)
    assert small.n_particles < AUTO_DENSE_BELOW
    assert dos_counts(small, EDGES).method == "dense"
    assert set(DOS_METHODS) >= {"dense", "slicing", "slq"}


@pytest.mark.parametrize("args, match", [
    ((0.0, 1.0, 10), "s_min"), ((1e-3, 1e-3, 10), "must exceed"), ((1e-3, 1.0, 0), "n_bins"),
    ((1e-3, 1.0, 2.5), "n_bins"), ((1e-3, 1.0, 10, "lanczos"), "unknown DOS method"),
    ((1e-3, 1.0, 10, "auto", -1.0), "beta"), ((float("nan"), 1.0, 10), "finite"),
])
def test_bad_requests_are_refused_in_one_place(args, match):
    with pytest.raises(InputError, match=match):
        check_dos_request(*args)


def test_bad_edges_and_methods_are_refused(packing_factory):
    system = linear_system(packing_factory(64, 1e-2, seed=2), beta=1.0)
    for edges in ([1.0], [1.0, 0.5], [0.0, 1.0], [[1.0, 2.0]]):
        with pytest.raises(InputError, match="edges"):
            dos_counts(system, edges)
    with pytest.raises(InputError, match="unknown DOS method"):
        dos_counts(system, EDGES, method="lanczos")
    with pytest.raises(InputError, match="superlu"):
        dos_counts(system, EDGES, method="slicing", backend="cvxopt")


# ----------------------------------------------------------------------------- the CLI


def _run(*args, cwd):
    return subprocess.run([sys.executable, "-m", "pipeline", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


@pytest.mark.slow  # CLI subprocesses
def test_cli_round_trip_and_bad_input(packing_factory, tmp_path):
    packing = packing_factory(64, 1e-2, seed=2)
    write_packing(packing, tmp_path / "p.nc")
    out = tmp_path / "d.nc"
    result = _run("dos", "p.nc", "--beta", "1", "--s-min", "1e-7", "--s-max", "20", "--n-bins", "12",
                  "--method", "slicing", "--out", out.name, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"wrote {out.name}: 12 bins")
    with xr.open_dataset(out) as ds:
        ds = ds.load()
    direct = dos_dataset(packing, beta=1.0, s_min=1e-7, s_max=20.0, n_bins=12, method="dense")
    for name in ("count", "dos", "dos_error", "s_lower", "s_upper", "s"):
        np.testing.assert_array_equal(ds[name].values, direct[name].values)
    assert ds.attrs["method"] == "slicing" and ds.attrs["prestress"] == 0 and ds.attrs["beta"] == 1.0
    assert ds.attrs["n_modes"] == direct.attrs["n_modes"]
    bad = [
        ("--s-min", "1e-2", "--s-max", "1e-3", "--n-bins", "4"),  # s_max < s_min
        ("--s-min", "0", "--s-max", "1", "--n-bins", "4"),  # s_min = 0
        ("--s-min", "1e-3", "--s-max", "1", "--n-bins", "0"),  # no bins
        ("--s-min", "1e-3", "--s-max", "1", "--n-bins", "4", "--method", "lanczos"),
        ("--s-min", "1e-3", "--s-max", "1", "--n-bins", "4", "--beta", "-1"),
    ]
    for options in bad:
        res = _run("dos", "p.nc", *options, "--out", "e.nc", cwd=tmp_path)
        assert res.returncode != 0, options
        assert "Traceback" not in res.stderr
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and "error" in lines[0], res.stderr
    assert not (tmp_path / "e.nc").exists()
    res = _run("dos", "p.nc", "--s-min", "1e-3", "--s-max", "1", "--n-bins", "4", "--out", "p.nc", cwd=tmp_path)
    assert res.returncode != 0 and "refusing to overwrite" in res.stderr


# ----------------------------------------------------------------------------- stochastic Lanczos quadrature


@pytest.mark.parametrize("beta", [0.0, 1.0])
def test_the_probe_covariance_is_exactly_the_damping_matrix(packing_factory, beta):
    # y = D^T W^(1/2) g has covariance D^T W D: it must be the bordered B of eqn:R
    system = linear_system(packing_factory(64, 1e-2, seed=2), beta=beta)
    d, w = probe_covariance_operator(system)
    bb = system.bordered_damping().toarray()
    dwd = (d.T @ sp.diags(w) @ d).toarray()
    assert np.max(np.abs(dwd - bb)) <= 1e-12 * np.max(np.abs(bb))
    # and the condensed part of B^-1 is S^-1 (the probes' covariance on the condensed pencil)
    keep = system.condensed_index
    s = RotationCondensation(system).dense()
    np.testing.assert_allclose(np.linalg.inv(bb)[np.ix_(keep, keep)] @ s, np.eye(keep.size), atol=1e-9)


def _slq_and_exact(packing_factory, edges, seed=3, **options):
    system = linear_system(packing_factory(256, 1e-4, seed=2), beta=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", JamrheoWarning)
        result = dos_counts(system, edges, method="slq", seed=seed, **options)
    return system, result, _spectrum(system)


@pytest.mark.slow  # fast tier under 60 s (#21 item 6): among its slowest
def test_slq_agrees_with_the_dense_spectrum_within_its_errors(packing_factory):
    # 30 probes; count_error is the larger of the sample error and the exact Hutchinson error of sphere
    # probes (pipeline.dos docstring). 4 errors over ~17 resolved bins: seeds 0..11 give max |z| 1.2..2.2,
    # 400 probes agree with dense within 0.3 of theirs; a bias of a few modes per bin fails it
    system, result, rates = _slq_and_exact(packing_factory, EDGES)
    exact = np.histogram(rates, bins=EDGES)[0]
    ok = ~np.isnan(result.count)
    assert result.method == "slq" and result.n_modes == rates.size == system.n_condensed
    np.testing.assert_array_equal(np.isnan(result.count_error), ~ok)  # NaN count <=> NaN error
    assert 10 <= ok.sum() < EDGES.size - 1  # something resolved, not everything
    assert np.all(result.count_error[ok] > 0)
    z = (result.count[ok] - exact[ok]) / result.count_error[ok]
    assert np.max(np.abs(z)) < 4.0, z
    total_error = math.sqrt(np.sum(result.count_error[ok] ** 2))  # bins anticorrelated: conservative
    assert abs(result.count[ok].sum() - exact[ok].sum()) < 4.0 * total_error
    # the modes in the whole range: n_modes minus the estimates below and above
    inside = result.n_modes - result.info["n_below_estimate"] - result.info["n_above_estimate"]
    err = result.info["n_below_error"] + result.info["n_above_error"]
    exact_inside = np.count_nonzero((rates >= EDGES[0]) & (rates <= EDGES[-1]))
    assert abs(inside - exact_inside) <= max(4.0 * err, 1e-9 * rates.size)
    # Ritz values lie in [s_1, s_max]: bins below the slowest rate hold no node and must be NaN
    empty_below = EDGES[1:] < rates[rates > 0].min()
    assert empty_below.any() and np.all(np.isnan(result.count[empty_below]))
    assert result.info["unresolved_below"] >= EDGES[1:][empty_below].max()
    assert set(result.info["unresolved"]) == set(np.flatnonzero(~ok).tolist())


@pytest.mark.slow  # fast tier under 60 s (#21 item 6): among its slowest
def test_slq_coarse_bins_agree_with_dense(packing_factory):
    # 6 bins where m = 150 steps resolve the N = 256 spectrum; no edge at 1. 4 errors: seeds 0..11 give
    # max |z| 0.5..3.1 over the 6 bins (3.1 once: the estimates are chi-square-like with ~20 dof)
    edges = np.geomspace(1e-2, 0.8, 7)
    _, result, rates = _slq_and_exact(packing_factory, edges, seed=5)
    exact = np.histogram(rates, bins=edges)[0]
    ok = ~np.isnan(result.count)
    assert ok.sum() >= 5
    assert np.all(np.abs(result.count[ok] - exact[ok]) < 4.0 * result.count_error[ok])


def test_slq_is_reproducible_for_a_seed_and_differs_between_seeds(packing_factory):
    system = linear_system(packing_factory(128, 1e-3, seed=2), beta=1.0)
    edges = np.geomspace(1e-2, 0.8, 5)
    runs = [slq_counts(system, edges, seed=s, n_probe=8, lanczos_steps=60) for s in (7, 7, 8)]
    np.testing.assert_array_equal(runs[0].count, runs[1].count)
    np.testing.assert_array_equal(runs[0].count_error, runs[1].count_error)
    both = ~np.isnan(runs[0].count) & ~np.isnan(runs[2].count)
    assert both.any() and not np.array_equal(runs[0].count[both], runs[2].count[both])
    # the batch size (memory) does not change the result
    small = slq_counts(system, edges, seed=7, n_probe=8, lanczos_steps=60, memory=1.0)
    assert small.info["batch"] == 1 and runs[0].info["batch"] == 8
    np.testing.assert_allclose(small.count, runs[0].count, rtol=1e-10)


def test_slq_full_reorthogonalisation_and_exact_limits(packing_factory):
    # beta = 0 without pre-stress: K = B (k = b_par = 1), every rate is exactly 1/tau0, one Ritz node
    system = linear_system(packing_factory(64, 1e-2, seed=2), beta=0.0)
    result = slq_counts(system, np.array([0.5, 0.99, 1.01, 2.0]), n_probe=4, lanczos_steps=20)
    assert result.count[1] == pytest.approx(result.n_modes, rel=1e-10)
    assert np.isnan(result.count[0]) and np.isnan(result.count[2])  # no node: unresolved, not 0
    assert max(result.info["lanczos_lengths"]) <= 2  # the Krylov space is invariant at once
    # more steps than modes: Lanczos stops at 2N' - 1 with an S-orthonormal basis
    system = linear_system(packing_factory(32, 1e-2, seed=1), beta=1.0)
    result = slq_counts(system, dos_edges(1e-6, 20.0, 8), n_probe=3, lanczos_steps=500)
    assert result.info["lanczos_steps"] == system.n_condensed
    assert result.info["orthogonality_loss"] < 1e-8


def test_auto_never_picks_slq_and_slq_options_are_checked(packing_factory, monkeypatch):
    import pipeline.dos

    system = linear_system(packing_factory(64, 1e-2, seed=2), beta=1.0)
    monkeypatch.setattr(pipeline.dos, "AUTO_DENSE_BELOW", 0)
    assert dos_counts(system, EDGES).method == "slicing"
    for options, match in (({"n_probe": 1}, "n_probe"), ({"lanczos_steps": 2}, "lanczos_steps"),
                           ({"n_probe": 2.5}, "n_probe")):
        with pytest.raises(InputError, match=match):
            dos_counts(system, EDGES, method="slq", **options)


def test_slq_warns_above_the_size_its_errors_were_calibrated_at(packing_factory, monkeypatch):
    import pipeline.dos_methods

    system = linear_system(packing_factory(64, 1e-2, seed=2), beta=1.0)
    n_modes = system.n_condensed
    monkeypatch.setattr(pipeline.dos_methods, "SLQ_CALIBRATED_MODES", n_modes - 1)
    with pytest.warns(JamrheoWarning, match="not found calibrated"):
        dos_counts(system, EDGES, method="slq", lanczos_steps=20)
    monkeypatch.setattr(pipeline.dos_methods, "SLQ_CALIBRATED_MODES", n_modes)
    with warnings.catch_warnings():
        warnings.simplefilter("error", JamrheoWarning)
        dos_counts(system, EDGES, method="slq", lanczos_steps=20)


@pytest.mark.slow  # CLI subprocesses
def test_cli_slq_round_trip_writes_errors_where_resolved(packing_factory, tmp_path):
    packing = packing_factory(128, 1e-3, seed=2)
    write_packing(packing, tmp_path / "p.nc")
    result = _run("dos", "p.nc", "--beta", "1", "--s-min", "1e-7", "--s-max", "20", "--n-bins", "16",
                  "--method", "slq", "--seed", "4", "--out", "d.nc", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "by slq" in result.stdout
    with xr.open_dataset(tmp_path / "d.nc") as ds:
        ds = ds.load()
    resolved = np.isfinite(ds["count"].values)
    assert resolved.any() and not resolved.all()
    assert np.all(ds["dos_error"].values[resolved] > 0)
    assert np.all(np.isnan(ds["dos_error"].values[~resolved]))
    assert ds.attrs["method"] == "slq" and ds.attrs["slq_n_unresolved"] == int((~resolved).sum())
    assert ds.attrs["slq_unresolved_bins"] == ",".join(map(str, np.flatnonzero(~resolved)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", JamrheoWarning)
        direct = dos_dataset(packing, beta=1.0, s_min=1e-7, s_max=20.0, n_bins=16, method="slq", seed=4)
    for name in ("count", "dos", "dos_error"):
        # the same seed, so the same probes; not bit for bit across processes (BLAS kernels depend on
        # the arrays' alignment: once 2e-14 apart in a full-suite run at load ~3)
        np.testing.assert_allclose(ds[name].values, direct[name].values, rtol=1e-12, atol=0)
        assert np.array_equal(np.isnan(ds[name].values), np.isnan(direct[name].values))


@pytest.mark.slow  # CLI subprocesses
def test_cli_slq_options_reach_the_quadrature_and_need_slq(packing_factory, tmp_path):
    packing = packing_factory(64, 1e-2, seed=2)
    write_packing(packing, tmp_path / "p.nc")
    args = ("dos", "p.nc", "--s-min", "1e-7", "--s-max", "20", "--n-bins", "8", "--seed", "3")
    result = _run(*args, "--method", "slq", "--n-probe", "5", "--lanczos-steps", "24", "--out", "d.nc", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    with xr.open_dataset(tmp_path / "d.nc") as ds:
        ds = ds.load()
    assert (ds.attrs["slq_n_probe"], ds.attrs["slq_lanczos_steps"]) == (5, 24)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", JamrheoWarning)
        direct = dos_dataset(packing, beta=1.0, s_min=1e-7, s_max=20.0, n_bins=8, method="slq", seed=3,
                             n_probe=5, lanczos_steps=24)
    np.testing.assert_allclose(ds["count"].values, direct["count"].values, rtol=1e-12, atol=0)
    for options, phrase in ((("--n-probe", "5"), "--n-probe set the stochastic Lanczos quadrature: give --method slq"),
                            (("--lanczos-steps", "24", "--method", "slicing"), "(not slicing)"),
                            (("--method", "slq", "--n-probe", "1"), "must be >= 2"),
                            (("--method", "slq", "--lanczos-steps", "3"), "must be >= 4")):
        res = _run(*args, *options, "--out", "e.nc", cwd=tmp_path)
        lines = res.stderr.strip().splitlines()
        assert res.returncode != 0 and len(lines) == 1 and phrase in lines[0], res.stderr
    assert not (tmp_path / "e.nc").exists()
