"""The report's input cache and its refusal to replace a report with less (pipeline.report)."""

from __future__ import annotations

import dataclasses
import json
import shutil

import pytest
import xarray as xr

from pipeline import analysis as an
from pipeline import report as rp
from pipeline.config import AnalysesSettings
from pipeline.errors import InputError

FEW = dict(variants_omega_max=(0.3,), variants_s_max=(0.1,), variants_delta_z=("z-4",),
           variants_pressures=("all", "drop_highest"))


@pytest.fixture
def study_copy(quick_study, tmp_path):
    config, root = quick_study
    (tmp_path / config.name).mkdir()
    for name in ("gstar", "modes", "dos"):
        shutil.copy(root / config.name / f"{name}.nc", tmp_path / config.name / f"{name}.nc")
    return config, tmp_path


def _counting(monkeypatch, name):
    calls = []
    original = getattr(an, name)

    def counted(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(an, name, counted)
    return calls


def test_unchanged_inputs_are_not_recomputed_and_changed_ones_are(study_copy, monkeypatch):
    config, root = study_copy
    cfg = dataclasses.replace(config, analyses=AnalysesSettings(run=("collapse",), **FEW), beta_sweep=None)
    calls = _counting(monkeypatch, "collapse_exponents")
    path = rp.write_report(cfg, root, benchmarks_dir=root / "none", n_bootstrap=2)
    first = len(calls)
    assert first > 0 and (path.parent / "report_inputs.json").exists()
    text = path.read_text()
    assert rp.write_report(cfg, root, benchmarks_dir=root / "none", n_bootstrap=2) == path
    assert len(calls) == first and path.read_text() == text            # served from the cache
    digest = json.loads((path.parent / "report_inputs.json").read_text())["hash"]
    g = xr.load_dataset(root / cfg.name / "gstar.nc")
    g.attrs["created"] = "another time"                                 # attributes are not inputs
    g.to_netcdf(root / cfg.name / "gstar.nc")
    inputs = {"gstar": g, "modes_prestress": None,
              **{n: xr.load_dataset(root / cfg.name / f"{n}.nc") for n in ("modes", "dos")}}
    assert rp.inputs_hash(cfg, inputs, n_bootstrap=2, seed=0) == digest
    assert rp.inputs_hash(cfg, inputs, n_bootstrap=3, seed=0) != digest   # another bootstrap is another input
    g["storage_modulus"][0, 0] = g["storage_modulus"][0, 0] * 1.001
    g.to_netcdf(root / cfg.name / "gstar.nc")
    rp.write_report(cfg, root, benchmarks_dir=root / "none", n_bootstrap=2)
    assert len(calls) > first                                           # changed data: recomputed


def test_a_report_is_never_replaced_with_less(study_copy):
    config, root = study_copy
    cfg = dataclasses.replace(config, analyses=AnalysesSettings(run=("dos",), **FEW), beta_sweep=None)
    path = rp.write_report(cfg, root, benchmarks_dir=root / "none", n_bootstrap=2)
    summary = json.loads((path.parent / "summary.json").read_text())
    assert summary["eta_n_spearman"]["value"] is not None and summary["lambda_prime"]["value"] is not None
    before = {p.name: p.read_bytes() for p in path.parent.glob("*") if p.is_file()}
    (root / cfg.name / "modes.nc").unlink()     # a fresh clone without the modes: dos.nc remains
    with pytest.raises(InputError, match=r"refusing to replace .*report\.md.*modes\.nc.*eta_n_spearman") as err:
        rp.write_report(cfg, root, benchmarks_dir=root / "none", n_bootstrap=2)
    assert "\n" not in str(err.value)
    after = {p.name: p.read_bytes() for p in path.parent.glob("*") if p.is_file()}
    assert after == {k: v for k, v in before.items() if k != "modes.nc"}   # nothing written
    # forced: the partial report, D(s) from dos.nc (no bootstrap), the rest null with its reason
    rp.write_report(cfg, root, benchmarks_dir=root / "none", n_bootstrap=2, force=True)
    summary = json.loads((path.parent / "summary.json").read_text())
    assert summary["lambda_prime"]["value"] is not None and summary["lambda_prime"]["error_statistical"] is None
    assert summary["eta_n_spearman"]["value"] is None and "modes.nc" in summary["eta_n_spearman"]["reason"]
