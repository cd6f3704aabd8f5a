"""The headline numbers of summary.json (pipeline.analysis.headline)."""

import math

import numpy as np

from pipeline.analysis.gstar import collapse_exponents, quasistatic_scaling
from pipeline.analysis.headline import summary
from tests.synthetic import make_gstar


def test_summary_has_required_names():
    gstar = make_gstar(np.random.default_rng(19))
    out = summary(collapse=collapse_exponents(gstar, n_bootstrap=2, regrid=False),
                     quasistatic=quasistatic_scaling(gstar))
    need = {"mu", "lambda", "Delta", "Delta_prime", "lambda_prime", "eta0_beta_exponent", "eta_inf_beta_exponent"}
    assert need <= set(out)
    assert all(set(v) == {"value", "error"} for v in out.values())
    assert math.isfinite(out["mu"]["value"]) and math.isnan(out["Delta_prime"]["value"])
