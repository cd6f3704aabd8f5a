"""The parallel FIRE kernel on a busy machine (issue 20): per-step wall time under contention.

At N = 16384 (a state after ``--warm`` FIRE steps at p = 1e-2 from
``initial_state(N, seed=1)``, saved once), each case runs ``--steps`` FIRE
steps in a fresh subprocess and reports wall and CPU time per step:

* kernels: the serial ``fire_minimize``; ``fire_minimize_verlet`` (the
  parallel kernel) on 1 and 2 Numba threads; ``adaptive``: the stage runner
  of ``make_packing`` (``pipeline.jamming._fire_stage``), which picks the
  thread count from the measured wall time of its chunks;
* threading layers: workqueue, omp (GNU), tbb (where it loads);
* load: ``quiet`` (nothing of ours besides), ``busy`` (one ``nice -n 0``
  busy-loop process beside it), ``pair`` (two such workers at once, each
  with 2 threads; the slower of the two is reported).

Writes ``results/benchmarks/packing_contention.json``. The machine is shared,
so the load average is recorded beside every case.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/protocol_contention.py [--steps 600] [--repeats 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import _harness
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "benchmarks" / "packing_contention.json"
STATE = Path(os.environ.get("TMPDIR", "/tmp")) / "jamrheo_contention_state.npz"
N = 16384
P = 1e-2
BUSY = "import time\nt = time.time()\nwhile time.time() - t < 600: pass\n"


def make_state(warm: int) -> None:
    """The start state of every case: ``warm`` serial FIRE steps at p = 1e-2 from seed 1."""
    from kernels import jamming as jm
    from pipeline.jamming import FIRE_DT, initial_state
    state, _ = initial_state(N, seed=1)
    out = jm.fire_minimize(state.reference, state.radius, state.box_reference, 0.0, P, True,
                           state.box_mass, 1e-30, 1e-30, FIRE_DT, warm, state.skin, state.velocity,
                           state.fire_control)
    np.savez(STATE, reference=state.reference, radius=state.radius, box=state.box_reference,
             log_strain=out[0], skin=state.skin)


def worker(kernel: str, threads: int, steps: int) -> dict:
    """Run ``steps`` FIRE steps from the saved state; wall and CPU time per step."""
    import numba

    from kernels import jamming as jm
    from pipeline import jamming as pj
    numba.set_num_threads(threads)
    d = np.load(STATE)

    def fresh():
        return pj.JammingState(reference=d["reference"].copy(), radius=d["radius"], box_reference=float(d["box"]),
                               log_strain=float(d["log_strain"]), skin=float(d["skin"]), box_mass=float(N))

    def run(state, k):
        args = (state.reference, state.radius, state.box_reference, state.log_strain, P, True,
                state.box_mass, 1e-30, 1e-30, pj.FIRE_DT, k, state.skin, state.velocity, state.fire_control)
        if kernel == "serial":
            jm.fire_minimize(*args)
        elif kernel == "parallel":
            jm.fire_minimize_verlet(*args, jm.no_verlet_list())
        else:  # adaptive: make_packing's stage runner, chunks of FIRE_CHUNK_WORK / N steps
            pj._fire_stage(state, P, 1e-30, 1e-30, k, "bench")

    run(fresh(), 20)  # compile / load from cache
    state = fresh()
    if kernel == "adaptive":
        state.threads = pj.ThreadChoice.for_this_process()
    t0, c0 = time.perf_counter(), time.process_time()
    run(state, steps)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"wall_us_per_step": 1e6 * wall / steps, "cpu_us_per_step": 1e6 * cpu / steps,
            "threading_layer": numba.threading_layer() if kernel != "serial" else None,
            "steps_by_threads": state.threads.summary() if state.threads is not None else None}


def spawn(layer, kernel, threads, steps):
    env = {**os.environ, "NUMBA_THREADING_LAYER": layer, "OMP_NUM_THREADS": "1",
           "NUMBA_NUM_THREADS": str(max(2, threads))}
    if layer == "tbb":  # the PyPI tbb wheel puts libtbb.so.12 into <venv>/lib, not on the loader's path
        env["LD_LIBRARY_PATH"] = f"{Path(sys.prefix) / 'lib'}:{env.get('LD_LIBRARY_PATH', '')}"
    cmd = [sys.executable, __file__, "--worker", kernel, str(threads), str(steps)]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def collect(proc):
    out, err = proc.communicate()
    if proc.returncode:
        return {"failed": err.strip().splitlines()[-1] if err.strip() else f"exit {proc.returncode}"}
    return json.loads(out.strip().splitlines()[-1])


def case(layer, kernel, threads, load, steps):
    busy = None
    if load == "busy":
        busy = subprocess.Popen(["nice", "-n", "0", sys.executable, "-c", BUSY])
        time.sleep(0.5)
    try:
        load_before = os.getloadavg()[0]
        if kernel == "adaptive":  # enough chunks of FIRE_CHUNK_WORK / N steps for its probes
            steps *= 5
        procs = [spawn(layer, kernel, threads, steps) for _ in range(2 if load == "pair" else 1)]
        results = [collect(p) for p in procs]
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    ok = [r for r in results if "failed" not in r]
    row = {"layer": layer, "kernel": kernel, "threads": threads, "load": load, "steps": steps,
           "loadavg_1min": load_before}
    if len(ok) < len(results):
        row["failed"] = next(r["failed"] for r in results if "failed" in r)
        return row
    worst = max(ok, key=lambda r: r["wall_us_per_step"])
    row.update(worst)
    if len(ok) > 1:
        row["wall_us_per_step_each"] = [r["wall_us_per_step"] for r in ok]
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worker", nargs=3, metavar=("KERNEL", "THREADS", "STEPS"))
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--warm", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--layers", nargs="+", default=["workqueue", "omp", "tbb"])
    ap.add_argument("--kernels", nargs="+", default=["serial", "parallel1", "parallel2", "adaptive2"])
    ap.add_argument("--loads", nargs="+", default=["quiet", "busy", "pair"])
    args = ap.parse_args(argv)
    if args.worker:
        kernel, threads, steps = args.worker
        print(json.dumps(worker(kernel, int(threads), int(steps))))
        return
    _harness.pin_threads(1)
    record = {**_harness.run_info(), "n": N, "pressure": P, "warm_steps": args.warm,
              "loadavg_start": _harness.load_average(), "rows": []}
    if not STATE.exists():
        make_state(args.warm)
    for _ in range(args.repeats):
        for load in args.loads:
            for layer in args.layers:
                for spec in args.kernels:
                    kernel, threads = spec.rstrip("12"), int(spec[-1]) if spec[-1] in "12" else 1
                    if kernel == "serial" and layer != args.layers[0]:
                        continue  # the serial kernel has no threading layer
                    row = case(layer, kernel, threads, load, args.steps)
                    print(row, flush=True)
                    record["rows"].append(row)
    record["loadavg_end"] = _harness.load_average()
    _harness.write_json(record, OUT)


if __name__ == "__main__":
    main()
