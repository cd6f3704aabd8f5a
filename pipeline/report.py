"""The reproduction report of a study: ``report.md``, ``summary.json`` and the figures.

:func:`write_report` opens ``results/<study>/{gstar,modes,dos}.nc``, runs the
analyses named in the config's ``[analyses] run`` list (:mod:`pipeline.analysis`),
draws the paper's figures (:mod:`pipeline.figures`) into
``results/<study>/figures/*.png`` and writes

* ``report.md``: a table of the paper's numbers against this run's (with
  errors and whether they agree), the status of every analysis (a fit that
  fails is reported with its reason, never hidden), the figures with
  captions, the study parameters and the provenance;
* ``summary.json``: ``{name: {"value": v, "error": e}}``, always with ``mu``,
  ``lambda``, ``Delta``, ``Delta_prime``, ``lambda_prime``,
  ``eta0_beta_exponent``, ``eta_inf_beta_exponent``; a number that was not
  computed has ``"value": null`` and a ``"reason"``.

All files are written atomically (:func:`pipeline.storage.atomic_path`).

Agreement rule of the table: with ``sigma = sqrt(e_ours^2 + e_paper^2)``
(only ``e_ours`` where the paper quotes no error), ``|ours - paper| <= sigma``
is "yes", ``<= 2 sigma`` "within 2 sigma", otherwise "no".
"""

from __future__ import annotations

import dataclasses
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
from pipeline.config import config_to_dict
from pipeline.errors import JamrheoError
from pipeline.storage import atomic_path, provenance
from pipeline.tasks import study_dir

logger = logging.getLogger(__name__)

__all__ = ["AnalysisOutcome", "PAPER", "agreement", "run_analyses", "summary_dict", "write_report"]

#: The paper's numbers: name -> (value, error or None, how the paper states it).
PAPER = {
    "mu": (1.05, 0.05, "1.05(5)"),
    "lambda": (1.95, 0.05, "1.95(5)"),
    "Delta": (0.54, None, "0.54 (= mu/lambda, no error given)"),
    "mu_quasistatic": (1.05, 0.05, "1.05(5) (eq. G0; the collapse value, 'mu ~ 1.0' in the text)"),
    "lambda_minus_mu_quasistatic": (0.90, math.hypot(0.05, 0.05),
                                    "0.90(7) (eq. eta0; from 1.95(5) - 1.05(5), predicted 1)"),
    "Delta_prime": (0.47, 0.05, "0.47(5)"),
    "lambda_prime": (1.9, 0.1, "1.9(1)"),
    "nonaffinity_slope": (1.0, None, "1 (eq. nonaff, no error given)"),
    "eta0_beta_exponent": (1.0, None, "1 (eta0 ~ beta, no error given)"),
    "eta_inf_beta_exponent": (0.5, None, "1/2 (eta_inf ~ beta^(1/2), no error given)"),
    "Gr_exponent": (-0.5, None, "-1/2 (G_r ~ t^(-1/2), no error given)"),
    "eta_s_spearman": (0.0, None, "0 (eta_n independent of s_n, 'verified numerically')"),
}

#: beta = 0 (eq. beta0) counts as exact below this max relative deviation (solver tolerance ~1e-10).
BETA0_TOLERANCE = 1e-6

_FIELD_ANALYSIS = {
    "mu": "collapse", "lambda": "collapse", "Delta": "collapse", "collapse_quality": "collapse",
    "mu_quasistatic": "quasistatic", "lambda_minus_mu_quasistatic": "quasistatic",
    "lambda_quasistatic": "quasistatic",
    "Delta_prime": "dos", "lambda_prime": "dos", "dos_collapse_quality": "dos",
    "nonaffinity_constant": "nonaffinity", "nonaffinity_slope": "nonaffinity",
    "eta0_beta_exponent": "beta_crossover", "eta_inf_beta_exponent": "beta_crossover",
    "eta0_weak_beta_exponent": "beta_crossover", "eta_inf_weak_beta_exponent": "beta_crossover",
    "beta_dos_collapse_quality": "beta_crossover",
    "eta_s_spearman": "mode_viscosity", "beta0_max_relative_deviation": "beta_zero",
    "Gr_exponent": "relaxation", "Gr_power_law_decades": "relaxation",
}

#: Which analyses each config name runs (``[analyses] run``).
_CONFIG_ANALYSES = {
    "collapse": ("collapse", "quasistatic"),
    "dos": ("dos", "mode_viscosity"),
    "nonaffinity": ("nonaffinity",),
    "beta_crossover": ("beta_crossover", "beta_zero"),
    "relaxation": ("relaxation",),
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


# --------------------------------------------------------------------------- running the analyses

def _open(path):
    path = Path(path)
    if not path.exists():
        return None
    with xr.open_dataset(path, engine="netcdf4") as ds:
        return ds.load()


def run_analyses(config, gstar, modes, *, n_bootstrap=100, seed=0) -> dict[str, AnalysisOutcome]:
    """Run the analyses of ``config.analyses.run`` on the datasets (None when missing).

    Returns ``{name: AnalysisOutcome}`` for every analysis the report knows
    (``collapse``, ``quasistatic``, ``dos``, ``mode_viscosity``,
    ``nonaffinity``, ``beta_crossover``, ``beta_zero``, ``relaxation``);
    those not requested have status "not run".
    """
    requested = set(config.analyses.run)
    have_g = ("gstar.nc", gstar is not None)
    have_m = ("modes.nc", modes is not None)
    beta1 = ("beta = 1 data", an.has_beta(gstar, 1.0) or an.has_beta(modes, 1.0))
    sweep = ("a [beta_sweep] in the config", config.beta_sweep is not None)
    jobs = {
        "collapse": (lambda: an.collapse_exponents(gstar, n_bootstrap=n_bootstrap, seed=seed), (have_g, beta1)),
        "quasistatic": (lambda: an.quasistatic_scaling(gstar), (have_g, beta1)),
        "dos": (lambda: an.dos_collapse(modes, n_bootstrap=n_bootstrap, seed=seed), (have_m, beta1)),
        "mode_viscosity": (lambda: an.mode_viscosity_statistics(modes, n_bootstrap=n_bootstrap, seed=seed),
                           (have_m, beta1)),
        "nonaffinity": (lambda: an.nonaffinity_collapse(modes, n_bootstrap=n_bootstrap, seed=seed),
                        (have_m, beta1)),
        "beta_crossover": (lambda: an.beta_crossover(gstar, modes), (have_g, have_m, sweep)),
        "beta_zero": (lambda: an.beta_zero_check(gstar),
                      (have_g, ("beta = 0 in the datasets (add 0 to the sweep's betas)", an.has_beta(gstar, 0.0)))),
        "relaxation": (lambda: an.relaxation_analysis(modes, gstar, n_bootstrap=n_bootstrap, seed=seed),
                       (have_g, have_m, beta1)),
    }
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
    return out


def _finite(x):
    return x is not None and isinstance(x, (int, float, np.floating)) and math.isfinite(float(x))


def summary_dict(outcomes) -> dict:
    """``summary.json`` content: :func:`pipeline.analysis.summary` plus G_r; nulls with reasons."""
    ok = {k: o.result for k, o in outcomes.items() if o.status == "ok"}
    base = an.summary(collapse=ok.get("collapse"), quasistatic=ok.get("quasistatic"), dos=ok.get("dos"),
                      nonaffinity=ok.get("nonaffinity"), crossover=ok.get("beta_crossover"),
                      viscosity=ok.get("mode_viscosity"), beta_zero=ok.get("beta_zero"))
    for name in _FIELD_ANALYSIS:  # every known number, null with a reason when not computed
        base.setdefault(name, {"value": float("nan"), "error": float("nan")})
    rel = ok.get("relaxation")
    if rel is not None:
        base["Gr_exponent"] = rel.exponent.as_dict()
        base["Gr_power_law_decades"] = {"value": float(rel.slope_band_window[2]), "error": float("nan")}
    out = {}
    for name, entry in base.items():
        v, e = entry.get("value"), entry.get("error")
        rec = {"value": float(v) if _finite(v) else None, "error": float(e) if _finite(e) else None}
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


def _table_rows(outcomes, summ):
    rows = []

    def row(label, name, analysis):
        pv, pe, ptext = PAPER[name]
        o = outcomes[analysis]
        entry = summ.get(name, {"value": None, "error": None})
        if o.status != "ok":
            ours, verdict = "—", f"{o.status}: {o.reason}"
        elif entry["value"] is None:
            ours, verdict = "—", entry.get("reason", "not computed")
        else:
            ours = _fmt(entry["value"], entry["error"])
            verdict, z = agreement(entry["value"], entry["error"], pv, pe)
            if math.isfinite(z):
                verdict += f" ({z:.1f} sigma)"
        rows.append((label, ptext, ours, verdict))

    row("mu (G* collapse, sec. III B)", "mu", "collapse")
    row("lambda (G* collapse)", "lambda", "collapse")
    row("Delta = mu/lambda", "Delta", "collapse")
    row("mu from G0 ~ Delta z^mu (eq. G0)", "mu_quasistatic", "quasistatic")
    row("lambda - mu from eta0 ~ Delta z^-(lambda-mu) (eq. eta0)", "lambda_minus_mu_quasistatic", "quasistatic")
    row("Delta' (D(s) collapse, sec. IV B)", "Delta_prime", "dos")
    row("lambda' (D(s) collapse)", "lambda_prime", "dos")
    row("slope of 1/(Gamma^2 p) against s/p (eq. nonaff, Fig. 6)", "nonaffinity_slope", "nonaffinity")
    row("eta0 ~ beta^x, strong damping (sec. V)", "eta0_beta_exponent", "beta_crossover")
    row("eta_inf ~ beta^x, strong damping (sec. V)", "eta_inf_beta_exponent", "beta_crossover")
    row("G_r ~ t^x in the critical regime (sec. IV D)", "Gr_exponent", "relaxation")
    row("Spearman correlation of eta_n and s_n", "eta_s_spearman", "mode_viscosity")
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
        rows.append(("constant c of eq. nonaff", "order one (no number)",
                     _fmt(c.value, c.error) + ("" if resolved else " (not resolved: an upper bound)"),
                     "n/a (no paper number)"))
    return rows


def _md_table(header, rows):
    def clean(x):
        return str(x).replace("|", "\\|").replace("\n", " ")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(clean(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _details(o):
    r = o.result
    if o.status != "ok":
        return o.reason
    if o.name == "collapse":
        return (f"Houdayer-Hartmann S = {r.quality:.3g} over {r.n_terms} of {r.n_points} points, "
                f"omega tau0 < {r.omega_max:g}; bootstrap {len(r.bootstrap)} replicates used, "
                f"{r.n_failed_replicates} failed")
    if o.name == "quasistatic":
        return (f"G0 fit chi2/dof = {r.G0_fit.chi2_reduced:.3g} ({r.G0_fit.n_points} pressures); "
                f"eta0 fit chi2/dof = {r.eta0_fit.chi2_reduced:.3g}; lambda = mu + (lambda - mu) = "
                f"{_fmt(r.lambda_.value, r.lambda_.error)}")
    if o.name == "dos":
        return (f"objective {r.quality:.3g} (collapse S {r.collapse_quality:.3g}, plateau flatness "
                f"{r.flatness:.3g}, {r.n_plateau_points} plateau points), s tau0 <= {r.s_max:g}; bootstrap "
                f"{len(r.bootstrap)} used, {r.n_failed_replicates} failed")
    if o.name == "mode_viscosity":
        med = ", ".join(f"{v:.3g}" for v in r.median.values)
        return (f"median eta_n per pressure (k tau0): {med}; pooled Spearman(eta_n, s_n) = "
                f"{r.spearman_pooled.value:.3f} ± {r.spearman_pooled.error:.2g}")
    if o.name == "nonaffinity":
        return (f"S across pressures = {r.collapse_quality:.3g}; fit c = {r.constant.value:.3g}, "
                f"A = {r.amplitude.value:.3g}, slope = {r.slope.value:.3f} ± {r.slope.error:.2g}")
    if o.name == "beta_crossover":
        return (f"p/k = {r.pressure:g}, Delta z = {r.delta_z:.3g}; D/beta against beta s collapse S = "
                f"{r.collapse_quality:.3g} over betas {', '.join(f'{b:g}' for b in r.collapse_betas)}; "
                f"strong window beta in ({r.strong_window[0]:.3g}, {r.strong_window[1]:g}]; weak-damping "
                f"exponents eta0 {r.eta0_weak_exponent.value:.3g}, eta_inf {r.eta_inf_weak_exponent.value:.3g}")
    if o.name == "beta_zero":
        return f"{r.n_packings} packings at beta = 0, max relative deviation {r.max_relative_deviation:.3g}"
    if o.name == "relaxation":
        lo, hi, dec = r.slope_band_window
        return (f"p/k = {r.pressure:g}, tau* = eta0/G0 = {r.tau_star:.3g} tau0, fit window t in "
                f"[{r.window[0]:g}, {r.window[1]:.3g}]; local slope within [-0.6, -0.4] over {dec:.2g} decades; "
                f"eq. J volume consistency (G0 vs eta_inf) {r.volume_mismatch:.2g}")
    return ""


# --------------------------------------------------------------------------- figures

def _draw_figures(config, outcomes, gstar, modes, dos, fig_dir, benchmarks_dir):
    """Draw and save the figures; returns a list of (file name or None, title, caption)."""
    run = set(config.analyses.run)
    ok = {k: o.result for k, o in outcomes.items() if o.status == "ok"}
    out = []

    def figure(fname, title, draw, caption):
        try:
            fig_or_ax = draw()
            fg.save_figure(fig_or_ax, fig_dir / fname)
            out.append((fname, title, caption() if callable(caption) else caption))
        except Exception as exc:  # noqa: BLE001 - a figure that cannot be drawn is reported
            logger.warning("figure %s not drawn: %s", fname, exc)
            out.append((None, title, f"Not drawn: {type(exc).__name__}: {exc}"))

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
        figure("fig4b_collapse.png", "Fig. 4b: critical collapse of G*",
               lambda: fg.plot_gstar_collapse(gstar, mu, lam),
               (f"(G*/k)/Delta z^mu against omega tau0/Delta z^lambda for omega tau0 < 0.3 with the fitted "
                f"mu = {mu:.3g}, lambda = {lam:.3g} (Houdayer-Hartmann S = {c.quality:.3g}). " if c else
                "The collapse fit failed (see the analyses table), so the data are rescaled with the paper's "
                "mu = 1.05, lambda = 1.95. ")
               + "Short dashes: slope 1; long dashes: slope Delta = mu/lambda.")
    if "dos" in run and (dos is not None or ok.get("dos")):
        d = ok["dos"].dos if ok.get("dos") else dos
        figure("fig5a_dos.png", "Fig. 5a: relaxational density of states",
               lambda: fg.plot_dos(d),
               "Ensemble-averaged D(s) at beta = 1 (bins of the fit, or of dos.nc when the fit failed), one "
               "colour per Delta z; the dashed line has slope -1/2 (D ~ s^-Delta' with Delta' = 1/2).")
        r = ok.get("dos")
        dp, lp = (r.Delta_prime.value, r.lambda_prime.value) if r else (0.47, 1.9)
        figure("fig5b_dos_collapse.png", "Fig. 5b: collapse of D(s)",
               lambda: fg.plot_dos_collapse(d, dp, lp, s_max=r.s_max if r else 0.1),
               (f"s^Delta' D(s) against s/Delta z^lambda' (s tau0 <= {r.s_max:g}) with the fitted Delta' = "
                f"{dp:.3g}, lambda' = {lp:.3g}: the crossovers collapse and a plateau forms above them. " if r else
                "The D(s) fit failed (see the analyses table); rescaled with the paper's Delta' = 0.47, "
                "lambda' = 1.9. "))
        if modes is not None and an.has_beta(modes, 1.0):
            figure("mode_viscosities.png", "Mode viscosities eta_n against s_n",
                   lambda: fg.plot_mode_viscosities(modes),
                   "Every mode of every packing at beta = 1: the paper assumes eta_n random, of order k tau0 "
                   "and independent of s_n (text after eq. J); the table gives the rank correlation.")
    if "nonaffinity" in run and modes is not None and an.has_beta(modes, 1.0):
        na = ok.get("nonaffinity")
        s_max = na.s_max if na is not None and hasattr(na, "s_max") else 0.1

        def draw6():
            a1, a2 = fg.new_axes(2)
            fg.plot_nonaffinity(modes, rescaled=False, ax=a1)
            fg.plot_nonaffinity(modes, s_max=s_max, fit=na, ax=a2)
            return a1.figure
        figure("fig6_nonaffinity.png", "Fig. 6: non-affinity Gamma of the modes", draw6,
               "Left: Gamma = Delta u_perp/Delta u_par of every mode of one packing per pressure (no "
               "ensemble averaging) against its eigenrate. Right: the rescaling of eq. nonaff, "
               f"1/(Gamma^2 p/k) against s tau0/(p/k) for s tau0 <= {s_max:g}; dashed: slope one"
               + (f"; solid: the fit c + A x^slope (slope {na.slope.value:.3f})." if na else
                  "; the fit failed (see the analyses table)."))
    if "beta_crossover" in run:
        bc = ok.get("beta_crossover")
        if bc is not None:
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
                a1, a2 = fg.new_axes(2)
                fg.plot_beta_gstar(gstar, pressure=p_sweep, ax=a1)
                fg.plot_beta_viscosities(bc, ax=a2)
                return a1.figure
            figure("fig7b_beta_gstar.png", "Fig. 7b: G* of the beta sweep, eta0 and eta_inf against beta", draw7b,
                   "Left: ensemble-mean G' (open) and G'' (filled) for each beta of the sweep; the shear-thinning "
                   "window narrows as beta falls. "
                   + (f"Right: eta0 and eta_inf against beta with power laws fitted in the shaded strong-damping "
                      f"window (exponents {bc.eta0_exponent.value:.3g} and {bc.eta_inf_exponent.value:.3g}; "
                      "paper: 1 and 1/2)." if bc is not None else
                      "The beta-crossover analysis failed (see the analyses table), so no viscosity panel."))
    if "relaxation" in run and ok.get("relaxation") is not None:
        rr = ok["relaxation"]
        figure("relaxation_modulus.png", "Stress relaxation modulus G_r(t)",
               lambda: fg.plot_relaxation_modulus(rr.gr, delta_z=rr.delta_z),
               "Ensemble-mean G_r(t) at beta = 1 from each packing's modes (exact Prony inversion of the series "
               "Kelvin-Voigt circuit of eq. J; the eta_inf delta(t) term omitted); dashed: t^(-1/2), Hatano's "
               f"critical relaxation. Fitted exponent {rr.exponent.value:.3f} ± {rr.exponent.error:.2g} over "
               f"t in [{rr.window[0]:g}, {rr.window[1]:.3g}] tau0 at p/k = {rr.pressure:g}.")
    bench = [Path(benchmarks_dir) / n for n in ("response.json", "modes.json")]
    bench = [p for p in bench if p.exists()]
    if bench:
        def draw_bench():
            axes = fg.new_axes(len(bench), figsize=(6.5 * len(bench), 6.0))
            axes = axes if isinstance(axes, list) else [axes]
            for ax, p in zip(axes, bench):
                fg.plot_benchmark(p, ax=ax)
                ax.set_title(f"{p.name}: speed against accuracy (exact references at 1e-16)", fontsize=9)
            return axes[0].figure
        figure("benchmarks.png", "Speed against accuracy of the solvers", draw_bench,
               "Wall time against worst relative error, one point per method and size (label N) from "
               + ", ".join(f"`{p}`" for p in bench) + ". G* errors are against the direct solve, eigenrate "
               "errors against the dense solver (exact references plotted at 1e-16); red crosses and the "
               "listed entries are failed or skipped runs. " + _benchmark_failures(bench))
    else:
        out.append((None, "Speed against accuracy of the solvers",
                    f"Not drawn: no response.json or modes.json in {benchmarks_dir}."))
    return out


def _benchmark_failures(paths, most=12):
    bad = [p for p in fg.benchmark_points(list(paths)) if not p["ok"]]
    if not bad:
        return "No benchmark run failed."
    items = [f"{p['source']} {p['method']} N={p['N']} p={p['pressure']} beta={p['beta']}: {p['reason']}"
             for p in bad[:most]]
    more = f"; and {len(bad) - most} more" if len(bad) > most else ""
    return f"{len(bad)} runs failed or were skipped: " + "; ".join(items) + more + "."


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


def _parameters(config):
    d = config_to_dict(config)
    rows = []
    for section, values in d.items():
        if section in ("source", "path", "name", "description"):
            continue
        if isinstance(values, dict):
            for k, v in values.items():
                rows.append((f"{section}.{k}", ", ".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v)
                             if isinstance(v, (list, tuple)) else v))
        elif values is not None:
            rows.append((section, values))
        else:
            rows.append((section, "none"))
    return rows


def write_report(config, results_root="results", *, benchmarks_dir="results/benchmarks", n_bootstrap=100,
                 seed=0, wall_time=None) -> Path:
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

    Returns
    -------
    Path of ``report.md``. Missing datasets and failing fits never raise:
    they are reported with their reason.
    """
    t0 = time.perf_counter()
    root = study_dir(config, results_root)
    fig_dir = root / "figures"
    gstar, modes, dos = (_open(root / f"{n}.nc") for n in ("gstar", "modes", "dos"))
    outcomes = run_analyses(config, gstar, modes, n_bootstrap=n_bootstrap, seed=seed)
    summ = summary_dict(outcomes)
    figures = _draw_figures(config, outcomes, gstar, modes, dos, fig_dir, benchmarks_dir)
    analysis_time = time.perf_counter() - t0

    md = [f"# Reproduction report: study `{config.name}`", ""]
    if config.description:
        md += [config.description, ""]
    md += ["Reproducing B. P. Tighe, *Critical viscoelastic response in jammed solids*. Units k = tau0 = 1. "
           f"Datasets: `{root}/{{gstar,modes,dos}}.nc`; numbers also in `summary.json`.", ""]
    md += ["## The paper's numbers against this run", "",
           _md_table(("quantity", "paper", "this run", "agrees?"), _table_rows(outcomes, summ)), "",
           "Agreement: sigma = sqrt(e_ours^2 + e_paper^2), only e_ours where the paper quotes no error; "
           "|ours - paper| <= sigma is *yes*, <= 2 sigma *within 2 sigma*, else *no*. Errors of fitted exponents "
           f"(collapses, G_r) are bootstrap standard deviations over packings ({n_bootstrap} replicates, "
           "resampled within each pressure); the power-law slopes of ensemble means (quasistatic G0 and eta0, "
           "eta0 and eta_inf against beta) have weighted least-squares errors scaled by sqrt(chi2/dof) when "
           "above one.", ""]
    md += ["## Analyses", "",
           _md_table(("analysis", "status", "time (s)", "details"),
                     [(o.name, o.status, f"{o.seconds:.1f}", _details(o)) for o in outcomes.values()]), ""]
    notes = [(o.name, n) for o in outcomes.values() for n in o.notes]
    if notes:
        md += ["Warnings raised during the analyses:", ""] + [f"- {name}: {n}" for name, n in notes] + [""]
    bc = outcomes["beta_crossover"]
    if bc.status == "ok":
        r = bc.result
        v, th = r.viscosities, r.thinning
        rows = [(f"{b:g}", _fmt(v["eta0"].values[i], v["eta0_error"].values[i]),
                 _fmt(v["eta_inf"].values[i], v["eta_inf_error"].values[i]),
                 f"{th['width_decades'].values[i]:.2g}" if np.isfinite(th["width_decades"].values[i]) else "n/a")
                for i, b in enumerate(v["beta"].values)]
        md += [f"### Beta sweep at p/k = {r.pressure:g} (Delta z = {r.delta_z:.3g})", "",
               _md_table(("beta", "eta0 (k tau0)", "eta_inf (k tau0)",
                          f"shear-thinning window (decades of omega with d ln G'/d ln omega in "
                          f"[{r.slope_band[0]:g}, {r.slope_band[1]:g}])"), rows), ""]
    md += ["## Figures", ""]
    for fname, title, caption in figures:
        md += [f"### {title}", ""]
        if fname:
            md += [f"![{title}](figures/{fname})", ""]
        md += [caption, ""]
    md += ["## Study parameters", "", _md_table(("parameter", "value"), _parameters(config)), ""]
    md += ["## Provenance", "",
           f"- study wall time: {wall_time:.1f} s on this machine" if wall_time is not None else
           "- study wall time: not recorded (report made separately from the run)",
           f"- analyses and figures of this report: {analysis_time:.1f} s"]
    md += _provenance({"gstar": gstar, "modes": modes, "dos": dos})
    md += ["", "Config:", "", "```toml", config.source.rstrip(), "```", ""]

    summary_path = root / "summary.json"
    with atomic_path(summary_path) as tmp:
        tmp.write_text(json.dumps(summ, indent=1, allow_nan=False) + "\n")
    report_path = root / "report.md"
    with atomic_path(report_path) as tmp:
        tmp.write_text("\n".join(md))
    logger.info("wrote %s, %s and %d figures (%.1f s)", report_path, summary_path,
                sum(1 for f in figures if f[0]), analysis_time)
    return report_path

