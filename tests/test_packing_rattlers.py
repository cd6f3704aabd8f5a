"""Rattlers (paper sec. II: "non-force bearing particles"): fewer than d + 1 = 3 contacts, removed iteratively.

The threshold is tested at its edge (a disk with exactly two contacts is a
rattler, one with exactly three is not), on hand-made configurations through
every entry point (the contact kernel's ``contact_state``, ``remove_rattlers``,
``contact_geometry``, ``describe_packing``), and as a property on random
small networks against the definition itself: the non-rattlers are the
3-core, the largest set of particles each with at least three contacts
inside the set (found here by brute force over all subsets).
"""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.packing import Packing, contact_geometry, contact_state, describe_packing, remove_rattlers

SQUARE = [(0.0, 0.0), (1.2, 0.0), (0.0, 1.2), (1.2, 1.2)]  # unit disks: all six pairs overlap (diagonal 1.70 < 2)


def _config(extra):
    """Four mutually touching unit disks (three contacts each) plus ``extra`` disks, in a box of side 20."""
    pos = np.array(SQUARE + list(extra), float) + 5.0
    return pos, np.ones(len(pos)), 20.0


def test_a_disk_with_two_contacts_is_a_rattler():
    """Disk 4 at (0.6, -1.5) overlaps disks 0 and 1 (distance 1.62 < 2) and no other (2.77 from 2 and 3)."""
    pos, radius, box = _config([(0.6, -1.5)])
    st_ = contact_state(pos, radius, box)
    counts = np.bincount(np.r_[st_.i, st_.j], minlength=5)
    assert counts.tolist() == [4, 4, 3, 3, 2]
    assert st_.rattler.tolist() == [False, False, False, False, True]
    assert np.count_nonzero(st_.backbone) == 6  # the two contacts of the rattler are dropped
    pk = Packing(position=pos, radius=radius, box_length=box)
    g = contact_geometry(pk)
    assert g.n_particles == 4 and g.n_contacts == 6 and g.particle.tolist() == [0, 1, 2, 3]
    info = describe_packing(pk)
    assert info["rattlers"] == 1 and info["contacts"] == 6
    assert info["z"] == 3.0  # 2 M / N' = 12 / 4
    pairs = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3), (4, 0), (4, 1)])
    assert remove_rattlers(pairs, 5).tolist() == [False] * 4 + [True]


def test_a_disk_with_three_contacts_is_kept():
    """Disk 4 (radius 1.15) at (0.2, -0.9): distances 0.92, 1.35, 2.11 to disks 0, 1, 2 (< 2.15), 2.33 to disk 3."""
    pos, radius, box = _config([(0.2, -0.9)])
    radius[4] = 1.15
    st_ = contact_state(pos, radius, box)
    counts = np.bincount(np.r_[st_.i, st_.j], minlength=5)
    assert counts[4] == 3
    assert not st_.rattler.any()
    pairs = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3), (4, 0), (4, 1), (4, 2)])
    assert not remove_rattlers(pairs, 5).any()


def test_removing_a_two_contact_disk_can_make_a_three_contact_disk_a_rattler():
    """Disk 5 touches disks 0, 1 and 4; disk 4 touches 0 and 5 only: 4 goes first, then 5 is left with two."""
    pairs = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3), (5, 0), (5, 1), (5, 4), (4, 0)])
    assert remove_rattlers(pairs, 6).tolist() == [False] * 4 + [True, True]


# ----------------------------------------------------------------------------- property: the 3-core


def _three_core(n, pairs):
    """Largest subset in which every member has >= 3 neighbours inside it (brute force, n <= 9)."""
    nbrs = [set() for _ in range(n)]
    for a, b in pairs:
        nbrs[a].add(b)
        nbrs[b].add(a)
    for size in range(n, -1, -1):
        for subset in itertools.combinations(range(n), size):
            s = set(subset)
            if all(len(nbrs[i] & s) >= 3 for i in s):
                return s  # the 3-core is unique: the first (largest) closed set found
    return set()


@st.composite
def networks(draw):
    n = draw(st.integers(min_value=1, max_value=9))
    all_pairs = [(a, b) for a in range(n) for b in range(a + 1, n)]
    pairs = draw(st.lists(st.sampled_from(all_pairs), unique=True, max_size=len(all_pairs))) if all_pairs else []
    return n, pairs


@settings(max_examples=150, deadline=None)
@given(networks())
def test_rattlers_are_the_complement_of_the_three_core(network):
    n, pairs = network
    rattler = remove_rattlers(np.array(pairs, dtype=np.int64).reshape(-1, 2), n)
    core = _three_core(n, pairs)
    assert set(np.flatnonzero(~rattler).tolist()) == core
    # the order of the contacts does not matter
    flipped = remove_rattlers(np.array([(b, a) for a, b in reversed(pairs)], dtype=np.int64).reshape(-1, 2), n)
    assert np.array_equal(flipped, rattler)
