"""Planning a study: config -> tasks with content keys, seeds and task files.

A study is split into tasks, each with a key that hashes everything the
task's result depends on (its parameters and the keys of the tasks it reads):

* ``packing``  one jammed packing (N, size distribution, pressure, seed, jamming protocol, and the
  contact exponent alpha of ``[ensemble] contact_exponent`` only when it is not 2: a harmonic
  packing's parameters, and so its key and those of every task that reads it, are what they
  were before the contact law had an exponent; a Hertzian one, alpha = 2.5, has other keys;
  the same for ``[ensemble] dim``, in the parameters only for spheres, d = 3),
* ``response`` G*(omega) of one packing at one beta (eq. osc_eom),
* ``modes``    relaxational modes of one packing at one beta (eq. geneigprob);
  with a ``[nonaffinity]`` table (and ``response.prestress`` off), also
  modes with the pre-stress term of eq. V at beta = 1 on the first packings
  of every pressure, labelled ``prestress=True`` (Fig. 6);
* ``dos``      the modes per bin of D(s) of one packing at one beta, counted
  without computing the modes (:func:`pipeline.dos.dos_dataset`), instead of
  ``modes`` tasks where these are not computed (:func:`pipeline.config.plans_dos`:
  N above ``modes.dense_limit``, or ``[modes]`` disabled);
* ``no_sliding`` the exact beta -> infinity limit of eta_inf of one packing of a beta sweep
  (:func:`pipeline.response.no_sliding_viscosity` with :data:`NO_SLIDING`, sec. V), one per packing
  of ``[beta_sweep]`` (its pressure, its first ``packings``) when the analysis that uses it is wanted
  (``"beta_crossover"`` in ``[analyses] run``, as dos tasks follow ``"dos"``): a result of the
  study, stored with the response in ``gstar.nc`` (:func:`pipeline.datasets.merge_study`), so that
  no report solves it. A new kind: the keys of the other kinds are what they were.

A finite-size study (several sizes, :func:`pipeline.config.study_sizes`) is
the union of its sizes' studies (:func:`pipeline.config.size_config`): their
tasks keep their keys and live in ``N<n>/`` below the study directory
(the ``subdir`` of a :class:`Task`), in one queue ordered so that a partial run is a
balanced, smaller ensemble at every size (:func:`plan_tasks`).

Each task has one file, ``results/<study>/<kind>/<key>.nc``, that records
its key and a checksum of its data inside (:func:`task_file_is_valid`):
changing one beta changes only the keys that depend on it, and a file whose
key does not match, that cannot be read, or whose data no longer match their
checksum (:func:`pipeline.storage.verify_checksum`) is recomputed. Running the tasks is :mod:`pipeline.study`'s
job; merging their files is :func:`pipeline.datasets.merge_study`'s.

Seeds: packing ``k`` at pressure ``p`` gets the seed spawned from
``SeedSequence(ensemble.seed, spawn_key=(crc32(p), k))``, so adding a
pressure or more packings leaves the existing packings unchanged. A dos task
by ``slq`` (whose estimates depend on its probe vectors) gets the seed
spawned from ``SeedSequence(ensemble.seed, spawn_key=(crc32(p), k,
crc32("dos"), crc32(beta)))`` (:func:`task_seed`) in its parameters, with
``n_probe`` and ``lanczos_steps`` (``[dos]``): the tasks of different packings
and betas draw independent probes. The exact methods (``dense``, ``slicing``:
the same counts for every seed, which picks only slicing's certificate
probes) keep seed 0 and their keys.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import warnings
import zlib
from pathlib import Path

import netCDF4
import numpy as np

from pipeline.config import StudyConfig, multi_size, plans_dos, plans_modes, size_config, study_sizes
from pipeline.dimension import DIM
from pipeline.errors import JamrheoWarning
from pipeline.names import TASK_KINDS
from pipeline.packing import CONTACT_EXPONENT
from pipeline.storage import verify_checksum

logger = logging.getLogger(__name__)

#: Bump when the meaning of a task's output changes, to invalidate old files.
TASK_FORMAT = 1
KINDS = TASK_KINDS
#: The parameters of a ``no_sliding`` task: those of :func:`pipeline.response.no_sliding_viscosity`
#: (its defaults, with which the report solved it before it was a task; a test keeps them equal).
NO_SLIDING = {"penalty": 1e6, "tol": 1e-12, "max_iter": 100}


@dataclasses.dataclass(frozen=True)
class Task:
    """One unit of work with its parameters, dependencies and content key."""

    kind: str
    params: dict
    deps: tuple[str, ...] = ()
    key: str = ""
    labels: dict = dataclasses.field(default_factory=dict)  # pressure, packing, beta: for merging
    subdir: str = ""  # N<n> for the tasks of one size of a finite-size study; not part of the key

    @property
    def relpath(self) -> str:
        """Path of the task's file relative to the study directory: ``[<subdir>/]<kind>/<key>.nc``."""
        return f"{self.subdir}/{self.kind}/{self.key}.nc" if self.subdir else f"{self.kind}/{self.key}.nc"

    @property
    def dep_relpaths(self) -> tuple[str, ...]:
        """Paths of the packing files the task reads, relative to the study directory."""
        prefix = f"{self.subdir}/" if self.subdir else ""
        return tuple(f"{prefix}packing/{d}.nc" for d in self.deps)

    def describe(self) -> str:
        """The kind and labels, e.g. ``response pressure=0.001 packing=3 beta=1.0``."""
        return f"{self.kind} " + " ".join(f"{k}={v}" for k, v in self.labels.items())


def _task(kind: str, params: dict, deps: tuple[str, ...], labels: dict) -> Task:
    blob = json.dumps({"kind": kind, "format": TASK_FORMAT, "params": params, "deps": deps},
                      sort_keys=True)
    key = hashlib.sha256(blob.encode()).hexdigest()[:20]
    return Task(kind=kind, params=params, deps=deps, key=key, labels=labels)


def packing_seed(base_seed: int, pressure: float, index: int) -> int:
    """Seed of packing ``index`` at ``pressure``, spawned from the study's base seed.

    Examples
    --------
    >>> packing_seed(1, 1e-3, 0) == packing_seed(1, 1e-3, 0) != packing_seed(1, 1e-3, 1)
    True
    """
    ss = np.random.SeedSequence(base_seed, spawn_key=(zlib.crc32(f"{pressure:.12e}".encode()), index))
    return int(ss.generate_state(1, dtype=np.uint32)[0])


def task_seed(base_seed: int, pressure: float, index: int, kind: str, beta: float) -> int:
    """Seed of the ``kind`` task of packing ``index`` at ``pressure`` and ``beta`` (a dos task's probes).

    Spawned as :func:`packing_seed` is, with the kind and beta in the key:
    independent of the packing's own seed and of every other task's.

    Examples
    --------
    >>> task_seed(1, 1e-3, 0, "dos", 1.0) == task_seed(1, 1e-3, 0, "dos", 1.0) != task_seed(1, 1e-3, 0, "dos", 0.1)
    True
    """
    spawn_key = (zlib.crc32(f"{pressure:.12e}".encode()), index, zlib.crc32(kind.encode()),
                 zlib.crc32(f"{beta:.12e}".encode()))
    return int(np.random.SeedSequence(base_seed, spawn_key=spawn_key).generate_state(1, dtype=np.uint32)[0])


def plan_tasks(config: StudyConfig) -> list[Task]:
    """All tasks of a study in a deterministic order: the queue that :func:`pipeline.study.run_study` runs.

    One size: packings first, then the response, modes and dos tasks that
    read them (and, on a packing of the beta sweep, its ``no_sliding`` task
    after them); within each, the packing index varies slowest, so that a
    partial run is a smaller but balanced ensemble.

    Several sizes: the union of the tasks of every size's study
    (:func:`pipeline.config.size_config`), keys unchanged, each with
    ``subdir = "N<n>"`` and the label ``n_particles``. Each packing is
    followed by its dependents, and the packings are ordered by the fraction
    of their size's ensemble that is complete once they are done
    (``(k + 1) / packings``), then by size, packing index and pressure: a run
    stopped part-way is about the same fraction of the ensemble at every
    size, and of two sizes the smaller finishes first.
    """
    if multi_size(config):
        return _plan_sizes(config)
    ens, resp, modes = config.ensemble, config.response, config.modes
    with_modes, with_dos = plans_modes(config), plans_dos(config)
    with_limits = config.beta_sweep is not None and "beta_crossover" in config.analyses.run
    packings: list[Task] = []
    dependents: list[Task] = []
    # packing index outermost: a run stopped part-way leaves every pressure with
    # (nearly) the same number of finished packings, i.e. a balanced ensemble
    for k in range(ens.packings_per_pressure):
        for p in ens.pressures:
            params = {"n": ens.n_particles, "distribution": ens.distribution, "pressure": p,
                      "seed": packing_seed(ens.seed, p, k), "protocol": ens.protocol}
            if ens.distribution == "polydisperse":
                params["polydispersity"] = ens.polydispersity
            if ens.contact_exponent != CONTACT_EXPONENT:  # harmonic packings keep their keys (module docstring)
                params["contact_exponent"] = ens.contact_exponent
            if ens.dim != DIM:  # so do disks: the dimension enters the key of spheres only
                params["dim"] = ens.dim
            pack = _task("packing", params, (), {"pressure": p, "packing": k})
            packings.append(pack)
            betas = list(resp.betas)
            sweep = config.beta_sweep
            swept = sweep is not None and p == sweep.pressure and k < sweep.packings
            if swept:
                betas += [b for b in sweep.betas if b not in betas]
            for beta in betas:
                labels = {"pressure": p, "packing": k, "beta": beta}
                rparams = {"beta": beta, "omega_min": resp.omega_min, "omega_max": resp.omega_max,
                           "n_omega": resp.n_omega, "method": resp.method, "prestress": resp.prestress,
                           "on_failure": resp.on_failure}
                dependents.append(_task("response", rparams, (pack.key,), labels))
                if with_modes:
                    mparams = {"beta": beta, "method": modes.method, "count": modes.count,
                               "prestress": resp.prestress}
                    dependents.append(_task("modes", mparams, (pack.key,), labels))
                if with_dos:
                    dparams = {"beta": beta, "prestress": resp.prestress, "s_min": config.dos.s_min,
                               "s_max": config.dos.s_max, "n_bins": config.dos.n_bins,
                               "method": config.dos.method}
                    if config.dos.method == "slq":  # the estimates depend on the probes (module docstring)
                        dparams.update(seed=task_seed(ens.seed, p, k, "dos", beta), n_probe=config.dos.n_probe,
                                       lanczos_steps=config.dos.lanczos_steps)
                    dependents.append(_task("dos", dparams, (pack.key,), labels))
            if swept and with_limits:  # the beta -> infinity limit of the sweep's eta_inf: per packing, beta-free
                dependents.append(_task("no_sliding", dict(NO_SLIDING), (pack.key,), {"pressure": p, "packing": k}))
            nonaff = config.nonaffinity
            if (nonaff is not None and nonaff.prestress and not resp.prestress and with_modes
                    and k < nonaff.packings):
                mparams = {"beta": 1.0, "method": modes.method, "count": modes.count, "prestress": True}
                labels = {"pressure": p, "packing": k, "beta": 1.0, "prestress": True}
                dependents.append(_task("modes", mparams, (pack.key,), labels))
    return packings + dependents


def _plan_sizes(config: StudyConfig) -> list[Task]:
    """The tasks of a finite-size study (:func:`plan_tasks`)."""
    groups = []  # (order, [packing task, its dependents...])
    for n in study_sizes(config):
        sub = size_config(config, n)
        count = sub.ensemble.packings_per_pressure
        pressure_index = {p: i for i, p in enumerate(sub.ensemble.pressures)}
        by_packing: dict[str, list[Task]] = {}
        for task in plan_tasks(sub):
            placed = dataclasses.replace(task, subdir=f"N{n}", labels={"n_particles": n, **task.labels})
            by_packing.setdefault(task.deps[0] if task.deps else task.key, []).append(placed)
        for members in by_packing.values():
            k, p = members[0].labels["packing"], members[0].labels["pressure"]
            groups.append((((k + 1) / count, n, k, pressure_index[p]), members))
    groups.sort(key=lambda group: group[0])
    return [task for _, members in groups for task in members]


# ----------------------------------------------------------------------------- task files
def study_dir(config: StudyConfig, results_root="results") -> Path:
    """Directory of a study's files: ``results_root/<study name>``."""
    return Path(results_root) / config.name


def task_file_is_valid(path: Path, key: str) -> bool:
    """True if ``path`` is a complete, intact task file written for ``key``.

    A file that cannot be opened, that belongs to another key, or whose data
    do not match the checksum stored with them is warned about
    (:class:`~pipeline.errors.JamrheoWarning`) and reported invalid, so that
    the caller recomputes it. A file without a checksum (written before
    checksums were stored) is accepted on its key.
    """
    if not path.exists():
        return False
    try:
        with netCDF4.Dataset(path) as nc:
            # datasets carry `task_key`; packing files store meta entries as `meta_<key>`
            ok = key in (getattr(nc, "task_key", None), getattr(nc, "meta_task_key", None))
        intact = verify_checksum(path) if ok else None
    except Exception as exc:  # noqa: BLE001 - netCDF4/HDF5 fail in many ways on a partial file: all mean recompute
        warnings.warn(f"task file {path} is corrupt or partial ({exc.__class__.__name__}); "
                      f"recomputing it", JamrheoWarning, stacklevel=2)
        return False
    if not ok:
        warnings.warn(f"task file {path} does not belong to task {key}; recomputing it",
                      JamrheoWarning, stacklevel=2)
    elif intact is False:
        warnings.warn(f"task file {path} is corrupt: its data do not match their checksum; "
                      f"recomputing it", JamrheoWarning, stacklevel=2)
        return False
    elif intact is None:
        logger.debug("task file %s has no checksum: accepted on its key", path)
    return ok
