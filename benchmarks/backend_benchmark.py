"""The optional ``qdldl`` backend (QDLDL, Apache-2.0) against ``superlu``, ``pardiso`` and ``cvxopt`` (issue 25).

For each packing (the committed finite-size samples at p = 1e-3, beta = 1,
``results/finite_size/packings_sample/N{N}_p1.00e-03_k0.nc``; their sha256
is recorded), every installed backend of :mod:`pipeline.linalg`:

``spd``
    ``K + sigma B`` (the matrix of the krylov shifts) at ``SPD_SHIFTS``: analysis,
    numeric factor, solves with 1 and ``N_RHS`` right-hand sides (medians of
    ``--repeat`` interleaved rounds), the relative residual
    ``||A x - b|| / ||b||`` and the normwise backward error
    ``||A x - b||_inf / (||A||_inf ||x||_inf + ||b||_inf)`` of the block, and the
    largest relative difference of the solution to ``superlu``'s.
``inertia``
    ``K - sigma B`` on the interior (u, phi) block at ``INERTIA_SHIFTS``,
    factorised with ``indefinite=True`` (pardiso: Bunch-Kaufman; superlu and
    qdldl: LDL^T without pivoting): Sylvester's ``(neg, zero, pos)`` with
    pivots below ``pipeline.dos_methods.PIVOT_RTOL`` of their row counted as
    zero, factor time, and the relative residual of two probe solves.  The
    counts must agree between backends.
``slicing``
    :func:`pipeline.dos.dos_counts` (``method="slicing"``) over ``SLICING_EDGES``
    with each indefinite backend made the default (:func:`pipeline.linalg.use_backend`),
    as spectrum slicing uses it: its certified bin counts, worst probe residual, moved
    edges and factorisation time; at N <= ``DENSE_MAX_N`` also the dense counts.

The machine is recorded with its load (``os.getloadavg()`` before and after
every case).  The record says whether the run was under load: then only its
accuracy columns (residuals, inertia, counts) are of record, not its timings.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/backend_benchmark.py [--sizes 1024 4096 16384] [--repeat 3]

Writes ``results/benchmarks/backends.json``.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import statistics
import time
from pathlib import Path

import _harness
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "benchmarks" / "backends.json"
SAMPLES = ROOT / "results" / "finite_size" / "packings_sample"
PRESSURE = 1e-3
SIZES = (1024, 4096, 16384)
SPD_SHIFTS = (1e-3, 1.0)
INERTIA_SHIFTS = (1e-4, 3e-3, 0.05, 0.3, 0.9, 1.5)
#: 14 log-spaced bins, half a decade each, no edge at the degenerate rate s = 1 (pipeline.dos)
SLICING_EDGES = (3e-6, 3e1, 14)
N_RHS = 8
DENSE_MAX_N = 1024
#: the 1-minute load per core above which the timings are not of record
LOADED_PER_CORE = 0.5

logger = logging.getLogger("backend_benchmark")


def sha256(path):
    """The file's sha256 (hex)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def backward_error(a, x, b):
    """``||A x - b||_inf / (||A||_inf ||x||_inf + ||b||_inf)`` over all columns."""
    norm_a = float(abs(a).sum(axis=1).max())
    return float(np.abs(a @ x - b).max() / (norm_a * np.abs(x).max() + np.abs(b).max()))


def spd_cases(linalg, k, b, backends, repeat, rng):
    """Section ``spd``: factor and solve ``K + sigma B`` with every backend, interleaved rounds."""
    out = []
    for sigma in SPD_SHIFTS:
        a = (k + sigma * b).tocsc()
        rhs = rng.standard_normal((a.shape[0], N_RHS))
        times = {name: {"analyze_s": [], "factor_s": [], "solve1_s": [], f"solve{N_RHS}_s": []} for name in backends}
        last = {}
        for _ in range(repeat):
            for name in backends:
                t0 = time.perf_counter()
                an = linalg.analyze(a, "K + sigma B", backend=name)
                t1 = time.perf_counter()
                f = an.factorize(a)
                t2 = time.perf_counter()
                f.solve(np.ascontiguousarray(rhs[:, 0]))
                t3 = time.perf_counter()
                x = f.solve(rhs)
                t4 = time.perf_counter()
                for key, dt in zip(times[name], (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                    times[name][key].append(dt)
                last[name] = (f, x)
        ref = last["superlu"][1]
        for name in backends:
            f, x = last[name]
            rec = {"sigma": sigma, "backend": name, "made_by": f.backend, "ordering": f.ordering,
                   "fallback_reason": f.fallback_reason, "n": int(a.shape[0]), "nnz": int(a.nnz)}
            rec.update({key: statistics.median(v) for key, v in times[name].items()})
            rec.update({f"{key}_all": v for key, v in times[name].items()})
            rec["residual"] = float(np.max(np.linalg.norm(a @ x - rhs, axis=0) / np.linalg.norm(rhs, axis=0)))
            rec["backward_error"] = backward_error(a, x, rhs)
            rec["max_rel_diff_to_superlu"] = float(np.abs(x - ref).max() / np.abs(ref).max())
            out.append(rec)
            logger.info("spd sigma=%g %-8s factor %.3f s solve%d %.3f s residual %.1e", sigma, name,
                        rec["factor_s"], N_RHS, rec[f"solve{N_RHS}_s"], rec["residual"])
    return out


def inertia_cases(linalg, pivot_rtol, k, b, backends, rng):
    """Section ``inertia``: Sylvester's counts of the interior ``K - sigma B`` with every indefinite backend."""
    out = []
    for sigma in INERTIA_SHIFTS:
        a = (k - sigma * b).tocsc()
        probes = rng.standard_normal((a.shape[0], 2))
        row = {"sigma": sigma, "cases": {}}
        for name in backends:
            load = _harness.load_average()[0]
            t0 = time.perf_counter()
            try:
                f = linalg.factorize(a, "K - sigma B", backend=name, indefinite=True)
            except Exception as exc:  # noqa: BLE001 - recorded, the comparison goes on
                row["cases"][name] = {"failed": f"{type(exc).__name__}: {exc}"}
                continue
            dt = time.perf_counter() - t0
            rec = {"made_by": f.backend, "fallback_reason": f.fallback_reason, "factor_s": dt, "load1": load}
            try:
                rec["inertia"] = list(f.inertia(rtol=pivot_rtol))
            except Exception as exc:  # noqa: BLE001
                rec["inertia"] = None
                rec["inertia_refused"] = f"{type(exc).__name__}: {exc}"
            x = f.solve(probes)
            rec["probe_residual"] = float(np.max(np.linalg.norm(a @ x - probes, axis=0)
                                                 / np.linalg.norm(probes, axis=0)))
            row["cases"][name] = rec
        counts = {tuple(c["inertia"]) for c in row["cases"].values() if c.get("inertia") is not None}
        row["agree"] = len(counts) == 1 and all(c.get("inertia") is not None for c in row["cases"].values())
        logger.info("inertia sigma=%g: %s agree=%s", sigma,
                    {n: c.get("inertia") for n, c in row["cases"].items()}, row["agree"])
        out.append(row)
    return out


def slicing_cases(linalg, system, backends, with_dense):
    """Section ``slicing``: certified slicing counts with every indefinite backend as the default."""
    from pipeline.dos import dos_counts, dos_edges

    edges = dos_edges(*SLICING_EDGES)
    out = {"edges": edges.tolist(), "cases": {}}
    for name in backends:
        load = _harness.load_average()[0]
        t0 = time.perf_counter()
        try:
            with linalg.use_backend(name):
                res = dos_counts(system, edges, method="slicing", backend="auto")
        except Exception as exc:  # noqa: BLE001
            out["cases"][name] = {"failed": f"{type(exc).__name__}: {exc}"}
            continue
        info = res.info
        out["cases"][name] = {
            "made_by": info["backend"], "count": [int(c) for c in res.count], "wall_s": time.perf_counter() - t0,
            "n_factorizations": info["n_factorizations"], "factorization_s": info["factorization_time"],
            "per_factorization_s": info["factorization_time"] / max(info["n_factorizations"], 1),
            "analysis_s": info["analysis_time"], "worst_probe_residual": info["worst_probe_residual"],
            "shifted_edges": info["shifted_edges"], "load1": load}
        logger.info("slicing %-8s %.1f s (%d factors) worst probe %.1e moved %d", name,
                    out["cases"][name]["wall_s"], info["n_factorizations"], info["worst_probe_residual"],
                    len(info["shifted_edges"]))
    if with_dense:
        res = dos_counts(system, edges, method="dense")
        out["dense"] = [int(c) for c in res.count]
    counts = [tuple(c["count"]) for c in out["cases"].values() if "count" in c]
    out["agree"] = len(set(counts)) == 1 and len(counts) == len(out["cases"])
    if with_dense:
        out["agree_with_dense"] = all(list(c) == out["dense"] for c in counts)
    return out


def summary(rows, loaded):
    """Per N: qdldl's factor time against the others and whether every accuracy check passed."""
    out = {}
    for row in rows:
        spd = row["spd"]
        fac = {}
        for name in {r["backend"] for r in spd}:
            fac[name] = statistics.median(r["factor_s"] for r in spd if r["backend"] == name)
        rec = {"median_spd_factor_s": fac,
               "worst_spd_backward_error": {name: max(r["backward_error"] for r in spd if r["backend"] == name)
                                            for name in fac},
               "inertia_agree": all(r["agree"] for r in row["inertia"]),
               "slicing_agree": row["slicing"]["agree"]}
        if "agree_with_dense" in row["slicing"]:
            rec["slicing_agree_with_dense"] = row["slicing"]["agree_with_dense"]
        if "qdldl" in fac:
            rec["qdldl_factor_over"] = {name: fac["qdldl"] / t for name, t in fac.items() if name != "qdldl"}
        out[str(row["N"])] = rec
    out["timings_of_record"] = not loaded
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    with _harness.pin_threads(args.threads):
        from pipeline import linalg
        from pipeline.dos_methods import PIVOT_RTOL
        from pipeline.matrices import linear_system
        from pipeline.packing_io import read_packing

        record = _harness.run_info(("numpy", "scipy", "numba", "qdldl", "pypardiso", "mkl", "cvxopt"))
        installed = linalg.available_backends()
        backends = [name for name in ("superlu", "pardiso", "cvxopt", "qdldl") if name in installed]
        indefinite = [name for name in ("superlu", "pardiso", "qdldl") if name in installed]
        record.update(threads=args.threads, repeat=args.repeat, pressure=PRESSURE, beta=1.0, n_rhs=N_RHS,
                      spd_shifts=list(SPD_SHIFTS), inertia_shifts=list(INERTIA_SHIFTS), pivot_rtol=PIVOT_RTOL,
                      backends=backends, indefinite_backends=indefinite,
                      auto_preference=list(linalg.PREFERENCE), by_name_only=list(linalg.BY_NAME_ONLY), rows=[])
        rng = np.random.default_rng(0)
        for n in args.sizes:
            path = SAMPLES / f"N{n}_p{PRESSURE:.2e}_k0.nc"
            system = linear_system(read_packing(path), beta=1.0)
            k, b = system.stiffness.tocsc(), system.damping.tocsc()
            row = {"N": n, "packing": str(path.relative_to(ROOT)), "packing_sha256": sha256(path),
                   "n_interior": int(k.shape[0]), "loadavg_before": _harness.load_average()}
            row["spd"] = spd_cases(linalg, k, b, backends, args.repeat, rng)
            row["inertia"] = inertia_cases(linalg, PIVOT_RTOL, k, b, indefinite, rng)
            row["slicing"] = slicing_cases(linalg, system, indefinite, n <= DENSE_MAX_N)
            row["loadavg_after"] = _harness.load_average()
            record["rows"].append(row)
            record["loadavg_end"] = _harness.load_average()
            _harness.write_json(record, args.out)  # incrementally: a stopped run keeps its finished sizes
        loads = [x for row in record["rows"] for x in (row["loadavg_before"][0], row["loadavg_after"][0])]
        cores = record["machine"].get("nproc_available") or record["machine"]["nproc"]
        loaded = max(loads + [record["loadavg_start"][0]]) > LOADED_PER_CORE * cores
        record["under_load"] = loaded
        record["note"] = (
            "Timings under load (1-minute load average up to "
            f"{max(loads + [record['loadavg_start'][0]]):.1f} on {cores} cores, a long study running): only the "
            "accuracy columns (residual, backward_error, max_rel_diff_to_superlu, inertia, probe_residual, "
            "slicing counts) are of record; the times compare backends only roughly, interleaved in the same run."
            if loaded else "Quiet machine: timings and accuracy columns are of record.")
        record["summary"] = summary(record["rows"], loaded)
        record["date_utc_end"] = _harness.utc_now()
        _harness.write_json(record, args.out)
        logger.info("wrote %s", args.out)


if __name__ == "__main__":
    main()
