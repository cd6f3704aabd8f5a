"""The memory estimates read from the method tables (issue 21 item 1).

Every method of every family carries its estimate in its spec
(:class:`pipeline.registry.MethodSpec` ``memory``); :mod:`pipeline.resources`
branches on no method name. The reference formulas below are the estimates as
they were written in ``pipeline/resources.py`` before they moved into the
specs (commit 9d41277): the numbers must not change, bit for bit.
"""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

import pipeline.dos_methods
import pipeline.modes_methods
import pipeline.response_methods
from pipeline import names
from pipeline.dos_methods import METHODS as DOS_SPECS
from pipeline.errors import InputError
from pipeline.modes_methods import METHODS as MODES_SPECS
from pipeline.registry import AutoRule, MethodSpec, check_registry
from pipeline.resources import dos_memory, modes_memory, response_memory
from pipeline.response_methods import METHODS as RESPONSE_SPECS

SIZES = (1, 16, 64, 255, 1024, 4096, 16384, 10**6)


# ----------------------------------------------------------------------------- today's formulas
def _factor(n, complex_values):
    size = 10.0 * n * math.log2(max(n, 2))
    return size * (2 * 16 if complex_values else 8)


def _dense(n_particles, copies):
    n_c = 2 * int(n_particles)
    return copies * 8.0 * n_c * n_c


def reference_response(n_particles, n_omega, method):
    n = 3 * int(n_particles) + 1
    n_omega = int(n_omega)
    matrices = 960 * n
    per_omega = 64 * n_omega
    estimates = {
        "direct": _factor(n, True) + 16 * n * 4,
        "krylov": _factor(n, False) + 80 * n * n_omega,
        "amg": 16 * n * 120 + 10 * matrices,
        "spectral": _dense(n_particles, 6) + 16 * 2 * int(n_particles) * n_omega,
    }
    chosen = max(estimates["direct"], estimates["krylov"]) if method == "auto" else estimates[method]
    return int(matrices + per_omega + chosen)


def reference_modes(n_particles, k, method):
    if method is None:
        method = "dense" if k is None else "block-krylov"
    n = 3 * int(n_particles) + 1
    matrices = 960 * n
    if method == "dense":
        return int(matrices + _dense(n_particles, 7))
    k = int(k or 1)
    block = 8.0 * 2 * int(n_particles) * 3 * max(2 * k + 1, 20)
    if method == "block-krylov":
        cols = min(2 * int(n_particles), max(6 * k, k + 160))
        block = 8.0 * 2 * 2 * int(n_particles) * cols + 8.0 * cols * cols
    factor = _factor(n, False) if method in ("shift-invert", "block-krylov") else 10 * matrices
    return int(matrices + factor + block + 8.0 * k * k * 4)


def reference_dos(n_particles, method, n_bins, n_probe):
    spectrum = reference_modes(n_particles, None, None) if method == "dense" else \
        reference_modes(n_particles, 1, "shift-invert")
    per_bin = 160 + (32 * int(n_probe) if method == "slq" else 0)
    return int(spectrum + per_bin * int(n_bins))


# ----------------------------------------------------------------------------- the tests
@pytest.mark.parametrize("registry, shape", [(RESPONSE_SPECS, (36,)), (MODES_SPECS, (50,)), (DOS_SPECS, (60, 30))],
                         ids=["gstar", "modes", "dos"])
def test_every_registered_method_has_a_memory_estimate(registry, shape):
    for name, spec in registry.items():
        assert callable(spec.memory), name
        small, large = spec.memory(1024, *shape), spec.memory(4096, *shape)
        assert isinstance(small, int) and 0 < small < large, name  # bytes, growing with N


@pytest.mark.parametrize("n", SIZES)
def test_gstar_estimates_are_todays_bit_for_bit(n):
    for n_omega in (1, 3, 36, 2000, 10**8):
        for method in (*names.RESPONSE_SOLVERS, "auto"):
            assert response_memory(n, n_omega, method) == reference_response(n, n_omega, method), (method, n_omega)
    assert response_memory(n, 36) == reference_response(n, 36, "auto")  # the default


@pytest.mark.parametrize("n", SIZES)
def test_modes_estimates_are_todays_bit_for_bit(n):
    for k in (None, 1, 4, 50, 200, 5000):
        for method in (*(m for m in names.MODES_METHODS if m != "windows"), None):  # windows: after the refactor
            assert modes_memory(n, k, method) == reference_modes(n, k, method), (method, k)
    assert modes_memory(n) == reference_modes(n, None, None)


@pytest.mark.parametrize("n", SIZES)
def test_dos_estimates_are_todays_bit_for_bit(n):
    for n_bins in (0, 60, 3 * 10**6, 10**8):
        for n_probe in (2, 30, 100):
            for method in names.DOS_COUNTERS:
                assert dos_memory(n, method, n_bins, n_probe) == reference_dos(n, method, n_bins, n_probe)
    assert dos_memory(n, "slq") == reference_dos(n, "slq", 0, 30)
    # auto, unresolved: the largest of the counters auto may take
    assert dos_memory(n, "auto", 60) == max(reference_dos(n, m, 60, 30) for m in ("dense", "slicing"))


def test_a_method_missing_from_the_table_is_refused_in_one_line():
    for call, family in ((lambda: response_memory(64, 10, "magic"), "G* method"),
                         (lambda: modes_memory(64, 4, "magic"), "eigensolver"),
                         (lambda: modes_memory(64, 4, "auto"), "eigensolver"),  # the eigensolvers have no 'auto'
                         (lambda: dos_memory(64, "magic", 10), "D(s) method")):
        with pytest.raises(InputError) as err:
            call()
        message = str(err.value)
        assert "\n" not in message and message.startswith(f"unknown {family} ") and "choose one of" in message
    with pytest.raises(InputError, match="direct, amg, krylov, spectral$"):
        response_memory(64, 10, "magic")


def test_a_method_added_to_the_table_is_estimated_from_its_entry_alone(monkeypatch):
    """The estimate keeps no table of its own: a toy method is estimated from its spec, auto's bound from AUTO."""
    toy = MethodSpec("toy", RESPONSE_SPECS["direct"].function, memory=lambda n, n_omega: 10**15 + n + n_omega)
    monkeypatch.setattr(pipeline.response_methods, "METHODS", {**RESPONSE_SPECS, "toy": toy})
    assert response_memory(64, 10, "toy") == 10**15 + 74
    assert response_memory(64, 10) == reference_response(64, 10, "auto")
    monkeypatch.setattr(pipeline.response_methods, "AUTO", AutoRule(lambda system, omega: "toy", ("direct", "toy")))
    assert response_memory(64, 10) == 10**15 + 74
    counter = MethodSpec("toy", DOS_SPECS["dense"].function, memory=lambda n, n_bins, n_probe: n * n_bins * n_probe)
    monkeypatch.setattr(pipeline.dos_methods, "METHODS", {**DOS_SPECS, "toy": counter})
    assert dos_memory(64, "toy", 10, 3) == 64 * 10 * 3
    solver = MethodSpec("toy", MODES_SPECS["dense"].function, memory=lambda n, k: 7 * n + (k or 0))
    monkeypatch.setattr(pipeline.modes_methods, "METHODS", {**MODES_SPECS, "toy": solver})
    assert modes_memory(64, 5, "toy") == 7 * 64 + 5


def test_a_spec_without_an_estimate_or_an_auto_rule_off_the_table_is_refused():
    bare = {**RESPONSE_SPECS, "toy": MethodSpec("toy", RESPONSE_SPECS["direct"].function)}
    with pytest.raises(ImportError, match="toy: no memory estimate"):
        check_registry(bare, (*names.RESPONSE_SOLVERS, "toy"), "toy")
    with pytest.raises(ImportError, match="auto may choose 'toy', which is not registered"):
        check_registry(RESPONSE_SPECS, names.RESPONSE_SOLVERS, "toy", auto=AutoRule(len, ("direct", "toy")))


def test_the_auto_rules_choose_among_their_candidates():
    modes_auto, dos_auto = pipeline.modes_methods.AUTO, pipeline.dos_methods.AUTO
    assert {modes_auto.choose(k) for k in (None, 1, 200)} == set(modes_auto.candidates) == {"dense", "block-krylov"}
    assert {dos_auto.choose(n) for n in (16, 767, 768, 10**5)} == set(dos_auto.candidates) == {"dense", "slicing"}
    assert dos_auto.choose(767) == "dense" and dos_auto.choose(768) == "slicing"
    assert set(pipeline.response_methods.AUTO.candidates) <= set(RESPONSE_SPECS)


def test_the_tables_leaves_import_no_solver():
    """registry, names and memory_model sit below the solvers: importing them (and resources) loads none."""
    code = ("import sys, pipeline.registry, pipeline.names, pipeline.memory_model, pipeline.resources; "
            "print(sorted(m for m in sys.modules if m.startswith(('scipy', 'pipeline.matrices', 'pipeline.linalg', "
            "'pipeline.response', 'pipeline.modes', 'pipeline.dos', 'kernels', 'numba'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]", out.stdout
