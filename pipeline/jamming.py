"""The jamming protocol: :func:`pipeline.jamming.make_packing` (the packings of paper sec. II and III).

Method
------
:func:`make_packing` minimises the enthalpy H = U + p L^d (L^2 for disks), U the elastic
energy of the disks (eqn:V with k = 1, summed over the overlaps: harmonic,
V = (k/2) delta^2, by default; V = (k / alpha) delta^alpha for another
``contact_exponent`` alpha, 5/2 for Hertzian disks, issue 26), with
the box log-strain eps (L = L_ref e^eps) as an extra degree of freedom, so
that one minimisation reaches force balance *and* the target pressure
(-dH/d eps = d L^d (p - p_target)). The bulk modulus stays finite at
jamming, so the box mode is stiff and converges as fast as the particles,
and no sequence of separate minimisations at fixed packing fraction (with
re-jamming and unjamming between them) is needed. The steps, each a
function of this module:

1. :func:`initial_state`: radii from :func:`sample_radii`, random positions
   at phi = 0.86 (an infinite-temperature quench, O'Hern et al. 2003),
   disks numbered along rows of cells (memory locality of the force loop).
2. FIRE stages: FIRE 2.0 (Guenole et al., Comp. Mat. Sci. 175, 109584
   (2020), their parameters; semi-implicit Euler, half step back on P <= 0)
   on the enthalpy, :func:`kernels.jamming.fire_minimize`, with Verlet lists
   built from a cell list (O(N) per force evaluation). Below p = 1e-2 the
   target is approached down a ladder of pressures
   (:func:`pressure_ladder`, a factor 10^(1/2) per stage), each stage
   relaxed to the protocol's rung residual (1e-3, ``FIRE_HANDOVER``) from
   the previous one. Each stage is one FIRE
   minimisation run as chunked kernel calls that carry FIRE's state over,
   so that ``progress`` is called every ~0.2 s (the parallel kernel carries
   its Verlet list over too, so its chunks are bit for bit one call). From N = ``PARALLEL_MIN_N``
   on the kernel runs in parallel over Numba's threads
   (:func:`kernels.jamming.fire_minimize_parallel`: forces gathered per
   particle, sums per fixed block of particles, so the packing does not
   depend on the number of threads; :func:`fire_kernel`), with the thread
   count of each call chosen from the measured speed of the calls
   (:class:`ThreadChoice`: with another process on a core, two threads are
   slower than one).
3. Newton polish of the enthalpy over the non-rattlers and the box
   log-strain: the sparse Hessian (the stiffness of eqn:V with its
   pre-stress term, bordered by the box row, :func:`enthalpy_system`), one
   particle pinned to remove the translations, a SuperLU solve (from
   ``LINALG_NEWTON_MIN_N`` on :func:`pipeline.linalg.factorize`); quadratic
   convergence to the round-off floor.
4. Rattler release: before Newton, and after every trial step, each rattler
   that still carries a force is moved, non-rattlers fixed, to the nearest
   spot where it overlaps nothing (:func:`free_spot`). A disk left with one
   contact at near-zero overlap is otherwise squeezed between two nearly
   collinear contacts: a saddle (transverse stiffness -f/r < 0) that FIRE
   leaves only at the rate of its tiny net force, and which held as a fixed
   wall would keep Newton's residual above its push.
5. Pressure control at the target: FIRE relaxes to the protocol's first
   hand-over residual min(1e-3, 1e-2 sqrt(p)); if Newton fails from there
   (contact changes, no decrease: its basin shrinks near jamming and with
   N), FIRE continues from its last state to a hand-over residual 10x
   tighter and Newton is retried, down to 1/10 of the tolerance; a FIRE
   state that already meets the criterion is accepted as it is (loaded
   rattler clusters in a cage FIRE is still opening, whose forces vanish
   only in the limit). Continuations get at most as many FIRE steps as were
   spent so far. A failure raises ConvergenceError saying which of these
   stopped it.

Measured costs and the evidence for these choices (ladder spacing,
hand-over residuals, rattler release) are in
``results/benchmarks/packing_notes.md`` and ``results/benchmarks/packing.json``.

Protocols
---------
A jammed ensemble depends on its preparation history, so the parameters of
steps 2 and 5 form a named :class:`Protocol` (``PROTOCOLS``), recorded in
``Packing.meta["protocol"]`` and ``meta["protocol_parameters"]``:

* ``"ladder"`` (the default for disks, issue 22): the same parameters at every N and
  on any number of threads: rungs relaxed to 1e-3, the first hand-over
  min(1e-3, 1e-2 sqrt(p)), then 10x tighter after each failed polish;
* ``"fire"``: the protocol before issue 22, kept as the baseline, whose
  rungs are relaxed to 1e-2 only from N = ``LOOSE_RUNG_MIN_N`` = 16384 on
  and whose first hand-over is multiplied by min(1, 1024 / N). Up to
  N = 1024 it is ``"ladder"``; below N = 8192 its packings are bit for bit
  those of the code before issue 22;
* ``"ladder-stable"`` (issue 26, the default for spheres): ``"ladder"`` with FIRE's time step for
  spheres inside the stability limit of their stiffest contacts
  (``Protocol.sphere_fire_dt`` = 0.035 instead of 0.05: 3-4x fewer FIRE
  steps); disks get ``"ladder"``'s packings bit for bit.

``"fire"`` and ``"ladder"`` are compared as ensembles (Delta z, phi, G0) in
``results/benchmarks/protocol_ensemble.json``, ``"ladder"`` and
``"ladder-stable"`` for spheres in ``protocol_ensemble_spheres.json``. A protocol whose parameters
change must get a new name: a study's task keys hash the name, not the
parameters. The choice of FIRE kernel (serial below ``PARALLEL_MIN_N``) and
of Newton's factorisation (``LINALG_NEWTON_MIN_N``) change the round-off of
the trajectory, not the protocol.

Convergence criterion and round-off floor
-----------------------------------------
Converged means ``residual = max_i |F_i| / <f> < tolerance`` over the
non-rattlers (``<f>`` the mean contact force among them) and
``|p / p_target - 1| < pressure_tolerance``. Positions are float64 in
[0, L), so each coordinate is only resolved to ulp(L) ~ 2.2e-16 L, which
puts a floor of order eps_64 L k / <f> ~ eps_64 L / p on any residual
computed from stored positions. The requested tolerance is therefore
clamped to ``max(tolerance, floor)`` with ``floor = 8 eps_64 L / <f>``
(recorded in ``meta["residual_floor"]``).

Dimension
---------
The counts and rules that depend on d (the isostatic minimum, Delta z, the
packing fraction, the enthalpy's box terms d p L^d and d^2 p L^d, the
rattler threshold d + 1) are asked of :mod:`pipeline.dimension`.
``make_packing(..., dim=3)`` makes spheres in a periodic cube (issue 26)
with the same protocol, every step above and every parameter of
:class:`Protocol` (and ``INITIAL_PHI``, ``SKIN``, the ladder) the
same as for disks, so that the two ensembles are prepared alike, except
FIRE's time step under the default ``"ladder-stable"`` (0.035 instead of
``FIRE_DT``: a sphere's stiffest contacts make 0.05 unstable; ``"ladder"``
keeps 0.05 for spheres too) (step 6
below is added for spheres, and their ``meta["protocol_parameters"]`` say
so: ``saddle_step``, ``first_settle_budget``): the initial state is random
in a cube at phi = 0.86 (an infinite-temperature start well above
phi_c ~ 0.64, which the first FIRE stage decompresses);
FIRE is :func:`kernels.jamming3d.fire_minimize` (serial at every N: no
parallel 3D kernel yet, which changes the time, not the protocol); the
Newton polish is the same bordered enthalpy Hessian in d = 3
(:func:`enthalpy_system`); the rattler release frees spheres with
:func:`free_spot_3d`. One step is added for spheres:

6. Saddles: Newton converges to the stationary point nearest its start,
   and near jamming a hand-over can lie near a saddle of the enthalpy (an
   extended pre-stress instability of order -p: 1 in 44 sphere packings of
   N <= 200 at p = 1e-2 ... 1e-6 before this step, none of 48 packings of
   disks). After every converged polish the inertia of the enthalpy Hessian
   counts its negative eigenvalues (one SuperLU factorisation); at a saddle
   the particles and the box are moved ``SADDLE_STEP`` of the smallest radius
   along the most negative mode and step 5 goes on (FIRE to the hand-over,
   Newton), counted in ``meta["saddle_escapes"]``. The state returned is
   checked once more (``meta["stability_check"]``) and refused
   (ConvergenceError) if it is still a saddle. Near a saddle FIRE also
   slows down (its residual can even grow: 4 of 48 sphere packings at
   N <= 200, p <= 1e-5 spent every FIRE step of ``max_steps`` short of the
   hand-over), so for spheres the first FIRE stage at the target gets the
   budget of a continuation too (at most the steps spent so far, at least
   ``CONTINUATION_STEPS``), after which Newton and this step are tried
   as after any continuation.

What stays for disks only: the parallel kernel and
:class:`ThreadChoice`. The FIRE kernels of :mod:`kernels.jamming` are those
of disks, unchanged, so that d = 2 stays bit for bit what it was.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import time
from typing import NamedTuple

import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from kernels import jamming as _jm
from kernels import jamming3d as _jm3
from pipeline import jamming_checkpoint, names
from pipeline.dimension import DIM, dimension
from pipeline.errors import ConvergenceError, InputError, SolverError, UnjammedError
from pipeline.linalg import factorize
from pipeline.packing import (
    CONTACT_EXPONENT,
    ContactState,
    Packing,
    check_contact_exponent,
    contact_state,
    contact_stiffness,
    residual_floor,
)

logger = logging.getLogger(__name__)

#: radii of the bidisperse mixture (ratio 1.4)
BIDISPERSE_RADII = (0.5, 0.7)
#: mean radius of the polydisperse mixture
POLYDISPERSE_MEAN_RADIUS = 0.5
#: size distributions :func:`sample_radii` knows
DISTRIBUTIONS = ("bidisperse", "polydisperse")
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
#: the "fire" protocol only: from this N on the ladder's rungs are relaxed to LOOSE_RUNG_RESIDUAL
#: (:meth:`Protocol.rung_residual_at`)
LOOSE_RUNG_MIN_N = 16384
LOOSE_RUNG_RESIDUAL = 1e-2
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
#: Newton iterations of one polish
NEWTON_MAX_ITER = 12
#: spheres (step 6): the step down from a saddle of the enthalpy, in units of the smallest radius (the
#: largest particle displacement along the negative mode); a step of the order of the overlaps
#: (0.1 <delta>) is too small: FIRE meets its hand-over there at once and Newton returns to the saddle
SADDLE_STEP = 1e-3
#: FIRE steps x particles per kernel call (~0.2 s of work; see ``_fire_stage``)
FIRE_CHUNK_WORK = 8_000_000
#: minimum FIRE steps per kernel call
FIRE_CHUNK_MIN = 200
#: from this N on FIRE runs in parallel (:func:`fire_kernel`); below, starting the parallel
#: loops costs more than they gain (results/benchmarks/packing_notes.md)
PARALLEL_MIN_N = 8192
#: from this N on Newton's enthalpy Hessian is factorised through :func:`pipeline.linalg.factorize`
#: (sparse Cholesky where a backend is installed; it is positive definite at a stable packing:
#: N = 65536 ~1.0 s PARDISO, ~0.7 s cvxopt, against ~3 s for the pivoting ``splu`` below it, a
#: polish makes ~7); below, ``splu`` as before, so those packings stay bit for bit
LINALG_NEWTON_MIN_N = 8192
#: the parallel kernel's thread count is re-measured every this many chunks at first
#: (:class:`ThreadChoice`; the interval doubles up to THREAD_PROBE_MAX while the choice holds)
THREAD_PROBE_EVERY = 2
THREAD_PROBE_MAX = 256
#: a probe of the other thread count runs 1/THREAD_PROBE_FRACTION of a chunk (at least THREAD_PROBE_MIN steps)
THREAD_PROBE_FRACTION = 8
THREAD_PROBE_MIN = 16
#: a thread count replaces the current one only if its chunks are this much faster per step
THREAD_SWITCH_GAIN = 1.15


# --------------------------------------------------------------------------- protocols
@dataclasses.dataclass(frozen=True)
class Protocol:
    """A jamming protocol: the parameters of the ladder, the FIRE stages and the Newton hand-over.

    Every protocol minimises the enthalpy from the same random initial state
    (:func:`initial_state`) down the same pressure ladder (:func:`pressure_ladder`)
    to the same convergence criterion; they differ in how far each stage is relaxed
    before the next, i.e. in the preparation history of the packing.

    Attributes
    ----------
    name : str
        The key in ``PROTOCOLS``, recorded in ``Packing.meta["protocol"]``.
    rung_residual : float
        FIRE residual ``max_i |F_i| / <f>`` to which each rung above the target is relaxed.
    handover : float
        First Newton hand-over residual at the target p: ``min(handover, handover_sqrt_p sqrt(p))``,
        then 10x tighter after each failed polish (step 5 of the module docstring).
    handover_sqrt_p : float
    loose_rung_min_n : int or None
        ``"fire"`` only (today's protocol, kept as the baseline): from this N on the rungs
        are relaxed to ``loose_rung_residual`` instead.
    loose_rung_residual : float or None
    handover_reference_n : int or None
        ``"fire"`` only: the first hand-over residual is multiplied by
        ``min(1, handover_reference_n / N)``.
    sphere_fire_dt : float or None
        ``"ladder-stable"`` only: FIRE's time step for spheres (d = 3) instead of ``FIRE_DT``
        (disks keep ``FIRE_DT``). FIRE's largest step is 10 dt; with ``FIRE_DT`` = 0.05 that is
        0.5, and a sphere's stiffest mode (unit mass, up to ~12 close neighbours, omega_max ~
        sqrt(2 z_max k / m) ~ 5) then has omega_max dt_max ~ 2.4, beyond the stability limit 2 of
        the semi-implicit Euler step (disks: ~1.7, inside it), so FIRE keeps restarting. 0.035
        puts spheres at the disks' margin (results/benchmarks/packing_notes.md: N = 1000, p = 1e-4,
        seeds 1-2, FIRE steps 235k at 0.05, 65k at 0.025, 61k at 0.035, 1.2M at 0.1; disks at 0.025
        as at 0.05).
    """

    name: str
    rung_residual: float
    handover: float
    handover_sqrt_p: float
    loose_rung_min_n: int | None = None
    loose_rung_residual: float | None = None
    handover_reference_n: int | None = None
    sphere_fire_dt: float | None = None

    def fire_dt_at(self, dim: int) -> float:
        """FIRE's time step in d dimensions (``FIRE_DT`` unless ``sphere_fire_dt`` for spheres)."""
        return self.sphere_fire_dt if dim == 3 and self.sphere_fire_dt is not None else FIRE_DT

    def rung_residual_at(self, n: int) -> float:
        """FIRE residual of the rungs above the target for N disks."""
        if self.loose_rung_min_n is not None and n >= self.loose_rung_min_n:
            return self.loose_rung_residual
        return self.rung_residual

    def handover_at(self, p_target: float, n: int) -> float:
        """FIRE residual at which the first Newton polish at the target is tried."""
        res = min(self.handover, self.handover_sqrt_p * math.sqrt(p_target))
        if self.handover_reference_n is not None:
            res *= min(1.0, self.handover_reference_n / n)
        return res

    def depends_on_n(self) -> bool:
        """True if a parameter changes with N (the ``"fire"`` baseline)."""
        return self.loose_rung_min_n is not None or self.handover_reference_n is not None

    def parameters(self) -> dict:
        """The parameters, as recorded in ``Packing.meta["protocol_parameters"]`` (JSON)."""
        out = {k: v for k, v in dataclasses.asdict(self).items() if k != "name" and v is not None}
        out.update(ladder_top=LADDER_TOP, ladder_factor=10 ** 0.5, fire_dt=FIRE_DT, skin=SKIN,
                   initial_phi=INITIAL_PHI)
        return out


#: the jamming protocols :func:`make_packing` knows
PROTOCOLS = {
    # today's protocol up to issue 22 (the baseline): rungs and hand-over depend on N
    # (looser rungs from 16384 on; a tighter first hand-over above N = 1024,
    # results/benchmarks/packing_notes.md)
    "fire": Protocol("fire", rung_residual=FIRE_HANDOVER, handover=FIRE_HANDOVER, handover_sqrt_p=1e-2,
                     loose_rung_min_n=LOOSE_RUNG_MIN_N, loose_rung_residual=LOOSE_RUNG_RESIDUAL,
                     handover_reference_n=1024),
    # one protocol for every N (issue 22): the rungs of "fire" below 16384 disks, its
    # hand-over at N <= 1024; a larger N's smaller Newton basin is met by the retries of step 5
    "ladder": Protocol("ladder", rung_residual=FIRE_HANDOVER, handover=FIRE_HANDOVER, handover_sqrt_p=1e-2),
    # "ladder" with FIRE inside its stability limit for spheres (sphere_fire_dt); disks: "ladder" bit for bit
    "ladder-stable": Protocol("ladder-stable", rung_residual=FIRE_HANDOVER, handover=FIRE_HANDOVER,
                              handover_sqrt_p=1e-2, sphere_fire_dt=0.035),
}
#: the protocol of :func:`make_packing` unless one is asked for
DEFAULT_PROTOCOL = "ladder"
if tuple(PROTOCOLS) != names.PROTOCOLS or DEFAULT_PROTOCOL != names.DEFAULT_PROTOCOL:  # the one list of names
    raise ImportError(f"pipeline.jamming.PROTOCOLS {tuple(PROTOCOLS)} differ from pipeline.names.PROTOCOLS")


def resolve_protocol(protocol) -> Protocol:
    """The :class:`Protocol` of a name in ``PROTOCOLS`` (or a Protocol itself).

    Raises
    ------
    InputError
        For an unknown name.
    """
    if isinstance(protocol, Protocol):
        return protocol
    if protocol not in PROTOCOLS:
        raise InputError(f"unknown jamming protocol {protocol!r} (expected one of {', '.join(PROTOCOLS)})")
    return PROTOCOLS[protocol]


class ThreadChoice:
    """The Numba thread count of the parallel FIRE kernel, chosen from the measured wall time of its chunks.

    The parallel kernel's trajectory does not depend on the number of threads
    nor on how a stage is cut into calls (:func:`kernels.jamming.fire_minimize_verlet`),
    so this choice changes the time a packing takes, never the packing. With
    another process on one of the cores, every parallel region waits for the
    descheduled thread, and two threads become slower than one (with GNU
    OpenMP, whose waiting threads spin, 7-12x at N = 16384,
    ``results/benchmarks/packing_contention.json``): the chunks are timed, and
    every ``THREAD_PROBE_EVERY`` chunks (doubling up to ``THREAD_PROBE_MAX``
    while the choice holds) one chunk runs with the other count (all threads
    or one); the faster count per step (by ``THREAD_SWITCH_GAIN``) is kept.
    The first two calls measure both counts. A probe is a short chunk
    (``1 / THREAD_PROBE_FRACTION``): a probe of two threads beside a busy
    core is that much slower than the chunks around it.

    Parameters
    ----------
    most : int
        The largest thread count to use (``numba.get_num_threads()`` when the
        packing starts, at most the CPUs this process may run on).
    """

    def __init__(self, most: int):
        self.most = max(1, int(most))
        self.current = self.most
        self.cost = {}  # thread count -> wall seconds per step of its last chunk
        self.interval = THREAD_PROBE_EVERY
        self.since = 0
        self.log = []  # (threads, steps, wall seconds) of every chunk

    @classmethod
    def for_this_process(cls) -> ThreadChoice:
        """Up to Numba's current thread count and the CPUs of this process's affinity mask."""
        most = numba.get_num_threads()
        if hasattr(os, "sched_getaffinity"):
            most = min(most, len(os.sched_getaffinity(0)))
        return cls(most)

    def plan(self, chunk: int) -> tuple[int, int]:
        """The thread count and the number of steps of the next call (``chunk`` steps unless a probe)."""
        if self.most == 1:
            return 1, chunk
        other = 1 if self.current != 1 else self.most
        short = min(chunk, max(THREAD_PROBE_MIN, chunk // THREAD_PROBE_FRACTION))
        if self.current not in self.cost:
            return self.current, short
        if other not in self.cost or self.since >= self.interval:
            return other, short
        return self.current, chunk

    def record(self, threads: int, steps: int, wall: float) -> None:
        """The wall time of a chunk of ``steps`` steps on ``threads`` threads."""
        self.log.append((threads, steps, wall))
        if steps <= 0 or self.most == 1:
            return
        self.cost[threads] = wall / steps
        if threads == self.current:
            self.since += 1
            return
        # a probe of the other count
        self.since = 0
        if self.cost[threads] * THREAD_SWITCH_GAIN < self.cost.get(self.current, math.inf):
            logger.debug("FIRE: %d threads instead of %d (%.3g against %.3g ms per step)", threads,
                         self.current, 1e3 * self.cost[threads], 1e3 * self.cost.get(self.current, math.nan))
            self.current, self.interval = threads, THREAD_PROBE_EVERY
        else:
            self.interval = min(2 * self.interval, THREAD_PROBE_MAX)

    def summary(self) -> dict:
        """Chunks and steps per thread count (for the packing's log)."""
        out = {}
        for threads, steps, _ in self.log:
            out[threads] = out.get(threads, 0) + steps
        return out


# --------------------------------------------------------------------------- state
@dataclasses.dataclass
class JammingState:
    """The state of the jamming protocol between its steps.

    FIRE works on reference positions in a reference box whose real side is
    ``box_reference * exp(log_strain)``; :meth:`configuration` gives the real
    positions, :meth:`restart_from` makes a real configuration the new
    reference (log-strain 0).

    Attributes
    ----------
    reference : (N, d) float64
        Reference positions y (real positions e^eps y), modified in place by
        the FIRE kernel; its width is the dimension (``dim``).
    radius : (N,) float64
        Disk radii, in the order of ``reference``.
    box_reference : float
        Reference box side L_ref.
    log_strain : float
        Box log-strain eps, L = L_ref e^eps.
    skin : float
        Verlet skin in real units (``SKIN`` mean diameters).
    box_mass : float
        FIRE mass of the box degree of freedom (N).
    fire_steps : int
        FIRE steps so far.
    newton_iterations : int
        Newton iterations so far.
    velocity : (N, d) float64
        FIRE velocities of ``reference`` (carried between the calls of one stage).
    fire_control : (6,) float64
        FIRE's own state between those calls (:func:`kernels.jamming.fire_minimize`).
    verlet : tuple, optional
        The parallel kernel's Verlet list between its calls
        (:func:`kernels.jamming.fire_minimize_verlet`; None: build a new one).
        While it is carried, ``reference`` is wrapped into the box only when the
        list is rebuilt.
    progress : callable, optional
        ``progress(stage, step, residual, pressure)`` (:func:`make_packing`).
    threads : ThreadChoice, optional
        The parallel kernel's thread count per chunk (None: Numba's current count).
    contact_exponent : float
        alpha of the contact law V = (k / alpha) delta^alpha (2: harmonic).
    saddle_escapes : int
        Spheres: the Newton results that were saddles of the enthalpy and were left (step 6).
    fire_dt : float
        FIRE's initial time step (the protocol's :meth:`Protocol.fire_dt_at`).
    checkpoint : PackingCheckpoint, optional
        Where the FIRE stages save the state every so often (:mod:`pipeline.jamming_checkpoint`).
    where : dict
        Where the protocol is: ``{"phase": "decompress", "rung": i}`` or ``{"phase": "settle",
        "attempt": a, "handover": h, "why": ...}`` (what a checkpoint records beside the state).
    resume : dict, optional
        A checkpoint's ``where`` with the stage's ``done`` steps and ``budget``, until the stage it
        names has taken them over (:meth:`take_resume`).
    """

    reference: np.ndarray
    radius: np.ndarray
    box_reference: float
    log_strain: float = 0.0
    skin: float = 0.0
    box_mass: float = 1.0
    fire_steps: int = 0
    newton_iterations: int = 0
    velocity: np.ndarray | None = None
    fire_control: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(6))
    progress: object = None
    verlet: tuple | None = None
    threads: ThreadChoice | None = None
    contact_exponent: float = CONTACT_EXPONENT
    saddle_escapes: int = 0
    fire_dt: float = FIRE_DT
    checkpoint: object = None
    where: dict = dataclasses.field(default_factory=dict)
    resume: dict | None = None

    def __post_init__(self):
        if self.velocity is None:
            self.velocity = np.zeros_like(self.reference)

    def report(self, stage: str, step: int, residual: float, pressure: float) -> None:
        """Call the ``progress`` callable of :func:`make_packing`, if any."""
        if self.progress is not None:
            self.progress(stage, int(step), float(residual), float(pressure))

    @property
    def n_particles(self) -> int:
        """Number of disks N."""
        return int(self.radius.shape[0])

    @property
    def dim(self) -> int:
        """The dimension d, the width of ``reference`` (2: disks, 3: spheres)."""
        return int(self.reference.shape[1])

    def configuration(self):
        """Real positions (wrapped into [0, L)) and box side L of the current state."""
        scale = math.exp(self.log_strain)
        box = self.box_reference * scale
        return _wrap(self.reference * scale, box), box

    def resumes(self, phase: str) -> dict | None:
        """The checkpoint's ``where`` if the run resumes in ``phase`` (``"decompress"`` or ``"settle"``)."""
        return self.resume if self.resume is not None and self.resume["phase"] == phase else None

    def take_resume(self):
        """``(done, budget)`` of the stage a checkpoint was saved in (once), else None."""
        if self.resume is None:
            return None
        resume, self.resume = self.resume, None
        return int(resume["done"]), int(resume["budget"])

    def restart_from(self, position: np.ndarray, box_length: float) -> None:
        """Make ``position`` in a box of side ``box_length`` the new reference state."""
        self.box_reference = box_length
        self.log_strain = 0.0
        self.reference[:, :] = position
        self.verlet = None


class _Polish(NamedTuple):
    """Result of :func:`_newton_polish`."""

    position: np.ndarray
    box_length: float
    state: ContactState
    converged: bool
    iterations: int | None
    reason: str


class _Outcome(NamedTuple):
    """Result of :func:`_settle_at_target`: the last configuration and why it is not converged."""

    position: np.ndarray | None
    box_length: float | None
    state: ContactState | None
    converged: bool
    why: str
    stage: str = ""  # the stage that stopped: "decompress", "settle" (FIRE at the target) or "newton"


# --------------------------------------------------------------------------- set-up
def sample_radii(n: int, distribution: str, polydispersity: float, rng: np.random.Generator):
    """Disk radii of a size distribution (paper sec. II: bidisperse or weakly polydisperse).

    ``"bidisperse"``: N // 2 disks of radius 0.5 and the rest 0.7 (ratio
    1.4), shuffled. ``"polydisperse"``: radii uniform on
    [rho_m (1 - w/2), rho_m (1 + w/2)], rho_m = 0.5, w = ``polydispersity``.

    Parameters
    ----------
    n : int
        Number of disks N.
    distribution : {"bidisperse", "polydisperse"}
    polydispersity : float
        Relative full width w (polydisperse only).
    rng : numpy.random.Generator
        Source of the shuffle (bidisperse) or the radii (polydisperse).

    Returns
    -------
    radius : (N,) float64
    meta : dict
        ``radius_ratio`` and the parameters of the distribution, recorded in
        ``Packing.meta``.

    Raises
    ------
    InputError
        For an unknown distribution.

    Examples
    --------
    >>> radius, meta = sample_radii(4, "bidisperse", 0.2, np.random.default_rng(0))
    >>> sorted(radius.tolist()), meta["radius_ratio"]
    ([0.5, 0.5, 0.7, 0.7], 1.4)
    """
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


def initial_state(n: int, *, seed: int, distribution: str = "bidisperse",
                  polydispersity: float = 0.2, dim: int = DIM):
    """The random initial state :func:`make_packing` starts from (step 1 of the module docstring).

    Radii from :func:`sample_radii`, then uniform random positions in a box
    (a cube in d = 3) at packing fraction ``INITIAL_PHI``, both drawn from
    ``numpy.random.default_rng(SeedSequence(seed))``; the particles are then
    numbered along rows of cells (x fastest, then y, then z). The arguments
    are those of :func:`make_packing` and are not validated again.

    Parameters
    ----------
    n : int
    seed : int
    distribution : {"bidisperse", "polydisperse"}
    polydispersity : float
    dim : int
        The dimension d (2: disks, 3: spheres).

    Returns
    -------
    state : JammingState
        Log-strain 0, no steps yet.
    meta : dict
        The size distribution's record (:func:`sample_radii`).

    Raises
    ------
    InputError
        If the box would be too narrow for the minimum image convention.

    Examples
    --------
    >>> state, meta = initial_state(64, seed=1)
    >>> state.reference.shape, round(float(np.pi * np.sum(state.radius ** 2)) / state.box_reference ** 2, 2)
    ((64, 2), 0.86)
    """
    dim = dimension(dim)
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    radius, meta = sample_radii(n, distribution, polydispersity, rng)
    box0 = dim.side_of_volume(dim.particle_volume(radius) / INITIAL_PHI)
    if 2.0 * radius.max() + SKIN >= 0.5 * box0 * 0.9:
        raise InputError(f"N = {n} is too small for the minimum image convention at this "
                         "size distribution (the box would be narrower than two diameters)")
    y = rng.random((n, dim.d)) * box0
    # number the particles along rows of cells (memory locality of the force loop)
    width = box0 / max(1, int(box0 / (4.0 * radius.max())))
    cell = np.floor(y / width).astype(np.int64)
    order = np.lexsort((y[:, 0], cell[:, 1])) if dim.d == 2 else np.lexsort((y[:, 0], cell[:, 1], cell[:, 2]))
    y = np.ascontiguousarray(y[order])
    radius = np.ascontiguousarray(radius[order])
    mean_diam = 2.0 * float(np.mean(radius))
    state = JammingState(reference=y, radius=radius, box_reference=box0, log_strain=0.0,
                         skin=SKIN * mean_diam, box_mass=float(n))
    return state, meta


def pressure_ladder(p_target: float) -> list[float]:
    """Pressures of the FIRE stages: half decades from ``LADDER_TOP`` down to the target.

    Parameters
    ----------
    p_target : float

    Returns
    -------
    list of float
        Ends with ``p_target``; a stage within a quarter decade of it is left out.

    Examples
    --------
    >>> [f"{p:.3g}" for p in pressure_ladder(1e-3)]
    ['0.01', '0.00316', '0.001']
    >>> pressure_ladder(0.05)
    [0.05]
    """
    ladder = []
    k = 0
    while LADDER_TOP * 10 ** (-k / 2) > p_target * 10 ** 0.25:
        ladder.append(LADDER_TOP * 10 ** (-k / 2))
        k += 1
    ladder.append(p_target)
    return ladder


# --------------------------------------------------------------------------- steps
def _wrap(position: np.ndarray, box: float) -> np.ndarray:
    """``np.mod`` into [0, box), with the rounding of tiny negatives to ``box`` undone."""
    position = np.mod(position, box)
    position[position >= box] = 0.0
    return position


def fire_kernel(n: int, dim: int = DIM):
    """The FIRE kernel of N disks: the parallel one from ``PARALLEL_MIN_N`` on, else the serial one.

    :func:`kernels.jamming.fire_minimize_parallel` gives the same trajectory
    with any number of threads, but not the serial kernel's (its sums are
    ordered differently), so a packing depends on N and the seed only.
    Spheres (``dim = 3``) have the serial :func:`kernels.jamming3d.fire_minimize`
    at every N (no parallel 3D kernel is written yet).
    """
    if dim == 3:
        return _jm3.fire_minimize
    return _jm.fire_minimize_parallel if n >= PARALLEL_MIN_N else _jm.fire_minimize


def _fire_stage(state: JammingState, p_goal: float, ftol: float, ptol: float, budget: int,
                stage: str = "fire"):
    """FIRE 2.0 on the enthalpy at ``p_goal`` until residual < ftol and ``|p / p_goal - 1| < ptol``.

    One fresh FIRE minimisation, run as kernel calls of ``FIRE_CHUNK_WORK / N``
    steps (at least ``FIRE_CHUNK_MIN``) that carry FIRE's velocities and
    controls over, so that ``state.progress`` is told every ~0.2 s; the
    chunking is the same with or without a progress callable. The parallel
    kernel also carries its Verlet list over, so that there the chunks make
    the same trajectory as one call; the serial kernel builds a new list per
    call (kept: the packings below ``PARALLEL_MIN_N`` stay bit for bit).  Updates
    ``state`` (reference positions, log-strain, step count); returns the
    kernel's (status, residual). With ``state.checkpoint`` the state is saved
    between two calls every so often, and the stage a checkpoint was saved in
    goes on from its calls (``state.resume``), so that the calls are those of
    an uninterrupted run.
    """
    chunk = max(FIRE_CHUNK_MIN, FIRE_CHUNK_WORK // state.n_particles)
    kernel = fire_kernel(state.n_particles, state.dim)
    # the parallel kernel carries its Verlet list from call to call (and stage to stage):
    # a fresh list per chunk (serial, ~30 ms at N = 65536) cost ~12% of a chunk's time on
    # two threads, and with the list carried the chunks are bit for bit one call
    carry = kernel is _jm.fire_minimize_parallel
    resumed = state.take_resume()
    if resumed is None:
        state.fire_control[1] = 0.0  # dt = 0: a fresh start
        done = 0
    else:  # the stage of a checkpoint: its FIRE controls, steps done and budget
        done, budget = resumed
    while True:
        size, threads = chunk, None
        if carry and state.threads is not None:
            # the thread count and the chunk size change the time, not the trajectory (ThreadChoice)
            threads, size = state.threads.plan(chunk)
        args = (state.reference, state.radius, state.box_reference, state.log_strain, p_goal, True,
                state.box_mass, ftol, ptol, state.fire_dt, min(size, budget - done), state.skin, state.velocity,
                state.fire_control)
        exponent = float(state.contact_exponent)  # the kernels' last argument (harmonic arithmetic at 2.0)
        if carry:
            if state.verlet is None:
                state.verlet = _jm.no_verlet_list()
            if threads is not None:
                numba.set_num_threads(threads)
            start = time.perf_counter()
            log_strain, steps, status, ratio, pressure, _, state.verlet = _jm.fire_minimize_verlet(
                *args, state.verlet, exponent)
            if threads is not None:
                state.threads.record(threads, steps, time.perf_counter() - start)
        else:
            log_strain, steps, status, ratio, pressure, _ = kernel(*args, exponent)
        state.log_strain = log_strain
        state.fire_steps += steps
        done += steps
        state.report(stage, state.fire_steps, ratio, pressure)
        if status != _jm.STATUS_MAX_STEPS or done >= budget:
            break
        if state.checkpoint is not None and state.checkpoint.due():
            state.checkpoint.save(state, {**state.where, "done": done, "budget": budget})
    if status == _jm.STATUS_BOX_TOO_SMALL:
        raise InputError(f"N = {state.n_particles}: the box became too small for the minimum image "
                         "convention")
    return status, ratio


def free_spot(q: int, position: np.ndarray, radius: np.ndarray, box: float):
    """Nearest position of disk ``q`` where it overlaps no other disk (others fixed).

    Candidates: the current position, its projection onto the exclusion
    circle of each nearby disk (radially out of an overlap), and the two
    intersections of every pair of exclusion circles (radius rho_q + rho_j,
    slightly enlarged by ``RATTLER_GAP``) of nearby disks. The intersections
    are what frees a disk squeezed between two nearly collinear contacts, a
    saddle that steepest descent (and FIRE) leaves only at the rate of its
    tiny negative transverse stiffness -f/r. Moves are limited to rho_q.

    Parameters
    ----------
    q : int
        The disk to move.
    position : (N, 2) float64
        Positions in [0, box).
    radius : (N,) float64
    box : float

    Returns
    -------
    (d,) float64 or None
        The new position of disk ``q`` (not wrapped), or None if every
        candidate overlaps.

    Spheres (``position`` of width 3) are freed by :func:`free_spot_3d`.
    """
    if position.shape[1] == 3:
        return free_spot_3d(q, position, radius, box)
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


def free_spot_3d(q: int, position: np.ndarray, radius: np.ndarray, box: float):
    """:func:`free_spot` for spheres: the nearest position of sphere ``q`` where it overlaps nothing.

    The candidates of the 2D geometry, one dimension up: the current
    position; its radial projection out of the exclusion sphere (radius
    rho_q + rho_j, enlarged by ``RATTLER_GAP``) of each nearby sphere; on the
    intersection circle of every pair of exclusion spheres, its point
    nearest the current position; and the two intersection points of every
    triple. A rattler has at most three contacts; squeezed between two nearly
    collinear ones, or three nearly coplanar ones, it sits at a saddle that
    FIRE leaves only at the rate of its tiny net force (the 2D case), and
    the nearest free spot lies on such a circle or at such a point. Moves are
    limited to rho_q.

    Parameters
    ----------
    q : int
    position : (N, 3) float64
        Positions in [0, box).
    radius : (N,) float64
    box : float

    Returns
    -------
    (3,) float64 or None
        The new position (not wrapped), or None if every candidate overlaps.
    """
    rq = radius[q]
    d = position - position[q]
    d -= box * np.round(d / box)
    dist = np.linalg.norm(d, axis=1)
    reach = radius + rq
    near = np.flatnonzero(dist < reach + 2.0 * rq)
    near = near[near != q]
    a, r = d[near], reach[near] * (1.0 + RATTLER_GAP)
    rd = dist[near]
    cand = [np.zeros((1, 3))]
    pos = rd > 0
    if np.any(pos):
        cand.append(a[pos] - a[pos] / rd[pos][:, None] * r[pos][:, None])
    close = np.flatnonzero(rd < r + rq)
    if close.shape[0] >= 2:
        cand += _sphere_pair_candidates(a, r, close)
    if close.shape[0] >= 3:
        cand += _sphere_triple_candidates(a, r, close)
    cand = np.concatenate(cand)
    cand = cand[np.linalg.norm(cand, axis=1) < rq]
    gap = np.linalg.norm(cand[:, None, :] - a[None, :, :], axis=2) - reach[near][None, :]
    free = np.all(gap > 0.0, axis=1) if near.shape[0] else np.ones(cand.shape[0], bool)
    if not np.any(free):
        return None
    cand = cand[free]
    return position[q] + cand[np.argmin(np.linalg.norm(cand, axis=1))]


def _sphere_pair_candidates(a, r, close):
    """On each intersection circle of two exclusion spheres (centres ``a``, radii ``r``), the point nearest 0."""
    j, k = np.triu_indices(close.shape[0], 1)
    j, k = close[j], close[k]
    c = a[k] - a[j]
    cc = np.linalg.norm(c, axis=1)
    ok = (cc > 0) & (cc < r[j] + r[k]) & (cc > np.abs(r[j] - r[k]))
    j, k, c, cc = j[ok], k[ok], c[ok], cc[ok]
    if not j.size:
        return []
    e = c / cc[:, None]
    s = (r[j] ** 2 - r[k] ** 2 + cc ** 2) / (2.0 * cc)
    h = np.sqrt(np.maximum(r[j] ** 2 - s ** 2, 0.0))
    mid = a[j] + s[:, None] * e
    # the direction in the circle's plane towards the origin (any in-plane direction if 0 is on the axis)
    w = -mid - np.sum(-mid * e, axis=1)[:, None] * e
    wn = np.linalg.norm(w, axis=1)
    axis = np.where(np.abs(e[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    fallback = np.cross(e, axis)
    fallback /= np.linalg.norm(fallback, axis=1)[:, None]
    u = np.where((wn > 0)[:, None], w / np.where(wn > 0, wn, 1.0)[:, None], fallback)
    return [mid + h[:, None] * u]


def _sphere_triple_candidates(a, r, close):
    """The two intersection points of every triple of exclusion spheres (trilateration)."""
    m = close.shape[0]
    idx = np.array([(x, y, z) for x in range(m) for y in range(x + 1, m) for z in range(y + 1, m)],
                   dtype=np.int64).reshape(-1, 3)
    j, k, l3 = close[idx[:, 0]], close[idx[:, 1]], close[idx[:, 2]]
    pk, pl = a[k] - a[j], a[l3] - a[j]
    dk = np.linalg.norm(pk, axis=1)
    ok = dk > 0
    ex = pk / np.where(ok, dk, 1.0)[:, None]
    i_ = np.sum(ex * pl, axis=1)
    ey = pl - i_[:, None] * ex
    ny = np.linalg.norm(ey, axis=1)
    ok &= ny > 1e-12 * np.maximum(dk, 1.0)  # three centres on a line: no pair of points
    ey /= np.where(ok, ny, 1.0)[:, None]
    ez = np.cross(ex, ey)
    jy = np.sum(ey * pl, axis=1)
    x = (r[j] ** 2 - r[k] ** 2 + dk ** 2) / (2.0 * np.where(ok, dk, 1.0))
    y = (r[j] ** 2 - r[l3] ** 2 + i_ ** 2 + jy ** 2) / (2.0 * np.where(ok, jy, 1.0)) - i_ * x / np.where(ok, jy, 1.0)
    z2 = r[j] ** 2 - x ** 2 - y ** 2
    ok &= z2 >= 0
    if not np.any(ok):
        return []
    z = np.sqrt(np.where(ok, z2, 0.0))
    base = a[j] + x[:, None] * ex + y[:, None] * ey
    return [(base + z[:, None] * ez)[ok], (base - z[:, None] * ez)[ok]]


def _release_rattlers(position, radius, box, st=None, max_iter=40, contact_exponent=CONTACT_EXPONENT):
    """Move rattlers (non-rattlers fixed) until they carry no force (step 4).

    Each loaded rattler is moved to the nearest position where it overlaps
    no other disk (:func:`free_spot`, spheres :func:`free_spot_3d`); a rattler has fewer than d + 1 contacts,
    so in an energy minimum it carries no force and such a spot is what
    the minimisation would reach (a disk that truly cannot be freed would
    keep >= 3 contacts). If no free spot exists it is displaced by twice its
    net force (with k = 1 this turns the overlap of a single contact into an
    equal gap; a Hertzian force delta^(3/2) is smaller, and so is the step),
    every third step by its net force only (a steepest-descent step of
    length 1/k). Stops when no rattler carries a force above
    ``RATTLER_EPS`` * 1e-6 of the mean contact force, when the largest
    rattler force has not halved in 7 steps (a cluster of rattlers jammed in
    a cage that FIRE has not yet opened enough), or after ``max_iter`` steps.
    Returns the new (position, ContactState), forces of ``contact_exponent``.
    """
    if st is None:
        st = contact_state(position, radius, box, contact_exponent)
    best, stale = math.inf, 0
    for it in range(max_iter):
        load = np.sum(st.net_force ** 2, axis=1)
        loaded = st.rattler & (load > 0)
        if not np.any(loaded):
            break
        worst = np.sqrt(load[loaded].max())
        if st.mean_force > 0 and worst < 1e-6 * RATTLER_EPS * st.mean_force:
            break
        if worst < 0.5 * best:
            best, stale = worst, 0
        else:
            stale += 1
            if stale > 6:  # a stuck cluster: leave it loaded
                break
        position = position.copy()
        for q in np.flatnonzero(loaded):
            spot = free_spot(q, position, radius, box) if stale < 3 else None
            if spot is None:
                # opening steps, with a plain (always stable) step every third one
                factor = 1.0 if it % 3 == 2 else 2.0
                spot = position[q] + factor * st.net_force[q]
            position[q] = spot
        position = _wrap(position, box)
        st = contact_state(position, radius, box, contact_exponent)
    return position, st


def enthalpy_system(st: ContactState, radius: np.ndarray, box: float, p_target: float):
    """Newton's bordered enthalpy Hessian and right-hand side at one configuration (step 3).

    Variables: displacements u_i of the non-rattlers, the first one pinned,
    then the box log-strain eps. The u-u block is the stiffness of eqn:V
    with its pre-stress term, pair blocks k_c n n^T - (f / Delta r)(1 - n n^T)
    (rattlers held fixed); the u-eps column is -F_i - sum_j k_c Delta r_ij n_ij
    and the eps-eps corner sum_c (k_c Delta r_c^2 - f_c Delta r_c) + d^2 p L^d (4 p L^2 for disks).
    The forces f_c = k delta_c^(alpha - 1) and normal stiffnesses
    k_c = (alpha - 1) k delta_c^(alpha - 2) are those of the contact law of
    ``st`` (its ``contact_exponent``); at
    alpha = 2, k_c = k = 1 and the arithmetic is the harmonic one it was.

    The pair blocks are the u-u part of
    :func:`kernels.assembly.stiffness_triplets` with ``prestress=True``
    (tests/test_jamming.py checks that they agree to round-off), evaluated
    here as (1 + g) n n^T - g 1 with g = f / Delta r. The kernel rounds
    n n^T - g t t^T instead; with it the made packings move by ~1e-16 L
    (up to ~1e-13 L), which near jamming changes their G0 by up to ~1e-11
    relative, so the kernel is not used here while packings must stay
    bitwise reproducible.

    Parameters
    ----------
    st : ContactState
        The configuration (:func:`pipeline.packing.contact_state`).
    radius : (N,) float64
    box : float
        Box side L.
    p_target : float

    Returns
    -------
    hessian : scipy.sparse.csc_matrix
        Shape (d (N' - 1) + 1, d (N' - 1) + 1), N' the number of non-rattlers.
    rhs : ndarray
        The generalised forces (F_i of the unpinned non-rattlers, then
        sum_c f_c Delta r_c - d p L^d): Newton's step solves hessian @ step = rhs.
    mi : (N' - 1,) int64
        The particle of each pair of u rows.
    """
    n = radius.shape[0]
    dim = dimension(st.dim)
    d = dim.d
    ci, cj, rij, dist, f = st.i, st.j, st.rij, st.distance, st.force
    harmonic = st.contact_exponent == 2.0
    # normal stiffness k_c per contact (None: k = 1, the harmonic arithmetic kept as it was)
    kc = None if harmonic else contact_stiffness(st.overlap, st.contact_exponent)
    free = np.flatnonzero(~st.rattler)
    index = np.full(n, -1, dtype=np.int64)
    index[free[1:]] = np.arange(free.shape[0] - 1)  # pin free[0]
    ndof = dim.grounded_displacements(free.shape[0]) + 1
    ie = ndof - 1
    nvec = rij / dist[:, None]
    # pair blocks k nn - (f/r)(1 - nn), the same in every d
    g = f / dist
    blocks = (1.0 + g if harmonic else kc + g)[:, None, None] * nvec[:, :, None] * nvec[:, None, :] \
        - g[:, None, None] * np.eye(d)[None]
    rows, cols, vals = [], [], []
    a = index[ci]
    b = index[cj]
    for (p, q, sign) in ((a, a, 1.0), (b, b, 1.0), (a, b, -1.0), (b, a, -1.0)):
        ok = (p >= 0) & (q >= 0)
        if not np.any(ok):
            continue
        for s in range(d):
            for t in range(d):
                rows.append(dim.displacement_index(p[ok], s))
                cols.append(dim.displacement_index(q[ok], t))
                vals.append(sign * blocks[ok, s, t])
    # mixed u-eps: -F_i - sum_j k d_ij n_ij  (n_ij from i to j)
    force = st.net_force
    mixed = -force.copy()
    kd = dist[:, None] * nvec if harmonic else (kc * dist)[:, None] * nvec
    np.add.at(mixed, ci, -kd)
    np.add.at(mixed, cj, kd)
    mi = free[1:]
    nu = ndof - 1
    # H = U + p L^d with L = L_ref e^eps: dH/deps = d p L^d - sum f r, d2H/deps2 = d^2 p L^d + ...
    area = dim.volume_by_products(box)
    kee = np.sum((dist * dist if harmonic else kc * dist * dist) - f * dist) + d * d * p_target * area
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
    rhs[-1] = np.sum(f * dist) - d * p_target * area
    return hess, rhs, mi


def _newton_polish(position, radius, box, p_target, tol, ptol, max_iter=NEWTON_MAX_ITER, report=None,
                   contact_exponent=CONTACT_EXPONENT) -> _Polish:
    """Newton iterations on the enthalpy over non-rattlers and the box log-strain (step 3).

    r_i -> e^eps (r_i + u_i) (rattlers follow the box affinely and are then
    released, :func:`_release_rattlers`). A trial step is damped down to 1/8
    until the merit ``residual + |p / p_target - 1|`` decreases. Forces and
    Hessian of the contact law of ``contact_exponent``.
    """
    position, st = _release_rattlers(position, radius, box, contact_exponent=contact_exponent)
    best = None
    for it in range(max_iter + 1):
        if report is not None:
            report("newton", it, st.residual, st.pressure)
        gp = st.pressure / p_target - 1.0
        tol_eff = max(tol, residual_floor(box, st.mean_force))
        if st.residual < tol_eff and abs(gp) < ptol:
            return _Polish(position, box, st, True, it, "")
        if it == max_iter:
            reason = f"no convergence in {max_iter} Newton iterations"
            break
        if np.all(st.rattler):
            reason = "every particle is a rattler"
            break
        hess, rhs, mi = enthalpy_system(st, radius, box, p_target)
        try:
            step = _enthalpy_step(hess, rhs, position.shape[0])
        except (RuntimeError, SolverError):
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
        merit = st.residual + abs(gp)
        accepted = False
        for damp in (1.0, 0.5, 0.25, 0.125):
            new = position.copy()
            new[mi] += damp * step[:-1].reshape(-1, position.shape[1])
            de = damp * step[-1]
            new_box = box * math.exp(de)
            new = _wrap(new * math.exp(de), new_box)
            new, st_new = _release_rattlers(new, radius, new_box, contact_exponent=contact_exponent)
            merit_new = st_new.residual + abs(st_new.pressure / p_target - 1.0)
            if logger.isEnabledFor(logging.DEBUG):
                _log_trial(it, damp, merit, merit_new, step, st, st_new, new, position, de)
            if merit_new < merit or (st_new.residual < tol_eff and merit_new < 2 * merit):
                accepted = True
                break
        if not accepted:
            logger.debug("Newton: no decrease at iteration %d (merit %.3g)", it, merit)
            reason = (f"no Newton step (damped down to 1/8) decreased residual + pressure error "
                      f"at iteration {it}")
            break
        position, box, st = new, new_box, st_new
        best = it
    return _Polish(position, box, st, False, best, reason)


def _enthalpy_step(hess, rhs, n: int) -> np.ndarray:
    """Newton's step: ``hess @ step = rhs`` (linalg's factorisation from ``LINALG_NEWTON_MIN_N`` on, else splu).

    Raises RuntimeError or SolverError for a singular Hessian.
    """
    if n >= LINALG_NEWTON_MIN_N:
        # a Hessian that is not positive definite is redone by linalg's SuperLU (no pivoting);
        # a bad step from it is caught by the caller like any other
        return factorize(hess, "the enthalpy Hessian", reason="the enthalpy Hessian is singular").solve(rhs)
    lu = spla.splu(hess, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.01, options={"SymmetricMode": True})
    return lu.solve(rhs)


def _log_trial(it, damp, merit, merit_new, step, st, st_new, new, position, de):
    """Debug record of one damped Newton trial step."""
    pairs_old = set(zip(st.i.tolist(), st.j.tolist()))
    pairs_new = set(zip(st_new.i.tolist(), st_new.j.tolist()))
    w = int(np.argmax(np.sum(st_new.net_force ** 2, 1) * ~st_new.rattler))
    logger.debug("Newton it %d damp %g: merit %.3g -> %.3g, |step| %.3g, contacts "
                 "+%d -%d, rattlers %d -> %d, worst %d (was rattler %s, moved %.3g)",
                 it, damp, merit, merit_new, np.abs(step).max(),
                 len(pairs_new - pairs_old), len(pairs_old - pairs_new),
                 st.rattler.sum(), st_new.rattler.sum(), w, st.rattler[w],
                 float(np.abs(new[w] - position[w] * math.exp(de)).max()))


def _decompress(state: JammingState, ladder: list[float], max_steps: int, protocol: Protocol) -> None:
    """FIRE stages down the pressure ladder (all but its last rung, the target; step 2)."""
    ftol = protocol.rung_residual_at(state.n_particles)
    first = 0
    if state.resume is not None:  # a checkpoint: from its rung on, or past the ladder
        resume = state.resumes("decompress")
        first = resume["rung"] if resume is not None else len(ladder)
    for rung, p_goal in enumerate(ladder[:-1]):
        if rung < first:
            continue
        budget = max_steps - state.fire_steps
        if budget <= 0:
            break
        state.where = {"phase": "decompress", "rung": rung}
        _fire_stage(state, p_goal, ftol, 1e-3, budget, "decompress")


def _settle_at_target(state: JammingState, p_target: float, tolerance: float,
                      pressure_tolerance: float, max_steps: int, protocol: Protocol) -> _Outcome:
    """Pressure control at the target: FIRE to the hand-over residual, then Newton (step 5).

    Repeated from Newton's last state with a 10x tighter hand-over residual
    until it converges, the FIRE budget is used up, or the hand-over residual
    is below 1/10 of the tolerance.
    """
    n = state.n_particles
    radius = state.radius
    # Newton's basin shrinks with the soft modes near jamming and at large N
    # (hand-over residuals measured in results/benchmarks/packing_notes.md)
    handover = protocol.handover_at(p_target, n)
    position = box = st = None
    why = f"max_steps={max_steps} FIRE steps used up during the decompression ladder"
    stage = "decompress"
    first = 0
    resume = state.resumes("settle")
    if resume is not None:  # a checkpoint saved in this attempt's FIRE stage
        first, handover, why = resume["attempt"], resume["handover"], resume["why"]
    for attempt in range(first, MAX_ATTEMPTS):
        budget = max_steps - state.fire_steps
        if attempt or state.dim == 3:
            # a FIRE continuation gets at most as many steps as were spent so far (spheres: the first
            # settle too, so that a FIRE slowed near a saddle hands over to Newton and step 6)
            budget = min(budget, max(CONTINUATION_STEPS, state.fire_steps))
        if budget <= 0:
            if attempt:
                why = f"max_steps={max_steps} FIRE steps used up ({why})"
            break
        if resume is not None and attempt == first:
            budget = int(resume["budget"])  # the stage's budget when it began (the text of a failure)
        stage = "settle"
        state.where = {"phase": "settle", "attempt": attempt, "handover": handover, "why": why}
        status, ratio = _fire_stage(state, p_target, handover, min(1e-3, pressure_tolerance / 4), budget,
                                    "settle")
        if status == _jm.STATUS_MAX_STEPS and state.fire_steps >= max_steps:
            why = (f"max_steps={max_steps} FIRE steps used up before FIRE reached the "
                   f"Newton hand-over residual {handover:.1e} (FIRE residual {ratio:.3g})")
            break
        position, box = state.configuration()
        st = contact_state(position, radius, box, state.contact_exponent)
        tol_eff = max(tolerance, residual_floor(box, st.mean_force))
        if st.residual < tol_eff and abs(st.pressure / p_target - 1.0) < pressure_tolerance:
            # FIRE alone got there (every force, rattlers' too, is small)
            logger.debug("attempt %d: FIRE state meets the criterion, no Newton needed", attempt)
            return _Outcome(position, box, st, True, "")
        polish = _newton_polish(position, radius, box, p_target, tolerance, pressure_tolerance,
                                report=state.report, contact_exponent=state.contact_exponent)
        position, box, st = polish.position, polish.box_length, polish.state
        state.newton_iterations += polish.iterations or 0
        if polish.converged and state.dim == 3:
            escape = _saddle_escape(st, radius, position, box, p_target)
            if escape is not None:
                # a saddle (step 6): FIRE goes on downhill from a small step along its negative mode
                logger.debug("attempt %d: Newton reached a saddle; FIRE continues along its negative mode", attempt)
                state.saddle_escapes += 1
                state.restart_from(*escape)
                why = "every Newton polish converged to a saddle of the enthalpy"
                continue
        if polish.converged:
            return _Outcome(position, box, st, True, "")
        stage = "newton"
        stalled = " (FIRE stalled: %d steps with P <= 0)" % _jm.FIRE_N_NEG_MAX \
            if status == _jm.STATUS_STALLED else ""
        if status == _jm.STATUS_MAX_STEPS:
            stalled = f" (FIRE continuation budget of {budget} steps used up)"
        why = (f"the Newton polish failed after {attempt + 1} FIRE + Newton attempts "
               f"(FIRE hand-over residual down to {handover:.1e}{stalled}; last Newton: "
               f"{polish.reason})")
        if handover < 0.1 * tol_eff:
            why += "; FIRE was already asked for 1/10 of the tolerance"
            break
        logger.debug("attempt %d: Newton did not converge (residual %.3g: %s); FIRE to %.1e",
                     attempt, st.residual, polish.reason, handover / 10)
        # continue FIRE from the Newton result
        state.restart_from(position, box)
        handover /= 10.0
    return _Outcome(position, box, st, False, why, stage)


# --------------------------------------------------------------------------- make_packing
def _validate(n, pressure, seed, distribution, polydispersity, tolerance, pressure_tolerance,
              max_steps, dim=DIM):
    """Check make_packing's arguments; return (N, p_target, d)."""
    d = dimension(dim).d  # InputError, one line, for a dim other than 2 or 3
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
    if distribution not in DISTRIBUTIONS:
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
    return int(n), pressure, d


def make_packing(n, pressure, *, seed, distribution="bidisperse", polydispersity=0.2,
                 tolerance=1e-10, pressure_tolerance=0.01, max_steps=None, progress=None,
                 protocol=None, contact_exponent=CONTACT_EXPONENT, dim=DIM, checkpoint=None,
                 checkpoint_every=None) -> Packing:
    """Make a jammed packing of N disks (or spheres, ``dim=3``) at a target pressure (enthalpy FIRE + Newton).

    See the module docstring for the protocol. Deterministic from ``seed``
    (``numpy.random.Generator`` from ``SeedSequence(seed)``) and the protocol:
    the same packing whatever the number of Numba threads (:class:`ThreadChoice`).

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
        Size distribution (:func:`sample_radii`).
    polydispersity : float
        Relative full width w of the flat polydisperse distribution.
    tolerance : float
        Target for ``max_i |F_i| / <f>`` (``<f>`` the mean contact force) over the non-rattlers;
        raised to the round-off floor 8 eps_64 L / <f> if larger.
    pressure_tolerance : float
        Allowed ``|p / p_target - 1|``.
    max_steps : int, optional
        Maximum total number of FIRE steps (default 2000 N + 200000).
    progress : callable, optional
        Called as ``progress(stage, step, residual, pressure)`` every ~0.2 s of
        FIRE work and at every Newton iteration: ``stage`` is
        ``"decompress"`` (the ladder above the target), ``"settle"`` (FIRE at
        the target) or ``"newton"``; ``step`` the FIRE steps so far (Newton:
        the iteration of the current polish); ``residual`` ``max_i |F_i| / <f>``
        and ``pressure`` the virial pressure.  The packing does not depend on
        it.
    protocol : str or Protocol, optional
        The jamming protocol, a key of ``PROTOCOLS``: ``"ladder"`` (the default for
        disks, the same parameters at every N), ``"ladder-stable"`` (the default for
        spheres: the same with a stable FIRE time step for spheres, the same ensemble;
        disks as ``"ladder"``) or ``"fire"`` (the protocol before issue 22,
        whose rungs and first hand-over depend on N; its packings below N = 8192 are
        those of that code bit for bit).
    contact_exponent : float
        alpha of the contact law V = (k / alpha) delta^alpha, in (1, 4]: 2
        (harmonic, the default: the packings of before, bit for bit) or 2.5
        (Hertzian disks). The pressure is in units of k either way.
    dim : {2, 3}
        The dimension: 2 (disks in a periodic square, the default) or 3
        (spheres in a periodic cube, the same protocol; module docstring).
        The record's ``dim`` is the width of its positions. N must be at least
        ~48 in d = 3 (minimum image convention).
    checkpoint : str or Path, optional
        A resume file (:mod:`pipeline.jamming_checkpoint`): the state is saved to it every
        ``checkpoint_every`` seconds of FIRE, and a call with the same arguments and the
        same file starts where the saved run stopped; the packing is the same bit for bit.
        A file of another run (other arguments or jamming code) is ignored with a warning.
        The file is left in place: remove it once the packing is stored.
    checkpoint_every : float, optional
        Seconds of wall time between two saves (default
        :data:`pipeline.jamming_checkpoint.CHECKPOINT_SECONDS`, 60).

    Returns
    -------
    Packing
        With ``meta`` holding distribution, radius_ratio, target_pressure,
        z, delta_z, z_iso, n_rattlers, n_contacts, pressure_control, the
        residual floor, the number of Newton iterations, ``protocol`` (its
        name), ``protocol_parameters`` (JSON of :meth:`Protocol.parameters`)
        and, when it is not 2, ``contact_exponent`` (a record without it is
        harmonic: harmonic packings and their files stay what they were).

    Raises
    ------
    InputError
        For N < 4, non-finite or non-positive pressure, a contact exponent
        outside (1, 4], a dim other than 2 or 3, bad options.
    ConvergenceError
        If FIRE + Newton do not converge; the message names the stage that
        stopped (``decompress``: the ladder, ``settle``: FIRE at the target,
        ``newton``: the polish) and says why (``max_steps`` used up, FIRE
        stalled or out of continuation budget, the reason the last Newton
        polish stopped). No packing out of force balance is returned.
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
    n, p_target, d = _validate(n, pressure, seed, distribution, polydispersity, tolerance,
                               pressure_tolerance, max_steps, dim)
    protocol = resolve_protocol(names.default_protocol(d) if protocol is None else protocol)
    alpha = check_contact_exponent(contact_exponent)
    tolerance = float(tolerance)
    pressure_tolerance = float(pressure_tolerance)
    max_steps = 2000 * n + 200_000 if max_steps is None else int(max_steps)
    if progress is not None and not callable(progress):
        raise InputError(f"progress must be callable, got {type(progress).__name__}")
    state, dist_meta = initial_state(n, seed=seed, distribution=distribution,
                                     polydispersity=polydispersity, dim=d)
    state.progress = progress
    state.contact_exponent = alpha
    state.fire_dt = protocol.fire_dt_at(d)
    state.threads = ThreadChoice.for_this_process() if fire_kernel(n, d) is _jm.fire_minimize_parallel else None
    if checkpoint is not None:
        _attach_checkpoint(state, checkpoint, checkpoint_every, dict(
            n=n, pressure=p_target, seed=int(seed), distribution=distribution, polydispersity=float(polydispersity),
            tolerance=tolerance, pressure_tolerance=pressure_tolerance, max_steps=max_steps, protocol=protocol.name,
            protocol_parameters=protocol.parameters(), contact_exponent=alpha, dim=d,
            chunk=[FIRE_CHUNK_WORK, FIRE_CHUNK_MIN], parallel_min_n=PARALLEL_MIN_N))
    threads_before = numba.get_num_threads()
    try:
        _decompress(state, pressure_ladder(p_target), max_steps, protocol)
        outcome = _settle_at_target(state, p_target, tolerance, pressure_tolerance, max_steps, protocol)
    finally:
        numba.set_num_threads(threads_before)
    if state.threads is not None:
        logger.debug("parallel FIRE steps by thread count: %s", state.threads.summary())
    label = f"N={n}, p={p_target:g}, seed={seed}, protocol={protocol.name!r}"
    if d != DIM:
        label += f", dim={d}"
    if alpha != CONTACT_EXPONENT:
        label += f", contact_exponent={alpha:g}"
    st = outcome.state
    if st is not None and np.all(st.rattler):
        raise UnjammedError(f"make_packing({label}): no rigid backbone, every particle is a rattler")
    if not outcome.converged:
        res = st.residual if st is not None else math.inf
        ptxt = f", p/p_target - 1 = {st.pressure / p_target - 1:.2g}" if st is not None else ""
        raise ConvergenceError(
            f"make_packing({label}) did not converge in stage {outcome.stage!r}: {outcome.why}; "
            f"{state.fire_steps} FIRE steps, residual {res:.3g} (tolerance {tolerance:g}){ptxt}")
    parameters = protocol.parameters()
    if d == 3:
        # step 6 and the first settle's budget, for spheres only (module docstring)
        parameters.update(saddle_step=SADDLE_STEP, first_settle_budget="continuation")
    meta = {"distribution": distribution, **dist_meta, "protocol": protocol.name,
            "protocol_parameters": json.dumps(parameters, sort_keys=True)}
    if d == 3:
        meta["stability_check"] = _check_minimum(st, state.radius, outcome.box_length, p_target, label)
        meta["saddle_escapes"] = int(state.saddle_escapes)
    if alpha != CONTACT_EXPONENT:
        # recorded only when not harmonic: a record (and file) without it means alpha = 2,
        # so that every harmonic packing file keeps its bytes
        meta["contact_exponent"] = alpha
    return _packing_record(state, outcome, seed=seed, p_target=p_target, tolerance=tolerance, meta=meta)


def _attach_checkpoint(state: JammingState, path, every, key: dict) -> None:
    """Give ``state`` its resume file, and the saved state of that file if it is of this run."""
    try:
        every = float(jamming_checkpoint.CHECKPOINT_SECONDS if every is None else every)
    except (TypeError, ValueError):
        every = math.nan
    if not (math.isfinite(every) and every >= 0):
        raise InputError(f"checkpoint_every must be a number of seconds >= 0, got {every!r}")
    state.checkpoint = jamming_checkpoint.PackingCheckpoint(path, key, every)
    saved = state.checkpoint.load()
    if saved is None:
        return
    fields, state.verlet, where = saved
    for name, value in fields.items():
        if isinstance(getattr(state, name), np.ndarray):
            getattr(state, name)[...] = value
        else:
            setattr(state, name, type(getattr(state, name))(value))
    state.resume = where
    logger.info("make_packing resumes from %s at FIRE step %d (%s)", path, state.fire_steps,
                ", ".join(f"{k} {v}" for k, v in where.items() if k != "why"))


def _saddle_escape(st: ContactState, radius: np.ndarray, position: np.ndarray, box: float, p_target: float):
    """A configuration a small step down from a saddle of the enthalpy, or None at a minimum (spheres, step 6).

    The negative eigenvalues are counted by the inertia of the enthalpy
    Hessian (:func:`enthalpy_system`, one SuperLU factorisation). At a saddle
    the most negative mode is found by shift-invert Lanczos about -p (a
    pre-stress instability is of that order, and every eigenvalue in [-2 p, 0)
    is nearer to -p than any positive one), and the particles and the box are
    moved along it by ``SADDLE_STEP`` of the smallest radius (the largest
    particle displacement; the sign fixed by its largest component), from
    where FIRE descends. Returns (position, box) or None (a minimum, or no negative
    mode found: the final check of :func:`make_packing` then refuses the state).
    """
    hess, _, mi = enthalpy_system(st, radius, box, p_target)
    try:
        negative = factorize(hess, "the enthalpy Hessian", backend="superlu").inertia()[0]
    except SolverError:
        return None
    if not negative:
        return None
    k = min(negative + 3, hess.shape[0] - 2)
    try:
        vals, vecs = spla.eigsh(hess, k=k, sigma=-p_target, which="LM")
    except (RuntimeError, spla.ArpackError):
        return None
    if vals.min() >= 0:
        return None
    mode = vecs[:, int(np.argmin(vals))]
    u = mode[:-1].reshape(-1, position.shape[1])
    scale = SADDLE_STEP * float(radius.min()) / float(np.sqrt(np.max(np.sum(u * u, axis=1))))
    if mode[int(np.argmax(np.abs(mode)))] < 0:
        scale = -scale
    new = position.copy()
    new[mi] += scale * u
    factor = math.exp(scale * mode[-1])
    return _wrap(new * factor, box * factor), box * factor


def _check_minimum(st: ContactState, radius: np.ndarray, box: float, p_target: float, label: str) -> str:
    """Refuse a converged state that is a saddle of the enthalpy, not a minimum (spheres, step 6).

    The last guard of step 6 (module docstring), after the escapes of
    ``_saddle_escape``; it also covers a state FIRE alone brought to the
    criterion. The inertia of the SuperLU factor of the bordered enthalpy Hessian
    (:func:`enthalpy_system`; Sylvester's law) counts its negative
    eigenvalues: one factorisation, the cost of a Newton step. Run for
    d = 3 only, so that the packings of disks stay bit for bit what they were
    (none of 48 checked by hand had a negative eigenvalue).

    Returns
    -------
    str
        The record's ``meta["stability_check"]``.

    Raises
    ------
    ConvergenceError
        The Hessian has a negative eigenvalue (the message says how many).
    """
    hess, _, _ = enthalpy_system(st, radius, box, p_target)
    try:
        negative, zero, _ = factorize(hess, "the enthalpy Hessian", backend="superlu").inertia()
    except SolverError as exc:  # an exactly zero pivot: the sign count cannot be trusted
        logger.warning("make_packing(%s): the stability check could not count the negative modes: %s", label, exc)
        return "not checked (exactly zero pivot)"
    if negative:
        raise ConvergenceError(
            f"make_packing({label}) converged to a saddle of the enthalpy, not a minimum: its Hessian has "
            f"{negative} negative eigenvalue(s) (a mechanically unstable state; try another seed)")
    return f"enthalpy Hessian: 0 negative, {zero} zero eigenvalues (SuperLU inertia)"


def _packing_record(state: JammingState, outcome: _Outcome, *, seed: int, p_target: float,
                    tolerance: float, meta: dict) -> Packing:
    """The Packing of a converged state, after the jamming check (isostatic minimum)."""
    st, box = outcome.state, outcome.box_length
    n = state.n_particles
    rattler = st.rattler
    n_prime = int(np.count_nonzero(~rattler))
    keep = st.backbone
    m = int(np.count_nonzero(keep))
    dim = dimension(state.dim)
    if n_prime == 0 or m < dim.isostatic_contacts(n_prime):
        raise UnjammedError(
            f"N={n}, p={p_target:g}, seed={seed}: the minimised state is not jammed "
            f"({n_prime} non-rattlers, {m} contacts < isostatic minimum "
            f"{dim.isostatic_contacts(n_prime)})")
    contacts = np.stack([st.i[keep], st.j[keep]], axis=1).astype(np.int64)
    z = dim.coordination(m, n_prime)
    meta = {
        **meta,
        "target_pressure": p_target,
        "z": z,
        "delta_z": dim.delta_z(z),
        "z_iso": dim.z_isostatic(n_prime),
        "n_rattlers": int(n - n_prime),
        "n_contacts": m,
        "pressure_control": PRESSURE_CONTROL,
        "tolerance": tolerance,
        "residual_floor": float(residual_floor(box, st.mean_force)),
        "newton_iterations": int(state.newton_iterations),
    }
    radius = state.radius
    packing = Packing(
        position=outcome.position, radius=radius, box_length=float(box), pressure=st.pressure,
        phi=dim.packing_fraction(radius, box), contacts=contacts,
        rattler=rattler, seed=seed, n_iterations=int(state.fire_steps),
        residual=float(st.residual), meta=meta)
    logger.info("packing N=%d p=%.3g: phi=%.6f z=%.4f rattlers=%d residual=%.2e, "
                "%d FIRE steps, %d Newton", n, packing.pressure, packing.phi, z, n - n_prime,
                packing.residual, state.fire_steps, state.newton_iterations)
    return packing
