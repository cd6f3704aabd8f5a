"""Speed against accuracy of the linear-response solvers (issue 3, "Benchmark").

Section ``gstar``: G*(omega) on 36 log-spaced frequencies (1e-5 .. 1e2 / tau0)
for every method of :func:`pipeline.response.complex_shear_modulus` (``krylov``
under every installed linear-algebra backend, ``krylov@cvxopt`` etc.), plus the
baseline a physicist would write by hand (``scipy.sparse.linalg.spsolve`` per
frequency on K + i omega B), for N = 256 .. 16384, two pressures and
beta in {1, 1e-3}.  Each method's wall time and worst relative error against
the most accurate method available at that size (``direct``: residual ~1e-15);
failures (no convergence, out of memory, time budget) are recorded with the
reason.  Section ``modes`` is left for the eigenrate benchmark (dense vs
LOBPCG) and is filled by :func:`modes_section` if present.

Writes ``results/benchmarks/response.json`` and ``response.png`` (time
against error, one point per method and size).  Packings are made with
:func:`pipeline.jamming.make_packing` and cached (netCDF) under
``results/benchmarks/packings/`` (not versioned).

Usage::

    OMP_NUM_THREADS=1 python benchmarks/response_benchmark.py [--sizes 256 1024 ...]
        [--pressures 1e-3 1e-5] [--betas 1 1e-3] [--budget 300] [--sections gstar]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from pathlib import Path

import _harness
import numpy as np
import scipy.sparse.linalg as spla

from pipeline import linalg
from pipeline.jamming import make_packing
from pipeline.matrices import linear_system
from pipeline.packing import contact_geometry
from pipeline.packing_io import read_packing, write_packing
from pipeline.response import complex_shear_modulus

ROOT = Path(__file__).resolve().parents[1]
OUT_DIR = ROOT / "results" / "benchmarks"
PACK_DIR = OUT_DIR / "packings"
OMEGA = np.geomspace(1e-5, 1e2, 36)
TOL = 1e-10
# above this many interior DOFs the direct reference is computed on 10 of the 36 frequencies
# (every 4th and the last) and its time scaled to 36: 36 complex LUs at N = 16384 take minutes
REF_SUBSET_ABOVE = 20000

logger = logging.getLogger("response_benchmark")


def get_packing(n, pressure, seed=1):
    """make_packing(n, pressure, seed=seed), cached as netCDF under results/benchmarks/packings/."""
    PACK_DIR.mkdir(parents=True, exist_ok=True)
    path = PACK_DIR / f"N{n}_p{pressure:.0e}_s{seed}.nc"
    if path.exists():
        return read_packing(path), 0.0
    t0 = time.perf_counter()
    packing = make_packing(n, pressure, seed=seed)
    dt = time.perf_counter() - t0
    write_packing(packing, path)
    logger.info("made packing N=%d p=%g in %.1f s -> %s", n, pressure, dt, path)
    return packing, dt


def _spsolve_baseline(system, omega, budget):
    """scipy.sparse.linalg.spsolve (default options) per frequency on K + i omega B.

    Stops when the time budget is exhausted; the total is then extrapolated
    from the frequencies done (recorded).
    """
    k, b = system.stiffness.tocsc(), system.damping.tocsc()
    ks, bs = system.stiffness_strain, system.damping_strain
    out, res = [], []
    t0 = time.perf_counter()
    for w in omega:
        a = ks + 1j * w * bs
        x = spla.spsolve((k + 1j * w * b).tocsc(), -a)
        out.append((system.stiffness_corner + 1j * w * system.damping_corner + a @ x) / system.volume)
        res.append(np.linalg.norm(k @ x + 1j * w * (b @ x) + a) / np.linalg.norm(a))
        if time.perf_counter() - t0 > budget:
            break
    dt = time.perf_counter() - t0
    done = len(out)
    return np.array(out), np.array(res), dt, done


def _run_method(system, method, budget, ref, subset=None):
    """Time one method on the 36 frequencies; error against ``ref`` on ``subset`` (indices) of them.

    For ``direct`` with a ``subset`` only those frequencies are solved (the
    reference at the largest size) and the time is scaled to 36.
    """
    rec = {"method": method}
    if "@" in method:  # method@backend: the method with that linear-algebra backend as the default
        name, backend = method.split("@", 1)
        with linalg.use_backend(backend):
            rec, g = _run_method(system, name, budget, ref, subset)
        rec["method"] = method
        return rec, g
    sub = np.arange(len(OMEGA)) if subset is None else np.asarray(subset)
    try:
        if method == "direct" and subset is not None:
            t0 = time.perf_counter()
            r = complex_shear_modulus(system, OMEGA[sub], method="direct", tol=TOL)
            dt = time.perf_counter() - t0
            rec.update(status="ok", time=dt * len(OMEGA) / len(sub), extrapolated=True,
                       frequencies_done=int(len(sub)), max_residual=float(r.residual.max()),
                       backend=r.info.get("backend"))
            return rec, r.modulus
        if method == "spsolve":
            g, res, dt, done = _spsolve_baseline(system, OMEGA, budget)
            rec.update(status="ok", time=dt * len(OMEGA) / done, frequencies_done=done,
                       extrapolated=done < len(OMEGA), max_residual=float(res.max()))
            if ref is not None:
                common = [n for n, i in enumerate(sub) if i < done]
                if common:
                    gi = g[sub[common]]
                    rec["max_rel_error"] = float(np.max(np.abs(gi - ref[common]) / np.abs(ref[common])))
            return rec, None
        if method == "amg":
            # per-frequency cost is roughly constant: time the first frequency, skip if over budget
            t0 = time.perf_counter()
            try:  # probe at the hardest (lowest) frequency, at most 300 GMRES steps
                r1 = complex_shear_modulus(system, OMEGA[:1], method="amg", tol=TOL, on_failure="raise",
                                           maxiter=3, restart=100)
            except Exception as exc:  # recorded, part of the result map
                logger.debug("amg probe failed", exc_info=True)
                rec.update(status="failed", reason=f"probe at omega = {OMEGA[0]:g}: {exc}",
                           time=(time.perf_counter() - t0) * len(OMEGA), extrapolated=True)
                return rec, None
            one = time.perf_counter() - t0
            if one * len(OMEGA) > budget:
                rec.update(status="skipped", reason=f"projected {one * len(OMEGA):.0f} s > budget {budget:.0f} s "
                           f"({one:.2f} s and {int(r1.iterations[0])} GMRES iterations at omega = {OMEGA[0]:g})",
                           time=one * len(OMEGA), extrapolated=True, iterations_first=int(r1.iterations[0]))
                return rec, None
        t0 = time.perf_counter()
        r = complex_shear_modulus(system, OMEGA, method=method, tol=TOL, on_failure="raise")
        dt = time.perf_counter() - t0
        rec.update(time=dt, max_residual=float(r.residual.max()),
                   iterations_max=int(r.iterations.max()), iterations_mean=float(r.iterations.mean()))
        for key in ("shifts", "basis_size", "rounds", "backend"):
            if key in r.info:
                rec[key] = r.info[key]
        if ref is not None:
            rec["max_rel_error"] = float(np.max(np.abs(r.modulus[sub] - ref) / np.abs(ref)))
        rec["status"] = "ok"
        return rec, r.modulus
    except MemoryError as exc:
        rec.update(status="failed", reason=f"out of memory: {exc}")
    except Exception as exc:  # recorded, part of the result map
        logger.debug("%s failed", method, exc_info=True)
        rec.update(status="failed", reason=f"{type(exc).__name__}: {exc}")
    return rec, None


def gstar_section(sizes, pressures, betas, budget, methods, kept=()):
    """Time and error of every method for every (N, p, beta); one row each (module docstring)."""
    rows = list(kept)
    for n in sizes:
        for p in pressures:
            try:
                packing, t_pack = get_packing(n, p)
            except Exception as exc:  # recorded as a failed row
                logger.debug("packing N=%d p=%g failed", n, p, exc_info=True)
                rows.append({"N": n, "pressure": p, "status": "failed",
                             "reason": f"packing: {type(exc).__name__}: {exc}"})
                continue
            geom = contact_geometry(packing)
            for beta in betas:
                t0 = time.perf_counter()
                system = linear_system(geom, beta=beta)
                t_asm = time.perf_counter() - t0
                head = {"N": n, "pressure": p, "beta": beta, "n_particles": geom.n_particles,
                        "delta_z": 2 * geom.n_contacts / geom.n_particles - 4,
                        "n_interior": system.n_interior, "assembly_time": t_asm,
                        "packing_time": t_pack, "load_average_1min": os.getloadavg()[0]}
                # reference first: direct (on a subset of the frequencies at the largest sizes)
                subset = None
                if system.n_interior > REF_SUBSET_ABOVE:
                    subset = np.unique(np.r_[np.arange(0, len(OMEGA), 4), len(OMEGA) - 1])
                    head["reference_frequencies"] = [int(i) for i in subset]
                ref_rec, ref = _run_method(system, "direct", budget, None, subset)
                ref_rec["max_rel_error"] = 0.0 if ref is not None else None
                recs = [ref_rec]
                for m in methods:
                    if m == "direct":
                        continue
                    if m == "spectral" and system.n_interior > 8000:
                        recs.append({"method": m, "status": "skipped", "reason": "dense: beyond the size limit"})
                        continue
                    rec, _ = _run_method(system, m, budget, ref, subset)
                    recs.append(rec)
                ok = [r for r in recs if r.get("status") == "ok" and r.get("max_rel_error", 1) < 1e-8]
                best = min(ok, key=lambda r: r["time"]) if ok else None
                base = next((r for r in recs if r["method"] == "spsolve"), None)
                for r in recs:
                    if base is not None and "time" in r and base.get("time"):
                        r["speedup_vs_spsolve"] = base["time"] / r["time"]
                row = dict(head, results=recs, fastest_accurate=best["method"] if best else None)
                rows.append(row)
                logger.info("N=%d p=%g beta=%g: %s", n, p, beta, ", ".join(_summary(r) for r in recs))
                _write(rows_gstar=rows)
                plot()
    return rows


def _summary(rec):
    """One method's time, error and status, for the log."""
    err = rec.get("max_rel_error")
    err = float("nan") if err is None else err
    status = rec.get("status", "extrap" if rec.get("extrapolated") else "ok")
    return f"{rec['method']} {rec.get('time', float('nan')):.2f}s err {err:.1e} [{status}]"


_STATE = {"gstar": [], "modes": None, "meta": {}}


def _write(rows_gstar=None, modes=None):
    if rows_gstar is not None:
        _STATE["gstar"] = rows_gstar
    if modes is not None:
        _STATE["modes"] = modes
    data = {"meta": _STATE["meta"], "gstar": _STATE["gstar"]}
    if _STATE["modes"] is not None:
        data["modes"] = _STATE["modes"]
    _harness.write_json(data, OUT_DIR / "response.json")


def plot(path=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = OUT_DIR / "response.png" if path is None else path
    rows = _STATE["gstar"]
    markers = {"direct": "o", "amg": "s", "krylov": "*", "spectral": "D", "spsolve": "x",
               "krylov@superlu": "*", "krylov@cvxopt": "P", "krylov@pardiso": "X", "krylov@cholmod": "h"}
    sizes = sorted({r["N"] for r in rows if "results" in r})
    colours = dict(zip(sizes, plt.cm.viridis(np.linspace(0, 0.9, max(len(sizes), 1)))))
    fig, ax = plt.subplots(figsize=(7, 5))
    floor = 1e-17
    for r in rows:
        if "results" not in r:
            continue
        for rec in r["results"]:
            if "time" not in rec:
                continue
            err = rec.get("max_rel_error")
            failed = rec.get("status") in ("failed", "skipped")
            y = max(err, floor) if err is not None else 1.0
            ax.scatter(rec["time"], y, marker=markers.get(rec["method"], "."), s=50,
                       color=colours[r["N"]], facecolors="none" if failed else None)
    for m, mk in markers.items():
        ax.scatter([], [], marker=mk, color="k", label=m)
    for n, c in colours.items():
        ax.scatter([], [], marker="o", color=c, label=f"N={n}")
    ax.axhline(1e-8, ls="--", color="grey", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time for 36 frequencies (s)")
    ax.set_ylabel("worst relative error of G* vs direct (floored at 1e-17)")
    ax.set_title("G*(omega): time vs error (open: skipped/failed, time projected)")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 1024, 4096, 16384])
    ap.add_argument("--pressures", type=float, nargs="+", default=[1e-3, 1e-5])
    ap.add_argument("--betas", type=float, nargs="+", default=[1.0, 1e-3])
    ap.add_argument("--methods", nargs="+",
                    default=["spsolve", "direct", "amg", *(f"krylov@{b}" for b in linalg.available_backends()),
                             "spectral"],
                    help="method or method@backend (the linear-algebra backend, pipeline.linalg)")
    ap.add_argument("--budget", type=float, default=300.0, help="seconds per method and case before extrapolating")
    ap.add_argument("--sections", nargs="+", default=["gstar", "modes"])
    ap.add_argument("--merge", action="store_true",
                    help="keep rows of the existing response.json for cases not rerun")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    with _harness.pin_threads():
        run(args)


def run(args):
    """One benchmark run with the options of :func:`main` (threads pinned by it)."""
    _STATE["meta"] = {
        **_harness.run_info(("numpy", "scipy", "numba", "pyamg")),
        "omega": [float(OMEGA[0]), float(OMEGA[-1]), len(OMEGA)], "tol": TOL,
        "reference": "direct (SuperLU, postordered MMD_AT_PLUS_A, no pivoting, 1 refinement step)",
        "backends": list(linalg.available_backends()),
        "baseline": "spsolve: scipy.sparse.linalg.spsolve per frequency with default options",
    }
    if args.merge and (OUT_DIR / "response.json").exists():
        # keep the rows of an earlier run for the cases this run does not redo
        old = json.loads((OUT_DIR / "response.json").read_text())
        redo = {(n, p, b) for n in args.sizes for p in args.pressures for b in args.betas}
        kept = [r for r in old.get("gstar", []) if (r["N"], r["pressure"], r.get("beta")) not in redo]
        _STATE["meta"]["merged_from"] = old.get("meta", {})
    else:
        kept = []
    if "gstar" in args.sections:
        rows = gstar_section(args.sizes, args.pressures, args.betas, args.budget, args.methods, kept)
        _write(rows_gstar=rows)
        plot()
    if "modes" in args.sections:
        modes_section = globals().get("modes_section")
        if modes_section is not None:
            _write(modes=modes_section(args))
    _STATE["meta"]["finished"] = _harness.utc_now()
    _STATE["meta"]["loadavg_end"] = _harness.load_average()
    _write()


if __name__ == "__main__":
    main()
