"""Canonical small problems, reused by the tests, the docs and notebooks (pyamg style).

Made packings come from :func:`pipeline.jamming.make_packing`; the networks
here are deliberately *not* force balanced, which tests the algebra of the
stiffness and damping matrices more severely than a packing would.
"""

from __future__ import annotations

import numpy as np

from pipeline.errors import InputError
from pipeline.matrices import full_dof_count, stiffness_matrix
from pipeline.packing import ContactGeometry

#: Neighbours closer than this (centre distance, lattice units) may be brought into contact.
_NEIGHBOUR_DISTANCE = 1.3
#: Overlap given to a contact added for rigidity.
_ADDED_OVERLAP = 0.01


def floppy_modes(geometry: ContactGeometry) -> tuple[int, bool]:
    """Floppy modes of a disk contact network and whether it resists shear, from the rank of K (eqn:V).

    For disks (d = 2, as every network of this module is; the count below,
    two displacements per disk and two rigid translations, is theirs): the
    translation block of the stiffness matrix without pre-stress,
    ``K_uu``, has rank ``2N - 2 - f`` (``f`` floppy modes beside the two rigid
    translations of the periodic box); the network resists shear (G0 > 0)
    when the strain column adds one more rank, i.e. the affine forces are not
    balanced by any non-affine field.

    Returns
    -------
    floppy : int
        ``f``, 0 for a rigid network.
    shear_rigid : bool
        ``rank [K_uu, K_u gamma] = rank K_uu + 1``.

    Examples
    --------
    >>> floppy_modes(jittered_network(rows=8, seed=2))
    (0, True)
    """
    n = int(np.asarray(geometry.radius).shape[0])
    k = stiffness_matrix(geometry).toarray()
    keep = np.r_[np.arange(2 * n), full_dof_count(n) - 1]  # translations, then gamma
    k = k[np.ix_(keep, keep)]
    rank_u = int(np.linalg.matrix_rank(k[: 2 * n, : 2 * n], hermitian=True))
    rank_all = int(np.linalg.matrix_rank(k, hermitian=True))
    return 2 * n - 2 - rank_u, rank_all == rank_u + 1


def _contacts(pos, radius, box):
    d = pos[None, :, :] - pos[:, None, :]
    d -= box * np.round(d / box)
    r = np.linalg.norm(d, axis=-1)
    ii, jj = np.triu_indices(pos.shape[0], 1)
    keep = r[ii, jj] < radius[ii] + radius[jj]
    return d, r, ii[keep], jj[keep]


def _geometry(d, r, ii, jj, radius, box, force_scale):
    dist = r[ii, jj]
    overlap = radius[ii] + radius[jj] - dist
    return ContactGeometry(
        particle=np.arange(radius.size), radius=radius, i=ii.astype(np.int64), j=jj.astype(np.int64),
        rij=d[ii, jj], distance=dist, overlap=overlap, force=force_scale * overlap, box_length=box,
    )


def jittered_network(rows: int = 8, seed: int = 0, *, force_scale: float = 1e-4,
                     cut: float = 0.0) -> ContactGeometry:
    """A disordered rigid contact network: a jittered triangular lattice of disks.

    ``rows x rows`` disks (``rows`` even) on a staggered lattice of unit row
    and column spacing in a square periodic box of side ``rows``, positions
    jittered by 0.04, radii 0.56 +- 10 percent; every overlap is a contact
    (z close to 4). Such a draw is often floppy (at rows = 8, 10 of the
    seeds 0..11 are), so it is made rigid by construction: while
    :func:`floppy_modes` finds a floppy mode or no resistance to shear, the
    two disks of the nearby pair without contact whose contact would
    constrain the floppy modes most grow until they overlap by 0.01
    (each such contact raises the rank of K by one; a disk grows by up to
    ~0.04 so). A draw that is rigid already is returned unchanged.

    Parameters
    ----------
    rows : int
        Disks per row and number of rows.
    seed : int
        Seed of the numpy Generator.
    force_scale : float
        Contact forces are ``force_scale * overlap``: a small value mimics a
        low-pressure packing in the pre-stress term and keeps K positive
        definite; 1 gives the harmonic forces of the overlaps.
    cut : float
        Fraction of contacts removed at random, after the network is made
        rigid: a cut network is in general floppy.

    Examples
    --------
    >>> g = jittered_network(rows=6, seed=1)
    >>> g.n_particles, round(2 * g.n_contacts / g.n_particles, 1), floppy_modes(g)
    (36, 4.3, (0, True))
    """
    rng = np.random.default_rng(seed)
    box = float(rows)
    pos = np.array([(c + 0.5 * (r % 2), r * box / rows) for r in range(rows) for c in range(rows)], float)
    pos += rng.normal(scale=0.04, size=pos.shape)
    n = pos.shape[0]
    radius = 0.56 * rng.uniform(0.9, 1.1, n)
    for _ in range(2 * n):  # each pass adds at least one independent contact
        d, r, ii, jj = _contacts(pos, radius, box)
        geometry = _geometry(d, r, ii, jj, radius, box, force_scale)
        floppy, shear_rigid = floppy_modes(geometry)
        if floppy == 0 and shear_rigid:
            break
        # the floppy modes (and, once none is left, the strain): the null space of the bordered K_uu
        k = stiffness_matrix(geometry).toarray()
        keep = np.r_[np.arange(2 * n), full_dof_count(n) - 1]
        w, v = np.linalg.eigh(k[np.ix_(keep, keep)] if floppy == 0 else k[: 2 * n, : 2 * n])
        null = v[:, w < 1e-9 * w.max()]
        ci, cj = np.triu_indices(n, 1)
        near = (r[ci, cj] < _NEIGHBOUR_DISTANCE) & (r[ci, cj] >= radius[ci] + radius[cj])
        ci, cj = ci[near], cj[near]
        normal = d[ci, cj] / r[ci, cj][:, None]
        # the candidate contact's row of the compatibility matrix, applied to the null space
        rows_u = np.zeros((ci.size, null.shape[0]))
        for axis in (0, 1):
            rows_u[np.arange(ci.size), 2 * cj + axis] = normal[:, axis]
            rows_u[np.arange(ci.size), 2 * ci + axis] = -normal[:, axis]
        if floppy == 0:  # the affine stretch n.E r of the candidate contact
            rows_u[:, -1] = 0.5 * (normal[:, 0] * d[ci, cj, 0] - normal[:, 1] * d[ci, cj, 1])
        weight = np.linalg.norm(rows_u @ null, axis=1)
        if weight.size == 0 or weight.max() < 1e-6:
            break
        best = int(np.argmax(weight))
        grow = 0.5 * (r[ci[best], cj[best]] + _ADDED_OVERLAP - radius[ci[best]] - radius[cj[best]])
        radius[[ci[best], cj[best]]] += grow
    else:
        d, r, ii, jj = _contacts(pos, radius, box)
        geometry = _geometry(d, r, ii, jj, radius, box, force_scale)
    if floppy_modes(geometry) != (0, True):
        raise InputError(f"jittered_network(rows={rows}, seed={seed}) could not be made rigid")
    if cut:
        d, r, ii, jj = _contacts(pos, radius, box)
        sel = rng.random(ii.size) >= cut
        geometry = _geometry(d, r, ii[sel], jj[sel], radius, box, force_scale)
    return geometry
