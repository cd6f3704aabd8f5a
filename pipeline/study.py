"""Running a study: tasks -> per-task files -> merged datasets.

:func:`pipeline.tasks.plan_tasks` splits a study into keyed tasks; this
module runs them. Each task writes ``results/<study>/<kind>/<key>.nc``
atomically (temporary name, then rename) and records its key inside the
file. Re-running a config skips every task whose file is present and valid;
killing a run loses at most the tasks in flight; a corrupt or partial file
is detected, warned about and recomputed. Tasks run in-process
(``workers=1``), in local processes (``workers>1``) or on a Dask distributed
cluster (``scheduler=ADDRESS``): every path calls the same
:func:`execute_task`, so they give identical files. The finished task files
are merged by :func:`pipeline.datasets.merge_study`; every run appends its
summary to ``run_log.jsonl`` (:func:`total_wall_time`).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from threadpoolctl import threadpool_limits

from pipeline.config import StudyConfig
from pipeline.datasets import merge_study, modes_dataset, response_dataset
from pipeline.jamming import make_packing
from pipeline.packing_io import read_packing, write_packing
from pipeline.storage import atomic_path, write_dataset
from pipeline.tasks import plan_tasks, study_dir, task_file_is_valid

logger = logging.getLogger(__name__)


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
    if kind == "packing":
        kwargs = dict(params)
        n, pressure = kwargs.pop("n"), kwargs.pop("pressure")
        packing = make_packing(n, pressure, **kwargs)
        packing.meta["task_key"] = key
        write_packing(packing, out)
    elif kind == "response":
        ds = response_dataset(read_packing(dep_paths[0]), **params)
        ds.attrs["task_key"] = key
        write_dataset(ds, out)
    elif kind == "modes":
        kwargs = dict(params)
        count = kwargs.pop("count")
        ds = modes_dataset(read_packing(dep_paths[0]), k=count or None, **kwargs)
        ds.attrs["task_key"] = key
        write_dataset(ds, out)
    else:  # pragma: no cover - plan_tasks makes only the kinds above
        raise ValueError(f"unknown task kind {kind!r}")
    return out


# ----------------------------------------------------------------------------- running
@dataclasses.dataclass
class RunSummary:
    """What one run did: tasks done, skipped (already done), failed and blocked, and its wall time."""

    done: int = 0
    skipped: int = 0
    failed: int = 0
    blocked: int = 0
    wall_time: float = 0.0
    failures: list[str] = dataclasses.field(default_factory=list)

    def line(self) -> str:
        """One-line summary, as the CLI prints it."""
        text = (f"{self.done} tasks done, {self.skipped} skipped (already done), "
                f"{self.failed} failed")
        if self.blocked:
            text += f", {self.blocked} not run (their packing failed)"
        return text + f", wall time {self.wall_time:.1f} s"


def task_status(config: StudyConfig, results_root="results") -> dict[str, tuple[int, int]]:
    """``{kind: (done, total)}`` without running anything."""
    root = study_dir(config, results_root)
    status = {}
    for task in plan_tasks(config):
        done, total = status.get(task.kind, (0, 0))
        status[task.kind] = (done + task_file_is_valid(root / task.relpath, task.key), total + 1)
    return status


class _NoProgress:
    """Progress bar that shows nothing (when ``run_study`` gets no ``progress``)."""

    def update(self, n=1):
        pass

    def close(self):
        pass


def _run_stage(tasks, root, executor_kind, pool, progress, summary, failed_keys):
    bar = progress(len(tasks), tasks[0].kind if tasks else "") if progress else _NoProgress()
    submitted = {}
    for task in tasks:
        out = root / task.relpath
        if task_file_is_valid(out, task.key):
            summary.skipped += 1
            bar.update()
            continue
        if any(d in failed_keys for d in task.deps):
            summary.blocked += 1
            failed_keys.add(task.key)
            bar.update()
            continue
        args = (task.kind, task.params, task.key, str(out), tuple(str(root / f"packing/{d}.nc") for d in task.deps))
        if executor_kind == "inline":
            submitted[task.key] = (task, _Done(execute_task, args))
        elif executor_kind == "dask":
            submitted[task.key] = (task, pool.submit(execute_task, *args, pure=False, key=f"{task.kind}-{task.key}"))
        else:
            submitted[task.key] = (task, pool.submit(execute_task, *args))
    futures = {fut: task for task, fut in submitted.values()}
    if executor_kind == "dask":
        from distributed import as_completed as dask_as_completed

        iterator = dask_as_completed(list(futures))
    elif executor_kind == "inline":
        iterator = list(futures)
    else:
        iterator = as_completed(futures)
    for fut in iterator:
        task = futures[fut]
        try:
            fut.result()
            summary.done += 1
        except Exception as exc:  # noqa: BLE001 - a failed task must not stop the others
            _record_failure(summary, failed_keys, task, exc)
        bar.update()
    bar.close()


class _Done:
    """A completed 'future' for inline execution (same interface as concurrent.futures)."""

    def __init__(self, fn, args):
        try:
            self._value, self._exc = fn(*args), None
        except Exception as exc:  # noqa: BLE001 - raised again by result(): a failed task must not stop the others
            self._value, self._exc = None, exc

    def result(self):
        if self._exc is not None:
            raise self._exc
        return self._value


def _record_failure(summary, failed_keys, task, exc):
    summary.failed += 1
    failed_keys.add(task.key)
    message = f"{task.describe()}: {exc.__class__.__name__}: {exc}"
    summary.failures.append(message)
    logger.error("task failed: %s", message)


def run_study(config: StudyConfig, *, results_root="results", workers: int = 1,
              scheduler: str | None = None, progress=None, merge: bool = True) -> RunSummary:
    """Run (or resume) every task of a study, then merge the datasets.

    Parameters
    ----------
    config : StudyConfig
    results_root : path
        Results go to ``results_root/<study name>/``.
    workers : int
        1 runs tasks in this process; more uses a local process pool.
    scheduler : str, optional
        Address of a running Dask distributed scheduler (overrides ``workers``).
    progress : callable, optional
        ``progress(total, description)`` returning an object with ``update()``
        and ``close()`` (the CLI passes tqdm).
    """
    start = time.perf_counter()
    root = study_dir(config, results_root)
    root.mkdir(parents=True, exist_ok=True)
    with atomic_path(root / "config.toml") as tmp:
        tmp.write_text(config.source)
    tasks = plan_tasks(config)
    stages = [[t for t in tasks if t.kind == "packing"], [t for t in tasks if t.kind != "packing"]]
    summary = RunSummary()
    failed_keys: set[str] = set()
    finished = False
    try:
        if scheduler is not None:
            from distributed import Client

            with Client(scheduler) as client:
                for stage in stages:
                    _run_stage(stage, root, "dask", client, progress, summary, failed_keys)
        elif workers > 1:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                for stage in stages:
                    _run_stage(stage, root, "process", pool, progress, summary, failed_keys)
        else:
            for stage in stages:
                _run_stage(stage, root, "inline", None, progress, summary, failed_keys)
        if merge:
            merge_study(config, results_root, tasks=tasks)
        finished = True
    finally:
        # an interrupted run is logged too, so the study's total wall time stays right
        summary.wall_time = time.perf_counter() - start
        _log_run(root, summary, workers=workers, scheduler=scheduler, interrupted=not finished)
    return summary


def _log_run(root: Path, summary: RunSummary, **how) -> None:
    """Append this run's summary to ``run_log.jsonl`` (the report sums the wall times)."""
    record = {"finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **how,
              **{k: v for k, v in dataclasses.asdict(summary).items() if k != "failures"}}
    with open(root / "run_log.jsonl", "a") as fh:
        fh.write(json.dumps(record) + "\n")


def total_wall_time(config: StudyConfig, results_root="results") -> float | None:
    """Sum of the wall times of every run of this study so far (None if never run)."""
    path = study_dir(config, results_root) / "run_log.jsonl"
    if not path.exists():
        return None
    total = 0.0
    for line in path.read_text().splitlines():
        try:
            total += float(json.loads(line)["wall_time"])
        except (ValueError, KeyError):
            continue
    return total
