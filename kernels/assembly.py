"""Numba kernels assembling the stiffness and damping matrices (paper eqn:KandB).

Each contact ``c = (i, j)`` contributes rank-one blocks ``coef * v v^T`` to the
(3N+1) x (3N+1) matrices, where ``v`` is a sparse vector over the degrees of
freedom touched by the contact.  The kernels return COO triplets
``(rows, cols, values)``; duplicates are summed by the caller (scipy's
COO -> CSR conversion).  Work and memory are O(contacts).

Degree-of-freedom layout (full, before any reduction)::

    u_ix = 2 i,  u_iy = 2 i + 1      (i = 0 .. N-1)
    theta_i = 2 N + i
    gamma = 3 N

Per contact with unit normal ``n = r_ij / |r_ij|`` (``r_ij = r_j - r_i``,
minimum image) and tangent ``t = (-n_y, n_x)``::

    Delta u_par  = a . Q,   a = (-n at u_i, +n at u_j, n.E r_ij at gamma)
    Delta u_perp = b . Q,   b = (-t at u_i, +t at u_j, t.E r_ij at gamma)
    sliding      = w . Q,   w = b - rho_i at theta_i - rho_j at theta_j

with ``E = diag(1/2, -1/2)``, so ``n.E r = |r| (n_x^2 - n_y^2) / 2`` and
``t.E r = -|r| n_x n_y``.

The normal part of K is ``k_c a a^T`` with the contact's normal stiffness
``k_c = d2V/d delta^2``: one ``k`` for every contact in :func:`stiffness_triplets`
(harmonic contacts, V = (k/2) delta^2), one per contact in
:func:`stiffness_triplets_per_contact` (V = (k / alpha) delta^alpha,
``k_c = (alpha - 1) k delta^(alpha - 2)``, e.g. Hertzian disks, alpha = 5/2).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _contact_frame(rx, ry, dist):
    nx = rx / dist
    ny = ry / dist
    tx = -ny
    ty = nx
    e_par = 0.5 * dist * (nx * nx - ny * ny)
    e_perp = -dist * nx * ny
    return nx, ny, tx, ty, e_par, e_perp


@njit(cache=True)
def _add_outer(rows, cols, vals, pos, idx, vec, m, coef):
    for p in range(m):
        for q in range(m):
            rows[pos] = idx[p]
            cols[pos] = idx[q]
            vals[pos] = coef * vec[p] * vec[q]
            pos += 1
    return pos


@njit(cache=True)
def _fill_contact_vector(idx, vec, a, b, g, cx, cy, e):
    """Entries of a contact vector over (u_a, u_b, gamma): (-c at u_a, +c at u_b, e at gamma)."""
    idx[0] = 2 * a
    idx[1] = 2 * a + 1
    idx[2] = 2 * b
    idx[3] = 2 * b + 1
    idx[4] = g
    vec[0] = -cx
    vec[1] = -cy
    vec[2] = cx
    vec[3] = cy
    vec[4] = e


@njit(cache=True)
def stiffness_triplets(i, j, rij, distance, force, k, prestress, n_particles):
    """COO triplets of K = d2U/dQ2 (eqn:V, eqn:KandB).

    Parameters
    ----------
    i, j : (M,) int64
        Contact end points, ``0 <= i, j < n_particles``.
    rij : (M, 2) float64
        Minimum-image vectors ``r_j - r_i``.
    distance : (M,) float64
        ``|r_ij|``.
    force : (M,) float64
        Contact forces ``f_ij`` (used only if ``prestress``).
    k : float
        Contact stiffness.
    prestress : bool
        Include the pre-stress term ``-(f_ij / r_ij) (Delta u_perp)^2``.
    n_particles : int
        N (sets the index of the strain DOF, 3N).

    Returns
    -------
    rows, cols : (L,) int64
    vals : (L,) float64
        ``L = 25 M`` (``50 M`` with pre-stress).
    """
    m_contacts = i.shape[0]
    per = 50 if prestress else 25
    n_trip = per * m_contacts
    rows = np.empty(n_trip, np.int64)
    cols = np.empty(n_trip, np.int64)
    vals = np.empty(n_trip, np.float64)
    idx = np.empty(5, np.int64)
    vec = np.empty(5, np.float64)
    g = 3 * n_particles
    pos = 0
    for c in range(m_contacts):
        a = i[c]
        b = j[c]
        nx, ny, tx, ty, e_par, e_perp = _contact_frame(rij[c, 0], rij[c, 1], distance[c])
        _fill_contact_vector(idx, vec, a, b, g, nx, ny, e_par)
        pos = _add_outer(rows, cols, vals, pos, idx, vec, 5, k)
        if prestress:
            _fill_contact_vector(idx, vec, a, b, g, tx, ty, e_perp)
            pos = _add_outer(rows, cols, vals, pos, idx, vec, 5, -force[c] / distance[c])
    return rows, cols, vals


@njit(cache=True)
def stiffness_triplets_per_contact(i, j, rij, distance, force, stiffness, prestress, n_particles):
    """:func:`stiffness_triplets` with a normal stiffness per contact (eqn:V with V = (k / alpha) delta^alpha).

    Parameters
    ----------
    i, j, rij, distance, force, prestress, n_particles : as in :func:`stiffness_triplets`
    stiffness : (M,) float64
        Normal stiffness k_c = (alpha - 1) k delta_c^(alpha - 2) of each contact.

    Returns
    -------
    rows, cols : (L,) int64
    vals : (L,) float64
        In the layout and order of :func:`stiffness_triplets`.
    """
    m_contacts = i.shape[0]
    per = 50 if prestress else 25
    n_trip = per * m_contacts
    rows = np.empty(n_trip, np.int64)
    cols = np.empty(n_trip, np.int64)
    vals = np.empty(n_trip, np.float64)
    idx = np.empty(5, np.int64)
    vec = np.empty(5, np.float64)
    g = 3 * n_particles
    pos = 0
    for c in range(m_contacts):
        a = i[c]
        b = j[c]
        nx, ny, tx, ty, e_par, e_perp = _contact_frame(rij[c, 0], rij[c, 1], distance[c])
        _fill_contact_vector(idx, vec, a, b, g, nx, ny, e_par)
        pos = _add_outer(rows, cols, vals, pos, idx, vec, 5, stiffness[c])
        if prestress:
            _fill_contact_vector(idx, vec, a, b, g, tx, ty, e_perp)
            pos = _add_outer(rows, cols, vals, pos, idx, vec, 5, -force[c] / distance[c])
    return rows, cols, vals


@njit(cache=True)
def damping_triplets(i, j, rij, distance, radius, b_par, b_perp, n_particles):
    """COO triplets of B = d2R/dQdot2 (eqn:R, eqn:KandB).

    Normal part ``b_par a a^T`` (25 entries per contact) and, if
    ``b_perp > 0``, sliding part ``b_perp w w^T`` (49 entries per contact),
    with ``w`` the sliding vector including the rotations (module docstring).

    Parameters
    ----------
    i, j, rij, distance : as in :func:`stiffness_triplets`
    radius : (N,) float64
        Disk radii rho_i.
    b_par, b_perp : float
        Normal and tangential damping coefficients.
    n_particles : int

    Returns
    -------
    rows, cols : (L,) int64
    vals : (L,) float64
    """
    m_contacts = i.shape[0]
    sliding = b_perp > 0.0
    per = 25 + (49 if sliding else 0)
    n_trip = per * m_contacts
    rows = np.empty(n_trip, np.int64)
    cols = np.empty(n_trip, np.int64)
    vals = np.empty(n_trip, np.float64)
    idx = np.empty(7, np.int64)
    vec = np.empty(7, np.float64)
    n = n_particles
    g = 3 * n
    pos = 0
    for c in range(m_contacts):
        a = i[c]
        b = j[c]
        nx, ny, tx, ty, e_par, e_perp = _contact_frame(rij[c, 0], rij[c, 1], distance[c])
        _fill_contact_vector(idx, vec, a, b, g, nx, ny, e_par)
        pos = _add_outer(rows, cols, vals, pos, idx, vec, 5, b_par)
        if sliding:
            idx[5] = 2 * n + a
            idx[6] = 2 * n + b
            _fill_contact_vector(idx, vec, a, b, g, tx, ty, e_perp)
            vec[5] = -radius[a]
            vec[6] = -radius[b]
            pos = _add_outer(rows, cols, vals, pos, idx, vec, 7, b_perp)
    return rows, cols, vals


@njit(cache=True)
def relative_displacement_kernel(i, j, rij, distance, radius, ux, uy, theta, gamma):
    """Per-contact relative displacements of a (real) full DOF vector.

    Parameters
    ----------
    i, j, rij, distance, radius : contact geometry (see module docstring)
    ux, uy, theta : (N,) float64
        Displacements and rotations.
    gamma : float
        Strain.

    Returns
    -------
    par, perp, slide : (M,) float64
        ``Delta u_par``, ``Delta u_perp`` (eqn:V, eqn:Gamma) and the sliding
        ``Delta u_perp - rho_i theta_i - rho_j theta_j`` (eqn:R).
    """
    m_contacts = i.shape[0]
    par = np.empty(m_contacts)
    perp = np.empty(m_contacts)
    slide = np.empty(m_contacts)
    for c in range(m_contacts):
        a = i[c]
        b = j[c]
        nx, ny, tx, ty, e_par, e_perp = _contact_frame(rij[c, 0], rij[c, 1], distance[c])
        dx = ux[b] - ux[a]
        dy = uy[b] - uy[a]
        par[c] = dx * nx + dy * ny + gamma * e_par
        perp[c] = dx * tx + dy * ty + gamma * e_perp
        slide[c] = perp[c] - radius[a] * theta[a] - radius[b] * theta[b]
    return par, perp, slide
