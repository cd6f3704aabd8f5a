"""The method registries (issue 21 item 1): complete specs, and dispatch that reads nothing but them.

Each test registers a toy method in a copy of a family's registry and
dispatches to it through the public function: if dispatch kept a table of
its own (a default tolerance, a fallback policy, a list of options), the toy
method would miss from it and the call would fail.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import pipeline.dos
import pipeline.modes
import pipeline.response
from pipeline import names
from pipeline.dos import dos_counts, dos_edges
from pipeline.dos_methods import AUTO as DOS_AUTO
from pipeline.dos_methods import METHODS as DOS_SPECS
from pipeline.dos_methods import DOSCounts
from pipeline.errors import InputError, SolverError
from pipeline.gallery import jittered_network
from pipeline.matrices import linear_system
from pipeline.modes import relaxational_modes
from pipeline.modes_methods import AUTO as MODES_AUTO
from pipeline.modes_methods import METHODS as MODES_SPECS
from pipeline.modes_methods import EigenResult
from pipeline.registry import MethodSpec, check_registry
from pipeline.response import complex_shear_modulus
from pipeline.response_methods import AUTO as RESPONSE_AUTO
from pipeline.response_methods import METHODS as RESPONSE_SPECS
from pipeline.response_methods import MethodResult

OMEGA = np.logspace(-3, 1, 5)


@pytest.fixture(scope="module")
def system():
    return linear_system(jittered_network(rows=6, seed=2), beta=1.0)


@pytest.mark.parametrize("registry, listed, auto", [(RESPONSE_SPECS, names.RESPONSE_SOLVERS, RESPONSE_AUTO),
                                                    (MODES_SPECS, names.MODES_METHODS, MODES_AUTO),
                                                    (DOS_SPECS, names.DOS_COUNTERS, DOS_AUTO)])
def test_every_spec_is_complete(registry, listed, auto):
    assert tuple(registry) == listed
    for name, spec in registry.items():
        assert isinstance(spec, MethodSpec) and spec.name == name and spec.problems(registry) == []
    assert auto.problems(registry) == [] and set(auto.candidates) <= set(registry)
    check_registry(registry, listed, "registry", auto=auto)  # does not raise


def test_the_dense_lists_the_config_reads_are_the_specs_dense_methods():
    """config.py tells dense methods by pipeline.names (it imports no solver): the registries keep those lists true."""
    assert tuple(n for n, s in RESPONSE_SPECS.items() if s.dense) == names.DENSE_RESPONSE_SOLVERS
    assert tuple(n for n, s in MODES_SPECS.items() if s.dense and s.all_modes) == names.DENSE_MODES_METHODS
    with pytest.raises(ImportError, match="dense methods"):
        check_registry(RESPONSE_SPECS, names.RESPONSE_SOLVERS, "toy", dense=("spectral", "direct"))


def test_auto_is_the_rule_of_the_table(system):
    """``auto`` (and the eigensolvers' default) dispatch to what the family's AutoRule chooses."""
    many, few = np.logspace(-3, 1, 8), np.logspace(-3, 1, 3)
    for omega in (many, few):
        assert complex_shear_modulus(system, omega).requested == RESPONSE_AUTO.choose(system, omega)
    assert relaxational_modes(system).method == MODES_AUTO.choose(None) == "dense"
    assert relaxational_modes(system, k=4).method == MODES_AUTO.choose(4) == "block-krylov"
    assert dos_counts(system, dos_edges(1e-4, 10, 4)).method == DOS_AUTO.choose(system.n_particles) == "dense"


def test_an_incomplete_spec_is_refused():
    def method(system, omega, *, tol=1e-10, depth=3):
        return None

    broken = {"a": MethodSpec("a", method, options=("depth", "width"), when_unconverged="b")}
    problems = broken["a"].problems(broken)
    assert any("'width'" in p for p in problems) and any("'b'" in p for p in problems)
    with pytest.raises(ImportError, match="width"):
        check_registry(broken, ("a",), "toy")
    with pytest.raises(ImportError, match="differs"):
        check_registry(broken, ("a", "c"), "toy")


def test_unknown_options_are_refused_in_every_family(system):
    with pytest.raises(InputError, match="method 'krylov' takes no option 'width'.*max_basis"):
        complex_shear_modulus(system, OMEGA, method="krylov", options={"width": 2})
    with pytest.raises(InputError, match="method 'direct' takes no option 'restart' \\(its options: none\\)"):
        complex_shear_modulus(system, OMEGA, method="direct", options={"restart": 2})
    with pytest.raises(InputError, match="method 'dense' takes no option 'ncv'"):
        relaxational_modes(system, method="dense", options={"ncv": 4})
    with pytest.raises(InputError, match="method 'slicing' takes no option 'n_probe'"):
        dos_counts(system, dos_edges(1e-4, 10, 4), method="slicing", options={"n_probe": 4})
    with pytest.raises(InputError, match="must be a mapping"):
        relaxational_modes(system, k=3, method="block-krylov", options=[("block", 4)])


def test_options_reach_the_method(system):
    """``options`` and the earlier keywords are one route: same call, same numbers."""
    kw = complex_shear_modulus(system, OMEGA, method="krylov", rtol=None, krylov_options={"max_basis": 12})
    opt = complex_shear_modulus(system, OMEGA, method="krylov", rtol=None, options={"max_basis": 12})
    np.testing.assert_array_equal(kw.modulus, opt.modulus)
    assert max(opt.iterations) <= 12
    a = relaxational_modes(system, k=4, method="shift-invert", ncv=12)
    b = relaxational_modes(system, k=4, method="shift-invert", options={"ncv": 12})
    assert a.info["ncv"] == b.info["ncv"] == 12
    np.testing.assert_array_equal(a.eigenrate, b.eigenrate)
    edges = dos_edges(1e-4, 10, 4)
    c = dos_counts(system, edges, method="slq", n_probe=3, lanczos_steps=10)
    d = dos_counts(system, edges, method="slq", options={"n_probe": 3, "lanczos_steps": 10})
    assert c.info["n_probe"] == d.info["n_probe"] == 3
    np.testing.assert_array_equal(c.count, d.count)


def test_a_toy_gstar_method_dispatches_through_its_spec(system, monkeypatch):
    """A method that solves half the frequencies: the rest go to the method its spec names, with its options."""
    seen = {}

    def toy(system, omega, *, tol=1e-10, scale=1.0):
        seen["scale"] = scale
        exact = RESPONSE_SPECS["direct"].function(system, omega, tol=tol)
        ok = np.arange(omega.size) % 2 == 0
        return MethodResult("toy", exact.modulus * np.where(ok, 1.0, scale), exact.residual, ok,
                            np.zeros(omega.size, np.int64), "toy missed half")

    registry = {**RESPONSE_SPECS, "toy": MethodSpec("toy", toy, options=("scale",), when_unconverged="direct",
                                                    memory=RESPONSE_SPECS["direct"].memory)}
    assert check_registry(registry, (*names.RESPONSE_SOLVERS, "toy"), "toy") is None
    monkeypatch.setattr(pipeline.response, "METHODS", registry)
    ref = complex_shear_modulus(system, OMEGA, method="direct")
    res = complex_shear_modulus(system, OMEGA, method="toy", options={"scale": 2.0})
    assert seen["scale"] == 2.0
    np.testing.assert_array_equal(res.fallback, np.arange(OMEGA.size) % 2 == 1)
    np.testing.assert_array_equal(res.method, np.where(res.fallback, "direct", "toy"))
    np.testing.assert_allclose(res.modulus, ref.modulus, rtol=1e-12)
    assert res.info["fallback_reason"] == "toy missed half"
    registry["toy"] = dataclasses.replace(registry["toy"], when_unconverged="raise")
    with pytest.raises(SolverError, match="toy missed half"):
        complex_shear_modulus(system, OMEGA, method="toy")


def test_a_toy_eigensolver_dispatches_through_its_spec(system, monkeypatch):
    """Its default tolerance, its k rule and its options are read from the spec alone."""
    seen = {}

    def toy(system, k, *, tol=1e-8, maxiter=None, seed=0, flavour="plain"):
        seen.update(tol=tol, flavour=flavour)
        pairs = MODES_SPECS["dense"].function(system, k, tol=tol)
        return EigenResult("toy", pairs.eigenrate, pairs.vectors, 0, {})

    spec = MethodSpec("toy", toy, options=("flavour",), tol=3e-9, spare_modes=5)
    monkeypatch.setattr(pipeline.modes, "EIGENSOLVERS", {**MODES_SPECS, "toy": spec})
    modes = relaxational_modes(system, k=4, method="toy", options={"flavour": "salted"})
    assert seen == {"tol": 3e-9, "flavour": "salted"} and modes.method == "toy"
    np.testing.assert_allclose(modes.eigenrate, relaxational_modes(system, k=4, method="dense").eigenrate, rtol=1e-12)
    assert modes.residual.max() <= 3e-9
    with pytest.raises(InputError, match="pass k"):
        relaxational_modes(system, method="toy")
    n = system.n_condensed
    with pytest.raises(InputError, match=f"toy needs k < 2N'-5 = {n - 4}"):
        relaxational_modes(system, k=n - 4, method="toy")


def test_a_toy_counter_dispatches_through_its_spec(system, monkeypatch):
    def toy(system, edges, *, seed=0, offset=0):
        dense = DOS_SPECS["dense"].function(system, edges, seed=seed)
        return DOSCounts(edges, dense.count + offset, dense.count_error, "toy", dense.n_modes, dense.info)

    monkeypatch.setattr(pipeline.dos, "DOS_METHODS", {**DOS_SPECS, "toy": MethodSpec("toy", toy, options=("offset",))})
    edges = dos_edges(1e-4, 10, 4)
    base = dos_counts(system, edges, method="dense")
    np.testing.assert_array_equal(dos_counts(system, edges, method="toy", options={"offset": 1}).count, base.count + 1)
