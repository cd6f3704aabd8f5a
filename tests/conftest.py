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
