"""The headline numbers of a study's analyses, as ``summary.json`` holds them.

:func:`summary` gathers the :class:`~pipeline.analysis.stats.Estimate` numbers
of the analysis results (:mod:`pipeline.analysis.gstar`,
:mod:`pipeline.analysis.spectrum`, :mod:`pipeline.analysis.crossover`) into
``{name: {"value": v, "error": e}}``; :mod:`pipeline.report` adds G_r and
the reasons of the numbers that were not computed.
"""

from __future__ import annotations

from pipeline.analysis.stats import NAN_ESTIMATE, Estimate

__all__ = ["summary"]


def summary(*, collapse=None, quasistatic=None, dos=None, nonaffinity=None, crossover=None, viscosity=None,
            beta_zero=None) -> dict:
    """``{name: {"value": v, "error": e}}`` of the headline numbers (for ``summary.json``).

    Always has ``mu``, ``lambda``, ``Delta``, ``Delta_prime``, ``lambda_prime``,
    ``eta0_beta_exponent``, ``eta_inf_beta_exponent`` (NaN when the analysis
    was not given), plus the other numbers of the results passed.

    Examples
    --------
    >>> sorted(summary())[:3]
    ['Delta', 'Delta_prime', 'eta0_beta_exponent']
    """
    out = {k: NAN_ESTIMATE for k in ("mu", "lambda", "Delta", "Delta_prime", "lambda_prime",
                                     "eta0_beta_exponent", "eta_inf_beta_exponent")}
    if collapse is not None:
        out.update(mu=collapse.mu, Delta=collapse.Delta, collapse_quality=Estimate(collapse.quality, float("nan")))
        out["lambda"] = collapse.lambda_
    if quasistatic is not None:
        out.update(mu_quasistatic=quasistatic.mu, lambda_minus_mu_quasistatic=quasistatic.lambda_minus_mu,
                   lambda_quasistatic=quasistatic.lambda_)
    if dos is not None:
        out.update(Delta_prime=dos.Delta_prime, lambda_prime=dos.lambda_prime,
                   dos_collapse_quality=Estimate(dos.quality, float("nan")))
    if nonaffinity is not None:
        out.update(nonaffinity_constant=nonaffinity.constant, nonaffinity_slope=nonaffinity.slope)
    if crossover is not None:
        out.update(eta0_beta_exponent=crossover.eta0_exponent, eta_inf_beta_exponent=crossover.eta_inf_exponent,
                   eta0_weak_beta_exponent=crossover.eta0_weak_exponent,
                   eta_inf_weak_beta_exponent=crossover.eta_inf_weak_exponent,
                   beta_dos_collapse_quality=Estimate(crossover.collapse_quality, float("nan")))
    if viscosity is not None:
        out["eta_s_spearman"] = viscosity.spearman_pooled
    if beta_zero is not None:
        out["beta0_max_relative_deviation"] = Estimate(beta_zero.max_relative_deviation, float("nan"))
    return {k: v.as_dict() for k, v in out.items()}

