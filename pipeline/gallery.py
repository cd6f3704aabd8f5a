"""Canonical small problems, reused by the tests, the docs and notebooks (pyamg style).

Made packings come from :func:`pipeline.jamming.make_packing`; the networks
here are deliberately *not* force balanced, which tests the algebra of the
stiffness and damping matrices more severely than a packing would.
"""

from __future__ import annotations

import numpy as np

from pipeline.packing import ContactGeometry


def jittered_network(rows: int = 8, seed: int = 0, *, force_scale: float = 1e-4,
                     cut: float = 0.0) -> ContactGeometry:
    """A disordered rigid contact network: a jittered triangular lattice of disks.

    ``rows x rows`` disks (``rows`` even) on a staggered lattice of unit row
    and column spacing in a square periodic box of side ``rows``, positions
    jittered by 0.04, radii 0.56 +- 10 percent; every overlap is a contact
    (z close to 4).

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
        Fraction of contacts removed at random.

    Examples
    --------
    >>> g = jittered_network(rows=6, seed=1)
    >>> g.n_particles, round(2 * g.n_contacts / g.n_particles, 1)
    (36, 4.0)
    """
    rng = np.random.default_rng(seed)
    box = float(rows)
    pos = np.array([(c + 0.5 * (r % 2), r * box / rows) for r in range(rows) for c in range(rows)], float)
    pos += rng.normal(scale=0.04, size=pos.shape)
    n = pos.shape[0]
    radius = 0.56 * rng.uniform(0.9, 1.1, n)
    d = pos[None, :, :] - pos[:, None, :]
    d -= box * np.round(d / box)
    r = np.linalg.norm(d, axis=-1)
    ii, jj = np.triu_indices(n, 1)
    keep = r[ii, jj] < radius[ii] + radius[jj]
    ii, jj = ii[keep], jj[keep]
    if cut:
        sel = rng.random(ii.size) >= cut
        ii, jj = ii[sel], jj[sel]
    dist = r[ii, jj]
    overlap = radius[ii] + radius[jj] - dist
    return ContactGeometry(
        particle=np.arange(n), radius=radius, i=ii.astype(np.int64), j=jj.astype(np.int64),
        rij=d[ii, jj], distance=dist, overlap=overlap, force=force_scale * overlap, box_length=box,
    )
