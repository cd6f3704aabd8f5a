"""A study of sphere packings (d = 3, issue 26) through the study layer: tasks, merged datasets, analyses.

The dimension enters the packing tasks' parameters only for spheres (disk keys are what they were),
every dataset of spheres says ``dim = 3``, and the analyses count z_iso in three dimensions.
"""

import numpy as np
import pytest
import xarray as xr

from pipeline.analysis.selection import dimension_of_dataset, distance_to_jamming
from pipeline.config import parse_config
from pipeline.packing_io import read_packing
from pipeline.study import run_study
from pipeline.tasks import plan_tasks, study_dir

SPHERES = """
[study]
name = "spheres"
[ensemble]
dim = 3
n_particles = 64
distribution = "polydisperse"
pressures = [1e-2, 1e-3]
packings_per_pressure = 2
seed = 5
[response]
betas = [1.0]
omega_min = 1e-4
omega_max = 1e1
n_omega = 5
method = "direct"
[modes]
enabled = false
[dos]
n_bins = 8
s_min = 1e-6
s_max = 1e1
method = "slicing"
[analyses]
run = ["collapse", "dos"]
"""


@pytest.mark.slow  # a whole (small) study of spheres
def test_a_sphere_study_runs_and_its_datasets_say_d_3(tmp_path):
    cfg = parse_config(SPHERES, "spheres.toml")
    tasks = plan_tasks(cfg)
    assert all(t.params["dim"] == 3 for t in tasks if t.kind == "packing")
    assert run_study(cfg, results_root=tmp_path).failed == 0
    root = study_dir(cfg, tmp_path)
    for task in tasks:
        if task.kind == "packing":
            assert read_packing(root / task.relpath).dim == 3
        else:
            with xr.open_dataset(root / task.relpath) as ds:
                assert ds.attrs["dim"] == 3, task.kind
                if task.kind == "response":  # its texts are of spheres (pipeline.datasets)
                    assert "soft spheres (3d)" in ds.attrs["source"] and ds.attrs["G0_units"] == "k L^-1"
    for name in ("gstar.nc", "dos.nc"):
        with xr.open_dataset(root / name) as ds:
            assert ds.attrs["dim"] == 3 and dimension_of_dataset(ds).z_c == 6, name
            assert "soft spheres (3d)" in ds.attrs["source"] and "sphere packings" in ds.attrs["title"], name
            assert "disk" not in ds.attrs["source"] + ds.attrs["title"] + ds.attrs["units_system"], name
            assert ds["pressure"].attrs["reduced_units"] == "k L^-1", name   # a force per area in d = 3
    with xr.open_dataset(root / "dos.nc") as dos:
        assert dos["packing_delta_z"].attrs["long_name"] == "excess coordination Delta z = z - 6 of each packing"
    with xr.open_dataset(root / "gstar.nc") as g:
        g = g.load()
    assert g["delta_z"].attrs["long_name"] == "excess coordination Delta z = z - 6 (rattlers removed)"
    assert g["volume"].attrs["reduced_units"] == "L^3"
    assert g["volume"].attrs["long_name"].startswith("cell volume Omega = L_box^3")
    assert g["G0"].attrs["reduced_units"] == g["storage_modulus"].attrs["reduced_units"] == "k L^-1"
    assert g["eta0"].attrs["reduced_units"] == "k tau0 L^-1"
    # Delta z = z - 6 as the packings count it, and z - z_iso adds 2 (d - 1) / N' = 4 / N'
    dz, n = g["delta_z"].values, g["n_particles"].values
    assert np.all(np.isfinite(dz)) and np.all(dz > -1e-12)
    np.testing.assert_allclose(distance_to_jamming(g, "z-z_iso"), dz + 4 / n, rtol=1e-14)
    # the volume is the cube's
    for task in tasks:
        if task.kind == "packing":
            pk = read_packing(root / task.relpath)
            at = list(g["pressure"].values).index(task.labels["pressure"]), task.labels["packing"]
            assert g["volume"].values[at] == pytest.approx(pk.box_length ** 3, rel=1e-15)
    # the report says it is of spheres and what its Delta z is
    from pipeline.report import write_report

    report = write_report(cfg, results_root=tmp_path, n_bootstrap=2).read_text()
    assert "**Spheres, d = 3.** Delta z = z - z_c = z - 6" in report


def test_disk_task_keys_do_not_name_a_dimension():
    cfg = parse_config(SPHERES.replace("dim = 3\n", "").replace("n_particles = 64", "n_particles = 32"), "d.toml")
    assert all("dim" not in t.params for t in plan_tasks(cfg))


def test_the_dense_limit_is_one_of_matrix_size_in_every_dimension():
    from pipeline.errors import ConfigError
    from pipeline.modes import dense_size_limit

    assert dense_size_limit() == 8192 and dense_size_limit(3) == 5461   # 2 x 8192 - 1 = 3 x 5461 - 2
    assert parse_config(SPHERES, "s.toml").modes.dense_limit == 5461
    assert parse_config(SPHERES.replace("dim = 3\n", ""), "d.toml").modes.dense_limit == 8192
    with pytest.raises(ConfigError, match="5461 in d = 3"):
        parse_config(SPHERES.replace("[modes]\n", "[modes]\ndense_limit = 6000\n"), "s.toml")
    with pytest.raises(ConfigError, match="limit 5461"):
        parse_config(SPHERES.replace("n_particles = 64", "n_particles = 6000")
                     .replace('method = "direct"', 'method = "spectral"'), "s.toml")
