"""The seed-to-seed spread of make_packing's wall time (one seed's time is one draw of a chaotic minimisation).

``make_packing(N, p, seed)`` for several seeds on all of Numba's threads
(the parallel FIRE kernel from N = 8192), with wall and CPU time, FIRE steps
and load per seed.  Writes ``results/benchmarks/packing_seeds.json``.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/packing_seeds.py [--n 16384] [--pressure 1e-4] [--seeds 1 2 3]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import _harness
import numba
import numpy as np

from pipeline.jamming import make_packing

OUT = Path(__file__).resolve().parents[1] / "results" / "benchmarks" / "packing_seeds.json"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=16384)
    ap.add_argument("--pressure", type=float, default=1e-4)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    args = ap.parse_args(argv)
    record = {**_harness.run_info(), "numba_threads": numba.get_num_threads(), "n": args.n,
              "pressure": args.pressure, "loadavg_start": _harness.load_average(), "rows": []}
    for seed in args.seeds:
        t0, c0 = time.perf_counter(), time.process_time()
        pk = make_packing(args.n, args.pressure, seed=seed)
        record["rows"].append({"seed": seed, "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                               "fire_steps": int(pk.n_iterations), "residual": float(pk.residual),
                               "load": os.getloadavg()[0]})
        print(record["rows"][-1], flush=True)
    walls = [r["wall_s"] for r in record["rows"]]
    record["wall_median_s"], record["wall_range_s"] = float(np.median(walls)), [min(walls), max(walls)]
    record["loadavg_end"] = _harness.load_average()
    _harness.write_json(record, OUT)


if __name__ == "__main__":
    main()
