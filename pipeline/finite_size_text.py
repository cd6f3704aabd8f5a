"""The text of the finite-size report (:mod:`pipeline.finite_size_report`): its tables and sections.

Every function here reads the results of :mod:`pipeline.analysis.finite_size` (per size, the
extrapolations, the collapse, the plain answers, the analyses of issue 23) and returns markdown.
"""

from __future__ import annotations

import math

from pipeline.analyses import ANALYSES
from pipeline.analysis import contacts as ct
from pipeline.analysis import finite_size as fs
from pipeline.analysis.gstar import paired_difference
from pipeline.analysis.stats import NAN_ESTIMATE
from pipeline.config import size_packings
from pipeline.reporting import md_table
from pipeline.storage import provenance

__all__ = ["LABELS", "fmt_estimate", "storage_minus_loss", "size_table", "extrapolation_table", "collapse_section",
           "answers_section", "paper_paragraph", "limit_meaning_section", "components_sizes_section",
           "referee_sections", "head_sections", "analyses_section", "provenance_section"]


#: Labels of the quantities in the tables.
LABELS = {
    "mu": "mu (G* collapse in Delta z)", "lambda": "lambda (G* collapse in Delta z)",
    "lambda_prime": "lambda' (D(s) collapse in Delta z)", "Delta_prime": "Delta' (D(s) collapse)",
    "delta_z_pressure_exponent": "x of Delta z ~ (p/k)^x", "mu_sqrtp": "mu in (p/k)^(1/2)",
    "lambda_sqrtp": "lambda in (p/k)^(1/2)", "lambda_prime_sqrtp": "lambda' in (p/k)^(1/2)",
    "mu_storage": "mu of G' alone", "lambda_storage": "lambda of G' alone", "mu_loss": "mu of G'' alone",
    "lambda_loss": "lambda of G'' alone",
}


def fmt_estimate(est, digits=3):
    """``value ± error (stat s, syst y)`` of an Estimate, ``—`` when it is NaN."""
    if not math.isfinite(est.value):
        return "—"
    text = f"{est.value:.{digits}g}"
    if math.isfinite(est.error):
        text += f" ± {est.error:.2g}"
    st, sy = est.error_statistical, est.error_systematic
    if math.isfinite(st) or math.isfinite(sy):
        text += f" (stat {st:.2g}, syst {sy:.2g})" if math.isfinite(st) else f" (syst {sy:.2g}; no bootstrap)"
    return text


def storage_minus_loss(r):
    """lambda(G') - lambda(G'') of one size from the shared resamples, or None."""
    st, lo = r.results.get("collapse_storage"), r.results.get("collapse_loss")
    return None if st is None or lo is None else paired_difference(st, lo)


def size_table(sizes, per_size, extrapolations):
    """The table of the exponents per size with their x_inf."""
    rows = []
    for q in fs.QUANTITIES:
        cells = []
        for n in sizes:
            r = per_size[n]
            e = r.estimate(q)
            cells.append(fmt_estimate(e) if math.isfinite(e.value) else f"failed: {r.reason(q)}")
        ex = extrapolations[q]
        lim = fmt_estimate(ex.value) + ("" if not math.isfinite(ex.value.value) else
                                f" ({ex.label})" if ex.largest_size_value else
                                "" if ex.decided else " (not decided)")
        rows.append((LABELS[q], *cells, lim))
    return md_table(("quantity", *[f"N = {n}" for n in sizes], "x_inf of x(N) = x_inf + a/N"), rows)


def extrapolation_table(extrapolations):
    """The table of the extrapolations N -> infinity: forms, weights, drift, sizes left out."""
    rows = []
    for q, ex in extrapolations.items():
        forms = "; ".join(f"omega = {f.omega:g}: {f.limit.value:.3f} ± {f.limit.error:.2g}, a = "
                          f"{f.amplitude.value:.3g} ± {f.amplitude.error:.2g}, chi2 = {f.chi2:.3g}/{f.dof}"
                          + (f" (p = {f.p_value:.2g})" if math.isfinite(f.p_value) else "") for f in ex.forms)
        excl = "; ".join(f"N = {n}: {r}" for n, r in ex.excluded.items())
        weights = ", ".join(f"N = {n}: {w:.2f}" for n, w in ex.weights.items())
        rows.append((LABELS[q], fmt_estimate(ex.value) + (f" — {ex.label}" if ex.forms else ""),
                     "yes" if ex.decided else f"no: {ex.reason}",
                     ("drifts" if ex.drifts else "no significant drift") if ex.forms else "—",
                     weights or "—", forms or "—", excl or "none"))
    return md_table(("quantity", "x_inf (main form; syst = spread of the forms)", "decided?",
                      "drift with N (main-form a, 2 sigma)", "weight of each size in x_inf", "forms",
                      "sizes left out"), rows)


def collapse_section(c, reason):
    """Markdown: the finite-size collapse N Delta z against p N^2 (or why it failed)."""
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
           f"{c.n_slope_points} points, chi2/dof = {c.slope_chi2_reduced:.3g}): **{fmt_estimate(c.slope)}** "
           f"(GLN: 1/2; stat: bootstrap over packings; syst: fit windows and the Delta z definition)", ""]
    if c.variants is not None:
        rows = [(lab + (" (main)" if i == 0 else ""), f"{c.variants.values['slope'][i]:.4f}"
                 if math.isfinite(c.variants.values['slope'][i]) else "—", c.variants.reasons[i] or "")
                for i, lab in enumerate(c.variants.labels)]
        md += ["Slope over the variants:", "", md_table(("variant", "slope", "failure"), rows), ""]
    return md


def answers_section(answers, config=None):
    """Markdown: the plain answers from the extrapolations."""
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


def paper_paragraph(paper, per_size, extrapolations, collapse):
    """Markdown: the sizes' numbers against the paper's N = 1024 ones (none without ``paper``)."""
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


def limit_meaning_section(sizes, per_size, extrapolations):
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


def components_sizes_section(sizes, per_size):
    """Markdown: lambda of G' and G'' alone against the joint lambda, per size."""
    rows = []
    for n in sizes:
        r = per_size[n]
        d = storage_minus_loss(r)
        cells = [fmt_estimate(r.estimate(q)) for q in ("lambda", "lambda_storage", "lambda_loss")]
        verdict = "—" if d is None or not math.isfinite(d.error) else (
            f"{abs(d.value) / d.error:.1f} sigma: " + ("differ" if abs(d.value) > 2 * d.error else "agree"))
        rows.append((f"N = {n}", *cells, fmt_estimate(d) if d is not None else "—", verdict))
    return ["## G' and G'' separately, per size", "",
            md_table(("size", "lambda (joint)", "lambda (G' alone)", "lambda (G'' alone)",
                      "lambda(G') - lambda(G'')", "G' against G''"), rows), "",
            "The difference is bootstrapped over the resamples both fits share. Where G' and G'' differ beyond two "
            "errors, one (mu, lambda) does not describe both at that size.", ""]


def referee_sections(referee):
    """Markdown: Delta z(N) at fixed pressure, the GLN exponent b and the contact rules per size."""
    md = []
    d, why = referee["delta_z_n"]
    if d is not None:
        rows = []
        for p, ex in d.per_pressure.items():
            f = ex.forms[0] if ex.forms else None
            rows.append((f"{p:g}", "low" if p <= d.split else "high", fmt_estimate(ex.value),
                         fmt_estimate(ex.drift) if f else "—", f"{f.chi2:.3g}/{f.dof}" if f else "—",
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
           (f"The best collapse N Delta z = F(p N^b) ({b.definition}) has b = {fmt_estimate(b.b)} "
            f"(Houdayer-Hartmann S = {b.quality:.3g}; S = {b.quality_at_2:.3g} at GLN's b = 2; bootstrap over "
            "packings). "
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


def _dos_source_note(s, r):
    """Where the D(s) of size ``s`` comes from (its result ``r``)."""
    d = r.results.get("dos")
    if s.spectrum is None:
        return "no D(s) data"
    if d is None:
        return f"{s.spectrum_name}: failed"
    return {"eigenrates": "eigenrates of modes.nc (bootstrap over packings)",
            "packing counts": "per-packing bin counts of dos.nc (bootstrap over packings)",
            "pressure counts": "per-pressure bin counts of dos.nc (no per-packing counts: no bootstrap, "
                               "statistical error not available)"}.get(d.source, d.source)


def head_sections(config, root, inputs, per_size, extrapolations, n_bootstrap):
    """Markdown: the title, the sizes, the exponents per size and the extrapolation N -> infinity."""
    sizes = [s.n for s in inputs]
    opts = config.analyses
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
    md += ["## The exponents per size", "", size_table(sizes, per_size, extrapolations), "",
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
           "and the limits' errors conservative.", "", extrapolation_table(extrapolations), ""]
    return md


def analyses_section(config, sizes, per_size, collapse, collapse_reason, t_fss):
    """Markdown: every analysis of every size, its status, time and reason."""
    opts = config.analyses
    md = []
    md += ["## Analyses", ""]
    rows = [(f"N = {n}", a, "ok" if per_size[n].results.get(a) is not None else
             "not run" if per_size[n].failures.get(a) == "not run" else "failed",
             f"{per_size[n].seconds.get(a, 0.0):.1f}", per_size[n].failures.get(a) or "")
            for n in sizes for a in fs.SIZE_ANALYSES]
    rows.append(("all sizes", "finite_size_collapse", "ok" if collapse is not None else "failed", f"{t_fss:.1f}",
                 collapse_reason))
    md += [md_table(("size", "analysis", "status", "time (s)", "reason"), rows), ""]
    other = [a for a in opts.run if a not in {ANALYSES[name].switch for name in fs.SIZE_ANALYSES}]
    if other:
        md += [f"Not part of a finite-size report: {', '.join(other)} of `[analyses] run` (the single-size "
               "report of one size's study gives them: `pipeline.report.write_report(size_config(config, n))`).", ""]
    return md


def provenance_section(inputs, study_time, size_times, analysis_time, workers, digest, costs):
    """Markdown: the wall times, the inputs hash, the versions and commits, the tasks' recorded costs."""
    md = []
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
    if costs:
        md += ["", "Cost of the study's tasks as each task file records it (seconds of one task summed; wall "
               "time of the study is less with parallel workers):", "",
               md_table(("size", "task kind", "tasks", "wall s", "CPU s"), costs)]
    return md
