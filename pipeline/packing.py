"""Packings of soft disks: records, geometry, contacts and rattlers (paper sec. II).

The :class:`Packing` record is the currency of the whole package: every
reader, maker and solver takes or returns one. Fields that a file made
elsewhere does not carry are ``None`` until :func:`describe_packing`
recomputes them from positions and radii. Packings are made by
:func:`pipeline.jamming.make_packing` and read and written by
:mod:`pipeline.packing_io`.

Model
-----
N disks of radii rho_i in a periodic square box of side L (volume
Omega = L^2), repulsion V = (k / alpha) delta_ij^alpha for overlaps
delta_ij = rho_i + rho_j - Delta r_ij > 0 (the elastic energy of eqn:V, with
k = 1), so that a contact carries the repulsive force f_ij = k delta_ij^(alpha - 1)
and has the normal stiffness (alpha - 1) k delta_ij^(alpha - 2)
(:func:`contact_force`, :func:`contact_stiffness`). The contact exponent alpha
is 2 (harmonic, f = k delta, the paper's model and the default) or 5/2
(Hertzian disks, issue 26); a packing records it as ``meta["contact_exponent"]``
only when it is not 2 (:func:`contact_exponent_of`: a record or file without
it is harmonic, so that harmonic packing files keep their bytes), and
:func:`check_contact_exponent` accepts (1, 4].
Pressure is the virial p = sum_c f_c Delta r_c / (2 L^2), in units of k.
Rattlers are the particles left with fewer than d + 1 = 3 contacts by
iterative removal; the contact network of the remaining N' particles (the
backbone) is what the stiffness and damping matrices of eqn:KandB are built
from (:func:`contact_geometry`). Its contact number z = 2 M / N' approaches
the isostatic value z_c = 2 d = 4 at unjamming; at finite N' under periodic
boundaries and p > 0 the bound is z_iso = 4 - 2 / N' (:func:`z_isostatic`).
Every such count and rule (d = 2) is asked of :mod:`pipeline.dimension`;
the numpy contact search below mirrors the 2D cell list of the kernels.

Spheres (d = 3, issue 26) are the same model in a periodic cube (Omega = L^3):
a record's dimension is the width of its ``position`` array (``Packing.dim``),
p = sum_c f_c Delta r_c / (3 L^3), rattlers have fewer than d + 1 = 4 contacts,
z_c = 6 and z_iso = 6 - 4 / N'; :func:`contact_state` and the functions
built on it (:func:`describe_packing`, :func:`check_force_balance`,
:func:`contact_geometry`) take (N, 3) positions, with the contacts in
ascending (i, j) order (``kernels.jamming3d.contacts``, and its numpy mirror
below ``NUMPY_CONTACTS_MAX_N``).

The force residual of a configuration is ``max_i |F_i| / <f>`` over the
non-rattlers (F_i the net contact force on particle i, <f> the mean force
of the backbone contacts): the convergence measure of the jamming protocol
and of :func:`describe_packing`. The linear response of eqn:osc_eom is that
of a packing in force balance: :func:`check_force_balance` refuses one
whose residual exceeds :data:`FORCE_BALANCE_TOLERANCE` (or the round-off
floor :func:`residual_floor`, if larger).

Range of the model
------------------
Harmonic contacts describe soft disks whose overlaps are small against
their size; overlaps scale with the pressure (delta ~ p in units of the
small-disk diameter), so the model holds for p << 1:
:data:`MODEL_PRESSURE_RANGE` (checked by :func:`check_model_pressure`) is
the range studies and the CLI accept, up to overlaps of ~10% of a diameter
and down to where the round-off of positions (eps L) approaches the
overlaps of packings of up to ~10^5 disks.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np

from pipeline.dimension import DIM, SUPPORTED_DIMENSIONS, dimension, dimension_of
from pipeline.errors import InputError, PackingFileError, UnjammedError

logger = logging.getLogger(__name__)

#: Pressures p/k the model is used at (overlaps small against the disk size; module docstring).
MODEL_PRESSURE_RANGE = (1e-9, 0.1)
#: Largest force residual ``max_i |F_i| / <f>`` of a packing accepted for linear response.
FORCE_BALANCE_TOLERANCE = 1e-8
#: The round-off floor of the force residual, in units of eps_64 L / <f> (:func:`residual_floor`).
RESIDUAL_FLOOR_FACTOR = 8.0
#: The contact exponent alpha of V = (k / alpha) delta^alpha when a packing does not say otherwise (harmonic).
CONTACT_EXPONENT = 2.0
#: The exponent of Hertzian disks (V ~ delta^(5/2)).
HERTZ_EXPONENT = 2.5
#: Contact exponents accepted, the half-open range (low, high]: a force that grows with the overlap
#: (alpha > 1), up to alpha = 4.
CONTACT_EXPONENT_RANGE = (1.0, 4.0)


@dataclasses.dataclass
class Packing:
    """A periodic packing of disks in a square box of side ``box_length`` (or of spheres in a cube).

    The dimension d is the width of ``position`` (``dim``: 2 for disks,
    3 for spheres, issue 26).

    Attributes
    ----------
    position : (N, d) float64 array
        Disk centres (d = 2), or sphere centres in a periodic cube (d = 3),
        wrapped into ``[0, box_length)``; its width is the record's ``dim``.
    radius : (N,) float64 array
        Disk radii (positive).
    box_length : float
        Side L of the periodic square box (area Omega = L**2).
    pressure, phi : float or None
        Pressure p (virial, units of k) and packing fraction.
    contacts : (M, 2) int64 array or None
        Pairs i < j with overlap delta_ij > 0 among the non-rattlers.
    rattler : (N,) bool array or None
        True for particles removed by iterative rattler removal (< d + 1 contacts).
    seed : int or None
        Seed the packing was made from (None for imported packings).
    n_iterations : int or None
        FIRE steps used to make it.
    residual : float or None
        ``max |F_i|`` / mean contact force over non-rattlers.
    meta : dict
        Anything else recorded (size distribution, target pressure, ...);
        written as netCDF attributes.
    """

    position: np.ndarray
    radius: np.ndarray
    box_length: float
    pressure: float | None = None
    phi: float | None = None
    contacts: np.ndarray | None = None
    rattler: np.ndarray | None = None
    seed: int | None = None
    n_iterations: int | None = None
    residual: float | None = None
    meta: dict = dataclasses.field(default_factory=dict)

    @property
    def n_particles(self) -> int:
        """Number of disks N, rattlers included."""
        return int(self.radius.shape[0])

    @property
    def dim(self) -> int:
        """The dimension d, the width of ``position`` (2: disks; :mod:`pipeline.dimension`)."""
        return int(self.position.shape[1])


@dataclasses.dataclass(frozen=True)
class ContactGeometry:
    """Contact network of the non-rattlers of a packing, reindexed 0..N'-1.

    Attributes
    ----------
    particle : (N',) int64
        Original index of each non-rattler.
    radius : (N',) float64
        Radii rho_i of the non-rattlers.
    i, j : (M,) int64
        Contacting pairs, ``i < j``, indices into ``particle``.
    rij : (M, d) float64
        Minimum-image vector r_j - r_i.
    distance : (M,) float64
        Centre distance Delta r_ij.
    overlap : (M,) float64
        delta_ij = rho_i + rho_j - Delta r_ij > 0.
    force : (M,) float64
        Contact force f_ij = k delta_ij^(alpha - 1) (k = 1), repulsive.
    box_length : float
        Side L of the periodic box.
    contact_exponent : float
        alpha of V = (k / alpha) delta^alpha (2: harmonic, f = k delta).
    """

    particle: np.ndarray
    radius: np.ndarray
    i: np.ndarray
    j: np.ndarray
    rij: np.ndarray
    distance: np.ndarray
    overlap: np.ndarray
    force: np.ndarray
    box_length: float
    contact_exponent: float = CONTACT_EXPONENT

    @property
    def n_particles(self) -> int:
        """Number of non-rattlers N'."""
        return int(self.particle.shape[0])

    @property
    def n_contacts(self) -> int:
        """Number of contacts M among the non-rattlers."""
        return int(self.i.shape[0])

    @property
    def dim(self) -> int:
        """The dimension d, the width of ``rij`` (:mod:`pipeline.dimension`)."""
        return int(self.rij.shape[1])


@dataclasses.dataclass(frozen=True)
class ContactState:
    """Contacts, forces and rattlers of one configuration, all recomputed from positions.

    Made by :func:`contact_state`; the jamming protocol
    (:mod:`pipeline.jamming`) recomputes one after every move.

    Attributes
    ----------
    i, j : (M,) int64
        Every overlapping pair, ``i < j``, rattlers included.
    rij : (M, d) float64
        Minimum-image vector r_j - r_i.
    distance : (M,) float64
        Centre distance Delta r_ij.
    overlap : (M,) float64
        delta_ij = rho_i + rho_j - Delta r_ij > 0, equal to the contact force
        f_ij = k delta_ij (k = 1) of harmonic contacts.
    net_force : (N, d) float64
        Net contact force F_i on every particle.
    rattler : (N,) bool
        Iterative rattler removal (fewer than d + 1 contacts: 3 disks, 4 spheres).
    backbone : (M,) bool
        Contacts between two non-rattlers.
    pressure : float
        Virial pressure p = sum_c f_c Delta r_c / (d L^d) over all contacts.
    mean_force : float
        <f>, the mean force of the backbone contacts (0 without a backbone).
    residual : float
        ``max_i |F_i| / <f>`` over the non-rattlers (inf without a backbone).
    force : (M,) float64
        The contact forces f_ij = k delta_ij^(alpha - 1) (:func:`contact_force`;
        the ``overlap`` array itself at alpha = 2, and when not given).
    contact_exponent : float
        alpha of the contact law the forces are of.
    """

    i: np.ndarray
    j: np.ndarray
    rij: np.ndarray
    distance: np.ndarray
    overlap: np.ndarray
    net_force: np.ndarray
    rattler: np.ndarray
    backbone: np.ndarray
    pressure: float
    mean_force: float
    residual: float
    force: np.ndarray | None = None
    contact_exponent: float = CONTACT_EXPONENT

    def __post_init__(self):
        if self.force is None:  # harmonic: the force is the overlap (k = 1)
            object.__setattr__(self, "force", self.overlap)

    @property
    def dim(self) -> int:
        """The dimension d, the width of ``net_force`` (:mod:`pipeline.dimension`)."""
        return int(self.net_force.shape[1])


# --------------------------------------------------------------------------- contact law
def check_contact_exponent(value) -> float:
    """``value`` as a float if it is a contact exponent alpha in (1, 4]; else raise.

    Raises
    ------
    InputError
        Not a number in :data:`CONTACT_EXPONENT_RANGE`, in one line.

    Examples
    --------
    >>> check_contact_exponent(2.5)
    2.5
    >>> check_contact_exponent(1)
    Traceback (most recent call last):
    ...
    pipeline.errors.InputError: contact_exponent must be a number in (1, 4] (V = (k / alpha) delta^alpha: \
2 harmonic, 2.5 Hertzian), got 1
    """
    lo, hi = CONTACT_EXPONENT_RANGE
    why = (f"contact_exponent must be a number in ({lo:g}, {hi:g}] (V = (k / alpha) delta^alpha: "
           f"2 harmonic, 2.5 Hertzian), got {value!r}")
    if isinstance(value, (bool, np.bool_)) or isinstance(value, str):
        raise InputError(why)
    try:
        alpha = float(value)
    except (TypeError, ValueError):
        raise InputError(why) from None
    if not (math.isfinite(alpha) and lo < alpha <= hi):
        raise InputError(why)
    return alpha


def contact_exponent_of(obj) -> float:
    """The contact exponent alpha of a packing, contact geometry, contact state or linear system.

    Its ``contact_exponent`` attribute, else a Packing's ``meta["contact_exponent"]``,
    else :data:`CONTACT_EXPONENT` (harmonic: what a record without one means);
    checked by :func:`check_contact_exponent`.

    Examples
    --------
    >>> contact_exponent_of(Packing(np.zeros((1, 2)), np.ones(1), 4.0, meta={"contact_exponent": 2.5}))
    2.5
    >>> contact_exponent_of(object())
    2.0
    """
    value = getattr(obj, "contact_exponent", None)
    if value is None:
        geometry = getattr(obj, "geometry", None)  # a linear system
        if geometry is not None and not hasattr(obj, "meta"):
            return contact_exponent_of(geometry)
        value = (getattr(obj, "meta", None) or {}).get("contact_exponent", CONTACT_EXPONENT)
    return check_contact_exponent(value)


def contact_force(overlap, contact_exponent: float = CONTACT_EXPONENT):
    """Contact forces f = k delta^(alpha - 1) (k = 1) of overlaps delta > 0 (eqn:V).

    At alpha = 2 the ``overlap`` array itself (f = delta, no power taken), so
    that harmonic forces are bit for bit what they were.
    """
    if contact_exponent == 2.0:
        return overlap
    return overlap ** (contact_exponent - 1.0)


def contact_stiffness(overlap, contact_exponent: float = CONTACT_EXPONENT):
    """Normal contact stiffnesses d2V/d delta^2 = (alpha - 1) k delta^(alpha - 2) (k = 1; ones at alpha = 2)."""
    if contact_exponent == 2.0:
        return np.ones_like(overlap)
    return (contact_exponent - 1.0) * overlap ** (contact_exponent - 2.0)


# --------------------------------------------------------------------------- validation
def validate_contacts(contacts, n: int, where: str) -> np.ndarray:
    """Contact pairs of a packing file as an (M, 2) int64 array of indices in [0, n); else PackingFileError."""
    contacts = np.asarray(contacts)
    if contacts.ndim != 2 or contacts.shape[1] != 2:
        raise PackingFileError(f"{where}: contacts must have shape (M, 2), got {contacts.shape}")
    if contacts.size and not np.issubdtype(contacts.dtype, np.integer):
        raise PackingFileError(f"{where}: contacts must be integer particle indices")
    contacts = contacts.astype(np.int64)
    if contacts.size and (contacts.min() < 0 or contacts.max() >= n):
        raise PackingFileError(
            f"{where}: contact indices out of range [0, {n}): "
            f"min {contacts.min()}, max {contacts.max()}"
        )
    return contacts


def validate_rattler(rattler, n: int, where: str) -> np.ndarray:
    """Rattler flags of a packing file as an (n,) bool array (0/1 or bool accepted); else PackingFileError."""
    rattler = np.asarray(rattler)
    if rattler.shape != (n,):
        raise PackingFileError(
            f"{where}: mismatched array shapes: rattler has shape {rattler.shape}, expected ({n},)"
        )
    if rattler.dtype != bool and not np.isin(rattler, (0, 1)).all():
        raise PackingFileError(f"{where}: rattler flags must be 0 or 1")
    return rattler.astype(bool)


def validate_geometry(position, radius, box_length, where: str | None = None, dim: int = DIM):
    """Check and normalise the geometry of a packing: the one validator of positions, radii and L.

    Checked, in this order: L is a finite positive number; ``position`` has
    shape (N, d) and ``radius`` shape (N,); for a file, at least 2 particles
    and numeric arrays; positions and radii are finite; every radius is
    positive; for arrays handed to a computation, the minimum image
    condition. The arrays are converted to float64 and positions outside
    ``[0, L)`` are wrapped into the box (values already inside are kept bit
    for bit).

    Parameters
    ----------
    position : (N, d) array_like
        Disk (sphere) centres.
    radius : (N,) array_like
        Disk (sphere) radii.
    box_length : float
        Side L of the periodic square box (cube).
    where : str, optional
        What the arrays belong to. A string (a file name, or ``"cannot write
        <file>"``) for packing files (:mod:`pipeline.packing_io`): every
        message starts with ``"<where>: "`` and names the first bad particle;
        a file may hold any box width. ``None`` for arrays handed to a
        computation (:func:`describe_packing`, :func:`contact_geometry`): the
        box must also be wide enough for the minimum image convention of the
        contact kernels, L / 2 > the largest diameter.
    dim : int, optional
        The dimension d the arrays must have (2, disks, by default; 3,
        spheres). A ``dim`` outside :data:`pipeline.dimension.SUPPORTED_DIMENSIONS`
        raises InputError.

    Returns
    -------
    position : (N, d) float64, C-contiguous
        A new array, wrapped into ``[0, L)``.
    radius : (N,) float64, C-contiguous
    box_length : float

    Raises
    ------
    PackingFileError
        If ``where`` is given and a check fails.
    InputError
        If ``where`` is None and a check fails.

    Examples
    --------
    >>> x, r, L = validate_geometry([[5.5, -0.5], [1.0, 1.0]], [0.5, 0.5], 5.0)
    >>> x.tolist(), L
    ([[0.5, 4.5], [1.0, 1.0]], 5.0)
    >>> validate_geometry([[0.0, 0.0]], [0.5], 5.0, where="a.txt")
    Traceback (most recent call last):
    ...
    pipeline.errors.PackingFileError: a.txt: fewer than 2 particles (found 1)
    """
    in_file = where is not None

    def reject(message: str, file_message: str):
        if in_file:
            raise PackingFileError(f"{where}: {file_message}")
        raise InputError(message)

    try:
        box = float(box_length)
    except (TypeError, ValueError):
        box = math.nan
        if in_file:
            raise PackingFileError(f"{where}: box_length is not a number: {box_length!r}") from None
    box_message = f"box_length must be finite and > 0, got {box_length}"
    if not math.isfinite(box):
        reject(box_message, f"box_length is not finite: {box}")
    if box <= 0:
        reject(box_message, f"box_length must be positive, got {box}")
    position = np.asarray(position)
    radius = np.asarray(radius)
    d = dimension(dim).d
    shape_message = (f"positions must have shape (N, {d}) matching N radii, got {position.shape} "
                     f"and {radius.shape}")
    if position.ndim != 2 or position.shape[1] != d:
        reject(shape_message, f"position must have shape (N, {d}), got {position.shape}")
    if radius.ndim != 1:
        reject(shape_message, f"radius must have shape (N,), got {radius.shape}")
    n = radius.shape[0]
    if n != position.shape[0]:
        reject(shape_message, f"mismatched array shapes: {position.shape[0]} positions but {n} radii")
    if in_file:
        if n < 2:
            raise PackingFileError(f"{where}: fewer than 2 particles (found {n})")
        if not (_is_numeric(position) and _is_numeric(radius)):
            raise PackingFileError(f"{where}: position and radius must be numeric")
    position = np.array(position, dtype=np.float64, order="C")
    radius = np.array(radius, dtype=np.float64, order="C")
    finite_message = "positions and radii must be finite"
    bad = ~np.isfinite(position).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        reject(finite_message, f"non-finite position (NaN or inf) of particle {k}: {position[k].tolist()} "
                               f"({int(bad.sum())} particle(s) affected)")
    bad = ~np.isfinite(radius)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        reject(finite_message, f"non-finite radius (NaN or inf) of particle {k}: {radius[k]}")
    bad = radius <= 0
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        reject("radii must be > 0", f"negative or zero radius {radius[k]} of particle {k} "
                                    f"({int(bad.sum())} particle(s) affected)")
    if not in_file and n >= 2 and 2.0 * radius.max() >= 0.5 * box:
        raise InputError(
            f"box_length {box:g} is too small for the minimum image convention "
            f"(need L/2 > largest diameter {2 * radius.max():g})")
    return wrap_positions(position, box), radius, box


def _is_numeric(array: np.ndarray) -> bool:
    return bool(np.issubdtype(array.dtype, np.number))


def wrap_positions(position: np.ndarray, box_length: float) -> np.ndarray:
    """Positions wrapped into ``[0, L)``; values already inside are unchanged bit for bit.

    Parameters
    ----------
    position : (N, 2) float64 array
    box_length : float

    Returns
    -------
    (N, 2) float64 array
        ``position`` itself if nothing is outside the box, else a new array.
    """
    outside = (position < 0) | (position >= box_length)
    if not outside.any():
        return position
    wrapped = np.mod(position, box_length)
    wrapped[wrapped >= box_length] = 0.0  # np.mod(-tiny, L) rounds to L
    return wrapped


# --------------------------------------------------------------------------- contacts
#: Up to this many particles :func:`contact_state` and :func:`remove_rattlers` run on numpy and SciPy's
#: periodic k-d tree, with the kernels' arithmetic and contact order (bit for bit the kernels' result):
#: reading or characterising such a packing does not import Numba (~0.5 s of a command's start-up).
NUMPY_CONTACTS_MAX_N = 4096


def _kernels():
    from kernels import jamming  # Numba: imported only where a kernel runs

    return jamming


def _kernels_3d():
    from kernels import jamming3d  # Numba: imported only where a kernel runs

    return jamming3d


def record_dim(packing) -> int:
    """The dimension a packing record's arrays claim: the width of ``position`` if it is 2 or 3, else 2.

    What :func:`describe_packing`, :func:`check_force_balance` and
    :func:`contact_geometry` validate a record against (a width other than 2
    or 3 is then refused by :func:`validate_geometry` as a bad d = 2 shape).

    Examples
    --------
    >>> record_dim(Packing(np.zeros((4, 3)), np.ones(4), 10.0)), record_dim(Packing(np.zeros((4, 5)), np.ones(4), 10.0))
    (3, 2)
    """
    shape = np.shape(packing.position)
    return int(shape[1]) if len(shape) == 2 and shape[1] in SUPPORTED_DIMENSIONS else DIM


def _min_image(a, b, box, half):
    """``b - a`` under the minimum image convention, as ``kernels.jamming._min_image`` computes it."""
    d = b - a
    return np.where(d > half, (b - box) - a, np.where(d < -half, b - (a - box), d))


def _contacts_numpy(x, radius, box):
    """The overlapping pairs i < j in the order of ``kernels.jamming.contacts`` (its cell list), by numpy.

    Candidates from SciPy's periodic k-d tree within ``2 max(rho)``; the
    kernel's tests (``dx^2 + dy^2 < (rho_i + rho_j)^2``, overlap > 0) on its
    minimum-image arithmetic; then its enumeration order: cell of i
    (x-major), i descending within a cell, neighbour cell offset (x, then
    y), j descending; all pairs in (i, j) order below 3 cells per side.
    """
    from scipy.spatial import cKDTree

    n = x.shape[0]
    cut = 2.0 * float(radius.max()) if n else 0.0
    empty = np.empty(0, np.int64)
    if n < 2 or cut <= 0.0:
        return empty, empty, np.empty((0, 2)), np.empty(0)
    pairs = cKDTree(x, boxsize=box).query_pairs(cut * (1.0 + 1e-9), output_type="ndarray").astype(np.int64)
    i, j = pairs[:, 0], pairs[:, 1]
    half = 0.5 * box
    dx = _min_image(x[i, 0], x[j, 0], box, half)
    dy = _min_image(x[i, 1], x[j, 1], box, half)
    c = radius[i] + radius[j]
    d2 = dx * dx + dy * dy
    d = np.sqrt(d2)
    keep = (d2 < c * c) & (radius[i] + radius[j] - d > 0.0)
    i, j, dx, dy, d = i[keep], j[keep], dx[keep], dy[keep], d[keep]
    ncell = int(np.floor(box / cut))
    if ncell < 3:
        order = np.lexsort((j, i))
    else:
        width = box / ncell
        cx = np.minimum((x[:, 0] / width).astype(np.int64), ncell - 1)
        cy = np.minimum((x[:, 1] / width).astype(np.int64), ncell - 1)
        off_x = (cx[j] - cx[i] + 1) % ncell  # neighbour offset -1, 0, +1 as 0, 1, 2
        off_y = (cy[j] - cy[i] + 1) % ncell
        order = np.lexsort((-j, off_y, off_x, -i, cx[i] * ncell + cy[i]))
    return i[order], j[order], np.column_stack([dx[order], dy[order]]), d[order]


def _contacts_numpy_3d(x, radius, box):
    """The overlapping pairs i < j of spheres in the order of ``kernels.jamming3d.contacts`` (ascending i, j).

    Candidates from SciPy's periodic k-d tree within ``2 max(rho)``; the
    kernel's tests (``dx^2 + dy^2 + dz^2 < (rho_i + rho_j)^2``, overlap > 0) on
    its minimum-image arithmetic, so that the contacts and their vectors are
    the kernel's bit for bit.
    """
    from scipy.spatial import cKDTree

    n = x.shape[0]
    cut = 2.0 * float(radius.max()) if n else 0.0
    empty = np.empty(0, np.int64)
    if n < 2 or cut <= 0.0:
        return empty, empty, np.empty((0, 3)), np.empty(0)
    pairs = cKDTree(x, boxsize=box).query_pairs(cut * (1.0 + 1e-9), output_type="ndarray").astype(np.int64)
    i, j = pairs[:, 0], pairs[:, 1]
    half = 0.5 * box
    dx = _min_image(x[i, 0], x[j, 0], box, half)
    dy = _min_image(x[i, 1], x[j, 1], box, half)
    dz = _min_image(x[i, 2], x[j, 2], box, half)
    c = radius[i] + radius[j]
    d2 = dx * dx + dy * dy + dz * dz
    d = np.sqrt(d2)
    keep = (d2 < c * c) & (radius[i] + radius[j] - d > 0.0)  # the kernel's two tests (its list, then overlap)
    i, j, dx, dy, dz, d = i[keep], j[keep], dx[keep], dy[keep], dz[keep], d[keep]
    order = np.lexsort((j, i))
    return i[order], j[order], np.column_stack([dx[order], dy[order], dz[order]]), d[order]


def _net_forces_numpy(n, ci, cj, rij, dist, radius, exponent=CONTACT_EXPONENT):
    """``kernels.jamming.net_forces`` by numpy: the same sums in the same order (i, then j, per contact)."""
    f = contact_force(radius[ci] + radius[cj] - dist, exponent)
    force = np.zeros((n, rij.shape[1]))
    idx = np.column_stack([ci, cj]).ravel()
    for axis in range(rij.shape[1]):
        fa = f * rij[:, axis] / dist
        np.add.at(force[:, axis], idx, np.column_stack([-fa, fa]).ravel())
    return force


def _remove_rattlers_numpy(n, ci, cj, min_contacts):
    """``kernels.jamming.remove_rattlers`` by numpy: the ``min_contacts``-core, peeled round by round (unique)."""
    rattler = np.zeros(n, bool)
    while True:
        alive = ~(rattler[ci] | rattler[cj])
        count = np.bincount(ci[alive], minlength=n) + np.bincount(cj[alive], minlength=n)
        new = ~rattler & (count < min_contacts)
        if not new.any():
            return rattler
        rattler |= new


def contact_state(position: np.ndarray, radius: np.ndarray, box_length: float,
                  contact_exponent: float = CONTACT_EXPONENT) -> ContactState:
    """Contacts, forces and rattlers of a configuration (everything recomputed).

    No validation (this is the inner loop of the jamming protocol): the
    arrays must be what :func:`validate_geometry` returns, float64,
    C-contiguous, positions in ``[0, L)``.

    Parameters
    ----------
    position : (N, d) float64 array
        d = 2 (disks) or 3 (spheres), the width of the array; in d = 3 the
        contacts are in ascending (i, j) order (``kernels.jamming3d.contacts``)
        and a rattler has fewer than 4 contacts.
    radius : (N,) float64 array
    box_length : float
    contact_exponent : float, optional
        alpha of the contact law, f = k delta^(alpha - 1) (not checked; 2 by default).

    Returns
    -------
    ContactState

    Raises
    ------
    InputError
        If two disks sit at the same position (no contact normal).
    """
    n = radius.shape[0]
    dim = dimension(position.shape[1])
    if n <= NUMPY_CONTACTS_MAX_N:
        contacts, net_forces, rattlers = _contacts_numpy, _net_forces_numpy, _remove_rattlers_numpy
        if dim.d == 3:
            contacts = _contacts_numpy_3d
    else:
        jm = _kernels()
        contacts, net_forces, rattlers = jm.contacts, jm.net_forces, jm.remove_rattlers
        if dim.d == 3:
            contacts, net_forces = _kernels_3d().contacts, _kernels_3d().net_forces
    ci, cj, rij, dist = contacts(position, radius, box_length)
    if np.any(dist <= 0.0):
        k = int(np.argmin(dist))
        raise InputError(f"disks {int(ci[k])} and {int(cj[k])} sit at the same position "
                         f"(no contact normal): not a packing")
    alpha = float(contact_exponent)
    force = net_forces(n, ci, cj, rij, dist, radius, alpha)
    rattler = rattlers(n, ci, cj, dim.rattler_threshold)
    overlap = radius[ci] + radius[cj] - dist
    f = contact_force(overlap, alpha)
    pressure = float(dim.virial_pressure(np.sum(f * dist), box_length))
    keep = ~(rattler[ci] | rattler[cj])
    if np.any(~rattler) and np.any(keep):
        fmean = float(np.mean(f[keep]))
        fmax = float(np.sqrt(np.max(np.sum(force[~rattler] ** 2, axis=1))))
        residual = fmax / fmean
    else:
        fmean = 0.0
        residual = math.inf
    return ContactState(i=ci, j=cj, rij=rij, distance=dist, overlap=overlap, net_force=force,
                        rattler=rattler, backbone=keep, pressure=pressure, mean_force=fmean,
                        residual=residual, force=f, contact_exponent=alpha)


def z_isostatic(n_nonrattlers: int) -> float:
    """Isostatic contact number of a jammed periodic packing at p > 0 in d = 2 (:mod:`pipeline.dimension`).

    Goodrich, Liu and Nagel, PRL 109, 095704 (2012): a jammed packing of N'
    non-rattlers under periodic boundaries at positive pressure needs at least
    N_c,min = d N' - d + 1 contacts (d N' degrees of freedom minus d global
    translations, plus one for the positive pressure/box degree of freedom),
    so z_iso = 2 N_c,min / N' = 2 d - 2 (d - 1) / N' = 4 - 2 / N'.

    Parameters
    ----------
    n_nonrattlers : int
        N', the number of particles left after rattler removal.

    Returns
    -------
    float
    """
    return dimension().z_isostatic(n_nonrattlers)


def remove_rattlers(contacts, n_particles: int, *, min_contacts: int | None = None,
                    dim: int = DIM) -> np.ndarray:
    """Iteratively flag rattlers: particles with fewer than d + 1 contacts (3 for disks, 4 for spheres).

    A particle with fewer than ``min_contacts`` contacts is removed together
    with its contacts, which may turn its neighbours into rattlers; repeated
    until every remaining particle has at least ``min_contacts`` contacts.

    Parameters
    ----------
    contacts : (M, 2) int array
        Contacting pairs (any order).
    n_particles : int
        N.
    min_contacts : int, optional
        Default d + 1 (:attr:`pipeline.dimension.Dimension.rattler_threshold`).
    dim : int, optional
        The dimension d of that default (2: disks).

    Returns
    -------
    rattler : (N,) bool array
    """
    if min_contacts is None:
        min_contacts = dimension(dim).rattler_threshold
    c = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    if c.size and (c.min() < 0 or c.max() >= n_particles):
        raise InputError(f"contact indices out of range 0..{n_particles - 1}")
    peel = _remove_rattlers_numpy if n_particles <= NUMPY_CONTACTS_MAX_N else _kernels().remove_rattlers
    return peel(int(n_particles), np.ascontiguousarray(c[:, 0]), np.ascontiguousarray(c[:, 1]), int(min_contacts))


def describe_packing(packing: Packing) -> dict:
    """Recompute the characterisation of a packing from positions, radii and L only.

    Contacts (overlap > 0), rattlers (iterative removal, < d + 1 contacts), the
    virial pressure p = sum_c f_c r_c / (d L^d), packing fraction, contact
    number z = 2 M / N' over the N' non-rattlers, Delta z = z - 2 d, the
    finite-N isostatic value z_iso = 2 d - 2 (d - 1) / N' (:func:`z_isostatic` for
    d = 2) and the
    force residual ``max_i |F_i|`` / mean contact force over the non-rattlers.
    Stored fields of ``packing`` are ignored, so this works on packings
    made elsewhere.

    Parameters
    ----------
    packing : Packing

    Returns
    -------
    dict
        Keys, in order: "N", "rattlers", "phi", "pressure", "z", "delta_z",
        "z_iso", "contacts", "residual".
    """
    position, radius, box = validate_geometry(packing.position, packing.radius, packing.box_length,
                                              dim=record_dim(packing))
    st = contact_state(position, radius, box, contact_exponent_of(packing))
    n = radius.shape[0]
    n_r = int(np.count_nonzero(st.rattler))
    n_prime = n - n_r
    m = int(np.count_nonzero(st.backbone))
    dim = dimension_of(packing)
    z = dim.coordination(m, n_prime) if n_prime > 0 else 0.0
    return {
        "N": int(n),
        "rattlers": n_r,
        "phi": dim.packing_fraction(radius, box),
        "pressure": st.pressure,
        "z": z,
        "delta_z": dim.delta_z(z),
        "z_iso": dim.z_isostatic(n_prime),
        "contacts": m,
        "residual": float(st.residual),
    }


def check_model_pressure(pressure) -> float:
    """Return ``pressure`` as a float if it lies in :data:`MODEL_PRESSURE_RANGE`; else raise.

    Raises
    ------
    InputError
        The pressure is not a finite number in the range, with the range in the message.

    Examples
    --------
    >>> check_model_pressure(1e-3)
    0.001
    >>> check_model_pressure(5.0)
    Traceback (most recent call last):
    ...
    pipeline.errors.InputError: pressure 5 is outside 1e-09 <= p <= 0.1 (units of k), the range in \
which the harmonic soft-disk model (overlaps small against the disk size) holds
    """
    lo, hi = MODEL_PRESSURE_RANGE
    try:
        value = float(pressure)
    except (TypeError, ValueError):
        raise InputError(f"pressure must be a number, got {pressure!r}") from None
    if not (math.isfinite(value) and lo <= value <= hi):
        raise InputError(f"pressure {value:g} is outside {lo:g} <= p <= {hi:g} (units of k), the range in "
                         "which the harmonic soft-disk model (overlaps small against the disk size) holds")
    return value


def residual_floor(box_length: float, mean_force: float) -> float:
    """Round-off floor ``8 eps_64 L / <f>`` of the force residual (inf without contacts).

    Positions are known to ``eps_64 L``, so net forces to about that times
    the contact stiffness k = 1: a residual below this floor cannot be
    asked for.

    Examples
    --------
    >>> residual_floor(32.0, 1e-4) < 1e-9
    True
    """
    if mean_force <= 0:
        return math.inf
    return float(RESIDUAL_FLOOR_FACTOR * np.finfo(np.float64).eps * box_length / mean_force)


def check_force_balance(packing: Packing, *, tolerance: float = FORCE_BALANCE_TOLERANCE,
                        where: str | None = None) -> float:
    """Recompute the force residual of ``packing``; raise if it is not in force balance.

    Parameters
    ----------
    packing : Packing
    tolerance : float
        Largest accepted ``max_i |F_i| / <f>`` over the non-rattlers; raised to
        :func:`residual_floor` when that is larger.
    where : str, optional
        Names the packing in the message (a file name).

    Returns
    -------
    float
        The residual.

    Raises
    ------
    InputError
        The residual exceeds the tolerance; the message names both.

    Examples
    --------
    >>> import numpy as np
    >>> pk = Packing(position=np.array([[0.0, 0.0], [0.5, 0.0]]), radius=np.array([0.5, 0.5]), box_length=3.0)
    >>> check_force_balance(pk)
    Traceback (most recent call last):
    ...
    pipeline.errors.InputError: not in force balance: force residual max|F_i|/<f> = inf > tolerance 1e-08 \
(no rigid backbone: every disk is a rattler)
    """
    position, radius, box = validate_geometry(packing.position, packing.radius, packing.box_length, where,
                                              dim=record_dim(packing))
    st = contact_state(position, radius, box, contact_exponent_of(packing))
    limit = max(float(tolerance), residual_floor(box, st.mean_force)) if st.mean_force > 0 else float(tolerance)
    residual = float(st.residual)
    if not residual <= limit:
        why = " (no rigid backbone: every disk is a rattler)" if not math.isfinite(residual) else ""
        prefix = f"{where}: " if where else ""
        raise InputError(f"{prefix}not in force balance: force residual max|F_i|/<f> = {residual:.3g} > "
                         f"tolerance {limit:.3g}{why}")
    return residual


def contact_geometry(packing: Packing) -> ContactGeometry:
    """Contact network of the non-rattlers, recomputed from positions and radii.

    Parameters
    ----------
    packing : Packing

    Returns
    -------
    ContactGeometry
        Non-rattlers reindexed 0..N'-1; pairs i < j with r_ij = r_j - r_i
        (minimum image), overlaps and forces f = k delta^(alpha - 1) (k = 1; alpha of
        :func:`contact_exponent_of`, f = k delta for harmonic packings).

    Raises
    ------
    UnjammedError
        If no particle is left after rattler removal.
    """
    position, radius, box = validate_geometry(packing.position, packing.radius, packing.box_length,
                                              dim=record_dim(packing))
    alpha = contact_exponent_of(packing)
    st = contact_state(position, radius, box, alpha)
    rattler = st.rattler
    if np.all(rattler):
        raise UnjammedError(
            f"packing of {radius.shape[0]} disks is unjammed: no particle is left after "
            "rattler removal")
    particle = np.flatnonzero(~rattler).astype(np.int64)
    new_index = np.full(radius.shape[0], -1, dtype=np.int64)
    new_index[particle] = np.arange(particle.shape[0])
    keep = st.backbone
    i = new_index[st.i[keep]]
    j = new_index[st.j[keep]]
    rij = np.ascontiguousarray(st.rij[keep])
    swap = i > j  # reindexing keeps order, but be safe
    if np.any(swap):
        i[swap], j[swap] = j[swap].copy(), i[swap].copy()
        rij[swap] = -rij[swap]
    dist = st.distance[keep].copy()
    overlap = radius[particle[i]] + radius[particle[j]] - dist
    return ContactGeometry(particle=particle, radius=radius[particle].copy(), i=i, j=j,
                           rij=rij, distance=dist, overlap=overlap, force=contact_force(overlap, alpha).copy(),
                           box_length=box, contact_exponent=alpha)


