"""Resuming a study: a task file of another task is recomputed; a failed packing blocks exactly its dependents.

Uses the tiny study of conftest.py (2 pressures x 2 packings, one beta: 4 packing,
4 response and 4 modes tasks) as the reference.
"""

import shutil

import numpy as np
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


@pytest.mark.slow  # fast tier under 60 s (#21 item 6): among its slowest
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


SIZES = """
[study]
name = "sizes"
[ensemble]
n_particles = [32, 64]
pressures = [1e-2]
packings_per_pressure = 3
seed = 1
[response]
betas = [1.0]
n_omega = 4
method = "direct"
[modes]
enabled = false
[analyses]
run = ["collapse"]
"""


def test_status_of_a_multi_size_study_per_size_with_the_time_left(tmp_path, capsys):
    """Per size and kind: done, remaining, and remaining x the median recorded wall time of that size and kind."""
    import re

    import xarray as xr

    from pipeline.cli import main
    from pipeline.config import parse_config
    from pipeline.storage import write_dataset

    (tmp_path / "sizes.toml").write_text(SIZES)
    cfg = parse_config(SIZES, tmp_path / "sizes.toml")
    study.run_study(cfg, results_root=tmp_path, merge=False)
    tasks = plan_tasks(cfg)
    # give the response files of N = 64 known wall times (1, 2, 6 s), then lose one of them and a packing of N = 32
    responses = [t for t in tasks if t.kind == "response" and t.labels["n_particles"] == 64]
    for task, wall in zip(responses, (1.0, 2.0, 6.0)):
        path = tmp_path / "sizes" / task.relpath
        with xr.open_dataset(path) as ds:
            ds = ds.load()
        ds.attrs["task_wall_time"] = wall
        write_dataset(ds, path)  # with its checksum: the attributes are part of it
    (tmp_path / "sizes" / responses[2].relpath).unlink()
    lost = next(t for t in tasks if t.kind == "packing" and t.labels["n_particles"] == 32)
    (tmp_path / "sizes" / lost.relpath).unlink()
    rows = study.time_left(cfg, results_root=tmp_path)
    assert list(rows) == [(32, "packing"), (32, "response"), (64, "packing"), (64, "response")]
    assert (rows[(64, "response")]["done"], rows[(64, "response")]["total"]) == (2, 3)
    assert rows[(64, "response")]["time_left"] == pytest.approx(1.5)  # one left x median(1, 2)
    assert (rows[(32, "packing")]["done"], rows[(32, "packing")]["total"]) == (2, 3)
    walls = [r["wall_time"] for r in study.task_times(cfg, tmp_path)
             if r["kind"] == "packing" and r["n_particles"] == 32]
    assert rows[(32, "packing")]["time_left"] == pytest.approx(float(np.median(walls)))
    assert rows[(64, "packing")]["time_left"] == 0.0
    assert main(["status", str(tmp_path / "sizes.toml"), "--results", str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    table = {tuple(line.split()[:2]): line for line in out if re.match(r"\s+N=\d+ ", line)}
    assert set(table) == {("N=32", "packing"), ("N=32", "response"), ("N=64", "packing"), ("N=64", "response")}
    assert table[("N=64", "response")].split()[2:] == ["2", "1", "3", "1.5", "s", "(median", "1.5", "s", "of", "2)"]
    assert table[("N=64", "packing")].split()[2:] == ["3", "0", "3", "-"]
    assert out[-1].split()[:4] == ["all", "10", "2", "12"]
