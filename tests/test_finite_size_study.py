"""A finite-size study end to end: several sizes in one queue, dos tasks instead of modes, resumption.

The study: N = 32 and 64, 2 pressures, 2 packings each, G*(omega) and D(s) by spectrum
slicing (dos tasks, [modes] disabled). Its D(s) must equal, bin for bin, the D(s) of the
same packings' dense modes (the same study with [modes] enabled), and each size must be
the study that its size_config is on its own.
"""

import json
import shutil

import numpy as np
import pytest
import xarray as xr

import pipeline.study as study
from pipeline.config import parse_config, size_config, study_sizes
from pipeline.tasks import plan_tasks, study_dir

SIZES = """
[study]
name = "fs"
[ensemble]
n_particles = [32, 64]
pressures = [1e-1, 1e-2]
packings_per_pressure = 2
seed = 3
[response]
betas = [1.0]
omega_min = 1e-4
omega_max = 1e1
n_omega = 6
method = "direct"
[modes]
enabled = false
[dos]
n_bins = 16
s_min = 1e-6
s_max = 5.0
method = "slicing"
[analyses]
run = ["collapse", "dos"]
"""

#: At beta = 1 the fastest rate is exactly k/b = 1, many times degenerate (the fields without sliding):
#: no bin edge may lie there (it would split that cluster by round-off). Here 1 is inside a bin.

#: The same study with the dense modes of every packing: dos.nc from the eigenrates.
WITH_MODES = SIZES.replace("enabled = false", 'enabled = true\nmethod = "dense"')


def _load(path):
    with xr.open_dataset(path) as ds:
        return ds.load()


@pytest.fixture(scope="module")
def finite_size(tmp_path_factory):
    """The study run once with modes (reference D(s)), then with dos tasks in the same results root."""
    root = tmp_path_factory.mktemp("fs_results")
    with_modes = parse_config(WITH_MODES, "fs_modes.toml")
    summary = study.run_study(with_modes, results_root=root)
    assert summary.failed == 0 and summary.done == len(plan_tasks(with_modes))
    reference = {n: _load(root / "fs" / f"N{n}" / "dos.nc") for n in (32, 64)}
    cfg = parse_config(SIZES, "fs.toml")
    summary = study.run_study(cfg, results_root=root, workers=2)
    # the packings and G* tasks are the same tasks (same keys): only the dos tasks are new
    assert summary.failed == 0
    assert summary.done == sum(t.kind == "dos" for t in plan_tasks(cfg)) == 2 * 2 * 2
    return cfg, root, reference


@pytest.mark.slow  # a whole (finite-size) study
def test_each_size_has_its_datasets_in_its_directory(finite_size):
    cfg, root, _ = finite_size
    for n in study_sizes(cfg):
        where = study_dir(size_config(cfg, n), root)
        assert where == root / "fs" / f"N{n}"
        gstar, dos = _load(where / "gstar.nc"), _load(where / "dos.nc")
        assert gstar["storage_modulus"].dims == ("pressure", "packing", "beta", "omega")
        assert gstar.sizes == {"pressure": 2, "packing": 2, "beta": 1, "omega": 6}
        assert set(np.unique(gstar["n_particles"].values)) <= set(range(n - n // 2, n + 1))  # rattlers removed
        assert np.isfinite(gstar["storage_modulus"].values).all()
        assert dos.attrs["study"] == f"fs/N{n}" and dos.attrs["dos_method"] == "slicing"
        assert "dos_error" not in dos  # slicing counts are exact
    assert not (root / "fs" / "gstar.nc").exists()  # no dataset mixes sizes


def test_dos_from_dos_tasks_equals_dos_from_the_modes_in_every_bin(finite_size):
    cfg, root, reference = finite_size
    for n in study_sizes(cfg):
        counted, ref = _load(root / "fs" / f"N{n}" / "dos.nc"), reference[n]
        assert ref["mode_count"].sum() > 0
        for name in ("dos", "mode_count", "n_packings", "s", "s_lower", "s_upper", "delta_z"):
            np.testing.assert_array_equal(counted[name].values, ref[name].values, err_msg=f"N={n} {name}")
        for name in ("dos", "mode_count"):
            assert counted[name].dims == ref[name].dims
        # the normalisation of dos.nc: sum D ds = 1 over the modes of the ensemble (all inside the bins here)
        mass = (counted["dos"] * (counted["s_upper"] - counted["s_lower"])).sum("s")
        np.testing.assert_allclose(mass.values, 1.0, rtol=1e-12)
        # the per-packing counts add up to the ensemble's, and each packing has all its 2N' - 1 modes
        np.testing.assert_array_equal(counted["packing_mode_count"].sum("packing").values,
                                      counted["mode_count"].values)
        np.testing.assert_array_equal(counted["packing_n_modes"].values,
                                      2 * counted["packing_n_particles"].values[..., None] - 1)
        with xr.open_dataset(root / "fs" / f"N{n}" / "modes.nc") as modes:  # left by the first run
            rates = modes["eigenrate"].values
            np.testing.assert_array_equal(np.isfinite(rates).sum(axis=-1), counted["packing_n_modes"].values)


def test_each_size_is_its_own_study(finite_size, tmp_path):
    # a size's files are what its size_config makes alone: one queue changes the order, nothing else
    cfg, root, _ = finite_size
    alone = size_config(cfg, 64)
    study.run_study(alone, results_root=tmp_path)
    for name in ("gstar.nc", "dos.nc"):
        a, b = _load(root / "fs" / "N64" / name), _load(tmp_path / "fs" / "N64" / name)
        xr.testing.assert_identical(a.drop_attrs(deep=False), b.drop_attrs(deep=False))


def test_task_files_record_their_cost(finite_size):
    # the first run (with modes) ran in this process: its tasks' wall times add up to less than the run's
    cfg, root, _ = finite_size
    with_modes = parse_config(WITH_MODES, "fs_modes.toml")
    rows = study.task_times(with_modes, results_root=root)
    assert len(rows) == len(plan_tasks(with_modes))
    assert {r["kind"] for r in rows} == {"packing", "response", "modes"}
    assert all(0 < r["cpu_time"] and 0 < r["wall_time"] for r in rows)
    first_run = json.loads((root / "fs" / "run_log.jsonl").read_text().splitlines()[0])
    assert sum(r["wall_time"] for r in rows) <= first_run["wall_time"]
    dos = [r for r in study.task_times(cfg, results_root=root) if r["kind"] == "dos"]
    assert sorted((r["n_particles"], r["pressure"], r["packing"]) for r in dos) == \
        sorted((n, p, k) for n in (32, 64) for p in (1e-1, 1e-2) for k in (0, 1))


@pytest.mark.slow  # fast tier under 60 s (#21 item 6): among its slowest
def test_status_and_resume(finite_size, tmp_path):
    cfg, root, _ = finite_size
    shutil.copytree(root / "fs", tmp_path / "fs")
    tasks = plan_tasks(cfg)
    status = study.task_status(cfg, results_root=tmp_path)
    assert status == {kind: (total, total) for kind, total in
                      (("packing", 8), ("response", 8), ("dos", 8))}
    # lose one packing of each size, and a dos task of another packing: exactly those and the packings'
    # dependents are recomputed, to the same datasets
    lost = [next(t for t in tasks if t.kind == "packing" and t.labels["n_particles"] == n) for n in (32, 64)]
    lost_dos = next(t for t in tasks if t.kind == "dos" and t.deps[0] not in {p.key for p in lost})
    for task in [*lost, lost_dos]:
        (tmp_path / "fs" / task.relpath).unlink()
    for task in tasks:
        if task.deps and task.deps[0] in {p.key for p in lost}:
            (tmp_path / "fs" / task.relpath).unlink()
    for n in (32, 64):  # and no earlier merge holds them (tests/test_ledger.py: when one does)
        (tmp_path / "fs" / f"N{n}" / "tasks.nc").unlink()
    before = study.task_status(cfg, results_root=tmp_path)
    assert before["packing"] == (6, 8) and before["dos"] == (5, 8) and before["response"] == (6, 8)
    per_size = study.task_status(cfg, results_root=tmp_path, per_size=True)
    assert per_size[(32, "packing")] == (3, 4) and per_size[(64, "packing")] == (3, 4)
    assert sum(per_size[(n, "dos")][0] for n in (32, 64)) == 5
    summary = study.run_study(cfg, results_root=tmp_path)
    assert (summary.done, summary.failed) == (2 + 2 * 2 + 1, 0)
    assert summary.skipped == len(tasks) - summary.done
    for n in (32, 64):
        for name in ("gstar.nc", "dos.nc"):
            a, b = _load(root / "fs" / f"N{n}" / name), _load(tmp_path / "fs" / f"N{n}" / name)
            xr.testing.assert_identical(a.drop_attrs(deep=False), b.drop_attrs(deep=False))
    again = study.run_study(cfg, results_root=tmp_path, merge=False)
    assert (again.done, again.skipped) == (0, len(tasks))


def test_interrupted_run_is_a_balanced_smaller_ensemble(tmp_path, monkeypatch):
    # N = 32 with 4 packings per pressure, N = 64 with 2: stopped half-way through the queue, the run
    # has made half of each size's ensemble, every packing with its G* and D(s)
    cfg = parse_config(SIZES.replace("packings_per_pressure = 2", "packings_per_pressure = [4, 2]"), "fs.toml")
    tasks = plan_tasks(cfg)
    real = study.execute_task
    calls = {"n": 0}

    def interrupted(*args):
        calls["n"] += 1
        if calls["n"] > len(tasks) // 2:
            raise KeyboardInterrupt
        return real(*args)

    monkeypatch.setattr(study, "execute_task", interrupted)
    with pytest.raises(KeyboardInterrupt):
        study.run_study(cfg, results_root=tmp_path)
    done = [t for t in tasks if (tmp_path / "fs" / t.relpath).exists()]
    assert len(done) == len(tasks) // 2
    packings = sorted((t.labels["n_particles"], t.labels["packing"]) for t in done if t.kind == "packing")
    assert packings == [(32, 0), (32, 0), (32, 1), (32, 1), (64, 0), (64, 0)]  # both pressures each
    packed = {t.key for t in done if t.kind == "packing"}
    assert all(t.deps[0] in packed for t in done if t.deps)
    assert sum(t.kind != "packing" for t in done) == 2 * len(packed)  # each with its G* and D(s)


@pytest.mark.slow  # a whole (finite-size) study on Dask
def test_dask_runs_every_size_to_the_same_datasets(finite_size, tmp_path):
    distributed = pytest.importorskip("distributed")
    cfg, root, _ = finite_size
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        summary = study.run_study(cfg, results_root=tmp_path, scheduler=cluster.scheduler_address)
    assert (summary.done, summary.failed) == (len(plan_tasks(cfg)), 0)
    for n in (32, 64):
        for name in ("gstar.nc", "dos.nc"):
            a, b = _load(root / "fs" / f"N{n}" / name), _load(tmp_path / "fs" / f"N{n}" / name)
            xr.testing.assert_identical(a.drop_attrs(deep=False), b.drop_attrs(deep=False))


def test_memory_estimate_counts_the_dos_tasks():
    """A size whose D(s) comes from dos tasks is estimated with them: dense below AUTO_DENSE_BELOW, slicing above."""
    from pipeline.dos import AUTO_DENSE_BELOW
    from pipeline.resources import dos_memory, study_memory

    big = SIZES.replace("n_particles = [32, 64]", f"n_particles = [64, {4 * AUTO_DENSE_BELOW}]").replace(
        'method = "slicing"', 'method = "auto"')
    cfg = parse_config(big, "fs_big.toml")
    sub = size_config(cfg, 4 * AUTO_DENSE_BELOW)
    without = study_memory(sub, 1)
    estimate = study._memory_estimate(cfg, 1)
    assert estimate == study_memory(sub, 1, dos_method="slicing") >= without
    assert estimate >= dos_memory(4 * AUTO_DENSE_BELOW, "slicing")
    # a dense dos task of the same size would need the dense decomposition
    assert dos_memory(4 * AUTO_DENSE_BELOW, "dense") > estimate
