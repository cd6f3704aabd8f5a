"""Analyses of a study's datasets: the paper's exponents, with error bars.

Every analysis takes the merged datasets of :mod:`pipeline.datasets`
(``gstar.nc``, ``modes.nc``, ``dos.nc``; read that module's docstring for the
schema) and returns a small frozen dataclass holding
:class:`~pipeline.analysis.stats.Estimate` numbers (value and error) and
xarray objects for the figures. Nothing here plots (:mod:`pipeline.figures`
does). The modules follow the paper:

* :mod:`~pipeline.analysis.gstar`: the critical collapse of G*(omega)
  (sec. III B), eqs. G0 and eta0, the beta = 0 law (eq. beta0);
* :mod:`~pipeline.analysis.spectrum`: D(s) (sec. IV B, eq. dos), the
  non-affinity of the modes (eqs. Gamma, nonaff), the mode viscosities;
* :mod:`~pipeline.analysis.mode_viscosity`: eta_n ~ s_n^kappa and what it does to G'';
* :mod:`~pipeline.analysis.contacts`: Delta z under other contact rules, the weakest contacts;
* :mod:`~pipeline.analysis.crossover`: strong against weak damping (sec. V);
* :mod:`~pipeline.analysis.relaxation`: G_r(t) from the modes (eq. J, sec. IV D);
* :mod:`~pipeline.analysis.headline`: the numbers of ``summary.json``;
* :mod:`~pipeline.analysis.variants`: the analysis variants behind the systematic errors;
* :mod:`~pipeline.analysis.finite_size`: several sizes N: the exponents per size, the collapse
  N Delta z against p N^2 (Goodrich, Liu and Nagel 2012), the extrapolation N -> infinity;
* :mod:`~pipeline.analysis.critical`: the critical regime (issue 24): local exponents x(p) per size,
  Delta z = A p^(1/2) (1 + B p^w) against a free power law, sliding-window exponents, the answers;

built on :mod:`~pipeline.analysis.collapse` (the Houdayer-Hartmann collapse
measure, its minimiser and bootstrap), :mod:`~pipeline.analysis.stats`
(estimates, ensembles, bootstrap, power-law fits, local slopes, Spearman) and
:mod:`~pipeline.analysis.selection` (a beta slice, required variables, Delta z).
This package re-exports the analyses and their result types, so
``from pipeline import analysis as an; an.collapse_exponents(gstar)`` works.
Which of them the reports run, on what, and what each gives ``summary.json``
is the table :data:`pipeline.analyses.ANALYSES`. Nothing here solves the
linear response: the beta -> infinity limit of eta_inf that the crossover
uses is :func:`pipeline.response.no_sliding_viscosity`.

Conventions
-----------
* Units: k = tau0 = 1; ``omega`` and eigenrates ``s`` in 1/tau0, moduli in k,
  viscosities in k tau0; the ``pressure`` coordinate is p/k.
* Ensemble averages are over the packings of one pressure; packings whose
  entries are all NaN (failed tasks, padding) are ignored.
* Error bars of fitted exponents come from a bootstrap over packings:
  packings are resampled with replacement *within each pressure* with an
  explicit :class:`numpy.random.Generator` (``seed``), the ensemble averages
  recomputed and the fit redone; the error is the standard deviation of the
  replicates. Power-law fits of ensemble means use weighted least squares
  (errors: standard error of the mean) with the covariance scaled by the
  reduced chi-square when it exceeds one.
* Systematic errors: :mod:`~pipeline.analysis.variants` refits every
  exponent over a declared list of analysis variants (fit windows, the
  definition of Delta z, pressure subsets) and adds the largest deviation
  from the main value in quadrature (``Estimate.error_statistical``,
  ``Estimate.error_systematic``).
* Failure style: every fit raises. Too few points or missing data raise
  :class:`~pipeline.errors.AnalysisError`; a best collapse whose
  Houdayer-Hartmann quality S exceeds ``max_quality`` raises
  :class:`~pipeline.errors.CollapseError` (both are
  :class:`~pipeline.errors.JamrheoError`). Collapse measure: see
  :mod:`pipeline.analysis.collapse` (Houdayer & Hartmann, PRB 70, 014418 (2004)).
* Logging: every module logs to ``pipeline.analysis.<module>``, so a handler
  on ``pipeline.analysis`` sees them all (the report collects their warnings).
"""

from pipeline.analysis.contacts import (
    ContactThresholds,
    contact_threshold_sensitivity,
    sample_packings,
    weak_contact_distribution,
)
from pipeline.analysis.crossover import BetaCrossover, beta_crossover
from pipeline.analysis.finite_size import (
    Extrapolation,
    FiniteSizeCollapse,
    PlainAnswer,
    SizeExponents,
    extrapolate,
    finite_size_collapse,
    plain_answer,
    size_exponents,
)
from pipeline.analysis.gstar import (
    BetaZeroCheck,
    CollapseResult,
    DeltaZScaling,
    LossModulusSlope,
    QuasistaticScaling,
    beta_zero_check,
    collapse_exponents,
    critical_loss_slope,
    delta_z_scaling,
    paired_difference,
    quasistatic_scaling,
    rescale_gstar,
)
from pipeline.analysis.headline import REQUIRED, SPLIT_ERRORS, summary
from pipeline.analysis.mode_viscosity import (
    MedianViscosityLossSlope,
    ViscosityRateExponent,
    median_viscosity_loss_slope,
    viscosity_rate_exponent,
)
from pipeline.analysis.relaxation import (
    PronySeries,
    RelaxationResult,
    cell_volume_from_gstar,
    complex_modulus_from_modes,
    prony_series,
    relaxation_analysis,
    relaxation_modulus,
)
from pipeline.analysis.selection import DISTANCES, PRESSURE_SUBSETS, has_beta, select_beta
from pipeline.analysis.spectrum import (
    DosCollapse,
    DosSource,
    ModeViscosityStatistics,
    NonaffinityCollapse,
    dos_collapse,
    dos_source,
    mode_viscosity_statistics,
    nonaffinity_collapse,
)
from pipeline.analysis.stats import (
    Estimate,
    PowerLawFit,
    combine_errors,
    fit_power_law,
    local_log_slope,
    slope_window,
)
from pipeline.analysis.variants import VariantTable, fit_with_systematics, variant_grid

__all__ = [
    "Estimate", "PowerLawFit", "combine_errors", "fit_power_law", "local_log_slope", "slope_window", "select_beta",
    "has_beta", "DISTANCES", "PRESSURE_SUBSETS", "VariantTable", "variant_grid", "fit_with_systematics",
    "CollapseResult", "collapse_exponents", "rescale_gstar", "QuasistaticScaling", "quasistatic_scaling",
    "DeltaZScaling", "delta_z_scaling", "LossModulusSlope", "critical_loss_slope",
    "BetaZeroCheck", "beta_zero_check",
    "DosCollapse", "dos_collapse", "DosSource", "dos_source", "NonaffinityCollapse", "nonaffinity_collapse",
    "ModeViscosityStatistics", "mode_viscosity_statistics",
    "BetaCrossover", "beta_crossover",
    "PronySeries", "prony_series", "complex_modulus_from_modes", "relaxation_modulus", "cell_volume_from_gstar",
    "RelaxationResult", "relaxation_analysis",
    "summary", "REQUIRED", "SPLIT_ERRORS",
    "SizeExponents", "size_exponents", "FiniteSizeCollapse", "finite_size_collapse", "Extrapolation", "extrapolate",
    "PlainAnswer", "plain_answer", "paired_difference", "ViscosityRateExponent", "viscosity_rate_exponent",
    "MedianViscosityLossSlope", "median_viscosity_loss_slope", "ContactThresholds", "contact_threshold_sensitivity",
    "sample_packings", "weak_contact_distribution",
]
