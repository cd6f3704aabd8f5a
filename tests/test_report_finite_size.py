"""The report of a finite-size study (pipeline.finite_size_report), dispatched from pipeline.report.write_report."""

import json
import math
import shutil

import numpy as np
import pytest
import xarray as xr

from pipeline.analysis.finite_size import QUANTITIES, size_exponents
from pipeline.config import parse_config, size_config
from pipeline.errors import InputError
from pipeline.report import write_report
from pipeline.storage import write_dataset
from pipeline.tasks import study_dir
from tests.synthetic import make_gstar, make_modes, sample_rates

SIZES = (256, 1024, 4096)
PRESSURES = np.array([1e-2, 1e-3, 1e-4, 1e-5])
CONFIG = f"""
[study]
name = "fs_test"
description = "synthetic finite-size study"
[ensemble]
n_particles = {list(SIZES)}
pressures = {PRESSURES.tolist()}
packings_per_pressure = [5, 4, 3]
[modes]
enabled = false
[analyses]
run = ["collapse", "dos"]
bootstrap = 4
variants_omega_max = [0.3]
variants_s_max = [0.3]
variants_delta_z = ["z-4"]
variants_pressures = ["all", "drop_highest"]
"""
N_BINS = 30


def _gln_dz(n):
    """Ensemble-mean z - 4 whose z - z_iso obeys N Delta z = sqrt(4 + p N^2) (Goodrich, Liu and Nagel)."""
    return np.sqrt(4 + PRESSURES * n**2) / n - 2.0 / n


def _size_datasets(rng, n, packings, per_packing_counts=True):
    gstar = make_gstar(rng, dz_means=_gln_dz(n), n_packings=packings)
    gstar = gstar.assign_coords(pressure=PRESSURES, n_particles=(("pressure", "packing"),
                                                                 np.full((PRESSURES.size, packings), float(n))))
    dz = gstar["delta_z"].values
    modes = make_modes(rng, dz_means=_gln_dz(n), n_packings=packings, n_modes=600,
                       modes_of=lambda a, k, b, d, m: {"eigenrate": sample_rates(rng, m, d**1.9, 0.47)})
    s = modes["eigenrate"].transpose("pressure", "packing", "beta", "mode").values
    edges = np.logspace(-8, 1, N_BINS + 1)
    cnt = np.zeros(s.shape[:3] + (N_BINS,))
    for idx in np.ndindex(*s.shape[:3]):
        cnt[idx] = np.histogram(s[idx][np.isfinite(s[idx])], bins=edges)[0]
    n_modes = np.isfinite(s).sum(axis=3).astype(float)          # 0 for the failed task
    total = n_modes.sum(axis=1)
    widths = np.diff(edges)
    dos = {"dos": (("pressure", "beta", "s"), cnt.sum(axis=1) / (total[..., None] * widths)),
           "mode_count": (("pressure", "beta", "s"), cnt.sum(axis=1)),
           "n_packings": (("pressure", "beta"), (n_modes > 0).sum(axis=1))}
    if per_packing_counts:
        dos.update(packing_mode_count=(("pressure", "packing", "beta", "s"), cnt),
                   packing_n_modes=(("pressure", "packing", "beta"), n_modes))
    dos = xr.Dataset(dos, coords={"pressure": PRESSURES, "beta": [1.0], "packing": np.arange(packings),
                                  "s": np.sqrt(edges[1:] * edges[:-1]), "s_lower": ("s", edges[:-1]),
                                  "s_upper": ("s", edges[1:]), "delta_z": ("pressure", np.nanmean(dz, axis=1))})
    return gstar, dos


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A finite-size study on disk: N = 256 and 1024 with per-packing counts, 4096 with per-pressure counts only."""
    root = tmp_path_factory.mktemp("results")
    config = parse_config(CONFIG, "fs_test.toml")
    rng = np.random.default_rng(12)
    for n, packings in zip(SIZES, (5, 4, 3)):
        gstar, dos = _size_datasets(rng, n, packings, per_packing_counts=n != 4096)
        d = study_dir(size_config(config, n), root)
        write_dataset(gstar, d / "gstar.nc")
        write_dataset(dos, d / "dos.nc")
    return config, root


@pytest.mark.slow  # a whole (finite-size) study
def test_the_report_of_a_finite_size_study(study, tmp_path):
    config, root = study
    path = write_report(config, root, n_bootstrap=4, seed=1)
    assert path == root / "fs_test" / "report.md"
    summ = json.loads((root / "fs_test" / "summary.json").read_text())
    assert summ["sizes"] == list(SIZES) and set(summ["by_size"]) == {str(n) for n in SIZES}
    for n in SIZES:
        for q in QUANTITIES:
            e = summ["by_size"][str(n)][q]
            assert set(e) >= {"value", "error", "error_statistical", "error_systematic"}
            assert e["value"] is not None or e["failed"]
    # the numbers are those of the analyses of each size (here N = 1024, recomputed independently)
    d = study_dir(size_config(config, 1024), root)
    with xr.open_dataset(d / "gstar.nc") as g, xr.open_dataset(d / "dos.nc") as s:
        ref = size_exponents(g.load(), s.load(), n_particles=1024, omega_max=(0.3,), s_max=(0.3,), delta_z=("z-4",),
                             pressures=("all", "drop_highest"), n_bootstrap=4, seed=1)
    for q in ("mu", "lambda", "lambda_prime", "delta_z_pressure_exponent"):
        assert summ["by_size"]["1024"][q]["value"] == pytest.approx(ref.estimate(q).value, rel=1e-12)
    # the synthetic G* has mu = 1.05 at every size; N = 4096 has no per-packing counts: no bootstrap for D(s)
    assert all(abs(summ["by_size"][str(n)]["mu"]["value"] - 1.05) < 0.1 for n in SIZES)
    assert summ["by_size"]["4096"]["lambda_prime"]["error_statistical"] is None
    assert summ["by_size"]["1024"]["lambda_prime"]["error_statistical"] > 0
    for q in QUANTITIES:
        ex = summ["extrapolated"][q]
        assert "N^-1" in ex["method"] and isinstance(ex["decided"], bool) and len(ex["forms"]) == 2
    fss = summ["finite_size_collapse"]
    assert fss["collapses"] and abs(fss["slope"]["value"] - 0.5) < 0.1
    assert set(summ["answers"]) >= {"lambda -> 2? (G* collapse in Delta z)", "mu -> 1? (G* collapse in Delta z)"}
    assert all(a["answer"] in ("yes", "no", "not decided") for a in summ["answers"].values())
    text = path.read_text()
    for piece in ("## The exponents per size", "## The extrapolation N -> infinity", "N Delta z against p N^2",
                  "## Plain answers", "paper 1.05(5)", "per-pressure bin counts of dos.nc", "wall time",
                  "they do not extrapolate in p"):
        assert piece in text
    figs = {p.name for p in (root / "fs_test" / "figures").glob("*.png")}
    assert figs >= {"delta_z_sizes.png", "finite_size_collapse.png", "exponents_delta_z.png", "exponents_sqrtp.png",
                    "gstar_collapse_sizes.png", "dos_collapse_sizes.png"}
    # unchanged inputs: not recomputed
    before = path.stat().st_mtime_ns
    write_report(config, root, n_bootstrap=4, seed=1)
    assert path.stat().st_mtime_ns == before


@pytest.mark.slow  # a whole (finite-size) study
def test_a_missing_size_is_reported_as_failed_and_never_replaces_more(study, tmp_path):
    config, root = study
    copy = tmp_path / "results"
    shutil.copytree(root, copy)
    write_report(config, copy, n_bootstrap=4, seed=1)          # the full report (if the first test did not)
    gone = study_dir(size_config(config, 1024), copy) / "gstar.nc"
    gone.rename(gone.with_suffix(".away"))
    with pytest.raises(InputError, match="refusing to replace.*by_size/1024/mu"):
        write_report(config, copy, n_bootstrap=4, seed=1)
    write_report(config, copy, n_bootstrap=4, seed=1, force=True)
    summ = json.loads((copy / "fs_test" / "summary.json").read_text())
    mu = summ["by_size"]["1024"]["mu"]
    assert mu["value"] is None and "missing gstar.nc of N = 1024" in mu["failed"]
    assert summ["finite_size_collapse"]["failed_sizes"] == {"1024": "missing dataset (gstar.nc)"}
    assert summ["extrapolated"]["mu"]["sizes"] == [256, 4096]
    assert "1024" in summ["extrapolated"]["mu"]["excluded"]
    assert not summ["extrapolated"]["mu"]["decided"]              # two sizes cannot test the form
    text = (copy / "fs_test" / "report.md").read_text()
    assert "failed: collapse: missing gstar.nc of N = 1024" in text
    assert math.isfinite(summ["by_size"]["256"]["mu"]["value"])
