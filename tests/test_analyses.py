"""The table of analyses (issue 21 item 3): complete entries, and reports that read nothing else.

A toy analysis registered in a copy of the table runs, is skipped for a
missing input and reaches ``summary.json`` through the study report's
functions: if the report kept a list of its own (of analyses, switches,
inputs or summary names), the toy analysis would miss from it.
"""

from __future__ import annotations

import dataclasses
import inspect

import pytest

import pipeline.analyses as table
from pipeline import analysis as an
from pipeline import names
from pipeline import report as rp
from pipeline.analysis import finite_size as fs
from pipeline.analysis.headline import REQUIRED
from pipeline.config import AnalysesSettings, default_config_path, load_config


def test_every_entry_is_complete():
    specs = list(table.ANALYSES.values())
    assert all(name == spec.name for name, spec in table.ANALYSES.items())
    assert {spec.switch for spec in specs} == set(names.ANALYSES)
    assert tuple(dict.fromkeys(spec.switch for spec in table.run_order())) == names.ANALYSES
    keywords = set(inspect.signature(an.summary).parameters)
    for spec in specs:
        assert set(spec.needs) <= set(table.INPUTS), spec.name
        assert callable(spec.run) and spec.summary, spec.name
        assert (spec.headline in keywords) if spec.headline else callable(spec.numbers), spec.name
        assert all(f.endswith(".png") for f in spec.figures), spec.name
    every = [key for spec in specs for key in spec.summary]
    assert len(every) == len(set(every)), "a summary name belongs to one analysis"
    assert set(REQUIRED) <= set(every) and set(table.PAPER) <= set(every)
    assert {k for spec in specs for k in spec.paper} == set(table.PAPER)
    # the finite-size report runs the per-size entries, and they give every quantity it extrapolates
    assert {spec.name for spec in specs if spec.per_size} == set(fs.SIZE_ANALYSES)
    assert set(fs.QUANTITIES) <= {k for spec in specs if spec.per_size for k in spec.summary}


@pytest.fixture
def quick_config():
    return dataclasses.replace(load_config(default_config_path()), analyses=AnalysesSettings(run=("dos",)))


def test_a_toy_analysis_runs_from_its_entry_alone(quick_config, monkeypatch):
    seen = []

    def toy(inputs):
        seen.append((inputs.n_bootstrap, inputs.seed))
        return 0.25

    entries = {
        "toy": table.AnalysisSpec("toy", "dos", (), toy, None, ("toy_number",),
                                  numbers=lambda r: {"toy_number": an.Estimate(r, 0.01)}),
        "toy_modes": table.AnalysisSpec("toy_modes", "dos", ("modes",), toy, None, ("toy_modes_number",),
                                        numbers=lambda r: {"toy_modes_number": an.Estimate(r, 0.01)}),
        "toy_off": table.AnalysisSpec("toy_off", "relaxation", (), toy, None, ("toy_off_number",),
                                      numbers=lambda r: {"toy_off_number": an.Estimate(r, 0.01)}),
    }
    monkeypatch.setattr(table, "ANALYSES", {**table.ANALYSES, **entries})
    outcomes = rp.run_analyses(quick_config, None, None, n_bootstrap=3, seed=7)
    assert seen == [(3, 7)]
    assert outcomes["toy"].status == "ok" and outcomes["toy"].result == 0.25
    assert outcomes["toy_modes"].status == "skipped" and outcomes["toy_modes"].reason == "missing modes.nc"
    assert outcomes["toy_off"].status == "not run"
    summary = rp.summary_dict(outcomes)
    assert summary["toy_number"] == {"value": 0.25, "error": 0.01}
    assert summary["toy_modes_number"]["reason"] == "toy_modes skipped: missing modes.nc"
    assert summary["toy_off_number"]["reason"] == "toy_off not run: 'relaxation' not in [analyses] run"
    # the study's own analyses of the switch were tried too, and are skipped without data
    assert outcomes["dos"].status == "skipped" and "modes.nc or dos.nc" in outcomes["dos"].reason
