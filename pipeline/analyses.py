"""The table of the analyses the reports run: one :class:`pipeline.analyses.AnalysisSpec` per analysis.

Each entry of :data:`ANALYSES` says everything the reports need to know about
an analysis: its name, the ``[analyses] run`` switch that turns it on
(:data:`pipeline.names.ANALYSES`), the inputs it needs (:data:`INPUTS`), the
function that runs it on those inputs, the keyword of
:func:`pipeline.analysis.headline.summary` its result goes to, the names it
gives ``summary.json``, which of them the paper states (:data:`PAPER`), the
figures it is shown in, and whether the finite-size report runs it at every
size (:data:`pipeline.analysis.finite_size.SIZE_ANALYSES`). The study report
(:mod:`pipeline.report`) and the finite-size report
(:mod:`pipeline.finite_size_report`) read the table; adding an analysis is
adding its function and one entry here (and its text, if the report
discusses it beyond the tables).

The table's order is that of ``summary.json``'s names; the analyses run
grouped by their switch, in the order of :data:`pipeline.names.ANALYSES`
(:func:`run_order`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable

import numpy as np

from pipeline import analysis as an
from pipeline import names

__all__ = ["PAPER", "TOLERANCE", "RENAMED", "RATE_VARIANTS", "INPUTS", "AnalysisSpec", "AnalysisInputs", "ANALYSES",
           "analysis_inputs", "analysis_options", "run_order", "summary_fields", "headline_numbers",
           "COMPONENTS_DIFFER_SIGMA", "components_differ", "component_spread", "select_beta_or_none"]

#: The tolerance held to a prediction the paper states without an error: the precision (+-0.05) to which
#: the paper quotes its measured exponents (mu = 1.05(5), lambda = 1.95(5), Delta' = 0.47(5)).
TOLERANCE = 0.05
_TOL = (f"no error given; tolerance {TOLERANCE:g}, the precision to which the paper quotes its measured "
        "exponents (mu = 1.05(5), lambda = 1.95(5), Delta' = 0.47(5))")

#: The paper's numbers: name -> (value, error or tolerance, how the paper states it, where the error comes from).
PAPER = {
    "mu": (1.05, 0.05, "1.05(5)", "quoted"),
    "lambda": (1.95, 0.05, "1.95(5)", "quoted"),
    "Delta": (0.54, 0.54 * math.hypot(0.05 / 1.05, 0.05 / 1.95), "0.54 (= mu/lambda)",
              "no error given; 0.029 propagated from mu = 1.05(5) and lambda = 1.95(5)"),
    "mu_quasistatic": (1.05, 0.05, "1.05(5) (eq. G0; the collapse value, 'mu ~ 1.0' in the text)", "quoted"),
    "lambda_minus_mu_quasistatic": (0.90, math.hypot(0.05, 0.05),
                                    "0.90(7) (eq. eta0; from 1.95(5) - 1.05(5), predicted 1)",
                                    "propagated from mu and lambda"),
    "Delta_prime": (0.47, 0.05, "0.47(5)", "quoted"),
    "lambda_prime": (1.9, 0.1, "1.9(1)", "quoted"),
    "mu_sqrtp": (1.05, 0.05, "1.05(5) (the paper's mu; the same exponent only if Delta z ~ p^(1/2))", "quoted"),
    "lambda_sqrtp": (1.95, 0.05, "1.95(5) (the paper's lambda, likewise)", "quoted"),
    "lambda_prime_sqrtp": (1.9, 0.1, "1.9(1) (the paper's lambda', likewise)", "quoted"),
    "delta_z_pressure_exponent": (0.5, TOLERANCE, "1/2 (Delta z ~ Delta phi^(1/2) ~ p^(1/2), assumed)", _TOL),
    "nonaffinity_slope": (1.0, TOLERANCE, "1 (eq. nonaff)", _TOL),
    "eta0_beta_exponent": (1.0, TOLERANCE, "1 (eta0 ~ beta)", _TOL),
    "eta_inf_beta_exponent": (0.5, TOLERANCE, "1/2 (eta_inf ~ beta^(1/2))", _TOL),
    "relaxation_exponent": (-0.5, TOLERANCE, "-1/2 (G_r ~ t^(-Delta), Delta = 1/2)", _TOL),
    "Gr_exponent": (-0.5, TOLERANCE, "-1/2 (G_r ~ t^(-1/2))", _TOL),
    "loss_modulus_exponent": (0.5, TOLERANCE, "1/2 (G* ~ (i omega)^Delta, Delta = 1/2)", _TOL),
    "eta_n_spearman": (0.0, 0.1, "0 (eta_n independent of s_n, 'verified numerically')",
                       "no number given; |rho| + 2 sigma < 0.1 counts as uncorrelated ([analyses] "
                       "spearman_threshold: 0.1 is Cohen's conventional boundary of a small effect)"),
}

#: Names of earlier reports' numbers that this version gives under another name (for the "never less" check).
RENAMED = {"eta_s_spearman": "eta_n_spearman"}

#: The variants of the eta_n ~ s_n^kappa fit (its systematic error): window ends and bin width.
RATE_VARIANTS = {"s_max": [0.1, 0.03], "s_min_factor": [1.0, 3.0], "bins_per_decade": [4, 8]}

#: The inputs an analysis may need (the names of ``AnalysisSpec.needs``), with what their absence says.
INPUTS = {
    "gstar": "gstar.nc",
    "modes": "modes.nc",
    "spectrum": "modes.nc or dos.nc",
    "beta1": "beta = 1 data",
    "beta0": "beta = 0 in the datasets (add 0 to the sweep's betas)",
    "sweep": "a [beta_sweep] in the config",
    "fig6": "modes.nc",   # or the pre-stressed modes of [nonaffinity] (AnalysisInputs.missing says which)
    "samples": "the sample packings (results/<study>/packings_sample/)",
}


@dataclasses.dataclass(frozen=True)
class AnalysisSpec:
    """One analysis of the reports.

    Attributes
    ----------
    name : str
    switch : str
        The ``[analyses] run`` name that turns it on (:data:`pipeline.names.ANALYSES`).
    needs : tuple of str
        Inputs of :data:`INPUTS`; a missing one skips the analysis (with the reason).
    run : callable
        ``run(inputs: AnalysisInputs)`` -> the analysis result.
    headline : str or None
        The keyword of :func:`pipeline.analysis.headline.summary` that takes the result (None: ``numbers``
        gives its summary numbers).
    summary : tuple of str
        The names it gives ``summary.json`` (null with its reason when it fails).
    figures : tuple of str
        The figure files of the study report that show it.
    per_size : bool
        The finite-size report runs it at every size.
    numbers : callable, optional
        ``numbers(result)`` -> ``{summary name: Estimate}``, for an analysis without a ``headline`` keyword.
    """

    name: str
    switch: str
    needs: tuple[str, ...]
    run: Callable
    headline: str
    summary: tuple[str, ...]
    figures: tuple[str, ...] = ()
    per_size: bool = False
    numbers: Callable | None = None

    @property
    def paper(self) -> dict:
        """The paper's numbers among its summary names (:data:`PAPER`)."""
        return {k: PAPER[k] for k in self.summary if k in PAPER}


def analysis_options(config) -> dict:
    """The analysis options of a config: its ``[analyses]`` settings as a dict, plus the ``[nonaffinity]`` ones.

    ``nonaffinity_prestress`` and ``nonaffinity_packings`` come from the
    optional ``[nonaffinity]`` table (False and None without it: the
    non-affinity analysis then uses the study's own modes).
    """
    out = dataclasses.asdict(config.analyses)
    na = config.nonaffinity
    out["nonaffinity_prestress"] = bool(na is not None and na.prestress)
    out["nonaffinity_packings"] = None if na is None else int(na.packings)
    return out


@dataclasses.dataclass
class AnalysisInputs:
    """The datasets and options the analyses of one study run on (:func:`analysis_inputs`)."""

    config: object
    gstar: object
    modes: object
    spectrum: object
    fig6: object
    samples: dict | None
    no_sliding: object
    options: dict
    available: dict
    fig6_need: str
    n_bootstrap: int
    seed: int

    @property
    def boot(self) -> dict:
        """The bootstrap keywords of the analyses."""
        return {"n_bootstrap": self.n_bootstrap, "seed": self.seed}

    def missing(self, spec: AnalysisSpec) -> list[str]:
        """What ``spec`` needs that is not there (in the words of :data:`INPUTS`)."""
        return [self.fig6_need if key == "fig6" else INPUTS[key] for key in spec.needs if not self.available[key]]


def analysis_inputs(config, gstar, modes, dos, prestress, no_sliding, n_bootstrap, seed, samples=None):
    """The :class:`AnalysisInputs` of a study's datasets (None where missing)."""
    opt = analysis_options(config)
    spectrum = modes if modes is not None else dos
    if spectrum is dos and dos is not None and gstar is not None and "n_particles" in gstar.coords:
        spectrum = dos.assign_coords(n_particles=("pressure", gstar["n_particles"].mean("packing").values))
    # Fig. 6: the pre-stressed modes when [nonaffinity] asks for them, else the study's own modes
    wants_prestress = opt["nonaffinity_prestress"] and not config.response.prestress
    fig6 = prestress if wants_prestress else modes
    fig6_need = ("modes_prestress.nc (the pre-stressed modes of [nonaffinity]; run the study to make them)"
                 if wants_prestress else "modes.nc")
    available = {"gstar": gstar is not None, "modes": modes is not None, "spectrum": spectrum is not None,
                 "beta1": an.has_beta(gstar, 1.0) or an.has_beta(modes, 1.0), "beta0": an.has_beta(gstar, 0.0),
                 "sweep": config.beta_sweep is not None, "fig6": fig6 is not None, "samples": bool(samples)}
    return AnalysisInputs(config, gstar, modes, spectrum, fig6, samples, no_sliding, opt, available, fig6_need,
                          n_bootstrap, seed)


def select_beta_or_none(gstar, beta=1.0):
    """``gstar`` at ``beta`` (its per-packing delta_z and phi), or None."""
    if gstar is None:
        return None
    return an.select_beta(gstar, beta) if an.has_beta(gstar, beta) else gstar.isel(beta=0)


# --------------------------------------------------------------------------- the analyses' calls

_COLLAPSE_FIELDS = {"mu": "mu", "lambda": "lambda_", "Delta": "Delta"}
_DOS_FIELDS = {"Delta_prime": "Delta_prime", "lambda_prime": "lambda_prime"}
_COARSE = {"variant_options": {"n_bootstrap": 0, "xatol": 1e-3}}   # variants: their spread is what counts


def _variant_axes(x: AnalysisInputs, *names_):
    o = x.options
    axes = {"omega_max": list(o["variants_omega_max"]), "s_max": list(o["variants_s_max"]),
            "distance": list(o["variants_delta_z"]), "definition": list(o["variants_delta_z"]),
            "pressures": list(o["variants_pressures"]), "sqrt_p": ["sqrt_p"]}
    return {("distance" if n == "sqrt_p" else n): axes[n] for n in names_}


def _collapse(x, *, sqrtp=False, component=None, fields=_COLLAPSE_FIELDS):
    fit = (functools.partial(an.collapse_exponents, x.gstar) if component is None else
           functools.partial(an.collapse_exponents, x.gstar, component=component))
    axes = _variant_axes(x, "omega_max", "sqrt_p" if sqrtp else "distance", "pressures")
    return an.fit_with_systematics(fit, axes, fields, **_COARSE, **x.boot)


def _quasistatic(x):
    return an.fit_with_systematics(functools.partial(an.quasistatic_scaling, x.gstar),
                                   _variant_axes(x, "distance", "pressures"),
                                   {"mu_quasistatic": "mu", "lambda_minus_mu_quasistatic": "lambda_minus_mu",
                                    "lambda_quasistatic": "lambda_"})


def _delta_z(x):
    return an.fit_with_systematics(functools.partial(an.delta_z_scaling, x.gstar),
                                   _variant_axes(x, "definition", "pressures"),
                                   {"delta_z_pressure_exponent": "exponent"}, **x.boot)


def _dos(x, *, sqrtp=False):
    axes = _variant_axes(x, "s_max", "sqrt_p" if sqrtp else "distance", "pressures")
    return an.fit_with_systematics(functools.partial(an.dos_collapse, x.spectrum), axes, _DOS_FIELDS, **_COARSE,
                                   **x.boot)


def _nonaffinity(x):
    res = an.fit_with_systematics(
        functools.partial(an.nonaffinity_collapse, x.fig6, packings=x.options["nonaffinity_packings"]),
        _variant_axes(x, "s_max", "pressures"), {"nonaffinity_slope": "slope", "nonaffinity_constant": "constant"},
        **x.boot)
    if not res.constant_resolved:  # an unresolved constant is an upper bound, not a number with an error
        res = dataclasses.replace(res, constant=an.Estimate(res.constant.value, float("nan")))
    return res


def _crossover(x):
    o = x.options
    return an.beta_crossover(x.gstar, x.spectrum, beta_min_factor=o["beta_min_factor"], beta_max=o["beta_max"],
                             no_sliding=x.no_sliding, min_points=2, **x.boot)


def _spec(name, switch, needs, run, headline, summary, figures=(), per_size=False):
    return AnalysisSpec(name, switch, tuple(needs), run, headline, tuple(summary), tuple(figures), per_size)


_G1 = ("gstar", "beta1")

#: name -> :class:`AnalysisSpec`, in the order of ``summary.json``'s names.
ANALYSES = {s.name: s for s in (
    _spec("collapse", "collapse", _G1, _collapse, "collapse", ("mu", "lambda", "Delta", "collapse_quality"),
          ("fig2c_regimes.png", "fig4a_gstar.png", "fig4b_collapse.png", "collapse_landscape.png",
           "exponents_vs_paper.png"), per_size=True),
    _spec("collapse_sqrtp", "collapse", _G1, functools.partial(_collapse, sqrtp=True), "collapse_sqrtp",
          ("mu_sqrtp", "lambda_sqrtp", "Delta_sqrtp", "collapse_sqrtp_quality"), ("exponents_vs_paper.png",),
          per_size=True),
    _spec("quasistatic", "collapse", _G1, _quasistatic, "quasistatic",
          ("mu_quasistatic", "lambda_minus_mu_quasistatic", "lambda_quasistatic"), ("exponents_vs_paper.png",)),
    _spec("delta_z", "collapse", _G1, _delta_z, "delta_z", ("delta_z_pressure_exponent",),
          ("delta_z_pressure.png", "exponents_vs_paper.png"), per_size=True),
    _spec("dos", "dos", ("spectrum", "beta1"), _dos, "dos", ("Delta_prime", "lambda_prime", "dos_collapse_quality"),
          ("fig5a_dos.png", "fig5b_dos_collapse.png", "exponents_vs_paper.png"), per_size=True),
    _spec("dos_sqrtp", "dos", ("spectrum", "beta1"), functools.partial(_dos, sqrtp=True), "dos_sqrtp",
          ("lambda_prime_sqrtp", "Delta_prime_sqrtp"), ("exponents_vs_paper.png",), per_size=True),
    _spec("nonaffinity", "nonaffinity", ("fig6", "beta1"), _nonaffinity, "nonaffinity",
          ("nonaffinity_constant", "nonaffinity_slope", "nonaffinity_quality", "nonaffinity_dex_spread"),
          ("fig6_nonaffinity.png", "exponents_vs_paper.png")),
    _spec("beta_crossover", "beta_crossover", ("gstar", "sweep"), _crossover, "crossover",
          ("eta0_beta_exponent", "eta_inf_beta_exponent", "eta0_weak_beta_exponent", "eta_inf_weak_beta_exponent",
           "beta_dos_collapse_quality", "eta_inf_no_sliding", "eta_inf_saturation"),
          ("fig7a_beta_dos.png", "fig7b_beta_gstar.png", "exponents_vs_paper.png")),
    _spec("mode_viscosity", "dos", ("modes", "beta1"),
          lambda x: an.mode_viscosity_statistics(x.modes, threshold=x.options["spearman_threshold"], **x.boot),
          "viscosity", ("eta_n_spearman",), ("mode_viscosities.png",)),
    _spec("beta_zero", "beta_crossover", ("gstar", "beta0"), lambda x: an.beta_zero_check(x.gstar), "beta_zero",
          ("beta0_max_relative_deviation",)),
    _spec("relaxation", "relaxation", ("gstar", "modes", "beta1"),
          lambda x: an.relaxation_analysis(x.modes, x.gstar, **x.boot), "relaxation",
          ("relaxation_exponent", "Gr_exponent", "Gr_power_law_decades"),
          ("relaxation_modulus.png", "relaxation_critical.png", "exponents_vs_paper.png")),
    _spec("loss_slope", "relaxation", _G1, lambda x: an.critical_loss_slope(x.gstar, **x.boot), "loss_slope",
          ("loss_modulus_exponent",), ("exponents_vs_paper.png",)),
    # issue 23: G' and G'' alone, over the joint fit's variants and bootstrap (the same resamples)
    _spec("collapse_storage", "collapse", _G1,
          functools.partial(_collapse, component="storage", fields={"mu_storage": "mu", "lambda_storage": "lambda_"}),
          "storage", ("mu_storage", "lambda_storage", "storage_collapse_quality"), ("collapse_landscape.png",),
          per_size=True),
    _spec("collapse_loss", "collapse", _G1,
          functools.partial(_collapse, component="loss", fields={"mu_loss": "mu", "lambda_loss": "lambda_"}),
          "loss", ("mu_loss", "lambda_loss", "loss_collapse_quality", "lambda_storage_minus_loss"),
          ("collapse_landscape.png",), per_size=True),
    _spec("mode_rate", "dos", ("modes", "gstar", "beta1"),
          lambda x: an.fit_with_systematics(functools.partial(an.viscosity_rate_exponent, x.modes, x.gstar),
                                            RATE_VARIANTS, {"eta_n_s_exponent": "kappa"}, **x.boot),
          "rate", ("eta_n_s_exponent",), ("mode_viscosities.png",)),
    _spec("median_eta_loss", "dos", ("modes", "gstar", "beta1"),
          lambda x: an.median_viscosity_loss_slope(x.modes, x.gstar, **x.boot), "median_eta",
          ("loss_slope_from_modes", "loss_slope_median_eta", "loss_slope_eta_n_shift")),
    _spec("contacts", "collapse", ("gstar", "samples"),
          lambda x: an.contact_threshold_sensitivity(x.samples, dataset=select_beta_or_none(x.gstar)), "contacts",
          ("contact_threshold_sensitivity",), ("contacts.png",)),
)}


def run_order() -> list[AnalysisSpec]:
    """The analyses in the order they run: grouped by switch, in the order of :data:`pipeline.names.ANALYSES`."""
    return [s for switch in names.ANALYSES for s in ANALYSES.values() if s.switch == switch]


def summary_fields() -> dict[str, str]:
    """``{summary name: analysis}`` of every number the table gives ``summary.json``, in its order."""
    return {key: spec.name for spec in ANALYSES.values() for key in spec.summary}


# --------------------------------------------------------------------------- G' against G''

#: G' and G'' lambdas farther apart than this many errors of their (paired) difference: the single
#: (mu, lambda) ansatz fails at this precision, and the joint collapse's errors include their spread.
COMPONENTS_DIFFER_SIGMA = 2.0


def components_differ(outcomes):
    """``(difference Estimate or None, bool)``: lambda_storage - lambda_loss and whether it is resolved."""
    st, lo = outcomes.get("collapse_storage"), outcomes.get("collapse_loss")
    if st is None or lo is None or st.status != "ok" or lo.status != "ok":
        return None, False
    diff = an.paired_difference(st.result, lo.result)
    return diff, bool(math.isfinite(diff.error) and abs(diff.value) > COMPONENTS_DIFFER_SIGMA * diff.error)


def component_spread(outcomes):
    """The joint collapse with mu and lambda's systematic errors widened by the G'/G'' values, when they differ.

    The storage and loss values enter as two more analysis variants
    (:func:`pipeline.analysis.stats.combine_errors`: the largest deviation from the main value).
    """
    joint = outcomes.get("collapse")
    diff, differ = components_differ(outcomes)
    if joint is None or joint.status != "ok" or not differ:
        return outcomes
    r = joint.result
    st, lo = outcomes["collapse_storage"].result, outcomes["collapse_loss"].result
    v = r.variants
    updates = {}
    for attr, col in (("mu", "mu"), ("lambda_", "lambda")):
        others = list(np.asarray(v.values[col], float)[1:]) if v is not None else []
        stat = an.Estimate(getattr(r, attr).value, getattr(r, attr).error_statistical)
        updates[attr] = an.combine_errors(stat, others + [getattr(st, attr).value, getattr(lo, attr).value])
    joint.result = dataclasses.replace(r, **updates)
    joint.notes.append(f"lambda(G') - lambda(G'') = {diff.value:.3f} ± {diff.error:.2g}: the errors of mu and lambda "
                       "include the G'/G'' spread")
    return outcomes


def headline_numbers(outcomes) -> dict:
    """:func:`pipeline.analysis.headline.summary` of the analyses that succeeded (``outcomes``: name -> outcome)."""
    ok = {k: o.result for k, o in outcomes.items() if o.status == "ok"}
    out = an.summary(**{spec.headline: ok.get(spec.name) for spec in ANALYSES.values() if spec.headline},
                     storage_minus_loss=components_differ(outcomes)[0])
    for spec in ANALYSES.values():
        if spec.numbers is not None and ok.get(spec.name) is not None:
            out.update({key: est.as_dict() for key, est in spec.numbers(ok[spec.name]).items()})
    return out
