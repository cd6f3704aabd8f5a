"""The critical-regime analyses (pipeline.analysis.critical) on synthetic datasets with known exponents."""

import numpy as np
import pytest
import xarray as xr

from pipeline.analysis import critical as cr
from pipeline.analysis.stats import Estimate
from pipeline.config import parse_config
from tests.synthetic import make_gstar

PRESSURES = np.array([1e-3, 3e-4, 1e-4, 3e-5, 1e-5, 5e-6, 2e-6, 1e-6, 5e-7, 2e-7, 1e-7])


def _delta_z_gstar(rng, n, law, *, packings=30, noise=0.03):
    """A gstar.nc-like dataset whose ensemble Delta z(p) follows ``law(p)`` (G0 ~ Delta z, eta0 ~ 1/Delta z)."""
    dz = law(PRESSURES)[:, None] * (1 + noise * rng.standard_normal((PRESSURES.size, packings)))
    shape = ("pressure", "packing")
    return xr.Dataset({"G0": (shape, 0.3 * dz), "eta0": (shape, 0.2 / dz)},
                      coords={"pressure": PRESSURES, "packing": np.arange(packings), "delta_z": (shape, dz),
                              "n_particles": (shape, np.full(dz.shape, float(n)))})


def test_the_local_exponent_of_an_exact_power_law_is_its_exponent():
    rng = np.random.default_rng(1)
    exact = _delta_z_gstar(rng, 16384, lambda p: 2.0 * p**0.53, noise=0.0)
    le = cr.local_exponents(exact, n_particles=16384, variants_delta_z=(), n_bootstrap=0)
    assert np.allclose(le.values["delta_z"], 0.53, atol=1e-12)
    assert np.allclose(le.values["G0"], 0.53, atol=1e-12)            # G0 ~ Delta z
    assert np.allclose(le.values["tau_star"], -1.06, atol=1e-12)     # tau* = eta0/G0 ~ Delta z^-2
    assert np.allclose(le.pressure, np.sqrt(le.p_low * le.p_high))
    # with scatter: within errors of the exponent, and the errors are those of the scatter
    noisy = _delta_z_gstar(rng, 16384, lambda p: 2.0 * p**0.53, noise=0.05)
    le = cr.local_exponents(noisy, n_particles=16384, variants_delta_z=(), n_bootstrap=100, seed=3)
    err = le.error["delta_z"]
    assert np.all(err > 0) and np.all(np.abs(le.values["delta_z"] - 0.53) < 4 * err)
    # the expected error: two ensemble means with relative SEM 0.05/sqrt(30) over ln(p_high/p_low)
    expected = np.sqrt(2) * 0.05 / np.sqrt(30) / np.log(le.p_high / le.p_low)
    assert np.allclose(err, expected, rtol=0.35)
    # bulk: p N^2 >= 10 at the lower pressure of each pair
    small = cr.local_exponents(noisy, n_particles=1024, variants_delta_z=(), n_bootstrap=0)
    assert list(small.bulk) == list(small.p_low * 1024**2 >= 10)
    assert small.lowest_bulk() == int(np.flatnonzero(small.bulk)[0])


def test_a_small_ensemble_gets_the_jackknife_beside_the_bootstrap():
    rng = np.random.default_rng(2)
    g = _delta_z_gstar(rng, 4096, lambda p: 2.0 * p**0.5, packings=5, noise=0.05)
    le = cr.local_exponents(g, n_particles=4096, n_bootstrap=50, seed=1)
    jack, boot = le.error_jackknife["delta_z"], le.error_bootstrap["delta_z"]
    assert np.all(np.isfinite(jack)) and np.all(jack > 0)
    assert np.allclose(jack, boot, rtol=0.6)                        # two estimates of the same error
    # the statistical part is the larger of the two; the z - z_iso variant adds a systematic part
    e = le.estimate("delta_z", 3)
    assert e.error_statistical == max(jack[3], boot[3]) and e.error_systematic > 0
    big = _delta_z_gstar(rng, 4096, lambda p: 2.0 * p**0.5, packings=30)
    assert np.all(np.isnan(cr.local_exponents(big, n_particles=4096, n_bootstrap=0).error_jackknife["delta_z"]))


@pytest.mark.parametrize("truth", ["correction", "free"])
def test_the_corrections_to_scaling_fit_recovers_its_parameters_and_the_criterion_the_form(truth):
    rng = np.random.default_rng(5 if truth == "correction" else 6)
    A, B, w = 0.9, 5.0, 0.3

    def law(p):
        return A * p**0.5 * (1 + B * p**w) if truth == "correction" else 2.0 * p**0.53

    gstars = {n: _delta_z_gstar(rng, n, law) for n in (4096, 16384)}
    res = cr.delta_z_asymptotic(gstars, variants_delta_z=(), variants_bulk_factor=(), n_bootstrap=25, seed=2)
    assert res.preferred == truth
    # the bulk points: p N^2 >= 10 (at N = 4096 down to 6e-7; at 16384 every pressure)
    assert set(res.points["size"].values.tolist()) == {4096, 16384}
    assert float(res.points["pressure"].where(res.points["size"] == 4096).min()) == pytest.approx(1e-6)
    if truth == "correction":
        c = res.correction
        assert not c.failed
        for est, true in ((c.A, A), (c.B, B), (c.w, w)):
            assert est.error > 0 and abs(est.value - true) < 3 * est.error
        assert res.delta_aicc > 6 and res.strength == "strong" and res.weight_correction > 0.95
        assert res.bootstrap_correction_fraction > 0.8
        # a free exponent fitted to curved data is an effective one, above 1/2
        assert res.free.x.value > 0.5 + 3 * res.free.x.error_statistical
    else:
        assert abs(res.free.x.value - 0.53) < 3 * res.free.x.error
        # the extra parameter buys no better fit: the simpler form wins (by the AICc penalty at least)
        assert res.correction.failed or (res.delta_aicc < 0 and res.correction.chi2 > res.free.chi2 - 2)


def test_a_correction_that_the_points_cannot_determine_is_a_failed_fit():
    p = np.logspace(-7, -3, 9)
    y = p**0.5 * (1 + 1e-9 * p**0.01)                       # no visible correction: w is not determined
    f = cr.fit_correction(p, y * (1 + 1e-4 * np.sin(np.arange(p.size))), 1e-3 * y)
    free = cr.fit_free(p, y, 1e-3 * y)
    assert abs(free.x.value - 0.5) < 1e-3
    assert f.failed or f.aicc > free.aicc                  # never preferred over the simpler form
    assert "needs at least 4 points" in cr.fit_correction(p[:3], y[:3], y[:3] * 1e-3).failed


@pytest.mark.slow  # fast tier under 60 s (#21 item 6): among its slowest
def test_window_exponents_tell_delta_z_from_sqrt_p():
    """G* = Dz^mu F(omega/Dz^lambda) with Dz ~ p^0.55: lambda in (p/k)^(1/2) is 2 x 0.55 x lambda in Dz."""
    rng = np.random.default_rng(7)
    p = np.array([1e-3, 3e-4, 1e-4, 3e-5, 1e-5])
    g = make_gstar(rng, dz_means=2.0 * p**0.55, n_packings=6, noise=0.02)
    g = g.assign_coords(pressure=p)
    windows = cr.window_exponents(g, n_particles=16384, omega_max=(0.3,), delta_z=("z-4",), n_bootstrap=8, seed=1)
    assert [(w.p_max, w.p_min) for w in windows] == [(1e-3, 1e-4), (3e-4, 3e-5), (1e-4, 1e-5)]
    for w in windows:
        assert not w.failed and w.bulk
        assert abs(w.lambda_delta_z.value - 1.95) < 0.1 and abs(w.mu_delta_z.value - 1.05) < 0.08
        assert w.lambda_sqrtp.value / w.lambda_delta_z.value == pytest.approx(2 * 0.55, abs=0.04)
        assert abs(w.x_delta_z.value - 0.55) < 0.03
        assert w.lambda_delta_z.error_statistical > 0
    # at N = 256 the windows below p = 10/N^2 = 1.5e-4 are finite-size
    small = cr.window_exponents(g, n_particles=256, omega_max=(0.3,), delta_z=("z-4",), n_bootstrap=0)
    assert [w.bulk for w in small] == [False, False, False]
    assert cr.window_pressures(p, decades=1.0, start=3e-4)[0][:2] == (3e-4, 3e-5)


def test_answers_are_not_decided_when_the_errors_are_large():
    def ask(v, e, stat=None, syst=0.0, **kw):
        return cr.critical_answer("x_to_half", Estimate(v, e, e if stat is None else stat, syst),
                                  question="x -> 1/2?", basis="test", n_packings=30, **kw)

    wide = ask(0.51, 0.04)
    assert wide.answer == "not decided" and "0.0075" in wide.statement
    assert wide.packings_needed == int(np.ceil(30 * (0.04 / 0.0075) ** 2))
    assert ask(0.53, 0.004).answer == "no" and ask(0.53, 0.004, needs="lower p").needs == ""
    assert ask(0.51, 0.04, needs="lower p").needs.endswith("or lower p")
    assert ask(0.501, 0.004).answer == "yes"
    # consistent with both 1/2 and 0.53 is never a yes, however close to 1/2
    assert ask(0.5, 0.02).answer == "not decided"
    # a systematic spread above the resolution: more packings cannot decide
    sys = ask(0.51, 0.02, stat=0.005, syst=0.019)
    assert sys.answer == "not decided" and sys.packings_needed is None and "cannot decide" in sys.needs
    assert ask(0.501, 0.004, caveat="the two forms disagree").answer == "not decided"
    assert ask(float("nan"), float("nan")).answer == "not decided"
    lam = cr.critical_answer("lambda_delta_z_to_2", Estimate(1.80, 0.02, 0.02, 0.0), question="", basis="",
                             n_packings=30)
    assert lam.answer == "no" and lam.target == 2.0 and lam.alternative == 1.87


def test_the_slowest_mode_cutoff_and_the_bin_floor():
    edges = np.logspace(-11, 1, 13)
    count = np.zeros((2, 1, 12))
    count[0, 0, 4:] = 3          # the slowest mode in [1e-7, 1e-6): the floor 1e-11 is below it
    count[1, 0, 0:] = 1          # modes in the lowest bin: the floor may be above the slowest rate
    dos = xr.Dataset({"mode_count": (("pressure", "beta", "s"), count)},
                     coords={"pressure": [1e-3, 1e-7], "beta": [1.0], "s": np.sqrt(edges[1:] * edges[:-1]),
                             "s_lower": ("s", edges[:-1]), "s_upper": ("s", edges[1:])})
    cut = cr.slowest_mode_cutoff(dos)
    assert cut["s_slowest_lower"].values[0] == pytest.approx(1e-7)
    assert cut["floor_below_slowest"].values.tolist() == [True, False]
    assert cut.attrs["s_floor"] == pytest.approx(1e-11)
    # the figure marks each pressure's slowest bin and the floor
    from pipeline import figures as fg

    widths = np.diff(edges)
    dos = dos.assign(dos=(("pressure", "beta", "s"), count / (count.sum(axis=2, keepdims=True) * widths)))
    dos = dos.assign_coords(delta_z=("pressure", [0.1, 0.001]))
    ax = fg.plot_dos_cutoff(dos, cut)
    vertical = sorted(float(line.get_xdata()[0]) for line in ax.lines if len(set(line.get_xdata())) == 1)
    assert vertical == pytest.approx([1e-11, 1e-11, 1e-7])      # pressure 2's slowest bin is the floor's


def test_the_critical_table_of_the_config():
    base = '[study]\nname = "c"\n[ensemble]\nn_particles = [64, 256]\npressures = [1e-3, 1e-4]\n'
    cfg = parse_config(base + "[critical]\nbulk_p_n2 = 30\n")
    assert cfg.critical.bulk_p_n2 == 30.0 and cfg.critical.window_decades == 1.0
    assert parse_config(base).critical is None
    assert cfg.critical.compare_delta_z == ()
    assert parse_config(base + '[critical]\ncompare_delta_z = ["z-4"]\n').critical.compare_delta_z == ("z-4",)
    with pytest.raises(Exception, match="critical.compare_delta_z.*unknown name 'z-3'"):
        parse_config(base + '[critical]\ncompare_delta_z = ["z-3"]\n')
    with pytest.raises(Exception, match="critical.window_decades.*must be > 0"):
        parse_config(base + "[critical]\nwindow_decades = 0\n")
    with pytest.raises(Exception, match="needs \"collapse\" in analyses.run"):
        parse_config(base + '[critical]\n[analyses]\nrun = ["dos"]\n')


# --------------------------------------------------------------------------- the report (pipeline.critical_report)

REPORT_PRESSURES = [1e-3, 3e-4, 1e-4, 3e-5, 1e-5]
REPORT_CONFIG = f"""
[study]
name = "crit_test"
[ensemble]
n_particles = [1024, 4096]
pressures = {REPORT_PRESSURES}
packings_per_pressure = [9, 10]
[modes]
enabled = false
[analyses]
run = ["collapse"]
variants_omega_max = [0.3]
variants_delta_z = ["z-4"]
variants_pressures = ["all"]
[critical]
compare_delta_z = ["z-z_iso"]
"""


@pytest.fixture(scope="module")
def report_study(tmp_path_factory):
    """Two sizes' gstar.nc on disk (Delta z ~ p^0.55, mu = 1.05, lambda = 1.95), no task files."""
    from pipeline.config import size_config
    from pipeline.storage import write_dataset
    from pipeline.tasks import study_dir

    root = tmp_path_factory.mktemp("results")
    config = parse_config(REPORT_CONFIG, "crit_test.toml")
    rng = np.random.default_rng(11)
    p = np.array(REPORT_PRESSURES)
    for n, k in ((1024, 9), (4096, 10)):
        g = make_gstar(rng, dz_means=2.0 * p**0.55, n_packings=k, noise=0.02)
        g = g.assign_coords(pressure=p, n_particles=(("pressure", "packing"), np.full((p.size, k), float(n))))
        write_dataset(g, study_dir(size_config(config, n), root) / "gstar.nc")
    return config, root


def _status(done):
    """A task_status stand-in: ``done[N]`` is True (all of that size's tasks done) or False (half)."""
    def status(config, results_root="results", per_size=False):
        return {(n, kind): ((20, 20) if done[n] else (10, 20)) for n in (1024, 4096)
                for kind in ("packing", "response")}
    return status


def test_the_report_refuses_a_study_without_a_complete_size(report_study, monkeypatch):
    from pipeline import critical_report
    from pipeline.errors import InputError

    config, root = report_study
    monkeypatch.setattr(critical_report, "task_status", _status({1024: False, 4096: False}))
    with pytest.raises(InputError, match="no size of study 'crit_test' is complete.*N = 4096: 20 of 40 tasks"):
        critical_report.write_critical_report(config, root, n_bootstrap=3)
    assert not (root / "crit_test" / "report.md").exists()
    # without task files no size is complete (the datasets alone do not say that every task is done)
    monkeypatch.undo()
    with pytest.raises(InputError, match="N = 1024: 0 of 90 tasks done"):
        critical_report.write_critical_report(config, root, n_bootstrap=3)


@pytest.mark.slow  # a whole report (windows, collapses, figures) over two sizes: ~70 s
def test_the_report_is_written_from_complete_sizes_only(report_study, monkeypatch):
    import json

    from pipeline import critical_report
    from pipeline.errors import InputError

    config, root = report_study
    out = root / "crit_test"
    # one complete size: reported alone, the other listed as not complete
    monkeypatch.setattr(critical_report, "task_status", _status({1024: True, 4096: False}))
    path = critical_report.write_critical_report(config, root, n_bootstrap=3, workers=1)
    summ = json.loads((out / "summary.json").read_text())
    assert summ["sizes"] == [1024] and summ["incomplete_sizes"] == {"4096": "20 of 40 tasks done"}
    assert set(summ["local_exponents"]) == {"1024"} and "not complete" in path.read_text()
    # both complete: every key of the issue, the answers one of the three words
    monkeypatch.setattr(critical_report, "task_status", _status({1024: True, 4096: True}))
    critical_report.write_critical_report(config, root, n_bootstrap=3, workers=1)
    summ = json.loads((out / "summary.json").read_text())
    assert summ["sizes"] == [1024, 4096]
    le = summ["local_exponents"]["4096"]
    assert set(le) >= {"pressure", "delta_z", "G0", "tau_star", "error"}
    assert all(abs(x - 0.55) < 0.1 for x in le["delta_z"])
    assert set(summ["delta_z_asymptotic"]) >= {"x_free", "correction", "preferred", "evidence"}
    assert set(summ["delta_z_asymptotic"]["correction"]) >= {"A", "B", "w"}
    w = summ["window_exponents"]["4096"][0]
    assert set(w) >= {"p_max", "p_min", "lambda_delta_z", "mu_delta_z", "lambda_sqrtp", "mu_sqrtp"}
    assert abs(w["lambda_delta_z"]["value"] - 1.95) < 0.15
    assert set(summ["answers"]) == {"x_to_half", "lambda_delta_z_to_2", "mu_delta_z_to_1"}
    assert all(a["answer"] in ("yes", "no", "not decided") for a in summ["answers"].values())
    assert summ["answers"]["x_to_half"]["answer"] == "no"          # the synthetic x is 0.55
    assert {"lambda_storage", "lambda_loss", "lambda"} <= set(summ["bulk_collapse"]["4096"])
    # the other Delta z beside the main one, with its own numbers (z - z_iso > z - 4: a smaller local x)
    other = summ["compared_definitions"]["z-z_iso"]
    x_iso, x_4 = other["local_exponents"]["4096"]["delta_z"], le["delta_z"]
    assert other["local_exponents"]["4096"]["definition"] == "z-z_iso"
    assert all(a < b for a, b in zip(x_iso, x_4)) and "x_free" in other["delta_z_asymptotic"]
    assert "Beside it: Delta z = z-z_iso" in (out / "report.md").read_text()
    figs = {f.name for f in (out / "figures").glob("*.png")}
    assert {"local_exponents.png", "window_exponents.png", "gstar_collapse_lowest.png"} <= figs
    # a size that is no longer complete: refused rather than reported with less, unless forced
    monkeypatch.setattr(critical_report, "task_status", _status({1024: True, 4096: False}))
    with pytest.raises(InputError, match="refusing to replace"):
        critical_report.write_critical_report(config, root, n_bootstrap=3, workers=1)
    critical_report.write_critical_report(config, root, n_bootstrap=3, workers=1, force=True)
    assert json.loads((out / "summary.json").read_text())["sizes"] == [1024]


def test_the_cli_picks_the_critical_report(monkeypatch, tmp_path):
    from pipeline import cli, critical_report

    calls = []

    def stub(config, results_root, **options):
        calls.append((config.name, results_root, options))
        return tmp_path / "report.md"

    monkeypatch.setattr(critical_report, "write_critical_report", stub)
    cfg = parse_config(REPORT_CONFIG, "crit_test.toml")
    assert cli._write_report(cfg, tmp_path, 7, False) == tmp_path / "report.md"
    assert calls == [("crit_test", tmp_path, {"n_bootstrap": 7, "seed": 0, "wall_time": None, "force": False})]


def test_a_contact_rule_that_scales_delta_z_by_a_power_of_p_shifts_x_by_that_power():
    from types import SimpleNamespace

    rng = np.random.default_rng(3)
    le = cr.local_exponents(_delta_z_gstar(rng, 16384, lambda p: 2.0 * p**0.5), n_particles=16384, n_bootstrap=0)
    rel = np.stack([np.zeros(PRESSURES.size), (PRESSURES / 1e-3) ** 0.04 - 1, np.full(PRESSURES.size, -0.2)])
    table = xr.Dataset({"relative_change": (("rule", "pressure"), rel)}, coords={"pressure": PRESSURES})
    shifts = cr.contact_rule_shifts(le, SimpleNamespace(table=table, rules=("overlap > 0", "power", "constant")))
    assert np.allclose(shifts["overlap > 0"], 0) and np.allclose(shifts["constant"], 0)
    assert np.allclose(shifts["power"], 0.04)


def test_a_size_whose_missing_tasks_failed_in_a_whole_run_is_complete(report_study, monkeypatch):
    import json

    from pipeline import critical_report
    from pipeline.tasks import study_dir

    config, root = report_study
    monkeypatch.setattr(critical_report, "task_status", _status({1024: True, 4096: False}))
    log = study_dir(config, root) / "run_log.jsonl"
    log.parent.mkdir(parents=True, exist_ok=True)
    for interrupted, failed, blocked, complete in ((True, 5, 15, False), (False, 5, 14, False), (False, 5, 15, True)):
        log.write_text(json.dumps({"interrupted": interrupted, "failed": failed, "blocked": blocked}) + "\n")
        got = critical_report.size_completeness(config, root)
        assert got[1024] == (True, "40 of 40 tasks done")
        assert got[4096][0] is complete and ("the other 20 failed" in got[4096][1]) is complete
    log.unlink()
    assert critical_report.size_completeness(config, root)[4096][0] is False
