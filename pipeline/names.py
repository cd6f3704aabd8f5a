"""Every closed list of names jamrheo accepts, in one leaf module (it imports nothing).

The config (:mod:`pipeline.config`), the command line (:mod:`pipeline.cli`,
its ``choices=``) and the task planner read these lists here, so that
validating a config or answering ``--help`` does not import the solver
stack. The registries that implement the names check that they match at
import time where they live in a module that reads this one
(:data:`pipeline.dos.DOS_METHODS`) and in ``tests/test_config.py`` for the
others (:data:`pipeline.response_methods.METHODS`,
:data:`pipeline.modes_methods.METHODS`, :data:`pipeline.jamming.DISTRIBUTIONS`,
the analyses of :mod:`pipeline.analyses`, the pressure subsets of
:func:`pipeline.analysis.selection.pressure_subset`).
"""

from __future__ import annotations

__all__ = [
    "RESPONSE_SOLVERS", "RESPONSE_METHODS", "MODES_METHODS", "DOS_COUNTERS", "DOS_METHODS", "DISTRIBUTIONS",
    "FAILURE_POLICIES", "ANALYSES", "DELTA_Z_DEFINITIONS", "PRESSURE_SUBSETS", "TASK_KINDS",
    "DENSE_MAX_PARTICLES", "PROTOCOLS", "DEFAULT_PROTOCOL", "DEFAULT_SPHERE_PROTOCOL", "default_protocol",
    "DENSE_RESPONSE_SOLVERS", "DENSE_MODES_METHODS",
]

#: Jamming protocols of :func:`pipeline.jamming.make_packing` (the keys of ``pipeline.jamming.PROTOCOLS``).
PROTOCOLS = ("fire", "ladder", "ladder-stable")
#: The protocol of ``make_packing`` for disks unless one is asked for.
DEFAULT_PROTOCOL = "ladder"
#: ... and for spheres: "ladder" with a FIRE time step inside their stability limit, the same ensemble at
#: 2-4x fewer FIRE steps (results/benchmarks/protocol_ensemble_spheres.json)
DEFAULT_SPHERE_PROTOCOL = "ladder-stable"


def default_protocol(dim: int) -> str:
    """The jamming protocol of d dimensions unless one is asked for (``DEFAULT_PROTOCOL`` for disks).

    Examples
    --------
    >>> default_protocol(2), default_protocol(3)
    ('ladder', 'ladder-stable')
    """
    return DEFAULT_SPHERE_PROTOCOL if int(dim) == 3 else DEFAULT_PROTOCOL
#: G*(omega) methods of :mod:`pipeline.response_methods` (eq. osc_eom), in the order of its error messages.
RESPONSE_SOLVERS = ("direct", "amg", "krylov", "spectral")
#: ... and ``auto``, which picks one of them (:func:`pipeline.response.complex_shear_modulus`).
RESPONSE_METHODS = (*RESPONSE_SOLVERS, "auto")
#: The G* methods that need the dense eigendecomposition (their specs say ``dense``; the registry checks it).
DENSE_RESPONSE_SOLVERS = ("spectral",)
#: Eigensolvers of :func:`pipeline.modes.relaxational_modes` (eq. geneigprob).
MODES_METHODS = ("dense", "lobpcg", "shift-invert", "block-krylov", "windows")
#: The eigensolvers that need the dense matrices and return every mode (specs ``dense`` and ``all_modes``).
DENSE_MODES_METHODS = ("dense",)
#: Counting methods of :func:`pipeline.dos.dos_counts` (D(s) from bin counts).
DOS_COUNTERS = ("dense", "slicing", "slq")
#: ... and ``auto`` (dense for small packings, slicing above).
DOS_METHODS = ("auto", *DOS_COUNTERS)
#: Size distributions of :func:`pipeline.jamming.make_packing`.
DISTRIBUTIONS = ("bidisperse", "polydisperse")
#: What an iterative G* method's unconverged frequencies lead to, as a user chooses it
#: (``[response] on_failure``, ``response --on-failure``): solved again by direct, or the task fails.
FAILURE_POLICIES = ("fallback", "fail")
#: The analyses ``[analyses] run`` may name (:data:`pipeline.analyses.ANALYSES`).
ANALYSES = ("collapse", "dos", "nonaffinity", "beta_crossover", "relaxation")
#: Definitions of Delta z that ``[analyses] variants_delta_z`` may name.
DELTA_Z_DEFINITIONS = ("z-4", "z-z_iso")
#: Pressure subsets that ``[analyses] variants_pressures`` may name.
PRESSURE_SUBSETS = ("all", "drop_highest", "drop_lowest", "drop_both", "drop_two_highest")
#: Kinds of the tasks of a study (:mod:`pipeline.tasks`).
TASK_KINDS = ("packing", "response", "modes", "dos", "no_sliding")
#: Largest number of particles of the dense methods (:data:`pipeline.modes.DENSE_MAX_PARTICLES`, which
#: a test keeps equal): the config's default ``[modes] dense_limit`` and its upper bound.
DENSE_MAX_PARTICLES = 8192
