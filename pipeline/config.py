"""Study configs: TOML files describing an ensemble and what to compute on it.

A config is validated completely on load, before any work starts: an
unknown table or key, a wrong type, a non-physical value or an impossible
combination raises :class:`ConfigError` with a message naming the file and
the key. Defaults are the paper's choices (N = 1024, beta = 1, pre-stress
off, 36 frequencies from 1e-5 to 1e2 in units of 1/tau0).

Schema (every key optional unless marked required)::

    [study]
    name = "quick"                 # required; results go to results/<name>/ (letters, digits, . _ + -)
    description = "..."

    [ensemble]
    n_particles = 1024             # N before rattler removal, >= 16; or a list of sizes, ascending,
                                   #   for a finite-size study: [256, 1024, 4096] (see below)
    distribution = "bidisperse"    # or "polydisperse"
    polydispersity = 0.2           # relative width of the flat distribution
    pressures = [1e-2, 1e-3]       # required; target pressures p/k in [1e-9, 0.1]
                                   #   (pipeline.packing.MODEL_PRESSURE_RANGE: small overlaps)
    packings_per_pressure = 50     # or, with a list of sizes, a list of the same length (one per size)
    seed = 0                       # base seed; each packing's seed is spawned from it
    protocol = "ladder"            # jamming protocol (pipeline.jamming.PROTOCOLS): "ladder", the same
                                   #   parameters at every N, or "fire", the N-dependent one before issue 22;
                                   #   not given: "ladder" for disks, "ladder-stable" for spheres (dim = 3:
                                   #   the same with a FIRE time step inside the spheres' stability limit)
    contact_exponent = 2.0         # alpha of the contact law V = (k / alpha) delta^alpha, in (1, 4]
                                   #   (pipeline.packing.check_contact_exponent): 2 harmonic (the paper's),
                                   #   2.5 Hertzian disks (issue 26); at 2 every task key is as before
    dim = 2                        # the dimension: 2 (disks in a periodic square, the paper's) or 3
                                   #   (spheres in a periodic cube, issue 26); one per config: a study
                                   #   of both dimensions is two configs (a list is refused)

    [response]
    betas = [1.0]                  # damping ratios b_perp/b_par in [0, 1e12]
    omega_min = 1e-5
    omega_max = 1e2
    n_omega = 36
    method = "auto"                # direct | amg | spectral | krylov | auto
    prestress = false
    on_failure = "fallback"        # fallback | fail

    [modes]
    enabled = true
    method = "dense"               # dense | lobpcg | shift-invert | block-krylov | windows
    count = 0                      # 0 = all modes (dense); else the k slowest
    dense_limit = 8192             # largest N with dense modes tasks (pipeline.modes.dense_size_limit());
                                   #   above it D(s) comes from dos tasks

    [dos]
    n_bins = 60                    # log-spaced bins of the density of states
    s_min = 1e-7
    s_max = 1e1
    method = "auto"                # auto | dense | slicing | slq: how dos tasks count the modes per bin
    n_probe = 30                   # slq only: probe vectors (its errors fall as 1/sqrt(n_probe))
    lanczos_steps = 150            # slq only: Lanczos steps per probe (more resolve the spectrum's edges)

    [beta_sweep]                   # optional: the paper's sec. V study
    pressure = 1e-3                # one of ensemble.pressures
    packings = 20                  # the first packings of that pressure
    betas = [1e-4, 1e-3, 1e-2, 1e-1, 1.0, 1e1, 1e2]

    [nonaffinity]                  # optional: Fig. 6 with the pre-stress term of eq. V
    prestress = true               # extra modes tasks with the pre-stress term (beta = 1)
    packings = 6                   # on the first `packings` packings of every pressure

    [critical]                     # optional: the critical-regime report (issue 24, pipeline.critical_report)
    bulk_p_n2 = 10.0               # points with p N^2 below this are finite-size: kept out of the bulk fits
    window_decades = 1.0           # width in decades of pressure of the sliding windows of lambda and mu
    window_start = 1e-3            # the windows move down from this p_max
    compare_delta_z = ["z-4"]      # other Delta z definitions, reported beside the main one (not variants)

    [analyses]
    run = ["collapse", "dos", "nonaffinity", "beta_crossover"]
    bootstrap = 100                # bootstrap replicates (over packings) for error bars
    seed = 0                       # seed of the bootstrap's Generator
    variants_omega_max = [0.3, 0.1, 0.03]    # G* collapse fit windows omega tau0 < x (first: main)
    variants_s_max = [0.1, 0.03]             # D(s) collapse windows s tau0 <= x (first: main)
    variants_delta_z = ["z-4", "z-z_iso"]    # definitions of Delta z (DELTA_Z_DEFINITIONS)
    variants_pressures = ["all", "drop_highest", "drop_lowest", "drop_both", "drop_two_highest"]
                                             # pressure subsets (PRESSURE_SUBSETS)
    beta_min_factor = 10.0         # beta crossover fit over beta_min_factor * Delta z^2 < beta
    beta_max = 1.0                 #   ... <= beta_max
    spearman_threshold = 0.1       # |Spearman(eta_n, s_n)| below this is "uncorrelated"

Several sizes (a finite-size study): with ``n_particles = [256, 1024]`` every
size is a study of its own, :func:`size_config` (name ``<study>/N<n>``, files
in ``results/<study>/N<n>/``), planned and run in one queue
(:func:`pipeline.tasks.plan_tasks`); :func:`study_sizes` lists the sizes. A
single int keeps the one-size layout ``results/<study>/`` (and every task key).

Modes or dos tasks: a size gets modes tasks (eq. geneigprob) when ``[modes]``
is enabled and either the method is not dense or N <= ``modes.dense_limit``
(:func:`plans_modes`); otherwise, when ``"dos"`` is in ``[analyses] run``, it
gets dos tasks (:func:`plans_dos`), which count the modes per bin of D(s)
without computing them (:func:`pipeline.dos.dos_dataset`).

Besides the types and ranges of each key, a config is checked against the
range of the model: pressures in :data:`pipeline.packing.MODEL_PRESSURE_RANGE`
(overlaps small against the disk size), contact exponents in
:data:`pipeline.packing.CONTACT_EXPONENT_RANGE` and betas up to
:data:`MAX_BETA` (beyond it b_par is below the round-off of b_perp in the
damping matrix).
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from pathlib import Path
from typing import Any

from pipeline.dimension import DIM, SUPPORTED_DIMENSIONS, dimension
from pipeline.errors import ConfigError, InputError
from pipeline.names import (
    ANALYSES,
    DEFAULT_PROTOCOL,
    DELTA_Z_DEFINITIONS,
    DENSE_MAX_PARTICLES,
    DENSE_MODES_METHODS,
    DENSE_RESPONSE_SOLVERS,
    DISTRIBUTIONS,
    DOS_METHODS,
    FAILURE_POLICIES,
    MODES_METHODS,
    PRESSURE_SUBSETS,
    PROTOCOLS,
    RESPONSE_METHODS,
    default_protocol,
)
from pipeline.packing import CONTACT_EXPONENT, check_contact_exponent, check_model_pressure

#: Largest damping ratio beta = b_perp / b_par: beyond it the b_par part of the
#: damping matrix is below the round-off (1e-16) of the b_perp part times 1e4.
MAX_BETA = 1e12
#: A study name: a plain directory name.
_STUDY_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*")


@dataclasses.dataclass(frozen=True)
class EnsembleSettings:
    """The ``[ensemble]`` table: which packings to make.

    ``n_particles`` is an int (one size) or a tuple of ascending sizes (a
    finite-size study, :func:`study_sizes`); ``packings_per_pressure`` is then
    an int (every size) or a tuple of one count per size.
    """

    n_particles: int | tuple[int, ...] = 1024
    distribution: str = "bidisperse"
    polydispersity: float = 0.2
    pressures: tuple[float, ...] = ()
    packings_per_pressure: int | tuple[int, ...] = 50
    seed: int = 0
    protocol: str = DEFAULT_PROTOCOL
    contact_exponent: float = CONTACT_EXPONENT  # alpha of V = (k / alpha) delta^alpha (2: harmonic)
    dim: int = DIM  # the dimension d of the packings (pipeline.dimension.SUPPORTED_DIMENSIONS), one per config


@dataclasses.dataclass(frozen=True)
class ResponseSettings:
    """The ``[response]`` table: how to compute G*(omega) (eq. osc_eom)."""

    betas: tuple[float, ...] = (1.0,)
    omega_min: float = 1e-5
    omega_max: float = 1e2
    n_omega: int = 36
    method: str = "auto"
    prestress: bool = False
    on_failure: str = "fallback"


@dataclasses.dataclass(frozen=True)
class ModesSettings:
    """The ``[modes]`` table: whether and how to compute the relaxational modes (eq. geneigprob)."""

    enabled: bool = True
    method: str = "dense"
    count: int = 0
    dense_limit: int = DENSE_MAX_PARTICLES  # largest N with dense modes tasks; above: dos tasks


@dataclasses.dataclass(frozen=True)
class DOSSettings:
    """The ``[dos]`` table: the log-spaced bins of the density of states D(s)."""

    n_bins: int = 60
    s_min: float = 1e-7
    s_max: float = 1e1
    method: str = "auto"  # how dos tasks count the modes per bin (DOS_METHODS)
    n_probe: int = 30  # slq's probe vectors (pipeline.dos.SLQ_PROBES; a test keeps them equal)
    lanczos_steps: int = 150  # slq's Lanczos steps per probe (pipeline.dos.SLQ_STEPS)


@dataclasses.dataclass(frozen=True)
class BetaSweepSettings:
    """The optional ``[beta_sweep]`` table: the paper's sec. V study on the first packings of one pressure."""

    pressure: float
    packings: int = 20
    betas: tuple[float, ...] = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 1e1, 1e2)


@dataclasses.dataclass(frozen=True)
class AnalysesSettings:
    """The ``[analyses]`` table: which analyses the report runs, and its bootstrap."""

    run: tuple[str, ...] = ("collapse", "dos", "nonaffinity", "beta_crossover")
    bootstrap: int = 100
    seed: int = 0
    # systematic errors: the analysis variants whose spread is the systematic error of each
    # exponent; the first entry of each list is the main analysis (the reported value)
    variants_omega_max: tuple[float, ...] = (0.3, 0.1, 0.03)
    variants_s_max: tuple[float, ...] = (0.1, 0.03)
    variants_delta_z: tuple[str, ...] = DELTA_Z_DEFINITIONS
    variants_pressures: tuple[str, ...] = PRESSURE_SUBSETS
    beta_min_factor: float = 10.0
    beta_max: float = 1.0
    spearman_threshold: float = 0.1


@dataclasses.dataclass(frozen=True)
class NonaffinitySettings:
    """The optional ``[nonaffinity]`` table: modes with the pre-stress term for Fig. 6 (eq. nonaff)."""

    prestress: bool = True
    packings: int = 6


@dataclasses.dataclass(frozen=True)
class CriticalSettings:
    """The optional ``[critical]`` table: the report of the critical regime (:mod:`pipeline.critical_report`)."""

    bulk_p_n2: float = 10.0
    window_decades: float = 1.0
    window_start: float = 1e-3
    #: Delta z definitions reported beside the main one (the first of ``analyses.variants_delta_z``),
    #: each with its own local exponents and asymptotic fit: another observable, not a systematic variant
    compare_delta_z: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """A validated study config (see the module docstring for the schema)."""

    name: str
    ensemble: EnsembleSettings
    response: ResponseSettings
    modes: ModesSettings
    dos: DOSSettings
    analyses: AnalysesSettings
    beta_sweep: BetaSweepSettings | None = None
    nonaffinity: NonaffinitySettings | None = None
    critical: CriticalSettings | None = None
    description: str = ""
    source: str = ""  # the config text, recorded as provenance
    path: str = "<string>"


# ----------------------------------------------------------------------------- validation
class _Checker:
    def __init__(self, path: str):
        self.path = path

    def fail(self, key: str, problem: str):
        raise ConfigError(f"config {self.path}: key '{key}': {problem}")

    def table(self, data: dict, name: str, allowed: set[str], required: bool = False) -> dict:
        if name not in data:
            if required:
                raise ConfigError(f"config {self.path}: missing required table [{name}]")
            return {}
        table = data[name]
        if not isinstance(table, dict):
            self.fail(name, f"must be a table, got {type(table).__name__}")
        for key in table:
            if key not in allowed:
                self.fail(f"{name}.{key}", f"unknown key (allowed: {', '.join(sorted(allowed))})")
        return table

    def number(self, table, name, key, default, *, integer=False, minimum=None, exclusive=False):
        full = f"{name}.{key}"
        if key not in table:
            return default
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(full, f"must be a number, got {type(value).__name__} {value!r}")
        if integer and not isinstance(value, int):
            self.fail(full, f"must be an integer, got {value!r}")
        if not math.isfinite(value):
            self.fail(full, f"must be finite, got {value!r}")
        if minimum is not None and (value <= minimum if exclusive else value < minimum):
            self.fail(full, f"must be {'>' if exclusive else '>='} {minimum}, got {value!r}")
        return int(value) if integer else float(value)

    def numbers(self, table, name, key, default, *, minimum, exclusive, nonempty=True):
        full = f"{name}.{key}"
        if key not in table:
            return default
        values = table[key]
        if not isinstance(values, list):
            self.fail(full, f"must be a list of numbers, got {type(values).__name__}")
        if nonempty and not values:
            self.fail(full, "must not be empty")
        out = []
        for value in values:
            out.append(self.number({key: value}, name, key, None, minimum=minimum, exclusive=exclusive))
        if len(set(out)) != len(out):
            self.fail(full, f"has repeated values {values!r}")
        return tuple(out)

    def integers(self, table, name, key, default, *, minimum):
        """An integer, or a non-empty list of integers (returned as a tuple), each >= ``minimum``."""
        full = f"{name}.{key}"
        if key not in table or not isinstance(table[key], list):
            return self.number(table, name, key, default, integer=True, minimum=minimum)
        values = table[key]
        if not values:
            self.fail(full, "must not be empty")
        return tuple(self.number({key: value}, name, key, None, integer=True, minimum=minimum)
                     for value in values)

    def names(self, table, name, key, default, choices):
        full = f"{name}.{key}"
        if key not in table:
            return default
        values = table[key]
        if not isinstance(values, list) or not all(isinstance(v, str) for v in values):
            self.fail(full, f"must be a list of names, got {values!r}")
        if not values:
            self.fail(full, "must not be empty")
        for value in values:
            if value not in choices:
                self.fail(full, f"unknown name {value!r} (known: {', '.join(choices)})")
        if len(set(values)) != len(values):
            self.fail(full, f"has repeated values {values!r}")
        return tuple(values)

    def pressures(self, values, key):
        for value in values or ():
            try:
                check_model_pressure(value)
            except InputError as exc:
                self.fail(key, str(exc))
        return values

    def contact_exponent(self, table, name, key, default):
        """The contact exponent alpha (:func:`pipeline.packing.check_contact_exponent`: a number in (1, 4])."""
        if key not in table:
            return default
        try:
            return check_contact_exponent(table[key])
        except InputError as exc:
            self.fail(f"{name}.{key}", str(exc))

    def dimension(self, table, name, key, default):
        """The dimension d: the integer 2 or 3 (:data:`pipeline.dimension.SUPPORTED_DIMENSIONS`), one per config.

        A list (a study mixing dimensions) is refused: the packings of one
        config, and so its datasets and analyses (z_c = 2d, Omega = L^d), have
        one dimension.
        """
        if key not in table:
            return default
        value, full = table[key], f"{name}.{key}"
        allowed = " or ".join(str(d) for d in SUPPORTED_DIMENSIONS)
        if isinstance(value, list):
            self.fail(full, f"one dimension per config, got {value!r}: a study of several dimensions is one "
                            "config per dimension")
        if isinstance(value, bool) or not isinstance(value, int) or value not in SUPPORTED_DIMENSIONS:
            self.fail(full, f"must be {allowed} (2: disks, 3: spheres), got {value!r}")
        return int(value)

    def betas(self, values, key):
        for value in values:
            if value > MAX_BETA:
                self.fail(key, f"beta = {value!r} exceeds {MAX_BETA:g}: beyond it b_par is below the "
                               "round-off of b_perp in the damping matrix")
        return values

    def choice(self, table, name, key, default, choices):
        if key not in table:
            return default
        value = table[key]
        if value not in choices:
            self.fail(f"{name}.{key}", f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def boolean(self, table, name, key, default):
        if key not in table:
            return default
        value = table[key]
        if not isinstance(value, bool):
            self.fail(f"{name}.{key}", f"must be true or false, got {value!r}")
        return value

    def string(self, table, name, key, default, required=False):
        if key not in table:
            if required:
                self.fail(f"{name}.{key}", "is required")
            return default
        value = table[key]
        if not isinstance(value, str):
            self.fail(f"{name}.{key}", f"must be a string, got {value!r}")
        return value


_TABLES = {
    "study": {"name", "description"},
    "ensemble": {f.name for f in dataclasses.fields(EnsembleSettings)},
    "response": {f.name for f in dataclasses.fields(ResponseSettings)},
    "modes": {f.name for f in dataclasses.fields(ModesSettings)},
    "dos": {f.name for f in dataclasses.fields(DOSSettings)},
    "beta_sweep": {f.name for f in dataclasses.fields(BetaSweepSettings)},
    "nonaffinity": {f.name for f in dataclasses.fields(NonaffinitySettings)},
    "critical": {f.name for f in dataclasses.fields(CriticalSettings)},
    "analyses": {f.name for f in dataclasses.fields(AnalysesSettings)},
}


def parse_config(text: str, path: str = "<string>") -> StudyConfig:
    r"""Parse and validate config text; raise :class:`~pipeline.errors.ConfigError` naming the key.

    Examples
    --------
    >>> cfg = parse_config('[study]\nname = "t"\n[ensemble]\npressures = [1e-3]\n')
    >>> cfg.ensemble.n_particles, cfg.response.betas
    (1024, (1.0,))
    >>> parse_config('[study]\nname = "t"\n[ensemble]\npressures = [-1.0]\n')
    Traceback (most recent call last):
    ...
    pipeline.errors.ConfigError: config <string>: key 'ensemble.pressures': must be > 0, got -1.0
    """
    c = _Checker(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config {path}: not valid TOML: {exc}") from None
    for name in data:
        if name not in _TABLES:
            raise ConfigError(
                f"config {path}: unknown table [{name}] (allowed: {', '.join(sorted(_TABLES))})"
            )
    # the tables in the order their checks depend on each other: a config's first error is the one raised
    name, description = _parse_study(c, data)
    ensemble, sizes, fewest = _parse_ensemble(c, data)
    response = _parse_response(c, data, sizes, ensemble.dim)
    modes = _parse_modes(c, data, ensemble.dim)
    dos = _parse_dos(c, data)
    beta_sweep = _parse_beta_sweep(c, data, ensemble, fewest) if "beta_sweep" in data else None
    analyses, too_big = _parse_analyses(c, data, sizes, modes)
    nonaffinity = _parse_nonaffinity(c, data, modes, fewest, too_big) if "nonaffinity" in data else None
    critical = _parse_critical(c, data, analyses) if "critical" in data else None
    return StudyConfig(name=name, description=description, ensemble=ensemble, response=response,
                       modes=modes, dos=dos, beta_sweep=beta_sweep, nonaffinity=nonaffinity,
                       critical=critical, analyses=analyses, source=text, path=path)


def _parse_study(c, data):
    """``[study]``: the study's name (a plain directory name) and description."""
    t = c.table(data, "study", _TABLES["study"], required=True)
    name = c.string(t, "study", "name", None, required=True)
    if not _STUDY_NAME.fullmatch(name):
        c.fail("study.name", f"must be a plain directory name (letters, digits, '.', '_', '+', '-', "
                             f"starting with a letter or digit), got {name!r}")
    return name, c.string(t, "study", "description", "")


def _parse_ensemble(c, data):
    """``[ensemble]``, its sizes N (ascending) and the fewest packings per pressure of any size."""
    t = c.table(data, "ensemble", _TABLES["ensemble"], required=True)
    d = EnsembleSettings()
    ensemble = EnsembleSettings(
        n_particles=c.integers(t, "ensemble", "n_particles", d.n_particles, minimum=16),
        distribution=c.choice(t, "ensemble", "distribution", d.distribution, DISTRIBUTIONS),
        polydispersity=c.number(t, "ensemble", "polydispersity", d.polydispersity, minimum=0, exclusive=True),
        pressures=c.numbers(t, "ensemble", "pressures", None, minimum=0, exclusive=True),
        packings_per_pressure=c.integers(t, "ensemble", "packings_per_pressure", d.packings_per_pressure,
                                         minimum=1),
        seed=c.number(t, "ensemble", "seed", d.seed, integer=True, minimum=0),
        # not given: the default of the dimension ("ladder" for disks, "ladder-stable" for spheres)
        protocol=c.choice(t, "ensemble", "protocol", default_protocol(c.dimension(t, "ensemble", "dim", d.dim)),
                          tuple(PROTOCOLS)),
        contact_exponent=c.contact_exponent(t, "ensemble", "contact_exponent", d.contact_exponent),
        dim=c.dimension(t, "ensemble", "dim", d.dim),
    )
    if ensemble.pressures is None:
        c.fail("ensemble.pressures", "is required")
    c.pressures(ensemble.pressures, "ensemble.pressures")
    if ensemble.polydispersity >= 1:
        c.fail("ensemble.polydispersity", f"must be < 1 (radii must stay positive), got {ensemble.polydispersity}")
    sizes = ensemble.n_particles if isinstance(ensemble.n_particles, tuple) else (ensemble.n_particles,)
    if list(sizes) != sorted(set(sizes)):
        c.fail("ensemble.n_particles", f"sizes must be distinct and ascending, got {list(sizes)}")
    counts = ensemble.packings_per_pressure
    if isinstance(counts, tuple):
        if not isinstance(ensemble.n_particles, tuple):
            c.fail("ensemble.packings_per_pressure",
                   f"a list (one count per size) needs a list of sizes in ensemble.n_particles, got "
                   f"n_particles = {ensemble.n_particles}")
        if len(counts) != len(sizes):
            c.fail("ensemble.packings_per_pressure",
                   f"needs one count per size: {len(counts)} counts for the {len(sizes)} sizes {list(sizes)}")
    fewest = min(counts) if isinstance(counts, tuple) else counts
    return ensemble, sizes, fewest


def _parse_response(c, data, sizes, dim=DIM):
    """``[response]``: the betas and the frequency grid of G*(omega) (eq. osc_eom) and its solver."""
    t = c.table(data, "response", _TABLES["response"])
    d = ResponseSettings()
    response = ResponseSettings(
        betas=c.numbers(t, "response", "betas", d.betas, minimum=0, exclusive=False),
        omega_min=c.number(t, "response", "omega_min", d.omega_min, minimum=0, exclusive=True),
        omega_max=c.number(t, "response", "omega_max", d.omega_max, minimum=0, exclusive=True),
        n_omega=c.number(t, "response", "n_omega", d.n_omega, integer=True, minimum=2),
        method=c.choice(t, "response", "method", d.method, RESPONSE_METHODS),
        prestress=c.boolean(t, "response", "prestress", d.prestress),
        on_failure=c.choice(t, "response", "on_failure", d.on_failure, FAILURE_POLICIES),
    )
    c.betas(response.betas, "response.betas")
    if response.omega_max <= response.omega_min:
        c.fail("response.omega_max",
               f"empty omega range: omega_max ({response.omega_max}) must exceed omega_min ({response.omega_min})")
    cap = dimension(dim).largest_dense(DENSE_MAX_PARTICLES)  # DENSE_MAX_PARTICLES disks, 5461 spheres
    if response.method in DENSE_RESPONSE_SOLVERS and max(sizes) > cap:
        c.fail("response.method",
               f"spectral needs a dense eigendecomposition, which does not fit at n_particles = "
               f"{max(sizes)} (limit {cap}); use direct, amg, krylov or auto")
    return response


def _parse_modes(c, data, dim=DIM):
    """``[modes]``: the relaxational modes of eq. geneigprob (all, dense, or the ``count`` slowest).

    The default ``dense_limit`` is the largest size dense eigensolves allow in
    the config's dimension (:func:`pipeline.modes.dense_size_limit`: 8192
    disks, 5461 spheres, the same matrix size).
    """
    t = c.table(data, "modes", _TABLES["modes"])
    cap = dimension(dim).largest_dense(DENSE_MAX_PARTICLES)
    d = ModesSettings(dense_limit=cap)
    modes = ModesSettings(
        enabled=c.boolean(t, "modes", "enabled", d.enabled),
        method=c.choice(t, "modes", "method", d.method, MODES_METHODS),
        count=c.number(t, "modes", "count", d.count, integer=True, minimum=0),
        dense_limit=c.number(t, "modes", "dense_limit", d.dense_limit, integer=True, minimum=16),
    )
    if modes.dense_limit > cap:
        c.fail("modes.dense_limit", f"{modes.dense_limit} exceeds the largest size dense eigensolves allow "
                                    f"({cap} in d = {dim}, pipeline.modes.dense_size_limit())")
    if modes.enabled and modes.method not in DENSE_MODES_METHODS and modes.count == 0:
        c.fail("modes.count", f"method {modes.method!r} computes the k slowest modes: set count > 0")
    return modes


def _parse_dos(c, data):
    """``[dos]``: the log-spaced bins of the relaxational density of states D(s) and how it is counted."""
    t = c.table(data, "dos", _TABLES["dos"])
    d = DOSSettings()
    dos = DOSSettings(
        n_bins=c.number(t, "dos", "n_bins", d.n_bins, integer=True, minimum=2),
        s_min=c.number(t, "dos", "s_min", d.s_min, minimum=0, exclusive=True),
        s_max=c.number(t, "dos", "s_max", d.s_max, minimum=0, exclusive=True),
        method=c.choice(t, "dos", "method", d.method, DOS_METHODS),
        n_probe=c.number(t, "dos", "n_probe", d.n_probe, integer=True, minimum=2),
        lanczos_steps=c.number(t, "dos", "lanczos_steps", d.lanczos_steps, integer=True, minimum=4),
    )
    if dos.s_max <= dos.s_min:
        c.fail("dos.s_max", f"empty range: s_max ({dos.s_max}) must exceed s_min ({dos.s_min})")
    for key in ("n_probe", "lanczos_steps"):
        if key in t and dos.method != "slq":
            c.fail(f"dos.{key}", f"sets the stochastic Lanczos quadrature: it needs method = \"slq\" "
                                 f"(not {dos.method!r})")
    return dos


def _parse_beta_sweep(c, data, ensemble, fewest):
    """``[beta_sweep]``: the betas of the damping sweep (Fig. 7) at one of the ensemble's pressures."""
    t = c.table(data, "beta_sweep", _TABLES["beta_sweep"])
    if "pressure" not in t:
        c.fail("beta_sweep.pressure", "is required")
    d = BetaSweepSettings(pressure=1.0)
    beta_sweep = BetaSweepSettings(
        pressure=c.number(t, "beta_sweep", "pressure", None, minimum=0, exclusive=True),
        packings=c.number(t, "beta_sweep", "packings", d.packings, integer=True, minimum=1),
        betas=c.numbers(t, "beta_sweep", "betas", d.betas, minimum=0, exclusive=False),
    )
    c.betas(beta_sweep.betas, "beta_sweep.betas")
    if beta_sweep.pressure not in ensemble.pressures:
        c.fail("beta_sweep.pressure",
               f"{beta_sweep.pressure} is not one of ensemble.pressures {list(ensemble.pressures)}")
    if beta_sweep.packings > fewest:
        c.fail("beta_sweep.packings",
               f"{beta_sweep.packings} exceeds ensemble.packings_per_pressure ({fewest})")
    return beta_sweep


def _parse_analyses(c, data, sizes, modes):
    """``[analyses]``, and the sizes too big for the dense modes that ``[modes]`` asks for."""
    t = c.table(data, "analyses", _TABLES["analyses"])
    run = t.get("run", list(AnalysesSettings().run))
    if not isinstance(run, list) or not all(isinstance(a, str) for a in run):
        c.fail("analyses.run", f"must be a list of names, got {run!r}")
    for a in run:
        if a not in ANALYSES:
            c.fail("analyses.run", f"unknown analysis {a!r} (known: {', '.join(ANALYSES)})")
    d = AnalysesSettings()
    analyses = AnalysesSettings(
        run=tuple(run),
        bootstrap=c.number(t, "analyses", "bootstrap", d.bootstrap, integer=True, minimum=1),
        seed=c.number(t, "analyses", "seed", d.seed, integer=True, minimum=0),
        variants_omega_max=c.numbers(t, "analyses", "variants_omega_max", d.variants_omega_max,
                                     minimum=0, exclusive=True),
        variants_s_max=c.numbers(t, "analyses", "variants_s_max", d.variants_s_max, minimum=0, exclusive=True),
        variants_delta_z=c.names(t, "analyses", "variants_delta_z", d.variants_delta_z, DELTA_Z_DEFINITIONS),
        variants_pressures=c.names(t, "analyses", "variants_pressures", d.variants_pressures, PRESSURE_SUBSETS),
        beta_min_factor=c.number(t, "analyses", "beta_min_factor", d.beta_min_factor, minimum=0, exclusive=True),
        beta_max=c.number(t, "analyses", "beta_max", d.beta_max, minimum=0, exclusive=True),
        spearman_threshold=c.number(t, "analyses", "spearman_threshold", d.spearman_threshold,
                                    minimum=0, exclusive=True),
    )
    if analyses.spearman_threshold >= 1:
        c.fail("analyses.spearman_threshold", f"must be < 1, got {analyses.spearman_threshold!r}")
    too_big = [n for n in sizes if modes.enabled and modes.method in DENSE_MODES_METHODS and n > modes.dense_limit]
    if too_big and "dos" not in analyses.run:
        c.fail("modes.method",
               f"dense eigendecomposition does not fit at n_particles = {too_big[0]} (modes.dense_limit "
               f"{modes.dense_limit}); use lobpcg or shift-invert with modes.count > 0, or put \"dos\" in "
               f"analyses.run for D(s) from dos tasks")
    return analyses, too_big


def _parse_nonaffinity(c, data, modes, fewest, too_big):
    """``[nonaffinity]``: the extra modes of Fig. 6 (the non-affinity Gamma, eq. nonaff), with or without eq. V."""
    t = c.table(data, "nonaffinity", _TABLES["nonaffinity"])
    d = NonaffinitySettings()
    nonaffinity = NonaffinitySettings(
        prestress=c.boolean(t, "nonaffinity", "prestress", d.prestress),
        packings=c.number(t, "nonaffinity", "packings", d.packings, integer=True, minimum=1),
    )
    if nonaffinity.packings > fewest:
        c.fail("nonaffinity.packings", f"{nonaffinity.packings} exceeds ensemble.packings_per_pressure "
                                       f"({fewest})")
    if not modes.enabled:
        c.fail("nonaffinity", "needs [modes] enabled = true")
    if too_big:
        c.fail("nonaffinity", f"needs the modes of every packing, which are not computed at n_particles = "
                              f"{too_big[0]} (above modes.dense_limit {modes.dense_limit})")
    return nonaffinity


def _parse_critical(c, data, analyses):
    """``[critical]``: the critical-regime study (issue 24): bulk cut p N^2, sliding windows, compared Delta z."""
    t = c.table(data, "critical", _TABLES["critical"])
    d = CriticalSettings()
    critical = CriticalSettings(
        bulk_p_n2=c.number(t, "critical", "bulk_p_n2", d.bulk_p_n2, minimum=0, exclusive=True),
        window_decades=c.number(t, "critical", "window_decades", d.window_decades, minimum=0, exclusive=True),
        window_start=c.number(t, "critical", "window_start", d.window_start, minimum=0, exclusive=True),
        compare_delta_z=c.names(t, "critical", "compare_delta_z", d.compare_delta_z, DELTA_Z_DEFINITIONS),
    )
    if "collapse" not in analyses.run:
        c.fail("critical", "needs \"collapse\" in analyses.run (its window exponents are G* collapses)")
    return critical


# ----------------------------------------------------------------------------- several sizes
def multi_size(config: StudyConfig) -> bool:
    """Whether ``config`` is a finite-size study (``[ensemble] n_particles`` a list of sizes)."""
    return isinstance(config.ensemble.n_particles, tuple)


def study_sizes(config: StudyConfig) -> tuple[int, ...]:
    r"""The sizes N of a study, ascending: the list ``[ensemble] n_particles``, or its one int.

    Examples
    --------
    >>> cfg = parse_config('[study]\nname = "t"\n[ensemble]\nn_particles = [64, 256]\npressures = [1e-3]\n')
    >>> study_sizes(cfg), size_config(cfg, 256).name
    ((64, 256), 't/N256')
    """
    n = config.ensemble.n_particles
    return tuple(n) if isinstance(n, tuple) else (int(n),)


def size_packings(config: StudyConfig, n: int) -> int:
    """Packings per pressure at size ``n`` of ``config``."""
    sizes = study_sizes(config)
    if n not in sizes:
        raise ConfigError(f"config {config.path}: key 'ensemble.n_particles': {n} is not one of the sizes "
                          f"{list(sizes)}")
    counts = config.ensemble.packings_per_pressure
    return int(counts[sizes.index(n)]) if isinstance(counts, tuple) else int(counts)


def size_config(config: StudyConfig, n: int) -> StudyConfig:
    """The single-size study of size ``n`` of a finite-size study.

    Its ``name`` is ``<study>/N<n>``, so that
    :func:`pipeline.tasks.study_dir` is ``results/<study>/N<n>/``; its
    ensemble has ``n_particles = n`` and that size's packings per pressure;
    everything else (tables, ``source``, ``path``) is ``config``'s. Every
    single-size function (:func:`pipeline.tasks.plan_tasks`,
    :func:`pipeline.datasets.merge_study`, the report) works on it. A
    single-size ``config`` is returned as it is (its files are in
    ``results/<study>/``).

    Raises
    ------
    ConfigError
        ``n`` is not one of the study's sizes.
    """
    count = size_packings(config, n)
    if not multi_size(config):
        return config
    ensemble = dataclasses.replace(config.ensemble, n_particles=int(n), packings_per_pressure=count)
    return dataclasses.replace(config, name=f"{config.name}/N{int(n)}", ensemble=ensemble)


def _single(config: StudyConfig, what: str) -> int:
    if multi_size(config):
        raise ValueError(f"{what} takes a single-size config; use size_config(config, n) for each of "
                         f"the sizes {list(study_sizes(config))}")
    return int(config.ensemble.n_particles)


def plans_modes(config: StudyConfig) -> bool:
    """Whether the (single-size) study computes modes tasks (eq. geneigprob).

    Yes when ``[modes]`` is enabled, unless its method is dense and N exceeds
    ``modes.dense_limit`` (then D(s) comes from dos tasks, :func:`plans_dos`).
    """
    n = _single(config, "plans_modes")
    modes = config.modes
    return modes.enabled and (modes.method not in DENSE_MODES_METHODS or n <= modes.dense_limit)


def plans_dos(config: StudyConfig) -> bool:
    """Whether the (single-size) study computes dos tasks (:func:`pipeline.dos.dos_dataset`).

    Yes when D(s) is wanted (``"dos"`` in ``[analyses] run``) and no modes
    tasks give it (:func:`plans_modes`).
    """
    _single(config, "plans_dos")
    return "dos" in config.analyses.run and not plans_modes(config)


def load_config(path) -> StudyConfig:
    """Read and validate a config file (see :func:`~pipeline.config.parse_config`)."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"config {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config {path}: cannot read: {exc}") from None
    return parse_config(text, str(path))


def default_config_path() -> Path:
    """The embedded default config, ``configs/quick.toml``.

    The package holds it as ``pipeline/quick.toml``: in the source tree a
    symbolic link to ``configs/quick.toml`` (resolved here, so the path is the
    one file that is edited), in an installed package the copy that packaging
    made of it.
    """
    return (Path(__file__).resolve().parent / "quick.toml").resolve()


def config_to_dict(config: StudyConfig) -> dict[str, Any]:
    """Plain-dict view of a config (for hashing and provenance)."""
    return dataclasses.asdict(config)
