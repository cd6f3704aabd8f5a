"""The reproduction report of a study: ``report.md``, ``summary.json`` and the figures.

:func:`write_report` opens ``results/<study>/{gstar,modes,dos}.nc`` (and
``modes_prestress.nc``, the pre-stressed modes of the non-affinity analysis,
when there is one), runs the analyses named in the config's ``[analyses] run``
list (:mod:`pipeline.analysis`), draws the paper's figures
(:mod:`pipeline.figures`) into ``results/<study>/figures/*.png`` and writes

* ``report.md``: a table of the paper's numbers against this run's, each
  error split into its statistical part (bootstrap over packings) and its
  systematic part (spread over the analysis variants the config declares:
  fit windows, the definition of Delta z, pressure subsets), the tolerance
  used for every prediction the paper states without an error, and why; the
  scaling variable Delta z(p) and the collapse exponents in (p/k)^(1/2); the
  beta sweep with its local slopes and the exact beta -> infinity limit of
  eta_inf; the status of every analysis (a fit that fails is reported with
  its reason, never hidden); the figures with captions, the study parameters
  and the provenance;
* ``summary.json``: ``{name: {"value": v, "error": e}}`` with at least the
  names of :data:`pipeline.analysis.headline.REQUIRED`, the collapse
  exponents also with ``error_statistical`` and ``error_systematic``; a
  number that was not computed has ``"value": null`` and a ``"reason"``.

All files are written atomically (:func:`pipeline.storage.atomic_path`).

Agreement rule of the table: with ``sigma = sqrt(e_ours^2 + e_paper^2)``,
where ``e_paper`` is the paper's quoted error or, for a prediction without
one, the stated tolerance of :data:`PAPER`, ``|ours - paper| <= sigma`` is
"yes", ``<= 2 sigma`` "within 2 sigma", otherwise "no". The rank correlation
of eta_n and s_n is judged by its size (an effect size, not a significance).

Safety and caching:

* a report never replaces a committed one with less: when a number of the
  existing ``summary.json`` would become null (a dataset it was computed
  from is missing, or its analysis now fails), :func:`write_report` raises
  :class:`~pipeline.errors.InputError` with one line saying what is missing
  and writes nothing (``force=True`` overrides);
* the report of unchanged inputs is not recomputed: a SHA-256 of the
  config, the bootstrap settings, the datasets' contents, the packing files
  used, the benchmark files and the analysis code is kept in
  ``report_inputs.json``; when it matches and the report's files exist,
  :func:`write_report` returns at once.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import math
import time
import warnings
from pathlib import Path

import numpy as np
import xarray as xr

from pipeline import analysis as an
from pipeline import figures as fg
from pipeline.config import multi_size
from pipeline.errors import InputError, JamrheoError
from pipeline.finite_size_report import write_finite_size_report
from pipeline.packing_io import read_packing
from pipeline.reporting import (
    code_files,
    dataset_digest,
    draw_figure,
    md_table,
    open_merged,
    parameter_rows,
    write_report_files,
)
from pipeline.response import no_sliding_viscosity
from pipeline.storage import provenance
from pipeline.tasks import plan_tasks, study_dir

logger = logging.getLogger(__name__)

__all__ = [
    "AnalysisOutcome", "PAPER", "TOLERANCE", "RENAMED", "agreement", "analysis_options", "inputs_hash",
    "run_analyses", "summary_dict", "write_report",
]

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

#: beta = 0 (eq. beta0) counts as exact below this max relative deviation (solver tolerance ~1e-10).
BETA0_TOLERANCE = 1e-6

_COLLAPSE_FIELDS = {"mu": "mu", "lambda": "lambda_", "Delta": "Delta"}
_DOS_FIELDS = {"Delta_prime": "Delta_prime", "lambda_prime": "lambda_prime"}

_FIELD_ANALYSIS = {
    "mu": "collapse", "lambda": "collapse", "Delta": "collapse", "collapse_quality": "collapse",
    "mu_sqrtp": "collapse_sqrtp", "lambda_sqrtp": "collapse_sqrtp", "Delta_sqrtp": "collapse_sqrtp",
    "collapse_sqrtp_quality": "collapse_sqrtp",
    "mu_quasistatic": "quasistatic", "lambda_minus_mu_quasistatic": "quasistatic",
    "lambda_quasistatic": "quasistatic",
    "delta_z_pressure_exponent": "delta_z",
    "Delta_prime": "dos", "lambda_prime": "dos", "dos_collapse_quality": "dos",
    "lambda_prime_sqrtp": "dos_sqrtp", "Delta_prime_sqrtp": "dos_sqrtp",
    "nonaffinity_constant": "nonaffinity", "nonaffinity_slope": "nonaffinity", "nonaffinity_quality": "nonaffinity",
    "nonaffinity_dex_spread": "nonaffinity",
    "eta0_beta_exponent": "beta_crossover", "eta_inf_beta_exponent": "beta_crossover",
    "eta0_weak_beta_exponent": "beta_crossover", "eta_inf_weak_beta_exponent": "beta_crossover",
    "beta_dos_collapse_quality": "beta_crossover", "eta_inf_no_sliding": "beta_crossover",
    "eta_inf_saturation": "beta_crossover",
    "eta_n_spearman": "mode_viscosity", "beta0_max_relative_deviation": "beta_zero",
    "relaxation_exponent": "relaxation", "Gr_exponent": "relaxation", "Gr_power_law_decades": "relaxation",
    "loss_modulus_exponent": "loss_slope",
    "mu_storage": "collapse_storage", "lambda_storage": "collapse_storage",
    "storage_collapse_quality": "collapse_storage",
    "mu_loss": "collapse_loss", "lambda_loss": "collapse_loss", "loss_collapse_quality": "collapse_loss",
    "lambda_storage_minus_loss": "collapse_loss",
    "eta_n_s_exponent": "mode_rate", "loss_slope_from_modes": "median_eta_loss",
    "loss_slope_median_eta": "median_eta_loss", "loss_slope_eta_n_shift": "median_eta_loss",
    "contact_threshold_sensitivity": "contacts",
}

#: Which analyses each config name runs (``[analyses] run``).
_CONFIG_ANALYSES = {
    "collapse": ("collapse", "collapse_sqrtp", "quasistatic", "delta_z", "collapse_storage", "collapse_loss",
                 "contacts"),
    "dos": ("dos", "dos_sqrtp", "mode_viscosity", "mode_rate", "median_eta_loss"),
    "nonaffinity": ("nonaffinity",),
    "beta_crossover": ("beta_crossover", "beta_zero"),
    "relaxation": ("relaxation", "loss_slope"),
}


@dataclasses.dataclass
class AnalysisOutcome:
    """What happened to one analysis: ``status`` is "ok", "failed", "skipped" or "not run"."""

    name: str
    status: str
    result: object = None
    reason: str = ""
    seconds: float = 0.0
    notes: list = dataclasses.field(default_factory=list)


class _Collect(logging.Handler):
    def __init__(self):
        super().__init__(level=logging.WARNING)
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


def _attempt(name, fn, needs=()):
    """Run ``fn()``; a missing input skips it, an AnalysisError/JamrheoError fails it (with the reason)."""
    missing = [what for what, ok in needs if not ok]
    if missing:
        return AnalysisOutcome(name, "skipped", reason="missing " + ", ".join(missing))
    handler = _Collect()
    watched = logging.getLogger("pipeline.analysis")  # and, by propagation, its modules' loggers
    watched.addHandler(handler)
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = fn()
        out = AnalysisOutcome(name, "ok", result)
    except JamrheoError as exc:  # AnalysisError, CollapseError: a reported failure
        caught = []
        out = AnalysisOutcome(name, "failed", reason=f"{type(exc).__name__}: {exc}")
        logger.warning("analysis %s failed: %s", name, out.reason)
    except Exception as exc:  # noqa: BLE001 - a bug in one analysis must not lose the whole report
        caught = []
        out = AnalysisOutcome(name, "failed", reason=f"unexpected {type(exc).__name__}: {exc}")
        logger.exception("analysis %s raised unexpectedly", name)
    finally:
        watched.removeHandler(handler)
    out.seconds = time.perf_counter() - t0
    notes = handler.messages + [f"{w.category.__name__}: {w.message}" for w in caught]
    out.notes = [n if notes.count(n) == 1 else f"{n} (x{notes.count(n)})" for n in dict.fromkeys(notes)]
    return out


# --------------------------------------------------------------------------- options and extra inputs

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


def _packing_files(config, root, pressure=None, packings=None):
    """``[(pressure, packing index, path)]`` of the study's packing task files that exist (optionally filtered)."""
    out = []
    for task in plan_tasks(config):
        if task.kind != "packing":
            continue
        p, k = task.labels["pressure"], task.labels["packing"]
        if pressure is not None and p != pressure:
            continue
        if packings is not None and k >= packings:
            continue
        path = Path(root) / task.relpath
        if not path.exists():   # a packing file of an older task key (e.g. before a new task parameter)
            path = _by_seed(Path(root) / Path(task.relpath).parent).get((int(task.params["seed"]), float(p)), path)
        if path.exists():
            out.append((p, k, path))
    return out


@functools.lru_cache(maxsize=8)
def _by_seed(directory):
    """``{(seed, target pressure): path}`` of the packing files in ``directory`` (from their attributes).

    The task key of a packing changes when a task parameter is added (issue 22 added ``protocol``), but
    the packing is the same when made from the same seed and target pressure by the same protocol; the
    report then finds the committed files of the older key.
    """
    out = {}
    for path in sorted(Path(directory).glob("*.nc")):
        with xr.open_dataset(path, engine="netcdf4") as ds:
            seed, target = ds.attrs.get("seed"), ds.attrs.get("meta_target_pressure")
        if seed is not None and target is not None:
            out[(int(seed), float(target))] = path
    return out


def _no_sliding(config, root):
    """Per packing of the beta sweep: the exact beta -> infinity limit of eta_inf (None without packing files)."""
    sweep = config.beta_sweep
    if sweep is None:
        return None
    files = _packing_files(config, root, pressure=sweep.pressure, packings=sweep.packings)
    if not files:
        return None
    return [no_sliding_viscosity(read_packing(f)).viscosity for _, _, f in files]


# --------------------------------------------------------------------------- running the analyses

#: The variants of the eta_n ~ s_n^kappa fit (its systematic error): window ends and bin width.
RATE_VARIANTS = {"s_max": [0.1, 0.03], "s_min_factor": [1.0, 3.0], "bins_per_decade": [4, 8]}


def _jobs(config, gstar, modes, dos, prestress, no_sliding, n_bootstrap, seed, samples=None):
    """``{name: (callable, needs)}`` of every analysis the report knows (needs: [(what, available)])."""
    opt = analysis_options(config)
    om, sm = list(opt["variants_omega_max"]), list(opt["variants_s_max"])
    dzd, ps = list(opt["variants_delta_z"]), list(opt["variants_pressures"])
    boot = {"n_bootstrap": n_bootstrap, "seed": seed}
    coarse = {"variant_options": {"n_bootstrap": 0, "xatol": 1e-3}}   # variants: their spread is what counts
    have_g = ("gstar.nc", gstar is not None)
    have_m = ("modes.nc", modes is not None)
    spectrum = modes if modes is not None else dos
    if spectrum is dos and dos is not None and gstar is not None and "n_particles" in gstar.coords:
        spectrum = dos.assign_coords(n_particles=("pressure", gstar["n_particles"].mean("packing").values))
    have_spectrum = ("modes.nc or dos.nc", spectrum is not None)
    beta1 = ("beta = 1 data", an.has_beta(gstar, 1.0) or an.has_beta(modes, 1.0))
    sweep = ("a [beta_sweep] in the config", config.beta_sweep is not None)
    # Fig. 6: the pre-stressed modes when [nonaffinity] asks for them, else the study's own modes
    wants_prestress = opt["nonaffinity_prestress"] and not config.response.prestress
    fig6 = prestress if wants_prestress else modes
    fig6_need = (("modes_prestress.nc (the pre-stressed modes of [nonaffinity]; run the study to make them)",
                  prestress is not None) if wants_prestress else ("modes.nc", modes is not None))

    def with_variants(fit, axes, fields, **main):
        return an.fit_with_systematics(fit, axes, fields, **main)

    def nonaffinity():
        res = with_variants(functools.partial(an.nonaffinity_collapse, fig6, packings=opt["nonaffinity_packings"]),
                            {"s_max": sm, "pressures": ps},
                            {"nonaffinity_slope": "slope", "nonaffinity_constant": "constant"}, **boot)
        if not res.constant_resolved:  # an unresolved constant is an upper bound, not a number with an error
            res = dataclasses.replace(res, constant=an.Estimate(res.constant.value, float("nan")))
        return res

    return {
        "collapse": (lambda: with_variants(functools.partial(an.collapse_exponents, gstar),
                                           {"omega_max": om, "distance": dzd, "pressures": ps}, _COLLAPSE_FIELDS,
                                           **coarse, **boot), (have_g, beta1)),
        "collapse_sqrtp": (lambda: with_variants(functools.partial(an.collapse_exponents, gstar),
                                                 {"omega_max": om, "distance": ["sqrt_p"], "pressures": ps},
                                                 _COLLAPSE_FIELDS, **coarse, **boot), (have_g, beta1)),
        "quasistatic": (lambda: with_variants(functools.partial(an.quasistatic_scaling, gstar),
                                              {"distance": dzd, "pressures": ps},
                                              {"mu_quasistatic": "mu", "lambda_minus_mu_quasistatic": "lambda_minus_mu",
                                               "lambda_quasistatic": "lambda_"}), (have_g, beta1)),
        "delta_z": (lambda: with_variants(functools.partial(an.delta_z_scaling, gstar),
                                          {"definition": dzd, "pressures": ps},
                                          {"delta_z_pressure_exponent": "exponent"}, **boot), (have_g, beta1)),
        "dos": (lambda: with_variants(functools.partial(an.dos_collapse, spectrum),
                                      {"s_max": sm, "distance": dzd, "pressures": ps}, _DOS_FIELDS, **coarse,
                                      **boot),
                (have_spectrum, beta1)),
        "dos_sqrtp": (lambda: with_variants(functools.partial(an.dos_collapse, spectrum),
                                            {"s_max": sm, "distance": ["sqrt_p"], "pressures": ps}, _DOS_FIELDS,
                                            **coarse, **boot), (have_spectrum, beta1)),
        "mode_viscosity": (lambda: an.mode_viscosity_statistics(modes, threshold=opt["spearman_threshold"], **boot),
                           (have_m, beta1)),
        "nonaffinity": (nonaffinity, (fig6_need, beta1)),
        "beta_crossover": (lambda: an.beta_crossover(gstar, spectrum, beta_min_factor=opt["beta_min_factor"],
                                                     beta_max=opt["beta_max"], no_sliding=no_sliding, min_points=2,
                                                     **boot),
                           (have_g, sweep)),
        "beta_zero": (lambda: an.beta_zero_check(gstar),
                      (have_g, ("beta = 0 in the datasets (add 0 to the sweep's betas)", an.has_beta(gstar, 0.0)))),
        "relaxation": (lambda: an.relaxation_analysis(modes, gstar, **boot), (have_g, have_m, beta1)),
        "loss_slope": (lambda: an.critical_loss_slope(gstar, **boot), (have_g, beta1)),
        # issue 23: G' and G'' alone, over the joint fit's variants and bootstrap (the same resamples)
        "collapse_storage": (lambda: with_variants(
            functools.partial(an.collapse_exponents, gstar, component="storage"),
            {"omega_max": om, "distance": dzd, "pressures": ps}, {"mu_storage": "mu", "lambda_storage": "lambda_"},
            **coarse, **boot), (have_g, beta1)),
        "collapse_loss": (lambda: with_variants(
            functools.partial(an.collapse_exponents, gstar, component="loss"),
            {"omega_max": om, "distance": dzd, "pressures": ps}, {"mu_loss": "mu", "lambda_loss": "lambda_"},
            **coarse, **boot), (have_g, beta1)),
        "mode_rate": (lambda: with_variants(functools.partial(an.viscosity_rate_exponent, modes, gstar),
                                            RATE_VARIANTS, {"eta_n_s_exponent": "kappa"}, **boot),
                      (have_m, have_g, beta1)),
        "median_eta_loss": (lambda: an.median_viscosity_loss_slope(modes, gstar, **boot), (have_m, have_g, beta1)),
        "contacts": (lambda: an.contact_threshold_sensitivity(samples, dataset=select_beta_or_none(gstar)),
                     (have_g, ("the sample packings (results/<study>/packings_sample/)", bool(samples)))),
    }


def select_beta_or_none(gstar, beta=1.0):
    """``gstar`` at ``beta`` (its per-packing delta_z and phi), or None."""
    if gstar is None:
        return None
    return an.select_beta(gstar, beta) if an.has_beta(gstar, beta) else gstar.isel(beta=0)


def _would_skip(config, jobs):
    """``{name: reason}`` of the requested analyses that would be skipped for a missing input."""
    requested = set(config.analyses.run)
    out = {}
    for cfg_name, names in _CONFIG_ANALYSES.items():
        if cfg_name not in requested:
            continue
        for name in names:
            missing = [what for what, ok in jobs[name][1] if not ok]
            if missing:
                out[name] = "missing " + ", ".join(missing)
    return out


def run_analyses(config, gstar, modes, *, dos=None, prestress_modes=None, no_sliding=None, n_bootstrap=100,
                 seed=0, samples=None) -> dict[str, AnalysisOutcome]:
    """Run the analyses of ``config.analyses.run`` on the datasets (None when missing).

    Returns ``{name: AnalysisOutcome}`` for every analysis the report knows
    (``collapse``, ``collapse_sqrtp``, ``quasistatic``, ``delta_z``, ``dos``,
    ``dos_sqrtp``, ``mode_viscosity``, ``nonaffinity``, ``beta_crossover``,
    ``beta_zero``, ``relaxation``, ``loss_slope``); those not requested have
    status "not run". ``dos`` (``dos.nc``) stands in for ``modes`` in the
    D(s) analyses when ``modes`` is None (no bootstrap then: statistical
    errors are NaN); ``prestress_modes`` are the modes of Fig. 6;
    ``no_sliding`` the per-packing beta -> infinity limits of eta_inf;
    ``samples`` ``{pressure: [Packing]}`` for the contact rules. When G'
    and G'' alone give lambdas that differ beyond their errors, the joint
    collapse's errors include that spread (:func:`component_spread`).
    """
    requested = set(config.analyses.run)
    jobs = _jobs(config, gstar, modes, dos, prestress_modes, no_sliding, n_bootstrap, seed, samples)
    out = {}
    for cfg_name, names in _CONFIG_ANALYSES.items():
        for name in names:
            if cfg_name not in requested:
                out[name] = AnalysisOutcome(name, "not run", reason=f"'{cfg_name}' not in [analyses] run")
                continue
            fn, needs = jobs[name]
            out[name] = _attempt(name, fn, needs)
            logger.info("analysis %s: %s (%.1f s)%s", name, out[name].status, out[name].seconds,
                        f": {out[name].reason}" if out[name].reason else "")
    return component_spread(out)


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


def _finite(x):
    return x is not None and isinstance(x, (int, float, np.floating)) and math.isfinite(float(x))


def summary_dict(outcomes) -> dict:
    """``summary.json`` content: :func:`pipeline.analysis.headline.summary`; nulls with reasons."""
    ok = {k: o.result for k, o in outcomes.items() if o.status == "ok"}
    base = an.summary(collapse=ok.get("collapse"), collapse_sqrtp=ok.get("collapse_sqrtp"),
                      quasistatic=ok.get("quasistatic"), delta_z=ok.get("delta_z"), dos=ok.get("dos"),
                      dos_sqrtp=ok.get("dos_sqrtp"), nonaffinity=ok.get("nonaffinity"),
                      crossover=ok.get("beta_crossover"), viscosity=ok.get("mode_viscosity"),
                      beta_zero=ok.get("beta_zero"), relaxation=ok.get("relaxation"),
                      loss_slope=ok.get("loss_slope"), storage=ok.get("collapse_storage"),
                      loss=ok.get("collapse_loss"), storage_minus_loss=components_differ(outcomes)[0],
                      rate=ok.get("mode_rate"), median_eta=ok.get("median_eta_loss"), contacts=ok.get("contacts"))
    for name in _FIELD_ANALYSIS:  # every known number, null with a reason when not computed
        base.setdefault(name, {"value": float("nan"), "error": float("nan")})
    out = {}
    for name, entry in base.items():
        rec = {k: (v if isinstance(v, (dict, str, list, bool)) else float(v) if _finite(v) else None)
               for k, v in entry.items()}
        if rec["value"] is None:
            o = outcomes.get(_FIELD_ANALYSIS.get(name, ""))
            if o is None:
                rec["reason"] = "not computed"
            elif o.status != "ok":
                rec["reason"] = f"{o.name} {o.status}: {o.reason}"
            else:
                rec["reason"] = f"{o.name} ran but did not determine it (too few points in its window)"
        out[name] = rec
    return out


def agreement(value, error, paper, paper_error=None):
    """``(verdict, z)`` with ``z = |value - paper| / sqrt(error^2 + paper_error^2)`` (module docstring)."""
    if not _finite(value):
        return "not computed", float("nan")
    errs = [e for e in (error, paper_error) if _finite(e)]
    sigma = math.sqrt(sum(float(e) ** 2 for e in errs)) if errs else float("nan")
    if not (math.isfinite(sigma) and sigma > 0):
        return "no error bar", float("nan")
    z = abs(float(value) - paper) / sigma
    return ("yes" if z <= 1 else "within 2 sigma" if z <= 2 else "no"), z


# --------------------------------------------------------------------------- the report text

def _fmt(v, e=None, digits=3):
    if not _finite(v):
        return "n/a"
    s = f"{float(v):.{digits}g}"
    return s + (f" ± {float(e):.2g}" if _finite(e) else " (no error)")


def _fmt_entry(entry):
    """``value ± error`` and, when split, ``(stat s, syst y)``."""
    text = _fmt(entry["value"], entry.get("error"))
    if "error_statistical" in entry or "error_systematic" in entry:
        st, sy = entry.get("error_statistical"), entry.get("error_systematic")
        text += f" (stat {st:.2g}, syst {sy:.2g})" if _finite(st) else (
            f" (syst {sy:.2g}; no bootstrap)" if _finite(sy) else "")
    return text


def _table_rows(outcomes, summ):
    rows = []

    def row(label, name, analysis):
        pv, pe, ptext, basis = PAPER[name]
        o = outcomes[analysis]
        entry = summ.get(name, {"value": None, "error": None})
        if o.status != "ok":
            ours, verdict = "—", f"{o.status}: {o.reason}"
        elif entry["value"] is None:
            ours, verdict = "—", entry.get("reason", "not computed")
        else:
            ours = _fmt_entry(entry)
            verdict, z = agreement(entry["value"], entry["error"], pv, pe)
            if math.isfinite(z):
                verdict += f" ({z:.1f} sigma)"
            if basis != "quoted" and _finite(entry.get("error")) and entry["error"] > 0:
                # the tolerance must not turn a many-sigma deviation into "agrees": say both
                own = abs(entry["value"] - pv) / entry["error"]
                verdict += f"; {own:.1f} sigma on our error alone"
        rows.append((label, ptext + ("" if basis == "quoted" else " [tolerance " + f"{pe:.2g}]"), ours, verdict))

    row("mu (G* collapse in Delta z, sec. III B)", "mu", "collapse")
    row("lambda (G* collapse in Delta z)", "lambda", "collapse")
    row("Delta = mu/lambda", "Delta", "collapse")
    row("mu of the G* collapse in (p/k)^(1/2)", "mu_sqrtp", "collapse_sqrtp")
    row("lambda of the G* collapse in (p/k)^(1/2)", "lambda_sqrtp", "collapse_sqrtp")
    row("mu from G0 ~ Delta z^mu (eq. G0)", "mu_quasistatic", "quasistatic")
    row("lambda - mu from eta0 ~ Delta z^-(lambda-mu) (eq. eta0)", "lambda_minus_mu_quasistatic", "quasistatic")
    row("Delta z ~ (p/k)^x: the scaling variable", "delta_z_pressure_exponent", "delta_z")
    row("Delta' (D(s) collapse, sec. IV B)", "Delta_prime", "dos")
    row("lambda' (D(s) collapse in Delta z)", "lambda_prime", "dos")
    row("lambda' of the D(s) collapse in (p/k)^(1/2)", "lambda_prime_sqrtp", "dos_sqrtp")
    row("slope of 1/(Gamma^2 p) against s/p (eq. nonaff, Fig. 6)", "nonaffinity_slope", "nonaffinity")
    row("eta0 ~ beta^x, Delta z^2 << beta <= beta_max (sec. V)", "eta0_beta_exponent", "beta_crossover")
    row("eta_inf ~ beta^x, Delta z^2 << beta <= beta_max (sec. V)", "eta_inf_beta_exponent", "beta_crossover")
    row("G_r - G0 ~ t^x in the critical regime (sec. IV D)", "relaxation_exponent", "relaxation")
    row("G_r ~ t^x fitted directly (the G0 plateau included)", "Gr_exponent", "relaxation")
    row("G'' ~ omega^x in the critical regime (from gstar.nc)", "loss_modulus_exponent", "loss_slope")
    # the rank correlation: an effect size against the stated threshold
    o = outcomes["mode_viscosity"]
    pv, pe, ptext, _ = PAPER["eta_n_spearman"]
    if o.status == "ok":
        r = o.result
        rho = r.spearman_pooled
        verdict = (f"yes: negligible (|rho| + 2 sigma = {abs(rho.value) + 2 * rho.error:.2g} < {r.threshold:g})"
                   if r.uncorrelated else f"no: |rho| + 2 sigma = {abs(rho.value) + 2 * rho.error:.2g} >= "
                   f"{r.threshold:g}")
        rows.append(("Spearman correlation of eta_n and s_n (effect size)", f"{ptext} [threshold {r.threshold:g}]",
                     _fmt(rho.value, rho.error), verdict))
    else:
        rows.append(("Spearman correlation of eta_n and s_n (effect size)", ptext, "—", f"{o.status}: {o.reason}"))
    # beta = 0: exact law
    o = outcomes["beta_zero"]
    if o.status == "ok":
        dev = o.result.max_relative_deviation
        verdict = (f"yes (< {BETA0_TOLERANCE:g})" if dev < BETA0_TOLERANCE else f"no (>= {BETA0_TOLERANCE:g})")
        rows.append(("beta = 0: max |G* - G0(1 + i omega)|/|G0(1 + i omega)| (eq. beta0)", "0 (exact)",
                     f"{dev:.2g} over {o.result.n_packings} packings", verdict))
    else:
        rows.append(("beta = 0 law G* = G0 (1 + i omega tau0) (eq. beta0)", "exact", "—", f"{o.status}: {o.reason}"))
    o = outcomes["nonaffinity"]
    if o.status == "ok":
        c = o.result.constant
        resolved = getattr(o.result, "constant_resolved", True)
        rows.append(("constant c of eq. nonaff (the plateau of 1/(Gamma^2 p))", "order one (no number)",
                     _fmt(c.value, c.error) + ("" if resolved else " (not resolved: an upper bound)"),
                     "n/a (no paper number)"))
    o = outcomes["beta_crossover"]
    if o.status == "ok" and math.isfinite(o.result.eta_inf_limit.value):
        lim = o.result.eta_inf_limit
        rows.append(("exact beta -> infinity limit of eta_inf (no-sliding field)", "not discussed",
                     _fmt(lim.value, lim.error) + f" k tau0; eta_inf at the largest beta = {o.result.saturation:.3g} "
                     "of it", "n/a (no paper number)"))
    return rows


def _variant_note(r):
    v = getattr(r, "variants", None)
    if v is None:
        return ""
    return f"; {len(v.options)} analysis variants ({v.n_failed} failed)"


def _details(o):
    r = o.result
    if o.status != "ok":
        return o.reason
    if o.name in ("collapse", "collapse_sqrtp"):
        return (f"distance {r.distance}; Houdayer-Hartmann S = {r.quality:.3g} over {r.n_terms} of {r.n_points} "
                f"points, omega tau0 < {r.omega_max:g}; bootstrap {len(r.bootstrap)} replicates used, "
                f"{r.n_failed_replicates} failed" + _variant_note(r))
    if o.name == "quasistatic":
        return (f"G0 fit chi2/dof = {r.G0_fit.chi2_reduced:.3g} ({r.G0_fit.n_points} pressures); "
                f"eta0 fit chi2/dof = {r.eta0_fit.chi2_reduced:.3g}; lambda = mu + (lambda - mu) = "
                f"{_fmt(r.lambda_.value, r.lambda_.error)}" + _variant_note(r))
    if o.name == "delta_z":
        loc = ", ".join(f"{x:.3f}" for x in r.table["local_exponent"].values if np.isfinite(x))
        return (f"Delta z ({r.definition}) ~ p^{r.exponent.value:.3f}, chi2/dof = {r.chi2_reduced:.3g}; local "
                f"exponents from high to low p: {loc}" + _variant_note(r))
    if o.name in ("dos", "dos_sqrtp"):
        src = "modes.nc" if r.bootstrap.size or r.n_failed_replicates else "the binned dos.nc (no bootstrap)"
        return (f"distance {r.distance}, from {src}; objective {r.quality:.3g} (collapse S {r.collapse_quality:.3g}, "
                f"plateau flatness {r.flatness:.3g}, {r.n_plateau_points} plateau points), s tau0 <= {r.s_max:g}; "
                f"bootstrap {len(r.bootstrap)} used, {r.n_failed_replicates} failed" + _variant_note(r))
    if o.name == "mode_viscosity":
        med = ", ".join(f"{v:.3g}" for v in r.median.values)
        rho = ", ".join(f"{v:.3f}" for v in r.spearman.values)
        return (f"median eta_n per pressure (k tau0): {med}; Spearman(eta_n, s_n) per pressure: {rho}; pooled "
                f"{r.spearman_pooled.value:.3f} ± {r.spearman_pooled.error:.2g} (threshold {r.threshold:g})")
    if o.name == "nonaffinity":
        pm = r.plateau_modes.values if r.plateau_modes is not None else np.array([np.nan])
        pre = {True: "with the pre-stress term", False: "without the pre-stress term",
               None: "pre-stress flag not recorded"}[r.prestress]
        rng_s = (f"{np.min(r.packing_qualities):.3g}-{np.max(r.packing_qualities):.3g}"
                 if r.packing_qualities.size else "n/a")
        return (f"modes {pre}, {r.n_packings} packings; median S of one packing per pressure = "
                f"{r.collapse_quality:.3g} (range {rng_s} over {r.packing_qualities.size} packing indices); spread "
                f"between pressures {r.dex_spread:.2g} decades; S of the ensemble means {r.pooled_quality:.3g} "
                f"(grows with the sample size, not used); fit c = {r.constant.value:.3g}, A = "
                f"{r.amplitude.value:.3g}, slope = {r.slope.value:.3f} ± {r.slope.error:.2g}; modes with "
                f"s tau0 < p/k per packing: median {np.nanmedian(pm):.3g}, max {np.nanmax(pm):.3g}"
                + _variant_note(r))
    if o.name == "beta_crossover":
        return (f"p/k = {r.pressure:g}, Delta z = {r.delta_z:.3g}; D/beta against beta s collapse S = "
                f"{r.collapse_quality:.3g} over betas {', '.join(f'{b:g}' for b in r.collapse_betas)}; "
                f"strong window {r.strong_window[0]:.3g} < beta <= {r.strong_window[1]:g} (betas "
                f"{', '.join(f'{b:g}' for b in r.window_betas)}); weak-damping exponents eta0 "
                f"{r.eta0_weak_exponent.value:.3g}, eta_inf {r.eta_inf_weak_exponent.value:.3g}")
    if o.name == "beta_zero":
        return f"{r.n_packings} packings at beta = 0, max relative deviation {r.max_relative_deviation:.3g}"
    if o.name == "relaxation":
        lo, hi, dec = r.slope_band_window
        sl = ", ".join(f"[{w[0]:.2g}, {w[1]:.2g}]: {v:.3f}" for w, v in zip(r.critical_windows, r.critical_slopes))
        return (f"p/k = {r.pressure:g}, tau* = eta0/G0 = {r.tau_star:.3g} tau0, fit window t in "
                f"[{r.window[0]:.3g}, {r.window[1]:.3g}]; G_r - G0 slopes over windows tau*^[a, b]: {sl}; local "
                f"slope of G_r within [-0.6, -0.4] over {dec:.2g} decades; eq. J volume consistency (G0 vs "
                f"eta_inf) {r.volume_mismatch:.2g}")
    if o.name == "loss_slope":
        sl = ", ".join(f"[{w[0]:.2g}, {w[1]:.2g}]: {v:.3f}" for w, v in zip(r.windows, r.slopes))
        return f"p/k = {r.pressure:g}, tau* = {r.tau_star:.3g} tau0; slopes over omega tau0 in tau*^-[b, a]: {sl}"
    return ""


def _variants_section(outcomes):
    """Markdown: the values of each fitted exponent over the analysis variants."""
    md = []
    fields = {"collapse": ("mu", "lambda", "Delta"), "collapse_sqrtp": ("mu", "lambda", "Delta"),
              "quasistatic": ("mu_quasistatic", "lambda_minus_mu_quasistatic"),
              "delta_z": ("delta_z_pressure_exponent",), "dos": ("Delta_prime", "lambda_prime"),
              "dos_sqrtp": ("Delta_prime", "lambda_prime"),
              "nonaffinity": ("nonaffinity_slope", "nonaffinity_constant")}
    for name, cols in fields.items():
        o = outcomes.get(name)
        if o is None or o.status != "ok" or getattr(o.result, "variants", None) is None:
            continue
        v = o.result.variants
        rows = []
        for i, label in enumerate(v.labels):
            vals = [f"{v.values[c][i]:.4g}" if np.isfinite(v.values[c][i]) else "—" for c in cols]
            rows.append(((label + (" (main)" if i == 0 else "")), *vals, v.reasons[i] or ""))
        spread = "; ".join(f"{c}: {v.spread(c)[0]:.4g} to {v.spread(c)[1]:.4g}" for c in cols)
        md += [f"**{name}** ({spread})", "", md_table(("variant", *cols, "failure"), rows), ""]
    return md


def _scaling_section(outcomes, summ):
    """Markdown: the ensemble's Delta z(p) and how the Delta z and (p/k)^(1/2) exponents relate."""
    o = outcomes.get("delta_z")
    if o is None or o.status != "ok":
        return []
    r = o.result
    x = r.exponent
    md = ["## The scaling variable", "",
          md_table(("p/k", "Delta z (" + r.definition + ")", "local exponent d ln Delta z / d ln p"),
                    [(f"{p:g}", _fmt(d, e), f"{s:.3f}" if np.isfinite(s) else "—")
                     for p, d, e, s in zip(r.table["pressure"].values, r.table["delta_z"].values,
                                           r.table["delta_z_error"].values, r.table["local_exponent"].values)]), ""]
    text = (f"The paper measures the distance to jamming by Delta z and relates it to the pressure through "
            f"Delta z ~ Delta phi^(1/2) ~ (p/k)^(1/2). In this ensemble Delta z ~ (p/k)^x with "
            f"x = {_fmt_entry(summ['delta_z_pressure_exponent'])}. A collapse exponent e measured in Delta z is "
            f"2 x e when measured in (p/k)^(1/2): ")
    pairs = []
    for name, twin in (("mu", "mu_sqrtp"), ("lambda", "lambda_sqrtp"), ("lambda_prime", "lambda_prime_sqrtp")):
        a, b = summ.get(name, {}), summ.get(twin, {})
        if a.get("value") is not None and b.get("value") is not None:
            pairs.append(f"{name} = {a['value']:.3f} in Delta z gives 2 x {name} = {2 * x.value * a['value']:.3f}, "
                         f"and the direct collapse in (p/k)^(1/2) gives {twin} = {_fmt_entry(b)}")
    text += ("; ".join(pairs) + ". ") if pairs else "(the twin collapses were not computed). "
    closer, farther = [], []
    for name, twin in (("mu", "mu_sqrtp"), ("lambda", "lambda_sqrtp"), ("lambda_prime", "lambda_prime_sqrtp")):
        a, b = summ.get(name, {}).get("value"), summ.get(twin, {}).get("value")
        if a is not None and b is not None:
            paper = PAPER[name][0]
            (closer if abs(b - paper) < abs(a - paper) else farther).append(
                f"{name} ({a:.3f} -> {b:.3f}, paper {paper:g})")
    off_half = abs(x.value - 0.5) > 2 * x.error if math.isfinite(x.error) else False
    if closer:
        text += ("Measured in (p/k)^(1/2) the exponents move towards the paper's for " + ", ".join(closer)
                 + (("; not for " + ", ".join(farther)) if farther else "") + ". ")
        if not farther and off_half:
            text += ("So the gap between this run's Delta z exponents and the paper's lies in how Delta z depends "
                     "on p in these packings (x differs from 1/2 by more than two standard errors), not in G* "
                     "itself. ")
    elif farther:
        text += "Measured in (p/k)^(1/2) none of the exponents moves towards the paper's. "
    if off_half:
        text += ("Finite size is one candidate for x != 1/2 (at the lowest pressures 1/Delta z approaches the box "
                 "size); results/finite_size measures it. ")
    if r.chi2_reduced > POOR_FIT_CHI2:
        text += (f"But a single power law is a poor model of these data: chi2/dof = {r.chi2_reduced:.3g} "
                 f"(> {POOR_FIT_CHI2:g}), the local exponents above drift with p, and x is an average over a "
                 "curved Delta z(p) whose value depends on the pressures fitted. The local exponents, not x, are "
                 "the result; whether x is near 1/2 is not a test of p^(1/2) scaling.")
    elif not off_half:
        text += "x is within two standard errors of 1/2, and the power law describes the data (chi2/dof "
        text += f"= {r.chi2_reduced:.3g})."
    return md + [text, ""]


#: A power law with a reduced chi-square above this is a poor model of the data (the report says so).
POOR_FIT_CHI2 = 3.0


def _components_section(outcomes, summ):
    """Markdown: G' and G'' collapsed alone against the joint collapse (issue 23 item 1)."""
    names = ("collapse", "collapse_storage", "collapse_loss")
    if any(outcomes.get(n) is None or outcomes[n].status == "not run" for n in names):
        return []
    rows = []
    for n, label in zip(names, ("G' and G'' jointly (the paper's ansatz)", "G' alone", "G'' alone")):
        o = outcomes[n]
        if o.status != "ok":
            rows.append((label, "—", "—", "—", f"{o.status}: {o.reason}"))
            continue
        r = o.result
        key = {"collapse": ("mu", "lambda"), "collapse_storage": ("mu_storage", "lambda_storage"),
               "collapse_loss": ("mu_loss", "lambda_loss")}[n]
        rows.append((label, _fmt_entry(summ[key[0]]), _fmt_entry(summ[key[1]]), f"{r.quality:.3g}",
                     f"{r.n_terms} of {r.n_points} points"))
    diff, differ = components_differ(outcomes)
    md = ["## One (mu, lambda), or two? G' and G'' collapsed separately", "",
          md_table(("collapse", "mu", "lambda", "Houdayer-Hartmann S", "overlap"), rows), ""]
    if diff is None:
        return md + ["The separate collapses did not both succeed, so the ansatz is not tested here.", ""]
    text = (f"The same variants and bootstrap resamples as the joint fit. lambda(G') - lambda(G'') = "
            f"{_fmt(diff.value, diff.error)} (bootstrap of the difference over the shared resamples). ")
    if differ:
        text += (f"The two differ by {abs(diff.value) / diff.error:.1f} errors: the single-exponent ansatz "
                 "G* = Delta z^mu G*(omega/Delta z^lambda) fails at this precision, which is why the joint S is "
                 f"{outcomes['collapse'].result.quality:.3g} and not ~1. The joint mu and lambda above therefore "
                 "carry the G'/G'' spread in their systematic errors (the storage and loss values counted as two "
                 "more analysis variants), and the verdicts against the paper's 1.05(5) and 1.95(5) use those "
                 "errors.")
    else:
        text += ("They agree within two errors of the difference: one (mu, lambda) describes both at this "
                 "precision, and S > 1 reflects the curvature of the master curves or underestimated errors, not "
                 "two exponents.")
    return md + [text, ""]


def _mode_rate_section(outcomes, summ):
    """Markdown: eta_n ~ s_n^kappa and Delta = Delta' (issue 23 item 2)."""
    o = outcomes.get("mode_rate")
    if o is None or o.status == "not run":
        return []
    md = ["## Is eta_n independent of s_n?", ""]
    if o.status != "ok":
        return md + [f"The fit of eta_n ~ s_n^kappa {o.status}: {o.reason}.", ""]
    r = o.result
    per = r.per_pressure
    rows = [(f"{p:g}", f"{per['s_star'].values[a]:.3g}", int(per["n_modes"].values[a]),
             _fmt(per["kappa"].values[a], per["kappa_error"].values[a]))
            for a, p in enumerate(per["pressure"].values)]
    md += [md_table(("p/k", "s* = <G0>/<eta0>", "modes in s* < s < 0.1", "kappa (binned medians)"), rows), ""]
    k = summ["eta_n_s_exponent"]
    text = (f"Pooled over the pressures (one slope, one intercept per pressure), median eta_n ~ s_n^kappa with "
            f"kappa = {_fmt_entry(k)} over s* < s tau0 < 0.1 (bootstrap over packings; systematic: window ends "
            f"{RATE_VARIANTS['s_max']} and {RATE_VARIANTS['s_min_factor']} s*, {RATE_VARIANTS['bins_per_decade']} "
            "bins per decade). ")
    zero = abs(k["value"]) <= 2 * k["error"] if _finite(k.get("error")) else False
    text += ("kappa is consistent with zero: the data support eta_n independent of s_n in the critical range. "
             if zero else f"kappa differs from zero by {abs(k['value']) / k['error']:.1f} errors: eta_n is not "
             "independent of s_n, despite the small rank correlation (a weak power law has a small Spearman rho "
             "when eta_n scatters by a decade at fixed s_n). ")
    m = outcomes.get("median_eta_loss")
    if m is not None and m.status == "ok":
        mr = m.result
        text += (f"G'' recomputed from the modes (eq. J) at p/k = {mr.pressure:g} over omega tau0 in "
                 f"[{mr.window[0]:.3g}, {mr.window[1]:.3g}] (tau* = {mr.tau_star:.3g}): local slope "
                 f"{_fmt(mr.slope.value, mr.slope.error)} with the measured eta_n, "
                 f"{_fmt(mr.slope_median_eta.value, mr.slope_median_eta.error)} with every eta_n replaced by its "
                 "packing's median; the s dependence of eta_n contributes "
                 f"{_fmt(mr.difference.value, mr.difference.error)} to the slope. ")
    elif m is not None:
        text += f"(The G'' slope with median eta_n {m.status}: {m.reason}.) "
    d, dp = summ.get("Delta", {}), summ.get("Delta_prime", {})
    if d.get("value") is not None and dp.get("value") is not None and _finite(d.get("error")) \
            and _finite(dp.get("error")):
        z = abs(d["value"] - dp["value"]) / math.hypot(d["error"], dp["error"])
        text += (f"Delta = mu/lambda = {_fmt_entry(d)} against Delta' = {_fmt_entry(dp)}: "
                 + (f"they agree ({z:.1f} sigma), Delta = Delta' holds at this precision."
                    if z <= 2 else f"{z:.1f} sigma apart, Delta = Delta' does not hold at this precision"
                    + (f"; kappa = {k['value']:.3f} accounts for {k['value']:.3f} of Delta - Delta' = "
                       f"{d['value'] - dp['value']:.3f}." if not zero else "."))
                 )
    return md + [text, ""]


def _contacts_section(outcomes):
    """Markdown: Delta z under other contact rules (issue 23 item 4)."""
    o = outcomes.get("contacts")
    if o is None or o.status == "not run":
        return []
    md = ["## What counts as a contact", ""]
    if o.status != "ok":
        return md + [f"Not computed: {o.reason}.", ""]
    r = o.result
    t = r.table
    ps = t["pressure"].values
    rows = [(rule, *(f"{t['delta_z'].values[i, a]:.4g} ({100 * t['relative_change'].values[i, a]:+.2g} %)"
                     if i else f"{t['delta_z'].values[i, a]:.4g}" for a in range(ps.size)))
            for i, rule in enumerate(r.rules)]
    md += [md_table(("rule", *(f"p/k = {p:g}" for p in ps)), rows), ""]
    matched = [p for p, m in r.matched.items() if m]
    text = (f"The datasets' rule: {r.rule} (the largest residual of these packings: {r.max_residual:.2g}). "
            "Delta z = z - 4 of one packing per pressure (packing 0 of the ensemble, "
            f"committed in `packings_sample/`; {len(matched)} of {len(r.matched)} reproduce the dataset's Delta z "
            f"and phi exactly) recounted with contacts defined by overlap > t <delta> and by force > f <f> (harmonic "
            f"contacts: the same numbers in other units), the rattlers removed again for each rule. The largest "
            f"change is {100 * r.largest_change.value:.2g} % ({r.largest_change_at[0]} at p/k = "
            f"{r.largest_change_at[1]:g}). ")
    smallest = {p: float(np.min(v)) if len(v) else float("nan") for p, v in r.overlaps.items()}
    text += ("The smallest overlap per pressure, in units of <delta>: "
             + ", ".join(f"{v:.2g} (p/k = {p:g})" for p, v in sorted(smallest.items(), reverse=True)) + ". ")
    text += ("A rule whose threshold lies below the smallest overlap changes nothing: Delta z is then not an "
             "artefact of how weak contacts are counted." if r.largest_change.value == 0 else
             "Where Delta z moves, weak contacts decide part of the distance to jamming at that pressure.")
    return md + [text, ""]


def _crossover_section(outcomes):
    o = outcomes.get("beta_crossover")
    if o is None or o.status != "ok":
        return []
    r = o.result
    v, th, ls = r.viscosities, r.thinning, r.local_slopes
    rows = [(f"{b:g}", _fmt(v["eta0"].values[i], v["eta0_error"].values[i]),
             _fmt(v["eta_inf"].values[i], v["eta_inf_error"].values[i]),
             f"{ls['eta0'].values[i]:.3f}" if np.isfinite(ls["eta0"].values[i]) else "—",
             f"{ls['eta_inf'].values[i]:.3f}" if np.isfinite(ls["eta_inf"].values[i]) else "—",
             f"{th['width_decades'].values[i]:.2g}" if np.isfinite(th["width_decades"].values[i]) else "n/a")
            for i, b in enumerate(v["beta"].values)]
    md = [f"## Beta sweep at p/k = {r.pressure:g} (Delta z = {r.delta_z:.3g}, Delta z^2 = {r.delta_z**2:.2g})", "",
          md_table(("beta", "eta0 (k tau0)", "eta_inf (k tau0)", "d ln eta0/d ln beta", "d ln eta_inf/d ln beta",
                     f"shear-thinning window (decades of omega with d ln G'/d ln omega in "
                     f"[{r.slope_band[0]:g}, {r.slope_band[1]:g}])"), rows), ""]
    text = (f"The exponents are fitted over {r.strong_window[0]:.3g} < beta <= {r.strong_window[1]:g} "
            f"([analyses] beta_min_factor x Delta z^2 < beta <= beta_max: the paper's Delta z^2 << beta, below the "
            f"saturation of eta_inf): eta0 ~ beta^{r.eta0_exponent.value:.3f}, eta_inf ~ "
            f"beta^{r.eta_inf_exponent.value:.3f}. ")
    if len(r.window_betas) < 3:
        text += (f"Only {len(r.window_betas)} betas of the sweep lie in this window, so these are "
                 f"{len(r.window_betas)}-point slopes without a systematic error (the window cannot lose an end); "
                 "betas between the decades in [beta_sweep] betas would resolve it. ")
    if math.isfinite(r.eta_inf_limit.value):
        text += (f"Above beta ~ 1 eta_inf saturates. That is physics of the model, not noise: with rotations a "
                 f"packing has 3N' - 2 degrees of freedom and about 2N' contacts, so a deformation with no sliding "
                 f"at any contact exists, and its dissipation bounds eta_inf for every beta. Its exact value "
                 f"(the constrained minimisation, not an extrapolation) is eta_inf(beta -> inf) = "
                 f"{_fmt(r.eta_inf_limit.value, r.eta_inf_limit.error)} k tau0; at the largest beta of the sweep "
                 f"eta_inf has reached {r.saturation:.3f} of it.")
    else:
        text += ("The exact beta -> infinity limit of eta_inf was not computed (it needs the packing files of the "
                 "sweep).")
    return md + [text, ""]


def _tolerance_section():
    rows = [(name, f"{pv:g}", f"{pe:.2g}", basis) for name, (pv, pe, _, basis) in PAPER.items() if basis != "quoted"]
    return ["### Tolerances of the predictions without a quoted error", "",
            "A prediction the paper states without an error is not treated as exact (with our small statistical "
            "errors any deviation would become many sigma); it gets the tolerance below, combined in quadrature "
            "with our error.", "", md_table(("quantity", "paper", "tolerance", "why"), rows), ""]


# --------------------------------------------------------------------------- figures

def _draw_figures(config, outcomes, gstar, modes, dos, prestress, fig_dir, benchmarks_dir):
    """Draw and save the figures; returns a list of (file name or None, title, caption)."""
    run = set(config.analyses.run)
    ok = {k: o.result for k, o in outcomes.items() if o.status == "ok"}
    out = []
    figure = functools.partial(draw_figure, out, fig_dir)

    g1 = gstar is not None and an.has_beta(gstar, 1.0)
    if "collapse" in run and g1:
        figure("fig2c_regimes.png", "Fig. 2c: three regimes of one packing",
               lambda: fg.plot_regimes(gstar),
               "Storage (open) and loss (filled) modulus of one packing at beta = 1 of the pressure closest "
               "to jamming, with the quasistatic asymptotes G0 and eta0 omega (dotted) and the affine ones "
               "G_inf and eta_inf omega (dash-dotted), all read from gstar.nc. The shaded bands mark "
               "omega < G0/eta0 = 1/tau* (quasistatic) and omega > G_inf/eta_inf (affine); between them "
               "lies the critical, shear-thinning regime.")
        figure("fig4a_gstar.png", "Fig. 4a: G' and G'' against omega",
               lambda: fg.plot_gstar(gstar),
               "Ensemble-mean G' (open) and G'' (filled) at beta = 1, one colour per Delta z (legend: "
               "ensemble mean). The dashed line has slope 1 (the Kelvin-Voigt loss modulus eta0 omega).")
        c = ok.get("collapse")
        mu, lam = (c.mu.value, c.lambda_.value) if c else (1.05, 1.95)
        def draw4b():
            a1, a2 = fg.new_axes(2)
            fg.plot_gstar(gstar, ax=a1)
            fg.plot_gstar_collapse(gstar, mu, lam, ax=a2)
            return a1.figure
        figure("fig4b_collapse.png", "Fig. 4b: critical collapse of G*", draw4b,
               "Left: the raw ensemble-mean curves that the collapse rescales. Right: "
               + (f"(G*/k)/Delta z^mu against omega tau0/Delta z^lambda for omega tau0 < 0.3 with the fitted "
                f"mu = {mu:.3g}, lambda = {lam:.3g} (Houdayer-Hartmann S = {c.quality:.3g}). " if c else
                "The collapse fit failed (see the analyses table), so the data are rescaled with the paper's "
                "mu = 1.05, lambda = 1.95. ")
               + "Short dashes: slope 1; long dashes: slope Delta = mu/lambda.")
        c_st, c_lo = ok.get("collapse_storage"), ok.get("collapse_loss")
        if c is not None and c_st is not None and c_lo is not None:
            minima = {"joint": (c.mu.value, c.lambda_.value), "G' alone": (c_st.mu.value, c_st.lambda_.value),
                      "G'' alone": (c_lo.mu.value, c_lo.lambda_.value)}
            ms, ls = [v[0] for v in minima.values()], [v[1] for v in minima.values()]

            def draw_landscape():
                grid = (np.linspace(min(ms) - 0.25, max(ms) + 0.25, 41), np.linspace(min(ls) - 0.4, max(ls) + 0.4, 41))
                land = an.collapse_exponents(gstar, n_bootstrap=0, landscape_grid=grid).landscape
                return fg.plot_collapse_landscape(land, minima)
            figure("collapse_landscape.png", "The S(mu, lambda) landscape of the joint G* collapse", draw_landscape,
                   "Houdayer-Hartmann S of the joint G', G'' collapse (log10, omega tau0 < 0.3, Delta z = z - 4, all "
                   "pressures) on a 41 x 41 grid, with the joint minimum and the minima of G' alone and G'' alone. "
                   "Where the separate minima lie apart, the joint optimum is a compromise between them.")
        dzs = ok.get("delta_z")
        if dzs is not None:
            figure("delta_z_pressure.png", "The scaling variable: Delta z against p",
                   lambda: fg.plot_delta_z_scaling(dzs),
                   f"Ensemble-mean Delta z ({dzs.definition}) against p/k with standard errors, the fitted power "
                   f"law (slope {dzs.exponent.value:.3f}) and, dashed, the p^(1/2) that the paper's scaling "
                   "variable assumes.")
    if "dos" in run and (dos is not None or ok.get("dos")):
        d = ok["dos"].dos if ok.get("dos") else dos
        figure("fig5a_dos.png", "Fig. 5a: relaxational density of states",
               lambda: fg.plot_dos(d),
               "Ensemble-averaged D(s) at beta = 1 (bins of the fit, or of dos.nc when the fit failed), one "
               "colour per Delta z; the dashed line has slope -1/2 (D ~ s^-Delta' with Delta' = 1/2).")
        r = ok.get("dos")
        dp, lp = (r.Delta_prime.value, r.lambda_prime.value) if r else (0.47, 1.9)

        def draw5b():
            a1, a2 = fg.new_axes(2)
            fg.plot_dos(d, ax=a1)
            fg.plot_dos_collapse(d, dp, lp, s_max=r.s_max if r else 0.1, ax=a2)
            return a1.figure
        figure("fig5b_dos_collapse.png", "Fig. 5b: collapse of D(s)", draw5b,
               "Left: the raw D(s) that the collapse rescales. Right: "
               + (f"s^Delta' D(s) against s/Delta z^lambda' (s tau0 <= {r.s_max:g}) with the fitted Delta' = "
                f"{dp:.3g}, lambda' = {lp:.3g}: the crossovers collapse and a plateau forms above them. " if r else
                "The D(s) fit failed (see the analyses table); rescaled with the paper's Delta' = 0.47, "
                "lambda' = 1.9. "))
        if modes is not None and an.has_beta(modes, 1.0):
            rate = ok.get("mode_rate")
            figure("mode_viscosities.png", "Mode viscosities eta_n against s_n",
                   lambda: fg.plot_mode_viscosities(modes, medians=rate.medians if rate else None),
                   "Every mode of every packing at beta = 1 (at most 60000 drawn, all pressures in one random "
                   "order so that no colour hides another): the paper assumes eta_n random, of order k tau0 "
                   "and independent of s_n (text after eq. J)"
                   + ("; lines: the binned median of each pressure over s* < s < 0.1, whose slope is kappa "
                      f"(pooled {rate.kappa.value:.3f} ± {rate.kappa.error:.2g})." if rate else "."))
    fig6 = prestress if (analysis_options(config)["nonaffinity_prestress"] and not config.response.prestress) \
        else modes
    if "nonaffinity" in run and fig6 is not None and an.has_beta(fig6, 1.0):
        na = ok.get("nonaffinity")
        s_max = na.s_max if na is not None and hasattr(na, "s_max") else 0.1
        pre = "with" if (fig6 is prestress or config.response.prestress) else "without"

        def draw6():
            a1, a2 = fg.new_axes(2)
            fg.plot_nonaffinity(fig6, rescaled=False, ax=a1)
            fg.plot_nonaffinity(fig6, s_max=s_max, fit=na, ax=a2)
            return a1.figure
        figure("fig6_nonaffinity.png", "Fig. 6: non-affinity Gamma of the modes", draw6,
               f"Modes {pre} the pre-stress term of eq. V. Left: Gamma = Delta u_perp/Delta u_par of every mode of "
               "one packing per pressure (no ensemble averaging) against its eigenrate. Right: the rescaling of "
               f"eq. nonaff, 1/(Gamma^2 p/k) against s tau0/(p/k) for s tau0 <= {s_max:g}; dashed: slope one"
               + (f"; solid: the fit c + A x^slope (c = {na.constant.value:.3g}, slope {na.slope.value:.3f}): "
                  "the plateau at x < c is the pre-stress term c p/k of eq. dispersion00." if na else
                  "; the fit failed (see the analyses table)."))
    if "beta_crossover" in run:
        bc = ok.get("beta_crossover")
        if bc is not None and bc.dos is not None:
            def draw7a():
                a1, a2 = fg.new_axes(2)
                fg.plot_beta_dos(bc, ax=a1)
                fg.plot_beta_dos(bc, rescaled=True, ax=a2)
                return a1.figure
            figure("fig7a_beta_dos.png", "Fig. 7a: D(s) of the beta sweep", draw7a,
                   f"Left: D(s) at Delta z = {bc.delta_z:.3g} for each beta of the sweep (dashed: slope -1/2). "
                   "Right: D/(beta tau0) against beta s tau0 for beta > 0, which collapses under strong "
                   f"damping (beta > Delta z^2; S = {bc.collapse_quality:.3g}).")
        if gstar is not None and config.beta_sweep is not None:
            p_sweep = bc.pressure if bc is not None else config.beta_sweep.pressure

            def draw7b():
                if bc is None:
                    return fg.plot_beta_gstar(gstar, pressure=p_sweep)
                a1, a2, a3 = fg.new_axes(3)
                fg.plot_beta_gstar(gstar, pressure=p_sweep, ax=a1)
                fg.plot_beta_viscosities(bc, ax=a2)
                fg.plot_beta_local_slopes(bc, ax=a3)
                return a1.figure
            figure("fig7b_beta_gstar.png", "Fig. 7b: G* of the beta sweep, eta0 and eta_inf against beta", draw7b,
                   "Left: ensemble-mean G' (open) and G'' (filled) for each beta of the sweep; the shear-thinning "
                   "window narrows as beta falls. " + _steepest_eta_inf(bc)
                   + (f"Middle: eta0 and eta_inf against beta with power laws fitted in the shaded window "
                      f"{bc.strong_window[0]:.2g} < beta <= {bc.strong_window[1]:g} (exponents "
                      f"{bc.eta0_exponent.value:.3g} and {bc.eta_inf_exponent.value:.3g}; paper: 1 and 1/2)"
                      + (f"; dotted: the exact beta -> infinity limit of eta_inf, {bc.eta_inf_limit.value:.3g}"
                         if math.isfinite(bc.eta_inf_limit.value) else "")
                      + ". Right: the local slopes d ln eta / d ln beta with the paper's 1 and 1/2 (dotted): eta_inf "
                      "follows beta^(1/2) only in the window Delta z^2 << beta <~ 1 and saturates above it."
                      if bc is not None else
                      "The beta-crossover analysis failed (see the analyses table), so no viscosity panel."))
    if "relaxation" in run and ok.get("relaxation") is not None:
        rr = ok["relaxation"]
        figure("relaxation_modulus.png", "Stress relaxation modulus G_r(t)",
               lambda: fg.plot_relaxation_modulus(rr.gr, delta_z=rr.delta_z),
               "Ensemble-mean G_r(t) at beta = 1 from each packing's modes (exact Prony inversion of the series "
               "Kelvin-Voigt circuit of eq. J; the eta_inf delta(t) term omitted; every packing at the fitted "
               "pressure, the first 10 at the others); dashed: t^(-1/2), Hatano's "
               f"critical relaxation. Fitted exponent {rr.exponent.value:.3f} ± {rr.exponent.error:.2g} over "
               f"t in [{rr.window[0]:.3g}, {rr.window[1]:.3g}] tau0 at p/k = {rr.pressure:g}.")
        if rr.critical is not None:
            figure("relaxation_critical.png", "The critical part G_r - G0", lambda: fg.plot_critical_relaxation(rr),
                   f"G_r and G_r - G0 at p/k = {rr.pressure:g} with the power laws fitted over the shaded window "
                   f"(slopes {rr.exponent.value:.3f} and {rr.critical_exponent.value:.3f}); dotted: tau*. The "
                   "plateau G0 flattens G_r itself towards tau*; G_r - G0 is the critical relaxation.")
    rows = _exponent_rows(ok)
    if rows:
        figure("exponents_vs_paper.png", "Every measured exponent against the paper's",
               lambda: fg.plot_exponents_against_paper(rows),
               "Each exponent of the table as this run minus the paper's value: black, our error (statistical "
               "and systematic); grey band, the paper's quoted error or the stated tolerance of a prediction "
               "without one.")
    if ok.get("contacts") is not None:
        ct = ok["contacts"]

        def draw_contacts():
            a1, a2 = fg.new_axes(2)
            fg.plot_contact_thresholds(ct, ax=a1)
            fg.plot_weak_contacts(ct, ax=a2)
            return a1.figure
        figure("contacts.png", "What counts as a contact", draw_contacts,
               "Left: Delta z of one packing per pressure under each contact rule (the table of 'What counts as a "
               "contact'). Right: the cumulative number of the smallest overlaps (solid) and of the smallest gaps "
               "(dotted) in units of <delta>, per pressure: the weak contacts that a threshold would remove, and "
               "the near contacts a compression would add.")
    bench = [Path(benchmarks_dir) / n for n in ("response.json", "modes.json")]
    bench = [p for p in bench if p.exists()]
    if bench:
        for name, source, what in (("benchmarks.png", "response", "G*(omega) methods against the direct solve"),
                                   ("benchmarks_modes.png", "modes", "eigenrate methods against the dense solver")):
            if not any(p["source"] == source for p in fg.benchmark_points(bench)):
                continue
            figure(name, f"Speed against accuracy: {what}",
                   functools.partial(fg.plot_benchmark_sizes, bench, source=source),
                   f"Wall time against worst relative error, one panel per size N, {what} (exact references "
                   "plotted at 1e-16), from " + ", ".join(f"`{p}`" for p in bench) + "; dashed: the Pareto front "
                   "(no other run is both faster and more accurate). Failed or skipped runs are not drawn: they "
                   "are listed, with their reasons in full, below.\n\n" + _benchmark_failures(bench, source))
    else:
        out.append((None, "Speed against accuracy of the solvers",
                    f"Not drawn: no response.json or modes.json in {benchmarks_dir}."))
    return out


def _benchmark_failures(paths, source):
    """A markdown table of the failed or skipped benchmark runs of ``source``, every reason in full."""
    bad = [p for p in fg.benchmark_points(list(paths)) if not p["ok"] and p["source"] == source]
    if not bad:
        return "No benchmark run failed."
    rows = [(p["method"], p["N"], p["pressure"], p["beta"], "—" if p["time"] is None else f"{p['time']:.3g}",
             str(p["reason"])) for p in bad]
    return (f"{len(bad)} runs failed or were skipped:\n\n"
            + md_table(("method", "N", "p/k", "beta", "time (s; projected or to failure)", "reason"), rows))


def _steepest_eta_inf(bc):
    """Caption text: the largest local slope of eta_inf(beta) and where it is reached."""
    if bc is None or bc.local_slopes is None:
        return ""
    ls = bc.local_slopes["eta_inf"].values
    if not np.isfinite(ls).any():
        return ""
    i = int(np.nanargmax(ls))
    return (f"Right panel: the local slope d ln eta_inf / d ln beta reaches at most {ls[i]:.3f}, at beta = "
            f"{float(bc.local_slopes['beta'].values[i]):g} (the paper's 1/2 would be a plateau at 0.5). ")


def _exponent_rows(ok):
    """(label, ours, error, paper, paper error) of every exponent in the table, for the figure."""
    from pipeline.analysis import summary as headline
    summ = headline(collapse=ok.get("collapse"), collapse_sqrtp=ok.get("collapse_sqrtp"),
                    quasistatic=ok.get("quasistatic"), delta_z=ok.get("delta_z"), dos=ok.get("dos"),
                    dos_sqrtp=ok.get("dos_sqrtp"), nonaffinity=ok.get("nonaffinity"),
                    crossover=ok.get("beta_crossover"), relaxation=ok.get("relaxation"),
                    loss_slope=ok.get("loss_slope"))
    rows = []
    for name, (pv, pe, _, _) in PAPER.items():
        e = summ.get(name)
        if name == "eta_n_spearman" or e is None or not _finite(e.get("value")):
            continue
        rows.append((name, float(e["value"]), float(e["error"]), pv, pe))
    return rows


def _provenance(datasets):
    now = provenance()
    lines = [f"- report generated {now['created']} by jamrheo {now['jamrheo_version']} at git commit "
             f"`{now['git_commit']}` (numpy {now['numpy_version']}, scipy {now['scipy_version']}, numba "
             f"{now['numba_version']}, pyamg {now['pyamg_version']}, xarray {xr.__version__})"]
    keys = ("jamrheo_version", "git_commit", "numpy_version", "scipy_version", "numba_version", "pyamg_version",
            "created")
    for name, ds in datasets.items():
        if ds is None:
            lines.append(f"- `{name}.nc`: missing")
            continue
        attrs = ", ".join(f"{k} {ds.attrs[k]}" for k in keys if k in ds.attrs)
        lines.append(f"- `{name}.nc`: {attrs}")
    return lines


# --------------------------------------------------------------------------- safety and caching

#: The source files whose content is part of the report's input hash (the analyses, the report, the figures).
CODE_FILES = code_files(__file__)


def inputs_hash(config, datasets, *, n_bootstrap, seed, benchmarks=(), packing_files=()) -> str:
    """SHA-256 of everything a report depends on (the module docstring lists it).

    ``datasets`` maps names to Datasets (None for missing ones); their data,
    not their attributes (creation times, commits), enter the hash, so that
    re-merging unchanged task files does not invalidate the report.
    """
    h = hashlib.sha256()
    h.update(config.source.encode())
    h.update(f"bootstrap={n_bootstrap} seed={seed}".encode())
    for name in sorted(datasets):
        h.update(f"dataset {name}".encode())
        if datasets[name] is not None:
            dataset_digest(datasets[name], h)
    for path in sorted(str(p) for p in packing_files):
        h.update(f"packing {Path(path).name}".encode())
    for path in benchmarks:
        h.update(Path(path).read_bytes())
    for path in CODE_FILES:
        h.update(path.read_bytes())
    return h.hexdigest()


def _old_summary(root):
    path = Path(root) / "summary.json"
    if not path.exists():
        return {}
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _lost(old, new_values):
    """Names with a value in the old summary that the new one would not have (``new_values``: name -> bool)."""
    return [name for name, rec in old.items()
            if isinstance(rec, dict) and rec.get("value") is not None
            and not new_values.get(RENAMED.get(name, name), False)]


def _refuse(root, lost, why):
    raise InputError(f"refusing to replace {Path(root) / 'report.md'} with a report that has less: {why}; "
                     f"{len(lost)} of its numbers would be lost ({', '.join(lost[:6])}"
                     f"{', ...' if len(lost) > 6 else ''}). Restore the missing data, or move the old report "
                     "away, or force it (--force) to write a partial one")


def write_report(config, results_root="results", *, benchmarks_dir="results/benchmarks", n_bootstrap=100,
                 seed=0, wall_time=None, force=False, cache=True) -> Path:
    """Analyse a study's datasets and write ``report.md``, ``summary.json`` and ``figures/*.png``.

    Parameters
    ----------
    config : StudyConfig
        The study (its ``[analyses] run`` list says which analyses to run).
    results_root : path
        The datasets are read from and the report written to ``results_root/<study name>/``.
    benchmarks_dir : path
        Where ``response.json`` / ``modes.json`` of the benchmarks are (optional).
    n_bootstrap, seed : int
        Bootstrap replicates (over packings) for the fit errors, and the seed of their Generator.
    wall_time : float, optional
        Wall time of the study run in seconds (written into the report when given).
    force : bool
        Write even if the new report has fewer numbers than the existing one.
    cache : bool
        Return the existing report when its inputs are unchanged (``report_inputs.json``).

    Returns
    -------
    pathlib.Path
        ``report.md``. Missing datasets and failing fits never raise:
        they are reported with their reason. A finite-size study (several
        sizes, :func:`pipeline.config.multi_size`) gets the report of
        :func:`pipeline.finite_size_report.write_finite_size_report` instead.

    Raises
    ------
    InputError
        The report would replace an existing one with less (module docstring).
    """
    if multi_size(config):  # a finite-size study: one report over its sizes (pipeline.finite_size_report)
        return write_finite_size_report(config, results_root, n_bootstrap=n_bootstrap, seed=seed,
                                        wall_time=wall_time, force=force, cache=cache, paper=PAPER)
    t0 = time.perf_counter()
    root = study_dir(config, results_root)
    fig_dir = root / "figures"
    gstar, modes, dos = (open_merged(root / f"{n}.nc") for n in ("gstar", "modes", "dos"))
    opts = analysis_options(config)
    bench = [Path(benchmarks_dir) / n for n in ("response.json", "modes.json")]
    bench = [p for p in bench if p.exists()]
    sweep_files = ([f for _, _, f in _packing_files(config, root, pressure=config.beta_sweep.pressure,
                                                     packings=config.beta_sweep.packings)]
                   if config.beta_sweep is not None and "beta_crossover" in config.analyses.run else [])
    prestress = open_merged(root / "modes_prestress.nc")   # Fig. 6's pre-stressed modes ([nonaffinity]), if any
    # the contact rules: one packing per pressure (copied from the task files when they exist, never made here)
    samples = {p: [pk] for p, pk in an.sample_packings(config, results_root, make=False).get(
        int(config.ensemble.n_particles), {}).items()} if "collapse" in config.analyses.run else {}
    sample_files = sorted((root / an.contacts.SAMPLE_DIR).glob("*.nc")) if samples else []
    digest = inputs_hash(config, {"gstar": gstar, "modes": modes, "dos": dos, "modes_prestress": prestress},
                         n_bootstrap=n_bootstrap, seed=seed, benchmarks=bench,
                         packing_files=list(sweep_files) + sample_files)
    cache_path = root / "report_inputs.json"
    report_path, summary_path = root / "report.md", root / "summary.json"
    if cache and cache_path.exists() and report_path.exists() and summary_path.exists():
        try:
            cached = json.loads(cache_path.read_text())
        except (OSError, ValueError):
            cached = {}
        if cached.get("hash") == digest and all((fig_dir / f).exists() for f in cached.get("figures", [])):
            logger.info("report of %s is up to date (inputs unchanged, %s): not recomputed", root, digest[:12])
            return report_path
    old = {} if force else _old_summary(root)
    if old:  # before any work: would a missing dataset lose a committed number?
        jobs = _jobs(config, gstar, modes, dos, prestress, None, 0, seed)
        skipped = _would_skip(config, jobs)
        if skipped:
            new_possible = {name: _FIELD_ANALYSIS.get(name) not in skipped for name in _FIELD_ANALYSIS}
            new_possible.update({name: True for name in old if name not in _FIELD_ANALYSIS
                                 and RENAMED.get(name, name) not in _FIELD_ANALYSIS})
            lost = _lost(old, new_possible)
            if lost:
                why = "; ".join(sorted({f"{name}: {reason}" for name, reason in skipped.items()
                                        if any(_FIELD_ANALYSIS.get(RENAMED.get(k, k)) == name for k in lost)}))
                _refuse(root, lost, why)
    no_sliding = _no_sliding(config, root) if sweep_files else None
    outcomes = run_analyses(config, gstar, modes, dos=dos, prestress_modes=prestress, no_sliding=no_sliding,
                            n_bootstrap=n_bootstrap, seed=seed, samples=samples)
    summ = summary_dict(outcomes)
    lost = _lost(old, {k: v["value"] is not None for k, v in summ.items()})
    if lost:
        why = "; ".join(sorted({summ.get(RENAMED.get(k, k), {}).get("reason", "not computed") for k in lost}))
        _refuse(root, lost, why)
    figures = _draw_figures(config, outcomes, gstar, modes, dos, prestress, fig_dir, benchmarks_dir)
    analysis_time = time.perf_counter() - t0

    md = [f"# Reproduction report: study `{config.name}`", ""]
    if config.description:
        md += [config.description, ""]
    md += ["Reproducing B. P. Tighe, *Critical viscoelastic response in jammed solids*. Units k = tau0 = 1. "
           f"Datasets: `{root}/{{gstar,modes,dos}}.nc`; numbers also in `summary.json`.", ""]
    md += ["## The paper's numbers against this run", "",
           md_table(("quantity", "paper", "this run", "agrees?"), _table_rows(outcomes, summ)), "",
           "Errors: value ± total (stat = bootstrap standard deviation over packings, "
           f"{n_bootstrap} replicates resampled within each pressure; syst = the largest deviation of an analysis "
           "variant from the main value: fit windows, Delta z = z - 4 or z - z_iso, pressure subsets, listed "
           "below), added in quadrature. Agreement: sigma = sqrt(e_ours^2 + e_paper^2), e_paper the quoted error "
           "or the stated tolerance of a prediction without one (table below); |ours - paper| <= sigma is *yes*, "
           "<= 2 sigma *within 2 sigma*, else *no*.", ""]
    md += _tolerance_section()
    md += _components_section(outcomes, summ)
    md += _mode_rate_section(outcomes, summ)
    md += _scaling_section(outcomes, summ)
    md += _contacts_section(outcomes)
    md += _crossover_section(outcomes)
    md += ["## Analyses", "",
           md_table(("analysis", "status", "time (s)", "details"),
                     [(o.name, o.status, f"{o.seconds:.1f}", _details(o)) for o in outcomes.values()]), ""]
    notes = [(o.name, n) for o in outcomes.values() for n in o.notes]
    if notes:
        md += ["Warnings raised during the analyses:", ""] + [f"- {name}: {n}" for name, n in notes] + [""]
    variants = _variants_section(outcomes)
    if variants:
        md += ["## Systematic errors: the analysis variants", "",
               "Each exponent refitted for every combination of the config's `[analyses]` variant lists "
               f"(omega_max {list(opts['variants_omega_max'])}, s_max {list(opts['variants_s_max'])}, Delta z "
               f"{list(opts['variants_delta_z'])}, pressures {list(opts['variants_pressures'])}); the first row is "
               "the main analysis.", ""] + variants
    md += ["## Figures", ""]
    for fname, title, caption in figures:
        md += [f"### {title}", ""]
        if fname:
            md += [f"![{title}](figures/{fname})", ""]
        md += [caption, ""]
    md += ["## Study parameters", "", md_table(("parameter", "value"), parameter_rows(config)), ""]
    md += ["## Provenance", "",
           f"- study wall time: {wall_time:.1f} s on this machine" if wall_time is not None else
           "- study wall time: not recorded (report made separately from the run)",
           f"- analyses and figures of this report: {analysis_time:.1f} s",
           f"- report inputs SHA-256 `{digest}` (`report_inputs.json`)"]
    md += _provenance({"gstar": gstar, "modes": modes, "dos": dos, "modes_prestress": prestress})
    md += ["", "Config:", "", "```toml", config.source.rstrip(), "```", ""]

    return write_report_files(root, summ, md, digest=digest, figures=figures, seconds=analysis_time)
