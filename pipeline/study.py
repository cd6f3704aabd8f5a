"""Running a study: tasks -> per-task files -> merged datasets.

:func:`pipeline.tasks.plan_tasks` splits a study into keyed tasks; this
module runs them. Each task writes ``results/<study>/<kind>/<key>.nc``
atomically (temporary name, then rename) and records its key inside the
file. Re-running a config skips every task whose file is present and valid;
killing a run loses at most the tasks in flight; a corrupt or partial file
is detected, warned about and recomputed. The tasks form one queue in the
order of :func:`pipeline.tasks.plan_tasks`, each started as soon as the
packing it reads is done (no stage barrier; a finite-size study runs every
size's tasks in it, :func:`run_study`); each task file records the task's
wall and CPU seconds (:func:`task_times`). Tasks run in-process
(``workers=1``), in local processes (``workers>1``) or on a Dask distributed
cluster (``scheduler=ADDRESS``): every path calls the same
:func:`execute_task`, so they give identical files. The finished task files
are merged by :func:`pipeline.datasets.merge_study`; every run appends its
summary to ``run_log.jsonl`` (:func:`total_wall_time`). Where the task files
are gone but the merged datasets are there (committed, on another machine),
a run resumes from them: the ledger beside them (:mod:`pipeline.ledger`)
names the tasks they hold, which are done (:func:`finished_tasks`).

Safety (issue 10):

* two runs of one study share the work: each task runs under a lock file
  ``<kind>/<key>.nc.lock`` (:func:`pipeline.storage.exclusive_lock`, PID and
  host inside; the lock of a process that died is broken), so a second run
  skips the tasks the first is computing, and the tasks that depend on them;
* a run first removes the temporaries that killed runs left behind
  (:func:`pipeline.storage.clean_stale_temporaries`), and refuses a study
  whose estimated memory (:func:`pipeline.resources.study_memory`) exceeds
  what is available, or whose files (every task file and the merged
  datasets, :func:`pipeline.resources.task_disk`) would not fit in the free
  space of the results' file system plus what the study holds there already;
* paths are resolved on the client: Dask workers get absolute paths, a
  marker file written by the client must be visible to every worker before
  any task runs, and every task file a worker reports written must be
  visible to the client afterwards; otherwise the run fails with one line
  saying the results directory must be on a file system the workers share;
* the packing of a response or modes task must be in force balance
  (:func:`pipeline.packing.check_force_balance`); its residual is recorded
  in the task file (``packing_residual``).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
import uuid
import warnings
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor
from concurrent.futures import wait as futures_wait
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from pipeline.config import StudyConfig, plans_dos, plans_modes, size_config, study_sizes
from pipeline.datasets import merge_study, modes_dataset, no_sliding_dataset, response_dataset
from pipeline.dos import dos_dataset
from pipeline.dos import resolve_method as resolve_dos_method
from pipeline.errors import InputError, JamrheoWarning
from pipeline.ledger import StudyLedgers, held_tasks, task_cost
from pipeline.packing import check_force_balance
from pipeline.packing_io import read_packing, write_packing
from pipeline.resources import FILE_OVERHEAD, check_disk, check_memory, merged_disk, study_memory, task_disk
from pipeline.storage import atomic_path, clean_stale_temporaries, exclusive_lock, write_dataset
from pipeline.tasks import KINDS, plan_tasks, study_dir, task_file_is_valid

logger = logging.getLogger(__name__)

#: Seconds to wait for a Dask scheduler to answer before giving up.
SCHEDULER_TIMEOUT = 5
_SHARED_FS = ("the results directory {root} must be on a file system the Dask workers share "
              "(give --results a path on a shared file system)")


def execute_task(kind: str, params: dict, key: str, out: str, dep_paths: tuple[str, ...]) -> str:
    """Compute one task and write its file atomically; returns the path.

    A plain top-level function of plain arguments, so that local process
    pools and Dask workers can run it.
    """
    # One BLAS thread per task: parallelism comes from the workers, and results are
    # bitwise identical whichever executor runs the task (Dask workers pin BLAS to
    # one thread; a local process would otherwise use all cores).
    with threadpool_limits(limits=1):
        return _execute_task(kind, params, key, out, dep_paths)


def _execute_task(kind, params, key, out, dep_paths):
    start, cpu = time.perf_counter(), time.process_time()

    def spent():  # the task's cost, recorded in its file: a study's budget is made of them
        return {"task_wall_time": time.perf_counter() - start, "task_cpu_time": time.process_time() - cpu}

    if kind == "packing":
        kwargs = dict(params)
        n, pressure = kwargs.pop("n"), kwargs.pop("pressure")
        from pipeline.jamming import make_packing  # Numba: only a packing task needs it
        from pipeline.jamming_checkpoint import checkpoint_path

        # a packing of an hour survives a stopped run: the next run resumes it (the same bits)
        resume = checkpoint_path(out)
        packing = make_packing(n, pressure, **kwargs, checkpoint=resume)
        packing.meta.update(task_key=key, **spent())
        write_packing(packing, out)
        resume.unlink(missing_ok=True)  # only once the packing is stored
        return out
    packing = read_packing(dep_paths[0])
    residual = check_force_balance(packing, where=dep_paths[0])
    if kind == "response":
        ds = response_dataset(packing, **params)
    elif kind == "modes":
        kwargs = dict(params)
        count = kwargs.pop("count")
        ds = modes_dataset(packing, k=count or None, **kwargs)
    elif kind == "dos":
        ds = dos_dataset(packing, **params)
    elif kind == "no_sliding":
        ds = no_sliding_dataset(packing, **params)
    else:  # pragma: no cover - plan_tasks makes only the kinds above
        raise ValueError(f"unknown task kind {kind!r}")
    ds.attrs.update(task_key=key, packing_residual=residual, **spent())
    write_dataset(ds, out)
    return out


def lock_path(out) -> Path:
    """The lock file of the task whose file is ``out``: ``out`` + ``.lock``."""
    return Path(f"{out}.lock")


def run_task(kind: str, params: dict, key: str, out: str, dep_paths: tuple[str, ...],
             numba_threads: int | None = None) -> str:
    """Run one task under its lock; return ``"done"``, ``"skipped"`` or ``"locked"``.

    ``"locked"``: another process holds the task's lock (it is computing
    it); ``"skipped"``: the task's file became valid while this run waited
    (another run finished it). A plain top-level function of plain arguments,
    like :func:`execute_task`, which it calls.  ``numba_threads``: threads of
    the parallel FIRE kernel (large packings) for this task, default all of
    Numba's; the packing does not depend on it.
    """
    import numba  # the threads of the FIRE kernel: imported where a task runs, not by `status`

    previous = numba.get_num_threads()
    if numba_threads is not None:
        numba.set_num_threads(max(1, min(int(numba_threads), numba.config.NUMBA_NUM_THREADS)))
    try:
        return _run_locked(kind, params, key, out, dep_paths)
    finally:
        numba.set_num_threads(previous)


def _run_locked(kind, params, key, out, dep_paths):
    with exclusive_lock(lock_path(out)) as mine:
        if not mine:
            return "locked"
        if Path(out).exists():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", JamrheoWarning)  # the runner warned already
                if task_file_is_valid(Path(out), key):
                    return "skipped"
        execute_task(kind, params, key, out, dep_paths)
        return "done"


# ----------------------------------------------------------------------------- running
@dataclasses.dataclass
class RunSummary:
    """What one run did: tasks done, skipped (already done), failed, blocked and locked, and its wall time."""

    done: int = 0
    skipped: int = 0
    failed: int = 0
    blocked: int = 0
    locked: int = 0
    wall_time: float = 0.0
    failures: list[str] = dataclasses.field(default_factory=list)

    def line(self) -> str:
        """One-line summary, as the CLI prints it."""
        text = (f"{self.done} tasks done, {self.skipped} skipped (already done), "
                f"{self.failed} failed")
        if self.blocked:
            text += f", {self.blocked} not run (their packing failed)"
        if self.locked:
            text += f", {self.locked} left to another run of this study (locked)"
        return text + f", wall time {self.wall_time:.1f} s"


def task_status(config: StudyConfig, results_root="results", *, per_size: bool = False) -> dict:
    """``{kind: (done, total)}`` without running anything.

    With ``per_size``, keyed by ``(n_particles, kind)`` instead (the sizes
    of a finite-size study counted apart).
    """
    root = study_dir(config, results_root)
    tasks = plan_tasks(config)
    return _count_done(tasks, finished_tasks(tasks, root), study_sizes(config)[0], per_size)


def _count_done(tasks, finished, one_size, per_size) -> dict:
    """:func:`task_status` of the planned ``tasks`` whose keys ``finished`` are done."""
    status = {}
    for task in tasks:
        key = (task.labels.get("n_particles", one_size), task.kind) if per_size else task.kind
        done, total = status.get(key, (0, 0))
        status[key] = (done + (task.key in finished), total + 1)
    return status


def finished_tasks(tasks, root, *, ledgers: StudyLedgers | None = None) -> set[str]:
    """The keys of the ``tasks`` that are done: their file is valid, or the merged datasets hold them.

    A task without a valid file is done when the ledger beside the merged
    datasets of its size holds it (:func:`pipeline.ledger.held_tasks`, the
    rule the merge restores by: a response or dos task listed there whose
    file is absent, a packing listed there whose readers are all done).
    Everything else is computed. ``ledgers``: the study's ledgers, read once
    for every caller that shares them (:class:`pipeline.ledger.StudyLedgers`;
    default: read here).
    """
    root = Path(root)
    done = {task.key for task in tasks if task_file_is_valid(root / task.relpath, task.key)}
    ledgers = StudyLedgers(root) if ledgers is None else ledgers
    return done | set(held_tasks(tasks, root, ledgers.rows, done))


class _NoProgress:
    """Progress bar that shows nothing (when ``run_study`` gets no ``progress``)."""

    def update(self, n=1):
        pass

    def close(self):
        pass


class _Queue:
    """The tasks of a run in priority order, started as their packings are done.

    A task runs once every task it reads is done (or was already); a task
    whose packing failed is blocked, one whose packing another run holds is
    left to that run (locked). At most ``limit`` tasks are in flight, always
    the first ready ones of the plan's order (:func:`pipeline.tasks.plan_tasks`),
    so that the workers stay busy without stage barriers and a partial run is
    the ensemble the plan's order promises.
    """

    def __init__(self, tasks, root, summary, bar):
        self.root, self.summary, self.bar = root, summary, bar
        self.state: dict[str, str] = {}  # key -> done | failed | waiting
        self.written: list = []
        self.invisible: list = []  # done by a Dask worker, but not visible here
        self.pending = []
        finished = finished_tasks(tasks, root)
        for task in tasks:
            if task.key in finished:
                summary.skipped += 1
                self.state[task.key] = "done"
                bar.update()
            else:
                self.pending.append(task)

    def args(self, task):
        return (task.kind, task.params, task.key, str(self.root / task.relpath),
                tuple(str(self.root / d) for d in task.dep_relpaths))

    def ready(self, room: int):
        """Up to ``room`` tasks to start now, in plan order; settles blocked and locked tasks on the way."""
        out, keep = [], []
        for i, task in enumerate(self.pending):
            if len(out) >= room:
                keep.extend(self.pending[i:])
                break
            deps = [self.state.get(d) for d in task.deps]
            if "failed" in deps:
                self.summary.blocked += 1
                self.state[task.key] = "failed"
                self.bar.update()
            elif "waiting" in deps:  # its packing is another run's
                self.summary.locked += 1
                self.state[task.key] = "waiting"
                self.bar.update()
            elif all(d == "done" for d in deps):
                out.append(task)
            else:
                keep.append(task)
        self.pending = keep
        return out

    def finish(self, task, result, check_visible=False):
        if result == "done":
            self.summary.done += 1
            self.written.append(task)
            if check_visible and not (self.root / task.relpath).exists():
                self.invisible.append(task)
                self.state[task.key] = "failed"  # its dependents could not read it
            else:
                self.state[task.key] = "done"
        elif result == "skipped":
            self.summary.skipped += 1
            self.state[task.key] = "done"
        else:  # "locked": another run computes it
            self.summary.locked += 1
            self.state[task.key] = "waiting"
        self.bar.update()

    def fail(self, task, exc):
        _record_failure(self.summary, task, exc)
        self.state[task.key] = "failed"
        self.bar.update()

    def stuck(self):
        """Tasks that can never start (a dependency outside the plan): failed, so that the run ends."""
        for task in self.pending:
            self.fail(task, InputError(f"reads tasks that are not in the plan: {', '.join(task.deps)}"))
        self.pending = []


def _run_queue(tasks, root, executor_kind, pool, limit, progress, summary) -> _Queue:
    """Run ``tasks`` (plan order) inline, in a process pool or on Dask with at most ``limit`` in flight."""
    bar = progress(len(tasks), "tasks") if progress else _NoProgress()
    try:
        queue = _Queue(tasks, root, summary, bar)
        if executor_kind == "inline":  # run now, in plan order, so that the bar advances per task
            while queue.pending:
                batch = queue.ready(1)  # the first ready task: each task's packing runs before it
                if not batch:
                    queue.stuck()
                for task in batch:
                    try:
                        queue.finish(task, run_task(*queue.args(task)))
                    except Exception as exc:  # noqa: BLE001 - a failed task must not stop the others
                        queue.fail(task, exc)
            return queue
        if executor_kind == "dask":
            from distributed import wait as dask_wait

            def wait(futures):
                return dask_wait(futures, return_when="FIRST_COMPLETED").done
        else:
            def wait(futures):
                return futures_wait(futures, return_when=FIRST_COMPLETED).done
        order = {task.key: i for i, task in enumerate(tasks)}
        in_flight = {}
        while queue.pending or in_flight:
            if not queue.invisible:  # files the client cannot see: finish what runs, start nothing
                for task in queue.ready(limit - len(in_flight)):
                    # one Numba thread per task where the workers are the parallelism (several threads per
                    # process on shared cores wait at the parallel kernel's barriers: measured 24x slower)
                    if executor_kind == "dask":  # higher runs first: the plan's order
                        fut = pool.submit(run_task, *queue.args(task), 1, pure=False, key=f"{task.kind}-{task.key}",
                                          priority=-order[task.key])
                    else:
                        fut = pool.submit(run_task, *queue.args(task), 1)
                    in_flight[fut] = task
            if not in_flight:
                if queue.invisible:
                    break
                queue.stuck()
                continue
            for fut in wait(list(in_flight)):
                task = in_flight.pop(fut)
                try:
                    queue.finish(task, fut.result(), check_visible=executor_kind == "dask")
                except Exception as exc:  # noqa: BLE001 - a failed task must not stop the others
                    queue.fail(task, exc)
        return queue
    finally:
        bar.close()


def _record_failure(summary, task, exc):
    summary.failed += 1
    message = f"{task.describe()}: {exc.__class__.__name__}: {exc}"
    summary.failures.append(message)
    logger.error("task failed: %s", message)


def _size_configs(config: StudyConfig) -> list[StudyConfig]:
    """The single-size studies of ``config`` (itself when it has one size)."""
    return [size_config(config, n) for n in study_sizes(config)]


def _memory_estimate(config: StudyConfig, workers: int) -> int:
    """:func:`pipeline.resources.study_memory` of the largest of ``config``'s sizes.

    A size whose modes are replaced by dos tasks (:func:`pipeline.config.plans_modes`) is
    estimated without modes tasks, with its dos tasks (:func:`pipeline.config.plans_dos`).
    """
    estimates = []
    for sub in _size_configs(config):
        if sub.modes.enabled and not plans_modes(sub):
            sub = dataclasses.replace(sub, modes=dataclasses.replace(sub.modes, enabled=False))
        dos_method = resolve_dos_method(sub.dos.method, study_sizes(sub)[0]) if plans_dos(sub) else None
        estimates.append(study_memory(sub, workers, dos_method=dos_method))
    return max(estimates)


def study_disk(config: StudyConfig, results_root="results") -> tuple[int, int]:
    """Bytes the study's files take once it is done (estimate), and the bytes of its finished task files.

    Every task file not yet written at most (:func:`pipeline.resources.task_disk`),
    the finished ones as they are, and the merged datasets
    (:func:`pipeline.resources.merged_disk`, written anew by every run). The
    second number is what the study directory holds of the first already:
    :func:`run_study` refuses a study whose estimate exceeds the free space
    plus that (:func:`pipeline.resources.check_disk`).
    """
    root = study_dir(config, results_root)
    one_size = study_sizes(config)[0]
    total = held = 0
    for task in plan_tasks(config):
        n = task.labels.get("n_particles", one_size)
        path = root / task.relpath
        size = path.stat().st_size if path.exists() else 0
        dim = config.ensemble.dim
        total += (size or _task_disk(task, n, dim)) + merged_disk(task.kind, n, task.params, dim=dim)
        held += size
    total += 3 * FILE_OVERHEAD * len(study_sizes(config))  # gstar.nc, modes.nc, dos.nc per size
    return int(total), int(held)


def _task_disk(task, n: int, dim: int = 2) -> int:
    """:func:`pipeline.resources.task_disk` of ``task``; a no_sliding file (three scalars) is one file's overhead.

    ``task_disk`` does not know the no_sliding kind (it raises for a kind it does not know); its
    few bytes of data are within the overhead.
    """
    return FILE_OVERHEAD if task.kind == "no_sliding" else task_disk(task.kind, n, task.params, dim=dim)


def run_study(config: StudyConfig, *, results_root="results", workers: int = 1,
              scheduler: str | None = None, progress=None, merge: bool = True) -> RunSummary:
    """Run (or resume) every task of a study, then merge the datasets.

    The tasks run in the order of :func:`pipeline.tasks.plan_tasks`, each as
    soon as the packing it reads is done, in one queue: a finite-size study
    (several sizes) runs every size's tasks in it, then merges each size into
    ``results/<study>/N<n>/`` (:func:`pipeline.datasets.merge_study` of
    :func:`pipeline.config.size_config`).

    Parameters
    ----------
    config : StudyConfig
    results_root : path
        Results go to ``results_root/<study name>/`` (resolved to an absolute
        path here, on the client).
    workers : int
        1 runs tasks in this process; more uses a local process pool.
    scheduler : str, optional
        Address of a running Dask distributed scheduler (overrides ``workers``).
    progress : callable, optional
        ``progress(total, description)`` returning an object with ``update()``
        and ``close()`` (the CLI passes tqdm); updated once per task.

    Raises
    ------
    InputError
        The study directory cannot be written; the study needs more memory
        than is available (local runs) or more disk space than is free; the scheduler cannot be reached; the
        results directory is not shared with the Dask workers.
    """
    start = time.perf_counter()
    results_root = Path(results_root).expanduser().resolve()
    root = study_dir(config, results_root)
    if scheduler is None:
        check_memory(_memory_estimate(config, workers),
                     f"study {config.name!r} with {workers} worker{'s' if workers != 1 else ''}")
    total, held = study_disk(config, results_root)
    check_disk(total, root, f"study {config.name!r}", held=held)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the study directory {root}: {exc.strerror or exc}") from None
    with atomic_path(root / "config.toml") as tmp:
        tmp.write_text(config.source)
    clean_stale_temporaries(root)
    tasks = plan_tasks(config)
    summary = RunSummary()
    finished = False
    try:
        if scheduler is not None:
            with _dask_client(scheduler) as client:
                _check_shared(client, root)
                queue = _run_queue(tasks, root, "dask", client, len(tasks), progress, summary)
                if queue.invisible:
                    raise InputError(f"{len(queue.invisible)} of {len(queue.written)} task files the Dask workers "
                                     f"wrote are not visible here: " + _SHARED_FS.format(root=root))
        elif workers > 1:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                _run_queue(tasks, root, "process", pool, workers, progress, summary)
        else:
            _run_queue(tasks, root, "inline", None, 1, progress, summary)
        if merge:
            for sub in _size_configs(config):
                merge_study(sub, results_root, tasks=plan_tasks(sub))
        finished = True
    finally:
        # an interrupted run is logged too, so the study's total wall time stays right
        summary.wall_time = time.perf_counter() - start
        _log_run(root, summary, workers=workers, scheduler=scheduler, interrupted=not finished)
    return summary


def merge_finished(config: StudyConfig, results_root="results") -> dict:
    """Merge what a study has finished, without running anything (``jamrheo merge``).

    Every size's finished tasks (files, and the results the ledger of an
    earlier merge holds) go into its merged datasets and ledger
    (:func:`pipeline.datasets.merge_study`): how a stopped long study commits
    its partial results, from which any machine resumes it.

    Returns
    -------
    dict
        ``{n_particles: {name: path}}`` of the datasets written per size.
    """
    results_root = Path(results_root).expanduser().resolve()
    return {sub.ensemble.n_particles: merge_study(sub, results_root, tasks=plan_tasks(sub))
            for sub in _size_configs(config)}


def _dask_client(address: str):
    """A Dask ``Client`` of the scheduler at ``address``, or one line saying why there is none."""
    try:
        from distributed import Client
    except ImportError:
        raise InputError("--scheduler needs the 'distributed' package (pip install distributed)") from None
    try:
        return Client(address, timeout=SCHEDULER_TIMEOUT)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        detail = str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
        raise InputError(f"cannot reach the Dask scheduler at {address!r} within {SCHEDULER_TIMEOUT} s: "
                         f"{detail}") from None


def path_visible(path: str) -> bool:
    """Whether ``path`` exists here (run on each Dask worker by the shared-file-system check)."""
    return os.path.exists(path)


def _check_shared(client, root: Path) -> None:
    """Fail unless every Dask worker sees a marker file the client wrote in ``root``."""
    marker = root / f".workers-see-this-{uuid.uuid4().hex}"
    marker.write_text("written by the client of a jamrheo run\n")
    try:
        seen = client.run(path_visible, str(marker))
    finally:
        marker.unlink()
    blind = sorted(worker for worker, ok in seen.items() if not ok)
    if not seen:
        raise InputError("the Dask scheduler has no workers")
    if blind:
        raise InputError(f"{len(blind)} of {len(seen)} Dask workers do not see {root}: "
                         + _SHARED_FS.format(root=root))


def _log_run(root: Path, summary: RunSummary, **how) -> None:
    """Append this run's summary to ``run_log.jsonl`` (the report sums the wall times)."""
    record = {"finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **how,
              **{k: v for k, v in dataclasses.asdict(summary).items() if k != "failures"}}
    try:
        with open(root / "run_log.jsonl", "a") as fh:
            fh.write(json.dumps(record) + "\n")
    except OSError as exc:  # never hide the run's own outcome
        logger.warning("could not append to %s: %s", root / "run_log.jsonl", exc.strerror or exc)


def task_times(config: StudyConfig, results_root="results") -> list[dict]:
    """The cost of every finished task of a study that recorded it, in plan order.

    Each task file records the wall and CPU seconds of its task
    (``task_wall_time``, ``task_cpu_time``; a packing file as the meta entries
    of the same names); files written before they were recorded are left out.

    Returns
    -------
    list of dict
        ``{"kind", **labels, "wall_time", "cpu_time"}`` per task (labels: ``pressure``,
        ``packing``, ``beta``, and ``n_particles`` in a finite-size study).
    """
    root = study_dir(config, results_root)
    tasks = plan_tasks(config)
    ledgers = StudyLedgers(root)
    return _costs(tasks, finished_tasks(tasks, root, ledgers=ledgers), root, ledgers)


def _costs(tasks, finished, root, ledgers) -> list[dict]:
    """:func:`task_times` of the planned ``tasks`` whose keys ``finished`` are done."""
    rows = []
    for task in tasks:
        if task.key not in finished:
            continue
        path = root / task.relpath
        if path.exists():
            cost = task_cost(path)
        else:  # restored from the merged datasets: the ledger kept its cost
            row = ledgers.rows(task).get(task.key, {})
            cost = (row["wall_time"], row.get("cpu_time", float("nan"))) if "wall_time" in row else None
        if cost is None:
            continue
        rows.append({"kind": task.kind, **task.labels, "wall_time": cost[0], "cpu_time": cost[1]})
    return rows


def time_left(config: StudyConfig, results_root="results") -> dict:
    """Per size and task kind: done, total, and the estimated seconds of the tasks that remain.

    The estimate is the remaining count times the median wall time of the
    same size's finished tasks of that kind (:func:`task_times`), the time of
    one worker (with ``w`` workers, about ``1/w`` of it); None where no task
    of that size and kind recorded its time. The task files and ledgers are
    read and verified once (:func:`finished_tasks`) for both the counts and the costs.

    Returns
    -------
    dict
        ``{(n_particles, kind): {"done", "total", "recorded", "median_wall_time", "time_left"}}``
        in plan order of the sizes, then :data:`pipeline.names.TASK_KINDS`.
    """
    root = study_dir(config, results_root)
    tasks = plan_tasks(config)
    ledgers = StudyLedgers(root)
    finished = finished_tasks(tasks, root, ledgers=ledgers)
    one_size = study_sizes(config)[0]
    status = _count_done(tasks, finished, one_size, per_size=True)
    walls: dict = {}
    for row in _costs(tasks, finished, root, ledgers):
        walls.setdefault((row.get("n_particles", one_size), row["kind"]), []).append(row["wall_time"])
    out = {}
    for key, (done, total) in sorted(status.items(), key=lambda item: (item[0][0], KINDS.index(item[0][1]))):
        recorded = walls.get(key, [])
        median = float(np.median(recorded)) if recorded else None
        left = 0.0 if done == total else (median * (total - done) if median is not None else None)
        out[key] = {"done": done, "total": total, "recorded": len(recorded), "median_wall_time": median,
                    "time_left": left}
    return out


def total_wall_time(config: StudyConfig, results_root="results") -> float | None:
    """Wall time of the runs that made the study's current task files (None if never run).

    The sum over the runs of ``run_log.jsonl`` since the last one that skipped
    no task: a run that found nothing finished computed everything from
    scratch (a regeneration), so the runs before it made other files.
    """
    path = study_dir(config, results_root) / "run_log.jsonl"
    if not path.exists():
        return None
    walls = []
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
            wall = float(record["wall_time"])
        except (ValueError, KeyError, TypeError):
            continue
        if record.get("skipped") == 0:
            walls = []
        walls.append(wall)
    return float(sum(walls))
