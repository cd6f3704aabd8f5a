"""The reproduction report of a study: ``report.md``, ``summary.json`` and the figures.

:func:`write_report` opens ``results/<study>/{gstar,modes,dos}.nc`` (and
``modes_prestress.nc``, the pre-stressed modes of the non-affinity analysis,
when there is one), runs the analyses named in the config's ``[analyses] run``
list (the table :data:`pipeline.analyses.ANALYSES`: what each analysis needs, runs,
gives ``summary.json`` and is shown in), draws the paper's figures
(:mod:`pipeline.report_figures`) and writes its text (:mod:`pipeline.report_text`)
into ``results/<study>/figures/*.png`` and writes

* ``report.md``: a table of the paper's numbers against this run's, each
  error split into its statistical part (bootstrap over packings) and its
  systematic part (spread over the analysis variants the config declares:
  fit windows, the definition of Delta z, pressure subsets), the tolerance
  used for every prediction the paper states without an error, and why; the
  scaling variable Delta z(p) and the collapse exponents in (p/k)^(1/2); the
  beta sweep with its local slopes and the exact beta -> infinity limit of
  eta_inf (a result of the study: its ``no_sliding`` tasks store it in
  ``gstar.nc``; the report reads it and solves nothing, and says so plainly
  when a study merged before these were tasks lacks it); the status of every analysis (a fit that fails is reported with
  its reason, never hidden); the figures with captions, the study parameters
  and the provenance;
* ``summary.json``: ``{name: {"value": v, "error": e}}`` with at least the
  names of :data:`pipeline.analysis.headline.REQUIRED`, the collapse
  exponents also with ``error_statistical`` and ``error_systematic``; a
  number that was not computed has ``"value": null`` and a ``"reason"``.

All files are written atomically (:func:`pipeline.storage.atomic_path`).

Agreement rule of the table: with ``sigma = sqrt(e_ours^2 + e_paper^2)``,
where ``e_paper`` is the paper's quoted error or, for a prediction without
one, the stated tolerance of :data:`pipeline.analyses.PAPER`, ``|ours - paper| <= sigma`` is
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
import logging
import time
import warnings
from pathlib import Path

import numpy as np

from pipeline import analysis as an
from pipeline import report_text as tx
from pipeline.analyses import (
    PAPER,
    RENAMED,
    TOLERANCE,
    analysis_inputs,
    analysis_options,
    component_spread,
    headline_numbers,
    run_order,
    summary_fields,
)
from pipeline.config import multi_size
from pipeline.datasets import CONTACT_STIFFNESS
from pipeline.dimension import DIM, dimension
from pipeline.errors import JamrheoError
from pipeline.finite_size_report import write_finite_size_report
from pipeline.packing import CONTACT_EXPONENT
from pipeline.report_figures import draw_figures
from pipeline.report_text import agreement
from pipeline.reporting import (
    code_files,
    config_block,
    dataset_digest,
    figures_and_parameters,
    md_table,
    old_summary,
    open_merged,
    refuse_less,
    up_to_date,
    write_report_files,
)
from pipeline.tasks import study_dir

logger = logging.getLogger(__name__)

__all__ = [
    "AnalysisOutcome", "NO_SLIDING_MISSING", "PAPER", "TOLERANCE", "RENAMED", "agreement", "analysis_options",
    "inputs_hash", "run_analyses", "summary_dict", "write_report",
]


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


def _attempt(name, fn, missing=()):
    """Run ``fn()``; a missing input skips it, an AnalysisError/JamrheoError fails it (with the reason)."""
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


# --------------------------------------------------------------------------- extra inputs

#: Why a report has no beta -> infinity limit of eta_inf: the study's gstar.nc lacks the stored limits
#: (it was merged before they were tasks of the study, :mod:`pipeline.tasks`). The report never solves them.
NO_SLIDING_MISSING = ("the exact beta -> infinity limits of eta_inf are not in gstar.nc (a study merged before "
                      "they were tasks of the study): `jamrheo run CONFIG` computes them, one no_sliding task "
                      "per packing of the beta sweep, and merges them into gstar.nc")


def _no_sliding(config, gstar):
    """Per packing of the beta sweep, in packing order: the stored beta -> infinity limits of eta_inf.

    ``gstar.nc``'s ``eta_inf_no_sliding`` at the sweep's pressure and first
    ``packings`` packings, where ``no_sliding_residual`` says the study's
    no_sliding task computed it (:func:`pipeline.datasets.merge_study`); None
    when there is none (:data:`NO_SLIDING_MISSING`).
    """
    sweep = config.beta_sweep
    if sweep is None or gstar is None or "eta_inf_no_sliding" not in gstar:
        return None
    at = np.flatnonzero(gstar["pressure"].values == sweep.pressure)
    if at.size == 0:
        return None
    limits, residual = (gstar[name].transpose("pressure", "packing").values[at[0], :sweep.packings]
                        for name in ("eta_inf_no_sliding", "no_sliding_residual"))
    computed = np.isfinite(residual)
    return [float(v) for v in limits[computed]] if computed.any() else None


def _note_missing_no_sliding(outcomes, summ) -> None:
    """Say in report.md and summary.json that the limits are missing, and how they are computed."""
    o = outcomes.get("beta_crossover")
    if o is not None and o.status == "ok":
        o.notes.append(NO_SLIDING_MISSING)
    for name in ("eta_inf_no_sliding", "eta_inf_saturation"):
        if name in summ and summ[name].get("value") is None:
            summ[name]["reason"] = NO_SLIDING_MISSING


# --------------------------------------------------------------------------- running the analyses


def _would_skip(config, inputs):
    """``{name: reason}`` of the requested analyses that would be skipped for a missing input."""
    requested = set(config.analyses.run)
    return {spec.name: "missing " + ", ".join(inputs.missing(spec)) for spec in run_order()
            if spec.switch in requested and inputs.missing(spec)}


def run_analyses(config, gstar, modes, *, dos=None, prestress_modes=None, no_sliding=None, n_bootstrap=100,
                 seed=0, samples=None) -> dict[str, AnalysisOutcome]:
    """Run the analyses of ``config.analyses.run`` on the datasets (None when missing).

    Returns ``{name: AnalysisOutcome}`` for every analysis of the table
    :data:`pipeline.analyses.ANALYSES`, in the order they run
    (:func:`pipeline.analyses.run_order`); those not requested have
    status "not run". ``dos`` (``dos.nc``) stands in for ``modes`` in the
    D(s) analyses when ``modes`` is None (no bootstrap then: statistical
    errors are NaN); ``prestress_modes`` are the modes of Fig. 6;
    ``no_sliding`` the per-packing beta -> infinity limits of eta_inf (as
    ``gstar.nc`` stores them: ``_no_sliding``);
    ``samples`` ``{pressure: [Packing]}`` for the contact rules. When G'
    and G'' alone give lambdas that differ beyond their errors, the joint
    collapse's errors include that spread (:func:`pipeline.analyses.component_spread`).
    """
    requested = set(config.analyses.run)
    inputs = analysis_inputs(config, gstar, modes, dos, prestress_modes, no_sliding, n_bootstrap, seed, samples)
    out = {}
    for spec in run_order():
        name = spec.name
        if spec.switch not in requested:
            out[name] = AnalysisOutcome(name, "not run", reason=f"'{spec.switch}' not in [analyses] run")
            continue
        out[name] = _attempt(name, functools.partial(spec.run, inputs), inputs.missing(spec))
        logger.info("analysis %s: %s (%.1f s)%s", name, out[name].status, out[name].seconds,
                    f": {out[name].reason}" if out[name].reason else "")
    return component_spread(out)


def summary_dict(outcomes) -> dict:
    """``summary.json`` content: :func:`pipeline.analysis.headline.summary`; nulls with reasons."""
    base = headline_numbers(outcomes)
    fields = summary_fields()
    for name in fields:  # every known number, null with a reason when not computed
        base.setdefault(name, {"value": float("nan"), "error": float("nan")})
    out = {}
    for name, entry in base.items():
        rec = {k: (v if isinstance(v, (dict, str, list, bool)) else float(v) if tx.finite(v) else None)
               for k, v in entry.items()}
        if rec["value"] is None:
            o = outcomes.get(fields.get(name, ""))
            if o is None:
                rec["reason"] = "not computed"
            elif o.status != "ok":
                rec["reason"] = f"{o.name} {o.status}: {o.reason}"
            else:
                rec["reason"] = f"{o.name} ran but did not determine it (too few points in its window)"
        out[name] = rec
    return out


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


def _lost(old, new_values):
    """Names with a value in the old summary that the new one would not have (``new_values``: name -> bool)."""
    return [name for name, rec in old.items()
            if isinstance(rec, dict) and rec.get("value") is not None
            and not new_values.get(RENAMED.get(name, name), False)]


#: The harmonic study a study of another contact law is compared with (its summary.json, under results_root).
HARMONIC_REFERENCE = "paper"


def _harmonic_reference(results_root):
    """``(summary or None, where)`` of the harmonic reference study (:data:`HARMONIC_REFERENCE`)."""
    root = Path(results_root) / HARMONIC_REFERENCE
    return old_summary(root) or None, str(root / "summary.json")


def _k_eff_range(gstar):
    """(min, max) over pressures of the ensemble mean k_eff / k of ``gstar``, or None."""
    if gstar is None or CONTACT_STIFFNESS not in gstar.coords:
        return None
    means = np.nanmean(gstar[CONTACT_STIFFNESS].transpose("pressure", "packing").values, axis=1)
    return float(np.nanmin(means)), float(np.nanmax(means))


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
    if float(config.ensemble.contact_exponent) != CONTACT_EXPONENT:  # its report compares with the harmonic one
        bench += [p for p in [Path(_harmonic_reference(results_root)[1])] if p.exists()]
    prestress = open_merged(root / "modes_prestress.nc")   # Fig. 6's pre-stressed modes ([nonaffinity]), if any
    # the contact rules: one packing per pressure (copied from the task files when they exist, never made here)
    samples = {p: [pk] for p, pk in an.sample_packings(config, results_root, make=False).get(
        int(config.ensemble.n_particles), {}).items()} if "collapse" in config.analyses.run else {}
    sample_files = sorted((root / an.contacts.SAMPLE_DIR).glob("*.nc")) if samples else []
    digest = inputs_hash(config, {"gstar": gstar, "modes": modes, "dos": dos, "modes_prestress": prestress},
                         n_bootstrap=n_bootstrap, seed=seed, benchmarks=bench,
                         packing_files=sample_files)
    if cache and (cached := up_to_date(root, digest)) is not None:
        return cached
    old = {} if force else old_summary(root)
    if old:  # before any work: would a missing dataset lose a committed number?
        skipped = _would_skip(config, analysis_inputs(config, gstar, modes, dos, prestress, None, 0, seed, samples))
        if skipped:
            fields = summary_fields()
            new_possible = {name: fields.get(name) not in skipped for name in fields}
            new_possible.update({name: True for name in old if name not in fields
                                 and RENAMED.get(name, name) not in fields})
            lost = _lost(old, new_possible)
            if lost:
                why = "; ".join(sorted({f"{name}: {reason}" for name, reason in skipped.items()
                                        if any(fields.get(RENAMED.get(k, k)) == name for k in lost)}))
                refuse_less(root, lost, why)
    swept = config.beta_sweep is not None and "beta_crossover" in config.analyses.run
    no_sliding = _no_sliding(config, gstar) if swept else None
    if old and swept and no_sliding is None:  # before any work, too: the committed limits are not stored
        refuse_less(root, _lost(old, {**{RENAMED.get(name, name): True for name in old},
                                      "eta_inf_no_sliding": False, "eta_inf_saturation": False}), NO_SLIDING_MISSING)
    outcomes = run_analyses(config, gstar, modes, dos=dos, prestress_modes=prestress, no_sliding=no_sliding,
                            n_bootstrap=n_bootstrap, seed=seed, samples=samples)
    summ = summary_dict(outcomes)
    if swept and no_sliding is None:
        _note_missing_no_sliding(outcomes, summ)
    lost = _lost(old, {k: v["value"] is not None for k, v in summ.items()})
    if lost:
        refuse_less(root, lost, "; ".join(sorted({summ.get(RENAMED.get(k, k), {}).get("reason", "not computed")
                                                  for k in lost})))
    figures = draw_figures(config, outcomes, gstar, modes, dos, prestress, fig_dir, benchmarks_dir)
    analysis_time = time.perf_counter() - t0

    md = [f"# Reproduction report: study `{config.name}`", ""]
    if config.description:
        md += [config.description, ""]
    alpha = float(config.ensemble.contact_exponent)
    units = "k = tau0 = 1" if alpha == CONTACT_EXPONENT else "k_eff, tau_eff (see *The contact law*)"
    md += ["Reproducing B. P. Tighe, *Critical viscoelastic response in jammed solids*. Units " + units + ". "
           f"Datasets: `{root}/{{gstar,modes,dos}}.nc`; numbers also in `summary.json`.", ""]
    if alpha != CONTACT_EXPONENT:
        md += tx.contact_law_section(alpha, summ, *_harmonic_reference(results_root), _k_eff_range(gstar))
    if config.ensemble.dim != DIM:
        z_c = dimension(config.ensemble.dim).z_c
        md += [f"**Spheres, d = {config.ensemble.dim}.** Delta z = z - z_c = z - {z_c} (isostatic z_c = 2d); "
               f"the Delta z definition that configs and tables call `z-4` is this z - z_c, and `z-z_iso` adds "
               f"2 (d - 1)/N'. The paper's numbers below are those of disks (d = 2): the table says how far "
               "the spheres' exponents are from them, not whether a prediction for spheres holds.", ""]
    md += ["## The paper's numbers against this run", "",
           md_table(("quantity", "paper", "this run", "agrees?"), tx.table_rows(outcomes, summ, alpha)), "",
           "Errors: value ± total (stat = bootstrap standard deviation over packings, "
           f"{n_bootstrap} replicates resampled within each pressure; syst = the largest deviation of an analysis "
           "variant from the main value: fit windows, Delta z = z - 4 or z - z_iso, pressure subsets, listed "
           "below), added in quadrature. Agreement: sigma = sqrt(e_ours^2 + e_paper^2), e_paper the quoted error "
           "or the stated tolerance of a prediction without one (table below); |ours - paper| <= sigma is *yes*, "
           "<= 2 sigma *within 2 sigma*, else *no*.", ""]
    md += tx.tolerance_section()
    md += tx.components_section(outcomes, summ)
    md += tx.mode_rate_section(outcomes, summ)
    md += tx.scaling_section(outcomes, summ, alpha)
    md += tx.contacts_section(outcomes)
    md += tx.crossover_section(outcomes)
    md += ["## Analyses", "",
           md_table(("analysis", "status", "time (s)", "details"),
                     [(o.name, o.status, f"{o.seconds:.1f}", tx.details(o, alpha)) for o in outcomes.values()]), ""]
    notes = [(o.name, n) for o in outcomes.values() for n in o.notes]
    if notes:
        md += ["Warnings raised during the analyses:", ""] + [f"- {name}: {n}" for name, n in notes] + [""]
    variants = tx.variants_section(outcomes)
    if variants:
        md += ["## Systematic errors: the analysis variants", "",
               "Each exponent refitted for every combination of the config's `[analyses]` variant lists "
               f"(omega_max {list(opts['variants_omega_max'])}, s_max {list(opts['variants_s_max'])}, Delta z "
               f"{list(opts['variants_delta_z'])}, pressures {list(opts['variants_pressures'])}); the first row is "
               "the main analysis.", ""] + variants
    md += figures_and_parameters(figures, config)
    md += ["## Provenance", "",
           f"- study wall time: {wall_time:.1f} s on this machine" if wall_time is not None else
           "- study wall time: not recorded (report made separately from the run)",
           f"- analyses and figures of this report: {analysis_time:.1f} s",
           f"- report inputs SHA-256 `{digest}` (`report_inputs.json`)"]
    md += tx.provenance_lines({"gstar": gstar, "modes": modes, "dos": dos, "modes_prestress": prestress})
    md += config_block(config)

    return write_report_files(root, summ, md, digest=digest, figures=figures, seconds=analysis_time)
