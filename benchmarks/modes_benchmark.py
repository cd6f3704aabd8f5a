"""Benchmark of the relaxational-mode solvers (pipeline.modes): speed against accuracy.

For N in {256, 1024, 4096, 16384}, p in {1e-3, 1e-5}, beta in {1, 1e-3}: wall time and
worst relative error of the ``--k`` (100) slowest eigenrates for

* ``dense``         scipy.linalg.eigh(K_kk, S, driver="gvd") on the condensed pencil (all modes;
                    the reference where it fits, N <= --dense-max);
* ``shift-invert``  ARPACK on S v = (1/s) K v with a sparse LU of K (reference beyond --dense-max,
                    run again at a tight tolerance);
* ``lobpcg``        LOBPCG + pyamg preconditioner (+ inverse-iteration polish);
* ``baseline``      what a physicist writes by hand: scipy.linalg.eigh(K, B) on the full
                    (3N+1)^2 matrices: fails, B is singular (translations, rotations of K);
                    where its Cholesky succeeds by round-off, every returned pair's residual is
                    checked (:func:`pair_residuals`) and the row is failed if one exceeds 1e-8;
* ``baseline-grounded``  eigh on the grounded bordered matrices with the rotations kept
                    (works; N' zero rates along the rotations come out and must be thrown away).

Targets measured: N = 1024 "everything" (all modes, G* on 36 frequencies, eta_n, Gamma_n)
<= 2 s; N = 16384 200 slowest eigenrates <= 60 s.  Packings are cached under
results/benchmarks/packings/.  Writes results/benchmarks/modes.json (incrementally) and
results/benchmarks/modes.png.

Run: ``.venv/bin/python benchmarks/modes_benchmark.py [--sizes 256 1024 4096 16384] [--threads 2]``

``--eig`` (issue 11, item 3) instead times ``block-krylov`` against ``shift-invert`` for the 200
slowest eigenrates at p = 1e-4, beta = 1, N in ``--sizes`` (default 4096 16384), with every
installed factorisation backend, in units of one hand-written real SuperLU factorisation of the
full K + B (``splu(K_full + B_full, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0)``) timed in the
same interleaved rounds (median of ``--repeat``), load averages recorded; the worst relative
difference of the two methods' eigenrates and their residuals.  Writes
``results/benchmarks/modes_eig.json``::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/modes_benchmark.py --eig --repeat 3
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
import traceback
import warnings
from pathlib import Path

import _harness
import numpy as np
import response_benchmark

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "benchmarks"

logger = logging.getLogger("modes_benchmark")


def cached_packing(n, pressure, seed=1):
    """The response benchmark's cached packing maker (same cache, results/benchmarks/packings/)."""
    return response_benchmark.get_packing(n, pressure, seed=seed)


def _timed(fn, *a, **kw):
    t = time.perf_counter()
    out = fn(*a, **kw)
    return out, time.perf_counter() - t


def _relerr(a, ref):
    a, ref = np.asarray(a), np.asarray(ref)
    m = min(a.size, ref.size)
    return float(np.max(np.abs(a[:m] / ref[:m] - 1)))


#: Largest relative eigen-residual of a pair of the hand-written baseline that counts as solved.
BASELINE_RESIDUAL = 1e-8


def pair_residuals(k, b, w, v):
    """``||K v - s B v|| / (||K v|| + |s| ||B v||)`` of each pair (the residual pipeline.modes reports)."""
    kv, bv = k @ v, b @ v
    scale = np.linalg.norm(kv, axis=0) + np.abs(w) * np.linalg.norm(bv, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.linalg.norm(kv - bv * w, axis=0) / scale


def bench_case(n, pressure, beta, k, dense_max, lobpcg_max, record, failures):
    import scipy.linalg

    from pipeline.matrices import damping_matrix, linear_system, stiffness_matrix
    from pipeline.modes import relaxational_modes
    from pipeline.packing import contact_geometry
    from pipeline.response_methods import spectral

    packing, t_pack = cached_packing(n, pressure)
    system = linear_system(packing, beta=beta)
    case = {"n": n, "pressure": pressure, "beta": beta, "k": k, "n_particles": system.n_particles,
            "n_condensed": system.n_displacement + 1, "packing_time": t_pack, "methods": {}}
    tag = f"N={n} p={pressure:g} beta={beta:g}"
    ref = None
    ref_name = None
    kk = min(k, system.n_displacement)

    def fail(method, exc):
        msg = f"{type(exc).__name__}: {str(exc).splitlines()[0][:300]}"
        case["methods"][method] = {"failed": msg}
        failures.append({"case": tag, "method": method, "reason": msg})
        print(f"  {tag} {method}: FAILED {msg}", flush=True)

    def skip(method, why):
        case["methods"][method] = {"skipped": why}
        failures.append({"case": tag, "method": method, "reason": "skipped: " + why})
        print(f"  {tag} {method}: skipped ({why})", flush=True)

    if system.n_particles <= dense_max:
        try:
            modes, dt = _timed(relaxational_modes, system)
            ref, ref_name = modes.eigenrate, "dense"
            case["methods"]["dense"] = {"time": dt, "n_modes": len(modes), "slowest": float(modes.eigenrate[0]),
                                        "max_residual": float(modes.residual.max())}
            print(f"  {tag} dense: {dt:.2f} s, s_min {modes.eigenrate[0]:.3e}", flush=True)
        except Exception as exc:  # recorded, the run goes on
            logger.debug("%s: %s failed", tag, "dense", exc_info=True)
            fail("dense", exc)
    else:
        skip("dense", f"N' = {system.n_particles} > --dense-max {dense_max} (time budget on the shared "
                      f"machine; dense gvd costs ~(n/1000)^3 x 0.7 s at one thread)")
    for method in ("shift-invert", "lobpcg"):
        if method == "lobpcg" and system.n_particles > lobpcg_max:
            skip("lobpcg", f"N' = {system.n_particles} > --lobpcg-max {lobpcg_max}: LOBPCG needed 100-180 s "
                           f"at N = 1024 (vs ~1 s shift-invert) and grows faster than linearly")
            continue
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                modes, dt = _timed(relaxational_modes, system, k=kk, method=method, seed=1)
            entry = {"time": dt, "iterations": modes.iterations, "max_residual": float(modes.residual.max()),
                     "info": {a: b for a, b in modes.info.items() if a != "rounds"}}
            if method == "lobpcg":
                entry["rounds"] = modes.info.get("rounds")
            if ref is None and method == "shift-invert":
                # no dense reference at this size: shift-invert again from another start vector with a
                # larger Krylov basis and a 100x tighter ARPACK tolerance (the relative eigen-residual
                # floor is ~ eps ||K|| / s, ~1e-11 for s ~ 1e-5)
                try:
                    tight, dtt = _timed(relaxational_modes, system, k=kk, method=method, tol=1e-10, seed=2,
                                        ncv=min(system.n_displacement, 3 * kk))
                    ref, ref_name = tight.eigenrate, "shift-invert(tol=1e-10, ncv=3k, other v0)"
                    entry["reference_time"] = dtt
                except Exception as exc:  # recorded, the run goes on
                    logger.debug("%s: %s failed", tag, "tight reference", exc_info=True)
                    entry["reference_failed"] = f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}"
            if ref is not None:
                entry["worst_relerr"] = _relerr(modes.eigenrate, ref)
                entry["reference"] = ref_name
            case["methods"][method] = entry
            print(f"  {tag} {method}: {dt:.2f} s, err {entry.get('worst_relerr', float('nan')):.1e} vs {ref_name}",
                  flush=True)
        except Exception as exc:  # recorded, the run goes on
            logger.debug("%s: %s failed", tag, method, exc_info=True)
            fail(method, exc)
    if "dense" in case["methods"] and "time" in case["methods"]["dense"]:
        for m in ("shift-invert", "lobpcg"):
            if "time" in case["methods"].get(m, {}):
                case["methods"][m]["speedup_vs_dense"] = case["methods"]["dense"]["time"] / case["methods"][m]["time"]
    # baselines by hand (small N only: dense (3N+1)^2)
    if system.n_particles <= 1024:
        geom = contact_geometry(packing)
        kf = stiffness_matrix(geom).toarray()
        bf = damping_matrix(geom, beta=beta).toarray()
        t = time.perf_counter()
        try:
            w, v = scipy.linalg.eigh(kf, bf)
            dt = time.perf_counter() - t
            # a Cholesky of the singular B can succeed by round-off (N = 256, p = 1e-3, beta = 1e-3 once did):
            # the pairs along its null space then solve nothing; the row passes only if every pair does
            res = pair_residuals(kf, bf, w, v)
            bad = ~(res <= BASELINE_RESIDUAL)
            entry = {"time": dt, "n_pairs": int(w.size), "max_residual": float(np.nanmax(res)),
                     "n_pairs_above_tol": int(bad.sum()), "residual_tol": BASELINE_RESIDUAL}
            if bad.any():
                fail("baseline", ArithmeticError(
                    f"eigh(K, B) returned {w.size} pairs, {int(bad.sum())} of them with relative residual "
                    f"||K v - s B v|| / (||K v|| + |s| ||B v||) above {BASELINE_RESIDUAL:g} (worst "
                    f"{np.nanmax(res):.2g}): B is singular on the full DOFs (translations, rotations), its "
                    f"Cholesky succeeded by round-off"))
                entry["failed"] = case["methods"]["baseline"]["failed"]
            case["methods"]["baseline"] = entry
        except Exception as exc:  # recorded, the run goes on
            logger.debug("%s: %s failed", tag, "baseline", exc_info=True)
            case["methods"]["baseline"] = {"time_to_failure": time.perf_counter() - t}
            fail("baseline", exc)
            case["methods"]["baseline"]["time_to_failure"] = time.perf_counter() - t
            case["methods"]["baseline"]["why"] = (
                "B is singular on the full DOFs: the two translations are null modes of B "
                "(and of K), so the Cholesky factorisation of B inside eigh fails")
        kb = system.bordered_stiffness().toarray()
        bb = system.bordered_damping().toarray()
        try:
            (w, v), dt = _timed(scipy.linalg.eigh, kb, bb)
            n_rot = system.n_rotation
            order = np.argsort(w)
            nonzero = w[order[n_rot:]]
            res = pair_residuals(kb, bb, w[order[n_rot:]], v[:, order[n_rot:]])  # the rates it keeps
            entry = {"time": dt, "size": kb.shape[0], "n_zero_rates_discarded": n_rot,
                     "largest_discarded": float(np.abs(w[order[:n_rot]]).max()) if n_rot else 0.0,
                     "max_residual": float(np.nanmax(res)), "residual_tol": BASELINE_RESIDUAL}
            bad = int(np.sum(~(res <= BASELINE_RESIDUAL)))
            if bad:
                raise ArithmeticError(f"eigh of the grounded pencil: {bad} kept pairs with residual above "
                                      f"{BASELINE_RESIDUAL:g} (worst {np.nanmax(res):.2g})")
            if ref is not None:
                entry["worst_relerr"] = _relerr(nonzero[:kk], ref[:kk])
            case["methods"]["baseline-grounded"] = entry
            print(f"  {tag} baseline-grounded eigh: {dt:.2f} s", flush=True)
        except Exception as exc:  # recorded, the run goes on
            logger.debug("%s: %s failed", tag, "baseline-grounded", exc_info=True)
            fail("baseline-grounded", exc)
        if "baseline-grounded" in case["methods"] and "time" in case["methods"]["baseline-grounded"]:
            base = case["methods"]["baseline-grounded"]["time"]
            for m in ("dense", "shift-invert", "lobpcg"):
                if "time" in case["methods"].get(m, {}):
                    case["methods"][m]["ratio_to_baseline_grounded"] = case["methods"][m]["time"] / base
    if n == 1024:
        try:
            omega = np.geomspace(1e-5, 1e2, 36)
            t = time.perf_counter()
            sys_ = linear_system(packing, beta=beta)
            modes = relaxational_modes(sys_)
            res = spectral(sys_, omega, modes=modes).residual
            dt = time.perf_counter() - t
            case["everything_n1024"] = {"time": dt, "target": 2.0, "met": dt <= 2.0,
                                        "max_gstar_residual": float(res.max())}
            print(f"  {tag} everything (assembly, all modes, eta, Gamma, G* x36): {dt:.2f} s", flush=True)
        except Exception as exc:  # recorded, the run goes on
            logger.debug("%s: %s failed", tag, "everything_n1024", exc_info=True)
            fail("everything_n1024", exc)
    if n == 16384:
        for method in ("shift-invert", "lobpcg"):
            if method == "lobpcg" and system.n_particles > lobpcg_max:
                continue
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    modes, dt = _timed(relaxational_modes, system, k=200, method=method, seed=3)
                entry = {"time": dt, "target": 60.0, "met": dt <= 60.0, "iterations": modes.iterations,
                         "max_residual": float(modes.residual.max())}
                if ref is not None and ref.size >= 200:
                    entry["worst_relerr"] = _relerr(modes.eigenrate, ref)
                case[f"slowest200_{method}"] = entry
                print(f"  {tag} 200 slowest by {method}: {dt:.1f} s", flush=True)
            except Exception as exc:  # recorded, the run goes on
                logger.debug("%s: %s failed", tag, f"slowest200_{method}", exc_info=True)
                fail(f"slowest200_{method}", exc)
    record["cases"].append(case)


def plot(record, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    markers = {"dense": "s", "shift-invert": "o", "lobpcg": "^", "baseline-grounded": "x"}
    for case in record["cases"]:
        for m, e in case["methods"].items():
            if m not in markers:
                continue
            t = e.get("time")
            err = e.get("worst_relerr", 1e-16 if m == "dense" else None)
            if t is None or err is None:
                continue
            ax.loglog(t, max(err, 1e-16), markers[m], color=f"C{list(markers).index(m)}",
                      alpha=0.8, label=m)
            ax.annotate(str(case["n"]), (t, max(err, 1e-16)), fontsize=6)
    h, lab = ax.get_legend_handles_labels()
    uniq = dict(zip(lab, h))
    ax.legend(uniq.values(), uniq.keys())
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel("worst relative error, k slowest eigenrates")
    ax.set_title("relaxational modes: time vs accuracy (label = N)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def eig_section(sizes, repeat, backends=None, k=200, methods=("block-krylov", "shift-invert")):
    """block-krylov vs shift-invert, k slowest at p = 1e-4, beta = 1, in units (module docstring)."""
    import os

    import scipy.sparse.linalg as spla

    from pipeline import linalg
    from pipeline.matrices import damping_matrix, linear_system, stiffness_matrix
    from pipeline.modes import relaxational_modes
    from pipeline.packing import contact_geometry

    rows = []
    backends = backends or list(linalg.available_backends())
    for n in sizes:
        packing, _ = cached_packing(n, 1e-4)
        geom = contact_geometry(packing)
        full = (stiffness_matrix(geom) + damping_matrix(geom, beta=1.0)).tocsc()
        for backend in backends:
            times = {m: [] for m in ("unit",) + tuple(methods)}
            loads = {m: [] for m in times}
            last = {}
            with linalg.use_backend(backend):
                for _ in range(repeat):
                    for name in times:
                        if name == "unit":
                            t0 = time.perf_counter()
                            spla.splu(full, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0)
                        else:
                            system = linear_system(geom, beta=1.0)  # fresh: factorisations inside the timing
                            t0 = time.perf_counter()
                            last[name] = relaxational_modes(system, k=k, method=name, seed=1)
                        times[name].append(time.perf_counter() - t0)
                        loads[name].append(os.getloadavg()[0])
            unit = float(np.median(times["unit"]))
            row = {"n": n, "backend": backend, "k": k, "unit_s": unit, "unit_times": times["unit"], "methods": {}}
            for name in methods:
                modes = last[name]
                med = float(np.median(times[name]))
                row["methods"][name] = {
                    "median_s": med, "units": med / unit, "times": times[name], "loads": loads[name],
                    "iterations": modes.iterations, "max_residual": float(modes.residual.max()),
                    "info": {a: b for a, b in modes.info.items() if a not in ("rounds",)}}
            if len(methods) == 2:
                a, b = (last[m].eigenrate for m in methods)
                row["worst_relative_difference"] = float(np.max(np.abs(a / b - 1)))
            rows.append(row)
            print(f"  eig N={n} {backend}: unit {unit:.3f} s; "
                  + "; ".join(f"{m} {r['median_s']:.2f} s = {r['units']:.1f} units" for m, r in row["methods"].items())
                  + f"; rates differ by {row.get('worst_relative_difference', float('nan')):.1e}", flush=True)
    return rows


def eig_main(args):
    out = OUT / "modes_eig.json"
    record = {**_harness.run_info(("numpy", "scipy")), "blas_threads": args.threads,
              "loads_before": _harness.load_average()}
    record["rows"] = eig_section(args.sizes, args.repeat, args.backends)
    record["loads_after"] = _harness.load_average()
    _harness.write_json(record, out)
    print(f"wrote {out}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 1024, 4096, 16384])
    ap.add_argument("--pressures", type=float, nargs="+", default=[1e-3, 1e-5])
    ap.add_argument("--betas", type=float, nargs="+", default=[1.0, 1e-3])
    ap.add_argument("--k", type=int, default=100)
    ap.add_argument("--dense-max", type=int, default=1100, help="largest N' solved densely")
    ap.add_argument("--lobpcg-max", type=int, default=1100, help="largest N' tried with LOBPCG")
    ap.add_argument("--threads", type=int, default=1,
                    help="BLAS threads (threadpoolctl; 1 on a loaded machine: 2 OpenBLAS threads thrash)")
    ap.add_argument("--out", default=str(OUT / "modes.json"))
    ap.add_argument("--merge", action="store_true",
                    help="keep the cases of an existing --out file that this run does not redo")
    ap.add_argument("--eig", action="store_true", help="block-krylov vs shift-invert in units (module docstring)")
    ap.add_argument("--repeat", type=int, default=3, help="--eig: interleaved rounds (median)")
    ap.add_argument("--backends", nargs="+", default=None, help="--eig: factorisation backends (default: all)")
    args = ap.parse_args(argv)
    if args.eig and "--sizes" not in (sys.argv[1:] if argv is None else argv):
        args.sizes = [4096, 16384]
    with _harness.pin_threads(args.threads):
        eig_main(args) if args.eig else run(args)


def run(args):
    """One benchmark run with the options of :func:`main` (threads pinned by it)."""
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    failures: list = []
    record = {**_harness.run_info(("numpy", "scipy", "numba", "pyamg")), "blas_threads": args.threads,
              "cases": [], "failures": failures}
    previous = []
    if args.merge and out.exists():
        old = json.loads(out.read_text())
        redo = {(n, p, b) for n in args.sizes for p in args.pressures for b in args.betas}
        previous = [c for c in old.get("cases", []) if (c["n"], c["pressure"], c["beta"]) not in redo]
        failures.extend(f for f in old.get("failures", [])
                        if not any(f["case"] == f"N={n} p={p:g} beta={b:g}" for n, p, b in redo))
        record["merged_from"] = {"command": old.get("command"),
                                 "date_utc": old.get("date_utc", old.get("started")),
                                 "machine": old.get("machine"), "n_cases_kept": len(previous)}
    record["cases"].extend(previous)
    for n in args.sizes:
        for p in args.pressures:
            for beta in args.betas:
                try:
                    bench_case(n, p, beta, args.k, args.dense_max, args.lobpcg_max, record, failures)
                except Exception as exc:  # recorded as a failure, the run goes on
                    logger.debug("N=%d p=%g beta=%g: setup failed", n, p, beta, exc_info=True)
                    failures.append({"case": f"N={n} p={p:g} beta={beta:g}", "method": "setup",
                                     "reason": f"{type(exc).__name__}: {exc}",
                                     "traceback": traceback.format_exc(limit=3)})
                    print(f"N={n} p={p:g} beta={beta:g}: setup FAILED {exc}", flush=True)
                record["loadavg_now"] = _harness.load_average()
                _harness.write_json(record, out)
    record["finished"] = _harness.utc_now()
    record["loadavg_end"] = _harness.load_average()
    _harness.write_json(record, out)
    try:
        plot(record, out.with_suffix(".png"))
    except Exception as exc:  # the numbers are written; a chart failure is reported only
        logger.debug("plot failed", exc_info=True)
        print(f"plot failed: {exc}")
    print(f"wrote {out}")

if __name__ == "__main__":
    main()
