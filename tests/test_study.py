"""End-to-end studies: local processes and Dask give identical datasets; runs resume."""

import json
import shutil

import numpy as np
import pytest
import xarray as xr

import pipeline.study as study
from pipeline.config import parse_config
from pipeline.errors import JamrheoWarning

TINY = """
[study]
name = "tiny"
[ensemble]
n_particles = 48
pressures = [1e-1, 1e-2]
packings_per_pressure = 2
seed = 7
[response]
betas = [1.0]
omega_min = 1e-4
omega_max = 1e1
n_omega = 8
method = "direct"
[modes]
method = "dense"
[dos]
n_bins = 12
s_min = 1e-6
s_max = 1e1
"""

DATASETS = ("gstar.nc", "modes.nc", "dos.nc")


def _load(root):
    out = {}
    for name in DATASETS:
        with xr.open_dataset(root / name) as ds:
            out[name] = ds.load()
    return out


def assert_same_datasets(a, b):
    for name in DATASETS:
        xr.testing.assert_identical(a[name].drop_attrs(deep=False), b[name].drop_attrs(deep=False))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The tiny study run once in-process; its datasets are the reference."""
    root = tmp_path_factory.mktemp("ref")
    cfg = parse_config(TINY, "tiny.toml")
    summary = study.run_study(cfg, results_root=root)
    assert summary.failed == 0 and summary.skipped == 0
    assert summary.done == len(study.plan_tasks(cfg))
    return cfg, root, _load(root / "tiny")


def test_datasets_schema(reference):
    cfg, root, data = reference
    g = data["gstar.nc"]
    assert g["storage_modulus"].dims == ("pressure", "packing", "beta", "omega")
    assert set(g.coords) >= {"delta_z", "phi", "n_particles", "omega", "beta", "pressure", "packing"}
    for ds in data.values():
        for name, var in ds.variables.items():
            assert "units" in var.attrs and "long_name" in var.attrs, name
        for key in ("config", "jamrheo_version", "git_commit", "numba_version", "scipy_version",
                    "pyamg_version", "numpy_version", "created"):
            assert key in ds.attrs, key
    # jammed packings: finite, positive moduli; Delta z falls with pressure
    assert np.all(np.isfinite(g["storage_modulus"].values)) and np.all(g["G0"].values > 0)
    dz = g["delta_z"].mean("packing").values
    assert dz[0] > dz[1] > 0
    m = data["modes.nc"]
    assert m["eigenrate"].dims == ("pressure", "packing", "beta", "mode")
    rates = m["eigenrate"].values
    assert np.all(np.diff(rates, axis=-1)[np.isfinite(np.diff(rates, axis=-1))] >= 0)
    d = data["dos.nc"]
    assert d["dos"].dims == ("pressure", "beta", "s")


def test_process_pool_and_dask_give_identical_datasets(reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    cfg, _, ref = reference
    study.run_study(cfg, results_root=tmp_path / "proc", workers=2)
    assert_same_datasets(ref, _load(tmp_path / "proc" / "tiny"))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        study.run_study(cfg, results_root=tmp_path / "dask", scheduler=cluster.scheduler_address)
    assert_same_datasets(ref, _load(tmp_path / "dask" / "tiny"))


def test_interrupted_run_resumes_to_identical_datasets(reference, tmp_path, monkeypatch):
    cfg, _, ref = reference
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
    assert_same_datasets(ref, _load(tmp_path / "tiny"))
    # both runs are in the run log, the first marked interrupted; wall times add up
    log = [json.loads(line) for line in (tmp_path / "tiny" / "run_log.jsonl").read_text().splitlines()]
    assert [r["interrupted"] for r in log] == [True, False]
    assert study.total_wall_time(cfg, tmp_path) == pytest.approx(sum(r["wall_time"] for r in log))


def test_truncated_task_file_is_recomputed_with_warning(reference, tmp_path):
    cfg, ref_root, ref = reference
    shutil.copytree(ref_root / "tiny", tmp_path / "tiny")
    victim = next((tmp_path / "tiny" / "response").glob("*.nc"))
    victim.write_bytes(victim.read_bytes()[:200])
    with pytest.warns(JamrheoWarning, match="corrupt or partial"):
        summary = study.run_study(cfg, results_root=tmp_path)
    assert summary.done == 1
    assert_same_datasets(ref, _load(tmp_path / "tiny"))


def test_changing_one_beta_recomputes_only_its_tasks(reference, tmp_path):
    cfg, ref_root, _ = reference
    shutil.copytree(ref_root / "tiny", tmp_path / "tiny")
    changed = parse_config(TINY.replace("betas = [1.0]", "betas = [1.0, 0.1]"), "tiny.toml")
    summary = study.run_study(changed, results_root=tmp_path)
    n_packings = 4
    assert summary.done == 2 * n_packings  # one response and one modes task per packing
    assert summary.skipped == len(study.plan_tasks(cfg))


def test_failed_task_is_reported_and_others_finish(reference, tmp_path, monkeypatch):
    cfg, _, _ = reference
    real = study.execute_task
    tasks = study.plan_tasks(cfg)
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
