"""The figures of both reports, drawn with :mod:`pipeline.figures` and listed by :func:`pipeline.reporting.draw_figure`.

:func:`draw_figures` draws the study report's (:mod:`pipeline.report`; each figure file is named in
the ``figures`` of its analysis in :data:`pipeline.analyses.ANALYSES`, but the two benchmark figures);
:func:`size_figures` and :func:`referee_figures` the finite-size report's
(:mod:`pipeline.finite_size_report`). Each returns ``[(file name or None, title, caption)]``: a figure
that cannot be drawn is listed as not drawn, with its reason.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np

from pipeline import analysis as an
from pipeline import figures as fg
from pipeline.analyses import PAPER, analysis_options, headline_numbers
from pipeline.analysis import finite_size as fs
from pipeline.report_text import finite
from pipeline.reporting import draw_figure, md_table

__all__ = ["BENCHMARK_FIGURES", "draw_figures", "size_figures", "referee_figures"]

#: The study report's figures that show no analysis: the solvers' benchmarks (``results/benchmarks``).
BENCHMARK_FIGURES = ("benchmarks.png", "benchmarks_modes.png")


def draw_figures(config, outcomes, gstar, modes, dos, prestress, fig_dir, benchmarks_dir):
    """Draw and save the figures; returns a list of (file name or None, title, caption)."""
    run = set(config.analyses.run)
    ok = {k: o.result for k, o in outcomes.items() if o.status == "ok"}
    out = []
    figure = functools.partial(draw_figure, out, fig_dir)

    if "collapse" in run and gstar is not None and an.has_beta(gstar, 1.0):
        _gstar_figures(figure, gstar, ok)
    if "dos" in run and (dos is not None or ok.get("dos")):
        _dos_figures(figure, dos, modes, ok)
    fig6 = prestress if (analysis_options(config)["nonaffinity_prestress"] and not config.response.prestress) \
        else modes
    if "nonaffinity" in run and fig6 is not None and an.has_beta(fig6, 1.0):
        _nonaffinity_figure(figure, fig6, "with" if (fig6 is prestress or config.response.prestress) else "without",
                            ok.get("nonaffinity"))
    if "beta_crossover" in run:
        _beta_sweep_figures(figure, config, gstar, ok.get("beta_crossover"))
    if "relaxation" in run and ok.get("relaxation") is not None:
        _relaxation_figures(figure, ok["relaxation"])
    rows = _exponent_rows(outcomes)
    if rows:
        figure("exponents_vs_paper.png", "Every measured exponent against the paper's",
               lambda: fg.plot_exponents_against_paper(rows),
               "Each exponent of the table as this run minus the paper's value: black, our error (statistical "
               "and systematic); grey band, the paper's quoted error or the stated tolerance of a prediction "
               "without one.")
    if ok.get("contacts") is not None:
        _contacts_figure(figure, ok["contacts"])
    _benchmark_figures(out, figure, benchmarks_dir)
    return out


def _gstar_figures(figure, gstar, ok):
    """Fig. 2c (three regimes), Fig. 4a (G', G''), Fig. 4b (their collapse), S(mu, lambda), Delta z against p."""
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


def _dos_figures(figure, dos, modes, ok):
    """Fig. 5a (the relaxational density of states D(s)), Fig. 5b (its collapse) and the mode viscosities eta_n."""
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


def _nonaffinity_figure(figure, fig6, pre, na):
    """Fig. 6: the non-affinity Gamma of the modes, raw and by eq. nonaff (``pre``: with or without eq. V's term)."""
    s_max = na.s_max if na is not None and hasattr(na, "s_max") else 0.1
    # a contact law other than the harmonic one: the fit's natural units (spectrum.nonaffinity_collapse)
    natural = na is not None and getattr(na, "contact_stiffness", None) is not None
    k, tau = ("k_eff", "tau_eff") if natural else ("k", "tau0")

    def draw6():
        a1, a2 = fg.new_axes(2)
        fg.plot_nonaffinity(fig6, rescaled=False, ax=a1)
        fg.plot_nonaffinity(fig6, s_max=s_max, fit=na, ax=a2)
        return a1.figure
    figure("fig6_nonaffinity.png", "Fig. 6: non-affinity Gamma of the modes", draw6,
           f"Modes {pre} the pre-stress term of eq. V. Left: Gamma = Delta u_perp/Delta u_par of every mode of "
           "one packing per pressure (no ensemble averaging) against its eigenrate. Right: the rescaling of "
           f"eq. nonaff, 1/(Gamma^2 p/{k}) against s {tau}/(p/{k}) for s {tau} <= {s_max:g}; dashed: slope one"
           + (f"; solid: the fit c + A x^slope (c = {na.constant.value:.3g}, slope {na.slope.value:.3f}): "
              f"the plateau at x < c is the pre-stress term c p/{k} of eq. dispersion00." if na else
              "; the fit failed (see the analyses table)."))


def _beta_sweep_figures(figure, config, gstar, bc):
    """Fig. 7a (D(s) of the beta sweep) and Fig. 7b (its G*, eta0 and eta_inf against beta); ``bc`` None: it failed."""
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


def _relaxation_figures(figure, rr):
    """The stress relaxation modulus G_r(t) and its critical part G_r - G0."""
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


def _contacts_figure(figure, ct):
    """What counts as a contact: Delta z under each contact rule, and the weakest overlaps and nearest gaps."""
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


def _benchmark_figures(out, figure, benchmarks_dir):
    """The solvers' speed against accuracy (``results/benchmarks``), or why they are not drawn."""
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


def _exponent_rows(outcomes):
    """(label, ours, error, paper, paper error) of every exponent in the table, for the figure."""
    summ = headline_numbers(outcomes)
    rows = []
    for name, (pv, pe, _, _) in PAPER.items():
        e = summ.get(name)
        if name == "eta_n_spearman" or e is None or not finite(e.get("value")):
            continue
        rows.append((name, float(e["value"]), float(e["error"]), pv, pe))
    return rows


def size_figures(inputs, per_size, extrapolations, collapse, fig_dir):
    """The finite-size report's figures: Delta z(p), the collapse, the extrapolations, G* and D(s) per size."""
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


def referee_figures(inputs, per_size, fig_dir):
    """The finite-size report's figures of issue 23: local exponents of Delta z(p), tau* and G0 per size."""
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
