"""Stiffness and damping matrices of a jammed packing (paper sec. II, eqn:V, eqn:R, eqn:KandB).

Model (units k = 1, tau0 = 1)
-----------------------------
Degrees of freedom, over the N' particles left after rattler removal (d = 2; d = 3 below)::

    Q = (u_1x, u_1y, ..., u_N'x, u_N'y, theta_1 .. theta_N', gamma)

``gamma`` is a pure-shear strain: the relative displacement at a contact is
``Delta u_ij = u_j - u_i + gamma E r_ij`` with ``E = diag(1/2, -1/2)`` and
``r_ij = r_j - r_i`` the minimum-image vector; ``Omega = L^2`` and
``sigma_hat = (0, ..., 0, Omega)`` so that ``G* = sigma / gamma`` (eqn:Gstar,
eqn:osc_eom).  Per contact ``n = r_ij / |r_ij|`` and ``t = (-n_y, n_x)``
(``t = z x n``)::

    U = 1/2 sum [k_ij (Delta u_par)^2 - (f_ij / r_ij) (Delta u_perp)^2]        (eqn:V)
    R = 1/2 sum [b_par (Delta udot_par)^2
                 + b_perp (Delta udot_perp - rho_i thetadot_i - rho_j thetadot_j)^2]   (eqn:R)

with ``Delta u_par = Delta u . n``, ``Delta u_perp = Delta u . t``,
``b_par = k tau0``, ``b_perp = beta k tau0`` (``beta >= 0``); the pre-stress
term (``prestress=True``) is off by default, as in the paper.
``K = d2U/dQ2`` and ``B = d2R/dQdot2`` (eqn:KandB).

Contact law: V = (k / alpha) delta^alpha, alpha the packing's
``contact_exponent`` (:func:`pipeline.packing.contact_exponent_of`): the
force f_ij = k delta_ij^(alpha - 1) and the normal stiffness
k_ij = d2V/d delta^2 = (alpha - 1) k delta_ij^(alpha - 2) of each contact.
Harmonic contacts (alpha = 2, the default) have k_ij = k for all, assembled
as before; Hertzian disks have alpha = 5/2. The damping of eqn:R stays
linear in the velocities (``b_par``, ``b_perp`` do not depend on delta) at
every alpha. In units where k_eff = k <delta>^(alpha - 2), the typical
contact stiffness, and tau_eff = b_par / k_eff, a non-harmonic packing's
G* / k_eff against omega tau_eff is what a harmonic one's G* / k is against
omega tau0 (the rescaling is the analyses' to do).

Rotation sign convention: ``theta_i`` is counter-clockwise.  The contact point
of disk i sits at ``r_i + rho_i n`` and moves with ``udot_i + thetadot_i z x
(rho_i n) = udot_i + rho_i thetadot_i t``; that of disk j sits at
``r_j - rho_j n`` and moves with ``udot_j - rho_j thetadot_j t``.  The
tangential slip velocity of j relative to i is therefore
``Delta udot_perp - rho_i thetadot_i - rho_j thetadot_j``, the combination in
eqn:R (counter-rotating gears with ``rho_i thetadot_i = -rho_j thetadot_j``
do not slip).

Reduced system (:class:`LinearSystem`)
--------------------------------------
* Translations: both K and B annihilate the two rigid translations, and
  ``sigma_hat`` has no component along them.  Grounding one particle (its two
  displacement DOFs set to zero; particle 0 of the non-rattlers) restricts the
  quadratic forms to a complement of the translations, on which they equal
  the forms on the quotient space.  Hence the strain response (``gamma`` for
  given ``sigma``) and every nonzero eigenvalue of the pencil (K, B) are
  unchanged, exactly; eigenvectors differ by a rigid translation only, which
  does not change relative displacements, ``<s|B|s>`` or ``<s|sigma_hat>``.
* beta = 0: K and B have no rotational entries; the rotations decouple and
  are dropped.
* beta > 0: K has no rotational entries, so (K, B) has N' zero eigenrates.
  Eliminating the rotations exactly gives ``K_kk + i omega S`` with
  ``S = B_kk - B_k,theta B_theta,theta^-1 B_theta,k`` (k = displacements and
  strain), independent of omega.  ``B_theta,theta^-1`` is dense, so the
  sparse system keeps the rotations as unknowns (the elimination is then done
  exactly by the sparse factorisation or Krylov solve), rescaled to
  ``phi_i = sqrt(beta) rho_i theta_i`` so that their block of B is O(1);
  :meth:`LinearSystem.condensed_damping` returns the dense S for dense
  methods.  For any omega > 0 the two formulations give the same G*.
* The strain DOF couples to every contact: it is kept as a dense border,
  ``G* = (c - a^T A^-1 a) / Omega`` with ``A = K + i omega B`` over the
  interior DOFs, ``a = k_s + i omega b_s`` and ``c = k_c + i omega b_c``.

Condensations
-------------
:class:`RotationCondensation` is the one implementation of the exact
elimination of the rotations: ``phi = -B_phi,phi^-1 B_phi,k v_k`` (the
rotations that relax the torque balance of a field with displacements and
strain ``v_k``), the condensed damping S as a dense matrix, as a matrix-free
operator and as the quadratic form ``v_k^T S v_k = min_phi Q^T B Q``, all from
one sparse factorisation of ``B_phi,phi`` (:func:`pipeline.linalg.factorize`).  The
condensed layout is ``k = (displacements of particles 1..N'-1, gamma)``,
length :attr:`LinearSystem.n_condensed`.
:func:`relative_displacement_operators` gives the per-contact relative
displacements of eqn:V and the sliding of eqn:R as sparse maps of bordered
vectors.

Dimension
---------
The counts, the strain ``E`` and the contact frame come from
:mod:`pipeline.dimension`, read from the geometry (``dimension_of``: the
width of ``rij``). d = 2 is assembled as above, by numpy up to
:data:`NUMPY_ASSEMBLY_MAX_N` particles and by the Numba kernels of
:mod:`kernels.assembly` (written for disks) above.

d = 3 (spheres, issue 26) is assembled by numpy at every size, as sums over
the per-contact maps of :func:`contact_maps` (one sparse product). Its layout is
``(u_1x, u_1y, u_1z, ..., theta_1x, theta_1y, theta_1z, ..., gamma)``,
``E = diag(1/2, -1/2, 0)``, ``Omega = L^3``; each contact has two tangents
``t_1``, ``t_2 = n x t_1`` (:meth:`pipeline.dimension.Dimension.contact_frame`)
and::

    U = 1/2 sum [k_ij (Delta u_par)^2 - (f_ij / r_ij) |Delta u_perp|^2]
    R = 1/2 sum [b_par (Delta udot_par)^2
                 + b_perp sum_k (t_k . (Delta udot - (rho_i thetadot_i + rho_j thetadot_j) x n))^2]

(the contact point of i at ``r_i + rho_i n`` moves with
``udot_i + thetadot_i x rho_i n``, that of j at ``r_j - rho_j n`` with
``udot_j - thetadot_j x rho_j n``; ``sum_k (t_k . a)^2 = |(1 - n n^T) a|^2``
does not depend on the choice of ``t_1``). The rotations enter the sliding
along ``t_k`` through ``-rho_i (n x t_k)``
(:meth:`pipeline.dimension.Dimension.rotation_axes`), so a spin about the
normal of a contact is not damped at that contact.

The rotational block of B in d = 3 is
``B_theta,theta: theta^T B theta = b_perp sum_c |(1 - n n^T)(rho_i theta_i + rho_j theta_j)|^2``.
Its null vectors are the rotations with ``rho_i theta_i + rho_j theta_j``
parallel to ``n_ij`` at every contact: 3 N' unknowns against 2 M = z N'
conditions (z ~ 2d = 6 for a jammed packing), so a disordered contact network
has none, which ``tests/test_matrices3d.py`` checks (the smallest eigenvalue
of ``B_phi,phi`` of a jammed sphere packing and of an FCC crystal, both away
from zero). Lattices that are bipartite along every axis have them (a
simple-cubic crystal: spins about x alternating from plane to plane along y
and z, of any amplitude in each plane normal to x, 3 n in all for n^3 spheres);
there, as for a bipartite disk network in d = 2, a sparse LU of ``B_phi,phi``
can succeed with pivots at round-off, so in d = 3 its factorisation is
checked by one solve (``_refuse_undamped_rotations``: a condition estimate above
:data:`UNDAMPED_ROTATION_CONDITION`) and refused with
:class:`~pipeline.errors.SolverError` rather than condense through a
singular block. Such a null vector has no stiffness, no damping and no
coupling to any other DOF (B is semi-definite), so it does not enter G*;
but a solve through the singular block amplifies round-off along it.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pipeline.dimension import dimension, dimension_of
from pipeline.errors import InputError, SolverError, UnjammedError
from pipeline.linalg import factorize
from pipeline.packing import CONTACT_EXPONENT, contact_exponent_of, contact_geometry, contact_stiffness

logger = logging.getLogger(__name__)

__all__ = [
    "LinearSystem",
    "RotationCondensation",
    "stiffness_matrix",
    "damping_matrix",
    "linear_system",
    "full_dof_count",
    "check_system",
    "condensed_damping_operator",
    "contact_maps",
    "relative_displacement_operators",
]

_GEOMETRY_FIELDS = ("radius", "i", "j", "rij", "distance", "force", "box_length")
#: Up to this many particles K and B are assembled with numpy (:func:`stiffness_triplets_numpy`), the
#: same triplets in the same order as the Numba kernels of :mod:`kernels.assembly`: a command on such a
#: packing does not pay Numba's import and first dispatch (~0.5 s) for a few milliseconds of assembly.
NUMPY_ASSEMBLY_MAX_N = 4096
#: In d = 3 a factorisation of ``B_phi,phi`` whose solve of a random right-hand side grows by more than
#: this (an estimate of its condition number; ``B_phi,phi`` is O(1) after the ``sqrt(beta) rho`` rescaling)
#: means undamped rotations (module docstring): refused instead of condensing through a singular block.
UNDAMPED_ROTATION_CONDITION = 1e12


def full_dof_count(n_particles: int, dim=None) -> int:
    """Number of DOFs of the full model, 3 N' + 1 in d = 2 (displacements, rotations, strain).

    ``dim`` is a :class:`pipeline.dimension.Dimension` (default: disks);
    :meth:`~pipeline.dimension.Dimension.full_dof_count`.
    """
    return (dim or dimension()).full_dof_count(n_particles)


def _check_geometry(geometry) -> None:
    missing = [f for f in _GEOMETRY_FIELDS if not hasattr(geometry, f)]
    if missing:
        raise InputError(
            f"expected a Packing or a ContactGeometry; object of type {type(geometry).__name__} "
            f"lacks {', '.join(missing)}"
        )
    n = int(np.asarray(geometry.radius).shape[0])
    i = np.asarray(geometry.i)
    j = np.asarray(geometry.j)
    if i.shape != j.shape or i.ndim != 1:
        raise InputError("contact index arrays i and j must be 1-d of equal length")
    if i.size and (i.min() < 0 or j.min() < 0 or i.max() >= n or j.max() >= n):
        raise InputError(f"contact indices out of range 0..{n - 1}")
    if i.size and np.any(i == j):
        raise InputError("a contact joins a particle to itself")
    d = np.asarray(geometry.distance, dtype=float)
    if d.size and not (np.all(np.isfinite(d)) and d.min() > 0):
        raise InputError("contact distances must be finite and positive")
    if not np.all(np.isfinite(np.asarray(geometry.force, dtype=float))):
        raise InputError("contact forces must be finite")


def _arrays(geometry):
    return (
        np.ascontiguousarray(geometry.i, dtype=np.int64),
        np.ascontiguousarray(geometry.j, dtype=np.int64),
        np.ascontiguousarray(geometry.rij, dtype=np.float64).reshape(-1, dimension_of(geometry).d),
        np.ascontiguousarray(geometry.distance, dtype=np.float64),
    )


def _contact_vectors(i, j, rij, dist, n, dim):
    """Index and entries of the normal and tangential contact vectors over (u_i, u_j, gamma), (M, 2d+1) each.

    The layout and arithmetic of ``kernels.assembly._contact_frame`` and
    ``_fill_contact_vector``, vectorised over the contacts; the frame is
    :meth:`pipeline.dimension.Dimension.contact_frame`. Returns the index, the
    normal vector and a tuple of d - 1 tangential vectors (one in d = 2), and
    the frame's normals and tangents (for the rotation axes of eqn:R).
    """
    nrm, tngs, e_par, e_perps = dim.contact_frame(rij, dist)
    axes = range(dim.d)
    idx = np.stack([dim.displacement_index(i, a) for a in axes] + [dim.displacement_index(j, a) for a in axes]
                   + [np.full_like(i, dim.strain_index(n))], axis=1)
    normal = np.stack([-nrm[:, a] for a in axes] + [nrm[:, a] for a in axes] + [e_par], axis=1)
    tangents = tuple(np.stack([-tng[:, a] for a in axes] + [tng[:, a] for a in axes] + [e_perp], axis=1)
                     for tng, e_perp in zip(tngs, e_perps))
    return idx, normal, tangents, (nrm, tngs)


def _outer_triplets(idx, vec, coef):
    """``coef v v^T`` per contact as (M, m*m) rows, cols, values, in the kernels' loop order (p, then q)."""
    m = idx.shape[1]
    rows = np.repeat(idx, m, axis=1)
    cols = np.tile(idx, (1, m))
    vals = (coef[:, None, None] * vec[:, :, None] * vec[:, None, :]).reshape(-1, m * m)
    return rows, cols, vals


def _dimension_of_vectors(rij):
    """The :class:`~pipeline.dimension.Dimension` of an (M, d) array of contact vectors."""
    return dimension(int(np.shape(rij)[1]))


def stiffness_triplets_numpy(i, j, rij, distance, force, k, prestress, n_particles):
    """COO triplets of K = d2U/dQ2 (eqn:V) by numpy: the arguments and result of the kernel ``stiffness_triplets``.

    ``k`` a number (every contact, ``stiffness_triplets``) or an (M,) array of
    normal stiffnesses per contact (``stiffness_triplets_per_contact``). The
    dimension is the width of ``rij``: in d = 3 (no kernel) the pre-stress
    term ``-(f/r) |Delta u_perp|^2`` is one rank-one term per tangent, their
    sum the tangent-plane projector ``1 - n n^T``.
    """
    idx, normal, tangents, _ = _contact_vectors(i, j, rij, distance, n_particles, _dimension_of_vectors(rij))
    coef = np.full(i.size, float(k)) if np.ndim(k) == 0 else np.asarray(k, dtype=np.float64)
    parts = [_outer_triplets(idx, normal, coef)]
    if prestress:
        parts.extend(_outer_triplets(idx, tangent, -force / distance) for tangent in tangents)
    return tuple(np.concatenate([p[c] for p in parts], axis=1).ravel() for c in range(3))


def damping_triplets_numpy(i, j, rij, distance, radius, b_par, b_perp, n_particles):
    """COO triplets of B = d2R/dQdot2 (eqn:R) by numpy: the arguments and result of the kernel ``damping_triplets``.

    One rank-one term ``b_par v v^T`` per contact for the normal part and one
    ``b_perp w_k w_k^T`` per tangent ``t_k`` for the sliding
    ``t_k . (Delta udot - (rho_i thetadot_i + rho_j thetadot_j) x n)``, whose
    rotation entries are ``-rho_i (n x t_k)`` at ``theta_i`` (and likewise for
    j; :meth:`pipeline.dimension.Dimension.rotation_axes`). In d = 2 that is the
    scalar ``-rho_i`` of the one rotation per disk, the kernel's arithmetic;
    in d = 3 (no kernel) the three rotation components of particle p sit at
    ``rotation_offset + 3 p + a``.
    """
    dim = _dimension_of_vectors(rij)
    idx, normal, tangents, (nrm, tngs) = _contact_vectors(i, j, rij, distance, n_particles, dim)
    parts = [_outer_triplets(idx, normal, np.full(i.size, float(b_par)))]
    if b_perp > 0.0:
        rot = dim.rotation_offset(n_particles)
        coef = np.full(i.size, float(b_perp))
        if dim.d == 2:
            # one rotation per disk, whose contact point slides by -rho theta along t (eqn:R)
            widx = np.concatenate([idx, (rot + i)[:, None], (rot + j)[:, None]], axis=1)
            wvec = np.concatenate([tangents[0], -radius[i][:, None], -radius[j][:, None]], axis=1)
            parts.append(_outer_triplets(widx, wvec, coef))
        else:
            nr = dim.rotations
            comps = np.arange(nr)
            widx = np.concatenate([idx, rot + nr * i[:, None] + comps, rot + nr * j[:, None] + comps], axis=1)
            for tangent, axis in zip(tangents, dim.rotation_axes(nrm, tngs)):
                wvec = np.concatenate([tangent, -radius[i][:, None] * axis, -radius[j][:, None] * axis], axis=1)
                parts.append(_outer_triplets(widx, wvec, coef))
    return tuple(np.concatenate([p[c] for p in parts], axis=1).ravel() for c in range(3))


def _contact_rows(index, vec, size) -> sp.csr_matrix:
    """One CSR row per contact: its contact vector ``vec`` (M, m) at the columns ``index`` (M, m)."""
    m, width = index.shape
    rows = sp.csr_matrix((vec.ravel(), index.ravel(), np.arange(0, m * width + 1, width)), shape=(m, size))
    rows.eliminate_zeros()  # the components a tangent frame has exactly zero (t_1 = a x n has none along a)
    return rows


def _weighted_gram(maps, weights) -> sp.csr_matrix:
    """``sum_p C_p^T diag(w_p) C_p`` of per-contact row maps ``C_p`` (M, size): one sparse product."""
    c = sp.vstack(maps, format="csr")
    return (c.T.tocsr() @ (sp.diags(np.concatenate(weights)) @ c)).tocsr()


def contact_maps(i, j, rij, distance, radius, n_particles):
    """The contact vectors of eqn:V and eqn:R as sparse maps of full-layout vectors, one row per contact.

    Parameters
    ----------
    i, j : (M,) int64
    rij : (M, d) float64
    distance, radius : (M,) and (N',) float64
    n_particles : int

    Returns
    -------
    normal : scipy.sparse.csr_matrix, (M, full)
        ``Delta u_par = n . (u_j - u_i + gamma E r_ij)``.
    tangents, sliding : tuple of scipy.sparse.csr_matrix, (M, full)
        Per tangent ``t_k``: ``t_k . Delta u`` and the sliding
        ``t_k . Delta u - (rho_i theta_i + rho_j theta_j) . (n x t_k)``
        (:meth:`pipeline.dimension.Dimension.rotation_axes`).

    ``K = normal^T diag(k_c) normal - sum_k tangents_k^T diag(f / r) tangents_k``
    and ``B = b_par normal^T normal + b_perp sum_k sliding_k^T sliding_k``: the
    d = 3 assembly (:func:`stiffness_matrix`, :func:`damping_matrix`), the same
    contact vectors as :func:`stiffness_triplets_numpy` and
    :func:`damping_triplets_numpy`, summed by one sparse product instead of
    (M, 13 x 13) triplets (which hold every product of a contact's entries
    before the sum: several times the memory of the matrix).
    """
    dim = _dimension_of_vectors(rij)
    size = dim.full_dof_count(n_particles)
    idx, normal, tangents, (nrm, tngs) = _contact_vectors(i, j, rij, distance, n_particles, dim)
    rot = dim.rotation_offset(n_particles)
    nr = dim.rotations
    comps = np.arange(nr)
    widx = np.concatenate([idx, rot + nr * i[:, None] + comps, rot + nr * j[:, None] + comps], axis=1)
    sliding = tuple(_contact_rows(widx, np.concatenate([t, -radius[i][:, None] * a, -radius[j][:, None] * a],
                                                        axis=1), size)
                    for t, a in zip(tangents, dim.rotation_axes(nrm, tngs)))
    return _contact_rows(idx, normal, size), tuple(_contact_rows(idx, t, size) for t in tangents), sliding


def _triplet_functions(n_particles, per_contact: bool = False):
    """The assembly: numpy up to :data:`NUMPY_ASSEMBLY_MAX_N` particles, the Numba kernels above (imported then).

    ``per_contact``: the stiffness kernel takes one normal stiffness per contact
    (``stiffness_triplets_per_contact``) instead of one ``k``. The kernels are
    written for d = 2 (d = 3 is assembled by :func:`contact_maps`).
    """
    if n_particles <= NUMPY_ASSEMBLY_MAX_N:
        return stiffness_triplets_numpy, damping_triplets_numpy
    from kernels.assembly import damping_triplets, stiffness_triplets, stiffness_triplets_per_contact

    return (stiffness_triplets_per_contact if per_contact else stiffness_triplets), damping_triplets


def stiffness_matrix(geometry, *, prestress: bool = False, k: float = 1.0) -> sp.csr_matrix:
    """Full stiffness matrix K = d2U/dQ2 (eqn:V, eqn:KandB).

    Parameters
    ----------
    geometry : ContactGeometry
        Contact geometry over the non-rattlers (:func:`pipeline.packing.contact_geometry`).
    prestress : bool, optional
        Include the pre-stress term ``-(f_ij/r_ij) (Delta u_perp)^2``.
    k : float, optional
        Contact stiffness (units: 1): the normal stiffness of a contact is
        ``(alpha - 1) k delta^(alpha - 2)``, ``k`` for harmonic contacts
        (alpha = 2; alpha is ``geometry.contact_exponent``, 2 if it has none).

    Returns
    -------
    scipy.sparse.csr_matrix
        Symmetric, shape (3N'+1, 3N'+1) in the layout
        ``(u_1x, u_1y, ..., theta_1..theta_N', gamma)`` in d = 2, (6N'+1, 6N'+1)
        in d = 3 (module docstring); the rotational rows and columns are zero.
    """
    _check_geometry(geometry)
    n = int(np.asarray(geometry.radius).shape[0])
    i, j, rij, dist = _arrays(geometry)
    force = np.ascontiguousarray(geometry.force, dtype=np.float64)
    alpha = contact_exponent_of(geometry)
    dim = dimension_of(geometry)
    if dim.d != 2:
        stiffness = contact_stiffness(np.ascontiguousarray(geometry.overlap, dtype=np.float64), alpha)
        radius = np.ascontiguousarray(geometry.radius, dtype=np.float64)
        normal, tangents, _ = contact_maps(i, j, rij, dist, radius, n)
        maps, weights = [normal], [float(k) * stiffness]
        if prestress:
            maps.extend(tangents)
            weights.extend(-force / dist for _ in tangents)
        return _weighted_gram(maps, weights)
    if alpha == CONTACT_EXPONENT:
        # harmonic: one k for all contacts, the arithmetic of before
        rows, cols, vals = _triplet_functions(n)[0](i, j, rij, dist, force, float(k), bool(prestress), n)
    else:
        overlap = np.ascontiguousarray(geometry.overlap, dtype=np.float64)
        stiffness = float(k) * contact_stiffness(overlap, alpha)
        rows, cols, vals = _triplet_functions(n, per_contact=True)[0](i, j, rij, dist, force, stiffness,
                                                                     bool(prestress), n)
    size = full_dof_count(n, dim)
    return sp.coo_matrix((vals, (rows, cols)), shape=(size, size)).tocsr()


def damping_matrix(geometry, *, beta: float, tau0: float = 1.0, k: float = 1.0) -> sp.csr_matrix:
    """Full damping matrix B = d2R/dQdot2 (eqn:R, eqn:KandB).

    Parameters
    ----------
    geometry : ContactGeometry
    beta : float
        Ratio b_perp / b_par of tangential to normal damping, ``>= 0``.
    tau0, k : float, optional
        ``b_par = k tau0``, ``b_perp = beta k tau0``.

    Returns
    -------
    scipy.sparse.csr_matrix
        Symmetric positive semidefinite, shape (3N'+1, 3N'+1) in d = 2,
        (6N'+1, 6N'+1) in d = 3, same layout as :func:`stiffness_matrix`.
    """
    beta = _check_beta(beta)
    _check_geometry(geometry)
    n = int(np.asarray(geometry.radius).shape[0])
    i, j, rij, dist = _arrays(geometry)
    radius = np.ascontiguousarray(geometry.radius, dtype=np.float64)
    b_par = float(k) * float(tau0)
    dim = dimension_of(geometry)
    if dim.d != 2:
        normal, _, sliding = contact_maps(i, j, rij, dist, radius, n)
        maps, weights = [normal], [np.full(i.size, b_par)]
        if beta > 0:
            maps.extend(sliding)
            weights.extend(np.full(i.size, beta * b_par) for _ in sliding)
        return _weighted_gram(maps, weights)
    rows, cols, vals = _triplet_functions(n)[1](i, j, rij, dist, radius, b_par, beta * b_par, n)
    size = full_dof_count(n, dim)
    return sp.coo_matrix((vals, (rows, cols)), shape=(size, size)).tocsr()


def _check_beta(beta) -> float:
    try:
        beta = float(beta)
    except (TypeError, ValueError):
        raise InputError(f"beta must be a number, got {beta!r}") from None
    if not np.isfinite(beta) or beta < 0:
        raise InputError(f"beta (tangential/normal damping ratio) must be finite and >= 0, got {beta}")
    return beta


@dataclasses.dataclass(frozen=True, eq=False)
class LinearSystem:
    """The smallest exact linear model of one packing (see the module docstring).

    Interior DOF layout (length ``n = n_interior``), d = 2::

        q[0 : 2N'-2]            u_x, u_y of non-rattlers 1 .. N'-1 (particle 0 grounded)
        q[2N'-2 : 2N'-2+N']     phi_i = sqrt(beta) rho_i theta_i, i = 0..N'-1 (only if beta > 0)

    and in d = 3 the ``3N'-3`` displacements ``u_x, u_y, u_z`` of particles
    1 .. N'-1, then (beta > 0) the ``3N'`` components
    ``phi_ia = sqrt(beta) rho_i theta_ia`` at ``3N'-3 + 3 i + a``.

    and the strain ``gamma`` as a border, index ``n`` of the bordered vectors
    (length ``n + 1``).  The bordered matrices are
    ``[[stiffness, stiffness_strain], [stiffness_strain^T, stiffness_corner]]``
    (likewise for damping); they equal ``P^T K_full P`` and ``P^T B_full P``
    with ``P`` the (full) x (n+1) selection-and-scaling matrix (full = 3N'+1 in d = 2, 6N'+1 in d = 3)
    ``Q_full[dof_index[c]] = dof_scale[c] q[c]``.

    Attributes
    ----------
    geometry : ContactGeometry
    beta : float
    prestress : bool
    stiffness, damping : scipy.sparse.csr_matrix, (n, n)
        Interior blocks of K and B.
    stiffness_strain, damping_strain : (n,) float64
        Couplings of the interior DOFs to gamma (columns of K, B).
    stiffness_corner, damping_corner : float
        K_gamma,gamma and B_gamma,gamma.
    volume : float
        Omega = L^d.
    dof_index : (n + 1,) int64
        Full-layout index of each bordered DOF (last entry 3N' in d = 2, 6N' in d = 3).
    dof_scale : (n + 1,) float64
        ``Q_full[dof_index] = dof_scale * q``.
    n_displacement, n_rotation : int
        d (N' - 1) and (d (d - 1) / 2 N' if beta > 0 else 0).
    grounded : int
        Index (among non-rattlers) of the grounded particle.
    factors : dict
        Factorisations made by :meth:`factorization`, by block.
    """

    geometry: Any
    beta: float
    prestress: bool
    stiffness: sp.csr_matrix
    damping: sp.csr_matrix
    stiffness_strain: np.ndarray
    damping_strain: np.ndarray
    stiffness_corner: float
    damping_corner: float
    volume: float
    dof_index: np.ndarray
    dof_scale: np.ndarray
    n_displacement: int
    n_rotation: int
    grounded: int = 0
    factors: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)

    def rotation_condensation(self) -> RotationCondensation:
        """The system's :class:`RotationCondensation`, built once and shared by its callers (issue 21).

        The modes, D(s), the spectral G* and the viscosity eta0 of one system all use the same one
        (its factor of ``B_phi,phi`` is :meth:`factorization`'s). Kept on the instance, not in
        ``factors``, which holds factorisations only.
        """
        held = self.__dict__.get("_rotation_condensation")
        if held is None:
            held = RotationCondensation(self)
            object.__setattr__(self, "_rotation_condensation", held)  # a cache of a frozen dataclass
        return held

    def factorization(self, block: str):
        """The sparse factorisation of one SPD block, made once per system and shared by its users.

        Parameters
        ----------
        block : {"K_uu", "B", "B_phi_phi"}
            The grounded displacement block of K (quasistatic limit,
            shift-invert, the LOBPCG polish), the interior damping B
            (high-frequency limit), or its rotational block
            (:class:`RotationCondensation`).

        Returns
        -------
        pipeline.linalg.Factorization
            Cached in the system's ``factors``.

        Raises
        ------
        SolverError
            The block is singular (floppy modes, an unjammed packing, a
            bipartite contact network for ``B_phi_phi``; in d = 3 a
            ``B_phi_phi`` with undamped rotations is detected by a condition
            estimate, ``_refuse_undamped_rotations``).
        """
        if block not in self.factors:
            nd = self.n_displacement
            if block == "K_uu":
                mat = self.stiffness[:nd, :nd]
                reason = "K is singular (floppy modes or an unjammed packing)"
            elif block == "B":
                mat, reason = self.damping, "B is singular (floppy modes or an unjammed packing)"
            elif block == "B_phi_phi" and self.n_rotation:
                rot = slice(nd, self.n_interior)
                mat, reason = self.damping[rot, rot], "the rotational block of B is singular"
            else:
                raise InputError(f"unknown block {block!r} (K_uu, B, or B_phi_phi with beta > 0)")
            factor = factorize(mat.tocsc(), block, reason=reason)
            if block == "B_phi_phi" and self.dim.d == 3:
                _refuse_undamped_rotations(mat, factor)
            self.factors[block] = factor
        return self.factors[block]

    @property
    def n_particles(self) -> int:
        """N', particles after rattler removal."""
        return int(np.asarray(self.geometry.radius).shape[0])

    @property
    def dim(self):
        """The :class:`pipeline.dimension.Dimension` of the packing (the width of its ``rij``)."""
        return dimension_of(self.geometry)

    @property
    def delta_z(self) -> float:
        """Excess coordination Delta z = z - z_c over the non-rattlers (z = 2M/N', z_c = 2d = 4, paper sec. II)."""
        dim = self.dim
        return dim.delta_z(dim.coordination(int(np.asarray(self.geometry.i).size), self.n_particles))

    @property
    def n_interior(self) -> int:
        """n: interior DOFs (displacements, rotations), strain excluded."""
        return self.n_displacement + self.n_rotation

    @property
    def strain_index(self) -> int:
        """Index of gamma in bordered vectors (= n_interior)."""
        return self.n_interior

    @property
    def n_condensed(self) -> int:
        """Condensed DOFs, d (N' - 1) + 1 (displacements and gamma, rotations eliminated)."""
        return self.n_displacement + 1

    @property
    def condensed_index(self) -> np.ndarray:
        """Bordered index of each condensed DOF (the displacements, then gamma)."""
        return np.r_[np.arange(self.n_displacement), self.n_interior]

    @property
    def displacement_slice(self) -> slice:
        """Slice of the displacements in bordered vectors."""
        return slice(0, self.n_displacement)

    @property
    def rotation_slice(self) -> slice:
        """Slice of the (rescaled) rotations phi in bordered vectors (empty at beta = 0)."""
        return slice(self.n_displacement, self.n_interior)

    @property
    def sigma_hat(self) -> np.ndarray:
        """Bordered ``|sigma_hat> = (0, ..., 0, Omega)`` (eqn:eom)."""
        s = np.zeros(self.n_interior + 1)
        s[-1] = self.volume
        return s

    def _bordered(self, inner, vec, corner) -> sp.csr_matrix:
        return sp.bmat(
            [[inner, sp.csr_matrix(vec[:, None])], [sp.csr_matrix(vec[None, :]), sp.csr_matrix([[corner]])]],
            format="csr",
        )

    def bordered_stiffness(self) -> sp.csr_matrix:
        """K over the bordered DOFs (interior + gamma), (n+1, n+1) CSR."""
        return self._bordered(self.stiffness, self.stiffness_strain, self.stiffness_corner)

    def bordered_damping(self) -> sp.csr_matrix:
        """B over the bordered DOFs (interior + gamma), (n+1, n+1) CSR."""
        return self._bordered(self.damping, self.damping_strain, self.damping_corner)

    def to_full(self, q) -> np.ndarray:
        """Map a bordered vector (or (n+1, k) block) to the full layout (3N'+1, ... in d = 2; 6N'+1 in d = 3).

        The grounded particle's displacement (and, at beta = 0, every rotation)
        is zero; ``theta_i = phi_i / (sqrt(beta) rho_i)``.
        """
        q = np.asarray(q)
        if q.shape[0] != self.n_interior + 1:
            raise InputError(f"expected a bordered vector of length {self.n_interior + 1}, got {q.shape[0]}")
        out = np.zeros((full_dof_count(self.n_particles, self.dim),) + q.shape[1:], dtype=np.result_type(q, float))
        scale = self.dof_scale.reshape((-1,) + (1,) * (q.ndim - 1))
        out[self.dof_index] = scale * q
        return out

    def relative_displacements(self, q, *, sliding: bool = False):
        """Per-contact relative displacements of a bordered vector (eqn:V, eqn:Gamma).

        Parameters
        ----------
        q : (n+1,) array, real or complex
            Bordered DOF vector (interior + gamma), e.g. a mode or a response field.
        sliding : bool, optional
            Also return the sliding ``Delta u_perp - rho_i theta_i - rho_j theta_j`` (d = 2; its
            components along ``t_k`` in d = 3, module docstring).

        Returns
        -------
        par, perp[, slide] : (M,), ((d - 1) M,)[, ((d - 1) M,)] arrays
            ``Delta u_par`` and ``Delta u_perp`` including the affine ``gamma E r_ij``
            (:func:`relative_displacement_operators`; in d = 3 the components along
            ``t_1`` of every contact, then along ``t_2``).  Translation invariant, so
            grounding does not affect them.
        """
        q = np.asarray(q)
        if q.shape[0] != self.n_interior + 1:
            raise InputError(f"expected a bordered vector of length {self.n_interior + 1}, got {q.shape[0]}")
        if q.ndim != 1:
            raise InputError("relative_displacements takes one vector at a time")
        ops = relative_displacement_operators(self)
        return tuple(op @ q for op in (ops if sliding else ops[:2]))

    def condensed_damping(self) -> np.ndarray:
        """Dense damping over (displacements, gamma) with the rotations eliminated exactly.

        ``S = B_kk - B_k,phi B_phi,phi^-1 B_phi,k`` (k = displacements + strain),
        shape (n_condensed, n_condensed) (2N'-1 in d = 2), strain last (:meth:`RotationCondensation.dense`).
        At beta = 0 this is the bordered B.  With ``K_kk`` (rotations dropped
        from the bordered K) the pencil (K_kk, S) has exactly the nonzero
        eigenrates of eqn:geneigprob.
        """
        return self.rotation_condensation().dense()

    def condensed_stiffness(self) -> sp.csr_matrix:
        """Bordered K with the (zero) rotational rows/columns dropped, (n_condensed, n_condensed), strain last."""
        kb = self.bordered_stiffness()
        keep = self.condensed_index
        return kb[keep][:, keep].tocsr()


def _refuse_undamped_rotations(b_rot, factor) -> None:
    """Raise SolverError if the factorised ``B_phi,phi`` (d = 3) is singular: rotations no contact damps.

    A sparse LU of a singular semi-definite matrix can succeed with pivots at
    round-off (and a Cholesky backend falls back to it), so the factorisation
    alone does not tell. One solve of a random right-hand side ``x`` does:
    ``|B|_inf |y| / |x|`` with ``y = B^-1 x`` is at least the condition number
    along ``x``, O(1) to O(10) for a sphere packing and ~1e16 with a null
    vector (module docstring: a simple-cubic crystal of n^3 spheres has 3 n).
    """
    x = np.random.default_rng(0).standard_normal(b_rot.shape[0])
    y = factor.solve(x)
    growth = float(abs(b_rot).sum(axis=1).max()) * np.linalg.norm(y) / np.linalg.norm(x)
    if not growth <= UNDAMPED_ROTATION_CONDITION:
        raise SolverError(f"the rotational block of B is singular (condition estimate {growth:.1e}): some "
                          "rotations are not damped at any contact (rho_i theta_i + rho_j theta_j along n_ij at "
                          "every contact, e.g. a simple-cubic crystal); not a disordered sphere packing")


def _geometry_of(packing_or_geometry):
    if all(hasattr(packing_or_geometry, f) for f in _GEOMETRY_FIELDS):
        return packing_or_geometry
    if hasattr(packing_or_geometry, "position") and hasattr(packing_or_geometry, "radius"):
        return contact_geometry(packing_or_geometry)
    raise InputError(
        f"expected a Packing or a ContactGeometry, got {type(packing_or_geometry).__name__}"
    )


def linear_system(packing_or_geometry, *, beta: float, prestress: bool = False) -> LinearSystem:
    """Assemble the smallest exact linear model (module docstring) of one packing.

    Parameters
    ----------
    packing_or_geometry : Packing or ContactGeometry
        A Packing is reduced to its non-rattlers by
        :func:`pipeline.packing.contact_geometry` (which raises
        :class:`~pipeline.errors.UnjammedError` if nothing is left).
    beta : float
        Damping ratio ``b_perp / b_par >= 0``.
    prestress : bool, optional
        Include the pre-stress term of eqn:V.

    Returns
    -------
    LinearSystem

    Raises
    ------
    InputError
        beta < 0 or a malformed geometry.
    UnjammedError
        Fewer than two particles, or fewer contacts than the d (N'-1) needed
        for a rigid packing.
    """
    beta = _check_beta(beta)
    geometry = _geometry_of(packing_or_geometry)
    _check_geometry(geometry)
    n = int(np.asarray(geometry.radius).shape[0])
    m = int(np.asarray(geometry.i).shape[0])
    dim = dimension_of(geometry)
    if n < 2 or m < dim.rigid_contacts(n):
        raise UnjammedError(
            f"packing is not rigid: {n} non-rattlers with {m} contacts "
            f"(at least {dim.rigid_contacts(max(n, 2))} needed)"
        )
    radius = np.asarray(geometry.radius, dtype=float)
    if not np.all(radius > 0):
        raise InputError("radii must be positive")
    k_full = stiffness_matrix(geometry, prestress=prestress)
    b_full = damping_matrix(geometry, beta=beta)

    grounded = 0
    # particle 0 grounded: the displacements of particles 1 .. N'-1
    disp = np.arange(dim.displacement_index(1, 0), dim.rotation_offset(n), dtype=np.int64)
    index = [disp]
    scale = [np.ones(disp.size)]
    n_rot = 0
    if beta > 0:
        n_rot = dim.rotations * n
        index.append(dim.rotation_offset(n) + np.arange(n_rot, dtype=np.int64))
        # phi = sqrt(beta) rho theta, component by component (d = 2: one rotation per disk, the radii
        # in particle order; d = 3: each radius three times, the rotations of particle p at 3 p + a)
        scale.append(1.0 / (np.sqrt(beta) * (radius if dim.rotations == 1 else np.repeat(radius, dim.rotations))))
    index.append(np.array([dim.strain_index(n)], dtype=np.int64))
    scale.append(np.ones(1))
    dof_index = np.concatenate(index)
    dof_scale = np.concatenate(scale)
    size = dof_index.size
    p = sp.csr_matrix((dof_scale, (dof_index, np.arange(size))), shape=(k_full.shape[0], size))
    kb = (p.T @ k_full @ p).tocsr()
    bb = (p.T @ b_full @ p).tocsr()
    ni = size - 1

    def split(mat):
        inner = mat[:ni, :ni].tocsr()
        inner.sum_duplicates()
        inner.sort_indices()
        vec = np.asarray(mat[:ni, ni].toarray()).ravel()
        return inner, vec, float(mat[ni, ni])

    k_in, k_s, k_c = split(kb)
    b_in, b_s, b_c = split(bb)
    logger.debug(
        "linear system: N'=%d, contacts=%d, interior DOFs=%d (rotations %d), beta=%g, prestress=%s",
        n, m, ni, n_rot, beta, prestress,
    )
    return LinearSystem(
        geometry=geometry,
        beta=beta,
        prestress=bool(prestress),
        stiffness=k_in,
        damping=b_in,
        stiffness_strain=k_s,
        damping_strain=b_s,
        stiffness_corner=k_c,
        damping_corner=b_c,
        volume=dim.volume(float(geometry.box_length)),
        dof_index=dof_index,
        dof_scale=dof_scale,
        n_displacement=dim.grounded_displacements(n),
        n_rotation=n_rot,
        grounded=grounded,
    )


def check_system(system) -> LinearSystem:
    """Return ``system`` if it is a :class:`LinearSystem`, else raise :class:`~pipeline.errors.InputError`."""
    if not isinstance(system, LinearSystem):
        raise InputError(
            f"expected a LinearSystem (pipeline.matrices.linear_system), got {type(system).__name__}"
        )
    return system


# ----------------------------------------------------------------------------------------------
# condensations


class RotationCondensation:
    """Exact elimination of the rotations from the damping (module docstring, eqn:geneigprob).

    For a field with displacements and strain ``v_k`` (condensed layout,
    :attr:`LinearSystem.condensed_index`) the rotations that make the
    rotational rows of ``B Q`` vanish are ``phi = -B_phi,phi^-1 B_phi,k v_k``
    (:meth:`restore`); the damping left on ``v_k`` is the Schur complement

        S = B_kk - B_k,phi B_phi,phi^-1 B_phi,k,

    available dense (:meth:`dense`), matrix-free (:meth:`operator`) and as the
    quadratic form ``v_k^T S v_k = min_phi Q^T B Q`` (:meth:`quadratic_form`).
    One sparse factorisation of ``B_phi,phi`` (positive definite for a
    contact network without a bipartite component in d = 2, and for a
    disordered sphere packing in d = 3: module docstring; Cholesky where a
    backend is installed, :func:`pipeline.linalg.factorize`) serves all of
    them. The same code serves d = 3, where ``B_phi,phi`` has 3 x 3 blocks
    (the three rotations of each sphere).  At
    beta = 0 there are no rotations and S is the bordered B.

    Parameters
    ----------
    system : LinearSystem

    Raises
    ------
    SolverError
        ``B_phi,phi`` is singular.
    """

    def __init__(self, system: LinearSystem):
        self.system = system
        self.bordered_damping = system.bordered_damping()
        self.keep = system.condensed_index
        if system.n_rotation:
            bb = self.bordered_damping
            rot = np.arange(system.n_displacement, system.n_interior)
            self.rot = rot
            self.b_rk = bb[rot][:, self.keep].tocsr()
            self.lu = system.factorization("B_phi_phi")

    def restore(self, vk) -> np.ndarray:
        """Bordered vector(s) ``(v_k, phi)`` with ``phi = -B_phi,phi^-1 B_phi,k v_k``.

        Parameters
        ----------
        vk : (n_condensed,) or (n_condensed, m) array, real or complex
            Condensed vector(s) (displacements, gamma).

        Returns
        -------
        (n+1,) or (n+1, m) array
            In the bordered layout of :class:`LinearSystem`.
        """
        system = self.system
        vk = np.asarray(vk)
        out = np.zeros((system.n_interior + 1,) + vk.shape[1:], dtype=vk.dtype)
        out[self.keep] = vk
        if system.n_rotation:
            out[system.rotation_slice] = -self.lu.solve(np.ascontiguousarray(self.b_rk @ vk))
        return out

    def dense(self) -> np.ndarray:
        """S as a dense (n_condensed, n_condensed) array (2N'-1 in d = 2), symmetrised.

        ``S = B_kk - B_k,phi (B_phi,phi^-1 B_phi,k)``: one solve with the
        sparse LU and a sparse-times-dense product (O(N'^2) work instead of
        the O(N'^3) of dense Cholesky solves).
        """
        bb, keep = self.bordered_damping, self.keep
        s = bb[keep][:, keep].toarray()
        if self.system.n_rotation:
            x = self.lu.solve(np.asarray(self.b_rk.toarray()))
            s -= np.asarray(self.b_rk.T @ x)
            s = 0.5 * (s + s.T)
        return s

    def operator(self) -> spla.LinearOperator:
        """S as a matrix-free operator: ``S x = (B_bordered (x, phi(x)))_k``, O(contacts) memory.

        Exact because the rotational rows of ``B_bordered (x, phi(x))`` vanish
        by construction of ``phi``.  Applies to vectors and to blocks.
        """
        bb, keep = self.bordered_damping, self.keep
        if not self.system.n_rotation:
            return spla.aslinearoperator(bb[keep][:, keep].tocsr())
        # S x = B_kk x + B_k,phi phi(x) from the two blocks: no bordered vector to fill and gather
        # (~8% of an S application, N = 16384, blocks of 8)
        b_kk = bb[keep][:, keep].tocsr()
        b_kr = self.b_rk.T.tocsr()
        n = keep.size

        def apply(x):
            x = np.asarray(x)
            xk = x.reshape(n, -1)
            phi = self.lu.solve(np.ascontiguousarray(self.b_rk @ xk))
            return np.asarray(b_kk @ xk - b_kr @ phi).reshape(x.shape)

        return spla.LinearOperator((n, n), matvec=apply, matmat=apply, rmatvec=apply, dtype=float)

    def quadratic_form(self, vk) -> float:
        """``v_k^T S v_k = min_phi Q^T B Q`` over the rotations at ``Q = (v_k, phi)``, real ``v_k``."""
        system = self.system
        bb = self.bordered_damping
        q = np.zeros(system.n_interior + 1)
        q[self.keep] = vk
        val = float(q @ (bb @ q))
        if system.n_rotation == 0:
            return val
        g = np.asarray(bb @ q)[self.rot]
        return val - float(g @ self.lu.solve(g))


def condensed_damping_operator(system: LinearSystem) -> spla.LinearOperator:
    """Matrix-free exact Schur complement S over (displacements, gamma) (:meth:`RotationCondensation.operator`)."""
    return system.rotation_condensation().operator()


def relative_displacement_operators(system: LinearSystem):
    """Sparse maps from bordered vectors to per-contact relative displacements (eqn:V, eqn:R).

    ``Delta u = u_j - u_i + gamma E r_ij`` (the grounded particle has
    ``u = 0``), ``Delta u_par = Delta u . n``, ``Delta u_perp = Delta u . t``
    and the sliding ``Delta u_perp - rho_i theta_i - rho_j theta_j`` with
    ``theta`` from the rescaled rotations (``= Delta u_perp`` at beta = 0).

    Parameters
    ----------
    system : LinearSystem

    Returns
    -------
    par : scipy.sparse.csr_matrix, (M, n+1)
        ``Delta u_par`` of each contact.
    perp, slide : scipy.sparse.csr_matrix, ((d - 1) M, n+1)
        ``Delta u . t_k`` and the sliding along each tangent ``t_k``: the M
        rows of ``t_1``, then (d = 3) the M rows of ``t_2``, so that a sum of
        squares over the rows is a sum over contacts of ``|Delta u_perp|^2``
        (M rows in d = 2, as before). In d = 3 the sliding along ``t_k`` is
        ``t_k . Delta u - (rho_i theta_i + rho_j theta_j) . (n x t_k)``
        (:meth:`pipeline.dimension.Dimension.rotation_axes`).

    All three apply to a bordered vector or a block of them (real or
    complex) and are translation invariant, so grounding does not affect them.
    """
    g = system.geometry
    dim = system.dim
    i = np.asarray(g.i, dtype=np.int64)
    j = np.asarray(g.j, dtype=np.int64)
    rij = np.asarray(g.rij, dtype=float).reshape(-1, dim.d)
    dist = np.asarray(g.distance, dtype=float)
    nrm = rij / dist[:, None]
    if dim.d == 2:
        # the one tangent t = z x n (pipeline.dimension.Dimension.contact_frame)
        tngs = (np.stack([-nrm[:, 1], nrm[:, 0]], axis=1),)
    else:
        tngs = dim.contact_frame(rij, dist)[1]
    erij = rij * dim.strain_diagonal  # E r_ij, E diagonal
    m = i.size
    shape = (m, system.n_interior + 1)

    def projection(e):
        """Rows, columns and values of ``e . Delta u`` (displacements and the affine strain part)."""
        rows, cols, vals = [], [], []
        for part, sign in ((j, 1.0), (i, -1.0)):
            free = part != system.grounded
            # particle p >= 1 has its displacement at d (p - 1) + axis (particle 0 grounded)
            idx = np.where(part > system.grounded, part - 1, part)
            for axis in range(dim.d):
                rows.append(np.flatnonzero(free))
                cols.append(dim.displacement_index(idx[free], axis))
                vals.append(sign * e[free, axis])
        rows.append(np.arange(m))
        cols.append(np.full(m, system.strain_index))
        vals.append(np.sum(e * erij, axis=1))
        return rows, cols, vals

    def stacked(triplets):
        """One (k M, n+1) map from k per-contact triplet lists, the rows of list k at k M + c."""
        rows = [r + k * m for k, t in enumerate(triplets) for r in t[0]]
        cols = [c for t in triplets for c in t[1]]
        vals = [v for t in triplets for v in t[2]]
        return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(len(triplets) * m, shape[1]))

    perp = [projection(t) for t in tngs]
    slide = [tuple(list(x) for x in t) for t in perp]
    if system.n_rotation:
        # rho_i theta_i = rho_i dof_scale q (see LinearSystem.to_full), theta_i entering the sliding along
        # t_k with the coefficient -rho_i (n x t_k) (d = 2: one rotation per disk, the coefficient -rho_i)
        radius = np.asarray(g.radius, dtype=float)
        nr = dim.rotations
        for (rows, cols, vals), axis in zip(slide, dim.rotation_axes(nrm, tngs)):
            for part in (i, j):
                for a in range(nr):
                    col = system.n_displacement + nr * part + a
                    rows.append(np.arange(m))
                    cols.append(col)
                    vals.append(-radius[part] * system.dof_scale[col] if nr == 1
                                else -radius[part] * axis[:, a] * system.dof_scale[col])
    return stacked([projection(nrm)]), stacked(perp), stacked(slide)
