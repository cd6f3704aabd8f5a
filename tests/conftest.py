"""Shared pytest fixtures.

``packing_factory`` is a session-scoped, cached maker of small jammed
packings, so that several test files can share the same packings without
re-making them::

    def test_something(packing_factory):
        packing = packing_factory(64, 1e-2, seed=1)

The cached packings must not be modified by the tests (copy them first).

``tiny_study`` (a 4-packing study, run once; the study and dataset tests) and
``quick_study`` (the default config; the report and notebook tests) are
studies run once into temporary results roots; tests must not modify their
files (copy the directory first).

Two tiers. ``python -m pytest`` runs the whole suite; ``python -m pytest --fast``
(the same as ``-m "not slow"``) leaves out the tests marked ``slow``: those
that run the whole quick study (every test using ``quick_study`` is marked
here), that run the command line in subprocesses, and cases with N >= 1024.
``-m slow`` runs the slow tier alone.

``OMP_WAIT_POLICY`` is ``PASSIVE`` for the tests unless set already. The parallel
FIRE tests force two Numba threads (past ``pipeline.jamming.ThreadChoice``, which
makes that choice from measured times in a study); with GNU OpenMP, Numba's
threading layer here, a thread waiting at one of the kernel's barriers spins, and
beside a busy core each step waits for the descheduled thread's next time slice
(results/benchmarks/packing_notes.md, docs/model.md). ``make_packing(600, 1e-3,
seed=2)`` on two threads at load 4.3 on 2 cores: 38.7 s with the active wait, 0.24 s
passive (0.18 s on one thread). The wait policy changes no number (the kernel's
trajectory depends on neither the thread count nor the chunking, and those tests
assert it bit for bit); it keeps the fast tier's time from depending on the load.
"""

from __future__ import annotations

import functools
import os

# read once, when libgomp loads (Numba's first parallel launch): before any test runs
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import pytest
import xarray as xr

from pipeline.config import default_config_path, load_config, parse_config
from pipeline.jamming import make_packing
from pipeline.study import run_study
from pipeline.tasks import plan_tasks


def pytest_addoption(parser):
    parser.addoption("--fast", action="store_true", default=False,
                     help="the fast tier: leave out the tests marked slow (the same as -m 'not slow')")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: a slow test (the whole quick study, a CLI subprocess, N >= 1024); "
                                       "left out by --fast")


def pytest_collection_modifyitems(config, items):
    """Mark every test of the quick study slow; with ``--fast``, deselect the slow tier."""
    for item in items:
        if "quick_study" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.slow)
    if config.getoption("--fast"):
        slow = [item for item in items if item.get_closest_marker("slow")]
        if slow:
            config.hook.pytest_deselected(items=slow)
            items[:] = [item for item in items if not item.get_closest_marker("slow")]


@pytest.fixture(scope="session")
def packing_factory():
    """Cached ``make_packing(n, pressure, seed=..., **options)`` (small N only)."""

    @functools.lru_cache(maxsize=None)
    def _make(n, pressure, seed=0, **options):
        if n > 1024:
            raise ValueError("packing_factory is for small test packings (N <= 1024)")
        return make_packing(n, pressure, seed=seed, **options)

    def factory(n, pressure, seed=0, **options):
        return _make(int(n), float(pressure), int(seed), **options)

    return factory


#: A study small enough to run in seconds: 2 pressures x 2 packings of 48 disks, direct G*, dense modes.
TINY = """
[study]
name = "tiny"
[ensemble]
n_particles = 48
pressures = [1e-1, 1e-2]
packings_per_pressure = 2
seed = 7
[response]
betas = [1.0]
omega_min = 1e-4
omega_max = 1e1
n_omega = 8
method = "direct"
[modes]
method = "dense"
[dos]
n_bins = 12
s_min = 1e-6
s_max = 1e1
"""

#: The merged datasets of a study.
DATASETS = ("gstar.nc", "modes.nc", "dos.nc")


def _load_datasets(root):
    out = {}
    for name in DATASETS:
        with xr.open_dataset(root / name) as ds:
            out[name] = ds.load()
    return out


@pytest.fixture(scope="session")
def load_datasets():
    """``load(study_dir)``: the merged datasets of a study directory, in memory, as ``{file name: Dataset}``."""
    return _load_datasets


@pytest.fixture(scope="session")
def tiny_study(tmp_path_factory):
    """The tiny study run once in-process: ``(config, results_root, datasets)``; its datasets are the reference."""
    root = tmp_path_factory.mktemp("tiny_results")
    cfg = parse_config(TINY, "tiny.toml")
    summary = run_study(cfg, results_root=root)
    assert summary.failed == 0 and summary.skipped == 0
    assert summary.done == len(plan_tasks(cfg))
    return cfg, root, _load_datasets(root / "tiny")


#: The G* collapse bootstrap needs a few packings per pressure: with 3, replicates that draw
#: one packing three times have a vanishing standard error and more than half of them fail.
QUICK_MIN_PACKINGS = 6


@pytest.fixture(scope="session")
def quick_study(tmp_path_factory):
    """The default (quick) study run once into a temporary results root: ``(config, results_root)``.

    Shared by the report and notebook tests. The bootstrap of the G* collapse
    needs at least ``QUICK_MIN_PACKINGS`` packings per pressure (with 3, a
    replicate drawing one packing three times has no spread and fails).
    """
    config = load_config(default_config_path())
    assert config.ensemble.packings_per_pressure >= QUICK_MIN_PACKINGS
    root = tmp_path_factory.mktemp("quick_results")
    summary = run_study(config, results_root=root)
    assert summary.failed == 0, summary.failures
    return config, root
