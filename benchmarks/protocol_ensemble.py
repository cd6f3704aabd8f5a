"""The same physics from two jamming protocols (issue 22, part 3): ensembles of Delta z, phi and G0.

For each N, p and protocol, ``make_packing(N, p, seed=s, protocol=...)`` for
seeds ``1 .. --packings``; per packing phi, Delta z (= z - 4 over the
non-rattlers), the quasistatic shear modulus G0
(:func:`pipeline.response.quasistatic_limits`, no pre-stress, beta = 1: G0
does not depend on beta), the force residual recomputed from the positions
(:func:`pipeline.packing.describe_packing`) against the tolerance and the
round-off floor, FIRE steps and CPU time. Then per N and p, over the seeds
both protocols have made: means with standard errors, the difference in
units of the combined standard error, the two-sample Kolmogorov-Smirnov
p-value (``scipy.stats.ks_2samp``) of ``--candidate`` against ``--baseline``
(``same``: within 2 combined SE and KS p > 0.01), and per seed whether the
two packings are the same minimum (the same contact network; positions).
``--thread-check N P SEED`` makes one packing on 1 and on 2 Numba threads.

Runs seed-outermost (a run stopped part-way leaves every N, p with nearly
the same number of packings), appending each packing's record to a
JSON-lines cache, so it resumes where it stopped. Writes
``results/benchmarks/protocol_ensemble.json``.

Usage::

    OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 nice -n 5 python benchmarks/protocol_ensemble.py [--shard K/M]
        [--n 1024 4096] [--pressures 1e-3 1e-5 1e-6] [--packings 30] [--protocols fire ladder]  (one line)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
import warnings
from pathlib import Path

import _harness
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "benchmarks" / "protocol_ensemble.json"
QUANTITIES = ("delta_z", "phi", "g0")
#: the packings themselves (positions, box, contacts), for the same-minimum check; not committed
PACKINGS = Path(os.environ.get("JAMRHEO_ENSEMBLE_PACKINGS", "/tmp/jamrheo_protocol_ensemble"))


def one(n, p, seed, protocol, dim=2):
    from pipeline.errors import ConvergenceError, JamrheoWarning
    from pipeline.jamming import make_packing
    from pipeline.matrices import linear_system
    from pipeline.packing import describe_packing
    from pipeline.response import quasistatic_limits

    row = {"n": n, "pressure": p, "seed": seed, "protocol": protocol, "load": os.getloadavg()[0]}
    if dim != 2:
        row["dim"] = dim
    c0 = time.process_time()
    try:
        pk = make_packing(n, p, seed=seed, protocol=protocol, **({"dim": dim} if dim != 2 else {}))
    except ConvergenceError as exc:
        row.update(failed=str(exc), cpu_s=time.process_time() - c0)
        return row
    row["cpu_s"] = time.process_time() - c0
    PACKINGS.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(PACKINGS / (f"{protocol}_N{n}_p{p:g}_s{seed}" + ("_d3" if dim == 3 else "") + ".npz"),
                        position=pk.position,
                        box=pk.box_length, contacts=pk.contacts, radius=pk.radius)
    info = describe_packing(pk)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", JamrheoWarning)  # a G0 <= 0 is recorded as it is
        g0, _ = quasistatic_limits(linear_system(pk, beta=1.0))
    bound = max(pk.meta["tolerance"], pk.meta["residual_floor"])
    row.update(phi=float(pk.phi), delta_z=float(pk.meta["delta_z"]), z=float(pk.meta["z"]), g0=float(g0),
               n_rattlers=int(pk.meta["n_rattlers"]), residual=float(info["residual"]), residual_bound=float(bound),
               balanced=bool(info["residual"] < bound and abs(info["pressure"] / p - 1) < 0.01),
               pressure_error=float(info["pressure"] / p - 1), fire_steps=int(pk.n_iterations),
               newton_iterations=int(pk.meta["newton_iterations"]),
               position_hash=_hash(pk.position, pk.box_length))
    return row


def thread_check(n, p, seed, protocol):
    """The same packing on 1 and on 2 Numba threads (the parallel kernel from N = PARALLEL_MIN_N on)."""
    import numba

    from pipeline.jamming import PARALLEL_MIN_N, make_packing

    out = {"n": n, "pressure": p, "seed": seed, "protocol": protocol, "parallel_kernel": n >= PARALLEL_MIN_N,
           "load": os.getloadavg()[0], "runs": []}
    for threads in (1, 2):
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        t0, c0 = time.perf_counter(), time.process_time()
        pk = make_packing(n, p, seed=seed, protocol=protocol)
        out["runs"].append({"threads": numba.get_num_threads(), "wall_s": time.perf_counter() - t0,
                            "cpu_s": time.process_time() - c0, "fire_steps": int(pk.n_iterations),
                            "position_hash": _hash(pk.position, pk.box_length)})
    out["identical"] = len({r["position_hash"] for r in out["runs"]}) == 1
    return out


def _hash(position, box):
    import hashlib
    return hashlib.sha256(np.ascontiguousarray(position).tobytes() + np.float64(box).tobytes()).hexdigest()[:16]


def _same_minimum(seeds, n, p, baseline, candidate):
    """Per seed made by both: the same contact network, and the largest position difference / smallest radius.

    Two force-balanced states at the same pressure with the same contact network
    are the same minimum; their positions still differ by the residual times the
    compliance of the softest modes (up to ~1e-5 radii near jamming at tolerance 1e-10).
    """
    same, shifts = 0, []
    for seed in seeds:
        try:
            a = np.load(PACKINGS / f"{baseline}_N{n}_p{p:g}_s{seed}.npz")
            b = np.load(PACKINGS / f"{candidate}_N{n}_p{p:g}_s{seed}.npz")
        except FileNotFoundError:
            continue
        box = float(a["box"])
        d = b["position"] - a["position"]
        d -= box * np.round(d / box)
        shift = float(np.abs(d).max() / a["radius"].min())
        ca = {tuple(c) for c in np.sort(a["contacts"], axis=1).tolist()}
        cb = {tuple(c) for c in np.sort(b["contacts"], axis=1).tolist()}
        shifts.append(shift)
        same += bool(ca == cb)
    return {"compared": len(shifts), "same_contact_network": same,
            "shift_over_radius_max": float(np.max(shifts)) if shifts else None}


def compare(rows, baseline, candidate):
    from scipy.stats import ks_2samp

    out = []
    keys = sorted({(r["n"], r["pressure"]) for r in rows})
    for n, p in keys:
        sel = {prot: [r for r in rows if r["n"] == n and r["pressure"] == p and r["protocol"] == prot]
               for prot in (baseline, candidate)}
        entry = {"n": n, "pressure": p}
        for prot, rs in sel.items():
            ok = [r for r in rs if "failed" not in r]
            entry[prot] = {"packings": len(ok), "failed": len(rs) - len(ok),
                           "balanced": sum(r["balanced"] for r in ok),
                           "max_residual_over_bound": max((r["residual"] / r["residual_bound"] for r in ok),
                                                          default=None),
                           "fire_steps_mean": float(np.mean([r["fire_steps"] for r in ok])) if ok else None,
                           "cpu_s_mean": float(np.mean([r["cpu_s"] for r in ok])) if ok else None}
        a = {r["seed"]: r for r in sel[baseline] if "failed" not in r}
        b = {r["seed"]: r for r in sel[candidate] if "failed" not in r}
        common = sorted(set(a) & set(b))
        entry["identical_packings"] = sum(a[s]["position_hash"] == b[s]["position_hash"] for s in common)
        entry["same_minimum"] = _same_minimum(common, n, p, baseline, candidate)
        verdict = True
        for q in QUANTITIES:
            # the seeds both protocols have made (a run stopped part-way compares like with like)
            xa = np.array([a[s][q] for s in common])
            xb = np.array([b[s][q] for s in common])
            if min(xa.size, xb.size) < 3:
                entry[q] = None
                verdict = None
                continue
            sa, sb = xa.std(ddof=1) / math.sqrt(xa.size), xb.std(ddof=1) / math.sqrt(xb.size)
            se = math.hypot(sa, sb)
            diff = float(xb.mean() - xa.mean())
            ks = ks_2samp(xa, xb)
            same = bool((abs(diff) <= 2 * se) and ks.pvalue > 0.01)
            entry[q] = {"mean": {baseline: float(xa.mean()), candidate: float(xb.mean())},
                        "se": {baseline: float(sa), candidate: float(sb)},
                        "difference": diff, "difference_over_combined_se": float(diff / se) if se > 0 else 0.0,
                        "ks_statistic": float(ks.statistic), "ks_pvalue": float(ks.pvalue), "same": same}
            if verdict is not None:
                verdict = verdict and same
        entry["seeds_compared"] = len(common)
        entry["same_ensemble"] = verdict
        out.append(entry)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1024, 4096])
    ap.add_argument("--pressures", type=float, nargs="+", default=[1e-3, 1e-5, 1e-6])
    ap.add_argument("--packings", type=int, default=30)
    ap.add_argument("--protocols", nargs="+", default=["fire", "ladder"])
    ap.add_argument("--baseline", default="fire")
    ap.add_argument("--candidate", default="ladder")
    ap.add_argument("--report-only", action="store_true", help="only write the JSON from the cache")
    ap.add_argument("--thread-check", nargs=3, metavar=("N", "P", "SEED"),
                    help="make one packing on 1 and 2 threads, compare, store in the JSON "
                         "(run with NUMBA_NUM_THREADS=2)")
    ap.add_argument("--dim", type=int, choices=(2, 3), default=2,
                    help="3: spheres, written to protocol_ensemble_spheres.json and its own caches")
    ap.add_argument("--shard", default="0/1", help="K/M: this process makes the seeds s with s %% M == K "
                    "(its own cache file; the report reads them all)")
    args = ap.parse_args(argv)
    global OUT
    if args.dim == 3:  # spheres: their own record and caches (Delta z = z - 6 there: the packings' own meta)
        OUT = OUT.with_name("protocol_ensemble_spheres.json")
    _harness.pin_threads(1)
    k, m = (int(v) for v in args.shard.split("/"))
    cache = OUT.parent / f"{OUT.stem}.{k}of{m}.jsonl"
    rows = [json.loads(line) for f in sorted(OUT.parent.glob(f"{OUT.stem}.*of*.jsonl"))
            for line in f.read_text().splitlines()]
    done = {(r["n"], r["pressure"], r["seed"], r["protocol"]) for r in rows}
    record = {**_harness.run_info(), "loadavg_start": _harness.load_average(),
              "baseline": args.baseline, "candidate": args.candidate, "dim": args.dim}
    checks_file = OUT.parent / f"{OUT.stem}.threads.jsonl"
    if args.thread_check:
        n, p, seed = args.thread_check
        row = thread_check(int(n), float(p), int(seed), args.candidate)
        print(json.dumps(row), flush=True)
        with checks_file.open("a") as f:
            f.write(json.dumps(row) + "\n")
        args.report_only = True
    if not args.report_only:
        for seed in (s for s in range(1, args.packings + 1) if s % m == k):
            for n in args.n:
                for p in args.pressures:
                    for prot in args.protocols:
                        if (n, p, seed, prot) in done:
                            continue
                        row = one(n, p, seed, prot, args.dim)
                        print(json.dumps(row), flush=True)
                        rows.append(row)
                        with cache.open("a") as f:
                            f.write(json.dumps(row) + "\n")
    checks = [json.loads(line) for line in checks_file.read_text().splitlines()] if checks_file.exists() else []
    record.update(loadavg_end=_harness.load_average(), comparison=compare(rows, args.baseline, args.candidate),
                  thread_checks=checks,
                  caches=[str(f.relative_to(ROOT)) for f in sorted(OUT.parent.glob(f"{OUT.stem}.*.jsonl"))])
    _harness.write_json(record, OUT)


if __name__ == "__main__":
    main()
