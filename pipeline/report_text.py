"""The text of the study report (:mod:`pipeline.report`): the paper's table, the sections and the details.

Every function here reads analysis outcomes (:class:`pipeline.report.AnalysisOutcome`, ``name ->
outcome`` in the order of :func:`pipeline.analyses.run_order`) and the ``summary.json`` content
(:func:`pipeline.report.summary_dict`) and returns markdown lines or table rows; nothing here computes
a number that ``summary.json`` does not hold, except the verdicts of :func:`agreement`.

The texts name the variables the analyses used: for a contact law other than the harmonic one
(``alpha`` != 2, :mod:`pipeline.analysis.units`) the pressure is ``p/k_eff`` and the times are in
``tau_eff`` (the keyword ``alpha`` of :func:`table_rows`, :func:`details` and :func:`scaling_section`);
harmonic texts are those of ``k`` and ``tau0``, as before the contact law had an exponent.
"""

from __future__ import annotations

import math

import numpy as np
import xarray as xr

from pipeline.analyses import PAPER, RATE_VARIANTS, components_differ
from pipeline.analysis.units import CONTACT_STIFFNESS
from pipeline.dimension import dimension
from pipeline.packing import CONTACT_EXPONENT
from pipeline.reporting import md_table
from pipeline.storage import provenance

__all__ = ["BETA0_TOLERANCE", "POOR_FIT_CHI2", "finite", "agreement", "table_rows", "details", "variants_section",
           "scaling_section", "components_section", "mode_rate_section", "contacts_section", "crossover_section",
           "tolerance_section", "provenance_lines", "HARMONIC_COMPARED", "contact_law_section", "DOS_SOURCES"]


#: beta = 0 (eq. beta0) counts as exact below this max relative deviation (solver tolerance ~1e-10).
BETA0_TOLERANCE = 1e-6


#: A power law with a reduced chi-square above this is a poor model of the data (the report says so).
POOR_FIT_CHI2 = 3.0

#: Where a D(s) collapse read its D(s) (``pipeline.analysis.spectrum.DosCollapse.source``), for its details.
DOS_SOURCES = {"eigenrates": "modes.nc", "packing counts": "the per-packing counts of dos.nc",
               "pressure counts": "the binned dos.nc (no bootstrap)"}


def _units(alpha):
    """``(k, tau)``: the names of the stiffness and time units the analyses of contact exponent ``alpha`` use.

    Examples
    --------
    >>> _units(2.0), _units(2.5)
    (('k', 'tau0'), ('k_eff', 'tau_eff'))
    """
    return ("k", "tau0") if float(alpha) == CONTACT_EXPONENT else ("k_eff", "tau_eff")


def finite(x):
    """True for a finite number (not None, not NaN)."""
    return x is not None and isinstance(x, (int, float, np.floating)) and math.isfinite(float(x))


def agreement(value, error, paper, paper_error=None):
    """``(verdict, z)`` with ``z = |value - paper| / sqrt(error^2 + paper_error^2)`` (module docstring)."""
    if not finite(value):
        return "not computed", float("nan")
    errs = [e for e in (error, paper_error) if finite(e)]
    sigma = math.sqrt(sum(float(e) ** 2 for e in errs)) if errs else float("nan")
    if not (math.isfinite(sigma) and sigma > 0):
        return "no error bar", float("nan")
    z = abs(float(value) - paper) / sigma
    return ("yes" if z <= 1 else "within 2 sigma" if z <= 2 else "no"), z


def _fmt(v, e=None, digits=3):
    if not finite(v):
        return "n/a"
    s = f"{float(v):.{digits}g}"
    return s + (f" ± {float(e):.2g}" if finite(e) else " (no error)")


def _fmt_entry(entry):
    """``value ± error`` and, when split, ``(stat s, syst y)``."""
    text = _fmt(entry["value"], entry.get("error"))
    if "error_statistical" in entry or "error_systematic" in entry:
        st, sy = entry.get("error_statistical"), entry.get("error_systematic")
        text += f" (stat {st:.2g}, syst {sy:.2g})" if finite(st) else (
            f" (syst {sy:.2g}; no bootstrap)" if finite(sy) else "")
    return text


def table_rows(outcomes, summ, alpha=CONTACT_EXPONENT):
    """Rows (quantity, paper, this run, agrees?) of the paper's table (module docstring of :mod:`pipeline.report`).

    ``alpha``, the contact exponent of the study, decides the pressure variable the labels name:
    ``(p/k)^(1/2)``, or ``(p/k_eff)^(1/2)`` for a contact law other than the harmonic one.
    """
    rows = []
    k, _ = _units(alpha)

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
            if basis != "quoted" and finite(entry.get("error")) and entry["error"] > 0:
                # the tolerance must not turn a many-sigma deviation into "agrees": say both
                own = abs(entry["value"] - pv) / entry["error"]
                verdict += f"; {own:.1f} sigma on our error alone"
        rows.append((label, ptext + ("" if basis == "quoted" else " [tolerance " + f"{pe:.2g}]"), ours, verdict))

    row("mu (G* collapse in Delta z, sec. III B)", "mu", "collapse")
    row("lambda (G* collapse in Delta z)", "lambda", "collapse")
    row("Delta = mu/lambda", "Delta", "collapse")
    row(f"mu of the G* collapse in (p/{k})^(1/2)", "mu_sqrtp", "collapse_sqrtp")
    row(f"lambda of the G* collapse in (p/{k})^(1/2)", "lambda_sqrtp", "collapse_sqrtp")
    row("mu from G0 ~ Delta z^mu (eq. G0)", "mu_quasistatic", "quasistatic")
    row("lambda - mu from eta0 ~ Delta z^-(lambda-mu) (eq. eta0)", "lambda_minus_mu_quasistatic", "quasistatic")
    row(f"Delta z ~ (p/{k})^x: the scaling variable", "delta_z_pressure_exponent", "delta_z")
    row("Delta' (D(s) collapse, sec. IV B)", "Delta_prime", "dos")
    row("lambda' (D(s) collapse in Delta z)", "lambda_prime", "dos")
    row(f"lambda' of the D(s) collapse in (p/{k})^(1/2)", "lambda_prime_sqrtp", "dos_sqrtp")
    gp = "p" if k == "k" else f"p/{k}"   # y of eq. nonaff: 1/(Gamma^2 p/k_eff) for another contact law
    row(f"slope of 1/(Gamma^2 {gp}) against s/p (eq. nonaff, Fig. 6)", "nonaffinity_slope", "nonaffinity")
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
        rows.append((f"constant c of eq. nonaff (the plateau of 1/(Gamma^2 {gp}))", "order one (no number)",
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


def details(o, alpha=CONTACT_EXPONENT):
    """The details cell of one analysis in the report's status table (its reason when it did not succeed).

    ``alpha``: the study's contact exponent; the collapse windows and the Delta z(p) fit are then
    named in the units they were taken in (``omega tau_eff``, ``s tau_eff``, ``p/k_eff``).
    """
    r = o.result
    if o.status != "ok":
        return o.reason
    k, tau = _units(alpha)
    if o.name in ("collapse", "collapse_sqrtp"):
        return (f"distance {r.distance}; Houdayer-Hartmann S = {r.quality:.3g} over {r.n_terms} of {r.n_points} "
                f"points, omega {tau} < {r.omega_max:g}; bootstrap {len(r.bootstrap)} replicates used, "
                f"{r.n_failed_replicates} failed" + _variant_note(r))
    if o.name == "quasistatic":
        return (f"G0 fit chi2/dof = {r.G0_fit.chi2_reduced:.3g} ({r.G0_fit.n_points} pressures); "
                f"eta0 fit chi2/dof = {r.eta0_fit.chi2_reduced:.3g}; lambda = mu + (lambda - mu) = "
                f"{_fmt(r.lambda_.value, r.lambda_.error)}" + _variant_note(r))
    if o.name == "delta_z":
        loc = ", ".join(f"{x:.3f}" for x in r.table["local_exponent"].values if np.isfinite(x))
        p = "p" if k == "k" else f"(p/{k})"
        return (f"Delta z ({r.definition}) ~ {p}^{r.exponent.value:.3f}, chi2/dof = {r.chi2_reduced:.3g}; local "
                f"exponents from high to low p: {loc}" + _variant_note(r))
    if o.name in ("dos", "dos_sqrtp"):
        src = DOS_SOURCES.get(r.source, r.source)
        return (f"distance {r.distance}, from {src}; objective {r.quality:.3g} (collapse S {r.collapse_quality:.3g}, "
                f"plateau flatness {r.flatness:.3g}, {r.n_plateau_points} plateau points), s {tau} <= {r.s_max:g}; "
                f"bootstrap {len(r.bootstrap)} used, {r.n_failed_replicates} failed" + _variant_note(r))
    if o.name == "mode_viscosity":
        med = ", ".join(f"{v:.3g}" for v in r.median.values)
        rho = ", ".join(f"{v:.3f}" for v in r.spearman.values)
        sn = "s_n" if k == "k" else "s_n tau_eff"   # the rates the correlation was taken with
        return (f"median eta_n per pressure (k tau0): {med}; Spearman(eta_n, {sn}) per pressure: {rho}; pooled "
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
                f"s {tau} < p/{k} per packing: median {np.nanmedian(pm):.3g}, max {np.nanmax(pm):.3g}"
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
        # another contact law: tau* / tau_eff = tau_star kbar, the windows (tau*/tau_eff)^[a, b] in t / tau_eff
        star = "" if k == "k" else f" ({r.tau_star * r.contact_stiffness:.3g} tau_eff)"
        wins = "tau*^[a, b]" if k == "k" else "t/tau_eff in (tau*/tau_eff)^[a, b], of (G_r - G0)/k_eff"
        return (f"p/k = {r.pressure:g}, tau* = eta0/G0 = {r.tau_star:.3g} tau0{star}, fit window t in "
                f"[{r.window[0]:.3g}, {r.window[1]:.3g}]; G_r - G0 slopes over windows {wins}: {sl}; local "
                f"slope of G_r within [-0.6, -0.4] over {dec:.2g} decades; eq. J volume consistency (G0 vs "
                f"eta_inf) {r.volume_mismatch:.2g}")
    if o.name == "loss_slope":
        sl = ", ".join(f"[{w[0]:.2g}, {w[1]:.2g}]: {v:.3f}" for w, v in zip(r.windows, r.slopes))
        if k == "k":
            return f"p/k = {r.pressure:g}, tau* = {r.tau_star:.3g} tau0; slopes over omega tau0 in tau*^-[b, a]: {sl}"
        return (f"p/k = {r.pressure:g}, tau* = {r.tau_star:.3g} tau0 ({r.tau_star * r.contact_stiffness:.3g} "
                f"tau_eff); slopes of G''/k_eff over omega tau_eff in (tau*/tau_eff)^-[b, a]: {sl}")
    return ""


def variants_section(outcomes):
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


def scaling_section(outcomes, summ, alpha=CONTACT_EXPONENT):
    """Markdown: the ensemble's Delta z(p) and how the Delta z and (p/k)^(1/2) exponents relate.

    For a contact law other than the harmonic one (``alpha`` != 2) the fit and the collapses use
    p/k_eff (:func:`pipeline.analysis.gstar.delta_z_scaling`): the table gets its column and the
    text names it.
    """
    o = outcomes.get("delta_z")
    if o is None or o.status != "ok":
        return []
    r = o.result
    x = r.exponent
    k, _ = _units(alpha)
    pk = f"(p/{k})"
    local = "local exponent d ln Delta z / d ln p" if k == "k" else f"local exponent d ln Delta z / d ln {pk}"
    fitted = r.table["p_over_k_eff"].values if k != "k" and "p_over_k_eff" in r.table else None
    rows = [(f"{p:g}", *(() if fitted is None else (f"{fitted[a]:.3g}",)), _fmt(d, e),
             f"{s:.3f}" if np.isfinite(s) else "—")
            for a, (p, d, e, s) in enumerate(zip(r.table["pressure"].values, r.table["delta_z"].values,
                                                 r.table["delta_z_error"].values, r.table["local_exponent"].values))]
    md = ["## The scaling variable", "",
          md_table(("p/k", *(() if fitted is None else (f"p/<{k}>",)), "Delta z (" + r.definition + ")", local),
                   rows), ""]
    text = ("The paper measures the distance to jamming by Delta z and relates it to the pressure through "
            "Delta z ~ Delta phi^(1/2) ~ (p/k)^(1/2). ")
    if k != "k":
        text += (f"For this contact law the analyses use p/{k} instead, which is proportional to the typical "
                 "overlap as p/k is for harmonic contacts (p ~ k_eff delta; *The contact law*). ")
    text += (f"In this ensemble Delta z ~ {pk}^x with "
             f"x = {_fmt_entry(summ['delta_z_pressure_exponent'])}. A collapse exponent e measured in Delta z is "
             f"2 x e when measured in {pk}^(1/2): ")
    pairs = []
    for name, twin in (("mu", "mu_sqrtp"), ("lambda", "lambda_sqrtp"), ("lambda_prime", "lambda_prime_sqrtp")):
        a, b = summ.get(name, {}), summ.get(twin, {})
        if a.get("value") is not None and b.get("value") is not None:
            pairs.append(f"{name} = {a['value']:.3f} in Delta z gives 2 x {name} = {2 * x.value * a['value']:.3f}, "
                         f"and the direct collapse in {pk}^(1/2) gives {twin} = {_fmt_entry(b)}")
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
        text += (f"Measured in {pk}^(1/2) the exponents move towards the paper's for " + ", ".join(closer)
                 + (("; not for " + ", ".join(farther)) if farther else "") + ". ")
        if not farther and off_half:
            text += ("So the gap between this run's Delta z exponents and the paper's lies in how Delta z depends "
                     "on p in these packings (x differs from 1/2 by more than two standard errors), not in G* "
                     "itself. ")
    elif farther:
        text += f"Measured in {pk}^(1/2) none of the exponents moves towards the paper's. "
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


def components_section(outcomes, summ):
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


def mode_rate_section(outcomes, summ):
    """Markdown: eta_n ~ s_n^kappa and Delta = Delta' (issue 23 item 2).

    The window of kappa is named in the rates it was taken in: ``s tau0``, or
    ``s tau_eff`` for a contact law other than the harmonic one, which the
    result says by its ``contact_stiffness`` per pressure
    (:class:`pipeline.analysis.mode_viscosity.ViscosityRateExponent`; its
    ``s_star`` stays in ``s tau0``).
    """
    o = outcomes.get("mode_rate")
    if o is None or o.status == "not run":
        return []
    md = ["## Is eta_n independent of s_n?", ""]
    if o.status != "ok":
        return md + [f"The fit of eta_n ~ s_n^kappa {o.status}: {o.reason}.", ""]
    r = o.result
    per = r.per_pressure
    harmonic = CONTACT_STIFFNESS not in per.variables
    rows = [(f"{p:g}", f"{per['s_star'].values[a]:.3g}", int(per["n_modes"].values[a]),
             _fmt(per["kappa"].values[a], per["kappa_error"].values[a]))
            for a, p in enumerate(per["pressure"].values)]
    head = (("s* = <G0>/<eta0>", "modes in s* < s < 0.1") if harmonic else
            ("s* tau0 = <k_eff/k> <G0/k_eff>/<eta0>", "modes in s* < s tau_eff < 0.1"))
    md += [md_table(("p/k", *head, "kappa (binned medians)"), rows), ""]
    k = summ["eta_n_s_exponent"]
    rate = "s tau0" if harmonic else "s tau_eff"
    text = (f"Pooled over the pressures (one slope, one intercept per pressure), median eta_n ~ s_n^kappa with "
            f"kappa = {_fmt_entry(k)} over s* < {rate} < 0.1 (bootstrap over packings; systematic: window ends "
            f"{RATE_VARIANTS['s_max']} and {RATE_VARIANTS['s_min_factor']} s*, {RATE_VARIANTS['bins_per_decade']} "
            "bins per decade). ")
    zero = abs(k["value"]) <= 2 * k["error"] if finite(k.get("error")) else False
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
    if d.get("value") is not None and dp.get("value") is not None and finite(d.get("error")) \
            and finite(dp.get("error")):
        z = abs(d["value"] - dp["value"]) / math.hypot(d["error"], dp["error"])
        text += (f"Delta = mu/lambda = {_fmt_entry(d)} against Delta' = {_fmt_entry(dp)}: "
                 + (f"they agree ({z:.1f} sigma), Delta = Delta' holds at this precision."
                    if z <= 2 else f"{z:.1f} sigma apart, Delta = Delta' does not hold at this precision"
                    + (f"; kappa = {k['value']:.3f} accounts for {k['value']:.3f} of Delta - Delta' = "
                       f"{d['value'] - dp['value']:.3f}." if not zero else "."))
                 )
    return md + [text, ""]


def contacts_section(outcomes):
    """Markdown: Delta z under other contact rules (issue 23 item 4), Delta z = z - 2d of the packings' d."""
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
    alpha = r.contact_exponent
    force = ("harmonic contacts: the same numbers in other units" if alpha == CONTACT_EXPONENT else
             f"for the law f = k delta^(alpha - 1) of these packings, alpha = {alpha:g}: a threshold on "
             f"delta^{alpha - 1:g}")
    text = (f"The datasets' rule: {r.rule} (the largest residual of these packings: {r.max_residual:.2g}). "
            f"Delta z = z - {dimension(r.dim).z_c} of one packing per pressure (packing 0 of the ensemble, "
            f"committed in `packings_sample/`; {len(matched)} of {len(r.matched)} reproduce the dataset's Delta z "
            f"and phi exactly) recounted with contacts defined by overlap > t <delta> and by force > f <f> ({force}"
            f"), the rattlers removed again for each rule. The largest "
            f"change is {100 * r.largest_change.value:.2g} % ({r.largest_change_at[0]} at p/k = "
            f"{r.largest_change_at[1]:g}). ")
    smallest = {p: float(np.min(v)) if len(v) else float("nan") for p, v in r.overlaps.items()}
    text += ("The smallest overlap per pressure, in units of <delta>: "
             + ", ".join(f"{v:.2g} (p/k = {p:g})" for p, v in sorted(smallest.items(), reverse=True)) + ". ")
    text += ("A rule whose threshold lies below the smallest overlap changes nothing: Delta z is then not an "
             "artefact of how weak contacts are counted." if r.largest_change.value == 0 else
             "Where Delta z moves, weak contacts decide part of the distance to jamming at that pressure.")
    return md + [text, ""]


def crossover_section(outcomes):
    """Markdown: the beta sweep, its local slopes and the exact beta -> infinity limit of eta_inf."""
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


#: The summary keys a study of another contact law compares with the harmonic reference (issue 26).
HARMONIC_COMPARED = ("mu", "lambda", "Delta", "mu_sqrtp", "lambda_sqrtp", "mu_quasistatic", "lambda_quasistatic",
                     "Delta_prime", "lambda_prime", "lambda_prime_sqrtp", "delta_z_pressure_exponent")


def contact_law_section(alpha, summ, harmonic, harmonic_source, k_eff_range=None):
    """Markdown: the units of a contact law other than the harmonic one and its exponents against the harmonic ones.

    ``harmonic`` is the ``summary.json`` content of a harmonic study of the
    same analyses (``harmonic_source`` names it), or None. A quantity is
    *harmonic* when ``|this - harmonic| <= 2 sigma`` (both total errors in
    quadrature), *not harmonic* beyond; nothing is decided without both
    errors. ``k_eff_range`` is (min, max) of the ensemble mean k_eff / k over
    the pressures, if known.
    """
    md = ["## The contact law", "",
          f"Contacts of V = (k / alpha) delta^alpha with alpha = {alpha:g}. Moduli, frequencies, times and the "
          "pressure of the analyses are in the natural units of this law, k_eff = <(alpha - 1) k delta^(alpha - 2)> "
          "(the mean over each packing's contacts of the stiffness K holds) and tau_eff = tau0 k / k_eff: G / k_eff, "
          "omega tau_eff, tau* / tau_eff, (p / k_eff)^(1/2) (`pipeline.analysis.units`; viscosities are unchanged, "
          "k_eff tau_eff = k tau0). The damping of eq. R stays linear."]
    if k_eff_range is not None and all(finite(v) for v in k_eff_range):
        md[-1] += f" Over this study's pressures k_eff / k = {k_eff_range[0]:.3g} ... {k_eff_range[1]:.3g}."
    md.append("")
    if harmonic is None:
        return md + [f"No harmonic reference to compare with ({harmonic_source} not found).", ""]
    rows, verdicts = [], {}
    for name in HARMONIC_COMPARED:
        mine, ref = summ.get(name, {}), harmonic.get(name, {})
        verdict, z = agreement(mine.get("value"), mine.get("error"), ref.get("value") if finite(ref.get("value"))
                               else float("nan"), ref.get("error"))
        if not finite(ref.get("value")):
            verdict = "no reference"
        elif finite(mine.get("value")) and not (finite(mine.get("error")) and finite(ref.get("error"))):
            verdict, z = "not decided (an error is missing)", float("nan")
        word = {"yes": "harmonic", "within 2 sigma": "harmonic", "no": "not harmonic"}.get(verdict, verdict)
        verdicts[name] = word
        rows.append((name, _fmt_entry(ref) if finite(ref.get("value")) else "n/a",
                     _fmt_entry(mine) if finite(mine.get("value")) else "n/a",
                     word + (f" ({z:.1f} sigma)" if math.isfinite(z) else "")))
    md += [f"Against the harmonic disks of `{harmonic_source}` (the same analyses and variants; *harmonic*: within "
           "2 sigma, sigma the two total errors in quadrature):", "",
           md_table(("quantity", "harmonic", "this study", "verdict"), rows), ""]
    core = [verdicts.get(n) for n in ("mu", "lambda")]
    if all(v == "harmonic" for v in core):
        md += ["The exponents of the G* collapse in Delta z are the harmonic ones, as the scaling argument expects "
               "once lengths and times are measured in k_eff and tau_eff.", ""]
    elif "not harmonic" in core:
        md += ["The exponents of the G* collapse in Delta z are not the harmonic ones at this precision: "
               + ", ".join(n for n in ("mu", "lambda") if verdicts.get(n) == "not harmonic") + " differ(s).", ""]
    else:
        md += ["Whether the exponents of the G* collapse in Delta z are the harmonic ones is not decided "
               "(a value or an error is missing).", ""]
    return md


def tolerance_section():
    """Markdown: the tolerance of every prediction the paper states without an error."""
    rows = [(name, f"{pv:g}", f"{pe:.2g}", basis) for name, (pv, pe, _, basis) in PAPER.items() if basis != "quoted"]
    return ["### Tolerances of the predictions without a quoted error", "",
            "A prediction the paper states without an error is not treated as exact (with our small statistical "
            "errors any deviation would become many sigma); it gets the tolerance below, combined in quadrature "
            "with our error.", "", md_table(("quantity", "paper", "tolerance", "why"), rows), ""]


def provenance_lines(datasets):
    """Markdown list items: the report's and the datasets' versions, commits and creation times."""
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
