"""The relaxational density of states D(s) from bin counts, without all the modes (issue 13).

D(s) of one packing is the histogram of the eigenrates of the condensed pencil
``K_kk v = s S v`` (eqn:geneigprob, :mod:`pipeline.modes`) on log-spaced bins,
normalised as ``dos.nc`` is (:func:`pipeline.datasets.density_of_states`):
``D = count / (n_modes * bin width)`` with ``n_modes = 2N' - 1`` the number of
nonzero-rate modes (the translations are grounded and the N' rotational zero
rates condensed exactly, as in :mod:`pipeline.modes`).  For spheres (d = 3)
``n_modes = 3N' - 2`` and the ``3N'`` rotational zero rates are condensed; the
``2N' - 1`` below is then ``3N' - 2`` (:attr:`pipeline.matrices.LinearSystem.n_condensed`)
everywhere.  A bin holds the rates
``e_i <= s < e_{i+1}``, the last one ``e_{M-1} <= s <= e_M`` (``numpy.histogram``).
This module validates a request, dispatches (:func:`dos_counts`) and writes the
dataset (:func:`dos_dataset`); the methods are in :mod:`pipeline.dos_methods`.

Methods (:data:`DOS_METHODS`)
-----------------------------
All are called as ``method(system, edges, *, seed=0, **options) -> DOSCounts``.

``dense``
    All ``2N' - 1`` eigenrates by ``scipy.linalg.eigh(K_kk, S, eigvals_only=True)``
    (the dense solve of :mod:`pipeline.modes` without the eigenvectors), then
    a histogram.  Exact to the rounding of the dense solve; refused beyond
    :data:`pipeline.modes.DENSE_MAX_PARTICLES`.
``slicing``
    Spectrum slicing by Sylvester's law of inertia: one sparse symmetric
    factorisation per bin edge, exact counts (:func:`~pipeline.dos_methods.slicing_counts`).
``slq``
    Stochastic Lanczos quadrature: estimated counts with a standard error,
    one factorisation of B in all (:func:`~pipeline.dos_methods.slq_counts`); bins the quadrature
    cannot resolve are NaN.
``auto``
    ``dense`` for fewer than :data:`pipeline.dos_methods.AUTO_DENSE_BELOW` particles, ``slicing``
    from there on (the crossover measured by ``benchmarks/dos_benchmark.py``).
    Never ``slq``: ``auto`` is exact.

Spectrum slicing
----------------
S is positive definite on the kept unknowns, so for any sigma the number of
eigenrates below sigma is the number of negative eigenvalues of
``K_kk - sigma S`` (Sylvester).  The slicing works on the sparse bordered
matrices of :class:`pipeline.matrices.LinearSystem` instead of the dense S:

* Rotations.  ``M(sigma) = K_b - sigma B_b`` over (u, phi, gamma) has the
  block ``M_phi,phi = -sigma B_phi,phi``, negative definite for sigma > 0
  (K has no rotational entries), and its Schur complement is
  ``K_kk - sigma B_kk + sigma B_k,phi B_phi,phi^-1 B_phi,k = K_kk - sigma S``.
  Haynsworth's inertia additivity gives
  ``neg(M) = N'_rot + neg(K_kk - sigma S)`` with ``N'_rot`` the rotational unknowns,
  ``LinearSystem.n_rotation``: ``d (d - 1) / 2 N'`` at beta > 0 (``N'`` for
  disks, ``3 N'`` for spheres), 0 at beta = 0.  In d = 3 a spin about a contact normal is not
  damped at that contact, but every rotation is damped at some contact of a disordered sphere
  packing (``B_phi,phi`` positive definite; :mod:`pipeline.matrices` refuses a packing with an
  undamped rotation), so the condensation leaves none and all ``3 N'`` rotations enter the shift.
* Strain.  gamma is a dense border of the interior block ``A = M_int``:
  ``neg(M) = neg(A) + [c - a^T A^-1 a < 0]`` with ``a, c`` the strain column
  and corner of M; the scalar Schur complement costs one solve with A's factor.
* ``neg(A)`` is read from a symmetric indefinite factorisation
  (:meth:`pipeline.linalg.Factorization.inertia`, ``indefinite=True``): the
  ``superlu`` backend of :mod:`pipeline.linalg` factorises in a postordered
  minimum-degree symmetric order without pivoting, so ``diag(U)`` is the D of
  ``L D L^T``; MKL PARDISO (``pardiso``, where installed; ``auto`` takes it
  for large systems) factorises with Bunch-Kaufman pivots inside its
  supernodes and reports the inertia itself, faster (``results/benchmarks/dos.json``:
  slicing with each backend).  One symbolic
  analysis serves every edge (the pattern of ``K - sigma B`` does not depend
  on sigma).

The counts ``C(e) = #{s_n < e}`` at the edges give the bins by differences;
``C(s_min)`` counts the modes below the range (zero or floppy rates, negative
rates of an unstable packing), ``n_modes - C(s_max)`` those above, and both
are warned about as :func:`pipeline.datasets.density_of_states` warns.

What is factorised is the congruent ``D M D`` (the rotations scaled by
``1/sqrt(sigma)``, then unit diagonal of ``K + sigma B``): same inertia, and
the probes below measure the conditioning of ``K_kk - sigma S``, not the
``-sigma B_phi,phi`` of the rotations or the size of the strain border.
Every count is checked before it is used: SuperLU must not have swapped a row
(PARDISO not have perturbed a pivot), no SuperLU pivot may be below
``PIVOT_RTOL`` times its row of A, and two random probes
``x = (M + E)^-1 b`` through the factor (the factor is exactly that of
some ``M + E``) certify the count: their relative residual ``||M x - b|| /
||b|| = ||E (M + E)^-1 b|| / ||b||`` must be below ``1 / (CERTIFY_FACTOR
sqrt(n))``.  For a Gaussian b that bounds ``||E (M + E)^-1||_2 < 1`` but with
probability ~``(1/CERTIFY_FACTOR)^2``, and then every ``M + t E``, t in
[0, 1], is nonsingular: M has the inertia of the factor.  The test fails
when sigma is within the resolution of an eigenrate (M nearly singular) or
the elimination without pivoting grew; it needs no norm estimate.  An
edge that fails is moved off by a relative ``delta`` of :data:`~pipeline.pencil.EDGE_SHIFTS`
(down, the last edge up: a rate on an edge counts in the bin above it, the
last edge's in the last bin, as ``numpy.histogram`` has it) and counted
again; the move, the number of rates within ``delta`` of the edge and the
reason are recorded in ``info["shifted_edges"]``.  If no shift gives a
certified count, :class:`~pipeline.errors.SolverError` is raised: a wrong
count is never returned.

Where slicing can fail
    * An edge on an eigenrate (or on a cluster of them): moved as above.  The
      model has an exactly degenerate rate ``s = 1/tau0``: without pre-stress
      ``K - B/tau0 = -b_perp sum (sliding)^2``, so every field without sliding
      at any contact (the disks roll on each other; about ``3N' - M =
      N'(1 - Delta z/2)`` of the ``2N' - 1`` modes, 61058 of 125065 at
      N = 65536) relaxes at ``k / b_par``.  An edge at 1 (the paper's bins
      have one, to rounding) is the common case: the cluster goes to the bin
      above 1, where the dense histogram splits it between the two bins by
      rounding; ``info["shifted_edges"]`` gives its size (``n_on_edge``).
    * Growth without pivoting: the LDL^T is not backward stable for every
      indefinite matrix; the probes detect it and the edge is moved.
    * An unstable packing (pre-stress can make ``K_kk`` indefinite): the
      counts stay exact, the negative rates count as below ``s_min``.
    * ``B_phi,phi`` or S singular (a floppy damping network): then Sylvester's
      count is not the number of eigenrates; refused with
      :class:`~pipeline.errors.SolverError` before any slicing.

Stochastic Lanczos quadrature
-----------------------------
The count in a bin is ``tr h(A)`` for ``A = S^-1 K_kk`` (S-self-adjoint,
eigenvalues the 2N' - 1 eigenrates) and ``h`` the bin's indicator; for a
probe v of covariance S^-1, ``E[v^T S h(A) v] = tr h(A)`` (Hutchinson).

* Probes without a square root of S.  The dissipation (eqn:R) is a sum of
  per-contact rank-one terms, ``B_b = D^T W D`` over the bordered DOFs
  (:func:`~pipeline.dos_methods.probe_covariance_operator`), so ``y = D^T W^(1/2) g``, ``g ~ N(0, I)``,
  has covariance B_b, ``x = B_b^-1 y`` covariance ``B_b^-1``, and its
  condensed part ``v = x_k`` covariance ``(B_b^-1)_kk = S^-1`` (the inverse of
  the Schur complement S is the kk block of ``B_b^-1``).  Working on the
  condensed pencil, the N'_rot zero rates of the bordered pencil never enter:
  ``n_modes = 2N' - 1`` as for ``dense`` and ``slicing``.
* The probe is scaled to ``||v||_S^2 = 2N' - 1``: ``S^(1/2) v`` is then uniform on
  a sphere, still ``E[z z^T] = I`` (unbiased), and every probe's weights sum
  to the number of modes exactly (less variance; the counts in, below and
  above the range add up to ``n_modes``).
* m Lanczos steps on A in the S inner product (S^-1 through the one cached
  factorisation of B, :meth:`pipeline.matrices.LinearSystem.factorization`,
  and its strain Schur complement; S by
  :meth:`pipeline.matrices.RotationCondensation.operator`), with full
  reorthogonalisation; the Gauss rule of the tridiagonal T (nodes theta_j,
  weights tau_j^2 = first components of its eigenvectors squared) gives the
  probe's count ``(2N' - 1) sum_j tau_j^2 1[e_i <= theta_j < e_i+1]``; the
  count is the mean over probes, ``count_error`` their standard error, but
  not below ``sqrt(2 c (n - c) / ((n + 2) n_probe))`` at the estimate c (n = 2N' - 1), the
  exact standard error of the sphere probes with exact quadrature (a bin's
  count per probe is n Beta(c/2, (n-c)/2)): the estimates are chi-square-like with
  few degrees of freedom in sparse bins, and a low sample comes with a low
  sample variance (N = 256, 6 bins, 12 seeds: the sample error alone put one
  bin 4.4 errors from the dense count; 400 probes agree within 0.3 of theirs).
* Resolution.  m nodes cannot resolve bins much narrower than the node
  spacing near them: Lanczos converges at the ends of the spectrum (in
  linear s, so the slowest isolated rates first), and between them, where
  log bins at small s are narrow in linear s, one node stands for many bins.
  A bin is *unresolved* (count and error NaN, listed in ``info["unresolved"]``)
  when fewer than one Ritz node per probe lies in it widened by its own log
  width on each side, when no probe has a node in it (a 0 with no error
  would be a guess), or when its estimate from the first m/2 steps differs
  from that of m steps by more than :data:`~pipeline.dos_methods.SLQ_CHANGE_SIGMAS` of its standard
  errors (if the quadrature converges monotonically, the bias left after m
  steps is below that change).  Nothing beyond those tests is guaranteed:
  the standard error holds the quadrature's probe-to-probe scatter, not a
  bias common to all probes, and a bias below ~2 errors that m/2 and m
  steps share goes unflagged.

Use ``slq`` where factorisations per edge are too costly; it gives no exact
counts and leaves the slow tail of log bins (down to 1e-9) unresolved by
construction; ``slicing`` counts them exactly.
"""

from __future__ import annotations

import logging
import math
import warnings

import numpy as np
import xarray as xr

from pipeline.datasets import cf_attributes, effective_stiffness_attributes, model_attributes, system_without_rattlers
from pipeline.dimension import dimension_of
from pipeline.dos_methods import (
    AUTO,
    AUTO_DENSE_BELOW,
    EDGE_SHIFTS,
    METHODS,
    SLQ_PROBES,
    SLQ_STEPS,
    DOSCounts,
    check_edges,
    dense_counts,
    probe_covariance_operator,
    slicing_counts,
    slq_counts,
)
from pipeline.errors import InputError, JamrheoWarning
from pipeline.matrices import LinearSystem, check_system

logger = logging.getLogger(__name__)

__all__ = [
    "AUTO_DENSE_BELOW",
    "DOS_METHODS",
    "resolve_method",
    "DOSCounts",
    "EDGE_SHIFTS",
    "check_dos_request",
    "more_bins_than_modes",
    "dos_edges",
    "dos_counts",
    "dense_counts",
    "slicing_counts",
    "slq_counts",
    "probe_covariance_operator",
    "SLQ_PROBES",
    "SLQ_STEPS",
    "dos_dataset",
]


def resolve_method(method: str, n_particles: int) -> str:
    """The counting method ``auto`` stands for at ``n_particles``; others as given.

    ``auto`` is the rule of the table, :data:`pipeline.dos_methods.AUTO`
    (:func:`~pipeline.dos_methods.choose_counter`), with this module's ``AUTO_DENSE_BELOW``
    (:data:`pipeline.dos_methods.AUTO_DENSE_BELOW` unless set here).

    >>> resolve_method("auto", 256), resolve_method("auto", 4096), resolve_method("slq", 256)
    ('dense', 'slicing', 'slq')
    """
    if method != "auto":
        return method
    return AUTO.choose(n_particles, AUTO_DENSE_BELOW)


# ---------------------------------------------------------------------------------------------
# input


def check_dos_request(s_min, s_max, n_bins, method="auto", beta=None):
    """Validate a D(s) request; return ``(s_min, s_max, n_bins, method)`` as float, float, int, str.

    Raises
    ------
    InputError
        ``s_min <= 0``, ``s_max <= s_min``, ``n_bins < 1``, an unknown method,
        or ``beta < 0`` (one line naming the problem).

    Examples
    --------
    >>> check_dos_request(1e-6, 10, 60)
    (1e-06, 10.0, 60, 'auto')
    >>> check_dos_request(0, 10, 60)
    Traceback (most recent call last):
    ...
    pipeline.errors.InputError: s_min must be a finite number > 0, got 0
    """
    def number(name, value):
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise InputError(f"{name} must be a number, got {value!r}") from None
        if not math.isfinite(value):
            raise InputError(f"{name} must be finite, got {value}")
        return value

    s_min, s_max = number("s_min", s_min), number("s_max", s_max)
    if not s_min > 0:
        raise InputError(f"s_min must be a finite number > 0, got {s_min:g}")
    if not s_max > s_min:
        raise InputError(f"s_max ({s_max:g}) must exceed s_min ({s_min:g})")
    if isinstance(n_bins, bool) or not isinstance(n_bins, (int, np.integer)) or n_bins < 1:
        raise InputError(f"n_bins must be an integer >= 1, got {n_bins!r}")
    if method != "auto" and method not in DOS_METHODS:
        raise InputError(f"unknown DOS method {method!r}; choose auto or one of {', '.join(DOS_METHODS)}")
    if beta is not None and not number("beta", beta) >= 0:
        raise InputError(f"beta (tangential/normal damping ratio) must be >= 0, got {beta}")
    return s_min, s_max, int(n_bins), method


def dos_edges(s_min: float, s_max: float, n_bins: int) -> np.ndarray:
    """The bin edges of :func:`pipeline.datasets.density_of_states`: ``logspace(log10 s_min, log10 s_max, n_bins+1)``.

    Examples
    --------
    >>> dos_edges(1e-2, 1e1, 3).round(12).tolist()
    [0.01, 0.1, 1.0, 10.0]
    """
    s_min, s_max, n_bins, _ = check_dos_request(s_min, s_max, n_bins)
    return np.logspace(np.log10(s_min), np.log10(s_max), n_bins + 1)


def more_bins_than_modes(n_bins: int, n_modes: int) -> str | None:
    """The warning when ``n_bins`` exceeds ``n_modes`` (None if not).

    More bins than modes leaves most of them empty: D(s) is then a list of
    single modes, and the file grows with the bins, not with the physics.

    >>> more_bins_than_modes(60, 2047) is None, more_bins_than_modes(1000, 127)[:20]
    (True, '1000 bins for 127 mo')
    """
    if n_bins <= n_modes:
        return None
    return (f"{n_bins} bins for {n_modes} modes: more bins than modes leaves most of them empty "
            f"(at most {n_modes} bins can hold a mode); use fewer bins")


def _warn_outside(n_below, n_above, n_modes, edges, stacklevel=3):
    outside = int(n_below + n_above)
    if outside:
        msg = (f"{outside} of {n_modes} eigenrates lie outside the DOS range [{edges[0]:g}, {edges[-1]:g}] "
               f"({n_below} below, {n_above} above)")
        warnings.warn(msg, JamrheoWarning, stacklevel=stacklevel)


# ---------------------------------------------------------------------------------------------
# the interface


#: Name -> counting method spec (``auto`` resolves to one of them, :func:`resolve_method`); checked against
#: :data:`pipeline.names.DOS_COUNTERS` where it is defined (:data:`pipeline.dos_methods.METHODS`).
DOS_METHODS = METHODS


def dos_counts(system: LinearSystem, edges, *, method: str = "auto", seed: int = 0, options: dict | None = None,
               **keywords) -> DOSCounts:
    """Eigenrates of eqn:geneigprob per bin (module docstring).

    Parameters
    ----------
    system : LinearSystem
        From :func:`pipeline.matrices.linear_system`.
    edges : (M + 1,) array
        Bin edges, ascending, > 0 (:func:`dos_edges` for the log-spaced bins of ``dos.nc``).
    method : {"auto", "dense", "slicing", "slq"}
        ``auto``: ``dense`` below :data:`pipeline.dos_methods.AUTO_DENSE_BELOW` particles, else ``slicing``
        (never ``slq``; :func:`resolve_method`).
    seed : int
        Seed of the method's random vectors.
    options : dict, optional
        Options of the method, checked against its spec (:data:`pipeline.dos_methods.METHODS`:
        ``driver`` for dense; ``shifts``, ``backend`` for slicing; ``n_probe``, ``lanczos_steps``,
        ``memory`` for slq).
    **keywords
        The same options as keywords (the form a study's task parameters take); ``options`` overrides them.

    Returns
    -------
    DOSCounts

    Raises
    ------
    InputError
        Bad edges or method.
    SolverError
        The method failed (see :func:`~pipeline.dos_methods.dense_counts`,
        :func:`~pipeline.dos_methods.slicing_counts`, :func:`~pipeline.dos_methods.slq_counts`).

    Warns
    -----
    JamrheoWarning
        Eigenrates outside ``[edges[0], edges[-1]]``.

    Examples
    --------
    Slicing counts every bin exactly as the dense spectrum does:

    >>> from pipeline.jamming import make_packing
    >>> from pipeline.matrices import linear_system
    >>> system = linear_system(make_packing(32, 1e-2, seed=1), beta=1.0)
    >>> edges = dos_edges(1e-6, 20.0, 12)
    >>> sliced = dos_counts(system, edges, method="slicing")
    >>> dense = dos_counts(system, edges, method="dense")
    >>> bool((sliced.count == dense.count).all()), int(sliced.count.sum()) == sliced.n_modes
    (True, True)
    """
    system = check_system(system)
    edges = check_edges(edges)
    method = resolve_method(method, system.n_particles)
    if method not in DOS_METHODS:
        raise InputError(f"unknown DOS method {method!r}; choose auto or one of {', '.join(DOS_METHODS)}")
    spec = DOS_METHODS[method]
    result = spec.function(system, edges, seed=seed, **spec.accept({**keywords, **(options or {})}))
    logger.info("D(s) of N'=%d by %s: %d bins, %d modes (%d below, %d above) in %.3g s", system.n_particles,
                method, edges.size - 1, result.n_modes, result.info["n_below"], result.info["n_above"],
                result.info["wall_time"])
    _warn_outside(result.info["n_below"], result.info["n_above"], result.n_modes, edges)
    return result


def dos_dataset(packing, *, beta: float, prestress: bool = False, s_min: float, s_max: float, n_bins: int,
                method: str = "auto", seed: int = 0, options: dict | None = None, **keywords):
    """D(s) of one packing as an xarray Dataset (the ``dos`` CLI contract).

    Parameters
    ----------
    packing : Packing or ContactGeometry
        Rattlers are removed first (:func:`pipeline.matrices.linear_system`), as for ``modes``.
    beta : float
        Damping ratio ``b_perp / b_par >= 0``.
    prestress : bool
        Pre-stress term of eqn:V.
    s_min, s_max, n_bins :
        Log-spaced bins, the edges of :func:`pipeline.datasets.density_of_states` (:func:`dos_edges`).
    method : {"auto", "dense", "slicing", "slq"}
    seed : int
    options : dict, optional
    **keywords
        The method's options (:func:`dos_counts`).

    Returns
    -------
    xarray.Dataset
        Coordinate ``s`` (geometric bin centres) with ``s_lower``, ``s_upper``;
        ``count(s)`` (modes per bin), ``dos(s) = count / (n_modes * width)``,
        ``dos_error(s)`` (0 where exact); attributes ``method``, ``n_modes``,
        ``n_below``, ``n_above``, ``beta``, ``prestress``, ``n_particles``
        (after rattler removal), ``n_rattlers``, ``delta_z``, ``pressure``,
        ``s_min``, ``s_max``, ``n_bins``, ``seed``, ``wall_time``,
        ``n_factorizations``, ``n_shifted_edges``, ``linalg_backend``,
        ``contact_exponent`` and ``contact_stiffness`` (k_eff / k,
        :func:`pipeline.datasets.effective_stiffness_attributes`) when the
        packing's alpha is not 2, and the CF attributes of
        :func:`pipeline.datasets.cf_attributes`; for ``slq`` also
        ``slq_n_probe``, ``slq_lanczos_steps``, ``slq_n_unresolved``,
        ``slq_unresolved_bins`` (comma-separated bin indices, count and
        dos NaN there), ``slq_unresolved_below``, ``slq_unresolved_above``
        (NaN if none; :func:`~pipeline.dos_methods.slq_counts`).

    Examples
    --------
    >>> from pipeline.jamming import make_packing
    >>> ds = dos_dataset(make_packing(32, 1e-2, seed=1), beta=1.0, s_min=1e-6, s_max=20.0, n_bins=12)
    >>> round(float((ds.dos * (ds.s_upper - ds.s_lower)).sum()), 12), int(ds["count"].sum()) == ds.attrs["n_modes"]
    (1.0, True)
    """
    s_min, s_max, n_bins, method = check_dos_request(s_min, s_max, n_bins, method, beta)
    edges = dos_edges(s_min, s_max, n_bins)
    system, n_rattlers = system_without_rattlers(packing, beta=beta, prestress=prestress)
    too_many = more_bins_than_modes(n_bins, system.n_condensed)  # the 2N' - 1 relaxation rates
    if too_many:
        warnings.warn(too_many, JamrheoWarning, stacklevel=2)
    result = dos_counts(system, edges, method=method, seed=seed, options=options, **keywords)
    widths = np.diff(edges)
    norm = result.n_modes * widths
    pressure = getattr(packing, "pressure", None)
    rate = {"units": "1", "reduced_units": "1/tau0"}
    density = {"units": "1", "reduced_units": "tau0"}
    extra = {}
    if result.method == "slq":
        info = result.info
        extra = {"slq_n_probe": int(info["n_probe"]), "slq_lanczos_steps": int(info["lanczos_steps"]),
                 "slq_n_unresolved": len(info["unresolved"]),
                 "slq_unresolved_bins": ",".join(map(str, info["unresolved"])),
                 "slq_unresolved_below": float(info["unresolved_below"]),
                 "slq_unresolved_above": float(info["unresolved_above"])}
    return xr.Dataset(
        {
            "count": ("s", result.count, {"units": "1", "long_name": "modes per bin"}),
            "dos": ("s", result.count / norm,
                    {**density, "long_name": "relaxational density of states D(s), in units of tau0"}),
            "dos_error": ("s", result.count_error / norm,
                          {**density, "long_name": "standard error of D(s) (0 where exact, NaN where unresolved), "
                                                   "in units of tau0"}),
        },
        coords={
            "s": ("s", np.sqrt(edges[1:] * edges[:-1]),
                  {**rate, "long_name": "relaxation rate (geometric bin centre), in units of 1/tau0"}),
            "s_lower": ("s", edges[:-1], {**rate, "long_name": "lower bin edge, in units of 1/tau0"}),
            "s_upper": ("s", edges[1:], {**rate, "long_name": "upper bin edge, in units of 1/tau0"}),
        },
        attrs={
            **cf_attributes("jamrheo: relaxational density of states D(s) of one packing",
                            dim=dimension_of(packing).d),
            "method": result.method, "n_modes": int(result.n_modes),
            "n_below": int(result.info["n_below"]), "n_above": int(result.info["n_above"]),
            "beta": float(beta), "prestress": int(bool(prestress)),
            "n_particles": int(system.n_particles), "n_rattlers": int(n_rattlers),
            "delta_z": system.delta_z,
            "pressure": float(pressure) if pressure is not None else float("nan"),
            "s_min": s_min, "s_max": s_max, "n_bins": n_bins, "seed": int(seed),
            "wall_time": float(result.info["wall_time"]),
            "n_factorizations": int(result.info.get("n_factorizations", 0)),
            "n_shifted_edges": len(result.info.get("shifted_edges", ())),
            "linalg_backend": result.info.get("backend", ""),
            **model_attributes(packing),
            **effective_stiffness_attributes(system),
            **extra,
        },
    )
