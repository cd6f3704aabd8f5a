"""Running a study: config -> tasks -> per-task files -> merged datasets.

A study is split into tasks, each with a key that hashes everything the
task's result depends on (its parameters and the keys of the tasks it reads):

* ``packing``  one jammed packing (N, size distribution, pressure, seed),
* ``response`` G*(omega) of one packing at one beta (eq. osc_eom),
* ``modes``    relaxational modes of one packing at one beta (eq. geneigprob).

Each task writes ``results/<study>/<kind>/<key>.nc`` atomically (temporary
name, then rename) and records its key inside the file. Re-running a config
skips every task whose file is present and valid; killing a run loses at
most the tasks in flight; changing one beta changes only the keys that
depend on it; a corrupt or partial file is detected, warned about and
recomputed. Tasks run in-process (``workers=1``), in local processes
(``workers>1``) or on a Dask distributed cluster (``scheduler=ADDRESS``):
every path calls the same :func:`execute_task`, so they give identical files.

Seeds: packing ``k`` at pressure ``p`` gets the seed spawned from
``SeedSequence(ensemble.seed, spawn_key=(crc32(p), k))``, so adding a
pressure or more packings leaves the existing packings unchanged.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import time
import warnings
import zlib
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from pipeline.config import StudyConfig
from pipeline.errors import JamrheoWarning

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
        return f"{self.kind}/{self.key}.nc"

    def describe(self) -> str:
        return f"{self.kind} " + " ".join(f"{k}={v}" for k, v in self.labels.items())


def _task(kind: str, params: dict, deps: tuple[str, ...], labels: dict) -> Task:
    blob = json.dumps({"kind": kind, "format": TASK_FORMAT, "params": params, "deps": deps},
                      sort_keys=True)
    key = hashlib.sha256(blob.encode()).hexdigest()[:20]
    return Task(kind=kind, params=params, deps=deps, key=key, labels=labels)


def packing_seed(base_seed: int, pressure: float, index: int) -> int:
    """Seed of packing ``index`` at ``pressure``, spawned from the study's base seed."""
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
    return packings + dependents


# ----------------------------------------------------------------------------- task files
def task_file_is_valid(path: Path, key: str) -> bool:
    """True if ``path`` is a complete task file written for ``key``."""
    if not path.exists():
        return False
    try:
        import netCDF4

        with netCDF4.Dataset(path) as nc:
            # datasets carry `task_key`; packing files store meta entries as `meta_<key>`
            ok = key in (getattr(nc, "task_key", None), getattr(nc, "meta_task_key", None))
    except Exception as exc:  # noqa: BLE001 - any failure to open means corrupt
        warnings.warn(f"task file {path} is corrupt or partial ({exc.__class__.__name__}); "
                      f"recomputing it", JamrheoWarning, stacklevel=2)
        return False
    if not ok:
        warnings.warn(f"task file {path} does not belong to task {key}; recomputing it",
                      JamrheoWarning, stacklevel=2)
    return ok


def execute_task(kind: str, params: dict, key: str, out: str, dep_paths: tuple[str, ...]) -> str:
    """Compute one task and write its file atomically; returns the path.

    A plain top-level function of plain arguments, so that local process
    pools and Dask workers can run it.
    """
    from threadpoolctl import threadpool_limits

    # One BLAS thread per task: parallelism comes from the workers, and results are
    # bitwise identical whichever executor runs the task (Dask workers pin BLAS to
    # one thread; a local process would otherwise use all cores).
    with threadpool_limits(limits=1):
        return _execute_task(kind, params, key, out, dep_paths)


def _execute_task(kind, params, key, out, dep_paths):
    from pipeline.packing_io import read_packing, write_packing
    from pipeline.storage import write_dataset

    if kind == "packing":
        from pipeline.packing import make_packing

        kwargs = dict(params)
        n, pressure = kwargs.pop("n"), kwargs.pop("pressure")
        packing = make_packing(n, pressure, **kwargs)
        packing.meta["task_key"] = key
        write_packing(packing, out)
    elif kind == "response":
        from pipeline.response import response_dataset

        ds = response_dataset(read_packing(dep_paths[0]), **params)
        ds.attrs["task_key"] = key
        write_dataset(ds, out)
    elif kind == "modes":
        from pipeline.modes import modes_dataset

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
    done: int = 0
    skipped: int = 0
    failed: int = 0
    blocked: int = 0
    wall_time: float = 0.0
    failures: list[str] = dataclasses.field(default_factory=list)

    def line(self) -> str:
        text = (f"{self.done} tasks done, {self.skipped} skipped (already done), "
                f"{self.failed} failed")
        if self.blocked:
            text += f", {self.blocked} not run (their packing failed)"
        return text + f", wall time {self.wall_time:.1f} s"


def study_dir(config: StudyConfig, results_root="results") -> Path:
    return Path(results_root) / config.name


def task_status(config: StudyConfig, results_root="results") -> dict[str, tuple[int, int]]:
    """``{kind: (done, total)}`` without running anything."""
    root = study_dir(config, results_root)
    status = {}
    for task in plan_tasks(config):
        done, total = status.get(task.kind, (0, 0))
        status[task.kind] = (done + task_file_is_valid(root / task.relpath, task.key), total + 1)
    return status


class _NoProgress:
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
        except Exception as exc:  # noqa: BLE001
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
    (root / "config.toml").write_text(config.source)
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
            from pipeline.datasets import merge_study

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
