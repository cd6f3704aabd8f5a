"""Jammed packings of soft disks (paper sec. II and the numerics of sec. III).

The :class:`Packing` record is the currency of the whole package: every
reader, maker and solver takes or returns one. Fields that a file made
elsewhere does not carry are ``None`` until :func:`describe_packing`
recomputes them from positions and radii.

Model
-----
N disks in a periodic square box of side L, harmonic repulsion
V = (k/2) delta_ij^2 for overlaps delta_ij = rho_i + rho_j - r_ij > 0
(eqn:V with k = 1). Size distributions: ``"bidisperse"`` (50:50, radii 0.5
and 0.7, ratio 1.4) and ``"polydisperse"`` (radii uniform on
[rho_m (1 - w/2), rho_m (1 + w/2)] with rho_m = 0.5 and relative full width
w = ``polydispersity``). Pressure is the virial
p = sum_c f_c r_c / (2 L^2), in units of k.

Pressure control: enthalpy minimisation
---------------------------------------
:func:`make_packing` minimises the enthalpy H = U + p L^2 with the box
log-strain eps (L = L_ref e^eps) as an extra degree of freedom, so that a
single minimisation reaches force balance *and* the target pressure
(-dH/d eps = 2 L^2 (p - p_target)). We chose this over secant/bisection in
phi because the bulk modulus stays finite at jamming, so the box mode is
stiff and converges as fast as the particles, and no sequence of separate
minimisations (with re-jamming/unjamming between them) is needed.

1. Random positions at phi = 0.86 (an infinite-temperature quench, O'Hern
   et al. 2003), then FIRE 2.0 (Guenole et al., Comp. Mat. Sci. 175, 109584
   (2020), their parameters; semi-implicit Euler, half step back on P <= 0)
   on the enthalpy with Verlet lists built from a cell list (O(N) per force
   evaluation), down to a residual of 1e-3. Below p = 1e-2 the target is
   approached down a ladder of pressures, a factor 10^(1/2) per stage,
   each stage relaxed to a residual of 1e-3 from the previous one. Measured
   at N = 1024, p = 1e-6: 2e6 FIRE steps (not converged) quenching directly
   at the target, 3.4e4 steps down the ladder; half-decade stages to 1e-3
   beat decades, and stages to 1e-2 or 1e-4.
2. Newton polish of the enthalpy over the non-rattlers and the box
   log-strain: sparse Hessian (with the pre-stress term), one particle
   pinned to remove the translations, SuperLU solve; quadratic convergence
   to the round-off floor. Before Newton (and after every trial step) each
   rattler that still carries a force is moved, non-rattlers fixed, to the
   nearest spot where it overlaps nothing (exclusion-circle projections
   and pairwise intersections, moves up to one radius). This matters for
   the commonest failure of the polish: a disk with one contact at
   near-zero overlap that Newton opens, leaving it squeezed between two
   nearly collinear contacts. That is a saddle (transverse stiffness
   -f/r < 0) which a force-proportional release step or FIRE leaves only
   at a rate set by the tiny net force, and with the rattler held as a
   fixed wall Newton's residual could not drop below its push. With only
   force-proportional release steps ~4.5% of N = 1024 packings (w = 0.2
   polydisperse and bidisperse alike) and ~3% at N = 128-256 did not
   converge; with the free spots none of 190 + 720 seeds failed.
3. If Newton fails (contact changes, no decrease), FIRE continues from its
   last state to a hand-over residual 10x tighter and Newton is retried,
   down to 1/10 of the tolerance; a FIRE state that already meets the
   criterion is accepted as is (that finishes loaded rattler clusters
   in a cage FIRE is still opening, whose forces vanish only in the
   limit). Continuations get at most as many FIRE steps as were spent so far.
   A failure raises ConvergenceError saying which of these stopped it.

Measured cost (one seed, 2 shared cores under load ~7, so wall times are
upper bounds; FIRE steps are the robust number)::

    N      p      FIRE steps  wall [s]  residual
    256    1e-2     1.2e3      0.04     4e-11
    256    1e-4     6.9e3      0.11     9e-11
    256    1e-6     1.9e4      0.25     9e-9  (floor 3e-8)
    1024   1e-2     5.1e3      0.5      1e-11
    1024   1e-4     4.7e4      3.3      2e-10 (floor 6e-10)
    1024   1e-6     8.3e4      4.0      2e-8  (floor 6e-8)
    4096   1e-2     9.4e3      3.8      5e-12
    4096   1e-4     3.7e4     10.9      4e-10 (floor 1e-9)
    4096   1e-6     1.7e5     43        7e-8  (floor 1e-7)
    16384  1e-2     2.2e4     42        1e-11
    16384  1e-4     1.2e5    185        1e-9  (floor 2e-9)
    16384  1e-6     3.2e5    521        1e-7  (floor 2e-7)

A FIRE step costs ~25 ns per particle on an idle core (50-100 ns under
load), linear in N.

Convergence criterion and round-off floor
-----------------------------------------
Converged means ``residual = max_i |F_i| / <f>`` < ``tolerance`` over the
non-rattlers (``<f>`` the mean contact force among them) and
|p / p_target - 1| < ``pressure_tolerance``. Positions are float64 in
[0, L), so each coordinate is only resolved to ulp(L) ~ 2.2e-16 L, which
puts a floor of order eps_64 L k / <f> ~ eps_64 L / p on any residual
computed from stored positions (about 1e-8 at N = 1024, p = 1e-6). The
requested tolerance is therefore clamped to ``max(tolerance, floor)`` with
``floor = 8 eps_64 L / <f>`` (recorded in ``meta["residual_floor"]``).
"""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from kernels import jamming as _jm
from pipeline.errors import ConvergenceError, InputError, UnjammedError

logger = logging.getLogger(__name__)

DIM = 2
#: radii of the bidisperse mixture (ratio 1.4)
BIDISPERSE_RADII = (0.5, 0.7)
#: mean radius of the polydisperse mixture
POLYDISPERSE_MEAN_RADIUS = 0.5
#: packing fraction of the random initial state
INITIAL_PHI = 0.86
#: FIRE time step (units of sqrt(m / k)); dt_max = 10 dt, dt_min = 0.02 dt
FIRE_DT = 0.05
#: Verlet skin in units of the mean diameter
SKIN = 0.2
#: residual at which FIRE hands over to Newton
FIRE_HANDOVER = 1e-3
#: first pressure of the decompression ladder (half decades down to the target)
LADDER_TOP = 1e-2
#: safety factor of the round-off floor of the residual
FLOOR_FACTOR = 8.0
#: rattler forces below RATTLER_EPS * 1e-6 <f> are left alone
RATTLER_EPS = 1e-10
#: relative gap left between a freed rattler and its cage
RATTLER_GAP = 1e-9
PRESSURE_CONTROL = "enthalpy-FIRE2-Newton"
#: at most this many FIRE + Newton attempts at the target pressure (hand-over
#: residual / 10 each, down to 1/10 of the tolerance, where FIRE alone converges)
MAX_ATTEMPTS = 16
#: minimum FIRE budget of a continuation attempt
CONTINUATION_STEPS = 20_000


@dataclasses.dataclass
class Packing:
    """A periodic packing of disks in a square box of side ``box_length``.

    Attributes
    ----------
    position : (N, 2) float64 array
        Disk centres, wrapped into ``[0, box_length)``.
    radius : (N,) float64 array
        Disk radii (positive).
    box_length : float
        Side L of the periodic square box (area Omega = L**2).
    pressure, phi : float or None
        Pressure p (virial, units of k) and packing fraction.
    contacts : (M, 2) int64 array or None
        Pairs i < j with overlap delta_ij > 0 among the non-rattlers.
    rattler : (N,) bool array or None
        True for particles removed by iterative rattler removal (< 3 contacts).
    seed : int or None
        Seed the packing was made from (None for imported packings).
    n_iterations : int or None
        FIRE steps used to make it.
    residual : float or None
        max |F_i| / mean contact force over non-rattlers.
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
    rij : (M, 2) float64
        Minimum-image vector r_j - r_i.
    distance : (M,) float64
        Centre distance Delta r_ij.
    overlap : (M,) float64
        delta_ij = rho_i + rho_j - Delta r_ij > 0.
    force : (M,) float64
        Contact force f_ij = k delta_ij (k = 1), repulsive.
    box_length : float
        Side L of the periodic box.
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

    @property
    def n_particles(self) -> int:
        """Number of non-rattlers N'."""
        return int(self.particle.shape[0])

    @property
    def n_contacts(self) -> int:
        """Number of contacts M among the non-rattlers."""
        return int(self.i.shape[0])


# --------------------------------------------------------------------------- helpers
def _as_geometry(position, radius, box_length):
    """Validate and convert (position, radius, box_length) to kernel arrays."""
    radius = np.ascontiguousarray(radius, dtype=np.float64)
    position = np.array(position, dtype=np.float64, order="C")
    box = float(box_length)
    if radius.ndim != 1 or position.shape != (radius.shape[0], DIM):
        raise InputError(
            f"positions must have shape (N, 2) matching N radii, got {position.shape} "
            f"and {radius.shape}")
    if not (math.isfinite(box) and box > 0):
        raise InputError(f"box_length must be finite and > 0, got {box_length}")
    if not np.all(np.isfinite(position)) or not np.all(np.isfinite(radius)):
        raise InputError("positions and radii must be finite")
    if np.any(radius <= 0):
        raise InputError("radii must be > 0")
    if radius.shape[0] >= 2 and 2.0 * radius.max() >= 0.5 * box:
        raise InputError(
            f"box_length {box:g} is too small for the minimum image convention "
            f"(need L/2 > largest diameter {2 * radius.max():g})")
    position = np.mod(position, box)
    position[position >= box] = 0.0
    return position, radius, box


def _contact_state(position, radius, box):
    """Contacts, forces and rattlers of a configuration (everything recomputed)."""
    n = radius.shape[0]
    ci, cj, rij, dist = _jm.contacts(position, radius, box)
    if np.any(dist <= 0.0):
        k = int(np.argmin(dist))
        raise InputError(f"disks {int(ci[k])} and {int(cj[k])} sit at the same position "
                         f"(no contact normal): not a packing")
    force = _jm.net_forces(n, ci, cj, rij, dist, radius)
    rattler = _jm.remove_rattlers(n, ci, cj, DIM + 1)
    f = radius[ci] + radius[cj] - dist
    pressure = float(np.sum(f * dist) / (2.0 * box * box))
    keep = ~(rattler[ci] | rattler[cj])
    if np.any(~rattler) and np.any(keep):
        fmean = float(np.mean(f[keep]))
        fmax = float(np.sqrt(np.max(np.sum(force[~rattler] ** 2, axis=1))))
        residual = fmax / fmean
    else:
        fmean = 0.0
        residual = math.inf
    return dict(ci=ci, cj=cj, rij=rij, dist=dist, f=f, force=force, rattler=rattler,
                pressure=pressure, keep=keep, fmean=fmean, residual=residual)


def z_isostatic(n_nonrattlers: int) -> float:
    """Isostatic contact number of a jammed periodic packing at p > 0 in d = 2.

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
    if n_nonrattlers <= 0:
        return math.nan
    return 2.0 * (DIM * n_nonrattlers - DIM + 1) / n_nonrattlers


def remove_rattlers(contacts, n_particles: int, *, min_contacts: int = DIM + 1) -> np.ndarray:
    """Iteratively flag rattlers: particles with fewer than d + 1 = 3 contacts.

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
        Default d + 1 = 3.

    Returns
    -------
    rattler : (N,) bool array
    """
    c = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    if c.size and (c.min() < 0 or c.max() >= n_particles):
        raise InputError(f"contact indices out of range 0..{n_particles - 1}")
    return _jm.remove_rattlers(int(n_particles), np.ascontiguousarray(c[:, 0]),
                               np.ascontiguousarray(c[:, 1]), int(min_contacts))


def describe_packing(packing: Packing) -> dict:
    """Recompute the characterisation of a packing from positions, radii and L only.

    Contacts (overlap > 0), rattlers (iterative removal, < 3 contacts), the
    virial pressure p = sum_c f_c r_c / (2 L^2), packing fraction, contact
    number z = 2 M / N' over the N' non-rattlers, Delta z = z - 4, the
    finite-N isostatic value z_iso = 4 - 2/N' (:func:`z_isostatic`) and the
    force residual max_i |F_i| / mean contact force over the non-rattlers.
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
    position, radius, box = _as_geometry(packing.position, packing.radius, packing.box_length)
    st = _contact_state(position, radius, box)
    n = radius.shape[0]
    n_r = int(np.count_nonzero(st["rattler"]))
    n_prime = n - n_r
    m = int(np.count_nonzero(st["keep"]))
    z = 2.0 * m / n_prime if n_prime > 0 else 0.0
    return {
        "N": int(n),
        "rattlers": n_r,
        "phi": float(np.pi * np.sum(radius ** 2) / box ** 2),
        "pressure": st["pressure"],
        "z": z,
        "delta_z": z - 2 * DIM,
        "z_iso": z_isostatic(n_prime),
        "contacts": m,
        "residual": float(st["residual"]),
    }


def contact_geometry(packing: Packing) -> ContactGeometry:
    """Contact network of the non-rattlers, recomputed from positions and radii.

    Parameters
    ----------
    packing : Packing

    Returns
    -------
    ContactGeometry
        Non-rattlers reindexed 0..N'-1; pairs i < j with r_ij = r_j - r_i
        (minimum image), overlaps and forces f = k delta (k = 1).

    Raises
    ------
    UnjammedError
        If no particle is left after rattler removal.
    """
    position, radius, box = _as_geometry(packing.position, packing.radius, packing.box_length)
    st = _contact_state(position, radius, box)
    rattler = st["rattler"]
    if np.all(rattler):
        raise UnjammedError(
            f"packing of {radius.shape[0]} disks is unjammed: no particle is left after "
            "rattler removal")
    particle = np.flatnonzero(~rattler).astype(np.int64)
    new_index = np.full(radius.shape[0], -1, dtype=np.int64)
    new_index[particle] = np.arange(particle.shape[0])
    keep = st["keep"]
    i = new_index[st["ci"][keep]]
    j = new_index[st["cj"][keep]]
    rij = np.ascontiguousarray(st["rij"][keep])
    swap = i > j  # reindexing keeps order, but be safe
    if np.any(swap):
        i[swap], j[swap] = j[swap].copy(), i[swap].copy()
        rij[swap] = -rij[swap]
    dist = st["dist"][keep].copy()
    overlap = radius[particle[i]] + radius[particle[j]] - dist
    return ContactGeometry(particle=particle, radius=radius[particle].copy(), i=i, j=j,
                           rij=rij, distance=dist, overlap=overlap, force=overlap.copy(),
                           box_length=box)


# --------------------------------------------------------------------------- making packings
def _radii(n, distribution, polydispersity, rng):
    if distribution == "bidisperse":
        radius = np.where(np.arange(n) < n // 2, *BIDISPERSE_RADII).astype(np.float64)
        rng.shuffle(radius)
        return radius, {"radius_ratio": BIDISPERSE_RADII[1] / BIDISPERSE_RADII[0],
                        "radii": list(BIDISPERSE_RADII)}
    if distribution == "polydisperse":
        w = float(polydispersity)
        radius = POLYDISPERSE_MEAN_RADIUS * (1.0 + w * (rng.random(n) - 0.5))
        return radius, {"radius_ratio": float(radius.max() / radius.min()),
                        "polydispersity": w, "mean_radius": POLYDISPERSE_MEAN_RADIUS}
    raise InputError(f"unknown size distribution {distribution!r} "
                     "(expected 'bidisperse' or 'polydisperse')")


def _floor(box, fmean):
    return FLOOR_FACTOR * np.finfo(np.float64).eps * box / fmean if fmean > 0 else math.inf


def _free_spot(q, position, radius, box):
    """Nearest position of disk ``q`` where it overlaps no other disk (others fixed).

    Candidates: the current position, its projection onto the exclusion
    circle of each nearby disk (radially out of an overlap), and the two
    intersections of every pair of exclusion circles (radius rho_q + rho_j,
    slightly enlarged) of nearby disks. The intersections are what frees a
    disk squeezed between two nearly collinear contacts, a saddle that
    steepest descent (and FIRE) leaves only at the rate of its tiny negative
    transverse stiffness -f/r. Moves are limited to rho_q. Returns the new position, or None if every
    candidate overlaps.
    """
    rq = radius[q]
    d = position - position[q]
    d -= box * np.round(d / box)
    dist = np.hypot(d[:, 0], d[:, 1])
    reach = radius + rq
    near = np.flatnonzero(dist < reach + 2.0 * rq)
    near = near[near != q]
    a, r = d[near], reach[near] * (1.0 + RATTLER_GAP)
    rd = dist[near]
    cand = [np.zeros((1, 2))]
    pos = rd > 0
    if np.any(pos):
        u = a[pos] / rd[pos][:, None]
        cand.append(a[pos] - u * r[pos][:, None])
    # pairwise intersections of the exclusion circles of overlapping/close disks
    close = np.flatnonzero(rd < r + rq)
    if close.shape[0] >= 2:
        j, k = np.triu_indices(close.shape[0], 1)
        j, k = close[j], close[k]
        c = a[k] - a[j]
        cc = np.hypot(c[:, 0], c[:, 1])
        ok = (cc > 0) & (cc < r[j] + r[k]) & (cc > np.abs(r[j] - r[k]))
        j, k, c, cc = j[ok], k[ok], c[ok], cc[ok]
        s = (r[j] ** 2 - r[k] ** 2 + cc ** 2) / (2.0 * cc)
        h = np.sqrt(np.maximum(r[j] ** 2 - s ** 2, 0.0))
        e = c / cc[:, None]
        mid = a[j] + s[:, None] * e
        perp = np.stack([-e[:, 1], e[:, 0]], axis=1)
        cand += [mid + h[:, None] * perp, mid - h[:, None] * perp]
    cand = np.concatenate(cand)
    # moves are limited to rho_q, so that every disk a candidate could overlap is in ``near``
    cand = cand[np.hypot(cand[:, 0], cand[:, 1]) < rq]
    # a candidate is free if it keeps at least rho_q + rho_j from every disk
    gap = np.hypot(cand[:, None, 0] - a[None, :, 0], cand[:, None, 1] - a[None, :, 1]) \
        - reach[near][None, :]
    free = np.all(gap > 0.0, axis=1) if near.shape[0] else np.ones(cand.shape[0], bool)
    if not np.any(free):
        return None
    cand = cand[free]
    best = cand[np.argmin(np.hypot(cand[:, 0], cand[:, 1]))]
    return position[q] + best


def _release_rattlers(position, radius, box, st=None, max_iter=40):
    """Move rattlers (non-rattlers fixed) until they carry no force.

    Each loaded rattler is moved to the nearest position where it overlaps
    no other disk (:func:`_free_spot`); a rattler has fewer than 3 contacts,
    so in an energy minimum it carries no force and such a spot is what
    the minimisation would reach (a disk that truly cannot be freed would
    keep >= 3 contacts). If no free spot exists it is displaced by twice its
    net force (with k = 1 this turns the overlap of a single contact into an
    equal gap), every third step by its net force only (a steepest-descent
    step of length 1/k). Stops when no rattler carries a force above
    ``RATTLER_EPS`` * 1e-6 of the mean contact force, when the largest
    rattler force has not halved in 7 steps (a cluster of rattlers jammed in
    a cage that FIRE has not yet opened enough), or after ``max_iter`` steps.
    """
    if st is None:
        st = _contact_state(position, radius, box)
    best, stale = math.inf, 0
    for it in range(max_iter):
        rattler = st["rattler"]
        load = np.sum(st["force"] ** 2, axis=1)
        loaded = rattler & (load > 0)
        if not np.any(loaded):
            break
        worst = np.sqrt(load[loaded].max())
        if st["fmean"] > 0 and worst < 1e-6 * RATTLER_EPS * st["fmean"]:
            break
        if worst < 0.5 * best:
            best, stale = worst, 0
        else:
            stale += 1
            if stale > 6:  # a stuck cluster: leave it loaded
                break
        position = position.copy()
        for q in np.flatnonzero(loaded):
            spot = _free_spot(q, position, radius, box) if stale < 3 else None
            if spot is None:
                # opening steps, with a plain (always stable) step every third one
                factor = 1.0 if it % 3 == 2 else 2.0
                spot = position[q] + factor * st["force"][q]
            position[q] = spot
        position = np.mod(position, box)
        position[position >= box] = 0.0
        st = _contact_state(position, radius, box)
    return position, st


def _newton_enthalpy(position, radius, box, p_target, tol, ptol, max_iter=12):
    """Newton iterations on the enthalpy over non-rattlers and the box log-strain.

    Variables: displacements u_i of the non-rattlers (first one pinned) and
    the log-strain eps, r_i -> e^eps (r_i + u_i) (rattlers follow the box
    affinely). Returns (position, box, state, converged, n_iter, reason), where
    ``reason`` says why Newton stopped without converging ("" if it converged).
    """
    n = radius.shape[0]
    position, st = _release_rattlers(position, radius, box)
    best = None
    for it in range(max_iter + 1):
        gp = st["pressure"] / p_target - 1.0
        floor = _floor(box, st["fmean"])
        tol_eff = max(tol, floor)
        if st["residual"] < tol_eff and abs(gp) < ptol:
            return position, box, st, True, it, ""
        if it == max_iter:
            reason = f"no convergence in {max_iter} Newton iterations"
            break
        if np.all(st["rattler"]):
            reason = "every particle is a rattler"
            break
        ci, cj, rij, dist, f = st["ci"], st["cj"], st["rij"], st["dist"], st["f"]
        rattler = st["rattler"]
        free = np.flatnonzero(~rattler)
        index = np.full(n, -1, dtype=np.int64)
        index[free[1:]] = np.arange(free.shape[0] - 1)  # pin free[0]
        ndof = 2 * (free.shape[0] - 1) + 1
        ie = ndof - 1
        nvec = rij / dist[:, None]
        # pair blocks k nn - (f/d)(1 - nn)
        g = f / dist
        blocks = (1.0 + g)[:, None, None] * nvec[:, :, None] * nvec[:, None, :] \
            - g[:, None, None] * np.eye(2)[None]
        rows, cols, vals = [], [], []
        a = index[ci]
        b = index[cj]
        for (p, q, sign) in ((a, a, 1.0), (b, b, 1.0), (a, b, -1.0), (b, a, -1.0)):
            ok = (p >= 0) & (q >= 0)
            if not np.any(ok):
                continue
            for s in range(2):
                for t in range(2):
                    rows.append(2 * p[ok] + s)
                    cols.append(2 * q[ok] + t)
                    vals.append(sign * blocks[ok, s, t])
        # mixed u-eps: -F_i - sum_j k d_ij n_ij  (n_ij from i to j)
        force = st["force"]
        mixed = -force.copy()
        kd = dist[:, None] * nvec
        np.add.at(mixed, ci, -kd)
        np.add.at(mixed, cj, kd)
        mi = free[1:]
        nu = ndof - 1
        area = box * box
        kee = np.sum(dist * dist - f * dist) + 4.0 * p_target * area
        kue = mixed[mi].ravel()
        # bordered enthalpy Hessian [[Kuu, kue], [kue^T, kee]]; the fixed-box block
        # alone can be singular (packings that are rigid only thanks to the box),
        # so factorise the whole matrix; minimum degree on A + A^T orders the
        # dense border last, and diagonal pivots keep that order.
        border = np.arange(nu)
        rows += [border, np.full(nu, ie), np.array([ie])]
        cols += [np.full(nu, ie), border, np.array([ie])]
        vals += [kue, kue, np.array([kee])]
        hess = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(ndof, ndof))
        rhs = np.empty(ndof)
        rhs[:-1] = force[mi].ravel()
        rhs[-1] = np.sum(f * dist) - 2.0 * p_target * area
        try:
            lu = spla.splu(hess, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.01,
                           options={"SymmetricMode": True})
            step = lu.solve(rhs)
        except RuntimeError:
            logger.debug("Newton: singular Hessian at iteration %d", it)
            reason = f"singular enthalpy Hessian at Newton iteration {it}"
            break
        if not np.all(np.isfinite(step)):
            reason = f"non-finite Newton step at iteration {it}"
            break
        if np.abs(step[:-1]).max() > 0.1 * radius.min():
            # a near-singular Hessian (e.g. a rattler-like disk kept in the backbone):
            # such a step would scramble the packing, possibly onto coincident disks
            reason = (f"Newton step {np.abs(step[:-1]).max():.3g} larger than 1/10 of the "
                      f"smallest radius at iteration {it} (near-singular Hessian)")
            break
        merit = st["residual"] + abs(gp)
        accepted = False
        for damp in (1.0, 0.5, 0.25, 0.125):
            new = position.copy()
            new[mi] += damp * step[:-1].reshape(-1, 2)
            de = damp * step[-1]
            new_box = box * math.exp(de)
            new = np.mod(new * math.exp(de), new_box)
            new[new >= new_box] = 0.0
            new, st_new = _release_rattlers(new, radius, new_box)
            merit_new = st_new["residual"] + abs(st_new["pressure"] / p_target - 1.0)
            if logger.isEnabledFor(logging.DEBUG):
                pairs_old = set(zip(st["ci"].tolist(), st["cj"].tolist()))
                pairs_new = set(zip(st_new["ci"].tolist(), st_new["cj"].tolist()))
                w = int(np.argmax(np.sum(st_new["force"] ** 2, 1) * ~st_new["rattler"]))
                logger.debug("Newton it %d damp %g: merit %.3g -> %.3g, |step| %.3g, contacts "
                             "+%d -%d, rattlers %d -> %d, worst %d (was rattler %s, moved %.3g)",
                             it, damp, merit, merit_new, np.abs(step).max(),
                             len(pairs_new - pairs_old), len(pairs_old - pairs_new),
                             st["rattler"].sum(), st_new["rattler"].sum(), w, st["rattler"][w],
                             float(np.abs(new[w] - position[w] * math.exp(de)).max()))
            if merit_new < merit or (st_new["residual"] < tol_eff and merit_new < 2 * merit):
                accepted = True
                break
        if not accepted:
            logger.debug("Newton: no decrease at iteration %d (merit %.3g)", it, merit)
            reason = (f"no Newton step (damped down to 1/8) decreased residual + pressure error "
                      f"at iteration {it}")
            break
        position, box, st = new, new_box, st_new
        best = it
    return position, box, st, False, best, reason


def _validate(n, pressure, seed, distribution, polydispersity, tolerance, pressure_tolerance,
              max_steps):
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise InputError(f"N must be an integer, got {n!r}")
    if n < 4:
        raise InputError(f"N must be at least 4, got {n}")
    try:
        pressure = float(pressure)
    except (TypeError, ValueError):
        raise InputError(f"pressure must be a number, got {pressure!r}") from None
    if not math.isfinite(pressure) or pressure <= 0:
        raise InputError(f"pressure must be finite and > 0, got {pressure}")
    if pressure >= 1.0:
        raise InputError(f"pressure must be < 1 (units of k), got {pressure}")
    if distribution not in ("bidisperse", "polydisperse"):
        raise InputError(f"unknown size distribution {distribution!r} "
                         "(expected 'bidisperse' or 'polydisperse')")
    w = float(polydispersity)
    if distribution == "polydisperse" and not (math.isfinite(w) and 0 <= w < 2):
        raise InputError(f"polydispersity must be in [0, 2), got {polydispersity}")
    for name, value in (("tolerance", tolerance), ("pressure_tolerance", pressure_tolerance)):
        if not (math.isfinite(float(value)) and float(value) > 0):
            raise InputError(f"{name} must be finite and > 0, got {value}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")
    if max_steps is not None and (isinstance(max_steps, bool) or int(max_steps) < 1):
        raise InputError(f"max_steps must be a positive integer, got {max_steps!r}")
    return int(n), pressure


def make_packing(n, pressure, *, seed, distribution="bidisperse", polydispersity=0.2,
                 tolerance=1e-10, pressure_tolerance=0.01, max_steps=None) -> Packing:
    """Make a jammed packing of N disks at a target pressure (enthalpy FIRE + Newton).

    See the module docstring for the protocol. Deterministic from ``seed``
    (``numpy.random.Generator`` from ``SeedSequence(seed)``).

    Parameters
    ----------
    n : int
        Number of disks N (>= 4). Below N ~ 12 (bidisperse) the box is
        narrower than four large radii, the minimum image convention fails and
        an InputError says so; N >= 16 is supported.
    pressure : float
        Target pressure p in units of k, 0 < p < 1.
    seed : int
        Seed of the initial random configuration (and radii).
    distribution : {"bidisperse", "polydisperse"}
    polydispersity : float
        Relative full width w of the flat polydisperse distribution.
    tolerance : float
        Target for max_i |F_i| / mean contact force over the non-rattlers;
        raised to the round-off floor 8 eps_64 L / <f> if larger.
    pressure_tolerance : float
        Allowed |p / p_target - 1|.
    max_steps : int, optional
        Maximum total number of FIRE steps (default 2000 N + 200000).

    Returns
    -------
    Packing
        With ``meta`` holding distribution, radius_ratio, target_pressure,
        z, delta_z, z_iso, n_rattlers, n_contacts, pressure_control, the
        residual floor and the number of Newton iterations.

    Raises
    ------
    InputError
        For N < 4, non-finite or non-positive pressure, bad options.
    ConvergenceError
        If FIRE + Newton do not converge; the message says why (``max_steps``
        used up, FIRE stalled or out of continuation budget, the reason the
        last Newton polish stopped).
    UnjammedError
        If the state reached has no rigid backbone (all rattlers, or fewer
        contacts than the isostatic minimum d N' - d + 1).

    Examples
    --------
    >>> pk = make_packing(16, 1e-2, seed=3)
    >>> pk.residual < 1e-10, abs(pk.pressure / 1e-2 - 1) < 0.01
    (True, True)
    >>> pk.meta["z"] > pk.meta["z_iso"]
    True
    """
    n, p_target = _validate(n, pressure, seed, distribution, polydispersity, tolerance,
                            pressure_tolerance, max_steps)
    tolerance = float(tolerance)
    pressure_tolerance = float(pressure_tolerance)
    if max_steps is None:
        max_steps = 2000 * n + 200_000
    max_steps = int(max_steps)
    seed_value = seed
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    radius, dist_meta = _radii(n, distribution, polydispersity, rng)
    box0 = math.sqrt(np.pi * np.sum(radius ** 2) / INITIAL_PHI)
    if 2.0 * radius.max() + SKIN >= 0.5 * box0 * 0.9:
        raise InputError(f"N = {n} is too small for the minimum image convention at this "
                         "size distribution (the box would be narrower than two diameters)")
    y = rng.random((n, 2)) * box0
    # number the disks along rows of cells (memory locality of the force loop)
    width = box0 / max(1, int(box0 / (4.0 * radius.max())))
    cell = np.floor(y / width).astype(np.int64)
    order = np.lexsort((y[:, 0], cell[:, 1]))
    y = np.ascontiguousarray(y[order])
    radius = np.ascontiguousarray(radius[order])
    mean_diam = 2.0 * float(np.mean(radius))
    skin = SKIN * mean_diam
    box_mass = float(n)

    # pressure ladder: half decades from LADDER_TOP down to the target
    ladder = []
    k = 0
    while LADDER_TOP * 10 ** (-k / 2) > p_target * 10 ** 0.25:
        ladder.append(LADDER_TOP * 10 ** (-k / 2))
        k += 1
    ladder.append(p_target)

    eps = 0.0
    steps_total = 0
    n_newton = 0

    def fire(p_goal, ftol, ptol, budget):
        nonlocal eps, steps_total
        eps_new, steps, status, ratio, p_now, _ = _jm.fire_minimize(
            y, radius, box0, eps, p_goal, True, box_mass, ftol, ptol, FIRE_DT, budget, skin)
        eps = eps_new
        steps_total += steps
        if status == _jm.STATUS_BOX_TOO_SMALL:
            raise InputError(f"N = {n}: the box became too small for the minimum image "
                             "convention")
        return status, ratio, p_now

    for p_goal in ladder[:-1]:
        budget = max_steps - steps_total
        if budget <= 0:
            break
        fire(p_goal, FIRE_HANDOVER, 1e-3, budget)

    converged = False
    # Newton's basin shrinks with the soft modes near jamming and at large N:
    # measured hand-over residuals that work at N = 1024 are ~1e-3 at p = 1e-2,
    # 1e-4 at 1e-4, 1e-5 at 1e-6; at N = 4096, p = 1e-2 it needs ~1e-4.
    handover = min(FIRE_HANDOVER, 1e-2 * math.sqrt(p_target)) * min(1.0, 1024.0 / n)
    position = box = st = None
    why = f"max_steps={max_steps} FIRE steps used up during the decompression ladder"
    for attempt in range(MAX_ATTEMPTS):
        budget = max_steps - steps_total
        if attempt:
            # a FIRE continuation gets at most as many steps as were spent so far
            budget = min(budget, max(CONTINUATION_STEPS, steps_total))
        if budget <= 0:
            if attempt:
                why = f"max_steps={max_steps} FIRE steps used up ({why})"
            break
        status, ratio, p_now = fire(p_target, handover, min(1e-3, pressure_tolerance / 4), budget)
        if status == _jm.STATUS_MAX_STEPS and steps_total >= max_steps:
            why = (f"max_steps={max_steps} FIRE steps used up before FIRE reached the "
                   f"Newton hand-over residual {handover:.1e} (FIRE residual {ratio:.3g})")
            break
        scale = math.exp(eps)
        box = box0 * scale
        position = np.mod(y * scale, box)
        position[position >= box] = 0.0
        st = _contact_state(position, radius, box)
        tol_eff = max(tolerance, _floor(box, st["fmean"]))
        if st["residual"] < tol_eff and abs(st["pressure"] / p_target - 1.0) < pressure_tolerance:
            converged = True  # FIRE alone got there (every force, rattlers' too, is small)
            logger.debug("attempt %d: FIRE state meets the criterion, no Newton needed", attempt)
            break
        position, box, st, converged, it, reason = _newton_enthalpy(
            position, radius, box, p_target, tolerance, pressure_tolerance)
        n_newton += it or 0
        if converged:
            break
        stalled = " (FIRE stalled: %d steps with P <= 0)" % _jm.FIRE_N_NEG_MAX \
            if status == _jm.STATUS_STALLED else ""
        if status == _jm.STATUS_MAX_STEPS:
            stalled = f" (FIRE continuation budget of {budget} steps used up)"
        why = (f"the Newton polish failed after {attempt + 1} FIRE + Newton attempts "
               f"(FIRE hand-over residual down to {handover:.1e}{stalled}; last Newton: "
               f"{reason})")
        if handover < 0.1 * tol_eff:
            why += "; FIRE was already asked for 1/10 of the tolerance"
            break
        logger.debug("attempt %d: Newton did not converge (residual %.3g: %s); FIRE to %.1e",
                     attempt, st["residual"], reason, handover / 10)
        # continue FIRE from the Newton result
        box0 = box
        eps = 0.0
        y[:, :] = position
        handover /= 10.0
    if st is not None and np.all(st["rattler"]):
        raise UnjammedError(
            f"make_packing(N={n}, p={p_target:g}, seed={seed_value}): no rigid backbone, every "
            "particle is a rattler")
    if not converged:
        res = st["residual"] if st is not None else math.inf
        ptxt = f", p/p_target - 1 = {st['pressure'] / p_target - 1:.2g}" if st is not None else ""
        raise ConvergenceError(
            f"make_packing(N={n}, p={p_target:g}, seed={seed_value}) did not converge: {why}; "
            f"{steps_total} FIRE steps, residual {res:.3g} (tolerance {tolerance:g}){ptxt}")

    rattler = st["rattler"]
    n_prime = int(np.count_nonzero(~rattler))
    keep = st["keep"]
    m = int(np.count_nonzero(keep))
    if n_prime == 0 or m < DIM * n_prime - DIM + 1:
        raise UnjammedError(
            f"N={n}, p={p_target:g}, seed={seed_value}: the minimised state is not jammed "
            f"({n_prime} non-rattlers, {m} contacts < isostatic minimum "
            f"{DIM * n_prime - DIM + 1})")
    contacts = np.stack([st["ci"][keep], st["cj"][keep]], axis=1).astype(np.int64)
    z = 2.0 * m / n_prime
    meta = {
        "distribution": distribution,
        **dist_meta,
        "target_pressure": p_target,
        "z": z,
        "delta_z": z - 2 * DIM,
        "z_iso": z_isostatic(n_prime),
        "n_rattlers": int(n - n_prime),
        "n_contacts": m,
        "pressure_control": PRESSURE_CONTROL,
        "tolerance": tolerance,
        "residual_floor": float(_floor(box, st["fmean"])),
        "newton_iterations": int(n_newton),
    }
    packing = Packing(
        position=position, radius=radius, box_length=float(box), pressure=st["pressure"],
        phi=float(np.pi * np.sum(radius ** 2) / box ** 2), contacts=contacts,
        rattler=rattler, seed=seed_value, n_iterations=int(steps_total),
        residual=float(st["residual"]), meta=meta)
    logger.info("packing N=%d p=%.3g: phi=%.6f z=%.4f rattlers=%d residual=%.2e, "
                "%d FIRE steps, %d Newton", n, packing.pressure, packing.phi, z, n - n_prime,
                packing.residual, steps_total, n_newton)
    return packing
