"""Numba kernels for jammed packings of soft spheres in a periodic cube (d = 3; issue 26).

The three-dimensional counterparts of :mod:`kernels.jamming` (which stays the
d = 2 code, unchanged, so that packings of disks stay bit for bit what they
were). Arrays in, arrays out, no I/O; every kernel is ``@njit(cache=True)``
and every helper it calls lives in this module (Numba's cache does not
notice edits in other files). What does not depend on d is not repeated
here: rattler removal is :func:`kernels.jamming.remove_rattlers`, called with
``min_contacts = d + 1 = 4``.

Conventions (those of :mod:`kernels.jamming`, in three coordinates)
-------------------------------------------------------------------
* Positions are stored in a *reference* periodic cube of side ``box_ref``;
  real positions are ``scale * y`` with ``scale = exp(log_strain)`` (the box
  is a degree of freedom of the enthalpy minimisation). At fixed box
  ``scale = 1``.
* The pair potential is V = (k / alpha) delta^alpha, delta = rho_i + rho_j - r_ij > 0,
  k = 1 (eqn:V): the contact force is f_ij = delta_ij^(alpha - 1), ``exponent``
  = alpha the last argument of the force kernels and the minimiser (2 when
  omitted; 5/2 for Hertzian spheres). At alpha == 2.0 no power is taken (f = delta).
* The virial pressure is p = sum_c f_c r_c / (d L^d) with d = 3, and the
  enthalpy H = U + p L^3, whose box force is -dH/d eps = sum_c f_c r_c - 3 p L^3.
* Minimum-image differences apply the periodic shift to a coordinate before
  the subtraction (exact by Sterbenz' lemma), as in 2D.
* Contacts (:func:`contacts`) are returned in ascending (i, j) order, which
  the numpy path of :func:`pipeline.packing.contact_state` reproduces, so that
  both give the same forces bit for bit.

Only a serial FIRE kernel is written (:func:`fire_minimize`): the parallel
gather of :mod:`kernels.jamming` pays off from N = 8192 disks on, beyond the
3D packings made today (N <= 8000, issue 26).
"""

from __future__ import annotations

import numpy as np
from numba import njit

# FIRE 2.0 parameters, Guenole et al., Comp. Mat. Sci. 175, 109584 (2020), table 1
# (the values of kernels.jamming: the same protocol in every d).
FIRE_N_DELAY = 20
FIRE_N_NEG_MAX = 2000
FIRE_F_INC = 1.1
FIRE_F_DEC = 0.5
FIRE_ALPHA_START = 0.25
FIRE_F_ALPHA = 0.99
FIRE_DT_MAX_FACTOR = 10.0
FIRE_DT_MIN_FACTOR = 0.02

# status codes of fire_minimize (the values of kernels.jamming)
STATUS_CONVERGED = 0
STATUS_MAX_STEPS = 1
STATUS_STALLED = 2
STATUS_UNJAMMED = 3
STATUS_BOX_TOO_SMALL = 4

#: the dimension of these kernels
DIM = 3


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
    for i in range(y.shape[0]):
        for a in range(DIM):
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
    """Record pair (i, j) if ``scale * |y_j - y_i| < rho_i + rho_j + skin``; the new count."""
    dx = _min_image(y[i, 0], y[j, 0], box, half)
    dy = _min_image(y[i, 1], y[j, 1], box, half)
    dz = _min_image(y[i, 2], y[j, 2], box, half)
    c = (radius[i] + radius[j] + skin) / scale
    if dx * dx + dy * dy + dz * dz < c * c:
        if count < pi.shape[0]:
            pi[count] = i
            pj[count] = j
        count += 1
    return count


@njit(cache=True)
def _cell_of(v, width, ncell):
    """The cell index of a wrapped coordinate (the last cell for round-up at the box edge)."""
    c = int(v / width)
    if c >= ncell:
        c = ncell - 1
    return c


@njit(cache=True)
def _fill_pairs(y, radius, box, scale, skin, pi, pj):
    """Pairs i < j with ``scale * |y_j - y_i| < rho_i + rho_j + skin``, by a cell list.

    A cubic cell list of at least 3 cells per side (all pairs otherwise);
    ``y`` wrapped into [0, box). Returns the number of pairs, or -(needed)
    if ``pi``/``pj`` are too short.
    """
    n = y.shape[0]
    half = 0.5 * box
    rmax = 0.0
    for i in range(n):
        rmax = max(rmax, radius[i])
    cut = (2.0 * rmax + skin) / scale  # reference units
    count = 0
    ncell = int(np.floor(box / cut))
    if ncell < 3:
        for i in range(n):
            for j in range(i + 1, n):
                count = _add_if_close(y, radius, i, j, box, half, scale, skin, pi, pj, count)
        return -count if count > pi.shape[0] else count
    width = box / ncell
    head = np.full(ncell * ncell * ncell, -1, dtype=np.int64)
    nxt = np.empty(n, dtype=np.int64)
    for i in range(n):
        c = (_cell_of(y[i, 0], width, ncell) * ncell + _cell_of(y[i, 1], width, ncell)) * ncell \
            + _cell_of(y[i, 2], width, ncell)
        nxt[i] = head[c]
        head[c] = i
    for cx in range(ncell):
        for cy in range(ncell):
            for cz in range(ncell):
                i = head[(cx * ncell + cy) * ncell + cz]
                while i >= 0:
                    for ox in range(-1, 2):
                        nx = (cx + ox) % ncell
                        for oy in range(-1, 2):
                            ny = (cy + oy) % ncell
                            for oz in range(-1, 2):
                                nz = (cz + oz) % ncell
                                j = head[(nx * ncell + ny) * ncell + nz]
                                while j >= 0:
                                    if j > i:
                                        count = _add_if_close(y, radius, i, j, box, half, scale, skin,
                                                              pi, pj, count)
                                    j = nxt[j]
                    i = nxt[i]
    return -count if count > pi.shape[0] else count


@njit(cache=True)
def neighbour_pairs(y, radius, box, scale, skin):
    """Verlet list: all pairs i < j closer than rho_i + rho_j + skin (real units).

    Parameters
    ----------
    y : (N, 3) float64
        Reference positions, wrapped into [0, box).
    radius : (N,) float64
    box : float
        Reference box side; real distances are ``scale`` times reference ones.
    scale, skin : float

    Returns
    -------
    pi, pj : (P,) int64
    """
    cap = 16 * y.shape[0] + 16
    while True:
        pi = np.empty(cap, dtype=np.int64)
        pj = np.empty(cap, dtype=np.int64)
        count = _fill_pairs(y, radius, box, scale, skin, pi, pj)
        if count >= 0:
            return pi[:count].copy(), pj[:count].copy()
        cap = -count + 16


@njit(cache=True)
def contacts(x, radius, box):
    """All overlapping pairs of a packing at fixed box, in ascending (i, j) order.

    Parameters
    ----------
    x : (N, 3) float64
        Positions wrapped into [0, box).
    radius : (N,) float64
    box : float

    Returns
    -------
    ci, cj : (M,) int64
        Contacting pairs, i < j, sorted by i then j.
    rij : (M, 3) float64
        Minimum-image vector r_j - r_i.
    dist : (M,) float64
        Centre distances (overlap rho_i + rho_j - dist > 0).
    """
    n = x.shape[0]
    pi, pj = neighbour_pairs(x, radius, box, 1.0, 0.0)
    half = 0.5 * box
    key = np.empty(pi.shape[0], dtype=np.int64)
    r = np.empty((pi.shape[0], DIM))
    dd = np.empty(pi.shape[0])
    m = 0
    for p in range(pi.shape[0]):
        i = pi[p]
        j = pj[p]
        dx = _min_image(x[i, 0], x[j, 0], box, half)
        dy = _min_image(x[i, 1], x[j, 1], box, half)
        dz = _min_image(x[i, 2], x[j, 2], box, half)
        d = np.sqrt(dx * dx + dy * dy + dz * dz)
        if radius[i] + radius[j] - d > 0.0:
            key[m] = i * n + j
            r[m, 0] = dx
            r[m, 1] = dy
            r[m, 2] = dz
            dd[m] = d
            m += 1
    order = np.argsort(key[:m])
    ci = np.empty(m, dtype=np.int64)
    cj = np.empty(m, dtype=np.int64)
    rij = np.empty((m, DIM))
    dist = np.empty(m)
    for q in range(m):
        p = order[q]
        ci[q] = key[p] // n
        cj[q] = key[p] % n
        for a in range(DIM):
            rij[q, a] = r[p, a]
        dist[q] = dd[p]
    return ci, cj, rij, dist


@njit(cache=True)
def net_forces(n, ci, cj, rij, dist, radius, exponent=2.0):
    """Net contact force on every particle, F_i = sum_j f_ij (r_i - r_j) / r_ij.

    ``f_ij = delta_ij^(alpha - 1)`` (``delta_ij`` itself at alpha = 2), summed in
    contact order, i then j, per contact (as ``pipeline.packing``'s numpy path).

    Returns
    -------
    force : (N, 3) float64
    """
    force = np.zeros((n, DIM))
    for c in range(ci.shape[0]):
        i = ci[c]
        j = cj[c]
        f = radius[i] + radius[j] - dist[c]
        if exponent != 2.0:
            f = f ** (exponent - 1.0)
        for a in range(DIM):
            fa = f * rij[c, a] / dist[c]
            force[i, a] -= fa
            force[j, a] += fa
    return force


@njit(cache=True)
def verlet_forces(y, radius, box, scale, pi, pj, fy, exponent=2.0):
    """Net contact forces over a Verlet list (the force evaluation of FIRE), and the energy.

    Parameters
    ----------
    y : (N, 3) float64
        Reference positions in the reference cube of side ``box``.
    radius : (N,) float64
    box : float
        Reference box side; real distances are ``scale`` times reference ones.
    scale : float
        e^eps, the box scale.
    pi, pj : (P,) int64
        Verlet list (:func:`neighbour_pairs`); the pairs that overlap are the contacts.
    fy : (N, 3) float64
        Output: the real net contact force -dU/dr_i on every particle (overwritten).
    exponent : float, optional
        Contact exponent alpha: f_c = delta_c^(alpha - 1) (default 2, f_c = delta_c).

    Returns
    -------
    virial : float
        sum_c f_c r_c (real units).
    fsum : float
        sum_c f_c.
    n_contacts : int
    energy : float
        U = sum_c delta_c^alpha / alpha (k = 1).
    """
    n = y.shape[0]
    half = 0.5 * box
    for i in range(n):
        for a in range(DIM):
            fy[i, a] = 0.0
    virial = 0.0
    fsum = 0.0
    nc = 0
    energy = 0.0
    for p in range(pi.shape[0]):
        i = pi[p]
        j = pj[p]
        dx = _min_image(y[i, 0], y[j, 0], box, half) * scale
        dy = _min_image(y[i, 1], y[j, 1], box, half) * scale
        dz = _min_image(y[i, 2], y[j, 2], box, half) * scale
        d2 = dx * dx + dy * dy + dz * dz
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
            fy[i, 2] -= g * dz
            fy[j, 0] += g * dx
            fy[j, 1] += g * dy
            fy[j, 2] += g * dz
            virial += f * d
            fsum += f
            nc += 1
    return virial, fsum, nc, energy


# ---- the FIRE 2.0 rules (scalars only; those of kernels.jamming, with the d = 3 pressure)


@njit(cache=True, inline="always")
def _fire_state(vy, ctrl, dt0):
    """FIRE's state from ``ctrl`` (``ctrl[1] = 0``: a fresh start, velocities zeroed first)."""
    if ctrl[1] == 0.0:
        for i in range(vy.shape[0]):
            for a in range(DIM):
                vy[i, a] = 0.0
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
    """Smallest and largest contact distance 2 r of the spheres (the Verlet list's validity margin)."""
    rmin = 1e300
    rmax = 0.0
    for i in range(radius.shape[0]):
        rmin = min(rmin, radius[i])
        rmax = max(rmax, radius[i])
    return 2.0 * rmin, 2.0 * rmax


@njit(cache=True, inline="always")
def _fire_test(virial, volume, nc, fsum, fmax2, box_dof, p_target, ftol, ptol, steps, max_steps):
    """The convergence test on the current state: ``(status, ratio, pressure)``, status -1 to go on."""
    pressure = virial / (DIM * volume)
    ratio = np.sqrt(fmax2) / (fsum / nc) if nc > 0 else np.inf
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
    """FIRE 2.0's response to the power P: ``(n_pos, n_neg, dt, alpha, stalled, back)``."""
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


@njit(cache=True)
def _fire_sums(fy, vy):
    """``max_i |F_i|^2`` and the power P = sum_i F_i . v_i."""
    fmax2 = 0.0
    power = 0.0
    for i in range(fy.shape[0]):
        f2 = fy[i, 0] * fy[i, 0] + fy[i, 1] * fy[i, 1] + fy[i, 2] * fy[i, 2]
        fmax2 = max(fmax2, f2)
        power += fy[i, 0] * vy[i, 0] + fy[i, 1] * vy[i, 1] + fy[i, 2] * vy[i, 2]
    return fmax2, power


@njit(cache=True)
def _fire_move(y, vy, fy, y_build, scale, dt, alpha, fe, ve, back):
    """One FIRE 2.0 move of the particles (half step back first if ``back``); largest squared displacement.

    Semi-implicit Euler, v += dt scale F, then the mixing
    v = (1 - alpha) v + alpha |v| / |F| scale F with the norms over particles and
    box (``fe``, ``ve``: the box's generalised force and its velocity after its
    own Euler step). Returns (mix, disp2).
    """
    n = y.shape[0]
    if back:
        for i in range(n):
            for a in range(DIM):
                y[i, a] -= 0.5 * dt * vy[i, a]
                vy[i, a] = 0.0
    vnorm2 = ve * ve
    fnorm2 = fe * fe
    for i in range(n):
        for a in range(DIM):
            vy[i, a] += dt * scale * fy[i, a]
            vnorm2 += vy[i, a] * vy[i, a]
            fnorm2 += scale * scale * (fy[i, a] * fy[i, a])
    mix = alpha * np.sqrt(vnorm2 / fnorm2) if fnorm2 > 0.0 else 0.0
    disp2 = 0.0
    for i in range(n):
        dd = 0.0
        for a in range(DIM):
            vy[i, a] = (1.0 - alpha) * vy[i, a] + mix * scale * fy[i, a]
            y[i, a] += dt * vy[i, a]
            da = y[i, a] - y_build[i, a]
            dd += da * da
        disp2 = max(disp2, dd)
    return mix, disp2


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
    """FIRE 2.0 minimisation of the enthalpy H = U + p_target L^3 of spheres (or of U at fixed box).

    :func:`kernels.jamming.fire_minimize` in d = 3, the same arguments,
    results and rules: semi-implicit Euler with the FIRE 2.0 rules of Guenole
    et al. (2020) on the reference positions ``y`` (unit mass, generalised
    force ``scale * F_i``) and, if ``box_dof``, the box log-strain eps,
    L = box_ref e^eps, of mass ``box_mass`` and generalised force
    -dH/d eps = sum_c f_c r_c - 3 p_target L^3.

    Converged when ``max_i |F_i| / <f> < ftol`` and (with ``box_dof``)
    ``|p / p_target - 1| < ptol``, p = sum_c f_c r_c / (3 L^3).

    Parameters
    ----------
    y : (N, 3) float64
        Reference positions, modified in place (wrapped on return).
    radius : (N,) float64
    box_ref, log_strain, p_target : float
    box_dof : bool
    box_mass, ftol, ptol, dt0 : float
    max_steps : int
    skin : float
        Verlet skin (real units).
    vy : (N, 3) float64
        Velocities of ``y``, in and out.
    ctrl : (6,) float64
        FIRE's own state, in and out (``ctrl[1] = 0``: a fresh start; see the 2D kernel).
    exponent : float, optional
        Contact exponent alpha of V = (k / alpha) delta^alpha (default 2).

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
        Number of Verlet-list builds.
    """
    n = y.shape[0]
    dt_max = FIRE_DT_MAX_FACTOR * dt0
    dt_min = FIRE_DT_MIN_FACTOR * dt0
    ve, dt, alpha, n_pos, n_neg, total = _fire_state(vy, ctrl, dt0)
    eps = log_strain
    sqm = np.sqrt(box_mass)
    fy = np.empty((n, DIM))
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
    side = box_ref * scale
    volume = side * side * side
    steps = 0
    status = STATUS_MAX_STEPS
    ratio = np.inf
    pressure = virial / (DIM * volume)
    while True:
        fmax2, power = _fire_sums(fy, vy)
        status, ratio, pressure = _fire_test(virial, volume, nc, fsum, fmax2, box_dof, p_target, ftol, ptol,
                                             steps, max_steps)
        if status >= 0:
            break
        steps += 1
        total += 1
        fe = (virial - DIM * p_target * volume) / sqm if box_dof else 0.0
        power = scale * power + ve * fe
        n_pos, n_neg, dt, alpha, stalled, back = _fire_adapt(power, n_pos, n_neg, total, dt, alpha, dt_max,
                                                             dt_min)
        if stalled:
            status = STATUS_STALLED
            break
        if back:
            eps -= 0.5 * dt * ve / sqm
            ve = 0.0
        ve += dt * fe
        mix, disp2 = _fire_move(y, vy, fy, y_build, scale, dt, alpha, fe, ve, back)
        ve = (1.0 - alpha) * ve + mix * fe
        eps += dt * ve / sqm
        scale = np.exp(eps)
        side = box_ref * scale
        volume = side * side * side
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
