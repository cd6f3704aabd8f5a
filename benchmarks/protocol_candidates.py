"""FIRE steps and CPU time of the jamming protocols (issue 22): candidates against the baseline in one run.

``make_packing(N, p, seed=s, protocol=...)`` for every protocol asked for,
interleaved per (N, p, seed) so that the baseline ``"fire"`` is measured in
the same run and under the same load. Per run: FIRE steps (split into the
ladder's rungs and the target stage), Newton iterations, process CPU time,
wall time, load. FIRE steps are deterministic and the robust number on a
shared machine; CPU time is not inflated by descheduling (one thread).

Each finished run is appended to a JSON-lines cache beside the output, so an
interrupted run resumes; ``results/benchmarks/packing_protocols.json`` is
written from the cache at the end (sums over seeds per protocol, N, p).

Usage::

    OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 python benchmarks/protocol_candidates.py --n 1024 4096
        --pressures 1e-6 --seeds 1 2 3 --protocols fire ladder ladder-predictor    (one line)
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import _harness

OUT = Path(__file__).resolve().parents[1] / "results" / "benchmarks" / "packing_protocols.json"


def one(n, p, seed, protocol):
    from pipeline.errors import ConvergenceError
    from pipeline.jamming import make_packing
    from pipeline.packing import describe_packing

    stages = {}

    def progress(stage, step, residual, pressure):
        if stage != "newton":
            stages[stage] = step

    load = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    row = {"n": n, "pressure": p, "seed": seed, "protocol": protocol, "load_start": load}
    try:
        pk = make_packing(n, p, seed=seed, protocol=protocol, progress=progress)
    except ConvergenceError as exc:
        row.update(failed=str(exc), cpu_s=time.process_time() - c0, wall_s=time.perf_counter() - t0)
        return row
    rung = stages.get("decompress", 0)
    info = describe_packing(pk)
    row.update(fire_steps=int(pk.n_iterations), rung_steps=int(rung), target_steps=int(pk.n_iterations - rung),
               newton_iterations=int(pk.meta["newton_iterations"]), cpu_s=time.process_time() - c0,
               wall_s=time.perf_counter() - t0, residual=float(info["residual"]),
               residual_floor=float(pk.meta["residual_floor"]), pressure_error=float(info["pressure"] / p - 1),
               phi=float(pk.phi), delta_z=float(pk.meta["delta_z"]), load_end=os.getloadavg()[0])
    return row


def summarise(rows):
    groups = {}
    for r in rows:
        groups.setdefault((r["n"], r["pressure"], r["protocol"]), []).append(r)
    out = []
    for (n, p, prot), rs in sorted(groups.items()):
        ok = [r for r in rs if "failed" not in r]
        out.append({"n": n, "pressure": p, "protocol": prot, "seeds": sorted(r["seed"] for r in rs),
                    "failed": len(rs) - len(ok), "fire_steps": sum(r["fire_steps"] for r in ok),
                    "rung_steps": sum(r["rung_steps"] for r in ok), "cpu_s": sum(r["cpu_s"] for r in ok)})
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1024])
    ap.add_argument("--pressures", type=float, nargs="+", default=[1e-6])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--protocols", nargs="+", default=["fire", "ladder"])
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    _harness.pin_threads(1)
    cache = args.out.with_suffix(".jsonl")
    rows = [json.loads(line) for line in cache.read_text().splitlines()] if cache.exists() else []
    done = {(r["n"], r["pressure"], r["seed"], r["protocol"]) for r in rows}
    for n in args.n:
        for p in args.pressures:
            for seed in args.seeds:
                for prot in args.protocols:
                    if (n, p, seed, prot) in done:
                        continue
                    row = one(n, p, seed, prot)
                    print(row, flush=True)
                    rows.append(row)
                    with cache.open("a") as f:
                        f.write(json.dumps(row) + "\n")
    record = {**_harness.run_info(), "rows": rows, "summary": summarise(rows)}
    _harness.write_json(record, args.out)


if __name__ == "__main__":
    main()
