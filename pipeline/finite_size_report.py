"""The report of a finite-size study: ``report.md``, ``summary.json`` and figures over several sizes N.

A config with ``[ensemble] n_particles = [256, 1024, ...]`` is one study per
size (:func:`pipeline.config.size_config`, files in ``results/<study>/N<n>/``);
:func:`pipeline.report.write_report` hands it to
:func:`write_finite_size_report`, which reads every size's ``gstar.nc`` and
``modes.nc`` or ``dos.nc`` (bin counts where the modes were not computed), runs
the analyses of :mod:`pipeline.analysis.finite_size` and writes into
``results/<study>/``

* ``report.md``: the parameters and the wall time; per size the exponents mu,
  lambda (G* collapse), lambda', Delta' (D(s) collapse) and Delta z ~ p^x, in
  Delta z and in (p/k)^(1/2), each with its statistical (bootstrap over
  packings) and systematic (analysis variants) error; the extrapolation
  N -> infinity with its method, forms and whether it is decided; the
  finite-size collapse N Delta z against p N^2 (Goodrich, Liu and Nagel,
  PRL 109, 095704 (2012)); plain answers to "lambda -> 2?" and "mu -> 1?";
  a paragraph relating them to the paper's N = 1024 numbers; the figures; the
  analyses' status and times (a failed fit is shown as failed, with its
  reason);
* ``summary.json``: ``{"sizes": [...], "by_size": {"<N>": {name: {"value",
  "error", "error_statistical", "error_systematic"}}}, "extrapolated": {name:
  {"value", "error", "error_statistical", "error_systematic", "method",
  "decided", "reason", ...}}, "finite_size_collapse": {...}, "answers":
  {...}}`` with the names of :data:`pipeline.analysis.finite_size.QUANTITIES`;
  a number not computed is null with a ``"failed"`` reason;
* ``figures/*.png``.

The skeleton of :mod:`pipeline.report` (:mod:`pipeline.reporting`): files written atomically
(:func:`pipeline.storage.atomic_path`); the report of unchanged inputs is not
recomputed (a SHA-256 of the config, the bootstrap settings, every size's
datasets and the analysis code, kept in ``report_inputs.json``); a report is
never replaced by one with fewer numbers (:class:`~pipeline.errors.InputError`
naming what would be lost, unless ``force``). The analyses of one size are those
of :data:`pipeline.analyses.ANALYSES` marked ``per_size``, turned on by their
switch; the text is in :mod:`pipeline.finite_size_text`, the figures in
:mod:`pipeline.report_figures`.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from threadpoolctl import threadpool_limits

from pipeline import finite_size_text as tx
from pipeline.analyses import ANALYSES
from pipeline.analysis import contacts as ct
from pipeline.analysis import finite_size as fs
from pipeline.config import multi_size, size_config, study_sizes
from pipeline.errors import InputError, JamrheoError
from pipeline.finite_size_text import LABELS
from pipeline.report_figures import referee_figures, size_figures
from pipeline.reporting import (
    code_files,
    config_block,
    dataset_digest,
    figures_and_parameters,
    old_summary,
    open_merged,
    refuse_less,
    up_to_date,
    write_report_files,
)
from pipeline.study import task_times, total_wall_time
from pipeline.tasks import study_dir

logger = logging.getLogger(__name__)

__all__ = ["ANSWERS", "LABELS", "CODE_FILES", "SizeInputs", "finite_size_inputs_hash", "finite_size_summary",
           "write_finite_size_report"]


#: The plain questions: (quantity, target, question).
ANSWERS = (("lambda", 2.0, "lambda -> 2? (G* collapse in Delta z)"),
           ("mu", 1.0, "mu -> 1? (G* collapse in Delta z)"),
           ("lambda_sqrtp", 2.0, "lambda -> 2 in (p/k)^(1/2)?"),
           ("mu_sqrtp", 1.0, "mu -> 1 in (p/k)^(1/2)?"))


#: The source files whose content enters the report's input hash.
CODE_FILES = code_files(__file__)


class SizeInputs:
    """The datasets of one size: ``gstar`` and the D(s) source ``spectrum`` (modes.nc, else dos.nc), or None."""

    def __init__(self, n, directory, gstar, modes, dos):
        self.n, self.directory, self.gstar, self.modes, self.dos = int(n), Path(directory), gstar, modes, dos

    @property
    def spectrum(self):
        """``modes.nc`` when there is one (the eigenrates), else ``dos.nc`` (bin counts), else None."""
        return self.modes if self.modes is not None else self.dos

    @property
    def spectrum_name(self) -> str:
        """The file :attr:`spectrum` comes from (``"none"`` without one)."""
        return "modes.nc" if self.modes is not None else "dos.nc" if self.dos is not None else "none"


def finite_size_inputs_hash(config, inputs, *, n_bootstrap, seed) -> str:
    """SHA-256 of the config, the bootstrap settings, every size's datasets (data, not attributes) and the code."""
    h = hashlib.sha256()
    h.update(config.source.encode())
    h.update(f"bootstrap={n_bootstrap} seed={seed}".encode())
    for size in inputs:
        for name in ("gstar", "modes", "dos"):
            ds = getattr(size, name)
            h.update(f"N{size.n} {name} {ds is not None}".encode())
            if ds is not None:
                dataset_digest(ds, h)
    for path in CODE_FILES:
        h.update(path.read_bytes())
    return h.hexdigest()


# --------------------------------------------------------------------------- summary.json


def _number(x):
    return float(x) if x is not None and math.isfinite(float(x)) else None


def _entry(est, reason=""):
    rec = {"value": _number(est.value), "error": _number(est.error),
           "error_statistical": _number(est.error_statistical), "error_systematic": _number(est.error_systematic)}
    if rec["value"] is None:
        rec["failed"] = reason or "not computed"
    return rec


def finite_size_summary(sizes, per_size, extrapolations, collapse, collapse_reason, answers, extra=None) -> dict:
    """The content of ``summary.json`` (module docstring); NaN as null with a ``"failed"`` reason."""
    by_size = {}
    for n in sizes:
        r = per_size[n]
        by_size[str(n)] = {q: _entry(r.estimate(q), r.reason(q)) for q in fs.QUANTITIES}
        for q, (boot, jack) in r.jackknife.items():   # both errors; the larger is the statistical one
            by_size[str(n)][q].update(error_bootstrap=_number(boot), error_jackknife=_number(jack))
        diff = tx.storage_minus_loss(r)
        by_size[str(n)]["lambda_storage_minus_loss"] = (
            {"value": _number(diff.value), "error": _number(diff.error)} if diff is not None else
            {"value": None, "error": None, "failed": "a separate G' or G'' collapse failed"})
    extrapolated = {}
    for q, ex in extrapolations.items():
        rec = _entry(ex.value, ex.reason)
        rec.update(label=ex.label, weights={str(k): _number(v) for k, v in ex.weights.items()})
        rec.update(method=ex.method, decided=bool(ex.decided), reason=ex.reason, sizes=list(ex.sizes),
                   excluded={str(k): v for k, v in ex.excluded.items()},
                   forms=[{"omega": f.omega, "value": _number(f.limit.value), "error": _number(f.limit.error),
                           "amplitude": _number(f.amplitude.value), "amplitude_error": _number(f.amplitude.error),
                           "chi2": _number(f.chi2), "dof": f.dof, "p_value": _number(f.p_value)}
                          for f in ex.forms])
        extrapolated[q] = rec
    if collapse is not None:
        c = collapse
        fss = {"slope": _entry(c.slope), "slope_window_p_N2": [_number(c.slope_window[0]), _number(c.slope_window[1])],
               "dex_spread": _number(c.dex_spread), "unscaled_dex_spread": _number(c.raw_dex_spread),
               "houdayer_hartmann_S": _number(c.quality), "collapses": bool(c.collapses),
               "tolerance_decades": c.tolerance, "definition": c.definition, "sizes": list(c.sizes),
               "failed_sizes": {str(k): v for k, v in c.failed.items()}}
    else:
        fss = {"slope": {"value": None, "error": None, "failed": collapse_reason}, "failed": collapse_reason}
    for key, value in (extra or {}).items():
        if key == "best_b":
            fss["best_b"] = value
    out_extra = {k: v for k, v in (extra or {}).items() if k != "best_b"}
    return {"sizes": [int(n) for n in sizes], "by_size": by_size, "extrapolated": extrapolated,
            **out_extra, "finite_size_collapse": fss,
            "answers": {a.question: {"answer": a.answer, "statement": a.statement, "target": a.target,
                                     "quantity": a.name} for a in answers}}


def _values(summ) -> dict:
    """``{"by_size/<N>/<name>" or "extrapolated/<name>": has a value}`` of a summary (the "never less" check)."""
    out = {}
    for n, rec in (summ.get("by_size") or {}).items():
        for q, e in rec.items():
            out[f"by_size/{n}/{q}"] = isinstance(e, dict) and e.get("value") is not None
    for q, e in (summ.get("extrapolated") or {}).items():
        out[f"extrapolated/{q}"] = isinstance(e, dict) and e.get("value") is not None
    slope = (summ.get("finite_size_collapse") or {}).get("slope")
    out["finite_size_collapse/slope"] = isinstance(slope, dict) and slope.get("value") is not None
    return out


def _refuse_less(root, old, new):
    had = _values(new)
    refuse_less(root, [k for k, value in _values(old).items() if value and not had.get(k, False)])


# --------------------------------------------------------------------------- the analyses over all sizes


def _attempt_one(fn):
    try:
        return fn(), ""
    except JamrheoError as exc:
        logger.warning("finite-size report: %s", exc)
        return None, f"{type(exc).__name__}: {exc}"


def _referee_analyses(config, results_root, inputs, n_bootstrap, seed):
    """The analyses of issue 23 over all sizes: best GLN b, Delta z(N) at low/high p, the contact rules."""
    gstars = {s.n: s.gstar for s in inputs}
    # b: at most 30 bootstrap replicates (each a scalar search over the sizes' curves; its error needs no more)
    out = {"best_b": _attempt_one(lambda: fs.best_collapse_exponent(gstars, n_bootstrap=min(n_bootstrap, 30),
                                                                    seed=seed)),
           "delta_z_n": _attempt_one(lambda: fs.delta_z_size_dependence(gstars))}
    samples = ct.sample_packings(config, results_root, make=False)
    contacts = {}
    for s in inputs:
        packs = samples.get(s.n)
        if not packs or s.gstar is None:
            contacts[s.n] = (None, "no sample packings (results/<study>/packings_sample/)" if not packs else
                             "no gstar.nc")
            continue
        g = s.gstar.isel(beta=0) if "beta" in s.gstar.dims else s.gstar
        contacts[s.n] = _attempt_one(lambda packs=packs, g=g: ct.contact_threshold_sensitivity(
            {p: [pk] for p, pk in packs.items()}, dataset=g))
    out["contacts"] = contacts
    return out


def _referee_summary(referee) -> dict:
    out = {}
    b, why = referee["best_b"]
    out["best_b"] = ({**_entry(b.b), "houdayer_hartmann_S": _number(b.quality), "S_at_b_2": _number(b.quality_at_2),
                      "definition": b.definition} if b is not None else {"value": None, "error": None, "failed": why})
    d, why = referee["delta_z_n"]
    if d is not None:
        out["delta_z_one_over_n"] = {
            "definition": d.definition, "split_pressure": d.split,
            "groups": {k: {kk: (_number(vv) if isinstance(vv, float) else vv) for kk, vv in g.items()}
                       for k, g in d.groups.items()},
            "per_pressure": {f"{p:g}": {"value": _number(ex.value.value), "error": _number(ex.value.error),
                                        "amplitude": _number(ex.drift.value),
                                        "amplitude_error": _number(ex.drift.error),
                                        "chi2": _number(ex.forms[0].chi2) if ex.forms else None,
                                        "dof": ex.forms[0].dof if ex.forms else None,
                                        "weights": {str(k): _number(v) for k, v in ex.weights.items()}}
                             for p, ex in d.per_pressure.items()}}
    else:
        out["delta_z_one_over_n"] = {"value": None, "error": None, "failed": why}
    out["contact_threshold_sensitivity"] = {str(n): (r.as_summary() if r is not None else
                                                     {"value": None, "error": None, "failed": why})
                                            for n, (r, why) in referee["contacts"].items()}
    return out


def _task_costs(config, results_root):
    """Rows (N, kind, tasks, summed wall s, summed CPU s) of the finished tasks' recorded costs."""
    sums = {}
    for row in task_times(config, results_root):
        key = (int(row.get("n_particles", 0)), row["kind"])
        n, wall, cpu = sums.get(key, (0, 0.0, 0.0))
        sums[key] = (n + 1, wall + row["wall_time"], cpu + (row["cpu_time"] if math.isfinite(row["cpu_time"]) else 0))
    return [(f"N = {n}" if n else "?", kind, count, f"{wall:.1f}", f"{cpu:.1f}")
            for (n, kind), (count, wall, cpu) in sorted(sums.items())]


# --------------------------------------------------------------------------- the report


def _size_exponents(job):
    """:func:`pipeline.analysis.finite_size.size_exponents` of one size (a top-level function: process pools)."""
    gstar, spectrum, n, options = job
    logger.info("finite-size report: analysing N = %d", n)
    with threadpool_limits(limits=1):
        return fs.size_exponents(gstar, spectrum, n_particles=n, **options)


def write_finite_size_report(config, results_root="results", *, n_bootstrap=100, seed=0, wall_time=None,
                             force=False, cache=True, paper=None, workers=None) -> Path:
    """Analyse a finite-size study and write ``report.md``, ``summary.json`` and ``figures/*.png``.

    Parameters
    ----------
    config : StudyConfig
        A multi-size config (:func:`pipeline.config.multi_size`).
    results_root : path
        Each size's datasets are in ``results_root/<study>/N<n>/``; the report goes to ``results_root/<study>/``.
    n_bootstrap, seed : int
        Bootstrap replicates over packings of every fit, and the seed of their Generator.
    wall_time : float, optional
        The study's wall time (else the sum of the sizes' run logs).
    force, cache : bool
        As :func:`pipeline.report.write_report`.
    paper : dict, optional
        The paper's numbers, ``{name: (value, error, text, basis)}`` (:data:`pipeline.analyses.PAPER`, which
        :func:`~pipeline.report.write_report` passes): the paragraph relating the sizes to them.
    workers : int, optional
        Processes analysing the sizes in parallel (default: one per size, at most the CPU count; 1: in
        turn). The numbers do not depend on it (every size has its own seeded bootstrap).

    Returns
    -------
    pathlib.Path
        ``report.md``. Missing datasets and failing fits never raise: they are reported with their reason.

    Raises
    ------
    InputError
        ``config`` has one size, or the report would replace an existing one with less.
    """
    if not multi_size(config):
        raise InputError(f"study {config.name!r} has one size: its report is pipeline.report.write_report's")
    t0 = time.perf_counter()
    sizes = study_sizes(config)
    root = study_dir(config, results_root)
    fig_dir = root / "figures"
    inputs = []
    for n in sizes:
        d = study_dir(size_config(config, n), results_root)
        inputs.append(SizeInputs(n, d, *(open_merged(d / f"{name}.nc") for name in ("gstar", "modes", "dos"))))
    digest = finite_size_inputs_hash(config, inputs, n_bootstrap=n_bootstrap, seed=seed)
    if cache and (cached := up_to_date(root, digest)) is not None:
        return cached
    old = {} if force else old_summary(root)
    if old:  # before any work: a size whose gstar.nc is gone would lose its numbers
        gone = {str(s.n) for s in inputs if s.gstar is None}
        _refuse_less(root, old, {**old, "by_size": {n: ({} if n in gone else rec)
                                                    for n, rec in (old.get("by_size") or {}).items()}})
    opts = config.analyses
    run = [a for a in fs.SIZE_ANALYSES if ANALYSES[a].switch in opts.run]
    options = {"omega_max": opts.variants_omega_max, "s_max": opts.variants_s_max, "delta_z": opts.variants_delta_z,
               "pressures": opts.variants_pressures, "n_bootstrap": n_bootstrap, "seed": seed, "analyses": run}
    jobs = [(s.gstar, s.spectrum, s.n, options) for s in inputs]
    workers = min(len(jobs), os.cpu_count() or 1) if workers is None else max(1, int(workers))
    if workers > 1:   # the sizes are independent: one process each, the same numbers as in turn
        with ProcessPoolExecutor(max_workers=workers) as pool:
            per_size = dict(zip(sizes, pool.map(_size_exponents, jobs)))
    else:
        per_size = {s.n: _size_exponents(job) for s, job in zip(inputs, jobs)}
    t_fss = time.perf_counter()
    try:
        collapse, collapse_reason = fs.finite_size_collapse({s.n: s.gstar for s in inputs}, n_bootstrap=n_bootstrap,
                                                            seed=seed), ""
    except JamrheoError as exc:
        collapse, collapse_reason = None, f"{type(exc).__name__}: {exc}"
        logger.warning("finite-size collapse failed: %s", collapse_reason)
    t_fss = time.perf_counter() - t_fss
    extrapolations = {q: fs.extrapolate(q, {n: per_size[n].estimate(q) for n in sizes},
                                        reasons={n: per_size[n].reason(q) for n in sizes}) for q in fs.QUANTITIES}
    answers = [fs.plain_answer(extrapolations[q], target, question=question) for q, target, question in ANSWERS]
    referee = _referee_analyses(config, results_root, inputs, n_bootstrap, seed)
    summ = finite_size_summary(sizes, per_size, extrapolations, collapse, collapse_reason, answers,
                               extra=_referee_summary(referee))
    if old:
        _refuse_less(root, old, summ)
    figures = size_figures(inputs, per_size, extrapolations, collapse, fig_dir)
    figures += referee_figures(inputs, per_size, fig_dir)
    analysis_time = time.perf_counter() - t0

    size_times = {s.n: total_wall_time(size_config(config, s.n), results_root) for s in inputs}
    study_time = wall_time if wall_time is not None else total_wall_time(config, results_root)
    md = tx.head_sections(config, root, inputs, per_size, extrapolations, n_bootstrap)
    md += tx.limit_meaning_section(sizes, per_size, extrapolations)
    md += tx.components_sizes_section(sizes, per_size)
    md += tx.referee_sections(referee)
    md += tx.collapse_section(collapse, collapse_reason)
    md += tx.answers_section(answers, config)
    md += tx.paper_paragraph(paper, per_size, extrapolations, collapse)
    md += tx.analyses_section(config, sizes, per_size, collapse, collapse_reason, t_fss)
    md += figures_and_parameters(figures, config)
    md += tx.provenance_section(inputs, study_time, size_times, analysis_time, workers, digest,
                                _task_costs(config, results_root))
    md += config_block(config)

    return write_report_files(root, summ, md, digest=digest, figures=figures, seconds=analysis_time)
