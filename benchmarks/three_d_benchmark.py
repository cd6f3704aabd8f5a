"""Issue 26: spheres against disks, and the G* methods in three dimensions.

Two sections, each timed with its baseline in the same run (one BLAS thread; the load before and
after every row is recorded):

``targets``
    The issue's target: a 3D packing and its G* at N = 8000 within the time the same code takes
    for 2D at N = 16384. For each pressure of ``--pressures`` and seed of ``--seeds``:
    ``make_packing(16384, p, seed)`` (disks: the parallel FIRE kernel on up to ``--fire-threads``
    threads) and ``make_packing(8000, p, seed, dim=3)`` (spheres: the serial 3D kernel), wall and
    CPU time and FIRE steps; then ``linear_system(beta=1)`` and ``complex_shear_modulus`` at 36
    frequencies on 1e-4 ... 1e2 by ``auto`` (its choice recorded), wall time and the worst
    residual and certified bound. The ratio 3D / 2D of packing, of G* and of both is the figure
    of record.

``chart``
    ``amg`` against ``krylov`` and ``direct`` for spheres at N in ``--chart-sizes`` (default
    1000 3375 8000 27000), p in ``--chart-pressures`` (default 1e-2 1e-4), beta = 1, 12
    frequencies on 1e-4 ... 1e2: median wall time of ``--repeat`` rounds, the worst relative
    difference of G* from ``direct`` (itself checked by its residual), the unit (one hand-written
    SuperLU factorisation of the full K + B, ``benchmarks/scale_benchmark.py``) and its fill
    nnz(L + U) against nnz(K + B), and the peak resident memory of each method (a child process per
    method: its ``ru_maxrss`` after the solve less before it). Disks at the same number of degrees of
    freedom are not charted here: ``scale.json`` holds them.

Packings are cached under ``results/benchmarks/packings/`` (not versioned). Writes
``results/benchmarks/three_d.json``::

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/three_d_benchmark.py --sections targets chart
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import _harness
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "benchmarks" / "three_d.json"
PACK_DIR = ROOT / "results" / "benchmarks" / "packings"
OMEGA_TARGET = np.logspace(-4, 2, 36)
OMEGA_CHART = np.logspace(-4, 2, 12)
CHART_METHODS = ("direct", "krylov", "amg")


def _packing_path(n, p, seed, dim):
    return PACK_DIR / (f"N{n}_p{p:.0e}_s{seed}" + ("_d3" if dim == 3 else "") + ".nc")


def timed_packing(n, p, seed, dim, threads, cached=True):
    """make_packing timed (and cached): (packing, {wall, cpu, fire_steps} or None if from the cache).

    ``cached=False``: made (and timed) even if the cache holds it (the targets are about that time).
    """
    import numba

    from pipeline.jamming import make_packing
    from pipeline.packing_io import read_packing, write_packing

    path = _packing_path(n, p, seed, dim)
    if cached and path.exists():
        return read_packing(path), None
    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    wall, cpu = time.perf_counter(), time.process_time()
    packing = make_packing(n, p, seed=seed, dim=dim)
    cost = {"wall_s": time.perf_counter() - wall, "cpu_s": time.process_time() - cpu,
            "fire_steps": int(packing.n_iterations), "newton_iterations": int(packing.meta["newton_iterations"]),
            "numba_threads": threads}
    PACK_DIR.mkdir(parents=True, exist_ok=True)
    write_packing(packing, path)
    return packing, cost


def timed_gstar(packing, omega, method):
    """linear_system + complex_shear_modulus timed: a dict of the row."""
    from pipeline.matrices import linear_system
    from pipeline.response import complex_shear_modulus

    t0 = time.perf_counter()
    system = linear_system(packing, beta=1.0)
    t1 = time.perf_counter()
    res = complex_shear_modulus(system, omega, method=method)
    t2 = time.perf_counter()
    bound = res.error_bound if res.error_bound is not None else np.full(len(omega), np.nan)
    return res, {"assembly_s": t1 - t0, "gstar_s": t2 - t1, "requested": res.requested,
                 "methods": sorted(set(res.method.tolist())), "fallbacks": int(np.count_nonzero(res.fallback)),
                 "worst_residual": float(np.max(res.residual)),
                 "worst_error_bound": float(np.nanmax(bound)) if np.isfinite(bound).any() else None,
                 "dof": int(system.stiffness.shape[0])}


def targets_section(pressures, seeds, threads):
    rows = []
    for p in pressures:
        for seed in seeds:
            row = {"pressure": p, "seed": seed, "load_before": _harness.load_average()}
            for label, n, dim in (("disks_16384", 16384, 2), ("spheres_8000", 8000, 3)):
                packing, cost = timed_packing(n, p, seed, dim, threads, cached=False)
                _, gstar = timed_gstar(packing, OMEGA_TARGET, "auto")
                row[label] = {"n": n, "dim": dim, "packing": cost, "gstar": gstar,
                              "z": float(packing.meta["z"]), "n_rattlers": int(packing.meta["n_rattlers"])}
                print(f"p={p:g} seed={seed} {label}: packing {cost and round(cost['wall_s'], 1)} s, "
                      f"G* {gstar['gstar_s']:.2f} s ({gstar['methods']})", flush=True)
            a, b = row["disks_16384"], row["spheres_8000"]
            if a["packing"] and b["packing"]:
                row["ratio_3d_over_2d"] = {
                    "packing_wall": b["packing"]["wall_s"] / a["packing"]["wall_s"],
                    "gstar": b["gstar"]["gstar_s"] / a["gstar"]["gstar_s"],
                    "both": (b["packing"]["wall_s"] + b["gstar"]["assembly_s"] + b["gstar"]["gstar_s"])
                    / (a["packing"]["wall_s"] + a["gstar"]["assembly_s"] + a["gstar"]["gstar_s"])}
            row["load_after"] = _harness.load_average()
            rows.append(row)
    return rows


def _child_case(n, p, seed, method):
    """In a child process: one method on one packing; prints a JSON line (time, G*, memory)."""
    from pipeline.matrices import linear_system
    from pipeline.packing_io import read_packing
    from pipeline.response import complex_shear_modulus

    with _harness.pin_threads(1):
        packing = read_packing(_packing_path(n, p, seed, 3))
        system = linear_system(packing, beta=1.0)
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t0 = time.perf_counter()
        res = complex_shear_modulus(system, OMEGA_CHART, method=method, on_failure="fail")
        took = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"seconds": took, "peak_rss_increase_mb": (after - before) / 1024.0,
                      "worst_residual": float(np.max(res.residual)),
                      "modulus": [[float(g.real), float(g.imag)] for g in res.modulus]}))


def _run_child(n, p, seed, method):
    cmd = [sys.executable, __file__, "--child", str(n), repr(p), str(seed), method]
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        return {"failed": (out.stderr.strip().splitlines() or ["no output"])[-1]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def chart_section(sizes, pressures, repeat, seed=1, record=None):
    """The chart's rows; with ``record``, each row is written to ``three_d.json`` as soon as it is done."""
    from scale_benchmark import time_unit, unit_matrix

    from pipeline.packing import contact_geometry

    rows = []
    for n in sizes:
        for p in pressures:
            packing, cost = timed_packing(n, p, seed, 3, 1)
            full = unit_matrix(contact_geometry(packing))
            row = {"n": n, "pressure": p, "seed": seed, "packing": cost, "load_before": _harness.load_average(),
                   "nnz_k_plus_b": int(full.nnz), "methods": {}}
            units, fills = [], []
            runs = {m: [] for m in CHART_METHODS}
            for _ in range(repeat):
                unit, fill = time_unit(full)
                units.append(unit)
                fills.append(fill)
                for m in CHART_METHODS:
                    runs[m].append(_run_child(n, p, seed, m))
            row["unit_s"], row["unit_fill_nnz"] = float(np.median(units)), int(fills[-1])
            row["fill_ratio"] = fills[-1] / full.nnz
            ref = runs["direct"][-1]
            ref_g = None if "failed" in ref else np.array([complex(*g) for g in ref["modulus"]])
            for m, outs in runs.items():
                ok = [o for o in outs if "failed" not in o]
                if not ok:
                    row["methods"][m] = {"failed": outs[-1]["failed"]}
                    continue
                g = np.array([complex(*x) for x in ok[-1]["modulus"]])
                entry = {"median_s": float(np.median([o["seconds"] for o in ok])),
                         "times": [o["seconds"] for o in ok],
                         "units": float(np.median([o["seconds"] for o in ok])) / row["unit_s"],
                         "worst_residual": ok[-1]["worst_residual"],
                         "peak_rss_increase_mb": max(o["peak_rss_increase_mb"] for o in ok),
                         "failed_rounds": len(outs) - len(ok)}
                if ref_g is not None:
                    entry["worst_relative_difference_vs_direct"] = float(np.max(np.abs(g / ref_g - 1)))
                row["methods"][m] = entry
            row["load_after"] = _harness.load_average()
            print(f"N={n} p={p:g}: unit {row['unit_s']:.3f} s, fill {row['fill_ratio']:.1f}x; " + "; ".join(
                f"{m} {e['median_s']:.2f} s, diff {e.get('worst_relative_difference_vs_direct', float('nan')):.1e}, "
                f"{e['peak_rss_increase_mb']:.0f} MB" if "median_s" in e else f"{m} FAILED"
                for m, e in row["methods"].items()), flush=True)
            rows.append(row)
            if record is not None:  # a stopped run keeps its finished rows
                record["chart"]["rows"] = rows
                _harness.write_json(record, OUT)
    return rows


def main(argv=None):
    if argv is None and len(sys.argv) > 1 and sys.argv[1] == "--child":
        n, p, seed, method = sys.argv[2:6]
        return _child_case(int(n), float(p), int(seed), method)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sections", nargs="+", choices=("targets", "chart"), default=["targets", "chart"])
    parser.add_argument("--pressures", type=float, nargs="+", default=[1e-2, 1e-4])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1])
    parser.add_argument("--fire-threads", type=int, default=2)
    parser.add_argument("--chart-sizes", type=int, nargs="+", default=[1000, 3375, 8000, 27000])
    parser.add_argument("--chart-pressures", type=float, nargs="+", default=[1e-2, 1e-4])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    record = json.loads(OUT.read_text()) if OUT.exists() else {}
    with _harness.pin_threads(1):
        record.update({**_harness.run_info(), "command": "python benchmarks/three_d_benchmark.py "
                       + " ".join(sys.argv[1:]), "load_start": _harness.load_average()})
        if "targets" in args.sections:
            record["targets"] = {"omega": [OMEGA_TARGET[0], OMEGA_TARGET[-1], len(OMEGA_TARGET)],
                                 "rows": targets_section(args.pressures, args.seeds, args.fire_threads)}
            _harness.write_json(record, OUT)
        if "chart" in args.sections:
            record["chart"] = {"omega": [OMEGA_CHART[0], OMEGA_CHART[-1], len(OMEGA_CHART)], "rows": [],
                               "load_start": _harness.load_average()}
            chart_section(args.chart_sizes, args.chart_pressures, args.repeat, record=record)
        record["load_end"] = _harness.load_average()
        _harness.write_json(record, OUT)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
