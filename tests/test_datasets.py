"""The netCDF schema: per-task datasets, the merged gstar/modes/dos datasets, the density of states."""

import dataclasses
import datetime
import json
import re
import shutil
import sys

import numpy as np
import pytest
import xarray as xr

from pipeline import datasets
from pipeline.config import parse_config
from pipeline.datasets import (
    COMPRESS_MIN_BYTES,
    cf_attributes,
    chunked_encoding,
    density_of_states,
    merge_study,
    modes_dataset,
    response_dataset,
)
from pipeline.errors import InputError, JamrheoWarning, UnjammedError
from pipeline.gallery import jittered_network
from pipeline.packing import contact_geometry
from pipeline.packing_io import read_packing
from pipeline.storage import write_dataset
from pipeline.tasks import plan_tasks, study_dir


# ----------------------------------------------------------------------------- per-task datasets
@pytest.fixture(scope="module")
def packing(packing_factory):
    return packing_factory(64, 1e-2, seed=7)


@pytest.fixture(scope="module")
def geometry(packing):
    return contact_geometry(packing)


@pytest.fixture(scope="module")
def network():
    return jittered_network(rows=8)


def test_response_dataset(packing, geometry):
    ds = response_dataset(packing, beta=1.0, omega_min=1e-4, omega_max=10.0, n_omega=6, prestress=False,
                          method="auto", on_failure="fallback")
    assert ds.sizes["omega"] == 6
    for name in ("storage_modulus", "loss_modulus", "residual"):
        assert ds[name].dtype == np.float64
        assert np.all(np.isfinite(ds[name].values))
    for name in list(ds.data_vars) + list(ds.coords):
        assert ds[name].attrs.get("units") and ds[name].attrs.get("long_name"), name
    for key in ("G0", "eta0", "G_inf", "eta_inf", "method", "beta", "prestress",
                "n_particles", "n_rattlers", "delta_z"):
        assert key in ds.attrs
    assert ds.attrs["n_particles"] == geometry.n_particles
    assert ds.attrs["n_rattlers"] == packing.n_particles - geometry.n_particles
    assert ds.attrs["G0"] > 0
    assert np.all(ds["residual"].values < 1e-10)
    assert np.all(ds["loss_modulus"].values > 0)
    # G' rises from G0 towards G_inf on this grid, G'' / omega falls from eta0 to eta_inf
    g = ds["storage_modulus"].values
    assert ds.attrs["G0"] * (1 - 1e-6) <= g.min() and g.max() <= ds.attrs["G_inf"] * (1 + 1e-6)
    with pytest.raises(InputError):
        response_dataset(packing, beta=1.0, omega_min=-1.0, omega_max=1.0, n_omega=4)


def test_modes_dataset_contract(network):
    geometry = network
    ds = modes_dataset(geometry, beta=1.0, k=5, method="shift-invert")
    assert ds.sizes["mode"] == 5
    for name in ("eigenrate", "mode_viscosity", "shear_coupling", "nonaffinity", "residual"):
        assert ds[name].dtype == np.float64
        assert ds[name].dims == ("mode",)
    for name in list(ds.data_vars) + list(ds.coords):
        assert "units" in ds[name].attrs and "long_name" in ds[name].attrs
    assert np.all(np.diff(ds["eigenrate"].values) > 0)
    for key in ("method", "beta", "prestress", "n_particles", "n_rattlers", "delta_z", "pressure"):
        assert key in ds.attrs
    assert ds.attrs["method"] == "shift-invert"
    assert ds.attrs["n_particles"] == geometry.n_particles
    full = modes_dataset(geometry, beta=1.0)
    assert full.attrs["method"] == "dense"
    assert full.sizes["mode"] == 2 * geometry.n_particles - 1
    np.testing.assert_allclose(ds["eigenrate"].values, full["eigenrate"].values[:5], rtol=1e-9)


def test_modes_dataset_bad_input(network):
    geometry = network
    with pytest.raises(InputError, match="beta"):
        modes_dataset(geometry, beta=-1.0)
    # unjammed: most contacts removed
    loose = dataclasses.replace(geometry, i=geometry.i[:20], j=geometry.j[:20], rij=geometry.rij[:20],
                                distance=geometry.distance[:20], overlap=geometry.overlap[:20],
                                force=geometry.force[:20])
    with pytest.raises(UnjammedError):
        modes_dataset(loose, beta=1.0)


def test_modes_dataset_of_a_packing_counts_rattlers(packing, geometry):
    ds = modes_dataset(packing, beta=0.5, k=6, method="shift-invert")
    assert ds.attrs["n_particles"] == geometry.n_particles
    assert ds.attrs["n_particles"] + ds.attrs["n_rattlers"] == packing.n_particles
    assert ds.attrs["pressure"] == packing.pressure
    assert ds["eigenrate"].attrs["units"] == "1" and ds["eigenrate"].attrs["reduced_units"] == "1/tau0"


# ----------------------------------------------------------------------------- merged datasets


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
    """``ds`` without the provenance that differs between two writes.

    That is the time (also in ``history``), the commit (others may commit meanwhile) and the
    checksum of the file (it covers those attributes).
    """
    return ds.drop_attrs(deep=False).assign_attrs({k: v for k, v in ds.attrs.items()
                                                   if k not in ("created", "git_commit", "history", "data_sha256")})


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


def test_merged_datasets_name_the_protocol_their_packings_record(tiny_study, tmp_path, monkeypatch):
    cfg, ref_root, _ = tiny_study
    shutil.copytree(ref_root / "tiny", tmp_path / "tiny")
    merge_study(cfg, tmp_path)
    packs = [read_packing(tmp_path / "tiny" / t.relpath) for t in plan_tasks(cfg) if t.kind == "packing"]
    assert {p.meta["protocol"] for p in packs} == {cfg.ensemble.protocol}
    for name in ("gstar.nc", "modes.nc", "dos.nc"):
        with xr.open_dataset(tmp_path / "tiny" / name) as ds:
            assert ds.attrs["protocol"] == cfg.ensemble.protocol
            assert json.loads(ds.attrs["protocol_parameters"]) == json.loads(packs[0].meta["protocol_parameters"])
    # a packing made otherwise shows up: both names, no single parameter set
    first = tmp_path / "tiny" / next(t for t in plan_tasks(cfg) if t.kind == "packing").relpath

    def read(path):
        packing = read_packing(path)
        if path == first:
            packing.meta["protocol"] = "fire"
        return packing

    monkeypatch.setattr(datasets, "read_packing", read)
    merge_study(cfg, tmp_path)
    with xr.open_dataset(tmp_path / "tiny" / "gstar.nc") as ds:
        assert set(ds.attrs["protocol"].split(",")) == {"fire", cfg.ensemble.protocol}
        assert "protocol_parameters" not in ds.attrs


def test_missing_task_files_are_nan(tiny_study, tmp_path):
    cfg, ref_root, ref = tiny_study
    shutil.copytree(ref_root / "tiny", tmp_path / "tiny")
    tasks = plan_tasks(cfg)
    gone = [next(t for t in tasks if t.kind == kind) for kind in ("response", "modes")]
    for task in gone:
        (tmp_path / "tiny" / task.relpath).unlink()
    (tmp_path / "tiny" / "tasks.nc").unlink()  # no earlier merge holds them (tests/test_ledger.py: when one does)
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


# ----------------------------------------------------------------------------- CF conventions and storage
#: The UDUNITS strings the datasets may use (CF-1.10 sec. 3.1). Every quantity is in the reduced
#: units k = tau0 = L = 1, hence dimensionless; "k", "tau0" or "L^2" would not parse.
UDUNITS_USED = {"1"}
_REDUCED_TOKEN = re.compile(r"^(k|tau0|L)(?:\^(-?[1-9]))?$")


def _dimension(reduced_units: str) -> dict:
    """Exponents of k, tau0, L in a ``reduced_units`` string such as "k tau0", "1/tau0", "L^2"."""
    sign, text = (-1, reduced_units[2:]) if reduced_units.startswith("1/") else (1, reduced_units)
    exponents = {"k": 0, "tau0": 0, "L": 0}
    for token in text.split():
        match = _REDUCED_TOKEN.match(token)
        assert match, f"reduced_units {reduced_units!r}: {token!r} is not k, tau0 or L to a power"
        exponents[match[1]] += sign * int(match[2] or 1)
    return exponents


def _units(var) -> dict:
    return _dimension(var.attrs.get("reduced_units", "1")) if var.attrs.get("reduced_units") else \
        {"k": 0, "tau0": 0, "L": 0}


def _plus(a, b):
    return {key: a[key] + b[key] for key in a}


def _task_datasets(cfg, root):
    """The response and modes task files of a study, opened: ``{relpath: Dataset}``."""
    out = {}
    for task in plan_tasks(cfg):
        if task.kind in ("response", "modes"):
            with xr.open_dataset(root / cfg.name / task.relpath) as ds:
                out[task.relpath] = ds.load()
    return out


def test_datasets_follow_cf_conventions(tiny_study):
    cfg, root, data = tiny_study
    for name, ds in {**data, **_task_datasets(cfg, root)}.items():
        assert ds.attrs["Conventions"] == "CF-1.10", name
        for key in ("title", "history", "source", "references", "units_system"):
            assert isinstance(ds.attrs.get(key), str) and ds.attrs[key].strip(), (name, key)
        assert "Critical viscoelastic response in jammed solids" in ds.attrs["references"]
        when, command = ds.attrs["history"].split(": ", 1)
        assert datetime.datetime.fromisoformat(when).tzinfo is not None and command, name
        assert "linalg_backend" in ds.attrs, name
        for var_name, var in ds.variables.items():
            assert var.attrs.get("long_name"), (name, var_name)
            assert var.attrs.get("units") in UDUNITS_USED, (name, var_name, var.attrs.get("units"))
            if "reduced_units" in var.attrs:
                assert var.attrs["long_name"].endswith(f"in units of {var.attrs['reduced_units']}")
                _dimension(var.attrs["reduced_units"])


def test_reduced_units_are_dimensionally_consistent(tiny_study):
    """G' and G0 are moduli like the 2d pressure, eta = G tau0, omega and s are rates, D(s) ds is a number."""
    _, _, data = tiny_study
    g, m, d = data["gstar.nc"], data["modes.nc"], data["dos.nc"]
    modulus, time = _units(g["G0"]), {"k": 0, "tau0": 1, "L": 0}
    assert modulus == {"k": 1, "tau0": 0, "L": 0}
    for var in (g["storage_modulus"], g["loss_modulus"], g["G_inf"], g["pressure"], m["pressure"], d["pressure"]):
        assert _units(var) == modulus, var.name
    for var in (g["eta0"], g["eta_inf"], m["mode_viscosity"]):
        assert _units(var) == _plus(modulus, time), var.name
    rate = _units(g["omega"])
    assert _plus(rate, time) == {"k": 0, "tau0": 0, "L": 0}
    for var in (m["eigenrate"], d["s"], d["s_lower"], d["s_upper"]):
        assert _units(var) == rate, var.name
    assert _plus(_units(d["dos"]), _units(d["s"])) == {"k": 0, "tau0": 0, "L": 0}
    assert _units(g["volume"]) == {"k": 0, "tau0": 0, "L": 2}
    for var in (g["residual"], g["delta_z"], g["phi"], m["nonaffinity"], d["mode_count"]):
        assert "reduced_units" not in var.attrs, var.name


def test_history_names_the_command(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["/x/pipeline/__main__.py", "run", "my config.toml"])
    assert cf_attributes("t")["history"].endswith(": python -m pipeline run 'my config.toml'")
    monkeypatch.setattr(sys, "argv", ["/usr/bin/jamrheo", "merge"])
    assert cf_attributes("t")["history"].endswith(": jamrheo merge")


def test_small_variables_are_stored_uncompressed(tiny_study):
    """A chunk index costs more than zlib saves on a few hundred values: the tiny study's merged variables."""
    _, root, data = tiny_study
    for name in data:
        with xr.open_dataset(root / "tiny" / name) as ds:
            for var_name, var in ds.variables.items():
                if var.dtype.kind in "biuf" and var.ndim and var.size * var.dtype.itemsize < COMPRESS_MIN_BYTES:
                    assert not var.encoding["zlib"] and var.encoding["contiguous"], (name, var_name)


SYNTHETIC = """
[study]
name = "synthetic"
[ensemble]
n_particles = 128
pressures = [1e-1, 1e-2, 1e-3]
packings_per_pressure = 4
seed = 3
[response]
betas = [1.0]
[modes]
method = "dense"
[dos]
n_bins = 10
s_min = 1e-7
s_max = 1e1
[beta_sweep]
pressure = 1e-2
packings = 2
betas = [0.1, 1.0, 10.0]
"""


def _synthetic_modes_study(results_root, toml, seed=0):
    """A study directory whose modes task files hold random spectra of the study's shapes (nothing computed).

    Each packing keeps a random number of particles (rattlers removed), so the
    spectra have different lengths, as in a real study.
    """
    cfg = parse_config(toml, "synthetic.toml")
    rng = np.random.default_rng(seed)
    n = cfg.ensemble.n_particles
    root = study_dir(cfg, results_root)
    for task in plan_tasks(cfg):
        if task.kind != "modes":
            continue
        n_modes = 2 * (n - int(rng.integers(0, n // 20 + 1))) - 1
        values = {"eigenrate": np.sort(10 ** rng.uniform(-6, 0, n_modes)),
                  "mode_viscosity": rng.lognormal(size=n_modes), "shear_coupling": rng.normal(size=n_modes),
                  "nonaffinity": rng.lognormal(size=n_modes)}
        ds = xr.Dataset({k: ("mode", v) for k, v in values.items()}, coords={"mode": np.arange(n_modes)},
                        attrs={"task_key": task.key})
        write_dataset(ds, root / task.relpath)
    return cfg, root


def test_merged_modes_are_compressed_in_whole_spectra_and_read_back_unchanged(tmp_path, monkeypatch):
    monkeypatch.setattr(datasets, "CHUNK_BYTES", 16 * 1024)  # small, so that this small study is cut into chunks
    cfg, root = _synthetic_modes_study(tmp_path, SYNTHETIC)
    assert sorted(merge_study(cfg, tmp_path)) == ["dos", "modes"]
    with xr.open_dataset(root / "modes.nc") as m:
        m = m.load()
    eigenrate = m["eigenrate"]
    assert eigenrate.shape[:3] == (3, 4, 3) and 0.3 < float(np.isnan(eigenrate).mean()) < 0.7
    for name in ("eigenrate", "mode_viscosity", "shear_coupling", "nonaffinity"):
        encoding = m[name].encoding
        assert encoding["zlib"] and encoding["shuffle"], name
        chunk = encoding["chunksizes"]
        assert chunk == (1, 4, 1, m.sizes["mode"]), name  # whole spectra of all packings, split by pressure, beta
    # the same dataset, uncompressed and contiguous: identical on reading, larger on disk
    plain = tmp_path / "plain.nc"
    write_dataset(m, plain, encoding={name: {"zlib": False, "shuffle": False, "contiguous": True}
                                      for name, var in m.variables.items() if var.dtype.kind in "biuf"})
    with xr.open_dataset(plain) as p:
        p = p.load()
        assert not p["eigenrate"].encoding["zlib"]
        xr.testing.assert_identical(p, m)
    assert (root / "modes.nc").stat().st_size < 0.75 * plain.stat().st_size


def test_chunks_keep_whole_axes_and_bound_their_size():
    ds = xr.Dataset({"x": (("pressure", "packing", "beta", "omega"), np.zeros((8, 50, 8, 36))),
                     "y": (("pressure", "packing", "beta", "mode"), np.zeros((8, 50, 8, 2047)))})
    enc = chunked_encoding(ds)
    assert enc["x"]["chunksizes"] == (8, 50, 8, 36)  # 0.9 MB: one chunk
    assert enc["y"]["chunksizes"] == (1, 50, 1, 2047)
    huge = xr.Dataset({"z": (("pressure", "packing", "beta", "mode"), np.zeros((2, 3, 1, 200_000)))})
    assert chunked_encoding(huge)["z"]["chunksizes"] == (1, 1, 1, 200_000)  # over the bound: a spectrum stays whole
    for name in ("x", "y"):
        assert np.prod(enc[name]["chunksizes"]) * 8 <= datasets.CHUNK_BYTES


# ----------------------------------------------------------------------------- D(s) from dos-task counts
def _counted(rates_per_packing, n_bins=8, s_min=1e-4, s_max=10.0, rel_error=None):
    """(task, dataset) pairs of dos tasks holding the histogram of the given rates, as dos_dataset writes."""
    from pipeline.tasks import Task

    edges = np.logspace(np.log10(s_min), np.log10(s_max), n_bins + 1)
    out = []
    for (p, k), rates in rates_per_packing.items():
        count = np.histogram(rates, bins=edges)[0].astype(float)
        norm = len(rates) * np.diff(edges)
        ds = xr.Dataset({"count": ("s", count), "dos": ("s", count / norm),
                         "dos_error": ("s", (rel_error or 0.0) * count / norm)},
                        coords={"s": ("s", np.sqrt(edges[1:] * edges[:-1])), "s_lower": ("s", edges[:-1]),
                                "s_upper": ("s", edges[1:])},
                        attrs={"n_modes": len(rates), "method": "slicing"})
        out.append((Task("dos", {}, ("pk",), f"k{p}{k}", {"pressure": p, "packing": k, "beta": 1.0}), ds))
    return out


def test_dos_from_counts_is_density_of_states_of_the_same_rates():
    from pipeline.datasets import dos_from_counts

    rng = np.random.default_rng(3)
    rates = {(p, k): 10 ** rng.uniform(-3.5, 0.9, size=40 + 7 * k) for p in (1e-2, 1e-3) for k in range(3)}
    rates[(1e-3, 2)] = rates[(1e-3, 2)][:5]  # packings of different sizes weigh by their modes
    del rates[(1e-2, 1)]  # a missing task (failed): the others count
    grid = {"pressure": [1e-2, 1e-3], "packing": np.arange(3), "beta": [1.0]}
    delta_z = np.array([[0.3, 0.4, np.nan], [0.1, 0.2, 0.3]])
    counted = dos_from_counts(_counted(rates), grid, 8, 1e-4, 10.0, delta_z=delta_z)
    padded = np.full((2, 3, 1, 60), np.nan)
    for (p, k), r in rates.items():
        padded[grid["pressure"].index(p), k, 0, :r.size] = r
    eigenrate = xr.DataArray(padded, dims=("pressure", "packing", "beta", "mode"),
                             coords={"pressure": grid["pressure"], "beta": [1.0],
                                     "delta_z": (("pressure", "packing"), delta_z)})
    reference = density_of_states(eigenrate, 8, 1e-4, 10.0)
    for name in ("dos", "mode_count", "n_packings", "delta_z", "s", "s_lower", "s_upper"):
        np.testing.assert_array_equal(counted[name].values, reference[name].values, err_msg=name)
    assert counted["n_packings"].values.ravel().tolist() == [2, 3]
    assert np.isnan(counted["packing_n_modes"].values[0, 1, 0]) and counted["packing_n_modes"].values[1, 2, 0] == 5
    assert "dos_error" not in counted  # exact counts


def test_dos_from_counts_propagates_errors_and_refuses_other_bins():
    from pipeline.datasets import dos_from_counts

    rates = {(1e-2, 0): np.logspace(-3, 0.5, 30), (1e-2, 1): np.logspace(-3, 0.5, 50)}
    grid = {"pressure": [1e-2], "packing": np.arange(2), "beta": [1.0]}
    counted = dos_from_counts(_counted(rates, rel_error=0.1), grid, 8, 1e-4, 10.0)
    # each packing's count error 0.1 count, added in quadrature, over the ensemble's modes and the width
    count = {k: np.histogram(r, bins=np.logspace(-4, 1, 9))[0] for (_, k), r in rates.items()}
    widths = np.diff(np.logspace(-4, 1, 9))
    expected = np.sqrt((0.1 * count[0]) ** 2 + (0.1 * count[1]) ** 2) / (80 * widths)
    np.testing.assert_allclose(counted["dos_error"].values[0, 0], expected, rtol=1e-12)
    with pytest.raises(InputError, match="its bins are not the study's 8 log-spaced bins"):
        dos_from_counts(_counted(rates, n_bins=8, s_max=20.0), grid, 8, 1e-4, 10.0)
    # modes outside the bins count in the normalisation, and are warned about as density_of_states does
    wide = {(1e-2, 0): np.logspace(-6, 0.5, 30)}
    with pytest.warns(JamrheoWarning, match="outside the DOS range"):
        counted = dos_from_counts(_counted(wide), {**grid, "packing": np.arange(1)}, 8, 1e-4, 10.0)
    assert float((counted["dos"] * (counted["s_upper"] - counted["s_lower"])).sum()) < 1


# ----------------------------------------------------------------------------- the dimension's texts (issue 26)
_TIME = {"k": 0, "tau0": 1, "L": 0}
_NUMBER = {"k": 0, "tau0": 0, "L": 0}


@pytest.fixture(scope="module")
def spheres(packing_factory):
    return packing_factory(64, 1e-2, seed=1, dim=3)


def test_sphere_task_datasets_name_spheres_and_their_units(spheres, packing):
    """A dataset of spheres says spheres and counts its units in d = 3; one of disks says what it always did."""
    kwargs = dict(beta=1.0, omega_min=1e-3, omega_max=10.0, n_omega=3, method="direct")
    g3, g2 = response_dataset(spheres, **kwargs), response_dataset(packing, **kwargs)
    m3, m2 = modes_dataset(spheres, beta=1.0, method="dense"), modes_dataset(packing, beta=1.0, method="dense")
    for ds in (g3, m3):
        assert ds.attrs["dim"] == 3
        assert "soft spheres (3d)" in ds.attrs["source"] and "disk" not in ds.attrs["source"]
        assert "sphere radii" in ds.attrs["units_system"] and "disk" not in ds.attrs["units_system"]
    for ds in (g2, m2):
        assert "dim" not in ds.attrs and "soft disks (2d)" in ds.attrs["source"]
        assert ds.attrs["units_system"] == datasets.UNITS_SYSTEM
    # a modulus is a force per area, k L / L^(d-1): k for disks, k L^-1 for spheres; a viscosity is G tau0
    for ds, length in ((g2, 0), (g3, -1)):
        modulus = {"k": 1, "tau0": 0, "L": length}
        for name in ("storage_modulus", "loss_modulus"):
            assert _units(ds[name]) == modulus, name
        assert _dimension(ds.attrs["G0_units"]) == modulus
        assert _dimension(ds.attrs["eta0_units"]) == _plus(modulus, _TIME)
        assert _plus(_units(ds["omega"]), _TIME) == _NUMBER
    # <s_n|sigma_hat> = Omega v_gamma is a volume (L^d); eta_n is a viscosity; s_n a rate, as for disks
    for modes, gstar, d in ((m2, g2, 2), (m3, g3, 3)):
        assert _units(modes["shear_coupling"]) == {"k": 0, "tau0": 0, "L": d}
        assert _units(modes["mode_viscosity"]) == _plus(_units(gstar["storage_modulus"]), _TIME)
        assert _plus(_units(modes["eigenrate"]), _TIME) == _NUMBER
        assert _units(modes["mode_viscosity"]) == _plus(_units(gstar["loss_modulus"]), _TIME)


def test_the_texts_of_merged_sphere_datasets_are_in_three_dimensions():
    """Delta z = z - z_c with z_c = 2d, the pressure a force per area, the source and title of spheres."""
    rates = _rates(np.logspace(-3, 0, 50))
    disks, spheres = density_of_states(rates, 8, 1e-4, 1e1), density_of_states(rates, 8, 1e-4, 1e1, dim=3)
    assert _units(disks["pressure"]) == {"k": 1, "tau0": 0, "L": 0}
    assert _units(spheres["pressure"]) == {"k": 1, "tau0": 0, "L": -1}
    xr.testing.assert_identical(disks.drop_vars("pressure"), spheres.drop_vars("pressure"))  # only the units differ
    from pipeline.datasets import dos_from_counts

    grid = {"pressure": [1e-2], "packing": np.arange(1), "beta": [1.0]}
    for d, z_c in ((2, 4), (3, 6)):
        counted = dos_from_counts(_counted({(1e-2, 0): np.logspace(-3, 0.5, 30)}), grid, 8, 1e-4, 10.0,
                                  delta_z=np.array([[0.2]]), dim=d)
        long_name = counted["packing_delta_z"].attrs["long_name"]
        assert long_name == f"excess coordination Delta z = z - {z_c} of each packing"
    assert cf_attributes("t")["source"].endswith("of frictionless viscous soft disks (2d), from their stiffness "
                                                 "and damping matrices")
    assert cf_attributes("t", dim=3)["source"].endswith("of frictionless viscous soft spheres (3d), from their "
                                                        "stiffness and damping matrices")
    assert cf_attributes("t")["units_system"] == datasets.UNITS_SYSTEM
    with pytest.raises(InputError, match="d = 4"):
        cf_attributes("t", dim=4)
