"""Numba kernels for jammed packings of soft disks (paper sec. II, eqn:V; Hertzian contacts: issue 26).

Arrays in, arrays out, no I/O. All kernels are ``@njit(cache=True)`` and
every helper they call lives in this module (Numba's cache does not notice
edits in other files).

Conventions
-----------
* Positions are stored in a *reference* periodic square box of side
  ``box_ref``; real positions are ``scale * y`` with ``scale = exp(log_strain)``
  (the box is a degree of freedom of the enthalpy minimisation).  At fixed
  box ``scale = 1`` and ``y`` are the real positions.
* The pair potential is V = (k / alpha) delta^alpha with delta = rho_i + rho_j - r_ij > 0
  and k = 1, so the contact force magnitude is f_ij = delta_ij^(alpha - 1).
  The exponent alpha (``contact_exponent`` of the packing record) is the
  last argument, ``exponent`` (``alpha`` is FIRE's mixing parameter), of the
  force kernels and minimisers: 2 (harmonic, f = delta) when omitted;
  alpha = 5/2 is the Hertzian law of disks. At alpha == 2.0 every
  kernel runs the arithmetic it ran before the exponent existed (f = delta, no
  power taken), so that harmonic packings stay bit for bit what they were.
* Minimum-image differences are formed so that the periodic shift is applied
  to a coordinate first (exact by Sterbenz' lemma), before the subtraction
  of the two positions: the rounding error of ``r_j - r_i`` is then relative
  to the (small) result, not to the box length.  This matters: at p = 1e-6
  contact forces are ~1e-6 and the force residual is resolved down to
  ~eps * L only.
* The parallel kernels (``parallel=True``, :func:`fire_minimize_parallel`
  and its helpers) never reduce across threads: each particle gathers its
  own pair terms in a fixed order, and every sum is formed per fixed block
  (``BLOCK`` particles; pairs in as many blocks) and then block by block, so
  their results do not depend on the number of threads.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# FIRE 2.0 parameters, Guenole et al., Comp. Mat. Sci. 175, 109584 (2020), table 1.
FIRE_N_DELAY = 20
FIRE_N_NEG_MAX = 2000
FIRE_F_INC = 1.1
FIRE_F_DEC = 0.5
FIRE_ALPHA_START = 0.25
FIRE_F_ALPHA = 0.99
FIRE_DT_MAX_FACTOR = 10.0
FIRE_DT_MIN_FACTOR = 0.02

# status codes returned by fire_minimize
STATUS_CONVERGED = 0
STATUS_MAX_STEPS = 1
STATUS_STALLED = 2  # more than N_neg_max consecutive steps with P <= 0
STATUS_UNJAMMED = 3  # fixed box, no contact left: zero-energy state
STATUS_BOX_TOO_SMALL = 4  # minimum image convention would fail


@njit(cache=True, inline="always")
def _min_image(a, b, box, half):
    """Difference b - a under the minimum image convention, with small rounding error."""
    d = b - a
    if d > half:
        d = (b - box) - a
    elif d < -half:
        d = b - (a - box)
    return d


@njit(cache=True)
def _wrap(y, box):
    """Wrap coordinates into [0, box) in place."""
    n = y.shape[0]
    for i in range(n):
        for a in range(2):
            v = y[i, a]
            if v >= box:
                v = v - box
                if v >= box:
                    v = v - box * np.floor(v / box)
            elif v < 0.0:
                v = v + box
                if v < 0.0:
                    v = v - box * np.floor(v / box)
                if v >= box:  # rounding of tiny negatives
                    v = 0.0
            y[i, a] = v


@njit(cache=True, inline="always")
def _add_if_close(y, radius, i, j, box, half, scale, skin, pi, pj, count):
    """Record pair (i, j) if ``scale * abs(y_j - y_i) < rho_i + rho_j + skin``; new count."""
    dx = _min_image(y[i, 0], y[j, 0], box, half)
    dy = _min_image(y[i, 1], y[j, 1], box, half)
    c = (radius[i] + radius[j] + skin) / scale
    if dx * dx + dy * dy < c * c:
        if count < pi.shape[0]:
            pi[count] = i
            pj[count] = j
        count += 1
    return count


@njit(cache=True)
def _fill_pairs(y, radius, box, scale, skin, pi, pj):
    """Pairs i < j with ``scale * abs(y_j - y_i) < rho_i + rho_j + skin``.

    Uses a cell list when the box holds at least 3 cells per side, all pairs
    otherwise. ``y`` must be wrapped into [0, box). Returns the number of
    pairs, or -(needed) if ``pi``/``pj`` are too short.
    """
    n = y.shape[0]
    half = 0.5 * box
    rmax = 0.0
    for i in range(n):
        if radius[i] > rmax:
            rmax = radius[i]
    cut = (2.0 * rmax + skin) / scale  # in reference units
    cap = pi.shape[0]
    count = 0
    ncell = int(np.floor(box / cut))
    if ncell < 3:
        for i in range(n):
            for j in range(i + 1, n):
                count = _add_if_close(y, radius, i, j, box, half, scale, skin, pi, pj, count)
        if count > cap:
            return -count
        return count
    width = box / ncell
    head = np.full(ncell * ncell, -1, dtype=np.int64)
    nxt = np.empty(n, dtype=np.int64)
    for i in range(n):
        cx = int(y[i, 0] / width)
        cy = int(y[i, 1] / width)
        if cx >= ncell:
            cx = ncell - 1
        if cy >= ncell:
            cy = ncell - 1
        c = cx * ncell + cy
        nxt[i] = head[c]
        head[c] = i
    for cx in range(ncell):
        for cy in range(ncell):
            c = cx * ncell + cy
            i = head[c]
            while i >= 0:
                for ox in range(-1, 2):
                    nx = (cx + ox) % ncell
                    for oy in range(-1, 2):
                        ny = (cy + oy) % ncell
                        j = head[nx * ncell + ny]
                        while j >= 0:
                            if j > i:
                                count = _add_if_close(y, radius, i, j, box, half, scale, skin,
                                                      pi, pj, count)
                            j = nxt[j]
                i = nxt[i]
    if count > cap:
        return -count
    return count


@njit(cache=True)
def neighbour_pairs(y, radius, box, scale, skin):
    """Verlet list: all pairs i < j closer than rho_i + rho_j + skin.

    Parameters
    ----------
    y : (N, 2) float64
        Reference positions, wrapped into [0, box).
    radius : (N,) float64
    box : float
        Reference box side; real distances are ``scale`` times reference ones.
    scale, skin : float

    Returns
    -------
    pi, pj : (P,) int64
    """
    n = y.shape[0]
    cap = 8 * n + 16
    while True:
        pi = np.empty(cap, dtype=np.int64)
        pj = np.empty(cap, dtype=np.int64)
        count = _fill_pairs(y, radius, box, scale, skin, pi, pj)
        if count >= 0:
            return pi[:count].copy(), pj[:count].copy()
        cap = -count + 16


@njit(cache=True)
def contacts(x, radius, box):
    """All overlapping pairs of a packing at fixed box.

    Parameters
    ----------
    x : (N, 2) float64
        Positions wrapped into [0, box).
    radius : (N,) float64
    box : float

    Returns
    -------
    ci, cj : (M,) int64
        Contacting pairs, i < j.
    rij : (M, 2) float64
        Minimum-image vector r_j - r_i.
    dist : (M,) float64
        Centre distances (overlap = rho_i + rho_j - dist > 0).
    """
    pi, pj = neighbour_pairs(x, radius, box, 1.0, 0.0)
    half = 0.5 * box
    m = 0
    keep = np.zeros(pi.shape[0], dtype=np.bool_)
    rx = np.empty(pi.shape[0])
    ry = np.empty(pi.shape[0])
    dd = np.empty(pi.shape[0])
    for p in range(pi.shape[0]):
        i = pi[p]
        j = pj[p]
        dx = _min_image(x[i, 0], x[j, 0], box, half)
        dy = _min_image(x[i, 1], x[j, 1], box, half)
        d = np.sqrt(dx * dx + dy * dy)
        rx[p] = dx
        ry[p] = dy
        dd[p] = d
        if radius[i] + radius[j] - d > 0.0:
            keep[p] = True
            m += 1
    ci = np.empty(m, dtype=np.int64)
    cj = np.empty(m, dtype=np.int64)
    rij = np.empty((m, 2))
    dist = np.empty(m)
    q = 0
    for p in range(pi.shape[0]):
        if keep[p]:
            ci[q] = pi[p]
            cj[q] = pj[p]
            rij[q, 0] = rx[p]
            rij[q, 1] = ry[p]
            dist[q] = dd[p]
            q += 1
    return ci, cj, rij, dist


@njit(cache=True)
def net_forces(n, ci, cj, rij, dist, radius, exponent=2.0):
    """Net contact force on every particle, F_i = sum_j f_ij (r_i - r_j)/r_ij.

    ``f_ij = delta_ij^(alpha - 1)`` (module docstring; ``delta_ij`` itself at alpha = 2).

    Returns
    -------
    force : (N, 2) float64
    """
    force = np.zeros((n, 2))
    for c in range(ci.shape[0]):
        i = ci[c]
        j = cj[c]
        f = radius[i] + radius[j] - dist[c]
        if exponent != 2.0:
            f = f ** (exponent - 1.0)
        fx = f * rij[c, 0] / dist[c]
        fy = f * rij[c, 1] / dist[c]
        force[i, 0] -= fx
        force[i, 1] -= fy
        force[j, 0] += fx
        force[j, 1] += fy
    return force


@njit(cache=True)
def remove_rattlers(n, ci, cj, min_contacts):
    """Iteratively flag particles with fewer than ``min_contacts`` contacts.

    Returns
    -------
    rattler : (N,) bool
    """
    count = np.zeros(n, dtype=np.int64)
    for c in range(ci.shape[0]):
        count[ci[c]] += 1
        count[cj[c]] += 1
    # adjacency in CSR form
    start = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        start[i + 1] = start[i] + count[i]
    fill = start[:-1].copy()
    nbr = np.empty(2 * ci.shape[0], dtype=np.int64)
    for c in range(ci.shape[0]):
        nbr[fill[ci[c]]] = cj[c]
        fill[ci[c]] += 1
        nbr[fill[cj[c]]] = ci[c]
        fill[cj[c]] += 1
    rattler = np.zeros(n, dtype=np.bool_)
    stack = np.empty(n, dtype=np.int64)
    top = 0
    for i in range(n):
        if count[i] < min_contacts:
            rattler[i] = True
            stack[top] = i
            top += 1
    while top > 0:
        top -= 1
        i = stack[top]
        for q in range(start[i], start[i + 1]):
            j = nbr[q]
            if not rattler[j]:
                count[j] -= 1
                if count[j] < min_contacts:
                    rattler[j] = True
                    stack[top] = j
                    top += 1
    return rattler


@njit(cache=True)
def verlet_forces(y, radius, box, scale, pi, pj, fy, exponent=2.0):
    """Net contact forces over a Verlet list (the force evaluation of FIRE).

    Parameters
    ----------
    y : (N, 2) float64
        Reference positions in the reference box of side ``box``.
    radius : (N,) float64
    box : float
        Reference box side; real distances are ``scale`` times reference ones.
    scale : float
        e^eps, the box scale.
    pi, pj : (P,) int64
        Verlet list (:func:`neighbour_pairs`); the pairs that overlap are the contacts.
    fy : (N, 2) float64
        Output: the real net contact force on every particle (overwritten).
    exponent : float, optional
        Contact exponent: f_c = delta_c^(alpha - 1) (default 2, f_c = delta_c).

    Returns
    -------
    virial : float
        sum_c f_c r_c (real units).
    fsum : float
        sum_c f_c.
    n_contacts : int
    energy : float
        U = sum_c delta_c^alpha / alpha (k = 1; sum_c f_c^2 / 2 at alpha = 2).
    """
    n = y.shape[0]
    half = 0.5 * box
    for i in range(n):
        fy[i, 0] = 0.0
        fy[i, 1] = 0.0
    virial = 0.0
    fsum = 0.0
    nc = 0
    energy = 0.0
    for p in range(pi.shape[0]):
        i = pi[p]
        j = pj[p]
        dx = _min_image(y[i, 0], y[j, 0], box, half) * scale
        dy = _min_image(y[i, 1], y[j, 1], box, half) * scale
        d2 = dx * dx + dy * dy
        s = radius[i] + radius[j]
        if d2 < s * s:
            d = np.sqrt(d2)
            f = s - d
            if exponent != 2.0:
                overlap = f
                f = overlap ** (exponent - 1.0)
                energy += f * overlap / exponent
            else:
                energy += 0.5 * f * f
            g = f / d
            fy[i, 0] -= g * dx
            fy[i, 1] -= g * dy
            fy[j, 0] += g * dx
            fy[j, 1] += g * dy
            virial += f * d
            fsum += f
            nc += 1
    return virial, fsum, nc, energy


#: particles per block of the parallel loops: sums over particles are formed per block in a
#: fixed order and then added block by block, so that they do not depend on the thread count
BLOCK = 256


@njit(cache=True)
def pairs_by_particle(n, pi, pj):
    """The Verlet pairs sorted by their first particle (stable counting sort).

    :func:`neighbour_pairs` lists them cell column by cell column, while the
    disks are numbered along rows of cells (:func:`pipeline.jamming.initial_state`):
    in that order the parallel kernel's pair and gather loops jump across the
    whole box. Sorted by particle they walk through memory (the gain grows with N).
    Returned as int32 (the parallel kernel reads them every step).
    """
    count = np.zeros(n + 1, dtype=np.int64)
    for p in range(pi.shape[0]):
        count[pi[p] + 1] += 1
    for i in range(n):
        count[i + 1] += count[i]
    si = np.empty(pi.shape[0], dtype=np.int32)  # int32: less memory traffic per step at large N
    sj = np.empty(pj.shape[0], dtype=np.int32)
    for p in range(pi.shape[0]):
        q = count[pi[p]]
        si[q] = pi[p]
        sj[q] = pj[p]
        count[pi[p]] = q + 1
    return si, sj


@njit(cache=True)
def incidence_table(n, pi, pj):
    """For every particle, the pairs of a Verlet list it belongs to, padded to a fixed width.

    Parameters
    ----------
    n : int
    pi, pj : (P,) int64
        Verlet list (:func:`neighbour_pairs`).

    Returns
    -------
    slot : (N, K) int32
        The pairs of particle i in ascending order, as indices into the signed
        pair-term arrays of :func:`gather_forces` (length 2 (P + 1)): P + 1 + p
        where i is the first particle of pair p (the term enters with a minus
        sign), p where it is the second; padded with P (a zero entry). K is the
        largest number of pairs of a particle.
    """
    deg = np.zeros(n, dtype=np.int64)
    for p in range(pi.shape[0]):
        deg[pi[p]] += 1
        deg[pj[p]] += 1
    width = 1
    for i in range(n):
        if deg[i] > width:
            width = deg[i]
    npair = pi.shape[0]
    slot = np.full((n, width), npair, dtype=np.int32)
    fill = np.zeros(n, dtype=np.int64)
    for p in range(npair):
        i = pi[p]
        j = pj[p]
        slot[i, fill[i]] = npair + 1 + p
        fill[i] += 1
        slot[j, fill[j]] = p
        fill[j] += 1
    return slot


@njit(cache=True)
def pair_work(npair):
    """The work arrays of :func:`gather_forces` for a list of ``npair`` pairs: gxs, gys, fd, ff."""
    return np.zeros(2 * npair + 2), np.zeros(2 * npair + 2), np.empty(npair), np.empty(npair)


@njit(cache=True, parallel=True, error_model="numpy")
def _pair_terms(y, radius, box, scale, pi, pj, gx, gy, ngx, ngy, fd, ff):
    """Per pair p of the Verlet list: (gx, gy)[p] = (f/r) r_ij, (ngx, ngy)[p] = -(f/r) r_ij, fd[p] = f r, ff[p] = f.

    All zero if the pair is not in contact; returns the number of contacts (an
    integer reduction: exact in any order, and it costs the vectorised loop
    nothing, against a third of ``_pair_block_sums``). Branch-free, one array per term
    (the loop vectorises: ``gx`` and ``ngx`` are distinct views, not one array
    indexed at p and P + 1 + p, which defeats the vectoriser). Storing both
    signs saves the gather the sign of each term (a third of its work).
    """
    half = 0.5 * box
    nc = 0
    for p in prange(pi.shape[0]):
        i = pi[p]
        j = pj[p]
        dx = _min_image(y[i, 0], y[j, 0], box, half) * scale
        dy = _min_image(y[i, 1], y[j, 1], box, half) * scale
        d2 = dx * dx + dy * dy
        s = radius[i] + radius[j]
        d = np.sqrt(d2)
        touch = d2 < s * s
        f = s - d if touch else 0.0
        g = f / d if touch else 0.0
        gx[p] = g * dx
        gy[p] = g * dy
        ngx[p] = -(g * dx)
        ngy[p] = -(g * dy)
        fd[p] = f * d
        ff[p] = f
        nc += touch
    return nc


@njit(cache=True, parallel=True, error_model="numpy")
def _pair_terms_power(y, radius, box, scale, pi, pj, gx, gy, ngx, ngy, fd, ff, exponent):
    """``_pair_terms`` with the force law f = delta^(alpha - 1) (alpha != 2; module docstring).

    A loop of its own, so that the harmonic loop of ``_pair_terms`` stays the
    one it was (f = delta, vectorised, no power).
    """
    half = 0.5 * box
    nc = 0
    for p in prange(pi.shape[0]):
        i = pi[p]
        j = pj[p]
        dx = _min_image(y[i, 0], y[j, 0], box, half) * scale
        dy = _min_image(y[i, 1], y[j, 1], box, half) * scale
        d2 = dx * dx + dy * dy
        s = radius[i] + radius[j]
        d = np.sqrt(d2)
        touch = d2 < s * s
        f = (s - d) ** (exponent - 1.0) if touch else 0.0
        g = f / d if touch else 0.0
        gx[p] = g * dx
        gy[p] = g * dy
        ngx[p] = -(g * dx)
        ngy[p] = -(g * dy)
        fd[p] = f * d
        ff[p] = f
        nc += touch
    return nc


@njit(cache=True)
def _pair_block_sums(fd, ff, lo, hi, sums, b):
    """``sums[b, :2]``: sum f r and sum f of the pairs lo .. hi - 1.

    Four interleaved partial sums (a fixed order, so deterministic).
    """
    v0 = v1 = v2 = v3 = 0.0
    f0 = f1 = f2 = f3 = 0.0
    p = lo
    while p + 4 <= hi:
        v0 += fd[p]
        v1 += fd[p + 1]
        v2 += fd[p + 2]
        v3 += fd[p + 3]
        f0 += ff[p]
        f1 += ff[p + 1]
        f2 += ff[p + 2]
        f3 += ff[p + 3]
        p += 4
    while p < hi:
        v0 += fd[p]
        f0 += ff[p]
        p += 1
    sums[b, 0] = (v0 + v1) + (v2 + v3)
    sums[b, 1] = (f0 + f1) + (f2 + f3)


@njit(cache=True, parallel=True)
def _gather_blocks(slot, gxs, gys, fd, ff, fy, vy, sums):
    """Net forces by gather (each particle sums its own pairs in their order) and block sums.

    ``sums[b, 2:]`` of block b (particles ``b * BLOCK`` ..): P = F.v, ``|v|^2``, the
    largest ``|F|^2`` and sum ``|F|^2``; ``sums[b, :2]``: sum f r and sum f of the pairs
    ``b * m`` .. ``(b + 1) * m`` with m = ceil(P / blocks) (``_pair_block_sums``),
    in the same parallel loop.
    """
    n = fy.shape[0]
    width = slot.shape[1]
    nb = sums.shape[0]
    per = (fd.shape[0] + nb - 1) // nb
    for b in prange(nb):
        _pair_block_sums(fd, ff, b * per, min(fd.shape[0], (b + 1) * per), sums, b)
        p_sum = 0.0
        vv_sum = 0.0
        f2_max = 0.0
        ff_sum = 0.0
        for i in range(b * BLOCK, min(n, (b + 1) * BLOCK)):
            ax = 0.0
            ay = 0.0
            for k in range(width):
                e = slot[i, k]  # the term with its sign (incidence_table)
                ax += gxs[e]
                ay += gys[e]
            fy[i, 0] = ax
            fy[i, 1] = ay
            p_sum += ax * vy[i, 0] + ay * vy[i, 1]
            vv_sum += vy[i, 0] * vy[i, 0] + vy[i, 1] * vy[i, 1]
            f2 = ax * ax + ay * ay
            ff_sum += f2
            if f2 > f2_max:
                f2_max = f2
        sums[b, 2] = p_sum
        sums[b, 3] = vv_sum
        sums[b, 4] = f2_max
        sums[b, 5] = ff_sum


@njit(cache=True)
def gather_forces(y, radius, box, scale, pi, pj, slot, gxs, gys, fd, ff, fy, vy, sums, exponent=2.0):
    """Net contact forces over a Verlet list, in parallel (the force evaluation of FIRE).

    The same forces as :func:`verlet_forces`, bit for bit (each particle adds
    its pair forces in the order of the list), computed as pair terms
    (``_pair_terms``, in parallel over pairs, stored with both signs) gathered per particle
    (``_gather_blocks``, in parallel over blocks of ``BLOCK`` particles,
    with the pair sums over as many blocks of pairs):
    deterministic and independent of the number of threads, since every sum
    over particles is formed per block in a fixed order and then block by block.

    Parameters
    ----------
    y, radius, box, scale, pi, pj : as for :func:`verlet_forces`
    slot : the table of :func:`incidence_table` for ``pi``, ``pj``
    gxs, gys : (2 (P + 1),) float64
        Work arrays (:func:`pair_work`): the pair terms with both signs, entries
        P and 2 P + 1 zero (the padding of ``slot``).
    fd, ff : (P,) float64
        Work arrays.
    fy : (N, 2) float64
        Output: the real net contact force on every particle.
    vy : (N, 2) float64
        Velocities (for the power P = F.v).
    sums : (ceil(N / BLOCK), 6) float64
        Work array.
    exponent : float, optional
        Contact exponent, f = delta^(alpha - 1) (default 2: ``_pair_terms``, f = delta).

    Returns
    -------
    virial, fsum : float
        sum_c f_c r_c and sum_c f_c over the contacts.
    n_contacts : int
    power : float
        sum_i F_i . v_i.
    vnorm2 : float
        ``sum_i |v_i|^2``.
    fmax2 : float
        ``max_i |F_i|^2``.
    fnorm2 : float
        ``sum_i |F_i|^2``.
    """
    m = pi.shape[0] + 1
    if exponent == 2.0:
        contacts = _pair_terms(y, radius, box, scale, pi, pj, gxs[:m - 1], gys[:m - 1], gxs[m:2 * m - 1],
                               gys[m:2 * m - 1], fd, ff)
    else:
        contacts = _pair_terms_power(y, radius, box, scale, pi, pj, gxs[:m - 1], gys[:m - 1],
                                     gxs[m:2 * m - 1], gys[m:2 * m - 1], fd, ff, exponent)
    _gather_blocks(slot, gxs, gys, fd, ff, fy, vy, sums)
    virial = 0.0
    fsum = 0.0
    power = 0.0
    vnorm2 = 0.0
    fmax2 = 0.0
    fnorm2 = 0.0
    for b in range(sums.shape[0]):
        virial += sums[b, 0]
        fsum += sums[b, 1]
        power += sums[b, 2]
        vnorm2 += sums[b, 3]
        if sums[b, 4] > fmax2:
            fmax2 = sums[b, 4]
        fnorm2 += sums[b, 5]
    return virial, fsum, contacts, power, vnorm2, fmax2, fnorm2


# ---- the FIRE 2.0 rules both minimisers share (scalars only; inlined into each kernel)


@njit(cache=True, inline="always")
def _fire_state(vy, ctrl, dt0):
    """FIRE's state from ``ctrl`` (``ctrl[1] = 0``: a fresh start, velocities zeroed first)."""
    if ctrl[1] == 0.0:
        for i in range(vy.shape[0]):
            vy[i, 0] = 0.0
            vy[i, 1] = 0.0
        ctrl[0] = 0.0
        ctrl[1] = dt0
        ctrl[2] = FIRE_ALPHA_START
        ctrl[3] = 0.0
        ctrl[4] = 0.0
        ctrl[5] = 0.0
    return ctrl[0], ctrl[1], ctrl[2], int(ctrl[3]), int(ctrl[4]), int(ctrl[5])


@njit(cache=True, inline="always")
def _save_fire_state(ctrl, ve, dt, alpha, n_pos, n_neg, total):
    ctrl[0] = ve
    ctrl[1] = dt
    ctrl[2] = alpha
    ctrl[3] = n_pos
    ctrl[4] = n_neg
    ctrl[5] = total


@njit(cache=True, inline="always")
def _contact_diameters(radius):
    """Smallest and largest contact distance 2 r of the disks (the Verlet list's validity margin)."""
    rmin = 1e300
    rmax = 0.0
    for i in range(radius.shape[0]):
        rmin = min(rmin, radius[i])
        rmax = max(rmax, radius[i])
    return 2.0 * rmin, 2.0 * rmax


@njit(cache=True, inline="always")
def _fire_test(virial, area, nc, fsum, fmax2, box_dof, p_target, ftol, ptol, steps, max_steps):
    """The convergence test on the current state: ``(status, ratio, pressure)``, status -1 to go on."""
    pressure = virial / (2.0 * area)
    if nc > 0:
        ratio = np.sqrt(fmax2) / (fsum / nc)
    else:
        ratio = np.inf
    if box_dof:
        if ratio < ftol and abs(pressure / p_target - 1.0) < ptol:
            return STATUS_CONVERGED, ratio, pressure
    else:
        if nc == 0:
            return STATUS_UNJAMMED, ratio, pressure
        if ratio < ftol:
            return STATUS_CONVERGED, ratio, pressure
    if steps >= max_steps:
        return STATUS_MAX_STEPS, ratio, pressure
    return -1, ratio, pressure


@njit(cache=True, inline="always")
def _fire_adapt(power, n_pos, n_neg, total, dt, alpha, dt_max, dt_min):
    """FIRE 2.0's response to the power P: ``(n_pos, n_neg, dt, alpha, stalled, back)``.

    P > 0: after ``N_delay`` such steps dt grows and alpha shrinks; P <= 0:
    dt shrinks (not in the first ``N_delay`` steps), alpha resets and the
    caller steps half back and stops (``back``); too many in a row stall.
    """
    if power > 0.0:
        n_pos += 1
        n_neg = 0
        if n_pos > FIRE_N_DELAY:
            dt = min(dt * FIRE_F_INC, dt_max)
            alpha *= FIRE_F_ALPHA
        return n_pos, n_neg, dt, alpha, False, False
    n_pos = 0
    n_neg += 1
    if n_neg > FIRE_N_NEG_MAX:
        return n_pos, n_neg, dt, alpha, True, False
    if total >= FIRE_N_DELAY:
        if dt * FIRE_F_DEC >= dt_min:
            dt *= FIRE_F_DEC
        alpha = FIRE_ALPHA_START
    return n_pos, n_neg, dt, alpha, False, True


@njit(cache=True, inline="always")
def _list_expired(scale, s_build, smin, smax, skin, disp2):
    """Whether the Verlet list may miss a contact after displacements disp2 (squared, max) and box scaling."""
    ratio_s = scale / s_build
    margin = min(smin * (ratio_s - 1.0), smax * (ratio_s - 1.0)) + skin * ratio_s
    return 2.0 * scale * np.sqrt(disp2) >= margin


@njit(cache=True, parallel=True)
def _fire_update_blocks(y, vy, fy, y_build, scale, dt, alpha, mix, back, out):
    """One FIRE position update, with the half step back first if ``back``.

    ``out[b]``: the largest squared displacement in block b since the last list build.
    """
    n = y.shape[0]
    for b in prange(out.shape[0]):
        disp2 = 0.0
        for i in range(b * BLOCK, min(n, (b + 1) * BLOCK)):
            vx = vy[i, 0]
            vz = vy[i, 1]
            if back:
                y[i, 0] -= 0.5 * dt * vx
                y[i, 1] -= 0.5 * dt * vz
                vx = 0.0
                vz = 0.0
            fx = scale * fy[i, 0]
            fz = scale * fy[i, 1]
            vx = (1.0 - alpha) * (vx + dt * fx) + mix * fx
            vz = (1.0 - alpha) * (vz + dt * fz) + mix * fz
            vy[i, 0] = vx
            vy[i, 1] = vz
            y[i, 0] += dt * vx
            y[i, 1] += dt * vz
            ddx = y[i, 0] - y_build[i, 0]
            ddy = y[i, 1] - y_build[i, 1]
            dd = ddx * ddx + ddy * ddy
            if dd > disp2:
                disp2 = dd
        out[b] = disp2


@njit(cache=True)
def no_verlet_list():
    """The empty Verlet list of :func:`fire_minimize_verlet` (the first call builds one)."""
    return (np.empty(0, dtype=np.int32), np.empty(0, dtype=np.int32), np.empty((0, 1), dtype=np.int32),
            np.empty((0, 2)), np.zeros(1))


@njit(cache=True)
def _max_displacement2(y, y_build):
    """The largest squared displacement ``|y_i - y_build_i|^2``."""
    disp2 = 0.0
    for i in range(y.shape[0]):
        ddx = y[i, 0] - y_build[i, 0]
        ddy = y[i, 1] - y_build[i, 1]
        disp2 = max(disp2, ddx * ddx + ddy * ddy)
    return disp2


@njit(cache=True)
def fire_minimize_parallel(
    y,
    radius,
    box_ref,
    log_strain,
    p_target,
    box_dof,
    box_mass,
    ftol,
    ptol,
    dt0,
    max_steps,
    skin,
    vy,
    ctrl,
    exponent=2.0,
):
    """:func:`fire_minimize` in parallel: the same arguments, results and FIRE 2.0 rules.

    One call of :func:`fire_minimize_verlet` with a fresh Verlet list (see there).
    """
    out = fire_minimize_verlet(y, radius, box_ref, log_strain, p_target, box_dof, box_mass, ftol, ptol, dt0,
                               max_steps, skin, vy, ctrl, no_verlet_list(), exponent)
    _wrap(y, box_ref)
    return out[0], out[1], out[2], out[3], out[4], out[5]


@njit(cache=True)
def fire_minimize_verlet(
    y,
    radius,
    box_ref,
    log_strain,
    p_target,
    box_dof,
    box_mass,
    ftol,
    ptol,
    dt0,
    max_steps,
    skin,
    vy,
    ctrl,
    verlet,
    exponent=2.0,
):
    """:func:`fire_minimize_parallel` with its Verlet list carried between calls.

    ``verlet`` is the list a previous call returned (or :func:`no_verlet_list`):
    kept if still valid for ``y`` and the box, else rebuilt. Returns the six
    results of :func:`fire_minimize` and the list, to pass to the next call of
    the same minimisation; ``y`` and ``box_ref`` must not change in between (a new state
    needs :func:`no_verlet_list`). ``y`` is wrapped into the box only when a
    list is built (wrapping changes the round-off of the later updates), so on
    return it may lie outside [0, box_ref) by up to the displacements since the
    last build. A minimisation run as several calls is then bit for bit the one
    call, and the calls spare the rebuild a fresh list costs: ~30 ms at
    N = 65536 (serial), against ~220 ms for a ``pipeline.jamming`` chunk of
    200 steps on two threads.

    The kernel itself:

    Forces by :func:`gather_forces` and the update by ``_fire_update_blocks``,
    both in parallel over blocks of ``BLOCK`` particles, every sum formed per block
    in a fixed order and then block by block: the trajectory does not depend on
    the number of threads (Numba's, ``NUMBA_NUM_THREADS`` or
    ``numba.set_num_threads``). It is not bit for bit the trajectory of
    :func:`fire_minimize`, whose sums run over pairs and particles in one order.
    Starting the parallel loops costs some microseconds per step, so that this
    pays off only at large N (``pipeline.jamming.PARALLEL_MIN_N``).
    """
    n = y.shape[0]
    dt_max = FIRE_DT_MAX_FACTOR * dt0
    dt_min = FIRE_DT_MIN_FACTOR * dt0
    ve, dt, alpha, n_pos, n_neg, total = _fire_state(vy, ctrl, dt0)
    eps = log_strain
    sqm = np.sqrt(box_mass)
    fy = np.empty((n, 2))
    nblock = (n + BLOCK - 1) // BLOCK
    sums = np.empty((nblock, 6))
    disp_block = np.empty(nblock)
    smin, smax = _contact_diameters(radius)

    pi, pj, slot, y_build, built = verlet
    carried = built[0] > 0.0 and y_build.shape[0] == n
    if not carried:
        _wrap(y, box_ref)
    scale = np.exp(eps)
    if 0.5 * box_ref * scale <= smax + skin:
        return eps, 0, STATUS_BOX_TOO_SMALL, np.inf, 0.0, 0, verlet
    if carried and _list_expired(scale, built[0], smin, smax, skin, _max_displacement2(y, y_build)):
        carried = False
    n_rebuilds = 0
    if carried:
        s_build = built[0]
    else:
        pi, pj = neighbour_pairs(y, radius, box_ref, scale, skin)
        pi, pj = pairs_by_particle(n, pi, pj)
        slot = incidence_table(n, pi, pj)
        y_build = y.copy()
        s_build = scale
        n_rebuilds = 1
    gx, gy, fd, ff = pair_work(pi.shape[0])

    virial, fsum, nc, power_y, vv, fmax2, f2sum = gather_forces(y, radius, box_ref, scale, pi, pj, slot,
                                                             gx, gy, fd, ff, fy, vy, sums, exponent)
    area = (box_ref * scale) ** 2
    steps = 0
    status = STATUS_MAX_STEPS
    ratio = np.inf
    pressure = virial / (2.0 * area)
    while True:
        # ---- convergence test on the current state
        status, ratio, pressure = _fire_test(virial, area, nc, fsum, fmax2, box_dof, p_target, ftol, ptol,
                                             steps, max_steps)
        if status >= 0:
            break
        steps += 1
        total += 1
        # generalised forces: scale * F on y, (virial - 2 p A)/sqrt(m) on eta
        fe = (virial - 2.0 * p_target * area) / sqm if box_dof else 0.0
        power = scale * power_y + ve * fe
        n_pos, n_neg, dt, alpha, stalled, back = _fire_adapt(power, n_pos, n_neg, total, dt, alpha, dt_max, dt_min)
        if stalled:
            status = STATUS_STALLED
            break
        if back:  # half step back, stop (the particles' in the update below)
            eps -= 0.5 * dt * ve / sqm
            ve = 0.0
        # semi-implicit Euler with FIRE mixing: |v|^2 after the Euler step from the sums
        # of the force evaluation, |v + dt s F|^2 = |v|^2 + 2 dt s F.v + (dt s)^2 |F|^2
        ve += dt * fe
        ds2 = dt * dt * scale * scale * f2sum
        if back:
            vnorm2 = ve * ve + ds2
        else:
            vnorm2 = ve * ve + max(0.0, vv + 2.0 * dt * scale * power_y + ds2)
        fnorm2 = fe * fe + scale * scale * f2sum
        if fnorm2 > 0.0:
            mix = alpha * np.sqrt(vnorm2 / fnorm2)
        else:
            mix = 0.0
        _fire_update_blocks(y, vy, fy, y_build, scale, dt, alpha, mix, back, disp_block)
        disp2 = 0.0
        for b in range(nblock):
            if disp_block[b] > disp2:
                disp2 = disp_block[b]
        ve = (1.0 - alpha) * ve + mix * fe
        eps += dt * ve / sqm
        scale = np.exp(eps)
        area = (box_ref * scale) ** 2
        # Verlet-list validity under displacement and box scaling
        if _list_expired(scale, s_build, smin, smax, skin, disp2):
            if 0.5 * box_ref * scale <= smax + skin:
                status = STATUS_BOX_TOO_SMALL
                break
            _wrap(y, box_ref)
            pi, pj = neighbour_pairs(y, radius, box_ref, scale, skin)
            pi, pj = pairs_by_particle(n, pi, pj)
            slot = incidence_table(n, pi, pj)
            gx, gy, fd, ff = pair_work(pi.shape[0])
            y_build[:, :] = y
            s_build = scale
            n_rebuilds += 1
        virial, fsum, nc, power_y, vv, fmax2, f2sum = gather_forces(y, radius, box_ref, scale, pi, pj,
                                                                 slot, gx, gy, fd, ff, fy, vy, sums, exponent)
    _save_fire_state(ctrl, ve, dt, alpha, n_pos, n_neg, total)
    built = np.full(1, s_build)
    return eps, steps, status, ratio, pressure, n_rebuilds, (pi, pj, slot, y_build, built)


@njit(cache=True)
def fire_minimize(
    y,
    radius,
    box_ref,
    log_strain,
    p_target,
    box_dof,
    box_mass,
    ftol,
    ptol,
    dt0,
    max_steps,
    skin,
    vy,
    ctrl,
    exponent=2.0,
):
    """FIRE 2.0 minimisation of the enthalpy H = U + p_target * L**2 (or of U).

    Semi-implicit Euler integration with the FIRE 2.0 rules of Guenole et al.
    (2020): mixing after the velocity update, half step back and velocity
    reset when the power P = F.v is not positive, ``dt`` only reduced after
    the initial ``N_delay`` steps. Degrees of freedom: the reference
    positions ``y`` (unit mass, generalised force ``scale * F_i``) and, if
    ``box_dof``, the log-strain ``eps`` of the box, L = box_ref * exp(eps),
    with mass ``box_mass`` and generalised force
    -dH/d eps = sum_c f_c r_c - 2 p_target L**2.

    Converged when ``max_i |F_i| / <f> < ftol`` (``<f>`` the mean contact force) and
    (if ``box_dof``) ``|p / p_target - 1| < ptol``.

    Serial; :func:`fire_minimize_parallel` is the same minimisation in parallel.

    Over 150 lines (issue 21's exception): a Numba kernel whose length is its FIRE loop.

    Parameters
    ----------
    y : (N, 2) float64
        Reference positions, modified in place (wrapped on return).
    radius : (N,) float64
    box_ref, log_strain, p_target : float
    box_dof : bool
    box_mass, ftol, ptol, dt0 : float
    max_steps : int
    skin : float
        Verlet skin (real units).
    vy : (N, 2) float64
        Velocities of ``y``, in and out (a continued minimisation resumes from them).
    ctrl : (6,) float64
        FIRE's own state, in and out: box velocity, dt, alpha, the counts of
        steps with P > 0 and with P <= 0, and the steps since the start.
        ``dt = ctrl[1] = 0`` starts afresh (zero velocities, dt = dt0,
        alpha = alpha_start), so that a minimisation split into calls of a
        few steps each follows the same FIRE rules as one call.
    exponent : float, optional
        Contact exponent of V = (k / alpha) delta^alpha (default 2, harmonic).

    Returns
    -------
    log_strain : float
    steps : int
    status : int
        STATUS_* code.
    ratio : float
        ``max_i |F_i| / <f>`` at exit.
    pressure : float
        Virial pressure at exit.
    n_rebuilds : int
        Number of Verlet-list rebuilds.
    """
    n = y.shape[0]
    dt_max = FIRE_DT_MAX_FACTOR * dt0
    dt_min = FIRE_DT_MIN_FACTOR * dt0
    ve, dt, alpha, n_pos, n_neg, total = _fire_state(vy, ctrl, dt0)
    eps = log_strain
    sqm = np.sqrt(box_mass)
    fy = np.empty((n, 2))
    smin, smax = _contact_diameters(radius)

    _wrap(y, box_ref)
    scale = np.exp(eps)
    if 0.5 * box_ref * scale <= smax + skin:
        return eps, 0, STATUS_BOX_TOO_SMALL, np.inf, 0.0, 0
    pi, pj = neighbour_pairs(y, radius, box_ref, scale, skin)
    y_build = y.copy()
    s_build = scale
    n_rebuilds = 1

    virial, fsum, nc, energy = verlet_forces(y, radius, box_ref, scale, pi, pj, fy, exponent)
    area = (box_ref * scale) ** 2
    steps = 0
    status = STATUS_MAX_STEPS
    ratio = np.inf
    pressure = virial / (2.0 * area)
    while True:
        # ---- convergence test on the current state
        fmax2 = 0.0
        power = 0.0  # P = F.v, fused with the force maximum
        for i in range(n):
            f2 = fy[i, 0] * fy[i, 0] + fy[i, 1] * fy[i, 1]
            if f2 > fmax2:
                fmax2 = f2
            power += fy[i, 0] * vy[i, 0] + fy[i, 1] * vy[i, 1]
        status, ratio, pressure = _fire_test(virial, area, nc, fsum, fmax2, box_dof, p_target, ftol, ptol,
                                             steps, max_steps)
        if status >= 0:
            break
        steps += 1
        total += 1
        # generalised forces: scale * F on y, (virial - 2 p A)/sqrt(m) on eta
        fe = (virial - 2.0 * p_target * area) / sqm if box_dof else 0.0
        power = scale * power + ve * fe
        n_pos, n_neg, dt, alpha, stalled, back = _fire_adapt(power, n_pos, n_neg, total, dt, alpha, dt_max, dt_min)
        if stalled:
            status = STATUS_STALLED
            break
        if back:  # half step back, stop
            for i in range(n):
                y[i, 0] -= 0.5 * dt * vy[i, 0]
                y[i, 1] -= 0.5 * dt * vy[i, 1]
                vy[i, 0] = 0.0
                vy[i, 1] = 0.0
            eps -= 0.5 * dt * ve / sqm
            ve = 0.0
        # semi-implicit Euler with FIRE mixing
        ve += dt * fe
        vnorm2 = ve * ve
        fnorm2 = fe * fe
        for i in range(n):
            vy[i, 0] += dt * scale * fy[i, 0]
            vy[i, 1] += dt * scale * fy[i, 1]
            vnorm2 += vy[i, 0] * vy[i, 0] + vy[i, 1] * vy[i, 1]
            fnorm2 += scale * scale * (fy[i, 0] * fy[i, 0] + fy[i, 1] * fy[i, 1])
        if fnorm2 > 0.0:
            mix = alpha * np.sqrt(vnorm2 / fnorm2)
        else:
            mix = 0.0
        disp2 = 0.0
        for i in range(n):
            vy[i, 0] = (1.0 - alpha) * vy[i, 0] + mix * scale * fy[i, 0]
            vy[i, 1] = (1.0 - alpha) * vy[i, 1] + mix * scale * fy[i, 1]
            y[i, 0] += dt * vy[i, 0]
            y[i, 1] += dt * vy[i, 1]
            ddx = y[i, 0] - y_build[i, 0]
            ddy = y[i, 1] - y_build[i, 1]
            dd = ddx * ddx + ddy * ddy
            if dd > disp2:
                disp2 = dd
        ve = (1.0 - alpha) * ve + mix * fe
        eps += dt * ve / sqm
        scale = np.exp(eps)
        area = (box_ref * scale) ** 2
        # Verlet-list validity under displacement and box scaling
        if _list_expired(scale, s_build, smin, smax, skin, disp2):
            if 0.5 * box_ref * scale <= smax + skin:
                status = STATUS_BOX_TOO_SMALL
                break
            _wrap(y, box_ref)
            pi, pj = neighbour_pairs(y, radius, box_ref, scale, skin)
            y_build[:, :] = y
            s_build = scale
            n_rebuilds += 1
        virial, fsum, nc, energy = verlet_forces(y, radius, box_ref, scale, pi, pj, fy, exponent)
    _wrap(y, box_ref)
    _save_fire_state(ctrl, ve, dt, alpha, n_pos, n_neg, total)
    return eps, steps, status, ratio, pressure, n_rebuilds
