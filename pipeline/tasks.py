"""Planning a study: config -> tasks with content keys, seeds and task files.

A study is split into tasks, each with a key that hashes everything the
task's result depends on (its parameters and the keys of the tasks it reads):

* ``packing``  one jammed packing (N, size distribution, pressure, seed),
* ``response`` G*(omega) of one packing at one beta (eq. osc_eom),
* ``modes``    relaxational modes of one packing at one beta (eq. geneigprob);
  with a ``[nonaffinity]`` table (and ``response.prestress`` off), also
  modes with the pre-stress term of eq. V at beta = 1 on the first packings
  of every pressure, labelled ``prestress=True`` (Fig. 6).

Each task has one file, ``results/<study>/<kind>/<key>.nc``, that records
its key and a checksum of its data inside (:func:`task_file_is_valid`):
changing one beta changes only the keys that depend on it, and a file whose
key does not match, that cannot be read, or whose data no longer match their
checksum (:func:`pipeline.storage.verify_checksum`) is recomputed. Running the tasks is :mod:`pipeline.study`'s
job; merging their files is :func:`pipeline.datasets.merge_study`'s.

Seeds: packing ``k`` at pressure ``p`` gets the seed spawned from
``SeedSequence(ensemble.seed, spawn_key=(crc32(p), k))``, so adding a
pressure or more packings leaves the existing packings unchanged.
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

from pipeline.config import StudyConfig
from pipeline.errors import JamrheoWarning
from pipeline.storage import verify_checksum

logger = logging.getLogger(__name__)

#: Bump when the meaning of a task's output changes, to invalidate old files.
TASK_FORMAT = 1
KINDS = ("packing", "response", "modes")


@dataclasses.dataclass(frozen=True)
class Task:
    """One unit of work with its parameters, dependencies and content key."""

    kind: str
    params: dict
    deps: tuple[str, ...] = ()
    key: str = ""
    labels: dict = dataclasses.field(default_factory=dict)  # pressure, packing, beta: for merging

    @property
    def relpath(self) -> str:
        """Path of the task's file relative to the study directory: ``<kind>/<key>.nc``."""
        return f"{self.kind}/{self.key}.nc"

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


def plan_tasks(config: StudyConfig) -> list[Task]:
    """All tasks of a study, packings first, in a deterministic order.

    Within each stage the packing index varies slowest, so that a partial run
    is a smaller but balanced ensemble.
    """
    ens, resp, modes = config.ensemble, config.response, config.modes
    packings: list[Task] = []
    dependents: list[Task] = []
    # packing index outermost: a run stopped part-way leaves every pressure with
    # (nearly) the same number of finished packings, i.e. a balanced ensemble
    for k in range(ens.packings_per_pressure):
        for p in ens.pressures:
            params = {"n": ens.n_particles, "distribution": ens.distribution, "pressure": p,
                      "seed": packing_seed(ens.seed, p, k)}
            if ens.distribution == "polydisperse":
                params["polydispersity"] = ens.polydispersity
            pack = _task("packing", params, (), {"pressure": p, "packing": k})
            packings.append(pack)
            betas = list(resp.betas)
            sweep = config.beta_sweep
            if sweep is not None and p == sweep.pressure and k < sweep.packings:
                betas += [b for b in sweep.betas if b not in betas]
            for beta in betas:
                labels = {"pressure": p, "packing": k, "beta": beta}
                rparams = {"beta": beta, "omega_min": resp.omega_min, "omega_max": resp.omega_max,
                           "n_omega": resp.n_omega, "method": resp.method, "prestress": resp.prestress,
                           "on_failure": resp.on_failure}
                dependents.append(_task("response", rparams, (pack.key,), labels))
                if modes.enabled:
                    mparams = {"beta": beta, "method": modes.method, "count": modes.count,
                               "prestress": resp.prestress}
                    dependents.append(_task("modes", mparams, (pack.key,), labels))
            nonaff = config.nonaffinity
            if (nonaff is not None and nonaff.prestress and not resp.prestress and modes.enabled
                    and k < nonaff.packings):
                mparams = {"beta": 1.0, "method": modes.method, "count": modes.count, "prestress": True}
                labels = {"pressure": p, "packing": k, "beta": 1.0, "prestress": True}
                dependents.append(_task("modes", mparams, (pack.key,), labels))
    return packings + dependents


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
