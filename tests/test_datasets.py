"""The netCDF schema: per-task datasets, the merged gstar/modes/dos datasets, the density of states."""

import shutil

import numpy as np
import pytest
import xarray as xr

from pipeline.datasets import density_of_states, merge_study
from pipeline.errors import JamrheoWarning
from pipeline.tasks import plan_tasks


def test_datasets_schema(tiny_study):
    cfg, root, data = tiny_study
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


def _drop_created(ds):
    """``ds`` without the provenance that differs between two writes: time, and commit (others may commit meanwhile)."""
    return ds.drop_attrs(deep=False).assign_attrs({k: v for k, v in ds.attrs.items()
                                                   if k not in ("created", "git_commit")})


def test_merge_is_repeatable_and_follows_the_config(tiny_study, load_datasets, tmp_path):
    cfg, ref_root, ref = tiny_study
    shutil.copytree(ref_root / "tiny", tmp_path / "tiny")
    written = merge_study(cfg, tmp_path)
    assert sorted(written) == ["dos", "gstar", "modes"]
    again = load_datasets(tmp_path / "tiny")
    for name in ref:
        xr.testing.assert_identical(_drop_created(ref[name]), _drop_created(again[name]))
    g = ref["gstar.nc"]
    # coordinates in the config's order, every packing index, the task files' frequencies
    assert list(g["pressure"].values) == list(cfg.ensemble.pressures)
    assert list(g["packing"].values) == list(range(cfg.ensemble.packings_per_pressure))
    assert list(g["beta"].values) == list(cfg.response.betas)
    np.testing.assert_allclose(g["omega"].values, np.logspace(-4, 1, 8), rtol=1e-14)


def test_merged_entries_are_the_task_files(tiny_study):
    cfg, root, data = tiny_study
    g, m = data["gstar.nc"], data["modes.nc"]
    study_root = root / "tiny"
    for task in plan_tasks(cfg):
        where = {k: v for k, v in task.labels.items()}
        with xr.open_dataset(study_root / task.relpath) as ds:
            if task.kind == "response":
                for name in ("storage_modulus", "loss_modulus", "residual"):
                    np.testing.assert_array_equal(g[name].sel(where).values, ds[name].values)
                assert float(g["G0"].sel(where)) == ds.attrs["G0"]
            elif task.kind == "modes":
                merged = m["eigenrate"].sel(where).values
                n = ds.sizes["mode"]
                # packings differ in size after rattler removal: the rest is NaN padding
                np.testing.assert_array_equal(merged[:n], ds["eigenrate"].values)
                assert np.all(np.isnan(merged[n:]))
                assert float(m["n_particles"].sel(pressure=where["pressure"], packing=where["packing"])) \
                    == ds.attrs["n_particles"]


def test_missing_task_files_are_nan(tiny_study, tmp_path):
    cfg, ref_root, ref = tiny_study
    shutil.copytree(ref_root / "tiny", tmp_path / "tiny")
    tasks = plan_tasks(cfg)
    gone = [next(t for t in tasks if t.kind == kind) for kind in ("response", "modes")]
    for task in gone:
        (tmp_path / "tiny" / task.relpath).unlink()
    merge_study(cfg, tmp_path)
    with xr.open_dataset(tmp_path / "tiny" / "gstar.nc") as g, xr.open_dataset(tmp_path / "tiny" / "modes.nc") as m:
        where = gone[0].labels
        assert np.all(np.isnan(g["storage_modulus"].sel(where).values)) and np.isnan(float(g["G0"].sel(where)))
        assert int(np.isnan(g["storage_modulus"].values).any(axis=-1).sum()) == 1
        assert np.all(np.isnan(m["eigenrate"].sel(gone[1].labels).values))
        keep = {"pressure": cfg.ensemble.pressures[-1], "packing": 1}
        np.testing.assert_array_equal(m["eigenrate"].sel(keep).values,
                                      ref["modes.nc"]["eigenrate"].sel(keep).values)


def _rates(values):
    return xr.DataArray(np.asarray(values, dtype=float).reshape(1, 1, 1, -1),
                        dims=("pressure", "packing", "beta", "mode"),
                        coords={"pressure": [1e-3], "beta": [1.0]})


def test_density_of_states_normalisation_and_counts():
    rates = np.logspace(-3, 0, 300)
    d = density_of_states(_rates(np.r_[rates, np.nan, np.nan]), 30, 1e-4, 1e1)
    assert d["dos"].dims == ("pressure", "beta", "s")
    widths = (d.s_upper - d.s_lower).values
    assert float((d.dos * (d.s_upper - d.s_lower)).sum()) == pytest.approx(1.0, rel=1e-12)
    assert int(d["mode_count"].sum()) == 300 and int(d["n_packings"].squeeze()) == 1
    np.testing.assert_allclose(d["s"].values, np.sqrt(d.s_lower.values * d.s_upper.values))
    assert np.all(widths > 0)


def test_density_of_states_warns_about_rates_outside_its_range():
    with pytest.warns(JamrheoWarning, match="2 of 5 eigenrates"):
        d = density_of_states(_rates([1e-9, 1e-3, 1e-2, 1e-1, 1e3]), 10, 1e-4, 1e1)
    # the fraction inside the range: 3 of 5
    assert float((d.dos * (d.s_upper - d.s_lower)).sum()) == pytest.approx(0.6, rel=1e-12)
