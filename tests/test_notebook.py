"""The analysis notebook (notebooks/analysis.py, jupytext percent script) runs on the quick study."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "analysis.py"
FIGURES = ("fig2c_regimes.png", "fig4_gstar.png", "fig5_dos.png", "fig6_nonaffinity.png", "fig7_beta.png",
           "relaxation_modulus.png")


def test_notebook_redraws_figures(quick_study, tmp_path):
    config, root = quick_study
    env = dict(os.environ, JAMRHEO_STUDY=str(root / config.name), JAMRHEO_FIGURES=str(tmp_path),
               MPLBACKEND="Agg")
    run = subprocess.run([sys.executable, str(NOTEBOOK)], env=env, capture_output=True, text=True, timeout=300,
                         cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    for name in FIGURES:
        png = tmp_path / name
        assert png.exists() and png.stat().st_size > 5000, name
    # the summary is printed with finite exponents
    mu = re.search(r"^\s*mu: ([-+0-9.e]+)", run.stdout, re.M)
    assert mu and 0.5 < float(mu.group(1)) < 1.6, run.stdout
    assert "eta0 ~ beta^" in run.stdout
