"""The D(s) analyses in the natural units of a contact law other than the harmonic one (issue 26).

A synthetic ensemble obeys the D(s) scaling of eq. dos in the units tau_eff =
tau0 k / k_eff (pipeline.analysis.units) with k_eff / k = 5 Delta z (it varies
eightfold over the pressures): the rates stored are s tau0 = s tau_eff (k_eff / k).
The D(s) collapse must recover Delta' and lambda' from it, from each of its
three sources (eigenrates, per-packing counts, per-pressure counts), and the
same data read as harmonic must not. Harmonic datasets are not rescaled
(k_eff = k gives the harmonic analysis bit for bit), a dataset of alpha != 2
without k_eff is refused in one line, and the task files and merged D(s)
datasets carry k_eff.
"""

import warnings

import numpy as np
import pytest
import xarray as xr

from pipeline.analysis.spectrum import dos_bin_range, dos_collapse, dos_natural_units, dos_source
from pipeline.datasets import density_of_states, dos_from_counts
from pipeline.errors import AnalysisError, CollapseError, JamrheoWarning
from tests.synthetic import count_files, make_modes, sample_rates

DZ = np.array([0.03, 0.06, 0.12, 0.24])
DP, LP = 0.47, 1.9
N_BINS = 30
FIT = {"s_max": 0.3, "plateau_x_min": 10.0}


def _k_eff(dz):
    return 5.0 * dz


def _modes(seed=9, k_eff=_k_eff, n_packings=10, n_modes=1000):
    rng = np.random.default_rng(seed)
    modes = make_modes(rng, dz_means=DZ, n_packings=n_packings, n_modes=n_modes, k_eff=k_eff,
                       modes_of=lambda a, k, b, dz, m: {"eigenrate": sample_rates(rng, m, dz**LP, DP)})
    # the failed task (no eigenrates) has no Delta z either, as in the merged datasets
    dz = modes["delta_z"].values.copy()
    dz[~np.isfinite(modes["eigenrate"].values).any(axis=(2, 3))] = np.nan
    return modes.assign_coords(delta_z=(("pressure", "packing"), dz))


def _as_harmonic(ds):
    out = ds.drop_vars([n for n in ("contact_stiffness", "packing_contact_stiffness") if n in ds.variables])
    out.attrs = {}
    return out


def _range(modes):
    s = modes["eigenrate"].values
    return float(np.nanmin(s) / 1.001), float(np.nanmax(s) * 1.001)


def _counts(modes, s_range):
    """dos.nc as a study of dos tasks merges it (pipeline.datasets.dos_from_counts) from the same modes."""
    lo, hi, n = dos_bin_range(None, N_BINS, s_range)
    edges = np.logspace(np.log10(lo), np.log10(hi), n + 1)
    files, grid = count_files(modes, edges)
    k_eff = modes["contact_stiffness"].values if "contact_stiffness" in modes.coords else None
    with warnings.catch_warnings():   # the bins leave no mode out here, but say so if they did
        warnings.filterwarnings("ignore", message=r".* lie outside the DOS range", category=JamrheoWarning)
        out = dos_from_counts(files, grid, n, lo, hi, delta_z=modes["delta_z"].values,
                              n_particles=modes["n_particles"].values, contact_stiffness=k_eff)
    return out.assign_attrs(modes.attrs)


def test_dos_collapse_in_effective_units_recovers_the_exponents_and_harmonic_units_do_not():
    modes = _modes()
    res = dos_collapse(modes, n_bootstrap=5, seed=1, **FIT)
    assert abs(res.Delta_prime.value - DP) < 0.04 and abs(res.lambda_prime.value - LP) < 0.25
    assert 0 < res.Delta_prime.error < 0.05 and 0 < res.lambda_prime.error < 0.2
    assert abs(res.lambda_prime.value - LP) < 3 * res.lambda_prime.error + 0.02
    assert res.quality < 5 and res.n_plateau_points >= 3
    # the stored D(s) keeps s tau0 and says with which k_eff / k per pressure it was rescaled
    kbar = np.nanmean(modes["contact_stiffness"].values, axis=1)
    np.testing.assert_allclose(res.dos["contact_stiffness"].values, kbar, rtol=1e-14)
    s, D = dos_natural_units(res.dos)
    np.testing.assert_allclose(s * kbar[:, None], np.broadcast_to(res.dos["s"].values, s.shape), rtol=1e-14)
    # sum D ds is invariant: the same modes per unit of s tau_eff
    widths = (res.dos["s_upper"] - res.dos["s_lower"]).values
    np.testing.assert_allclose(np.nansum(D * widths / kbar[:, None], axis=1),
                               np.nansum(res.dos["dos"].values * widths, axis=1), rtol=1e-12)
    # read as harmonic, s* ~ Dz^(lambda' + 1) and D ~ k_eff^(Delta' - 1): no collapse, or a wrong one
    try:
        wrong = dos_collapse(_as_harmonic(modes), n_bootstrap=0, Delta_grid=np.linspace(0, 2, 21),
                             lambda_grid=np.linspace(0.6, 4.4, 20), **FIT)
        assert abs(wrong.Delta_prime.value - DP) > 0.3 or abs(wrong.lambda_prime.value - LP) > 0.5
    except CollapseError:
        pass


def test_the_three_sources_agree_in_effective_units():
    """Per-packing counts (merged as dos tasks are) give the eigenrates' fit and bootstrap; dos.nc its exponents."""
    modes = _modes(seed=4, n_packings=8, n_modes=800)
    s_range = _range(modes)
    counts = _counts(modes, s_range)
    kbar = np.nanmean(modes["contact_stiffness"].values, axis=1)
    np.testing.assert_allclose(counts["contact_stiffness"].values, kbar, rtol=1e-14)   # dos.nc's ensemble mean
    kw = {"n_bootstrap": 6, "seed": 3, **FIT}
    a = dos_collapse(modes, n_bins=N_BINS, s_range=s_range, **kw)
    b = dos_collapse(counts.drop_vars(["dos", "mode_count"]), **kw)
    assert (a.source, b.source) == ("eigenrates", "packing counts")
    np.testing.assert_allclose(b.dos["dos"].values, a.dos["dos"].values, rtol=1e-12, equal_nan=True)
    np.testing.assert_allclose([b.Delta_prime.value, b.lambda_prime.value],
                               [a.Delta_prime.value, a.lambda_prime.value], rtol=1e-9)
    np.testing.assert_allclose(b.bootstrap, a.bootstrap, rtol=1e-9)
    assert abs(a.Delta_prime.value - DP) < 0.05 and abs(a.lambda_prime.value - LP) < 0.3
    per_pressure = counts.drop_vars(["packing_mode_count", "packing_n_modes"])
    c = dos_collapse(per_pressure, n_bootstrap=0, **FIT)
    assert c.source == "pressure counts"
    np.testing.assert_allclose([c.Delta_prime.value, c.lambda_prime.value],
                               [a.Delta_prime.value, a.lambda_prime.value], rtol=1e-9)
    # the per-pressure dos.nc of the modes (pipeline.datasets.density_of_states) holds the same mean k_eff
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".* lie outside the DOS range", category=JamrheoWarning)
        binned = density_of_states(modes["eigenrate"], N_BINS, *s_range)
    np.testing.assert_allclose(binned["contact_stiffness"].values, kbar, rtol=1e-14)


def test_unit_stiffness_is_the_harmonic_analysis_bit_for_bit():
    """k_eff = k exactly (alpha != 2 but every k_eff / k = 1): the same numbers as the harmonic dataset."""
    harmonic = _modes(seed=5, k_eff=None, n_packings=6, n_modes=600)
    unit = harmonic.assign_coords(contact_stiffness=(("pressure", "packing"), np.ones(harmonic["delta_z"].shape)))
    unit.attrs["contact_exponent"] = 2.5
    kw = {"n_bootstrap": 3, "seed": 2, **FIT}
    a, b = dos_collapse(harmonic, **kw), dos_collapse(unit, **kw)
    assert (a.Delta_prime.value, a.lambda_prime.value, a.quality) == (b.Delta_prime.value, b.lambda_prime.value,
                                                                      b.quality)
    assert np.array_equal(a.bootstrap, b.bootstrap)
    assert "contact_stiffness" not in a.dos.coords   # a harmonic result holds nothing new
    s, D = dos_natural_units(a.dos)
    assert np.array_equal(D, a.dos["dos"].values, equal_nan=True)


def test_a_non_harmonic_dataset_without_k_eff_is_refused_in_one_line():
    modes = _modes(seed=6, n_packings=4, n_modes=300)
    counts = _counts(modes, _range(modes))
    cases = [
        (modes.drop_vars("contact_stiffness"), "needs the per-packing contact_stiffness"),
        (counts.drop_vars(["packing_mode_count", "packing_n_modes", "contact_stiffness"]),
         "needs the per-packing contact_stiffness"),
        (counts.drop_vars("packing_contact_stiffness"), "packing_contact_stiffness"),
    ]
    for ds, message in cases:
        with pytest.raises(AnalysisError, match=message) as err:
            dos_source(ds)
        assert "\n" not in str(err.value)
    bad = modes.assign_coords(contact_stiffness=-modes["contact_stiffness"])
    with pytest.raises(AnalysisError, match="must be positive"):
        dos_source(bad)


def test_task_files_of_a_hertzian_packing_record_k_eff():
    """The dos and modes task files record the k_eff / k of the response files (the mean by hand); harmonic: none."""
    from pipeline.datasets import modes_dataset, response_dataset
    from pipeline.dos import dos_dataset
    from pipeline.jamming import make_packing
    from pipeline.packing import contact_geometry

    hertz = make_packing(32, 1e-2, seed=3, contact_exponent=2.5)
    expected = np.mean(1.5 * contact_geometry(hertz).overlap ** 0.5)
    response = response_dataset(hertz, beta=1.0, omega_min=1e-2, omega_max=1.0, n_omega=2, method="direct")
    counts = dos_dataset(hertz, beta=1.0, s_min=1e-6, s_max=20.0, n_bins=6)
    modes = modes_dataset(hertz, beta=1.0)
    for ds in (response, counts, modes):
        assert ds.attrs["contact_stiffness"] == pytest.approx(expected, rel=1e-12)
        assert ds.attrs["contact_stiffness"] == response.attrs["contact_stiffness"]
    harmonic = make_packing(32, 1e-2, seed=3)
    assert "contact_stiffness" not in dos_dataset(harmonic, beta=1.0, s_min=1e-6, s_max=20.0, n_bins=6).attrs
    assert "contact_stiffness" not in modes_dataset(harmonic, beta=1.0).attrs


# --------------------------------------------------------------------------- the merged datasets of a Hertzian study
#: A tiny Hertzian study (2 pressures x 2 packings of 48 disks); ``{spectrum}`` is its modes or dos table.
HERTZ = """
[study]
name = "hertz_dos"
[ensemble]
n_particles = 48
pressures = [1e-2, 1e-3]
packings_per_pressure = 2
seed = 7
contact_exponent = 2.5
[response]
betas = [1.0]
omega_min = 1e-3
omega_max = 1e1
n_omega = 3
method = "direct"
{spectrum}
[dos]
n_bins = 10
s_min = 1e-6
s_max = 1e2
method = "slicing"
[analyses]
run = ["collapse", "dos"]
"""


def _run(tmp_path, spectrum):
    from pipeline.config import parse_config
    from pipeline.study import run_study
    from pipeline.tasks import plan_tasks, study_dir

    cfg = parse_config(HERTZ.replace("{spectrum}", spectrum), "hertz_dos.toml")
    tasks = plan_tasks(cfg)
    assert run_study(cfg, results_root=tmp_path).failed == 0
    root = study_dir(cfg, tmp_path)
    with xr.open_dataset(root / "gstar.nc") as g:
        k_eff = g["contact_stiffness"].transpose("pressure", "packing").values
    assert np.isfinite(k_eff).all() and (k_eff > 0).all()
    return cfg, tasks, root, k_eff


def _load(path):
    with xr.open_dataset(path) as ds:
        return ds.load()


@pytest.mark.slow  # a study, merged twice
def test_a_study_of_dos_tasks_stores_k_eff_in_dos_nc_and_keeps_it_without_its_task_files(tmp_path):
    from pipeline.datasets import merge_study

    cfg, tasks, root, k_eff = _run(tmp_path, "[modes]\nenabled = false")
    assert "dos" in {t.kind for t in tasks} and "modes" not in {t.kind for t in tasks}
    pressures = list(cfg.ensemble.pressures)
    for task in tasks:
        if task.kind == "dos":   # each dos file's k_eff is its response file's, bit for bit
            at = pressures.index(task.labels["pressure"]), task.labels["packing"]
            assert _load(root / task.relpath).attrs["contact_stiffness"] == k_eff[at]
    dos = _load(root / "dos.nc")
    np.testing.assert_array_equal(dos["packing_contact_stiffness"].transpose("pressure", "packing").values, k_eff)
    np.testing.assert_allclose(dos["contact_stiffness"].values, k_eff.mean(axis=1), rtol=1e-15)
    assert dos["contact_stiffness"].dims == ("pressure",)
    src = dos_source(dos)   # the per-packing counts, with the mean k_eff of all packings at each pressure
    assert src.kind == "packing counts"
    np.testing.assert_allclose(src.binned(None)["contact_stiffness"].values, k_eff.mean(axis=1), rtol=1e-15)
    # the committed datasets alone (no response or dos files) merge to the same dos.nc k_eff: the ledger
    for task in tasks:
        if task.kind in ("response", "dos"):
            (root / task.relpath).unlink()
    merge_study(cfg, results_root=tmp_path)
    again = _load(root / "dos.nc")
    for name in ("contact_stiffness", "packing_contact_stiffness"):
        np.testing.assert_array_equal(again[name].values, dos[name].values)


@pytest.mark.slow  # a study, merged twice
def test_modes_nc_of_a_hertzian_study_has_k_eff_from_its_modes_files(tmp_path):
    from pipeline.datasets import merge_study
    from pipeline.ledger import LEDGER

    cfg, tasks, root, k_eff = _run(tmp_path, '[modes]\nmethod = "dense"')
    modes = _load(root / "modes.nc")
    np.testing.assert_array_equal(modes["contact_stiffness"].transpose("pressure", "packing").values, k_eff)
    dos = _load(root / "dos.nc")   # from the eigenrates: the ensemble mean per pressure
    np.testing.assert_allclose(dos["contact_stiffness"].values, k_eff.mean(axis=1), rtol=1e-15)
    assert "packing_contact_stiffness" not in dos
    # without the response files (and no earlier merge to restore them from) the modes files give k_eff alone
    for task in tasks:
        if task.kind == "response":
            (root / task.relpath).unlink()
    for name in (LEDGER, "gstar.nc"):
        (root / name).unlink()
    merge_study(cfg, results_root=tmp_path)
    assert not (root / "gstar.nc").exists()
    again = _load(root / "modes.nc")
    np.testing.assert_array_equal(again["contact_stiffness"].transpose("pressure", "packing").values, k_eff)
