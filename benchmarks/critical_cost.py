"""What the critical study (configs/critical.toml, issue 24) costs at p = 1e-6 .. 1e-7, and its slowest rate.

For each (N, p, seed) of the plan: ``make_packing(N, p, seed=seed, protocol="ladder")`` with the study's
ensemble (polydisperse 0.2) on one thread, recording FIRE steps, Newton iterations, process CPU time,
Delta z and the force residual; then the slowest relaxational rates at beta = 1 (the k = 6 slowest modes of
eq. geneigprob, :func:`pipeline.modes.relaxational_modes`), which set how low the D(s) bins must reach.
One JSON line per packing is appended to ``results/benchmarks/critical_cost.jsonl`` (resumable: a finished
(N, p, seed) is not made again).

Usage::

    OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 nice -n 5 python benchmarks/critical_cost.py [--plan small|all]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "benchmarks" / "critical_cost.jsonl"
#: (N, p, seeds): the small sizes first (they give the slowest rate in minutes), then N = 4096 at 1e-7.
PLAN = ((256, 1e-7, (1, 2, 3)), (1024, 1e-6, (1, 2, 3)), (1024, 1e-7, (1, 2, 3)), (4096, 1e-7, (1, 2)))


def one(n, p, seed):
    import numpy as np

    from pipeline import modes_methods
    from pipeline.jamming import make_packing
    from pipeline.matrices import linear_system
    from pipeline.packing import describe_packing

    row = {"n": n, "pressure": p, "seed": seed, "protocol": "ladder", "load_start": os.getloadavg()[0]}
    c0, t0 = time.process_time(), time.perf_counter()
    pk = make_packing(n, p, seed=seed, distribution="polydisperse", polydispersity=0.2, protocol="ladder")
    row.update(cpu_s=time.process_time() - c0, wall_s=time.perf_counter() - t0, fire_steps=int(pk.n_iterations),
               newton_iterations=int(pk.meta["newton_iterations"]), delta_z=float(pk.meta["delta_z"]),
               n_rattlers=int(pk.meta["n_rattlers"]), residual=float(describe_packing(pk)["residual"]),
               phi=float(pk.phi))
    c1 = time.process_time()
    system = linear_system(pk, beta=1.0)
    # the eigensolver itself (eigenrates only: the diagnostics of pipeline.modes are not needed here)
    method = "dense" if n <= 1024 else "shift_invert"
    pairs = getattr(modes_methods, method)(system, 6, tol=1e-8)
    s = np.sort(np.asarray(pairs.eigenrate, float))
    row.update(slowest_rates=[float(v) for v in s[:6]], modes_cpu_s=time.process_time() - c1,
               modes_method=method, load_end=os.getloadavg()[0])
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", choices=("small", "all"), default="all", help="small: N <= 1024 only")
    args = ap.parse_args()
    done = set()
    if OUT.exists():
        for line in OUT.read_text().splitlines():
            r = json.loads(line)
            done.add((r["n"], r["pressure"], r["seed"]))
    for n, p, seeds in PLAN:
        if args.plan == "small" and n > 1024:
            continue
        for seed in seeds:
            if (n, p, seed) in done:
                continue
            row = one(n, p, seed)
            with OUT.open("a") as fh:
                fh.write(json.dumps(row) + "\n")
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
