"""Experiment (issue 25): the k slowest eigenrates by ``windows``, block-krylov, shift-invert and LOBPCG with a factor.

For N in ``--sizes`` (default 256 1024), p = 1e-4, beta = 1, k in ``--ks`` (default 50 200; a k whose
LOBPCG block ``k + guard`` exceeds a fifth of the ``2N' - 1`` modes is skipped for every method):

* ``windows``       :func:`pipeline.modes_windows.windows` (default windows, block 8);
* ``windows-1``     the same with one window: shift-invert at 0 and one inertia count that certifies it;
* ``block-krylov``  :func:`pipeline.modes_methods.block_krylov` (the default eigensolver for k);
* ``shift-invert``  :func:`pipeline.modes_methods.shift_invert` (ARPACK);
* ``lobpcg-factor`` :func:`scipy.sparse.linalg.lobpcg` on the Jacobi-scaled condensed pencil
  ``D K_kk D y = s D S D y`` (as ``pipeline.modes_methods.lobpcg``), preconditioned not by AMG but by
  the exact ``(D (K_kk + sigma S) D)^-1``: one sparse factorisation of the interior ``K + sigma B``
  (positive definite for sigma > 0; the strain as a dense border), whose condensed solve
  ``((K_b + sigma B_b)^-1 (r, 0))_kk = (K_kk + sigma S)^-1 r`` applies it to the whole block at once
  (one multi-column triangular solve).  ``sigma = 1.1 s_k`` of the block-krylov rates (just above the
  wanted band), a block of ``k + guard`` vectors (``guard = max(8, k // 10)``); ``lobpcg-factor-inside``
  the same with ``sigma = 0.5 s_k`` (inside the band) and ``guard = max(8, k // 4)``; rounds of warm restarts
  whose absolute tolerance is tightened to ``tol / 3`` of the current slowest rate (at most 4 rounds of
  at most ``--lobpcg-maxiter`` iterations); its count is checked by inertia: exactly k eigenrates below
  ``s_k (1 + 1e-6)`` (:class:`pipeline.pencil.ShiftedPencil`).

Each method runs on a fresh :class:`pipeline.matrices.LinearSystem` (its factorisations inside the
timing) in ``--repeat`` interleaved rounds with one hand-written SuperLU factorisation of the full
``K + B`` (the unit of ``benchmarks/scale_benchmark.py``); recorded: median seconds and units,
operator applications or iterations, the worst relative residual on the condensed pencil (every
method's own definition, ``||K x - s S x|| / (||K x|| + |s| ||S x||)``) and the worst relative
difference of its rates from block-krylov's; for ``windows`` the edges and counts per window; the
load (``uptime``) before and after every case.  Writes ``results/benchmarks/modes_windows.json``.

Run (one BLAS thread; on a loaded machine the timings are indicative only)::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/modes_windows_benchmark.py --sizes 256 1024 --repeat 1
"""

from __future__ import annotations

import argparse
import subprocess
import time
import warnings
from pathlib import Path

import _harness
import numpy as np
import scale_benchmark

from pipeline.errors import JamrheoError

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "benchmarks" / "modes_windows.json"
METHODS = ("windows", "windows-1", "block-krylov", "shift-invert", "lobpcg-factor", "lobpcg-factor-inside")
#: LOBPCG variants: (sigma / s_k, guard as a function of k)
LOBPCG = {"lobpcg-factor": (1.1, lambda k: max(8, k // 10)), "lobpcg-factor-inside": (0.5, lambda k: max(8, k // 4))}


def uptime() -> str:
    """The ``uptime`` line (load averages)."""
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def condensed_residual(system, s, x):
    """``||K x - s S x|| / (||K x|| + |s| ||S x||)`` per column, S matrix-free."""
    from pipeline.matrices import condensed_damping_operator

    kx = np.asarray(system.condensed_stiffness() @ x)
    sx = np.asarray(condensed_damping_operator(system).matmat(np.ascontiguousarray(x)))
    r = kx - sx * s[None, :]
    return np.linalg.norm(r, axis=0) / (np.linalg.norm(kx, axis=0) + np.abs(s) * np.linalg.norm(sx, axis=0))


def shifted_solver(system, sigma):
    """``r -> (K_kk + sigma S)^-1 r`` from one factorisation of the interior ``K + sigma B`` (strain a border)."""
    from pipeline import linalg

    nd = system.n_displacement
    a = (system.stiffness + sigma * system.damping).tocsc()
    factor = linalg.factorize(a, "K + sigma B")
    border = linalg.BorderedSolve(factor, system.stiffness_strain + sigma * system.damping_strain,
                                  system.stiffness_corner + sigma * system.damping_corner)

    def solve(r):
        r = np.asarray(r).reshape(nd + 1, -1)
        rhs = np.zeros((system.n_interior + 1, r.shape[1]))
        rhs[:nd], rhs[-1] = r[:-1], r[-1]
        x, xg = border.solve(rhs)
        return np.vstack([x[:nd], xg[None, :]])

    return solve, factor.backend


def lobpcg_factor(system, k, sigma, *, guard=None, tol=1e-8, maxiter=100, rounds=4, seed=0):
    """LOBPCG preconditioned by the exact shifted inverse (module docstring): rates, vectors, details."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from pipeline.matrices import condensed_damping_operator

    n = system.n_condensed
    guard = max(8, k // 10) if guard is None else int(guard)
    m = k + guard
    kk0 = system.condensed_stiffness()
    s_op0 = condensed_damping_operator(system)
    scale = 1.0 / np.sqrt(system.bordered_damping().diagonal()[system.condensed_index])
    kk = (sp.diags(scale) @ kk0 @ sp.diags(scale)).tocsr()

    def s_mv(x):
        x2 = np.asarray(x).reshape(n, -1)
        return scale[:, None] * np.asarray(s_op0.matmat(scale[:, None] * x2))

    solve, backend = shifted_solver(system, sigma)

    def prec_mv(x):  # (D (K + sigma S) D)^-1 = D^-1 (K + sigma S)^-1 D^-1: one multi-column solve per block
        x2 = np.asarray(x).reshape(n, -1)
        return solve(x2 / scale[:, None]) / scale[:, None]

    s_op = spla.LinearOperator((n, n), matvec=s_mv, matmat=s_mv, dtype=float)
    prec = spla.LinearOperator((n, n), matvec=prec_mv, matmat=prec_mv, dtype=float)
    x = np.random.default_rng(seed).standard_normal((n, m))
    abs_tol, history, total = tol, [], 0
    for rnd in range(rounds):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            w, v, lam = spla.lobpcg(kk, x, B=s_op, M=prec, tol=abs_tol, maxiter=maxiter, largest=False,
                                    retLambdaHistory=True)
        order = np.argsort(w)
        w, v = w[order], v[:, order]
        its = len(lam) - 1
        total += its
        rel = condensed_residual(system, w[:k], scale[:, None] * v[:, :k])
        history.append({"round": rnd, "iterations": its, "abs_tol": abs_tol, "worst_residual": float(rel.max()),
                        "warnings": [str(c.message).splitlines()[0][:100] for c in caught][:2]})
        if rel.max() <= tol:
            break
        x = v
        abs_tol = max(min(abs_tol, tol / 3 * float(w[0])), 1e-15 * float(w[0]))
    return w[:k], scale[:, None] * v[:, :k], total, {"block": m, "guard": guard, "sigma": sigma,
                                                      "backend": backend, "rounds": history}


def run_method(name, geom, k, s_k, seed):
    """One timed run on a fresh system: (seconds, rates, vectors, iterations, info)."""
    from pipeline.matrices import linear_system
    from pipeline.modes_methods import block_krylov, shift_invert
    from pipeline.modes_windows import windows

    system = linear_system(geom, beta=1.0)
    t0 = time.perf_counter()
    if name in LOBPCG:
        frac, guard = LOBPCG[name]
        s, x, its, info = lobpcg_factor(system, k, frac * s_k, guard=guard(k), seed=seed)
    else:
        fn = {"windows": windows, "windows-1": windows, "block-krylov": block_krylov,
              "shift-invert": shift_invert}[name]
        res = fn(system, k, tol=1e-8, seed=seed, **({"n_windows": 1} if name == "windows-1" else {}))
        s, x, its, info = res.eigenrate, res.vectors, res.iterations, dict(res.info)
    seconds = time.perf_counter() - t0
    return seconds, s, x, its, info, system


def inertia_check(system, s, k):
    """Eigenrates below ``s_k (1 + 1e-6)`` by inertia (k if no slow mode was missed)."""
    from pipeline.pencil import ShiftedPencil

    pencil = ShiftedPencil(system, "auto", np.random.default_rng(0))
    return int(pencil.count(float(s[k - 1]) * (1 + 1e-6)).count)


def case(n, k, repeat, seed=1):
    """All methods at one (N, k): the row of the record."""
    from pipeline.packing import contact_geometry

    packing, _ = scale_benchmark.get_packing(n, 1e-4)
    geom = contact_geometry(packing)
    full = scale_benchmark.unit_matrix(geom)
    row = {"n": n, "k": k, "pressure": 1e-4, "beta": 1.0, "uptime_before": uptime(), "methods": {}}
    ref = run_method("block-krylov", geom, k, None, seed)[1]  # s_k: lobpcg-factor's sigma just above the band
    s_k = float(ref[-1])
    times = {name: [] for name in ("unit", *METHODS)}
    last = {}
    for _ in range(repeat):
        for name in times:
            if name == "unit":
                times[name].append(scale_benchmark.time_unit(full)[0])
                continue
            try:
                out = run_method(name, geom, k, s_k, seed)
            except JamrheoError as exc:  # a failed method is recorded, not hidden
                last[name] = exc
                times[name].append(float("nan"))
                continue
            times[name].append(out[0])
            last[name] = out
    unit = float(np.median(times["unit"]))
    row["unit_s"], row["unit_times"] = unit, times["unit"]
    for name in METHODS:
        if isinstance(last[name], Exception):
            row["methods"][name] = {"failed": f"{type(last[name]).__name__}: {last[name]}"}
            continue
        _, s, x, its, info, system = last[name]
        res = condensed_residual(system, s, x)
        entry = {"median_s": float(np.median(times[name])), "times": times[name],
                 "units": float(np.median(times[name])) / unit, "iterations": int(its),
                 "worst_residual": float(res.max()), "all_within_1e-8": bool(res.max() <= 1e-8),
                 "worst_relative_difference_vs_block_krylov": float(np.max(np.abs(s / ref - 1)))}
        if name.startswith("windows"):
            entry["windows"] = [{key: w[key] for key in ("lower", "upper", "shift", "count", "found", "basis",
                                                         "applications", "count_below_shift")}
                                for w in info["windows"]]
            entry.update({key: info[key] for key in ("edges", "counts", "n_factorizations", "n_found")})
            entry["parts_s"] = info["times"]  # seconds per part of the last run (factor, solve, s, orth, ...)
        elif name in LOBPCG:
            entry.update(info)
            entry["inertia_count_below_s_k"] = inertia_check(system, s, k)
        else:
            entry["info"] = {key: v for key, v in info.items() if key not in ("times",)}
        row["methods"][name] = entry
    row["uptime_after"] = uptime()
    print(f"N={n} k={k} unit {unit:.3f} s: " + "; ".join(
        f"{m} {r['median_s']:.2f} s = {r['units']:.1f} u, res {r['worst_residual']:.1e}, "
        f"diff {r['worst_relative_difference_vs_block_krylov']:.1e}" if "median_s" in r else f"{m} FAILED"
        for m, r in row["methods"].items()), flush=True)
    return row


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 1024])
    parser.add_argument("--ks", type=int, nargs="+", default=[50, 200])
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    from pipeline import linalg

    # import the optional backends before any timing (pypardiso's import searches the disk for MKL: seconds)
    backends = linalg.available_backends()
    with _harness.pin_threads(args.threads):
        record = {**_harness.run_info(("numpy", "scipy")), "blas_threads": args.threads,
                  "uptime_start": uptime(), "backends_available": list(backends),
                  "note": ("the load of every row is in its uptime lines; timings count only where it is below ~1.2 "
                           "(one BLAS thread on 2 cores); the residuals, counts and agreement of the rates do "
                           "not depend on the load"),
                  "rows": []}
        for n in args.sizes:
            for k in args.ks:
                if 5 * (k + max(8, k // 4)) > 2 * n - 1:
                    print(f"N={n} k={k}: skipped (a LOBPCG block of k + guard needs 5 (k + guard) modes)")
                    continue
                record["rows"].append(case(n, k, args.repeat))
                record["uptime_end"] = uptime()
                _harness.write_json(record, OUT)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
