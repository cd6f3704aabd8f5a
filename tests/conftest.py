"""Shared pytest fixtures.

``packing_factory`` is a session-scoped, cached maker of small jammed
packings, so that several test files can share the same packings without
re-making them::

    def test_something(packing_factory):
        packing = packing_factory(64, 1e-2, seed=1)

The cached packings must not be modified by the tests (copy them first).
"""

from __future__ import annotations

import functools

import pytest


@pytest.fixture(scope="session")
def packing_factory():
    """Cached ``make_packing(n, pressure, seed=..., **options)`` (small N only)."""
    from pipeline.packing import make_packing

    @functools.lru_cache(maxsize=None)
    def _make(n, pressure, seed=0, **options):
        if n > 1024:
            raise ValueError("packing_factory is for small test packings (N <= 1024)")
        return make_packing(n, pressure, seed=seed, **options)

    def factory(n, pressure, seed=0, **options):
        return _make(int(n), float(pressure), int(seed), **options)

    return factory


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
    from pipeline.config import default_config_path, load_config
    from pipeline.study import run_study

    config = load_config(default_config_path())
    assert config.ensemble.packings_per_pressure >= QUICK_MIN_PACKINGS
    root = tmp_path_factory.mktemp("quick_results")
    summary = run_study(config, results_root=root)
    assert summary.failed == 0, summary.failures
    return config, root
