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

Conventions of :mod:`pipeline.report`: files written atomically
(:func:`pipeline.storage.atomic_path`); the report of unchanged inputs is not
recomputed (a SHA-256 of the config, the bootstrap settings, every size's
datasets and the analysis code, kept in ``report_inputs.json``); a report is
never replaced by one with fewer numbers (:class:`~pipeline.errors.InputError`
naming what would be lost, unless ``force``).
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from threadpoolctl import threadpool_limits

from pipeline import figures as fg
from pipeline.analysis import contacts as ct
from pipeline.analysis import finite_size as fs
from pipeline.analysis.gstar import paired_difference
from pipeline.analysis.stats import NAN_ESTIMATE
from pipeline.config import multi_size, size_config, size_packings, study_sizes
from pipeline.errors import InputError, JamrheoError
from pipeline.reporting import (
    code_files,
    dataset_digest,
    draw_figure,
    md_table,
    open_merged,
    parameter_rows,
    write_report_files,
)
from pipeline.storage import provenance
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

#: Labels of the quantities in the tables.
LABELS = {
    "mu": "mu (G* collapse in Delta z)", "lambda": "lambda (G* collapse in Delta z)",
    "lambda_prime": "lambda' (D(s) collapse in Delta z)", "Delta_prime": "Delta' (D(s) collapse)",
    "delta_z_pressure_exponent": "x of Delta z ~ (p/k)^x", "mu_sqrtp": "mu in (p/k)^(1/2)",
    "lambda_sqrtp": "lambda in (p/k)^(1/2)", "lambda_prime_sqrtp": "lambda' in (p/k)^(1/2)",
    "mu_storage": "mu of G' alone", "lambda_storage": "lambda of G' alone", "mu_loss": "mu of G'' alone",
    "lambda_loss": "lambda of G'' alone",
}

#: The ``[analyses] run`` name that turns each analysis of a size on (the others of the list, e.g. the beta
#: sweep or G_r(t), belong to the single-size report and are not part of this one).
_CONFIG_NAME = {"delta_z": "collapse", "collapse": "collapse", "collapse_sqrtp": "collapse", "dos": "dos",
                "dos_sqrtp": "dos", "collapse_storage": "collapse", "collapse_loss": "collapse"}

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


def _storage_minus_loss(r):
    """lambda(G') - lambda(G'') of one size from the shared resamples, or None."""
    st, lo = r.results.get("collapse_storage"), r.results.get("collapse_loss")
    return None if st is None or lo is None else paired_difference(st, lo)


def finite_size_summary(sizes, per_size, extrapolations, collapse, collapse_reason, answers, extra=None) -> dict:
    """The content of ``summary.json`` (module docstring); NaN as null with a ``"failed"`` reason."""
    by_size = {}
    for n in sizes:
        r = per_size[n]
        by_size[str(n)] = {q: _entry(r.estimate(q), r.reason(q)) for q in fs.QUANTITIES}
        for q, (boot, jack) in r.jackknife.items():   # both errors; the larger is the statistical one
            by_size[str(n)][q].update(error_bootstrap=_number(boot), error_jackknife=_number(jack))
        diff = _storage_minus_loss(r)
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
    lost = [k for k, had in _values(old).items() if had and not _values(new).get(k, False)]
    if lost:
        raise InputError(f"refusing to replace {Path(root) / 'report.md'} with a report that has less: "
                         f"{len(lost)} of its numbers would be lost ({', '.join(lost[:6])}"
                         f"{', ...' if len(lost) > 6 else ''}). Restore the missing data, or move the old report "
                         "away, or force it (--force) to write a partial one")


# --------------------------------------------------------------------------- the text

def _fmt(est, digits=3):
    if not math.isfinite(est.value):
        return "—"
    text = f"{est.value:.{digits}g}"
    if math.isfinite(est.error):
        text += f" ± {est.error:.2g}"
    st, sy = est.error_statistical, est.error_systematic
    if math.isfinite(st) or math.isfinite(sy):
        text += f" (stat {st:.2g}, syst {sy:.2g})" if math.isfinite(st) else f" (syst {sy:.2g}; no bootstrap)"
    return text


def _size_table(sizes, per_size, extrapolations):
    rows = []
    for q in fs.QUANTITIES:
        cells = []
        for n in sizes:
            r = per_size[n]
            e = r.estimate(q)
            cells.append(_fmt(e) if math.isfinite(e.value) else f"failed: {r.reason(q)}")
        ex = extrapolations[q]
        lim = _fmt(ex.value) + ("" if not math.isfinite(ex.value.value) else
                                f" ({ex.label})" if ex.largest_size_value else
                                "" if ex.decided else " (not decided)")
        rows.append((LABELS[q], *cells, lim))
    return md_table(("quantity", *[f"N = {n}" for n in sizes], "x_inf of x(N) = x_inf + a/N"), rows)


def _extrapolation_table(extrapolations):
    rows = []
    for q, ex in extrapolations.items():
        forms = "; ".join(f"omega = {f.omega:g}: {f.limit.value:.3f} ± {f.limit.error:.2g}, a = "
                          f"{f.amplitude.value:.3g} ± {f.amplitude.error:.2g}, chi2 = {f.chi2:.3g}/{f.dof}"
                          + (f" (p = {f.p_value:.2g})" if math.isfinite(f.p_value) else "") for f in ex.forms)
        excl = "; ".join(f"N = {n}: {r}" for n, r in ex.excluded.items())
        weights = ", ".join(f"N = {n}: {w:.2f}" for n, w in ex.weights.items())
        rows.append((LABELS[q], _fmt(ex.value) + (f" — {ex.label}" if ex.forms else ""),
                     "yes" if ex.decided else f"no: {ex.reason}",
                     ("drifts" if ex.drifts else "no significant drift") if ex.forms else "—",
                     weights or "—", forms or "—", excl or "none"))
    return md_table(("quantity", "x_inf (main form; syst = spread of the forms)", "decided?",
                      "drift with N (main-form a, 2 sigma)", "weight of each size in x_inf", "forms",
                      "sizes left out"), rows)


def _collapse_section(c, reason):
    md = ["## The finite-size collapse N Delta z against p N^2", ""]
    if c is None:
        return md + [f"Failed: {reason}.", ""]
    md += [f"Goodrich, Liu and Nagel (PRL 109, 095704 (2012)): N Delta z = F(p N^2), F ~ constant for p N^2 << 1 "
           f"and F ~ (p N^2)^(1/2) for p N^2 >> 1, with Delta z = {c.definition} (z_iso = 4 - 2/N', "
           "`pipeline.packing.z_isostatic`; N the nominal size).", "",
           f"- sizes: {', '.join(f'N = {n}' for n in c.sizes)}"
           + ("" if not c.failed else "; left out: " + "; ".join(f"N = {n}: {r}" for n, r in c.failed.items())),
           f"- do the sizes collapse? **{'yes' if c.collapses else 'no'}**: the curves deviate by "
           f"{c.dex_spread:.3g} decades (rms between sizes where they overlap; tolerance {c.tolerance:g} "
           f"decades); without the scaling (Delta z against p) they deviate by {c.raw_dex_spread:.3g} decades. "
           f"Houdayer-Hartmann S = {c.quality:.3g} over {c.n_terms} overlapping points (it grows with the "
           "sample size for any collapse that is not exact, so the verdict uses the spread)",
           f"- large-p N^2 slope of N Delta z against p N^2 (p N^2 >= {c.slope_window[0]:g}, "
           f"{c.n_slope_points} points, chi2/dof = {c.slope_chi2_reduced:.3g}): **{_fmt(c.slope)}** "
           f"(GLN: 1/2; stat: bootstrap over packings; syst: fit windows and the Delta z definition)", ""]
    if c.variants is not None:
        rows = [(lab + (" (main)" if i == 0 else ""), f"{c.variants.values['slope'][i]:.4f}"
                 if math.isfinite(c.variants.values['slope'][i]) else "—", c.variants.reasons[i] or "")
                for i, lab in enumerate(c.variants.labels)]
        md += ["Slope over the variants:", "", md_table(("variant", "slope", "failure"), rows), ""]
    return md


def _answers_section(answers, config=None):
    md = ["## Plain answers", "",
          f"From the extrapolations N -> infinity alone. *no*: the limit lies more than {fs.ANSWER_SIGMA:g} "
          f"standard errors from the target; *yes*: within {fs.ANSWER_SIGMA:g} errors and the error is at most "
          f"{fs.ANSWER_RESOLUTION:g} (the precision of the paper's exponents); otherwise *not decided*, as is "
          f"every limit whose extrapolation is not decided (bad main fit, p < {fs.BAD_FIT_P:g}, or forms "
          f"disagreeing by more than {fs.FORMS_AGREE_SIGMA:g} sigma).", ""]
    md += [f"- **{a.question}** {a.statement}" for a in answers]
    pressures = sorted(config.ensemble.pressures) if config is not None else None
    if pressures:
        # the limit is in N at the study's pressures: an effective exponent set by corrections to
        # scaling in p (Delta z = a p^(1/2) + b p + ...) is not removed by it
        md += ["", f"These limits are taken in N at the study's pressures (p/k = {pressures[0]:g} to "
                   f"{pressures[-1]:g}); they do not extrapolate in p. An exponent in Delta z can differ from "
                   f"its value in (p/k)^(1/2) in the limit N -> infinity if Delta z(p) has corrections to "
                   f"scaling in p over that range (an effective exponent above 1/2), which only lower "
                   f"pressures at large N can separate from the asymptotic law."]
    return md + [""]


def _paper_paragraph(paper, per_size, extrapolations, collapse):
    if not paper:
        return []
    parts = []
    for q in ("mu", "lambda", "lambda_prime", "Delta_prime", "delta_z_pressure_exponent"):
        if q not in paper:
            continue
        pv, pe, ptext = paper[q][0], paper[q][1], paper[q][2]
        at = per_size.get(1024)
        here = at.estimate(q) if at is not None else NAN_ESTIMATE
        ex = extrapolations[q]
        s = f"{LABELS[q]}: paper {ptext}"
        if math.isfinite(here.value):
            z = abs(here.value - pv) / math.hypot(here.error, pe) if math.isfinite(here.error) else float("nan")
            s += f"; this study at N = 1024 {here.value:.3f} ± {here.error:.2g} ({z:.1f} sigma from the paper)"
        if math.isfinite(ex.value.value):
            z = abs(ex.value.value - pv) / math.hypot(ex.value.error, pe)
            s += (f"; N -> infinity {ex.value.value:.3f} ± {ex.value.error:.2g} ({z:.1f} sigma from the paper"
                  + ("" if ex.decided else "; extrapolation not decided") + ")")
        parts.append(s)
    text = ("The paper measured at N = 1024 only. " + ". ".join(parts) + ". " if parts else "")
    if collapse is not None:
        text += (f"The paper's scaling variable assumes Delta z ~ p^(1/2); the finite-size collapse gives the "
                 f"large-p N^2 slope {collapse.slope.value:.3f} ± {collapse.slope.error:.2g}, so a Delta z(p) "
                 "exponent that differs from 1/2 at one size is "
                 + ("a finite-size effect where the sizes collapse" if collapse.collapses else
                    "not explained by GLN finite-size scaling alone (the sizes do not collapse)") + ".")
    return ["## Relation to the paper's N = 1024 numbers", "", text, ""]


def _figures(inputs, per_size, extrapolations, collapse, fig_dir):
    out = []
    figure = functools.partial(draw_figure, out, fig_dir)

    dzs = {n: r.results.get("delta_z") for n, r in per_size.items()}
    figure("delta_z_sizes.png", "Delta z against p per size", lambda: fg.plot_delta_z_sizes(dzs),
           "Ensemble-mean Delta z (z - 4) against p/k for every size, with each size's fitted power law "
           "(slopes in the legend) and, dashed, p^(1/2).")
    if collapse is not None:
        figure("finite_size_collapse.png", "N Delta z against p N^2", lambda: fg.plot_finite_size_collapse(collapse),
               f"The finite-size collapse of Goodrich, Liu and Nagel: N Delta z ({collapse.definition}) against "
               f"p N^2, one colour per size; solid: the power law fitted for p N^2 >= {collapse.slope_window[0]:g} "
               f"(slope {collapse.slope.value:.3f}); dashed: slope 1/2.")
    groups = (("exponents_delta_z.png", "The exponents in Delta z against N", ("mu", "lambda", "lambda_prime",
                                                                                "Delta_prime")),
              ("exponents_sqrtp.png", "The exponents in (p/k)^(1/2) and of Delta z(p) against N",
               ("mu_sqrtp", "lambda_sqrtp", "lambda_prime_sqrtp", "delta_z_pressure_exponent")))
    targets = {"mu": 1.0, "lambda": 2.0, "mu_sqrtp": 1.0, "lambda_sqrtp": 2.0, "lambda_prime": 2.0,
               "lambda_prime_sqrtp": 2.0, "Delta_prime": 0.5, "delta_z_pressure_exponent": 0.5}

    for fname, title, names in groups:
        def draw(names=names):
            axes = fg.new_axes(len(names), figsize=(4.6 * len(names), 4.0))
            for ax, q in zip(axes, names):
                fg.plot_extrapolation(extrapolations[q], target=targets[q], ax=ax)
            return axes[0].figure
        figure(fname, title, draw,
               "Each exponent against N^-1/2 with its total error, the fits x_inf + a "
               f"N^-omega (solid: omega = {fs.EXTRAPOLATION_OMEGA:g}, the main form; dashed: omega = "
               f"{', '.join(f'{w:g}' for w in fs.EXTRAPOLATION_OMEGA_VARIANTS)}) and the limit at N -> infinity "
               "(square); dotted: the mean-field values (2 for lambda and lambda', 1 for mu, 1/2 for Delta' and "
               "the Delta z(p) exponent), for orientation, not fitted.")
    with_g = [s for s in inputs if s.gstar is not None]
    if with_g:
        def draw_g():
            axes = fg.new_axes(len(with_g), figsize=(4.8 * len(with_g), 4.2))
            axes = axes if isinstance(axes, list) else [axes]
            for ax, s in zip(axes, with_g):
                c = per_size[s.n].results.get("collapse")
                mu, lam = (c.mu.value, c.lambda_.value) if c is not None else (1.05, 1.95)
                fg.plot_gstar_collapse(s.gstar, mu, lam, ax=ax)
                ax.set_title(f"N = {s.n}: " + (f"mu = {mu:.3g}, lambda = {lam:.3g}" if c is not None else
                                               "fit failed; the paper's mu, lambda"), fontsize=9)
            return axes[0].figure
        figure("gstar_collapse_sizes.png", "The G* collapse per size", draw_g,
               "(G*/k)/Delta z^mu against omega tau0/Delta z^lambda (omega tau0 < 0.3) at each size with that "
               "size's fitted exponents (open: G', filled: G''); a size whose fit failed is drawn with the paper's "
               "mu = 1.05, lambda = 1.95 and says so.")
    with_d = [(n, r.results.get("dos")) for n, r in per_size.items() if r.results.get("dos") is not None]
    if with_d:
        def draw_d():
            axes = fg.new_axes(len(with_d), figsize=(4.8 * len(with_d), 4.2))
            axes = axes if isinstance(axes, list) else [axes]
            for ax, (n, d) in zip(axes, with_d):
                fg.plot_dos_collapse(d.dos, d.Delta_prime.value, d.lambda_prime.value, s_max=d.s_max, ax=ax)
                ax.set_title(f"N = {n}: Delta' = {d.Delta_prime.value:.3g}, lambda' = {d.lambda_prime.value:.3g}",
                             fontsize=9)
            return axes[0].figure
        figure("dos_collapse_sizes.png", "The D(s) collapse per size", draw_d,
               "s^Delta' D(s) against s/Delta z^lambda' at each size with that size's fitted exponents "
               "(from the eigenrates or from the bin counts of dos.nc).")
    return out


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


def _limit_meaning_section(sizes, per_size, extrapolations):
    """Markdown: what the x_inf column is (weights, resolved drift) and the jackknife errors (issue 23 item 3)."""
    dominated = [q for q, ex in extrapolations.items() if ex.forms and ex.largest_size_value]
    md = ["## What the x_inf column is", "",
          f"x_inf = sum_N c_N x(N) is a weighted sum of the sizes' values (the weights c_N of the main form, in the "
          f"extrapolation table, sum to one). Where the largest size carries more than "
          f"{fs.LARGEST_SIZE_WEIGHT:.0%} of the weight, or no drift a is resolved (|a| <= 2 errors), the number is "
          f"called the N = {max(sizes)} value, no resolved drift, and not a limit; the extrapolation is then not "
          f"decided. This applies to {len(dominated)} of {len(extrapolations)} quantities"
          + (f" ({', '.join(dominated)})" if dominated else "") + ". The sizes' errors include their systematic "
          "parts, which are correlated between sizes, so chi2 is small and does not test the 1/N form.", ""]
    rows = []
    for n in sizes:
        for q, (boot, jack) in per_size[n].jackknife.items():
            rows.append((f"N = {n}", LABELS[q], f"{boot:.2g}" if math.isfinite(boot) else "—",
                         f"{jack:.2g}" if math.isfinite(jack) else "—",
                         "jackknife" if math.isfinite(jack) and not jack <= boot else "bootstrap"))
    if rows:
        md += [f"Sizes with at most {fs.JACKKNIFE_MAX_PACKINGS} packings per pressure have few distinct bootstrap "
               "resamples: their main fits are also jackknifed (each packing left out in turn, stratified by "
               "pressure), and the larger error is the statistical one used above.", "",
               md_table(("size", "quantity", "bootstrap error", "jackknife error", "used"), rows), ""]
    return md


def _components_sizes_section(sizes, per_size):
    rows = []
    for n in sizes:
        r = per_size[n]
        d = _storage_minus_loss(r)
        cells = [_fmt(r.estimate(q)) for q in ("lambda", "lambda_storage", "lambda_loss")]
        verdict = "—" if d is None or not math.isfinite(d.error) else (
            f"{abs(d.value) / d.error:.1f} sigma: " + ("differ" if abs(d.value) > 2 * d.error else "agree"))
        rows.append((f"N = {n}", *cells, _fmt(d) if d is not None else "—", verdict))
    return ["## G' and G'' separately, per size", "",
            md_table(("size", "lambda (joint)", "lambda (G' alone)", "lambda (G'' alone)",
                      "lambda(G') - lambda(G'')", "G' against G''"), rows), "",
            "The difference is bootstrapped over the resamples both fits share. Where G' and G'' differ beyond two "
            "errors, one (mu, lambda) does not describe both at that size.", ""]


def _referee_sections(referee):
    md = []
    d, why = referee["delta_z_n"]
    if d is not None:
        rows = []
        for p, ex in d.per_pressure.items():
            f = ex.forms[0] if ex.forms else None
            rows.append((f"{p:g}", "low" if p <= d.split else "high", _fmt(ex.value),
                         _fmt(ex.drift) if f else "—", f"{f.chi2:.3g}/{f.dof}" if f else "—",
                         ", ".join(f"{k}: {v:.2f}" for k, v in ex.weights.items()) or "—"))
        g = d.groups
        md += ["## Delta z(N) = Delta z_inf + a/N at fixed pressure", "",
               md_table(("p/k", "range", "Delta z_inf", "a", "chi2/dof", "weights"), rows), "",
               f"The 1/N form against the packings' scatter (statistical errors only), {d.definition}: at p <= "
               f"{d.split:g} chi2 = {g['low']['chi2']:.3g} for {g['low']['dof']} dof (p = {g['low']['p_value']:.2g}, "
               f"{g['low']['resolved_drifts']} resolved drifts); above it chi2 = {g['high']['chi2']:.3g} for "
               f"{g['high']['dof']} dof (p = {g['high']['p_value']:.2g}, {g['high']['resolved_drifts']} resolved "
               "drifts). A p-value below 0.01 rejects 1/N corrections in that range.", ""]
    else:
        md += ["## Delta z(N) at fixed pressure", "", f"Not computed: {why}.", ""]
    b, why = referee["best_b"]
    md += ["## The GLN exponent b", "",
           (f"The best collapse N Delta z = F(p N^b) ({b.definition}) has b = {_fmt(b.b)} (Houdayer-Hartmann S = "
            f"{b.quality:.3g}; S = {b.quality_at_2:.3g} at GLN's b = 2; bootstrap over packings). "
            + ("(no bootstrap error: b is not tested against 2)" if not b.b.error > 0 else
               "b = 2 lies within two errors." if abs(b.b.value - 2) <= 2 * b.b.error else
               f"b differs from 2 by {abs(b.b.value - 2) / b.b.error:.1f} errors.")
            if b is not None else f"Not computed: {why}."), ""]
    rows = []
    for n, (r, why) in referee["contacts"].items():
        if r is None:
            rows.append((f"N = {n}", "—", why))
            continue
        matched = sum(1 for m in r.matched.values() if m)
        rows.append((f"N = {n}", f"{100 * r.largest_change.value:.2g} % ({r.largest_change_at[0]}, p/k = "
                     f"{r.largest_change_at[1]:g})", f"{matched} of {len(r.matched)} sample packings reproduce "
                     "the dataset's Delta z and phi"))
    md += ["## What counts as a contact, per size", "",
           "Delta z of one packing per pressure (index 0, `packings_sample/`) recounted with contacts defined by "
           f"overlap > t <delta> (t in {list(ct.OVERLAP_THRESHOLDS)}) and force > f <f> (f in "
           f"{list(ct.FORCE_THRESHOLDS)}); the datasets' rule is overlap > 0 at force residual < 1e-10 "
           "(rattlers removed iteratively). The full table is in summary.json "
           "(`contact_threshold_sensitivity`).", "",
           md_table(("size", "largest relative change of Delta z", "check"), rows), ""]
    return md


def _referee_figures(inputs, per_size, fig_dir):
    out = []
    figure = functools.partial(draw_figure, out, fig_dir)

    dzs = {n: r.results.get("delta_z") for n, r in per_size.items() if r.results.get("delta_z") is not None}
    if dzs:
        figure("local_exponent_sizes.png", "The local exponent d ln Delta z / d ln p per size",
               lambda: fg.plot_local_exponent_sizes(dzs),
               "d ln Delta z / d ln p (Delta z = z - 4) between neighbouring pressures, at their geometric mean, for "
               "every size; dashed: 1/2. Where Delta z(p) is not a clean power law these, not a fitted x, are the "
               "result.")
    gstars = {s.n: s.gstar for s in inputs if s.gstar is not None}
    if gstars:
        figure("tau_star_sizes.png", "tau* and G0 against p per size", lambda: fg.plot_tau_star_sizes(gstars),
               "Left: tau* = <eta0>/<G0> against p/k; right: <G0> against p/k, every size. They need no Delta z "
               "and no collapse, so they stand when Delta z(p) is not a power law.")
    return out


def _dos_source_note(s, r):
    d = r.results.get("dos")
    if s.spectrum is None:
        return "no D(s) data"
    if d is None:
        return f"{s.spectrum_name}: failed"
    return {"eigenrates": "eigenrates of modes.nc (bootstrap over packings)",
            "packing counts": "per-packing bin counts of dos.nc (bootstrap over packings)",
            "pressure counts": "per-pressure bin counts of dos.nc (no per-packing counts: no bootstrap, "
                               "statistical error not available)"}.get(d.source, d.source)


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
        The paper's numbers, ``{name: (value, error, text, basis)}`` (:data:`pipeline.report.PAPER`, which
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
    cache_path, report_path, summary_path = root / "report_inputs.json", root / "report.md", root / "summary.json"
    if cache and cache_path.exists() and report_path.exists() and summary_path.exists():
        try:
            cached = json.loads(cache_path.read_text())
        except (OSError, ValueError):
            cached = {}
        if cached.get("hash") == digest and all((fig_dir / f).exists() for f in cached.get("figures", [])):
            logger.info("report of %s is up to date (inputs unchanged, %s): not recomputed", root, digest[:12])
            return report_path
    old = {}
    if not force and summary_path.exists():
        try:
            old = json.loads(summary_path.read_text())
        except (OSError, ValueError):
            old = {}
    if old:  # before any work: a size whose gstar.nc is gone would lose its numbers
        gone = {str(s.n) for s in inputs if s.gstar is None}
        _refuse_less(root, old, {**old, "by_size": {n: ({} if n in gone else rec)
                                                    for n, rec in (old.get("by_size") or {}).items()}})
    opts = config.analyses
    run = [a for a in fs.SIZE_ANALYSES if _CONFIG_NAME[a] in opts.run]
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
    figures = _figures(inputs, per_size, extrapolations, collapse, fig_dir)
    figures += _referee_figures(inputs, per_size, fig_dir)
    analysis_time = time.perf_counter() - t0

    size_times = {s.n: total_wall_time(size_config(config, s.n), results_root) for s in inputs}
    study_time = wall_time if wall_time is not None else total_wall_time(config, results_root)
    md = [f"# Finite-size study `{config.name}`", ""]
    if config.description:
        md += [config.description, ""]
    md += ["Beyond B. P. Tighe, *Critical viscoelastic response in jammed solids*, which measured at N = 1024: the "
           "same analyses at every size, their drift with N and their limit N -> infinity. Units k = tau0 = 1. "
           f"Datasets: `{root}/N<n>/{{gstar,dos,modes}}.nc`; numbers also in `summary.json`.", ""]
    md += ["## The sizes", "",
           md_table(("N", "packings per pressure", "pressures", "p N^2 range", "D(s) from", "analyses (s)"),
                     [(s.n, size_packings(config, s.n), len(config.ensemble.pressures),
                       f"{min(config.ensemble.pressures) * s.n**2:.3g} to "
                       f"{max(config.ensemble.pressures) * s.n**2:.3g}",
                       _dos_source_note(s, per_size[s.n]), f"{sum(per_size[s.n].seconds.values()):.1f}")
                      for s in inputs]), ""]
    md += ["## The exponents per size", "", _size_table(sizes, per_size, extrapolations), "",
           f"Errors: value ± total (stat = bootstrap standard deviation over packings, {n_bootstrap} replicates "
           "resampled within each pressure; syst = the largest deviation of an analysis variant from the main "
           f"value: omega_max {list(opts.variants_omega_max)}, s_max {list(opts.variants_s_max)}, Delta z "
           f"{list(opts.variants_delta_z)}, pressures {list(opts.variants_pressures)}), added in quadrature.", ""]
    md += ["## The extrapolation N -> infinity", "",
           f"Method: {extrapolations[fs.QUANTITIES[0]].method}. Why omega = {fs.EXTRAPOLATION_OMEGA:g}: with "
           "N Delta z = c0 + c1 (p N^2)^(1/2), Delta z = c1 p^(1/2) + c0/N, so at fixed pressures the corrections "
           "fall as 1/N; omega = 1/2 allows corrections of the scale of the fluctuations. The error of the limit "
           "is the main fit's (scaled by sqrt(chi2/dof) when that exceeds one) in quadrature with the spread "
           f"between the forms. Not decided: fewer than 3 sizes, a main fit with p < {fs.BAD_FIT_P:g}, or forms "
           f"disagreeing by more than {fs.FORMS_AGREE_SIGMA:g} combined standard errors. The sizes' errors "
           "include their systematic parts, which are correlated between sizes: the fits' chi2 is then small "
           "and the limits' errors conservative.", "", _extrapolation_table(extrapolations), ""]
    md += _limit_meaning_section(sizes, per_size, extrapolations)
    md += _components_sizes_section(sizes, per_size)
    md += _referee_sections(referee)
    md += _collapse_section(collapse, collapse_reason)
    md += _answers_section(answers, config)
    md += _paper_paragraph(paper, per_size, extrapolations, collapse)
    md += ["## Analyses", ""]
    rows = [(f"N = {n}", a, "ok" if per_size[n].results.get(a) is not None else
             "not run" if per_size[n].failures.get(a) == "not run" else "failed",
             f"{per_size[n].seconds.get(a, 0.0):.1f}", per_size[n].failures.get(a) or "")
            for n in sizes for a in fs.SIZE_ANALYSES]
    rows.append(("all sizes", "finite_size_collapse", "ok" if collapse is not None else "failed", f"{t_fss:.1f}",
                 collapse_reason))
    md += [md_table(("size", "analysis", "status", "time (s)", "reason"), rows), ""]
    other = [a for a in opts.run if a not in _CONFIG_NAME.values()]
    if other:
        md += [f"Not part of a finite-size report: {', '.join(other)} of `[analyses] run` (the single-size "
               "report of one size's study gives them: `pipeline.report.write_report(size_config(config, n))`).", ""]
    md += ["## Figures", ""]
    for fname, title, caption in figures:
        md += [f"### {title}", ""] + ([f"![{title}](figures/{fname})", ""] if fname else []) + [caption, ""]
    md += ["## Study parameters", "", md_table(("parameter", "value"), parameter_rows(config)), ""]
    md += ["## Provenance", "",
           f"- study wall time: {study_time:.1f} s on this machine" if study_time is not None else
           "- study wall time: not recorded in the study's run_log.jsonl",
           *(["- runs of single sizes (each size's own run_log.jsonl): " + ", ".join(
               f"N = {n}: {t:.1f} s" for n, t in size_times.items() if t is not None)]
             if any(t is not None for t in size_times.values()) else []),
           f"- analyses and figures of this report: {analysis_time:.1f} s ({workers} process"
           f"{'es' if workers > 1 else ''} for the sizes)",
           f"- report inputs SHA-256 `{digest}` (`report_inputs.json`)"]
    now = provenance()
    md += [f"- report generated {now['created']} by jamrheo {now['jamrheo_version']} at git commit "
           f"`{now['git_commit']}`"]
    for s in inputs:
        for name in ("gstar", "modes", "dos"):
            ds = getattr(s, name)
            md.append(f"- `N{s.n}/{name}.nc`: " + ("missing" if ds is None else ", ".join(
                f"{k} {ds.attrs[k]}" for k in ("jamrheo_version", "git_commit", "created", "dos_method")
                if k in ds.attrs)))
    costs = _task_costs(config, results_root)
    if costs:
        md += ["", "Cost of the study's tasks as each task file records it (seconds of one task summed; wall "
               "time of the study is less with parallel workers):", "",
               md_table(("size", "task kind", "tasks", "wall s", "CPU s"), costs)]
    md += ["", "Config:", "", "```toml", config.source.rstrip(), "```", ""]

    return write_report_files(root, summ, md, digest=digest, figures=figures, seconds=analysis_time)
