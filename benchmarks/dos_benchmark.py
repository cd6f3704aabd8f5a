"""Benchmark of D(s) from bin counts (pipeline.dos, issue 13): spectrum slicing against the dense spectrum.

Every case counts the eigenrates of one packing (p = --pressure, beta = 1, no pre-stress) in the
bins of the paper's study (``configs/paper.toml``: 60 log-spaced bins from 1e-9 to 10) by

* ``dense``            ``scipy.linalg.eigh(K_kk, S, eigvals_only=True)`` and a histogram (N <= --dense-max);
* ``slicing@superlu``  one SuperLU LDL^T (no pivoting) of the scaled ``K - sigma B`` per edge;
* ``slicing@pardiso``  the same with MKL PARDISO's symmetric indefinite factorisation (if installed);
* ``slq`` (with ``--slq``)  stochastic Lanczos quadrature: estimates with errors, NaN where unresolved,
  compared with the exact counts in the bins it resolves (z-scores, resolved bins, time against slicing).

Section ``crossover`` (N = 128 .. 2048): dense against ``slicing`` with the backend ``auto`` picks,
which sets :data:`pipeline.dos.AUTO_DENSE_BELOW`.  Section ``large`` (N = 4096, 16384 and 65536):
the target is 60 bins at N = 16384 in <= 60 s on 2 cores; N = 65536 is reported.  Each case runs
in its own process (peak memory per case); its record has the wall time of ``dos_counts``, the
number of factorisations and the time per factorisation, the moved edges, the load average before
and after, and the counts; the parent compares them with the dense counts of the same packing
where dense ran.  The paper's edges include s = 1 (to rounding), on the degenerate cluster of
rate 1/tau0: there dense splits the cluster between the two bins by rounding and slicing counts
it in the bin above (``pipeline.dos``), so agreement is checked in every other bin and on the
sum of the two bins at s = 1.

Packings come from :func:`response_benchmark.get_packing` (cached under
``results/benchmarks/packings/``).  Writes ``results/benchmarks/dos.json`` (incrementally).

Usage::

    OMP_NUM_THREADS=1 python benchmarks/dos_benchmark.py [--sections crossover large] [--sizes 16384]
        [--merge] [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import logging
import resource
import subprocess
import sys
import time
import warnings
from pathlib import Path

import _harness
import numpy as np
import response_benchmark

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "benchmarks" / "dos.json"
S_MIN, S_MAX, N_BINS = 1e-9, 1e1, 60
TARGET_N, TARGET_S = 16384, 60.0
CROSSOVER_SIZES = (128, 256, 512, 1024, 2048)
LARGE_SIZES = (4096, 16384, 65536)

logger = logging.getLogger("dos_benchmark")


def child(n, pressure, beta, method, backend, threads):
    """One case in this process: the JSON record on stdout."""
    with _harness.pin_threads(threads):
        from pipeline.dos import dos_counts, dos_edges
        from pipeline.matrices import linear_system

        load_before = _harness.load_average()
        packing, t_pack = response_benchmark.get_packing(n, pressure)
        t0 = time.perf_counter()
        system = linear_system(packing, beta=beta)
        t_assemble = time.perf_counter() - t0
        options = {} if method in ("dense", "slq") else {"backend": backend}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            result = dos_counts(system, dos_edges(S_MIN, S_MAX, N_BINS), method=method, **options)
            wall = time.perf_counter() - t0
        info = result.info
        record = {"n": n, "pressure": pressure, "beta": beta, "method": method,
                  "backend": info.get("backend", ""), "n_particles": system.n_particles,
                  "n_interior": system.n_interior, "n_modes": result.n_modes, "threads": threads,
                  "wall_s": wall, "assembly_s": t_assemble, "packing_s": t_pack,
                  "n_below": info["n_below"], "n_above": info["n_above"],
                  # slq leaves the bins it cannot resolve NaN (null in the JSON)
                  "count": [(float(c) if method == "slq" else int(c)) if np.isfinite(c) else None
                            for c in result.count],
                  "count_error": [float(e) if np.isfinite(e) else None for e in result.count_error],
                  "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
                  "loadavg_before": load_before, "loadavg_after": _harness.load_average()}
        if method == "slicing":
            nf = info["n_factorizations"]
            record.update(n_factorizations=nf, analysis_s=info["analysis_time"],
                          factorization_s=info["factorization_time"],
                          per_factorization_s=info["factorization_time"] / max(nf, 1),
                          shifted_edges=info["shifted_edges"], worst_probe_residual=info["worst_probe_residual"])
        if method == "slq":
            record.update(n_probe=info["n_probe"], lanczos_steps=info["lanczos_steps"],
                          n_unresolved=len(info["unresolved"]))
        print(json.dumps(record, default=float))


def run_case(n, pressure, beta, method, backend, threads, timeout):
    """Run :func:`child` in a subprocess; its record, or a failure record."""
    cmd = [sys.executable, __file__, "--child", str(n), str(pressure), str(beta), method, backend, str(threads)]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return {"n": n, "method": method, "backend": backend, "failed": f"timeout after {timeout} s"}
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["?"])[-1]
        return {"n": n, "method": method, "backend": backend, "failed": tail[:300],
                "process_s": time.perf_counter() - t0}
    record = json.loads(proc.stdout.strip().splitlines()[-1])
    record["process_s"] = time.perf_counter() - t0
    return record


def compare(record, dense):
    """Agreement of a slicing record's counts with the dense counts of the same packing."""
    from pipeline.dos import dos_edges

    edges = dos_edges(S_MIN, S_MAX, N_BINS)
    a, b = np.array(record["count"]), np.array(dense["count"])
    on_one = int(np.argmin(np.abs(edges - 1.0)))  # the edge at s = 1 (to rounding), if any
    mask = np.ones(a.size, bool)
    merged = True
    if abs(edges[on_one] - 1.0) < 1e-12 and 0 < on_one < a.size:
        mask[[on_one - 1, on_one]] = False
        merged = bool(a[on_one - 1] + a[on_one] == b[on_one - 1] + b[on_one])
    return {"equal_every_bin": bool(np.array_equal(a, b)),
            "equal_away_from_s1": bool(np.array_equal(a[mask], b[mask])),
            "equal_sum_of_the_two_bins_at_s1": merged,
            "bins_differing": np.flatnonzero(a != b).tolist(),
            "equal_below_above": record["n_below"] == dense["n_below"] and record["n_above"] == dense["n_above"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--child", nargs=6, help=argparse.SUPPRESS)
    ap.add_argument("--sections", nargs="+", default=["crossover", "large"], choices=["crossover", "large"])
    ap.add_argument("--sizes", type=int, nargs="+", default=None,
                    help="only these N (of the sections' sizes; default all)")
    ap.add_argument("--pressure", type=float, default=1e-4)
    ap.add_argument("--dense-max", type=int, default=4096, help="largest N solved densely")
    ap.add_argument("--threads", type=int, default=1, help="BLAS/MKL threads (1 on the loaded machine)")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per case")
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--merge", action="store_true", help="keep the cases of --out that this run does not redo")
    ap.add_argument("--slq", action="store_true",
                    help="also run slq (stochastic Lanczos quadrature) and compare it with the exact counts")
    args = ap.parse_args(argv)
    if args.child:
        n, p, beta, method, backend, threads = args.child
        child(int(n), float(p), float(beta), method, backend, int(threads))
        return
    with _harness.pin_threads(args.threads):
        run(args)


def compare_estimate(record, exact):
    """An slq record against exact counts (dense or slicing) in the bins it resolved: z = (estimate - exact) / error."""
    from pipeline.dos import dos_edges

    est = np.array([np.nan if c is None else c for c in record["count"]], float)
    err = np.array([np.nan if e is None else e for e in record["count_error"]], float)
    ref = np.array(exact["count"], float)
    ok = np.isfinite(est) & np.isfinite(err) & (err > 0)
    edges = dos_edges(S_MIN, S_MAX, N_BINS)
    on_one = int(np.argmin(np.abs(edges - 1.0)))
    if abs(edges[on_one] - 1.0) < 1e-12 and 0 < on_one < est.size:
        # the no-sliding cluster at exactly s = 1 sits on that edge: each method splits it its own way
        ok[[on_one - 1, on_one]] = False
    z = (est[ok] - ref[ok]) / err[ok]
    return {"reference": exact["method"], "n_resolved": int(ok.sum()), "n_bins": int(est.size),
            "modes_in_resolved_bins": int(ref[ok].sum()), "max_abs_z": float(np.max(np.abs(z))) if z.size else None,
            "rms_z": float(np.sqrt(np.mean(z**2))) if z.size else None,
            "median_relative_error": float(np.median(np.abs(est[ok] - ref[ok]) / np.maximum(ref[ok], 1)))
            if z.size else None}


def run(args):
    """The benchmark with the options of :func:`main`."""
    from pipeline.linalg import available_backends

    out = Path(args.out)
    backends = [b for b in ("superlu", "pardiso") if b in available_backends()]
    record = {**_harness.run_info(("numpy", "scipy", "numba", "pypardiso", "mkl")), "threads": args.threads,
              "bins": {"s_min": S_MIN, "s_max": S_MAX, "n_bins": N_BINS}, "pressure": args.pressure,
              "beta": 1.0, "cases": [], "failures": [],
              "target": {"n": TARGET_N, "seconds": TARGET_S, "cores": 2}}
    plan = []
    if "crossover" in args.sections:
        plan += [(n, "crossover") for n in CROSSOVER_SIZES]
    if "large" in args.sections:
        plan += [(n, "large") for n in LARGE_SIZES]
    if args.sizes:
        plan = [(n, s) for n, s in plan if n in args.sizes]
    redo = {n for n, _ in plan}
    if args.merge and out.exists():
        old = json.loads(out.read_text())
        kept = [c for c in old.get("cases", []) if c.get("n") not in redo]
        record["cases"].extend(kept)
        record["failures"].extend(f for f in old.get("failures", []) if f.get("n") not in redo)
        record["merged_from"] = {"date_utc": old.get("date_utc"), "n_cases_kept": len(kept),
                                 "loadavg_start": old.get("loadavg_start")}
    for n, section in plan:
        methods = [("dense", "")] if n <= args.dense_max else []
        methods += [("slicing", "auto")] if section == "crossover" else [("slicing", b) for b in backends]
        if args.slq:
            methods += [("slq", "")]
        dense = exact = None
        for method, backend in methods:
            rec = run_case(n, args.pressure, 1.0, method, backend, args.threads, args.timeout)
            rec["section"] = section
            if "failed" in rec:
                record["failures"].append(rec)
                print(f"N={n} {method}@{backend}: FAILED {rec['failed']}", flush=True)
            else:
                if method == "dense":
                    dense = exact = rec
                elif method == "slq":
                    if exact is not None:
                        rec["against_exact"] = compare_estimate(rec, exact)
                        rec["time_vs_exact"] = rec["wall_s"] / exact["wall_s"]
                elif dense is not None:
                    rec["against_dense"] = compare(rec, dense)
                    rec["speedup_vs_dense"] = dense["wall_s"] / rec["wall_s"]
                if method == "slicing" and (exact is None or exact["method"] == "dense" or
                                            rec["wall_s"] < exact["wall_s"]):
                    exact = rec  # the fastest exact counts are slq's reference and its time's yardstick
                if method == "slicing" and n == TARGET_N:
                    rec["target_met"] = rec["wall_s"] <= TARGET_S
                extra = (f", {rec['n_factorizations']} factorisations at {rec['per_factorization_s']:.3f} s"
                         if method == "slicing" else "")
                if "against_exact" in rec:
                    extra += f", against {rec['against_exact']['reference']}: {rec['against_exact']}"
                print(f"N={n} {method}@{rec['backend']}: {rec['wall_s']:.2f} s{extra}, peak "
                      f"{rec['peak_rss_gib']:.2f} GiB, load {rec['loadavg_before'][0]:.1f}"
                      + (f", vs dense {rec['against_dense']}" if "against_dense" in rec else ""), flush=True)
            record["cases"].append(rec)
            record["loadavg_now"] = _harness.load_average()
            _harness.write_json(record, out)
    record["finished"] = _harness.utc_now()
    record["loadavg_end"] = _harness.load_average()
    _harness.write_json(record, out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
