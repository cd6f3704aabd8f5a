"""The headline numbers of a study's analyses, as ``summary.json`` holds them.

:func:`summary` gathers the :class:`~pipeline.analysis.stats.Estimate` numbers
of the analysis results (:mod:`pipeline.analysis.gstar`,
:mod:`pipeline.analysis.spectrum`, :mod:`pipeline.analysis.crossover`,
:mod:`pipeline.analysis.relaxation`) into ``{name: {"value": v, "error": e}}``;
the collapse exponents (:data:`SPLIT_ERRORS`) also carry ``error_statistical``
(bootstrap over packings) and ``error_systematic`` (spread over the analysis
variants, :mod:`pipeline.analysis.variants`). :mod:`pipeline.report` adds the
reasons of the numbers that were not computed.
"""

from __future__ import annotations

from pipeline.analysis.stats import NAN_ESTIMATE, Estimate

__all__ = ["REQUIRED", "SPLIT_ERRORS", "summary"]

#: Names ``summary.json`` always holds (null values when not computed): the contract other tools read.
REQUIRED = ("mu", "lambda", "Delta", "Delta_prime", "lambda_prime", "eta0_beta_exponent", "eta_inf_beta_exponent",
            "relaxation_exponent", "nonaffinity_slope", "nonaffinity_constant", "eta_n_spearman",
            "delta_z_pressure_exponent", "mu_sqrtp", "lambda_sqrtp", "lambda_prime_sqrtp")

#: Names whose entries always split the error into its statistical and systematic parts.
SPLIT_ERRORS = ("mu", "lambda", "Delta", "Delta_prime", "lambda_prime", "mu_sqrtp", "lambda_sqrtp",
                "lambda_prime_sqrtp", "mu_storage", "lambda_storage", "mu_loss", "lambda_loss", "eta_n_s_exponent")

_NAN = float("nan")


def _number(x):
    return Estimate(float(x), _NAN)


def summary(*, collapse=None, collapse_sqrtp=None, quasistatic=None, quasistatic_sqrtp=None, delta_z=None,
            dos=None, dos_sqrtp=None, nonaffinity=None, crossover=None, viscosity=None, beta_zero=None,
            relaxation=None, loss_slope=None, storage=None, loss=None, storage_minus_loss=None, rate=None,
            median_eta=None, contacts=None) -> dict:
    """``{name: {"value": v, "error": e, ...}}`` of the headline numbers (for ``summary.json``).

    Always has the names of :data:`REQUIRED` (NaN when the analysis was not
    given), the entries of :data:`SPLIT_ERRORS` with ``error_statistical``
    and ``error_systematic``, plus the other numbers of the results passed.

    Examples
    --------
    >>> out = summary()
    >>> sorted(out)[:3], sorted(out["mu"])
    (['Delta', 'Delta_prime', 'delta_z_pressure_exponent'], ['error', 'error_statistical', 'error_systematic', 'value'])
    """
    out = {k: NAN_ESTIMATE for k in REQUIRED}
    if collapse is not None:
        out.update(mu=collapse.mu, Delta=collapse.Delta, collapse_quality=_number(collapse.quality))
        out["lambda"] = collapse.lambda_
    if collapse_sqrtp is not None:
        out.update(mu_sqrtp=collapse_sqrtp.mu, lambda_sqrtp=collapse_sqrtp.lambda_,
                   Delta_sqrtp=collapse_sqrtp.Delta, collapse_sqrtp_quality=_number(collapse_sqrtp.quality))
    if quasistatic is not None:
        out.update(mu_quasistatic=quasistatic.mu, lambda_minus_mu_quasistatic=quasistatic.lambda_minus_mu,
                   lambda_quasistatic=quasistatic.lambda_)
    if quasistatic_sqrtp is not None:
        out.update(mu_quasistatic_sqrtp=quasistatic_sqrtp.mu,
                   lambda_minus_mu_quasistatic_sqrtp=quasistatic_sqrtp.lambda_minus_mu)
    if delta_z is not None:
        out["delta_z_pressure_exponent"] = delta_z.exponent
    if dos is not None:
        out.update(Delta_prime=dos.Delta_prime, lambda_prime=dos.lambda_prime,
                   dos_collapse_quality=_number(dos.quality))
    if dos_sqrtp is not None:
        out.update(lambda_prime_sqrtp=dos_sqrtp.lambda_prime, Delta_prime_sqrtp=dos_sqrtp.Delta_prime)
    if nonaffinity is not None:
        out.update(nonaffinity_constant=nonaffinity.constant, nonaffinity_slope=nonaffinity.slope,
                   nonaffinity_quality=_number(nonaffinity.collapse_quality),
                   nonaffinity_dex_spread=_number(nonaffinity.dex_spread))
    if crossover is not None:
        out.update(eta0_beta_exponent=crossover.eta0_exponent, eta_inf_beta_exponent=crossover.eta_inf_exponent,
                   eta0_weak_beta_exponent=crossover.eta0_weak_exponent,
                   eta_inf_weak_beta_exponent=crossover.eta_inf_weak_exponent,
                   beta_dos_collapse_quality=_number(crossover.collapse_quality),
                   eta_inf_no_sliding=crossover.eta_inf_limit,
                   eta_inf_saturation=_number(crossover.saturation))
    if viscosity is not None:
        out["eta_n_spearman"] = viscosity.spearman_pooled
    if beta_zero is not None:
        out["beta0_max_relative_deviation"] = _number(beta_zero.max_relative_deviation)
    if relaxation is not None:
        out.update(relaxation_exponent=relaxation.critical_exponent, Gr_exponent=relaxation.exponent,
                   Gr_power_law_decades=_number(relaxation.slope_band_window[2]))
    if loss_slope is not None:
        out["loss_modulus_exponent"] = loss_slope.exponent
    # issue 23: G' and G'' collapsed separately, eta_n ~ s_n^kappa, the contact rule
    if storage is not None:
        out.update(mu_storage=storage.mu, lambda_storage=storage.lambda_,
                   storage_collapse_quality=_number(storage.quality))
    if loss is not None:
        out.update(mu_loss=loss.mu, lambda_loss=loss.lambda_, loss_collapse_quality=_number(loss.quality))
    if storage_minus_loss is not None:
        out["lambda_storage_minus_loss"] = storage_minus_loss
    if rate is not None:
        out["eta_n_s_exponent"] = rate.kappa
    if median_eta is not None:
        out.update(loss_slope_from_modes=median_eta.slope, loss_slope_median_eta=median_eta.slope_median_eta,
                   loss_slope_eta_n_shift=median_eta.difference)
    result = {}
    for k, v in out.items():
        d = v.as_dict()
        if k in SPLIT_ERRORS:
            d.setdefault("error_statistical", _NAN)
            d.setdefault("error_systematic", _NAN)
        result[k] = d
    if contacts is not None:
        result["contact_threshold_sensitivity"] = contacts.as_summary()
    return result

