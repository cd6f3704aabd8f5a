"""Tests of pipeline.report: the report of the quick study, and failures reported, not hidden."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil

import pytest
import xarray as xr

from pipeline import analysis as an
from pipeline import report as rp
from pipeline.config import AnalysesSettings
from pipeline.errors import CollapseError, InputError
from pipeline.report_text import BETA0_TOLERANCE

ALL = ("collapse", "dos", "nonaffinity", "beta_crossover", "relaxation")
REQUIRED = ("mu", "lambda", "Delta", "Delta_prime", "lambda_prime", "eta0_beta_exponent", "eta_inf_beta_exponent")


@pytest.fixture(scope="module")
def quick_report(quick_study, tmp_path_factory):
    config, root = quick_study
    # a few variants of each kind keep the fixture fast; the systematic error machinery is the same
    config = dataclasses.replace(config, analyses=AnalysesSettings(
        run=ALL, variants_omega_max=(0.3, 0.1), variants_s_max=(0.1,), variants_delta_z=("z-4", "z-z_iso"),
        variants_pressures=("all", "drop_highest"), beta_min_factor=1.0))
    bench = tmp_path_factory.mktemp("bench")
    (bench / "response.json").write_text(json.dumps({"gstar": [{"N": 256, "pressure": 1e-3, "beta": 1.0, "results": [
        {"method": "direct", "time": 0.2, "max_rel_error": 0.0, "status": "ok"},
        {"method": "krylov", "status": "failed", "reason": "no convergence"}]}]}))
    path = rp.write_report(config, root, benchmarks_dir=bench, n_bootstrap=8, seed=1, wall_time=12.5)
    summary = json.loads((path.parent / "summary.json").read_text())
    return path, summary


def test_report_written_with_table_and_figures(quick_report):
    path, _ = quick_report
    text = path.read_text()
    assert text.startswith("# Reproduction report: study `quick`")
    assert "| quantity | paper | this run | agrees? |" in text
    for paper in ("1.05(5)", "1.95(5)", "0.47(5)", "1.9(1)"):
        assert paper in text
    figs = sorted(p.name for p in (path.parent / "figures").glob("*.png"))
    for name in ("fig2c_regimes.png", "fig4a_gstar.png", "fig4b_collapse.png", "fig5a_dos.png",
                 "fig5b_dos_collapse.png", "fig6_nonaffinity.png", "fig7a_beta_dos.png", "fig7b_beta_gstar.png",
                 "relaxation_modulus.png", "benchmarks.png"):
        assert name in figs
        assert f"(figures/{name})" in text
    assert "12.5 s" in text and "git commit" in text
    assert not list(path.parent.glob(".*.tmp"))  # atomic writes leave no temporaries


def test_quick_numbers_finite_with_errors(quick_report):
    _, summary = quick_report
    for name in REQUIRED:
        assert name in summary and set(summary[name]) >= {"value", "error"}
    for name in ("mu", "lambda", "Delta_prime", "lambda_prime"):
        v, e = summary[name]["value"], summary[name]["error"]
        assert v is not None and math.isfinite(v), (name, summary[name])
        assert e is not None and math.isfinite(e) and e > 0, (name, summary[name])
    # physically sensible ranges (N = 256, 4 pressures): loose bounds around the paper's numbers
    assert 0.7 < summary["mu"]["value"] < 1.4
    assert 1.3 < summary["lambda"]["value"] < 2.6
    assert 0.2 < summary["Delta_prime"]["value"] < 0.8


def test_quick_beta_zero_and_eta0_grows_with_beta(quick_report):
    _, summary = quick_report
    dev = summary["beta0_max_relative_deviation"]["value"]
    assert dev is not None and dev < BETA0_TOLERANCE
    assert summary["eta0_beta_exponent"]["value"] > 0.5


def test_quick_eta0_monotone_in_beta(quick_study):
    config, root = quick_study
    g = xr.load_dataset(root / config.name / "gstar.nc")
    bc = an.beta_crossover(g, xr.load_dataset(root / config.name / "modes.nc"))
    eta0 = bc.viscosities["eta0"].values
    assert (eta0[1:] > eta0[:-1]).all(), eta0


def test_summary_is_strict_json_with_reasons(quick_report):
    path, summary = quick_report
    json.loads((path.parent / "summary.json").read_text(), parse_constant=lambda c: pytest.fail(c))
    for name, rec in summary.items():
        if rec["value"] is None:
            assert rec.get("reason"), name


def test_missing_data_skipped_with_reason(quick_study, tmp_path):
    config, root = quick_study
    (tmp_path / config.name).mkdir()
    shutil.copy(root / config.name / "gstar.nc", tmp_path / config.name / "gstar.nc")
    cfg = dataclasses.replace(config, analyses=AnalysesSettings(run=("dos", "nonaffinity", "beta_crossover")),
                              beta_sweep=None)
    path = rp.write_report(cfg, tmp_path, benchmarks_dir=tmp_path / "none", n_bootstrap=0)
    summary = json.loads((path.parent / "summary.json").read_text())
    assert summary["Delta_prime"]["value"] is None and "modes.nc" in summary["Delta_prime"]["reason"]
    assert "beta_sweep" in summary["eta0_beta_exponent"]["reason"]
    assert "not in [analyses] run" in summary["mu"]["reason"]
    text = path.read_text()
    assert "skipped" in text and "missing modes.nc" in text and "no response.json" in text


def test_failed_fit_is_reported_not_hidden(quick_study, tmp_path, monkeypatch):
    config, root = quick_study
    (tmp_path / config.name).mkdir()
    for n in ("gstar", "modes", "dos", "modes_prestress"):   # modes_prestress: Fig. 6 of the [nonaffinity] table
        shutil.copy(root / config.name / f"{n}.nc", tmp_path / config.name / f"{n}.nc")

    def no_collapse(*args, **kwargs):
        raise CollapseError("G* does not collapse: best Houdayer-Hartmann quality S = 99 > 10")

    def broken(*args, **kwargs):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(an, "collapse_exponents", no_collapse)
    monkeypatch.setattr(an, "nonaffinity_collapse", broken)
    cfg = dataclasses.replace(config, analyses=AnalysesSettings(run=("collapse", "nonaffinity")))
    path = rp.write_report(cfg, tmp_path, benchmarks_dir=tmp_path, n_bootstrap=0)
    summary = json.loads((path.parent / "summary.json").read_text())
    assert summary["mu"]["value"] is None and "S = 99" in summary["mu"]["reason"]
    assert "unexpected ZeroDivisionError" in summary["nonaffinity_slope"]["reason"]
    text = path.read_text()
    assert "failed: CollapseError: G* does not collapse" in text
    # Fig. 4b is still drawn, with the paper's exponents, and says so
    assert (path.parent / "figures" / "fig4b_collapse.png").exists()
    assert "rescaled with the paper's" in text
    # the quasistatic fits of the same analysis group still ran
    assert summary["mu_quasistatic"]["value"] is not None


# z by hand: 0.01 / (0.05 sqrt 2), 0.1 / (0.05 sqrt 2), 0.35 / (0.05 sqrt 2), 0.01 / 0.02, 0.1 / 0.02
@pytest.mark.parametrize("value, error, paper, paper_error, verdict, z_expected", [
    (1.06, 0.05, 1.05, 0.05, "yes", 0.1414213562),
    (1.15, 0.05, 1.05, 0.05, "within 2 sigma", 1.414213562),
    (1.40, 0.05, 1.05, 0.05, "no", 4.949747468),
    (0.51, 0.02, 0.5, None, "yes", 0.5),
    (0.60, 0.02, 0.5, None, "no", 5.0),
    (0.60, float("nan"), 0.5, None, "no error bar", None),
    (float("nan"), 0.1, 0.5, None, "not computed", None),
])
def test_agreement(value, error, paper, paper_error, verdict, z_expected):
    got, z = rp.agreement(value, error, paper, paper_error)
    assert got == verdict
    if z_expected is not None:
        assert z == pytest.approx(z_expected, rel=1e-9)


def test_every_number_and_figure_is_in_the_table_of_analyses(quick_report):
    from pipeline.analyses import ANALYSES, summary_fields
    from pipeline.report_figures import BENCHMARK_FIGURES

    path, summary = quick_report
    assert set(summary) == set(summary_fields())
    drawn = json.loads((path.parent / "report_inputs.json").read_text())["figures"]
    listed = {f for spec in ANALYSES.values() for f in spec.figures} | set(BENCHMARK_FIGURES)
    assert drawn and set(drawn) <= listed


def test_a_second_report_of_the_same_data_is_not_refused(quick_study, tmp_path, monkeypatch):
    """The "never less" check before the analyses counts the sample packings: the contact rules are not lost.

    It used to see no samples, take the contacts analysis for skipped, and refuse to replace a report whose
    ``contact_threshold_sensitivity`` had a value (every report of the paper study made again without --force).
    """
    config, root = quick_study
    shutil.copytree(root / config.name, tmp_path / config.name)
    for name in ("report.md", "report_inputs.json"):
        (tmp_path / config.name / name).unlink(missing_ok=True)
    (tmp_path / config.name / "summary.json").write_text(json.dumps(
        {"contact_threshold_sensitivity": {"value": 0.0, "error": None}, "mu": {"value": 1.0, "error": 0.1}}))

    class Reached(Exception):
        pass

    def reached(*args, samples=None, **kwargs):
        assert samples, "the sample packings reach the analyses"
        raise Reached

    monkeypatch.setattr(rp, "run_analyses", reached)
    cfg = dataclasses.replace(config, analyses=AnalysesSettings(run=("collapse",)))
    with pytest.raises(Reached):   # past the check: nothing would be lost
        rp.write_report(cfg, tmp_path, benchmarks_dir=tmp_path / "none", n_bootstrap=0)
    (tmp_path / config.name / "gstar.nc").unlink()
    with pytest.raises(InputError, match="contact_threshold_sensitivity"):   # without gstar.nc it would be
        rp.write_report(cfg, tmp_path, benchmarks_dir=tmp_path / "none", n_bootstrap=0)


def _text_outcomes(gstar, packings):
    """The outcomes the wording of the table, the scaling and the contacts sections reads (the rest not run)."""
    from pipeline.analyses import run_order

    out = {s.name: rp.AnalysisOutcome(s.name, "not run", reason="not in this test") for s in run_order()}
    out["collapse"] = rp.AnalysisOutcome("collapse", "ok", an.collapse_exponents(gstar, n_bootstrap=4, seed=1))
    out["collapse_sqrtp"] = rp.AnalysisOutcome("collapse_sqrtp", "ok", an.collapse_exponents(
        gstar, n_bootstrap=4, seed=1, distance="sqrt_p"))
    out["delta_z"] = rp.AnalysisOutcome("delta_z", "ok", an.delta_z_scaling(gstar, n_bootstrap=8))
    out["contacts"] = rp.AnalysisOutcome("contacts", "ok", an.contact_threshold_sensitivity(packings))
    return out


def test_texts_name_p_over_k_eff_for_another_contact_law_and_stay_harmonic_otherwise():
    """Issue 26: a Hertzian study's analyses use (p/k_eff)^(1/2) and tau_eff; its report must say so."""
    import numpy as np

    from pipeline import report_text as tx
    from pipeline.jamming import make_packing
    from tests.synthetic import make_gstar

    texts = {}
    for alpha, k_eff in ((2.0, None), (2.5, lambda dz: 0.1 + dz)):
        g = make_gstar(np.random.default_rng(4), noise=0.03, k_eff=k_eff)
        pk = {p: [make_packing(32, p, seed=3, contact_exponent=alpha)] for p in (1e-2, 1e-3)}
        o = _text_outcomes(g, pk)
        summ = rp.summary_dict(o)
        labels = [row[0] for row in tx.table_rows(o, summ, alpha)]
        scaling = tx.scaling_section(o, summ, alpha)
        texts[alpha] = ("\n".join(labels), "\n".join(scaling), "\n".join(tx.contacts_section(o)),
                        "\n".join(tx.details(v, alpha) for v in o.values()))
        if k_eff is not None:   # the p/<k_eff> column holds the pressures the fit used
            fitted = o["delta_z"].result.table["p_over_k_eff"].values
            rows = [line.split(" | ") for line in scaling[2].splitlines()[2:]]
            np.testing.assert_allclose([float(r[1]) for r in rows], fitted, rtol=5e-3)
    harmonic, hertz = texts[2.0], texts[2.5]
    assert "mu of the G* collapse in (p/k)^(1/2)" in harmonic[0] and "k_eff" not in harmonic[0]
    assert not any("k_eff" in t or "tau_eff" in t for t in harmonic)
    assert "omega tau0 < 0.3" in harmonic[3] and "~ p^" in harmonic[3]
    for name in ("mu of the G* collapse", "lambda of the G* collapse", "lambda' of the D(s) collapse"):
        assert f"{name} in (p/k_eff)^(1/2)" in hertz[0]
    assert "Delta z ~ (p/k_eff)^x" in hertz[0] and "(p/k)" not in hertz[0]
    assert "Delta z ~ (p/k_eff)^x with" in hertz[1] and "direct collapse in (p/k_eff)^(1/2)" in hertz[1]
    assert "d ln (p/k_eff)" in hertz[1]
    assert "omega tau_eff < 0.3" in hertz[3] and "~ (p/k_eff)^" in hertz[3]
    assert "same numbers in other units" in harmonic[2] and "delta^1.5" in hertz[2]


def test_contacts_section_of_spheres_says_their_rattler_rule_and_z_c():
    from pipeline import report_text as tx
    from pipeline.jamming import make_packing

    for dim, z_c, rattler in ((2, 4, 3), (3, 6, 4)):
        r = an.contact_threshold_sensitivity({1e-2: [make_packing(64, 1e-2, seed=1, dim=dim)]})
        text = "\n".join(tx.contacts_section({"contacts": rp.AnalysisOutcome("contacts", "ok", r)}))
        assert f"Delta z = z - {z_c} of one packing" in text and f"rattlers (< {rattler} contacts)" in text
