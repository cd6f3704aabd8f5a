"""Tests of pipeline.gallery: the canonical small problems."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.gallery import jittered_network
from pipeline.packing import ContactGeometry


def test_jittered_network_is_a_consistent_contact_geometry():
    g = jittered_network(rows=8, seed=2, force_scale=1e-3)
    assert isinstance(g, ContactGeometry)
    assert g.n_particles == 64 and g.box_length == 8.0
    assert np.all(g.i < g.j) and g.i.dtype == np.int64 and g.j.dtype == np.int64
    d = g.rij
    np.testing.assert_allclose(g.distance, np.hypot(d[:, 0], d[:, 1]), rtol=1e-15)
    np.testing.assert_allclose(g.overlap, g.radius[g.i] + g.radius[g.j] - g.distance, rtol=1e-15)
    assert np.all(g.overlap > 0)
    np.testing.assert_allclose(g.force, 1e-3 * g.overlap, rtol=1e-15)
    assert np.all(np.abs(d) < g.box_length / 2)  # minimum image
    assert 2 * g.n_contacts / g.n_particles == pytest.approx(4.0, abs=0.5)


def test_jittered_network_is_reproducible_and_can_be_cut():
    a, b = jittered_network(seed=3), jittered_network(seed=3)
    assert np.array_equal(a.rij, b.rij) and np.array_equal(a.radius, b.radius)
    cut = jittered_network(seed=3, cut=0.25)
    assert cut.n_contacts < a.n_contacts
    assert not np.array_equal(jittered_network(seed=4).radius, a.radius)
