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
    need = {"mu", "lambda", "Delta", "Delta_prime", "lambda_prime", "eta0_beta_exponent", "eta_inf_beta_exponent",
            "relaxation_exponent", "nonaffinity_slope", "nonaffinity_constant", "eta_n_spearman",
            "delta_z_pressure_exponent", "mu_sqrtp", "lambda_sqrtp", "lambda_prime_sqrtp"}
    assert need <= set(out)
    split = {"mu", "lambda", "Delta", "Delta_prime", "lambda_prime", "mu_sqrtp", "lambda_sqrtp", "lambda_prime_sqrtp"}
    for name, v in out.items():   # the collapse exponents split their error, the others have value and error
        assert set(v) == ({"value", "error", "error_statistical", "error_systematic"} if name in split
                          else {"value", "error"}), name
    assert math.isfinite(out["mu"]["value"]) and math.isnan(out["Delta_prime"]["value"])
