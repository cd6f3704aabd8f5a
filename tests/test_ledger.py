"""Resuming from the merged datasets (pipeline.ledger): the task files are gone, nothing is computed twice.

A study of G* and exact D(s) counts (the critical study's kinds) at N = 48: 2 pressures x 2 packings,
4 packing, 4 response and 4 dos tasks.
"""

import shutil

import numpy as np
import pytest
import xarray as xr

import pipeline.study as study
from pipeline.config import parse_config
from pipeline.errors import JamrheoWarning
from pipeline.ledger import LEDGER, read_ledger
from pipeline.tasks import plan_tasks

COUNTS = """
[study]
name = "counts"
[ensemble]
n_particles = 48
pressures = [{pressures}]
packings_per_pressure = 2
seed = 11
[response]
betas = [1.0]
omega_min = 1e-4
omega_max = 1e1
n_omega = 6
method = "direct"
[modes]
enabled = false
[dos]
n_bins = 10
s_min = 1e-6
s_max = 1e1
method = "{dos}"
"""


def _config(pressures="1e-1, 1e-2", dos="slicing"):
    return parse_config(COUNTS.format(pressures=pressures, dos=dos), "counts.toml")


def _data(root):
    out = {}
    for name in ("gstar.nc", "dos.nc"):
        with xr.open_dataset(root / name) as ds:
            out[name] = ds.load().drop_attrs(deep=False)
    return out


def _forget_task_files(root):
    for kind in ("packing", "response", "dos"):
        shutil.rmtree(root / kind)


@pytest.fixture(scope="module")
def counts_study(tmp_path_factory):
    root = tmp_path_factory.mktemp("counts")
    cfg = _config()
    summary = study.run_study(cfg, results_root=root)
    assert summary.done == len(plan_tasks(cfg)) == 12 and summary.failed == 0
    return cfg, root


def test_without_its_task_files_a_study_resumes_from_its_merged_datasets(counts_study, tmp_path):
    """A clone of the committed results (merged datasets, ledger) resumes with nothing to compute.

    Every task is done, none runs again, and the merge rewrites the same numbers, costs included.
    """
    cfg, ref_root = counts_study
    shutil.copytree(ref_root / "counts", tmp_path / "counts")
    before = _data(tmp_path / "counts")
    costs = study.task_times(cfg, tmp_path)
    _forget_task_files(tmp_path / "counts")

    assert study.task_status(cfg, tmp_path) == {"packing": (4, 4), "response": (4, 4), "dos": (4, 4)}
    ran = []
    real = study.execute_task
    summary = _run(cfg, tmp_path, ran, real)
    assert ran == [] and summary.done == 0 and summary.skipped == 12
    after = _data(tmp_path / "counts")
    for name in before:
        assert before[name].identical(after[name]), name
    assert study.task_times(cfg, tmp_path) == costs
    assert len(read_ledger(tmp_path / "counts")) == 12


def _run(cfg, root, ran, real):
    def recording(kind, params, key, out, deps):
        ran.append((kind, key))
        return real(kind, params, key, out, deps)

    mp = pytest.MonkeyPatch()
    mp.setattr(study, "execute_task", recording)
    try:
        return study.run_study(cfg, results_root=root)
    finally:
        mp.undo()


@pytest.mark.slow  # fast tier under 60 s (#21 item 6): among its slowest
def test_an_extended_study_computes_only_its_new_tasks(counts_study, tmp_path):
    """A third pressure added after the task files are gone: only its tasks are computed.

    Its packings, G* and counts run; the held entries stay bit for bit, and all equal a run from scratch.
    """
    cfg, ref_root = counts_study
    shutil.copytree(ref_root / "counts", tmp_path / "counts")
    _forget_task_files(tmp_path / "counts")
    wider = _config("1e-1, 1e-2, 3e-2")
    ran = []
    summary = _run(wider, tmp_path, ran, study.execute_task)
    assert summary.done == 6 and summary.skipped == 12
    new = {t.key for t in plan_tasks(wider) if t.labels["pressure"] == 3e-2}
    assert {key for _, key in ran} == new

    scratch = tmp_path / "scratch"
    study.run_study(wider, results_root=scratch)
    got, ref = _data(tmp_path / "counts"), _data(scratch / "counts")
    for name in got:
        xr.testing.assert_identical(got[name], ref[name])


def test_a_changed_merged_dataset_is_not_trusted(counts_study, tmp_path):
    """A merged dataset edited after the merge (its checksum fails) is not trusted.

    The ledger is ignored with a warning and every task is computed again, to the same numbers.
    """
    cfg, ref_root = counts_study
    shutil.copytree(ref_root / "counts", tmp_path / "counts")
    before = _data(tmp_path / "counts")
    _forget_task_files(tmp_path / "counts")
    import netCDF4

    with netCDF4.Dataset(tmp_path / "counts" / "gstar.nc", "a") as nc:
        nc["storage_modulus"][0, 0, 0, 0] = 123.0
    with pytest.warns(JamrheoWarning, match="not trusted"):
        summary = study.run_study(cfg, results_root=tmp_path)
    assert summary.done == 12 and summary.skipped == 0
    after = _data(tmp_path / "counts")
    np.testing.assert_array_equal(before["gstar.nc"]["storage_modulus"].values,
                                  after["gstar.nc"]["storage_modulus"].values)


def test_a_packing_whose_readers_are_not_all_held_is_made_again(counts_study, tmp_path):
    """One G* entry missing from the ledger: that response runs again, and so does its packing.

    The packing is needed for its file; the dos task of the same packing is not run again.
    """
    cfg, ref_root = counts_study
    shutil.copytree(ref_root / "counts", tmp_path / "counts")
    _forget_task_files(tmp_path / "counts")
    tasks = plan_tasks(cfg)
    victim = next(t for t in tasks if t.kind == "response")
    ledger = xr.open_dataset(tmp_path / "counts" / LEDGER).load()
    keep = ledger["key"].values != victim.key
    from pipeline.ledger import write_ledger

    rows = [{name: ledger[name].values[i].item() for name in ledger.data_vars} for i in np.flatnonzero(keep)]
    write_ledger(tmp_path / "counts", rows, datasets=ledger.attrs["datasets"].split(","))
    ran = []
    summary = _run(cfg, tmp_path, ran, study.execute_task)
    assert sorted(kind for kind, _ in ran) == ["packing", "response"]
    assert {key for _, key in ran} == {victim.key, victim.deps[0]}
    assert summary.done == 2


@pytest.mark.slow  # fast tier under 60 s (#21 item 6): among its slowest
def test_estimated_counts_are_computed_again(tmp_path):
    """Estimated (slq) counts carry per-packing errors the merged dos.nc does not keep: they are never restored."""
    cfg = _config(dos="slq")
    study.run_study(cfg, results_root=tmp_path)
    assert {row["kind"] for row in read_ledger(tmp_path / "counts").values()} == {"packing", "response"}
    _forget_task_files(tmp_path / "counts")
    ran = []
    summary = _run(cfg, tmp_path, ran, study.execute_task)
    assert sorted({kind for kind, _ in ran}) == ["dos", "packing"]
    assert summary.done == 8


def test_merge_commits_what_is_finished_and_loses_nothing_held(counts_study, tmp_path, capsys):
    """`jamrheo merge` on a study whose task files are half gone: every result, held or on disk, is merged."""
    from pipeline.cli import main

    cfg, ref_root = counts_study
    shutil.copytree(ref_root / "counts", tmp_path / "counts")
    before = _data(tmp_path / "counts")
    for task in plan_tasks(cfg)[::2]:   # half of the files gone, the other half still here
        (tmp_path / "counts" / task.relpath).unlink()
    path = tmp_path / "counts.toml"
    path.write_text(cfg.source)
    assert main(["merge", str(path), "--results", str(tmp_path)]) == 0
    assert "12 of 12 tasks merged or held" in capsys.readouterr().out
    after = _data(tmp_path / "counts")
    for name in before:
        assert before[name].identical(after[name]), name


def test_status_reads_each_task_file_and_ledger_once_and_agrees_with_the_run(counts_study, tmp_path, monkeypatch):
    """`jamrheo status` (time_left): one validation per task file, one read of the ledger, and the run's finished set.

    Half of the task files gone: the counts come from the files and the ledger together, and equal what
    task_status and a run (which then skips exactly the finished tasks) find.
    """
    import pipeline.ledger as ledger

    cfg, ref_root = counts_study
    shutil.copytree(ref_root / "counts", tmp_path / "counts")
    tasks = plan_tasks(cfg)
    for task in tasks[::2]:  # packings 0 and 2 of the plan and every response
        (tmp_path / "counts" / task.relpath).unlink()
    victim = next(t for t in tasks[::2] if t.kind == "response" and t.deps[0] in {p.key for p in tasks[::2]})
    from pipeline.ledger import write_ledger

    held = read_ledger(tmp_path / "counts")
    write_ledger(tmp_path / "counts", [row for key, row in held.items() if key != victim.key],
                 datasets=["gstar.nc", "dos.nc"])  # that response is not held: it and its packing are to do
    validated, read = [], []
    real_valid, real_read = study.task_file_is_valid, ledger.read_ledger
    monkeypatch.setattr(study, "task_file_is_valid", lambda path, key: validated.append(key) or real_valid(path, key))
    monkeypatch.setattr(ledger, "read_ledger", lambda root: read.append(root) or real_read(root))
    rows = study.time_left(cfg, tmp_path)
    assert sorted(validated) == sorted(t.key for t in tasks) and len(read) == 1
    status = study.task_status(cfg, tmp_path, per_size=True)
    assert {key: (row["done"], row["total"]) for key, row in rows.items()} == status
    assert sum(row["recorded"] for row in rows.values()) == len(study.task_times(cfg, tmp_path))
    monkeypatch.undo()
    summary = study.run_study(cfg, results_root=tmp_path, merge=False)
    assert summary.skipped == sum(done for done, _ in status.values()) == 10 and summary.done == 2
