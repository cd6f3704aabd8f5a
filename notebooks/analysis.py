# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # jamrheo: the reproduction, redrawn from the datasets
#
# Opens a study's merged datasets (`gstar.nc`, `modes.nc`, `dos.nc`, schema in
# `pipeline/datasets.py`) with xarray, redraws the paper's key figures with
# `pipeline.figures` and prints the headline numbers. Units: k = tau0 = 1.
#
# The study directory comes from the environment variable `JAMRHEO_STUDY` (or
# the first command-line argument), default `results/quick`; figures go to
# `JAMRHEO_FIGURES` (default `<study>/notebook_figures`). Runs as a plain
# script (`python notebooks/analysis.py results/quick`) or, through jupytext,
# as a notebook.

# %%
import json
import os
import sys
from pathlib import Path

import numpy as np
import xarray as xr

from pipeline import analysis, figures
from pipeline.config import load_config
from pipeline.errors import AnalysisError

argv_study = sys.argv[1] if __name__ == "__main__" and len(sys.argv) > 1 and not sys.argv[1].startswith("-") else None
STUDY = Path(os.environ.get("JAMRHEO_STUDY") or argv_study or "results/quick")
OUT = Path(os.environ.get("JAMRHEO_FIGURES") or STUDY / "notebook_figures")
OUT.mkdir(parents=True, exist_ok=True)


def load(name):
    """The merged dataset ``<STUDY>/<name>.nc``, loaded into memory (None when missing)."""
    path = STUDY / f"{name}.nc"
    if not path.exists():
        print(f"{path}: missing")
        return None
    with xr.open_dataset(path) as ds:
        return ds.load()


gstar, modes, dos, prestress = load("gstar"), load("modes"), load("dos"), load("modes_prestress")
config = load_config(STUDY / "config.toml") if (STUDY / "config.toml").exists() else None
for name, ds in (("gstar", gstar), ("modes", modes), ("dos", dos), ("modes_prestress", prestress)):
    if ds is not None:
        print(f"{name}.nc:", dict(ds.sizes), "| git", ds.attrs.get("git_commit", "?")[:10])
if gstar is not None:
    dz = gstar.delta_z.mean("packing").values
    print("ensemble-mean Delta z per pressure:",
          ", ".join(f"p/k = {p:g}: {z:.4f}" for p, z in zip(gstar.pressure.values, dz)))

# %% [markdown]
# ## The headline numbers
# From `summary.json` when the report has been written (errors: bootstrap over
# packings "stat" and spread over the analysis variants "syst", in quadrature);
# otherwise the collapse fits are redone here without errors (fast).

# %%
summary_path = STUDY / "summary.json"
if summary_path.exists():
    summary = json.loads(summary_path.read_text())
else:
    summary = {}
    if gstar is not None:
        try:
            c = analysis.collapse_exponents(gstar, n_bootstrap=0)
            summary.update(mu=c.mu.as_dict(), Delta=c.Delta.as_dict())
            summary["lambda"] = c.lambda_.as_dict()
        except AnalysisError as exc:
            print("G* collapse:", exc)
    if modes is not None:
        try:
            d = analysis.dos_collapse(modes, n_bootstrap=0)
            summary.update(Delta_prime=d.Delta_prime.as_dict(), lambda_prime=d.lambda_prime.as_dict())
        except AnalysisError as exc:
            print("D(s) collapse:", exc)


def show(rec):
    """One ``summary.json`` entry as text: value +- error (stat, syst), or why it was not computed."""
    v, e = rec.get("value"), rec.get("error")
    if v is None or not np.isfinite(v):
        return "not computed" + (f" ({rec['reason']})" if rec.get("reason") else "")
    text = f"{v:.4g}" + (f" +- {e:.2g}" if e is not None and np.isfinite(e) else "")
    st, sy = rec.get("error_statistical"), rec.get("error_systematic")
    if sy is not None:
        text += f" (stat {st:.2g}, syst {sy:.2g})" if st is not None else f" (syst {sy:.2g})"
    return text


for name in analysis.REQUIRED + ("Gr_exponent", "loss_modulus_exponent", "eta_inf_no_sliding",
                                 "beta0_max_relative_deviation"):
    if name in summary:
        print(f"{name:>30s}: {show(summary[name])}")


def saved(ax_or_fig, name):
    """Write a figure to ``OUT / name``; in a notebook (the documentation's tutorial) also show it inline."""
    path = figures.save_figure(ax_or_fig, OUT / name)
    if "ipykernel" in sys.modules:
        from IPython.display import Image, display

        display(Image(filename=str(path)))
    return path


def value(name, default):
    """The summary's value of ``name``, or ``default`` when it was not computed."""
    v = summary.get(name, {}).get("value")
    return v if v is not None and np.isfinite(v) else default


# %% [markdown]
# ## G*(omega): three regimes (Fig. 2c), the Delta z family (Fig. 4a) and the collapse (Fig. 4b)

# %%
drawn = []
if gstar is not None:
    ax = figures.plot_regimes(gstar)
    drawn.append(saved(ax, "fig2c_regimes.png"))
    ax = figures.plot_delta_z_scaling(analysis.delta_z_scaling(gstar, n_bootstrap=0))
    drawn.append(saved(ax, "delta_z_pressure.png"))
    a1, a2 = figures.new_axes(2)
    figures.plot_gstar(gstar, ax=a1)
    figures.plot_gstar_collapse(gstar, value("mu", 1.05), value("lambda", 1.95), ax=a2)
    drawn.append(saved(a1, "fig4_gstar.png"))

# %% [markdown]
# ## Relaxational density of states (Fig. 5) and non-affinity (Fig. 6)
# Fig. 6 from the pre-stressed modes of a `[nonaffinity]` table when the study has them.

# %%
if dos is not None:
    a1, a2 = figures.new_axes(2)
    figures.plot_dos(dos, ax=a1)
    figures.plot_dos_collapse(dos, value("Delta_prime", 0.47), value("lambda_prime", 1.9), s_max=0.1, ax=a2)
    drawn.append(saved(a1, "fig5_dos.png"))
fig6 = prestress if prestress is not None else modes
if fig6 is not None:
    a1, a2 = figures.new_axes(2)
    figures.plot_nonaffinity(fig6, rescaled=False, ax=a1)
    figures.plot_nonaffinity(fig6, s_max=0.1, ax=a2)
    drawn.append(saved(a1, "fig6_nonaffinity.png"))

# %% [markdown]
# ## The beta sweep (Fig. 7) and the stress relaxation modulus

# %%
if gstar is not None and modes is not None:
    window = ({"beta_min_factor": config.analyses.beta_min_factor, "beta_max": config.analyses.beta_max}
              if config is not None else {})
    try:
        bc = analysis.beta_crossover(gstar, modes, min_points=2, n_bootstrap=0, **window)
    except AnalysisError as exc:  # e.g. no beta sweep in this study
        print("beta crossover:", exc)
    else:
        axes = figures.new_axes(4)
        figures.plot_beta_dos(bc, ax=axes[0])
        figures.plot_beta_gstar(gstar, pressure=bc.pressure, ax=axes[1])
        figures.plot_beta_viscosities(bc, ax=axes[2])
        figures.plot_beta_local_slopes(bc, ax=axes[3])
        drawn.append(saved(axes[0], "fig7_beta.png"))
        print(f"eta0 ~ beta^{bc.eta0_exponent.value:.3f}, eta_inf ~ beta^{bc.eta_inf_exponent.value:.3f} "
              f"at Delta z = {bc.delta_z:.3g}")
    volume = analysis.cell_volume_from_gstar(modes, gstar)["volume"]
    t = np.logspace(-2, 6, 81)
    gr = analysis.relaxation_modulus(modes, t, volume=volume, beta=1.0)
    ax = figures.plot_relaxation_modulus(gr, delta_z=gstar.delta_z.mean("packing"))
    drawn.append(saved(ax, "relaxation_modulus.png"))

print("figures:", ", ".join(str(p) for p in drawn))
