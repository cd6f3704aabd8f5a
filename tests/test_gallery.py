"""Tests of pipeline.gallery: the canonical small problems."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.gallery import floppy_modes, jittered_network
from pipeline.matrices import stiffness_matrix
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


@pytest.mark.slow  # fast tier under 60 s (#21 item 6): among its slowest
@pytest.mark.parametrize("rows", [6, 8, 12])
def test_jittered_network_is_rigid_for_every_seed(rows):
    """Two zero modes of K_uu (the box's translations) and G0 > 0, for seeds that drew floppy networks too.

    Counted from the eigenvalues of the dense K_uu and from the quasistatic
    modulus (pipeline.response), independently of the rank test that builds it.
    """
    from pipeline.matrices import linear_system
    from pipeline.response import quasistatic_limits

    for seed in range(6):
        g = jittered_network(rows=rows, seed=seed)
        n = g.n_particles
        k_uu = stiffness_matrix(g).toarray()[: 2 * n, : 2 * n]
        w = np.linalg.eigvalsh(k_uu)
        assert np.count_nonzero(w < 1e-10 * w.max()) == 2, (rows, seed)
        assert floppy_modes(g) == (0, True)
        g0, _ = quasistatic_limits(linear_system(g, beta=1.0))
        assert g0 > 1e-3, (rows, seed)
        # still the jittered lattice: near-isostatic, radii within a few percent of the draw's range
        assert 3.9 < 2 * g.n_contacts / n < 5.0
        assert np.all((g.radius > 0.56 * 0.9) & (g.radius < 0.56 * 1.1 + 0.05))
        np.testing.assert_allclose(g.overlap, g.radius[g.i] + g.radius[g.j] - g.distance, rtol=1e-15)
        assert np.all(g.overlap > 0)


def test_floppy_modes_counts_what_a_cut_removes():
    g = jittered_network(rows=8, seed=1)
    cut = jittered_network(rows=8, seed=1, cut=0.2)
    floppy, _ = floppy_modes(cut)
    # every removed contact beyond the self-stresses (contacts - rank, rank = 2N - 2) frees a mode
    removed = g.n_contacts - cut.n_contacts
    self_stresses = g.n_contacts - (2 * g.n_particles - 2)
    assert removed - self_stresses <= floppy <= removed and floppy > 0
