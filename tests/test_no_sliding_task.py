"""The beta -> infinity limit of eta_inf as a result of the study (issue 21 item 3): no_sliding tasks.

A small study with a beta sweep (N = 48, one pressure, 3 packings, the sweep on the first 2): its
no_sliding tasks store the limit in gstar.nc, equal to the direct solve bit for bit; the ledger restores
it; the report reads it, and without it says so instead of solving.
"""

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import pipeline.study as study
from pipeline.analysis.crossover import beta_crossover
from pipeline.config import load_config, parse_config
from pipeline.errors import InputError
from pipeline.ledger import read_ledger
from pipeline.packing_io import read_packing
from pipeline.report import NO_SLIDING_MISSING, write_report
from pipeline.response import no_sliding_viscosity
from pipeline.storage import write_dataset
from pipeline.tasks import NO_SLIDING, plan_tasks

SWEEP = """
[study]
name = "sweep"
[ensemble]
n_particles = 48
pressures = [1e-2]
packings_per_pressure = 3
seed = 3
[response]
betas = [1.0]
omega_min = 1e-3
omega_max = 1e1
n_omega = 4
method = "direct"
[modes]
method = "dense"
[dos]
n_bins = 12
s_min = 1e-6
s_max = 1e2
[beta_sweep]
pressure = 1e-2
packings = 2
betas = [0.3, 3.0, 10.0, 100.0]
[analyses]
run = ["beta_crossover"]
bootstrap = 4
beta_min_factor = 0.1
beta_max = 100.0
"""
LIMITS = ("eta_inf_no_sliding", "no_sliding_residual", "no_sliding_iterations")
#: SHA-256 of the keys of SWEEP's packing, response and modes tasks in plan order, as planned before no_sliding
#: tasks existed: a new kind changes no key of the others.
OTHER_KEYS = "26062750a99bdd168e9cf5bf1e8614d08167ffd922ca53f10fbabbad66a7090f"
REPO = Path(__file__).resolve().parent.parent


def _gstar(root):
    with xr.open_dataset(root / "gstar.nc") as ds:
        return ds.load()


@pytest.fixture(scope="module")
def sweep_study(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    cfg = parse_config(SWEEP, "sweep.toml")
    summary = study.run_study(cfg, results_root=root)
    assert summary.failed == 0 and summary.done == len(plan_tasks(cfg))
    return cfg, root


def _sweep_packings(cfg):
    return [t for t in plan_tasks(cfg) if t.kind == "packing" and t.labels["packing"] < cfg.beta_sweep.packings]


def test_the_plan_has_one_no_sliding_task_per_sweep_packing_and_the_solver_defaults(sweep_study):
    """One task per packing of the sweep (not the third packing), reading it, with the solver's defaults."""
    import inspect

    cfg, _ = sweep_study
    tasks = plan_tasks(cfg)
    limits = [t for t in tasks if t.kind == "no_sliding"]
    assert [t.deps[0] for t in limits] == [t.key for t in _sweep_packings(cfg)]
    defaults = {name: p.default for name, p in inspect.signature(no_sliding_viscosity).parameters.items()
                if p.default is not inspect.Parameter.empty}
    assert all(t.params == NO_SLIDING == defaults for t in limits)
    # the other kinds keep their keys and order: those of the planner before no_sliding was a kind (HEAD 9d41277)
    others = " ".join(t.key for t in tasks if t.kind != "no_sliding")
    assert hashlib.sha256(others.encode()).hexdigest() == OTHER_KEYS


def test_the_committed_critical_ledgers_are_still_of_the_plan():
    """Every task results/critical's committed ledgers hold is still a task of configs/critical.toml (same key)."""
    ledgers = sorted((REPO / "results" / "critical").glob("N*/tasks.nc"))
    if not ledgers:
        pytest.skip("no committed ledger of configs/critical.toml")
    plan = {(t.subdir, t.key, t.kind) for t in plan_tasks(load_config(REPO / "configs" / "critical.toml"))}
    for path in ledgers:
        with xr.open_dataset(path) as ds:
            rows = set(zip(ds["key"].values.tolist(), ds["kind"].values.tolist()))
        assert rows and {(path.parent.name, key, kind) for key, kind in rows} <= plan, path


def test_the_stored_limit_is_the_direct_solve_and_bounds_eta_inf(sweep_study):
    """gstar.nc holds, per sweep packing, no_sliding_viscosity of its packing file bit for bit; NaN elsewhere.

    And it is the limit: eta_inf(beta) grows with beta towards it, from below.
    """
    cfg, root = sweep_study
    gstar = _gstar(root / "sweep")
    assert all(gstar[name].dims == ("pressure", "packing") for name in LIMITS)
    for task in _sweep_packings(cfg):
        direct = no_sliding_viscosity(read_packing(root / "sweep" / task.relpath))
        at = {"pressure": 0, "packing": task.labels["packing"]}
        assert gstar["eta_inf_no_sliding"].isel(at).item() == direct.viscosity
        assert gstar["no_sliding_residual"].isel(at).item() == direct.sliding_residual < 1e-8
        assert gstar["no_sliding_iterations"].isel(at).item() == direct.iterations
        eta_inf = gstar["eta_inf"].isel(at).sel(beta=sorted({*cfg.beta_sweep.betas, 1.0})).values
        assert np.all(np.diff(eta_inf) > 0) and eta_inf[-1] <= direct.viscosity * (1 + 1e-9)
    assert np.isnan(gstar["eta_inf_no_sliding"].isel(pressure=0, packing=2).item())  # not in the sweep


def test_the_ledger_restores_the_limits_without_computing_them(sweep_study, tmp_path):
    """Task files gone: the no_sliding tasks are held, none runs, and the merge writes the same limits."""
    cfg, ref_root = sweep_study
    shutil.copytree(ref_root / "sweep", tmp_path / "sweep")
    before = _gstar(tmp_path / "sweep")
    for kind in ("packing", "response", "no_sliding"):
        shutil.rmtree(tmp_path / "sweep" / kind)
    assert sum(row["kind"] == "no_sliding" for row in read_ledger(tmp_path / "sweep").values()) == 2
    # held: the limits and G* (the ledger), the packings (every reader is held or has its file: the modes)
    assert study.task_status(cfg, tmp_path) == {"packing": (3, 3), "response": (11, 11), "modes": (11, 11),
                                                "no_sliding": (2, 2)}
    ran = []
    real = study.execute_task
    mp = pytest.MonkeyPatch()
    mp.setattr(study, "execute_task", lambda kind, *args: ran.append(kind) or real(kind, *args))
    try:
        study.run_study(cfg, results_root=tmp_path)
    finally:
        mp.undo()
    assert ran == []
    after = _gstar(tmp_path / "sweep")
    for name in LIMITS:
        xr.testing.assert_identical(before[name], after[name])


def test_the_report_reads_the_stored_limit_and_without_it_says_so(sweep_study, tmp_path, monkeypatch):
    """The report's eta_inf_no_sliding is the crossover of the direct solves; without them it is null, with why.

    A report that had the number is not replaced by one without it (unless forced). (No figures: not tested here.)
    """
    import pipeline.report as report

    monkeypatch.setattr(report, "draw_figures", lambda *args, **kwargs: [])
    cfg, ref_root = sweep_study
    shutil.copytree(ref_root / "sweep", tmp_path / "sweep")
    write_report(cfg, tmp_path, n_bootstrap=4, cache=False)
    summary = json.loads((tmp_path / "sweep" / "summary.json").read_text())
    gstar = _gstar(tmp_path / "sweep")
    direct = [no_sliding_viscosity(read_packing(ref_root / "sweep" / t.relpath)).viscosity
              for t in _sweep_packings(cfg)]
    dos = xr.open_dataset(tmp_path / "sweep" / "modes.nc").load()
    o = cfg.analyses
    expected = beta_crossover(gstar, dos, beta_min_factor=o.beta_min_factor, beta_max=o.beta_max,
                              no_sliding=direct, min_points=2, n_bootstrap=4, seed=0).eta_inf_limit
    assert summary["eta_inf_no_sliding"]["value"] == expected.value and np.isfinite(expected.value)
    assert summary["eta_inf_no_sliding"]["error"] == expected.error

    # a study merged before the limits were tasks: its gstar.nc has none of them
    old = gstar.drop_vars(list(LIMITS))
    write_dataset(old, tmp_path / "sweep" / "gstar.nc")
    with monkeypatch.context() as m:  # refused before any analysis runs
        m.setattr(report, "run_analyses", lambda *args, **kwargs: pytest.fail("analyses ran"))
        with pytest.raises(InputError, match="jamrheo run CONFIG"):
            write_report(cfg, tmp_path, n_bootstrap=4, cache=False)
    write_report(cfg, tmp_path, n_bootstrap=4, cache=False, force=True)
    summary = json.loads((tmp_path / "sweep" / "summary.json").read_text())
    assert summary["eta_inf_no_sliding"]["value"] is None
    assert summary["eta_inf_no_sliding"]["reason"] == NO_SLIDING_MISSING
    assert summary["eta_inf_beta_exponent"]["value"] is not None  # the rest of the crossover is there
    assert NO_SLIDING_MISSING in (tmp_path / "sweep" / "report.md").read_text()


def test_a_study_without_a_beta_sweep_has_gstar_as_before(tmp_path):
    """No sweep, no no_sliding task: gstar.nc has no limit variables (the schema of the studies without a sweep)."""
    cfg = parse_config(SWEEP.split("[beta_sweep]")[0].replace("packings_per_pressure = 3", "packings_per_pressure = 1"),
                       "sweep.toml")
    assert not [t for t in plan_tasks(cfg) if t.kind == "no_sliding"]
    study.run_study(cfg, results_root=tmp_path)
    assert not set(LIMITS) & set(_gstar(tmp_path / "sweep").variables)
