"""The report of a critical-regime study (issue 24): ``report.md``, ``summary.json`` and figures.

A config with a ``[critical]`` table (``configs/critical.toml``) is reported here instead of by
:mod:`pipeline.report` / :mod:`pipeline.finite_size_report` (:func:`pipeline.cli` picks it). The report
is written **from the complete sizes only**: a size whose tasks are not all done
(:func:`pipeline.study.task_status`) is listed with its counts and left out of every number; with no
complete size the report is refused (:class:`~pipeline.errors.InputError`).

Per complete size N it runs the analyses of :mod:`pipeline.analysis.critical` (local exponents of
Delta z, G0 and tau*; the sliding one-decade window exponents; where D(s) ends) and the G* collapses of
G', G'' and both on the bulk pressures (p N^2 >= ``[critical] bulk_p_n2``,
:func:`pipeline.analysis.finite_size.size_exponents`); over all complete sizes the corrections-to-scaling
fit of Delta z (:func:`~pipeline.analysis.critical.delta_z_asymptotic`); then the three answers.

``summary.json``: ``{"sizes", "incomplete_sizes", "limits", "local_exponents": {N: {"pressure",
"delta_z", "G0", "tau_star", "error": {...}, ...}}, "delta_z_asymptotic": {"x_free", "correction": {"A",
"B", "w"}, "preferred", "evidence"}, "window_exponents": {N: [{"p_max", "p_min", "lambda_delta_z",
"mu_delta_z", "lambda_sqrtp", "mu_sqrtp", "x_delta_z", ...}]}, "bulk_collapse": {N: {...}},
"slowest_mode": {N: {...}}, "contact_rules": {N: ...}, "answers": {"x_to_half", "lambda_delta_z_to_2",
"mu_delta_z_to_1"}}``; every number as ``{"value", "error", "error_statistical", "error_systematic"}``,
NaN as null.

Conventions of the other reports (:mod:`pipeline.reporting`): files written atomically, an unchanged
report not recomputed (SHA-256 of the config, the bootstrap settings, the complete sizes' datasets and
the code in ``report_inputs.json``), and a report never replaced by one with fewer sizes unless ``force``.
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

import numpy as np
from scipy.stats import chi2 as chi2_distribution
from threadpoolctl import threadpool_limits

from pipeline import figures as fg
from pipeline.analysis import contacts as ct
from pipeline.analysis import critical as cr
from pipeline.analysis import finite_size as fs
from pipeline.analysis.gstar import paired_difference
from pipeline.analysis.stats import NAN_ESTIMATE, Estimate
from pipeline.config import size_config, size_packings, study_sizes
from pipeline.errors import InputError, JamrheoError
from pipeline.reporting import (
    code_files,
    dataset_digest,
    draw_figure,
    md_table,
    old_summary,
    open_merged,
    parameter_rows,
    refuse_less,
    up_to_date,
    write_report_files,
)
from pipeline.storage import provenance
from pipeline.study import task_status, task_times, total_wall_time
from pipeline.tasks import study_dir

logger = logging.getLogger(__name__)

__all__ = ["CODE_FILES", "QUESTIONS", "size_completeness", "critical_inputs_hash", "write_critical_report"]

#: The source files whose content enters the report's input hash.
CODE_FILES = code_files(__file__)
#: The three questions: key -> text.
QUESTIONS = {"x_to_half": "x -> 1/2? (Delta z ~ p^x as p -> 0 at the largest size)",
             "lambda_delta_z_to_2": "lambda -> 2 in Delta z? (G* collapse, lowest bulk window)",
             "mu_delta_z_to_1": "mu -> 1 in Delta z? (G* collapse, lowest bulk window)"}


def _last_run(config, results_root):
    """The last entry of the study's ``run_log.jsonl`` (None without one)."""
    path = study_dir(config, results_root) / "run_log.jsonl"
    try:
        lines = [line for line in path.read_text().splitlines() if line.strip()]
        return json.loads(lines[-1]) if lines else None
    except (OSError, ValueError):
        return None


def size_completeness(config, results_root="results") -> dict:
    """``{N: (complete, "done of total tasks")}``: a size is complete when none of its tasks is left to run.

    That is every task done, or, after a run that went through the whole queue (the last entry of
    ``run_log.jsonl`` not interrupted, its failed and blocked tasks as many as the tasks not done), the
    tasks not done are that run's failures (a packing that does not converge at its seed fails again):
    the size is complete with them missing, and says so.
    """
    status = task_status(config, results_root, per_size=True)
    counts = {}
    for n in study_sizes(config):
        rows = [v for (m, _), v in status.items() if m == n]
        counts[n] = (sum(d for d, _ in rows), sum(t for _, t in rows))
    left = sum(t - d for d, t in counts.values())
    last = _last_run(config, results_root)
    finished = (last is not None and not last.get("interrupted", True) and left > 0
                and int(last.get("failed", 0)) + int(last.get("blocked", 0)) == left)
    out = {}
    for n, (done, total) in counts.items():
        if total and done == total:
            out[n] = (True, f"{done} of {total} tasks done")
        elif total and finished:
            out[n] = (True, f"{done} of {total} tasks done; the other {total - done} failed in the last run, which "
                            "went through the whole queue")
        else:
            out[n] = (False, f"{done} of {total} tasks done")
    return out


def critical_inputs_hash(config, inputs, *, n_bootstrap, seed) -> str:
    """SHA-256 of the config, the bootstrap settings, the complete sizes' datasets (data only) and the code."""
    h = hashlib.sha256()
    h.update(config.source.encode())
    h.update(f"bootstrap={n_bootstrap} seed={seed}".encode())
    for n, (gstar, dos) in sorted(inputs.items()):
        for name, ds in (("gstar", gstar), ("dos", dos)):
            h.update(f"N{n} {name} {ds is not None}".encode())
            if ds is not None:
                dataset_digest(ds, h)
    for path in CODE_FILES:
        h.update(path.read_bytes())
    return h.hexdigest()


# --------------------------------------------------------------------------- the analyses of one size

def _attempt(fn):
    try:
        return fn(), ""
    except JamrheoError as exc:
        logger.warning("critical report: %s: %s", type(exc).__name__, exc)
        return None, f"{type(exc).__name__}: {exc}"


def _bulk_subset(ds, n, cut):
    if ds is None:
        return None
    keep = cr.bulk_pressures(ds["pressure"].values, n, cut)
    return ds.sel(pressure=list(keep)) if len(keep) >= 3 else None


def _size_job(job):
    """Every analysis of one size (a top-level function: process pools)."""
    n, gstar, dos, opts = job
    crit = opts["critical"]
    with threadpool_limits(limits=1):
        local = _attempt(lambda: cr.local_exponents(
            gstar, n_particles=n, definition=opts["delta_z"][0], variants_delta_z=opts["delta_z"][1:],
            n_bootstrap=opts["n_bootstrap"], seed=opts["seed"], bulk_p_n2=crit.bulk_p_n2))
        windows = _attempt(lambda: cr.window_exponents(
            gstar, n_particles=n, decades=crit.window_decades, start=crit.window_start, bulk_p_n2=crit.bulk_p_n2,
            omega_max=opts["omega_max"], delta_z=opts["delta_z"], n_bootstrap=opts["n_bootstrap"],
            seed=opts["seed"]))
        g_bulk, d_bulk = _bulk_subset(gstar, n, crit.bulk_p_n2), _bulk_subset(dos, n, crit.bulk_p_n2)
        if g_bulk is None:
            bulk = (None, f"fewer than 3 pressures with p N^2 >= {crit.bulk_p_n2:g} at N = {n}")
        else:
            bulk = (fs.size_exponents(g_bulk, d_bulk, n_particles=n, omega_max=opts["omega_max"],
                                      s_max=opts["s_max"], delta_z=opts["delta_z"], pressures=opts["pressures"],
                                      n_bootstrap=opts["n_bootstrap"], seed=opts["seed"]), "")
        cutoff = _attempt(lambda: cr.slowest_mode_cutoff(dos)) if dos is not None else (None, "no dos.nc")
        compared = {other: _attempt(functools.partial(
            cr.local_exponents, gstar, n_particles=n, definition=other, variants_delta_z=(),
            n_bootstrap=opts["n_bootstrap"], seed=opts["seed"], bulk_p_n2=crit.bulk_p_n2))
            for other in crit.compare_delta_z if other != opts["delta_z"][0]}
    return {"local": local, "windows": windows, "bulk": bulk, "cutoff": cutoff, "compared": compared}


# --------------------------------------------------------------------------- summary.json

def _num(x):
    try:
        x = float(x)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _est(e: Estimate, reason=""):
    rec = {"value": _num(e.value), "error": _num(e.error), "error_statistical": _num(e.error_statistical),
           "error_systematic": _num(e.error_systematic)}
    if rec["value"] is None:
        rec["failed"] = reason or "not computed"
    return rec


def _list(a):
    return [_num(v) for v in np.asarray(a, float)]


def _local_summary(le):
    return {"pressure": _list(le.pressure), "p_low": _list(le.p_low), "p_high": _list(le.p_high),
            "p_N2_low": _list(le.p_low * le.n_particles**2), "bulk": [bool(b) for b in le.bulk],
            **{q: _list(le.values[q]) for q in cr.LOCAL_QUANTITIES},
            "error": {**{q: _list(le.error[q]) for q in cr.LOCAL_QUANTITIES},
                      **{f"{q}_bootstrap": _list(le.error_bootstrap[q]) for q in cr.LOCAL_QUANTITIES},
                      **{f"{q}_jackknife": _list(le.error_jackknife[q]) for q in cr.LOCAL_QUANTITIES},
                      **{f"{q}_systematic": _list(le.error_systematic[q]) for q in cr.LOCAL_QUANTITIES}},
            "definition": le.definition, "packings": le.n_packings,
            "means": {"pressure": _list(le.pressures), **{q: _list(v) for q, v in le.means.items()},
                      "delta_z_error": _list(le.delta_z_error)},
            "what": "d ln y / d ln p between neighbouring pressures (p_low, p_high) at their geometric mean; "
                    "tau* = <eta0>/<G0>; error = sqrt(max(bootstrap, jackknife)^2 + systematic^2), systematic: the "
                    "other Delta z definitions (Delta z only)"}


def _asymptotic_summary(a):
    if a is None:
        return None
    c = a.correction
    corr = {k: _est(getattr(c, k), c.failed) for k in ("A", "B", "w")}
    corr.update(chi2=_num(c.chi2), dof=c.dof, aicc=_num(c.aicc), failed=c.failed or None)
    free = a.free
    dof_p = {"free": (free.chi2, free.dof), "correction": (c.chi2, c.dof)}
    evidence = {"criterion": a.criterion, "delta_aicc": _num(a.delta_aicc), "strength": a.strength,
                "akaike_weight_correction": _num(a.weight_correction),
                "bootstrap_fraction_preferring_correction": _num(a.bootstrap_correction_fraction),
                "n_points": int(a.points.sizes["point"]), "sizes": list(a.sizes), "bulk_p_n2": a.bulk_p_n2,
                "definition": a.definition,
                **{f"p_value_{k}": (_num(float(chi2_distribution.sf(chi2, dof))) if dof > 0 else None)
                   for k, (chi2, dof) in dof_p.items()},
                "variants": [{"variant": lab, "x_free": _num(a.variants.values["x_free"][i]),
                              "w": _num(a.variants.values["w"][i]), "preferred": a.variant_preferred[i],
                              "failed": a.variants.reasons[i] or None}
                             for i, lab in enumerate(a.variants.labels)] if a.variants is not None else []}
    return {"x_free": {**_est(free.x, free.failed), "chi2": _num(free.chi2), "dof": free.dof,
                       "aicc": _num(free.aicc)},
            "correction": corr, "preferred": a.preferred, "evidence": evidence}


def _window_summary(ws):
    keys = ("lambda_delta_z", "mu_delta_z", "lambda_sqrtp", "mu_sqrtp", "x_delta_z")
    return [{"p_max": w.p_max, "p_min": w.p_min, "pressures": list(w.pressures), "bulk": bool(w.bulk),
             **{k: _est(getattr(w, k), w.failed.get(k, "")) for k in keys}} for w in ws]


def _bulk_summary(r):
    out = {q: _est(r.estimate(q), r.reason(q)) for q in fs.QUANTITIES}
    st, lo = r.results.get("collapse_storage"), r.results.get("collapse_loss")
    diff = paired_difference(st, lo) if st is not None and lo is not None else NAN_ESTIMATE
    out["lambda_storage_minus_loss"] = _est(diff, "a separate G' or G'' collapse failed")
    return out


def _cutoff_summary(c):
    return {"pressure": _list(c["pressure"].values), "s_slowest_lower": _list(c["s_slowest_lower"].values),
            "s_slowest_upper": _list(c["s_slowest_upper"].values),
            "floor_below_slowest": [bool(v) for v in c["floor_below_slowest"].values], "s_floor": c.attrs["s_floor"]}


# --------------------------------------------------------------------------- the answers

def _answers(config, sizes, per_size, asym):
    """The three answers from the largest complete size (its lowest bulk window), with the caveats."""
    crit = config.critical
    n = max(sizes)
    ws = [w for w in (per_size[n]["windows"][0] or []) if w.bulk]

    def lowest(attr):
        """The lowest bulk window whose ``attr`` was fitted (a failed fit there leaves the next one up)."""
        ok = [w for w in ws if math.isfinite(getattr(w, attr).value)]
        return ok[-1] if ok else (ws[-1] if ws else None)

    k = size_packings(config, n)
    p_floor = crit.bulk_p_n2 / n**2
    p_lowest = min(config.ensemble.pressures)
    deeper = (f"pressures below {p_lowest:g} at N = {n} (its bulk reaches down to p = {p_floor:.2g}, p N^2 = "
              f"{crit.bulk_p_n2:g})" if p_floor < p_lowest / 2 else
              f"a larger N: at p = {p_lowest:g} the bulk needs N >= {math.sqrt(crit.bulk_p_n2 / p_lowest):.0f}, and "
              f"lower pressures N >= sqrt({crit.bulk_p_n2:g}/p)")
    def basis(low):
        return f"N = {n}, window {low.p_min:g} .. {low.p_max:g}" if low is not None else f"N = {n}: no bulk window"

    out = {}
    # x: the slope of Delta z over the lowest bulk window; the global fits may contradict it
    low = lowest("x_delta_z")
    x = low.x_delta_z if low is not None else NAN_ESTIMATE
    caveat = ""
    if asym is not None and math.isfinite(x.value) and x.error > 0:
        far = abs(x.value - 0.5) / x.error > fs.ANSWER_SIGMA
        free_far = (math.isfinite(asym.free.x.value) and asym.free.x.error > 0 and
                    abs(asym.free.x.value - 0.5) / asym.free.x.error > fs.ANSWER_SIGMA)
        if far and asym.preferred == "correction" and asym.strength != "none":
            caveat = (f"the slope at the lowest bulk window is above 1/2, but the corrections-to-scaling form "
                      f"(asymptotically 1/2) is preferred over the free power law (Delta AICc = "
                      f"{asym.delta_aicc:.3g}): x may reach 1/2 below the pressures measured")
        elif not far and asym.preferred == "free" and asym.strength != "none" and free_far:
            caveat = (f"the slope at the lowest bulk window is consistent with 1/2, but the free power law "
                      f"x = {asym.free.x.value:.4f} ± {asym.free.x.error:.2g} is preferred over the bulk points "
                      f"(Delta AICc = {asym.delta_aicc:.3g})")
    out["x_to_half"] = cr.critical_answer("x_to_half", x, question=QUESTIONS["x_to_half"],
                                          basis=f"slope of ln Delta z against ln p, {basis(low)}", n_packings=k,
                                          caveat=caveat, needs=deeper)
    for key, attr in (("lambda_delta_z_to_2", "lambda_delta_z"), ("mu_delta_z_to_1", "mu_delta_z")):
        low = lowest(attr)
        v = getattr(low, attr) if low is not None else NAN_ESTIMATE
        out[key] = cr.critical_answer(key, v, question=QUESTIONS[key],
                                      basis=f"G* collapse in Delta z, {basis(low)}", n_packings=k, needs=deeper)
    return out


# --------------------------------------------------------------------------- the text

def _fmt(e: Estimate, digits=3):
    if not math.isfinite(e.value):
        return "—"
    text = f"{e.value:.{digits}g}" + (f" ± {e.error:.2g}" if math.isfinite(e.error) else "")
    if math.isfinite(e.error_statistical) or math.isfinite(e.error_systematic):
        text += f" (stat {e.error_statistical:.2g}, syst {e.error_systematic:.2g})"
    return text


def _local_table(le):
    rows = []
    for i in range(le.pressure.size):
        cells = [f"{le.p_low[i]:.3g} .. {le.p_high[i]:.3g}", f"{le.p_low[i] * le.n_particles**2:.3g}",
                 "bulk" if le.bulk[i] else "finite-size"]
        cells += [_fmt(le.estimate(q, i)) for q in cr.LOCAL_QUANTITIES]
        rows.append(cells)
    return md_table(("pressures", "p N^2 (lower)", "regime", "x = d ln Delta z/d ln p", "d ln G0/d ln p",
                     "d ln tau*/d ln p"), rows)


def _window_table(ws):
    rows = [(f"{w.p_min:.3g} .. {w.p_max:.3g}", len(w.pressures), "bulk" if w.bulk else "finite-size",
             _fmt(w.lambda_delta_z), _fmt(w.mu_delta_z), _fmt(w.lambda_sqrtp), _fmt(w.mu_sqrtp), _fmt(w.x_delta_z),
             "; ".join(sorted(set(w.failed.values()))) or "") for w in ws]
    return md_table(("window p/k", "pressures", "regime", "lambda (Delta z)", "mu (Delta z)", "lambda (sqrt p)",
                     "mu (sqrt p)", "x of Delta z", "failed"), rows)


def _asymptotic_section(a, reason):
    md = ["## Delta z on the bulk points: corrections to scaling or a free exponent", ""]
    if a is None:
        return md + [f"Failed: {reason}.", ""]
    c, f = a.correction, a.free
    md += [f"Bulk points: every size and pressure with p N^2 >= {a.bulk_p_n2:g} ({a.points.sizes['point']} points, "
           f"N = {', '.join(map(str, a.sizes))}), Delta z = {a.definition}, ensemble means with their standard "
           "errors, pooled over the sizes.", "",
           f"- free power law Delta z = A p^x: **x = {_fmt(f.x, 4)}**, chi2 = {f.chi2:.3g} for {f.dof} degrees of "
           f"freedom, AICc = {f.aicc:.4g}" + (f" (failed: {f.failed})" if f.failed else ""),
           ("- corrections to scaling Delta z = A p^(1/2) (1 + B p^w): "
            + (f"**failed**: {c.failed}" if c.failed else
               f"A = {_fmt(c.A)}, B = {_fmt(c.B)}, w = {_fmt(c.w)}, chi2 = {c.chi2:.3g} for {c.dof} degrees of "
               f"freedom, AICc = {c.aicc:.4g}")),
           f"- criterion: {a.criterion}.",
           f"- **preferred: {a.preferred}** (Delta AICc = AICc(free) - AICc(correction) = {a.delta_aicc:.3g}, "
           f"evidence {a.strength}; Akaike weight of the correction {a.weight_correction:.2g}; "
           f"{a.bootstrap_correction_fraction:.0%} of {a.n_bootstrap} bootstrap replicates prefer the correction)", ""]
    if a.variants is not None:
        rows = [(lab + (" (main)" if i == 0 else ""), f"{a.variants.values['x_free'][i]:.4f}",
                 f"{a.variants.values['w'][i]:.3g}", a.variant_preferred[i], a.variants.reasons[i])
                for i, lab in enumerate(a.variants.labels)]
        md += ["The variants (their spread is the systematic error):", "",
               md_table(("variant", "x (free)", "w (correction)", "preferred", "failure"), rows), ""]
    return md


def _figures(sizes, per_size, inputs, asym, fig_dir):
    out = []
    figure = functools.partial(draw_figure, out, fig_dir)
    local = {n: per_size[n]["local"][0] for n in sizes if per_size[n]["local"][0] is not None}
    figure("local_exponents.png", "x(p) per size with the two fits",
           lambda: fg.plot_critical_local_exponents(local, asym),
           "x = d ln Delta z / d ln p between neighbouring pressures (filled: bulk, p N^2 >= the bulk cut; open: "
           "finite-size) with total errors; solid: the free power law's x, dash-dotted: the local exponent of "
           "the corrections-to-scaling form (when it did not fail), both fitted to the bulk points; dashed: 1/2.")
    windows = {n: per_size[n]["windows"][0] for n in sizes if per_size[n]["windows"][0]}
    figure("window_exponents.png", "Window exponents against p_min", lambda: fg.plot_window_exponents(windows),
           "lambda (left) and mu (right) of the G* collapse in one-decade windows of pressure, against the window's "
           "lowest pressure, per size; filled: in Delta z, open: in (p/k)^(1/2); small markers: windows reaching "
           "below the bulk cut. Dotted: the paper's 2 and 1, for orientation.")
    n = max(sizes)
    gstar, dos = inputs[n]
    ws = [w for w in (per_size[n]["windows"][0] or []) if w.bulk and math.isfinite(w.lambda_delta_z.value)]
    if gstar is not None:
        lowest = sorted(gstar["pressure"].values)[:3]
        mu, lam = (ws[-1].mu_delta_z.value, ws[-1].lambda_delta_z.value) if ws else (1.0, 2.0)
        figure("gstar_collapse_lowest.png", f"The G* collapse of the lowest three pressures at N = {n}",
               lambda: fg.plot_gstar_collapse(gstar.sel(pressure=lowest), mu, lam),
               f"(G*/k)/Delta z^mu against omega tau0/Delta z^lambda at p/k = {', '.join(f'{p:g}' for p in lowest)} "
               f"(N = {n}; open: G', filled: G''), with mu = {mu:.3g}, lambda = {lam:.3g} "
               + ("from the lowest bulk window." if ws else "(no bulk window fitted: the mean-field values)."))
    cut = per_size[n]["cutoff"][0]
    if dos is not None and cut is not None:
        lowest = sorted(dos["pressure"].values)[:3]
        figure("dos_cutoff.png", f"D(s) at the lowest pressures at N = {n}",
               lambda: fg.plot_dos_cutoff(dos.sel(pressure=lowest), cut.sel(pressure=lowest)),
               f"D(s) at p/k = {', '.join(f'{p:g}' for p in lowest)} (N = {n}); dotted: the lower edge of the lowest "
               f"non-empty bin of each pressure (the slowest mode lies in that bin); dashed: the bin floor "
               f"{cut.attrs['s_floor']:g}.")
    return out


def _contacts(config, results_root, sizes, inputs):
    samples = ct.sample_packings(config, results_root, make=False)
    out = {}
    for n in sizes:
        packs, gstar = samples.get(n), inputs[n][0]
        if not packs or gstar is None:
            out[n] = (None, "no sample packings (results/<study>/packings_sample/)")
            continue
        g = gstar.isel(beta=0) if "beta" in gstar.dims else gstar
        out[n] = _attempt(lambda packs=packs, g=g: ct.contact_threshold_sensitivity(
            {p: [pk] for p, pk in packs.items()}, dataset=g))
    return out


# --------------------------------------------------------------------------- the report

def write_critical_report(config, results_root="results", *, n_bootstrap=100, seed=0, wall_time=None, force=False,
                          cache=True, workers=None) -> Path:
    """Analyse the complete sizes of a critical-regime study and write ``report.md``, ``summary.json``, figures.

    Parameters
    ----------
    config : StudyConfig
        A config with a ``[critical]`` table.
    results_root : path
        Each size's datasets are in ``results_root/<study>/N<n>/`` (one size: ``results_root/<study>/``).
    n_bootstrap, seed : int
        Bootstrap replicates over packings of every fit, and their seed.
    wall_time : float, optional
        The study's wall time (else the run logs').
    force, cache : bool
        Replace a report that has more sizes; return an unchanged report without recomputing.
    workers : int, optional
        Processes analysing the sizes in parallel (default one per size, at most the CPU count).

    Raises
    ------
    InputError
        No ``[critical]`` table, no complete size, or fewer sizes than the existing report (without ``force``).
    """
    if config.critical is None:
        raise InputError(f"study {config.name!r} has no [critical] table: its report is pipeline.report's")
    t0 = time.perf_counter()
    root = study_dir(config, results_root)
    fig_dir = root / "figures"
    complete, incomplete, inputs = _complete_inputs(config, results_root)
    sizes = tuple(inputs)
    digest = critical_inputs_hash(config, inputs, n_bootstrap=n_bootstrap, seed=seed)
    if cache and (cached := up_to_date(root, digest)) is not None:
        return cached
    if not force:
        lost = sorted(set(old_summary(root).get("sizes") or []) - set(sizes))
        refuse_less(root, [f"N = {n}" for n in lost], "sizes not complete now")
    opts = config.analyses
    options = {"omega_max": opts.variants_omega_max, "s_max": opts.variants_s_max, "delta_z": opts.variants_delta_z,
               "pressures": opts.variants_pressures, "n_bootstrap": n_bootstrap, "seed": seed,
               "critical": config.critical}
    jobs = [(n, *inputs[n], options) for n in sizes]
    workers = min(len(jobs), os.cpu_count() or 1) if workers is None else max(1, int(workers))
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            per_size = dict(zip(sizes, pool.map(_size_job, jobs)))
    else:
        per_size = {n: _size_job(job) for n, job in zip(sizes, jobs)}
    asym, asym_reason, compared_asym = _delta_z_fits(config, inputs, n_bootstrap=n_bootstrap, seed=seed)
    answers = _answers(config, sizes, per_size, asym)
    contacts = _contacts(config, results_root, sizes, inputs)
    summ = _critical_summary(config, complete, incomplete, per_size, (asym, asym_reason), compared_asym, contacts,
                             answers)
    figures = _figures(sizes, per_size, inputs, asym, fig_dir)
    analysis_time = time.perf_counter() - t0

    md = _limits_section(config, complete, incomplete, sizes)
    md += _answers_section(answers)
    md += _asymptotic_section(asym, asym_reason)
    md += _local_sections(config, sizes, per_size)
    md += _compared_sections(config, sizes, per_size, compared_asym)
    md += _window_sections(config, sizes, per_size)
    md += _bulk_section(config, sizes, per_size)
    md += _cutoff_section(sizes, per_size)
    md += _contacts_section(contacts, per_size)
    md += ["", "## Figures", ""]
    for fname, title, caption in figures:
        md += [f"### {title}", ""] + ([f"![{title}](figures/{fname})", ""] if fname else []) + [caption, ""]
    md += ["## Study parameters", "", md_table(("parameter", "value"), parameter_rows(config)), ""]
    md += _provenance_section(config, results_root, wall_time, analysis_time, workers, digest)
    md += ["Config:", "", "```toml", config.source.rstrip(), "```", ""]
    return write_report_files(root, summ, md, digest=digest, figures=figures, seconds=analysis_time)


# --------------------------------------------------------------------------- the steps of the report

def _complete_inputs(config, results_root):
    """The sizes' completeness, the incomplete sizes' reasons and ``{N: (gstar, dos)}`` of the complete sizes.

    Raises :class:`InputError` when no size is complete or a complete size has no merged ``gstar.nc``.
    """
    complete = size_completeness(config, results_root)
    sizes = tuple(n for n, (ok, _) in complete.items() if ok)
    incomplete = {n: why for n, (ok, why) in complete.items() if not ok}
    if not sizes:
        raise InputError(f"no size of study {config.name!r} is complete ("
                         + "; ".join(f"N = {n}: {why}" for n, why in incomplete.items())
                         + "): the report is written from complete sizes only (see 'jamrheo status')")
    inputs = {}
    for n in sizes:
        d = study_dir(size_config(config, n), results_root)
        inputs[n] = (open_merged(d / "gstar.nc"), open_merged(d / "dos.nc"))
    missing = [n for n in sizes if inputs[n][0] is None]
    if missing:
        raise InputError(f"study {config.name!r}: the complete size(s) {missing} have no merged gstar.nc: run "
                         f"'jamrheo run {config.path}' to merge them")
    return complete, incomplete, inputs


def _delta_z_fits(config, inputs, *, n_bootstrap, seed):
    """The corrections-to-scaling fit of Delta z over the sizes, its failure reason, and the compared definitions'."""
    opts, crit = config.analyses, config.critical
    asym, asym_reason = _attempt(lambda: cr.delta_z_asymptotic(
        {n: g for n, (g, _) in inputs.items()}, definition=opts.variants_delta_z[0],
        variants_delta_z=opts.variants_delta_z[1:], bulk_p_n2=crit.bulk_p_n2, n_bootstrap=n_bootstrap, seed=seed))
    compared_asym = {other: _attempt(functools.partial(
        cr.delta_z_asymptotic, {n: g for n, (g, _) in inputs.items()}, definition=other, variants_delta_z=(),
        bulk_p_n2=crit.bulk_p_n2, n_bootstrap=n_bootstrap, seed=seed))
        for other in crit.compare_delta_z if other != opts.variants_delta_z[0]}
    return asym, asym_reason, compared_asym


def _or_failed(result, summary):
    """``summary(result)`` of an attempted analysis ``(result, reason)``, else ``{"failed": reason}``."""
    value, why = result
    return summary(value) if value is not None else {"failed": why}


def _critical_summary(config, complete, incomplete, per_size, asymptotic, compared_asym, contacts, answers):
    """The ``summary.json`` of the report (module docstring)."""
    sizes = tuple(per_size)
    crit, main = config.critical, config.analyses.variants_delta_z[0]
    asym, asym_reason = asymptotic
    pressures = sorted(config.ensemble.pressures)
    limits = {"p_N2": {str(n): [pressures[0] * n**2, pressures[-1] * n**2] for n in sizes},
              "bulk_p_n2": crit.bulk_p_n2, "protocol": config.ensemble.protocol,
              "contact_rule": ct.ContactThresholds.rule, "pressures": pressures,
              "beta": list(config.response.betas)}
    return {"sizes": list(sizes), "incomplete_sizes": {str(n): w for n, w in incomplete.items()},
            "tasks": {str(n): complete[n][1] for n in sizes}, "limits": limits,
            "local_exponents": {str(n): _local_summary(per_size[n]["local"][0]) if per_size[n]["local"][0] else
                                {"failed": per_size[n]["local"][1]} for n in sizes},
            "delta_z_asymptotic": _asymptotic_summary(asym) or {"failed": asym_reason},
            "compared_definitions": {other: {
                "what": f"Delta z = {other}: another observable than the main {main}, reported "
                        "beside it (not a systematic variant of it)",
                "local_exponents": {str(n): _local_summary(per_size[n]["compared"][other][0])
                                    if per_size[n]["compared"][other][0] else
                                    {"failed": per_size[n]["compared"][other][1]} for n in sizes},
                "delta_z_asymptotic": _asymptotic_summary(a) or {"failed": why}}
                for other, (a, why) in compared_asym.items()},
            "window_exponents": {str(n): _or_failed(per_size[n]["windows"], _window_summary) for n in sizes},
            "bulk_collapse": {str(n): _or_failed(per_size[n]["bulk"], _bulk_summary) for n in sizes},
            "slowest_mode": {str(n): _or_failed(per_size[n]["cutoff"], _cutoff_summary) for n in sizes},
            "contact_rules": {str(n): _contact_summary(r, why, per_size[n]["local"][0])
                              for n, (r, why) in contacts.items()},
            "answers": {k: {"question": a.question, "answer": a.answer, "statement": a.statement,
                            "value": _est(a.value), "target": a.target, "alternative": a.alternative,
                            "basis": a.basis, "packings_needed": a.packings_needed, "needs": a.needs or None}
                        for k, a in answers.items()}}


def _contact_summary(r, why, le):
    """One size's contact-rule sensitivity with the shifts of the local exponents x under each rule."""
    if r is None:
        return {"failed": why}
    if le is None:
        return r.as_summary()
    return {**r.as_summary(), "local_exponent_shift": {
        rule: _list(v) for rule, v in cr.contact_rule_shifts(le, r).items()}}


def _limits_section(config, complete, incomplete, sizes):
    """The title, the question and the limits of the answers (sizes, p N^2, pressures, contact rule)."""
    pressures = sorted(config.ensemble.pressures)
    md = [f"# Critical-regime study `{config.name}`", ""]
    if config.description:
        md += [config.description, ""]
    md += ["Issue 24: does Delta z ~ p^x tend to x = 1/2 as p -> 0 at large N, and with it lambda and mu in Delta z "
           "to the paper's 2 and 1 (B. P. Tighe, *Critical viscoelastic response in jammed solids*, sec. III B)? "
           "Units k = tau0 = 1. Numbers also in `summary.json`.", "",
           "## Limits of the answers", "",
           f"- sizes reported (complete): {', '.join(f'N = {n}' for n in sizes)}"
           + "".join(f" (N = {n}: {complete[n][1]})" for n in sizes if "failed" in complete[n][1])
           + (f"; left out, not complete: {'; '.join(f'N = {n} ({w})' for n, w in incomplete.items())}"
              if incomplete else ""),
           "- p N^2 range: " + "; ".join(f"N = {n}: {pressures[0] * n**2:.3g} .. {pressures[-1] * n**2:.3g}"
                                         for n in sizes)
           + f"; bulk (fitted) points p N^2 >= {config.critical.bulk_p_n2:g}, the others are finite-size",
           f"- pressures p/k = {pressures[0]:g} .. {pressures[-1]:g} ({len(pressures)}); beta = "
           f"{', '.join(f'{b:g}' for b in config.response.betas)}; jamming protocol `{config.ensemble.protocol}` "
           "(pinned; chosen by issue 22)",
           f"- contact rule: {ct.ContactThresholds.rule}", ""]
    return md


def _answers_section(answers):
    """The three answers with the rule that decides yes, no or not decided."""
    md = ["## Answers", ""]
    for a in answers.values():
        md += [f"- **{a.question}** **{a.answer}**: {a.statement}" + (f". What would decide: {a.needs}" if
                                                                       a.answer == "not decided" and a.needs else "")]
    md += ["", f"*no*: more than {fs.ANSWER_SIGMA:g} standard errors (total: bootstrap over packings with the spread "
           "of the analysis variants) from the target; *yes*: within them and more than "
           f"{fs.ANSWER_SIGMA:g} errors from the effective value of the range measured before (x = 0.53, "
           "lambda = 1.87, mu = 0.96 in Delta z: the finite-size study at N = 16384, p = 1e-2 .. 1e-5); otherwise "
           "*not decided*, "
           "with the packings per pressure that would bring the error to |target - alternative| / "
           f"{2 * fs.ANSWER_SIGMA:g} (the statistical error falls as 1/sqrt(packings); the systematic part does "
           "not).", ""]
    return md


def _local_sections(config, sizes, per_size):
    """The local exponents x, d ln G0/d ln p, d ln tau*/d ln p of every size."""
    md = ["## Local exponents per size", ""]
    for n in sizes:
        le, why = per_size[n]["local"]
        md += [f"### N = {n} ({size_packings(config, n)} packings per pressure)", "",
               _local_table(le) if le is not None else f"Failed: {why}.", ""]
    md += ["Errors: value ± total (stat: the larger of the bootstrap over packings and, for small ensembles, the "
           "jackknife; syst: the other Delta z definitions of analyses.variants_delta_z, for x only).", ""]
    return md


def _compared_sections(config, sizes, per_size, compared_asym):
    """The local exponents and free power law of each compared Delta z definition (``[critical] compare_delta_z``)."""
    md = []
    for other, (a, why) in compared_asym.items():
        md += [f"## Beside it: Delta z = {other}", "",
               f"Another observable than the main Delta z = {config.analyses.variants_delta_z[0]} (config "
               "`[critical] compare_delta_z`), so not part of its error. Free power law on the bulk points: "
               + (f"x = {_fmt(a.free.x)}" if a is not None and not a.free.failed else
                  f"failed: {a.free.failed if a is not None else why}") + ".", ""]
        for n in sizes:
            le, why_n = per_size[n]["compared"][other]
            md += [f"### N = {n}", "", _local_table(le) if le is not None else f"Failed: {why_n}.", ""]
    return md


def _window_sections(config, sizes, per_size):
    """The sliding one-decade window exponents of every size."""
    opts = config.analyses
    md = ["## Sliding one-decade windows", ""]
    for n in sizes:
        ws, why = per_size[n]["windows"]
        md += [f"### N = {n}", "", _window_table(ws) if ws is not None else f"Failed: {why}.", ""]
    md += [f"Each window's G* collapse (omega tau0 < {opts.variants_omega_max[0]:g}) with the bootstrap over packings; "
           f"syst: omega_max {list(opts.variants_omega_max)} and Delta z {list(opts.variants_delta_z)} (in (p/k)^(1/2) "
           "omega_max only). x of Delta z: the slope of ln <Delta z> against ln p over the window.", ""]
    return md


def _bulk_section(config, sizes, per_size):
    """The G', G'' and joint G* collapses on the bulk pressures, a column per size."""
    md = ["## G' and G'' collapsed separately and jointly, on the bulk pressures", ""]
    rows = []
    for q in ("mu", "lambda", "mu_storage", "lambda_storage", "mu_loss", "lambda_loss", "mu_sqrtp", "lambda_sqrtp",
              "delta_z_pressure_exponent", "Delta_prime", "lambda_prime"):
        cells = []
        for n in sizes:
            r, why = per_size[n]["bulk"]
            cells.append(_fmt(r.estimate(q)) if r is not None and math.isfinite(r.estimate(q).value) else
                         f"failed: {r.reason(q) if r is not None else why}")
        rows.append((q, *cells))
    md += [md_table(("quantity", *[f"N = {n}" for n in sizes]), rows), "",
           "The analyses of the finite-size report (`pipeline.analysis.finite_size.size_exponents`) restricted to "
           f"the pressures with p N^2 >= {config.critical.bulk_p_n2:g} (variants: omega_max, Delta z, pressure "
           "subsets).", ""]
    return md


def _cutoff_section(sizes, per_size):
    """Where D(s) ends: the bins of the slowest modes against the bin floor, per size."""
    md = ["## Where D(s) ends", ""]
    for n in sizes:
        c, why = per_size[n]["cutoff"]
        if c is None:
            md += [f"- N = {n}: {why}"]
            continue
        ok = bool(np.all(c["floor_below_slowest"].values))
        md += [f"- N = {n}: the slowest modes lie in bins from {np.nanmin(c['s_slowest_lower'].values):.3g} (lowest "
               f"pressure's bin: {float(c['s_slowest_lower'].values[np.argmin(c['pressure'].values)]):.3g}); bin floor "
               f"{c.attrs['s_floor']:g}: " + ("below the slowest rate at every pressure" if ok else
                                              "**modes in the lowest bin: the floor may be above the slowest rate**")]
    return md


def _contacts_section(contacts, per_size):
    """The contact rules' change of Delta z and shift of the local exponent x, per size."""
    md = ["", "## Contact rules", ""]
    for n, (r, why) in contacts.items():
        md += [f"- N = {n}: " + (f"largest relative change of Delta z {100 * r.largest_change.value:.2g} % "
                                 f"({r.largest_change_at[0]}, p/k = {r.largest_change_at[1]:g}); table in summary.json"
                                 if r is not None else why)]
        le = per_size[n]["local"][0]
        if r is not None and le is not None:
            shifts = cr.contact_rule_shifts(le, r)
            md += ["", md_table(("rule", *[f"{a:.2g}..{b:.2g}" for a, b in zip(le.p_low, le.p_high)]),
                                [(rule, *[f"{v:+.3f}" if math.isfinite(v) else "—" for v in vals])
                                 for rule, vals in shifts.items() if rule != "overlap > 0"]), "",
                   "Shift of x = d ln Delta z / d ln p per pressure pair under each rule (one sample packing per "
                   "pressure: an indication, not folded into the errors).", ""]
    return md


def _provenance_section(config, results_root, wall_time, analysis_time, workers, digest):
    """Wall times, the inputs' hash, the code version and the task costs per size and kind."""
    study_time = wall_time if wall_time is not None else total_wall_time(config, results_root)
    sums = {}
    for row in task_times(config, results_root):
        key = (int(row.get("n_particles", 0)), row["kind"])
        c, w, u = sums.get(key, (0, 0.0, 0.0))
        cpu = row["cpu_time"] if math.isfinite(row["cpu_time"]) else 0.0
        sums[key] = (c + 1, w + row["wall_time"], u + cpu)
    now = provenance()
    md = ["## Provenance", "",
          f"- study wall time: {study_time:.1f} s" if study_time is not None else "- study wall time: not recorded",
          f"- analyses and figures of this report: {analysis_time:.1f} s ({workers} process"
          f"{'es' if workers > 1 else ''})", f"- report inputs SHA-256 `{digest}`",
          f"- report generated {now['created']} by jamrheo {now['jamrheo_version']} at git commit "
          f"`{now['git_commit']}`", ""]
    if sums:
        md += ["Task costs as the task files record them (summed over tasks):", "",
               md_table(("size", "kind", "tasks", "wall s", "CPU s"),
                        [(f"N = {n}", k, c, f"{w:.1f}", f"{u:.1f}") for (n, k), (c, w, u) in sorted(sums.items())]), ""]
    return md
