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


# ----------------------------------------------------------------------------- spheres (issue 26)
def test_disk_estimates_with_dim_2_are_todays_bit_for_bit():
    from pipeline.resources import packing_memory

    for n in SIZES:
        assert packing_memory(n) == packing_memory(n, dim=2) == int(n * (2048 + 400 * math.log2(max(n, 2))))
        for method in (*names.RESPONSE_SOLVERS, "auto"):
            assert response_memory(n, 36, method, dim=2) == reference_response(n, 36, method), method
        for method in (*(m for m in names.MODES_METHODS if m != "windows"), None):
            assert modes_memory(n, 50, method, dim=2) == reference_modes(n, 50, method), method
        for method in names.DOS_COUNTERS:
            assert dos_memory(n, method, 60, 30, dim=2) == reference_dos(n, method, 60, 30), method


def test_the_pieces_count_six_unknowns_per_sphere_inside_an_estimate_of_spheres():
    from pipeline import memory_model as mm

    assert (mm.unknowns(1000, dim=3), mm.condensed_unknowns(1000, dim=3)) == (6001, 3000)
    assert (mm.unknowns(1000), mm.condensed_unknowns(1000)) == (3001, 2000)
    with mm.estimating(3):  # what the specs' memory functions see when resources estimates spheres
        assert mm.unknowns(1000) == 6001 and mm.dense_bytes(1000, 1) == 8.0 * 3000**2
        assert mm.matrix_bytes(1000) == mm.matrix_bytes(1000, dim=3) > mm.matrix_bytes(1000, dim=2)
        assert mm.unknowns(1000, dim=2) == 3001  # an explicit dimension wins
    assert mm.unknowns(1000) == 3001
    with pytest.raises(ZeroDivisionError), mm.estimating(3):
        1 / 0
    assert mm.estimate_dimension() == 2  # restored after an exception too
    with pytest.raises(InputError, match="d = 4"), mm.estimating(4):
        pass
    # fill ~ n^(4/3) against n log2 n: the 3D factor outgrows the 2D one without bound
    ratios = [mm.sparse_factor_bytes(n, False, dim=3) / mm.sparse_factor_bytes(n, False) for n in (10**3, 10**5, 10**7)]
    assert ratios[0] < ratios[1] < ratios[2] and ratios[2] > 5 * ratios[0]


def test_sphere_estimates_are_their_specs_in_three_dimensions_and_exceed_the_disks():
    from pipeline.memory_model import estimating
    from pipeline.resources import packing_memory

    for n in (64, 1024, 16384):
        assert packing_memory(n, dim=3) > packing_memory(n)
        for method in names.RESPONSE_SOLVERS:
            with estimating(3):
                spec = RESPONSE_SPECS[method].memory(n, 36)
            assert response_memory(n, 36, method, dim=3) == spec > response_memory(n, 36, method), method
        assert response_memory(n, 36, dim=3) > response_memory(n, 36)
        for method in (*(m for m in names.MODES_METHODS if m != "windows"), None):
            assert modes_memory(n, 50, method, dim=3) > modes_memory(n, 50, method), method
        for method in names.DOS_COUNTERS:
            assert dos_memory(n, method, 60, dim=3) > dos_memory(n, method, 60), method


def test_a_study_of_spheres_is_estimated_in_three_dimensions():
    from pipeline.config import parse_config
    from pipeline.resources import study_memory

    text = ("[study]\nname = 's'\n[ensemble]\n{dim}n_particles = 512\npressures = [1e-2]\npackings_per_pressure = 2\n"
            "[response]\nbetas = [1.0]\nn_omega = 12\nmethod = 'direct'\n[modes]\nmethod = 'dense'\n")
    disks, spheres = (parse_config(text.format(dim=dim), "s.toml") for dim in ("", "dim = 3\n"))
    assert spheres.ensemble.dim == 3
    for workers in (1, 2):
        assert study_memory(spheres, workers) > study_memory(disks, workers)
        # at least the largest task of spheres at once, which is modes (dense) or G* (direct)
        task = max(modes_memory(512, None, "dense", dim=3), response_memory(512, 12, "direct", dim=3))
        assert study_memory(spheres, workers) >= workers * task


@pytest.mark.parametrize("n_particles", [216, 512])
def test_the_sphere_factor_estimate_bounds_the_measured_factor(packing_factory, n_particles):
    """The 3D fill model bounds the factors of a sphere packing's K + B (measured), and is no vacuous bound.

    The full K + B at beta = 1 (the unit of benchmarks/scale_benchmark.py, with which FILL_3D was
    calibrated) and what the direct G* factorises, the interior K + i omega B, both by SuperLU in a
    minimum-degree order; bytes of the factor: values (16 B complex, 8 B real) and a 4 B row index.
    """
    import scipy.sparse.linalg as spla

    from pipeline.matrices import damping_matrix, linear_system, stiffness_matrix
    from pipeline.memory_model import sparse_factor_bytes, unknowns
    from pipeline.packing import contact_geometry

    def fill(matrix):
        lu = spla.splu(matrix.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0)
        return lu.L.nnz + lu.U.nnz

    spheres = packing_factory(n_particles, 1e-3, seed=1, dim=3)
    geometry = contact_geometry(spheres)
    full = fill(stiffness_matrix(geometry) + damping_matrix(geometry, beta=1.0))
    system = linear_system(spheres, beta=1.0)
    interior = fill(system.stiffness + 1j * system.damping)
    n = unknowns(n_particles, dim=3)
    for measured in (full, interior):
        assert sparse_factor_bytes(n, True, dim=3) >= (16 + 4) * measured
        assert sparse_factor_bytes(n, False, dim=3) >= (8 + 4) * measured
        assert response_memory(n_particles, 3, "direct", dim=3) >= (16 + 4) * measured
    assert sparse_factor_bytes(n, False, dim=3) <= 4 * (8 + 4) * full  # a bound of the right size
    # the disks of the same N and seed fill less per unknown and per n log2 n: the 3D fill grows faster
    disks = contact_geometry(packing_factory(n_particles, 1e-3, seed=1))
    full_2d, n_2d = fill(stiffness_matrix(disks) + damping_matrix(disks, beta=1.0)), unknowns(n_particles)
    assert full / (n * math.log2(n)) > full_2d / (n_2d * math.log2(n_2d))
