"""Resuming a study: a task file of another task is recomputed; a failed packing blocks exactly its dependents.

Uses the tiny study of conftest.py (2 pressures x 2 packings, one beta: 4 packing,
4 response and 4 modes tasks) as the reference.
"""

import shutil

import pytest

import pipeline.study as study
from pipeline.errors import JamrheoWarning
from pipeline.tasks import plan_tasks


def test_resume_recomputes_a_file_that_belongs_to_another_task(tiny_study, load_datasets, tmp_path):
    """A valid, complete file at the wrong path (another task's key inside) is not taken as done."""
    cfg, ref_root, ref = tiny_study
    shutil.copytree(ref_root / "tiny", tmp_path / "tiny")
    responses = [t for t in plan_tasks(cfg) if t.kind == "response"]
    victim, other = responses[0], responses[1]
    shutil.copyfile(tmp_path / "tiny" / other.relpath, tmp_path / "tiny" / victim.relpath)
    with pytest.warns(JamrheoWarning, match=f"does not belong to task {victim.key}"):
        summary = study.run_study(cfg, results_root=tmp_path)
    assert summary.done == 1 and summary.failed == 0
    assert summary.skipped == len(plan_tasks(cfg)) - 1
    data = load_datasets(tmp_path / "tiny")
    for name, ds in ref.items():
        assert ds.drop_attrs(deep=False).identical(data[name].drop_attrs(deep=False)), name


def test_a_failed_packing_blocks_exactly_its_dependents(tiny_study, tmp_path, monkeypatch):
    """The packing fails: its response and modes tasks are not run (blocked), every other task is done."""
    cfg, _, _ = tiny_study
    tasks = plan_tasks(cfg)
    doomed = next(t for t in tasks if t.kind == "packing")
    dependents = {t.key for t in tasks if doomed.key in t.deps}
    assert len(dependents) == 2  # one response and one modes task (one beta)
    real = study.execute_task
    ran = []

    def failing(kind, params, key, out, deps):
        ran.append(key)
        if key == doomed.key:
            raise RuntimeError("synthetic packing failure")
        return real(kind, params, key, out, deps)

    monkeypatch.setattr(study, "execute_task", failing)
    summary = study.run_study(cfg, results_root=tmp_path)
    assert (summary.failed, summary.blocked) == (1, 2)
    assert summary.done == len(tasks) - 3 and summary.skipped == 0
    assert not dependents & set(ran)  # blocked tasks never start (they would fail reading the packing)
    assert "2 not run (their packing failed)" in summary.line()
    assert "synthetic packing failure" in summary.failures[0]
    # a second run retries the packing and then its dependents, and nothing else
    monkeypatch.setattr(study, "execute_task", real)
    again = study.run_study(cfg, results_root=tmp_path)
    assert (again.done, again.failed, again.blocked) == (3, 0, 0)
