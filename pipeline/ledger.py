"""The ledger of a study's finished tasks, kept beside its merged datasets.

A study's task files (``results/<study>/<kind>/<key>.nc``) stay on the
machine that made them; its merged datasets (``gstar.nc``, ``dos.nc``) are
what is committed. When the task files are gone (a new machine, a fresh
clone, a cluster's scratch space wiped), the merged datasets still hold
every finished result, and ``tasks.nc`` beside them (:data:`LEDGER`,
written by :func:`pipeline.datasets.merge_study` after the datasets)
records which tasks they hold: key, kind, labels, the task's wall and CPU
seconds and, for a packing, the per-packing numbers the merge needs (phi,
cell area, Delta z, N', the jamming protocol). A run then resumes from them
(:func:`pipeline.study.run_study`): a task in the ledger is done, and a
packing whose every reading task is done is not made again. This is how a
long study (the critical regime, issue 24) survives a stopped session
without committing its task files: its partial results are committed only
through its own merge, and the next run starts from them.

Restorable kinds (:data:`RESTORABLE`): ``response`` (its G*(omega),
residual and limits are all in ``gstar.nc``), ``no_sliding`` (the beta ->
infinity limit of eta_inf, its residual and iterations, per packing in
``gstar.nc``), ``dos`` when its counts are
exact (``dos.nc``'s ``packing_mode_count``; an estimated count's per-packing
error is not kept, so ``slq`` tasks are computed again) and ``packing``
(through its reading tasks). ``modes`` tasks are not restored: their files
are needed again, and so are their packings.

Which tasks the merged datasets hold is one rule, :func:`held_tasks`: the run
and ``status`` (:func:`pipeline.study.finished_tasks`) and the merge (which
restores those results, :func:`pipeline.datasets.merge_study`) both ask it.
A study's ledgers (one per size directory) are read through
:class:`StudyLedgers`, each once however many callers ask.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import netCDF4
import numpy as np
import xarray as xr

from pipeline.errors import JamrheoWarning
from pipeline.storage import verify_checksum, write_dataset

logger = logging.getLogger(__name__)

#: The ledger's file name, in the directory of the merged datasets it describes.
LEDGER = "tasks.nc"
#: Task kinds whose results a merged dataset holds completely.
RESTORABLE = ("packing", "response", "dos", "no_sliding")
#: The restorable kinds whose results, not only their packings' numbers, the merged datasets hold.
RESULT_KINDS = tuple(kind for kind in RESTORABLE if kind != "packing")
#: Per-packing numbers a packing row carries (the merge's per-packing coordinates and attributes).
PACKING_FIELDS = ("phi", "volume", "delta_z", "n_particles")
#: Per-packing text entries a packing row carries (the jamming protocol, as the packing files record it).
PACKING_TEXT = ("protocol", "protocol_parameters")


def task_cost(path) -> tuple[float, float] | None:
    """``(wall, cpu)`` seconds a task file records (a packing file as ``meta_`` entries), or None.

    Returns None for a file that cannot be opened or did not record its time.
    """
    try:
        with netCDF4.Dataset(path) as nc:
            attrs = {name: nc.getncattr(name) for name in nc.ncattrs()}
    except OSError:  # a partial file: not finished
        return None
    wall = attrs.get("task_wall_time", attrs.get("meta_task_wall_time"))
    cpu = attrs.get("task_cpu_time", attrs.get("meta_task_cpu_time"))
    if wall is None:
        return None
    return float(wall), float(cpu) if cpu is not None else float("nan")


def write_ledger(root, rows: list[dict], *, datasets: list[str]) -> Path:
    """Write ``root/tasks.nc``: one entry per finished task that the merged ``datasets`` hold.

    Parameters
    ----------
    root : path
        The directory of the merged datasets.
    rows : list of dict
        Per task: ``key``, ``kind``, ``wall_time``, ``cpu_time`` and, for a packing, the
        :data:`PACKING_FIELDS` and :data:`PACKING_TEXT` entries.
    datasets : list of str
        The file names (in ``root``) of the merged datasets the rows' results are in; the ledger
        is only trusted while every one of them is intact (:func:`read_ledger`).
    """
    path = Path(root) / LEDGER
    n = len(rows)

    def column(name, default=np.nan):
        return np.array([row.get(name, default) for row in rows], dtype=float)

    def text(name):
        return np.array([str(row.get(name, "")) for row in rows], dtype=object)

    data = {"key": ("task", text("key")), "kind": ("task", text("kind")),
            "wall_time": ("task", column("wall_time"), {"units": "s", "long_name": "task wall time"}),
            "cpu_time": ("task", column("cpu_time"), {"units": "s", "long_name": "task CPU time"})}
    data.update({name: ("task", column(name)) for name in PACKING_FIELDS})
    data.update({name: ("task", text(name)) for name in PACKING_TEXT})
    ds = xr.Dataset(data, coords={"task": np.arange(n)},
                    attrs={"title": "jamrheo: the finished tasks the merged datasets beside this file hold",
                           "datasets": ",".join(datasets)})
    write_dataset(ds, path)
    return path


def read_ledger(root) -> dict[str, dict]:
    """The rows of ``root/tasks.nc`` by task key; empty when there is none or it cannot be trusted.

    A ledger is trusted only while it and every merged dataset it names are
    intact (:func:`pipeline.storage.verify_checksum`); otherwise it is warned
    about (:class:`~pipeline.errors.JamrheoWarning`) and ignored, so that the
    tasks are computed again.
    """
    root = Path(root)
    path = root / LEDGER
    if not path.exists():
        return {}
    try:
        with xr.open_dataset(path) as ds:
            ds = ds.load()
        names = [name for name in str(ds.attrs.get("datasets", "")).split(",") if name]
        broken = [name for name in [LEDGER, *names] if verify_checksum(root / name) is not True]
    except Exception as exc:  # noqa: BLE001 - a partial or foreign file: computed again
        broken, names = [f"{LEDGER} ({exc.__class__.__name__})"], []
    if broken:
        warnings.warn(f"the task ledger {path} is not trusted ({', '.join(broken)} missing, changed or "
                      f"unreadable): its tasks are computed again", JamrheoWarning, stacklevel=2)
        return {}
    rows = {}
    for i in range(ds.sizes["task"]):
        row = {name: ds[name].values[i].item() for name in ds.data_vars}
        row = {k: v for k, v in row.items() if not (isinstance(v, float) and np.isnan(v)) and v != ""}
        rows[row["key"]] = row
    return rows


class StudyLedgers:
    """The ledgers of one study directory (``root`` and its ``N<n>/`` size directories), each read once.

    Reading a ledger verifies it and every merged dataset it names
    (:func:`read_ledger`); a ledger is read only when a caller first asks
    for the rows of a task of its directory.

    Parameters
    ----------
    root : path
        The study directory (:func:`pipeline.tasks.study_dir`).
    """

    def __init__(self, root):
        self.root = Path(root)
        self._rows: dict[str, dict] = {}

    def rows(self, task) -> dict[str, dict]:
        """The rows by key of the ledger of ``task``'s directory (``task.subdir``, "" for the study's own)."""
        if task.subdir not in self._rows:
            self._rows[task.subdir] = read_ledger(self.root / task.subdir if task.subdir else self.root)
        return self._rows[task.subdir]


def held_tasks(tasks, root, ledger_rows, done=frozenset()) -> dict[str, dict]:
    """The rule of the ledger: the ``tasks`` that the merged datasets hold without their task file.

    * A task of a kind of :data:`RESULT_KINDS` is held when the ledger lists
      its key with its kind and its file is absent. A file that is there is
      never replaced by held results: a valid one is used, a damaged one is
      computed again.
    * A packing is held when the ledger lists it, its file is absent, and
      every task that reads it is done (in ``done``) or held: it is not needed
      again.

    Parameters
    ----------
    tasks : list of pipeline.tasks.Task
        The plan (:func:`pipeline.tasks.plan_tasks`), or the part of it asked about.
    root : path
        The study directory the tasks' ``relpath`` are relative to.
    ledger_rows : callable
        ``ledger_rows(task)``: the rows by key of the ledger of the task's
        directory (:meth:`StudyLedgers.rows`, or one directory's :func:`read_ledger`);
        called only for tasks whose file is absent.
    done : set of str
        The keys of the tasks whose files are valid.

    Returns
    -------
    dict
        ``{key: ledger row}`` of the held tasks.
    """
    root = Path(root)

    def listed(task):
        if (root / task.relpath).exists():
            return None
        row = ledger_rows(task).get(task.key)
        return row if row is not None and row.get("kind") == task.kind else None

    held = {}
    for task in tasks:
        if task.kind in RESULT_KINDS and task.key not in done and (row := listed(task)) is not None:
            held[task.key] = row
    readers: dict[str, list[str]] = {}
    for task in tasks:
        for dep in task.deps:
            readers.setdefault(dep, []).append(task.key)
    for task in tasks:
        if task.kind == "packing" and task.key not in done and (row := listed(task)) is not None \
                and all(reader in done or reader in held for reader in readers.get(task.key, ())):
            held[task.key] = row
    return held
