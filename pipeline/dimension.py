"""The one place that owns the dimension d: every count, tensor and rule of the model that depends on it.

The model of paper sec. II (eqn:V, eqn:R, eqn:KandB) is written for disks,
d = 2, but most of what depends on d is a formula in d. This module holds
those formulas, so that the packing, the jamming protocol, the matrices and
the analyses ask one :class:`Dimension` instead of writing ``2``, ``3``,
``4`` or ``diag(1/2, -1/2)`` themselves:

* degrees of freedom per particle: ``d`` displacements and ``d (d - 1) / 2``
  rotations; the full layout of eqn:KandB is all displacements, then all
  rotations, then the strain gamma (:meth:`Dimension.full_dof_count`);
* the pure-shear strain ``E`` of ``Delta u_ij = u_j - u_i + gamma E r_ij``,
  diagonal, ``diag(1/2, -1/2)`` in d = 2 (eqn:Gstar, with ``Omega = L^d``);
* the contact frame: the normal ``n = r_ij / |r_ij|``, the tangent(s) and the
  affine parts ``n.E r`` and ``t.E r`` (:meth:`Dimension.contact_frame`);
* the isostatic contact number ``z_c = 2 d`` (paper sec. II), the count
  ``d N' - d + 1`` of a jammed periodic packing at p > 0 and its
  ``z_iso = 2 d - 2 (d - 1) / N'`` (Goodrich, Liu and Nagel, PRL 109, 095704
  (2012)), and the rattler rule (fewer than ``d + 1`` contacts);
* the box volume ``Omega = L^d``, the virial pressure
  ``p = sum_c f_c Delta r_c / (d L^d)`` and the packing fraction.

Each method computes its value with the operations, in the order, that the
code before this module used, so that every number stays bit for bit what
it was: ``L ** d`` where that code wrote ``L ** 2`` (:meth:`Dimension.volume`)
and the product ``L * L`` where it multiplied (:meth:`Dimension.volume_by_products`;
the two differ in the last bit for about one L in a thousand), ``math.sqrt``
for the side of a square (:meth:`Dimension.side_of_volume`).

Both d = 2 and d = 3 are described here (:data:`SUPPORTED_DIMENSIONS`;
spheres are issue 26). The pieces that are not a formula in d are written
per dimension: the tangent frame and the sliding of eqn:R (one tangent
``t = z x n`` and one rotation per disk in d = 2; two tangents, three
rotations and the rotation axes ``n x t_k`` in d = 3,
:meth:`Dimension.rotation_axes`), the shape of ``E`` in d = 3
(``diag(1/2, -1/2, 0)``) and the unit-ball volume. Every layer builds
both: the jamming kernels (``kernels/jamming.py`` for disks,
``kernels/jamming3d.py`` for spheres, each with its own loops), the
rattler release, the matrices (numpy assembly for spheres), every method,
the packing files and the exchange formats; a packing record, a linear
system and a dataset say their dimension (:func:`dimension_of`).

Examples
--------
>>> dim = dimension()
>>> dim.d, dim.translations, dim.rotations, dim.z_c, dim.rattler_threshold
(2, 2, 1, 4, 3)
>>> dim.full_dof_count(10), dim.isostatic_contacts(10), dim.z_isostatic(10)
(31, 19, 3.8)
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from pipeline.errors import InputError

__all__ = ["DIM", "SUPPORTED_DIMENSIONS", "Dimension", "dimension", "dimension_of"]

#: The dimension of a packing that does not say otherwise (disks).
DIM = 2
#: The dimensions this module describes (the layers that build d = 3 say so: issue 26).
SUPPORTED_DIMENSIONS = (2, 3)
#: Volume of the unit ball in d dimensions (the disk area of radius 1 in d = 2).
_UNIT_BALL = {2: math.pi, 3: 4.0 * math.pi / 3.0}
#: Diagonal of the pure-shear strain E in d dimensions (eqn:Gstar; diag(1/2, -1/2) in the x-y plane,
#: and 0 along z in d = 3, so that Omega G gamma^2 / 2 is the elastic energy in both).
_STRAIN_DIAGONAL = {2: (0.5, -0.5), 3: (0.5, -0.5, 0.0)}


@dataclasses.dataclass(frozen=True)
class Dimension:
    """The counts, tensors and rules of the model in ``d`` dimensions (module docstring).

    Make one with :func:`dimension` (cached); the constructor refuses a ``d``
    outside :data:`SUPPORTED_DIMENSIONS`.

    Attributes
    ----------
    d : int
        The dimension.

    Raises
    ------
    InputError
        ``d`` is not a supported dimension.

    Examples
    --------
    >>> Dimension(4)
    Traceback (most recent call last):
    ...
    pipeline.errors.InputError: dimension d = 4 is not built (supported: 2, 3)
    """

    d: int

    def __post_init__(self):
        if isinstance(self.d, bool) or not isinstance(self.d, (int, np.integer)) \
                or int(self.d) not in SUPPORTED_DIMENSIONS:
            raise InputError(f"dimension d = {self.d!r} is not built "
                             f"(supported: {', '.join(map(str, SUPPORTED_DIMENSIONS))})")
        object.__setattr__(self, "d", int(self.d))

    # ---------------------------------------------------------------- degrees of freedom
    @property
    def translations(self) -> int:
        """Displacement DOFs per particle, d (also the rigid translations of a periodic packing)."""
        return self.d

    @property
    def rotations(self) -> int:
        """Rotational DOFs per particle, d (d - 1) / 2 (one angle theta_i per disk)."""
        return self.d * (self.d - 1) // 2

    def full_dof_count(self, n_particles: int) -> int:
        """DOFs of the full model of eqn:KandB: (d + d(d-1)/2) N' + 1 (displacements, rotations, strain).

        Examples
        --------
        >>> dimension().full_dof_count(4)
        13
        """
        return (self.translations + self.rotations) * int(n_particles) + 1

    def displacement_index(self, particle, axis: int):
        """Full-layout index of the displacement of ``particle`` along ``axis``: d p + axis."""
        return self.d * particle + axis

    def rotation_offset(self, n_particles: int) -> int:
        """Full-layout index of the first rotation, d N' (rotations follow all displacements)."""
        return self.d * int(n_particles)

    def strain_index(self, n_particles: int) -> int:
        """Full-layout index of the strain gamma, the last one: (d + d(d-1)/2) N'."""
        return self.full_dof_count(n_particles) - 1

    def grounded_displacements(self, n_particles: int) -> int:
        """Displacement DOFs left when one particle is grounded (the translations removed): d (N' - 1)."""
        return self.d * (int(n_particles) - 1)

    # ---------------------------------------------------------------- strain and contact frame
    @property
    def strain_diagonal(self) -> np.ndarray:
        """The diagonal of the pure-shear strain E (a new array): (1/2, -1/2) in d = 2.

        Examples
        --------
        >>> dimension().strain_diagonal.tolist()
        [0.5, -0.5]
        """
        return np.array(_STRAIN_DIAGONAL[self.d])

    @property
    def strain_tensor(self) -> np.ndarray:
        """E, the pure shear of ``Delta u = u_j - u_i + gamma E r_ij`` (eqn:Gstar): diag(1/2, -1/2) in d = 2."""
        return np.diag(self.strain_diagonal)

    def contact_frame(self, rij, distance):
        """Normal, tangent and the affine strain parts of each contact (eqn:V, eqn:R).

        d = 2: ``n = r_ij / |r_ij|``, one tangent ``t = z x n = (-n_y, n_x)``,
        ``n.E r = |r| (n_x^2 - n_y^2) / 2`` and ``t.E r = -|r| n_x n_y``, in the
        arithmetic of ``kernels.assembly._contact_frame`` (bit for bit the
        kernels' values).

        Parameters
        ----------
        rij : (M, d) float64
            Minimum-image vectors r_j - r_i.
        distance : (M,) float64
            The contact distances ``|r_ij|``.

        Returns
        -------
        normal : (M, d) float64
        tangents : tuple of (M, d) float64
            d - 1 tangents (one in d = 2).
        e_normal : (M,) float64
            ``n.E r_ij``.
        e_tangents : tuple of (M,) float64
            ``t.E r_ij`` for each tangent.

        Examples
        --------
        >>> n, (t,), en, (et,) = dimension().contact_frame(np.array([[0.0, 2.0]]), np.array([2.0]))
        >>> n.tolist(), t.tolist(), en.tolist(), et.tolist()
        ([[0.0, 1.0]], [[-1.0, 0.0]], [-1.0], [-0.0])
        """
        if self.d == 3:
            return _contact_frame_3d(rij, distance)
        nx, ny = rij[:, 0] / distance, rij[:, 1] / distance
        normal = np.stack([nx, ny], axis=1)
        tangent = np.stack([-ny, nx], axis=1)
        e_normal = 0.5 * distance * (nx * nx - ny * ny)
        e_tangent = -distance * nx * ny
        return normal, (tangent,), e_normal, (e_tangent,)

    def rotation_axes(self, normal, tangents):
        """The axes ``n x t_k`` through which the rotations enter the sliding of eqn:R.

        The sliding of a contact along its tangent ``t_k`` is
        ``t_k . (Delta u - (rho_i theta_i + rho_j theta_j) x n)``
        ``= t_k . Delta u - (rho_i theta_i + rho_j theta_j) . (n x t_k)``: the
        rotation vector theta_i enters with the coefficient ``-rho_i (n x t_k)``.
        In d = 2 theta_i is the z component alone and ``n x t = z``, so each
        axis is the scalar 1 (eqn:R as the paper writes it: ``- rho_i theta_i``).
        In d = 3 with ``t_2 = n x t_1`` the axes are ``t_2`` and ``-t_1``; the
        spin about ``n`` does not enter (it is not damped at that contact).

        Parameters
        ----------
        normal : (M, d) float64
        tangents : tuple of (M, d) float64
            As :meth:`contact_frame` returns them.

        Returns
        -------
        tuple of (M, d (d - 1) / 2) float64
            One array per tangent: the coefficients of the rotation components.

        Examples
        --------
        >>> n, t, _, _ = dimension(3).contact_frame(np.array([[0.0, 0.0, 2.0]]), np.array([2.0]))
        >>> [np.allclose(a, np.cross(n, tk)) for a, tk in zip(dimension(3).rotation_axes(n, t), t)]
        [True, True]
        """
        if self.d == 2:
            return tuple(np.ones((normal.shape[0], 1)) for _ in tangents)
        return tuple(np.cross(normal, t) for t in tangents)

    # ---------------------------------------------------------------- contact numbers
    @property
    def z_c(self) -> int:
        """The isostatic contact number z_c = 2 d at unjamming (paper sec. II)."""
        return 2 * self.d

    @property
    def rattler_threshold(self) -> int:
        """A particle with fewer than d + 1 contacts is a rattler (removed iteratively)."""
        return self.d + 1

    def isostatic_contacts(self, n_nonrattlers: int) -> int:
        """Fewest contacts of a jammed periodic packing of N' particles at p > 0: d N' - d + 1.

        d N' degrees of freedom less d global translations, plus one for the
        positive pressure (the box degree of freedom); Goodrich, Liu and Nagel,
        PRL 109, 095704 (2012).
        """
        return self.d * n_nonrattlers - self.d + 1

    def z_isostatic(self, n_nonrattlers: int) -> float:
        """z_iso = 2 (d N' - d + 1) / N' = 2 d - 2 (d - 1) / N' (NaN for N' <= 0).

        Examples
        --------
        >>> dimension().z_isostatic(100), dimension().z_isostatic(0)
        (3.98, nan)
        """
        if n_nonrattlers <= 0:
            return math.nan
        return 2.0 * self.isostatic_contacts(n_nonrattlers) / n_nonrattlers

    def rigid_contacts(self, n_nonrattlers: int) -> int:
        """Contacts needed, at the least, for a rigid backbone at fixed box: d (N' - 1)."""
        return self.d * (n_nonrattlers - 1)

    def largest_dense(self, disk_limit: int) -> int:
        """Largest N' whose condensed eigenproblem is no larger than that of ``disk_limit`` disks.

        The condensed pencil of eq. geneigprob has d N' - d + 1 unknowns (the
        displacements less the d translations, plus the strain): 2 L - 1 for
        L disks. The dense limit of disks (:data:`pipeline.names.DENSE_MAX_PARTICLES`)
        is thereby one of matrix size, the same in every dimension.

        Examples
        --------
        >>> dimension(2).largest_dense(8192), dimension(3).largest_dense(8192)
        (8192, 5461)
        """
        return (2 * int(disk_limit) - 2 + self.d) // self.d

    @staticmethod
    def coordination(n_contacts: int, n_nonrattlers: int) -> float:
        """Contact number z = 2 M / N' (each contact has two ends; the same in every d)."""
        return 2.0 * n_contacts / n_nonrattlers

    def delta_z(self, z):
        """Excess contact number Delta z = z - z_c (z - 4 in d = 2)."""
        return z - self.z_c

    # ---------------------------------------------------------------- box and particles
    def volume(self, box_length):
        """Volume Omega = L^d of the periodic box, computed as ``box_length ** d``."""
        return box_length ** self.d

    def volume_by_products(self, box_length):
        """L^d as the product ``L * L * ...`` (d factors, left to right), the rounding of the force loops.

        Equal to :meth:`volume` up to the last bit (Python's ``L ** 2`` is
        ``pow``, not ``L * L``); the code that multiplied keeps multiplying.
        """
        out = box_length
        for _ in range(self.d - 1):
            out = out * box_length
        return out

    def virial_pressure(self, sum_force_distance, box_length):
        """The virial pressure p = sum_c f_c Delta r_c / (d L^d), from the sum over contacts (units of k).

        Examples
        --------
        >>> dimension().virial_pressure(8.0, 2.0)
        1.0
        """
        return sum_force_distance / (self.d * self.volume_by_products(box_length))

    def particle_volume(self, radius):
        """Total volume of the particles: V_d sum_i rho_i^d (pi sum rho_i^2 in d = 2)."""
        return _UNIT_BALL[self.d] * np.sum(radius ** self.d)

    def packing_fraction(self, radius, box_length) -> float:
        """The packing fraction V_d sum_i rho_i^d / L^d (the disk area over the box area in d = 2).

        Examples
        --------
        >>> round(dimension().packing_fraction(np.array([1.0]), 2.0 * np.sqrt(np.pi)), 12)
        0.25
        """
        return float(self.particle_volume(radius) / self.volume(box_length))

    def side_of_volume(self, volume) -> float:
        """The side L of a box of volume ``volume`` (``math.sqrt`` in d = 2, correctly rounded; ``cbrt`` in d = 3)."""
        if self.d == 3:
            return float(np.cbrt(volume))
        return math.sqrt(volume)


def _contact_frame_3d(rij, distance):
    """The contact frame of :meth:`Dimension.contact_frame` in d = 3: two tangents with ``t_2 = n x t_1``.

    ``t_1`` is ``a x n`` normalised, with ``a`` the axis (z, or x where the
    normal is within ~25 degrees of z) far from ``n``; every result that the
    model computes is a sum over both tangents, which does not depend on
    this choice (the tangent-plane projector ``1 - n n^T`` does not).
    """
    normal = rij / distance[:, None]
    axis = np.zeros_like(normal)
    near_z = np.abs(normal[:, 2]) > 0.9
    axis[~near_z, 2] = 1.0
    axis[near_z, 0] = 1.0
    t1 = np.cross(axis, normal)
    t1 /= np.linalg.norm(t1, axis=1)[:, None]
    t2 = np.cross(normal, t1)
    e = np.array(_STRAIN_DIAGONAL[3])
    e_r = distance[:, None] * normal * e  # E r_ij
    e_normal = np.einsum("ij,ij->i", normal, e_r)
    return normal, (t1, t2), e_normal, (np.einsum("ij,ij->i", t1, e_r), np.einsum("ij,ij->i", t2, e_r))


@functools.lru_cache(maxsize=None)
def dimension(d: int = DIM) -> Dimension:
    """The :class:`Dimension` of ``d`` (default :data:`DIM`), made once.

    Raises
    ------
    InputError
        ``d`` is not in :data:`SUPPORTED_DIMENSIONS`.
    """
    return Dimension(d)


def dimension_of(obj) -> Dimension:
    """The dimension of a packing, contact geometry, contact state or linear system.

    Read from the object's ``dim`` attribute (the packing record, the contact
    geometry and the contact state have one, the width of their coordinate
    arrays); :data:`DIM` for an object without one.

    Examples
    --------
    >>> dimension_of(object()).d
    2
    """
    d = getattr(obj, "dim", DIM)
    return d if isinstance(d, Dimension) else dimension(d)  # a LinearSystem's dim is its Dimension
