"""What the critical study (configs/critical.toml, issue 24) costs at p = 1e-6 .. 1e-7, and its slowest rate.

For each (N, p, seed) of the plan: ``make_packing(N, p, seed=seed, protocol="ladder")`` with the study's
ensemble (polydisperse 0.2) on one thread, recording FIRE steps, Newton iterations, process CPU time,
Delta z and the force residual; then the slowest relaxational rates at beta = 1 (the k = 6 slowest modes of
eq. geneigprob, :func:`pipeline.modes.relaxational_modes`), which set how low the D(s) bins must reach.
One JSON line per packing is appended to ``results/benchmarks/critical_cost.jsonl`` (resumable: a finished
(N, p, seed) is not made again).

``--estimate`` writes ``results/benchmarks/critical_cost.json``: make_packing CPU time per (N, p) of
configs/critical.toml, extrapolated from the mean FIRE steps measured at each N (these packings, and the
'ladder' rows of protocol_ensemble.*.jsonl) by log-log interpolation in p, at N = 16384 below p = 1e-4 as
N = 4096's steps times STEP_RATIO_16384 (the ratio measured at 1e-4, the lowest pressure where both sizes
were made with 1e-3 rungs), times a CPU cost per FIRE step and particle (measured here, under load, and
on a quiet machine in packing_nopeer.json).

Usage::

    OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 nice -n 5 python benchmarks/critical_cost.py [--plan small|all]
    python benchmarks/critical_cost.py --estimate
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


#: Mean FIRE steps of make_packing(N, p) with 1e-3 rungs from the notes (results/benchmarks/packing_notes.md,
#: issue 11 tables: seeds 1-4 at N = 1024, 4096, p = 1e-4; seeds 1-3 at N = 16384, p = 1e-4), where no
#: 'ladder' ensemble was measured.
NOTES_STEPS = {(1024, 1e-4): 103e3 / 4, (4096, 1e-4): 178e3 / 4, (16384, 1e-4): 486.2e3 / 3}
#: N = 16384 over N = 4096 FIRE steps at p = 1e-4 (NOTES_STEPS), used below 1e-4.
STEP_RATIO_16384 = NOTES_STEPS[(16384, 1e-4)] / NOTES_STEPS[(4096, 1e-4)]
#: CPU ns per FIRE step and particle: one thread on a quiet machine (packing_nopeer.json, load 0.7-1.2:
#: 22 ns at N = 1024, 27 at 4096, 31 at 16384) and under the load of this session (5-15: 66-83 ns).
NS_PER_STEP_QUIET = {1024: 22.0, 4096: 27.0, 16384: 31.0}
#: G*(omega) + D(s) CPU seconds per packing at p <= 1e-5 (finite-size study, 60 bins), doubled for the
#: lower pressures and the 71 bins (an allowance, not a measurement).
OTHER_TASKS_S = {1024: 2 * (0.19 + 0.30), 4096: 2 * (0.78 + 1.3), 16384: 2 * (5.0 + 6.7)}


def estimate():
    import glob

    import numpy as np

    from pipeline.config import load_config, size_packings, study_sizes

    cfg = load_config(ROOT / "configs" / "critical.toml")
    steps, cpu = {}, {}
    rows = [json.loads(line) for line in OUT.read_text().splitlines()] if OUT.exists() else []
    for f in glob.glob(str(ROOT / "results" / "benchmarks" / "protocol_ensemble.[0-9]of[0-9].jsonl")):
        rows += [r for r in map(json.loads, Path(f).read_text().splitlines())
                 if r.get("protocol") == "ladder" and "fire_steps" in r]
    for r in rows:
        steps.setdefault((r["n"], r["pressure"]), []).append(r["fire_steps"])
        cpu.setdefault(r["n"], []).append((r["cpu_s"], r["fire_steps"] * r["n"]))
    anchors = {k: float(np.mean(v)) for k, v in steps.items()}
    for k, v in NOTES_STEPS.items():
        anchors.setdefault(k, v)
    loaded = {n: 1e9 * sum(c for c, _ in v) / sum(w for _, w in v) for n, v in cpu.items()}
    out = {"measured_steps": {f"{n} {p:g}": {"mean": anchors[(n, p)], "packings": len(steps.get((n, p), ()))}
                              for n, p in sorted(anchors)},
           "ns_per_step_particle_loaded": loaded, "ns_per_step_particle_quiet": NS_PER_STEP_QUIET,
           "step_ratio_16384_over_4096": STEP_RATIO_16384, "sizes": {}}

    def steps_at(n, p):
        pts = sorted((q, s) for (m, q), s in anchors.items() if m == n)
        if n == 16384:   # below 1e-4 only 4096's ladder steps are measured
            pts = [(q, s) for q, s in pts if q >= 1e-4] + [(q, s * STEP_RATIO_16384) for (m, q), s in anchors.items()
                                                          if m == 4096 and q < 1e-4]
            pts.sort()
        lp = np.log([q for q, _ in pts])
        ls = np.log([s for _, s in pts])
        return float(np.exp(np.interp(np.log(p), lp, ls)))

    for n in study_sizes(cfg):
        k = size_packings(cfg, n)
        per = {f"{p:g}": steps_at(n, p) for p in cfg.ensemble.pressures}
        total_steps = sum(per.values())
        ns_loaded = loaded.get(n, max(loaded.values()))
        rec = {"packings_per_pressure": k, "fire_steps_per_pressure": per,
               "packing_cpu_s_per_index_quiet": total_steps * n * NS_PER_STEP_QUIET[n] * 1e-9,
               "packing_cpu_s_per_index_loaded": total_steps * n * ns_loaded * 1e-9,
               "other_tasks_cpu_s_per_index": OTHER_TASKS_S[n] * len(per)}
        for kind in ("quiet", "loaded"):
            rec[f"cpu_hours_{kind}"] = k * (rec[f"packing_cpu_s_per_index_{kind}"]
                                            + rec["other_tasks_cpu_s_per_index"]) / 3600
        out["sizes"][str(n)] = rec
    for kind in ("quiet", "loaded"):
        out[f"cpu_hours_{kind}"] = sum(r[f"cpu_hours_{kind}"] for r in out["sizes"].values())
        out[f"wall_hours_2_workers_{kind}"] = out[f"cpu_hours_{kind}"] / 2
    (ROOT / "results" / "benchmarks" / "critical_cost.json").write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", choices=("small", "all"), default="all", help="small: N <= 1024 only")
    ap.add_argument("--estimate", action="store_true", help="write critical_cost.json from the measurements")
    args = ap.parse_args()
    if args.estimate:
        return estimate()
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
