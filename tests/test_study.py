"""End-to-end studies: local processes and Dask give identical datasets; runs resume.

The tiny study (``tiny_study`` in conftest.py) is run once; its merged datasets are the reference.
"""

import json
import shutil
import time

import numpy as np
import pytest
import xarray as xr

import pipeline.study as study
from pipeline.config import parse_config
from pipeline.errors import JamrheoWarning
from pipeline.tasks import plan_tasks


@pytest.fixture
def same_datasets(load_datasets):
    """``check(reference datasets, study_dir)``: the merged datasets in ``study_dir`` equal the reference."""

    def check(ref, root):
        data = load_datasets(root)
        for name in ref:
            xr.testing.assert_identical(ref[name].drop_attrs(deep=False), data[name].drop_attrs(deep=False))

    return check


@pytest.mark.slow  # a study on a process pool and Dask
def test_process_pool_and_dask_give_identical_datasets(tiny_study, same_datasets, tmp_path):
    distributed = pytest.importorskip("distributed")
    cfg, _, ref = tiny_study
    study.run_study(cfg, results_root=tmp_path / "proc", workers=2)
    same_datasets(ref, tmp_path / "proc" / "tiny")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        study.run_study(cfg, results_root=tmp_path / "dask", scheduler=cluster.scheduler_address)
    same_datasets(ref, tmp_path / "dask" / "tiny")


def test_interrupted_run_resumes_to_identical_datasets(tiny_study, same_datasets, tmp_path, monkeypatch):
    cfg, _, ref = tiny_study
    calls = {"n": 0}
    real = study.execute_task

    def interrupted(*args):
        calls["n"] += 1
        if calls["n"] > 5:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(study, "execute_task", interrupted)
    with pytest.raises(KeyboardInterrupt):
        study.run_study(cfg, results_root=tmp_path)
    monkeypatch.setattr(study, "execute_task", real)
    status = study.task_status(cfg, results_root=tmp_path)
    assert sum(done for done, _ in status.values()) == 5
    summary = study.run_study(cfg, results_root=tmp_path)
    assert summary.skipped == 5 and summary.failed == 0
    same_datasets(ref, tmp_path / "tiny")
    # both runs are in the run log, the first marked interrupted; wall times add up
    log = [json.loads(line) for line in (tmp_path / "tiny" / "run_log.jsonl").read_text().splitlines()]
    assert [r["interrupted"] for r in log] == [True, False]
    assert study.total_wall_time(cfg, tmp_path) == pytest.approx(sum(r["wall_time"] for r in log))


def test_truncated_task_file_is_recomputed_with_warning(tiny_study, same_datasets, tmp_path):
    cfg, ref_root, ref = tiny_study
    shutil.copytree(ref_root / "tiny", tmp_path / "tiny")
    victim = next((tmp_path / "tiny" / "response").glob("*.nc"))
    victim.write_bytes(victim.read_bytes()[:200])
    with pytest.warns(JamrheoWarning, match="corrupt or partial"):
        summary = study.run_study(cfg, results_root=tmp_path)
    assert summary.done == 1
    same_datasets(ref, tmp_path / "tiny")


def test_changing_one_beta_recomputes_only_its_tasks(tiny_study, tmp_path):
    cfg, ref_root, _ = tiny_study
    shutil.copytree(ref_root / "tiny", tmp_path / "tiny")
    changed = parse_config(cfg.source.replace("betas = [1.0]", "betas = [1.0, 0.1]"), "tiny.toml")
    summary = study.run_study(changed, results_root=tmp_path)
    n_packings = 4
    assert summary.done == 2 * n_packings  # one response and one modes task per packing
    assert summary.skipped == len(plan_tasks(cfg))


def test_failed_task_is_reported_and_others_finish(tiny_study, tmp_path, monkeypatch):
    cfg, _, _ = tiny_study
    real = study.execute_task
    tasks = plan_tasks(cfg)
    doomed = next(t for t in tasks if t.kind == "response")

    def failing(kind, params, key, out, deps):
        if key == doomed.key:
            raise RuntimeError("synthetic failure")
        return real(kind, params, key, out, deps)

    monkeypatch.setattr(study, "execute_task", failing)
    summary = study.run_study(cfg, results_root=tmp_path)
    assert summary.failed == 1 and summary.done == len(tasks) - 1
    assert "synthetic failure" in summary.failures[0] and "beta=1.0" in summary.failures[0]
    with xr.open_dataset(tmp_path / "tiny" / "gstar.nc") as g:
        assert int(np.isnan(g["storage_modulus"].values).any(axis=-1).sum()) == 1


def test_progress_advances_once_per_task_as_it_finishes(tiny_study, tmp_path, monkeypatch):
    # issue 10: the bar stayed at 0% for a whole stage and jumped to 100%
    cfg, _, _ = tiny_study
    events = []
    real = study.execute_task

    def traced(kind, params, key, out, deps):
        events.append(("task", kind))
        return real(kind, params, key, out, deps)

    class Bar:
        def __init__(self, total, description):
            events.append(("open", description, total))

        def update(self, n=1):
            events.append(("update",))

        def close(self):
            events.append(("close",))

    monkeypatch.setattr(study, "execute_task", traced)
    study.run_study(cfg, results_root=tmp_path, progress=Bar, merge=False)
    # one bar over the one queue of every task
    assert events[0] == ("open", "tasks", len(plan_tasks(cfg)))
    # every task is followed by its update before the next task starts
    body = [e[0] for e in events if e[0] in ("task", "update")]
    assert body == ["task", "update"] * len(plan_tasks(cfg))
    assert [e[1] for e in events if e[0] == "task"] == [t.kind for t in plan_tasks(cfg)]  # in plan order
    assert [e for e in events if e[0] == "close"] == [("close",)]


@pytest.mark.slow  # fast tier under 60 s (#21 item 6): among its slowest
def test_process_pool_starts_dependents_before_the_last_packing(tiny_study, tmp_path, monkeypatch):
    # one queue, no stage barrier: while one worker makes a slow last packing, the other runs the
    # response and modes tasks of the packings that are done
    cfg, _, _ = tiny_study
    tasks = plan_tasks(cfg)
    slow = [t for t in tasks if t.kind == "packing"][-1]
    log = tmp_path / "log.txt"
    real = study.execute_task

    def traced(kind, params, key, out, deps):  # the forked workers inherit it
        start = time.time()
        if key == slow.key:
            time.sleep(3.0)
        result = real(kind, params, key, out, deps)
        with open(log, "a") as fh:
            fh.write(f"{kind} {key} {start} {time.time()}\n")
        return result

    monkeypatch.setattr(study, "execute_task", traced)
    summary = study.run_study(cfg, results_root=tmp_path, workers=2, merge=False)
    assert summary.done == len(tasks) and summary.failed == 0
    runs = [line.split() for line in log.read_text().splitlines()]
    slow_end = next(float(end) for _, key, _, end in runs if key == slow.key)
    early = [kind for kind, key, start, _ in runs if kind != "packing" and float(start) < slow_end]
    # dependents of the three other packings started while the slow one was made (a stage barrier: none)
    assert early and len(early) <= sum(1 for t in tasks if t.deps and t.deps[0] != slow.key)


@pytest.mark.slow  # fast tier under 60 s (#21 item 6): among its slowest
def test_a_regeneration_restarts_the_wall_time(tiny_study, tmp_path):
    cfg, ref_root, _ = tiny_study
    root = tmp_path / "res"
    shutil.copytree(ref_root, root)
    first = study.total_wall_time(cfg, root)
    assert first is not None and first > 0
    # every task file and the ledger of the merged datasets removed (a regeneration) and the study run
    # again: it skips nothing, so the old runs made other files
    for kind in ("packing", "response", "modes"):
        shutil.rmtree(root / "tiny" / kind, ignore_errors=True)
    (root / "tiny" / "tasks.nc").unlink()
    summary = study.run_study(cfg, results_root=root)
    assert summary.skipped == 0
    log = [json.loads(line) for line in (root / "tiny" / "run_log.jsonl").read_text().splitlines()]
    assert len(log) == 2
    assert study.total_wall_time(cfg, root) == pytest.approx(log[-1]["wall_time"])
    # a resume adds to it
    again = study.run_study(cfg, results_root=root)
    assert again.skipped > 0
    assert study.total_wall_time(cfg, root) == pytest.approx(log[-1]["wall_time"] + json.loads(
        (root / "tiny" / "run_log.jsonl").read_text().splitlines()[-1])["wall_time"])
