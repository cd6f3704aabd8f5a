"""Benchmark of the jammed-packing maker (issue 2): ours against jax-md's FIRE.

Measured in ONE run (all ratios from the same run, threads pinned to 1):

* ``make_packing`` (enthalpy FIRE 2.0 + Newton polish, pipeline.jamming) at
  N in --sizes and p in --pressures: wall time, FIRE steps, Newton iterations,
  residual max|F| / <f> over the non-rattlers, pressure error. If a pressure
  cannot be reached at some N (ConvergenceError / UnjammedError) the error is
  recorded and the next higher pressure (x sqrt 10) is tried.
* seconds per force evaluation versus N: the Numba force kernel
  ``kernels.jamming.verlet_forces`` alone on the Verlet list of a made packing
  (minimum over 100 short batches of calls: robust to preemption on a loaded
  machine; the median is recorded too), and the neighbour-list build
  ``neighbour_pairs``; fitted exponent t ~ N^a. The peer's force evaluation
  (jitted jax-md gradient with a neighbour list) is timed the same way.
* the peer: jax-md (``jax_md.minimize.fire_descent``, its default FIRE
  parameters, ``energy.soft_sphere_neighbor_list`` with alpha = 2, per-pair
  sigma = rho_i + rho_j and epsilon = sigma^2 so that V = (k/2) delta^2 with
  k = 1, ``space.periodic``, float64, CPU). jax-md's FIRE works at fixed box,
  so the peer gets the equivalent fixed-box task: the *same* random initial
  positions that make_packing started from (``pipeline.jamming.initial_state``),
  rescaled to the final box of our
  packing (same phi), minimised until max_i |F_i| / <f> (all particles, all
  contacts) < tol with tol = max(our achieved residual, 1e-10). The same
  fixed-box task is also done by our own FIRE kernel (``fire_minimize`` with
  ``box_dof=False``), which is the like-for-like kernel comparison.
  Each fixed-box minimiser has a time limit (--peer-time-limit); the time and
  steps at which each residual level (1e-2, 1e-4, ..., tol) is first reached
  are recorded, so a looser common tolerance can be compared when one of
  them does not reach tol.

Compile times are excluded from all timings and reported separately: Numba's
(cache load in this process, and a cold compile in a subprocess with an empty
cache), and jax's (JIT warm-up at the same N, since XLA specialises on shapes).

Run: ``.venv/bin/python benchmarks/packing_benchmark.py`` (full, writes
results/benchmarks/packing.json and packing.png) or ``--quick``.

``--targets`` runs instead the rows of the issue-11 targets and writes
results/benchmarks/packing_targets.json (:func:`run_targets`):

* N = 1024, p = 1e-4 on ``--seeds``: make_packing against the plain Numba FIRE
  + bisection generator (``scale_benchmark.bisection_packing``: fixed-box FIRE,
  bisection then secant in phi), CPU time of each and their ratio (target
  >= 3x); one thread (both run the serial kernel at this N).
* make_packing(N, 1e-4, seed=1) at ``--target-sizes`` (default 16384 and
  65536; targets 30 s and 180 s wall on 2 cores) with ``--threads`` Numba
  threads: wall and CPU time, FIRE steps and Newton iterations, seconds per
  FIRE step and ns per particle per step, load before and after.
* the cost of one FIRE step at each of those N, on the state of the made
  packing (a fixed number of steps with an unreachable tolerance): the serial
  kernel (``fire_minimize``) and the parallel one (``fire_minimize_parallel``)
  at 1 and at ``--threads`` threads, ns per particle per step (minimum over
  short repeats).

Command of record (quiet machine, 2 cores)::

    nice -n 0 .venv/bin/python benchmarks/packing_benchmark.py --targets --threads 2
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import _harness
import numpy as np

from kernels import jamming as jm
from pipeline.errors import ConvergenceError, UnjammedError
from pipeline.jamming import FIRE_DT, SKIN, initial_state, make_packing

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "benchmarks" / "packing.json"
SEED = 1
LEVELS = (1e-2, 1e-4, 1e-6, 1e-8, 1e-10)
PEER_CHUNK = 100  # jax-md FIRE steps per jitted chunk between residual checks
PACKAGES = ("numpy", "scipy", "numba", "jax", "jaxlib", "jax-md")

logger = logging.getLogger("packing_benchmark")


# --------------------------------------------------------------------------- helpers
def fixed_box_task(n, seed, packing):
    """The random initial positions make_packing started from, rescaled to the final box.

    In make_packing's particle order (``pipeline.jamming.initial_state``), scaled to the
    box of ``packing``, so that phi is the packing's phi.
    """
    state, _ = initial_state(n, seed=seed)
    y, radius, box0 = state.reference, state.radius, state.box_reference
    if not np.array_equal(radius, packing.radius):
        raise RuntimeError("could not reproduce make_packing's initial state (radii differ)")
    box = float(packing.box_length)
    x = np.ascontiguousarray(np.mod(y * (box / box0), box))
    x[x >= box] = 0.0
    return x, np.ascontiguousarray(radius), box


def residual_all(x, radius, box):
    """max_i |F_i| / mean contact force over all particles and contacts, pressure, contacts."""
    x = np.mod(np.asarray(x, dtype=np.float64), box)
    x[x >= box] = 0.0
    x = np.ascontiguousarray(x)
    ci, cj, rij, dist = jm.contacts(x, radius, box)
    if ci.shape[0] == 0:
        return math.inf, 0.0, 0
    force = jm.net_forces(radius.shape[0], ci, cj, rij, dist, radius)
    f = radius[ci] + radius[cj] - dist
    res = float(np.sqrt(np.max(np.sum(force ** 2, axis=1))) / np.mean(f))
    return res, float(np.sum(f * dist) / (2 * box * box)), int(ci.shape[0])


def _levels(tol):
    return sorted({lv for lv in LEVELS if lv > tol * (1 + 1e-12)} | {tol}, reverse=True)


def _best_time(fn, batch_s=2e-3, batches=100, max_total=2.0):
    """Best per-call time over many short batches (``batch_s`` each, >= 1 call).

    On a loaded machine a long batch is always preempted (and its caches
    flushed by the other processes); the minimum over many short batches is
    the time of an undisturbed call. Also returns the median, for the record.
    """
    fn()
    t = time.perf_counter()
    fn()
    one = max(time.perf_counter() - t, 1e-7)
    reps = max(1, int(batch_s / one))
    batches = max(5, min(batches, int(max_total / (reps * one))))
    per = []
    for _ in range(batches):
        t = time.perf_counter()
        for _ in range(reps):
            fn()
        per.append((time.perf_counter() - t) / reps)
    return min(per), reps, float(np.median(per)), batches


# --------------------------------------------------------------------------- ours
def numba_compile_times():
    """Numba first-call time in this process (cache load) and cold compile in a subprocess."""
    t = time.perf_counter()
    make_packing(16, 1e-2, seed=0)
    warm = time.perf_counter() - t
    t = time.perf_counter()
    make_packing(16, 1e-2, seed=0)
    run = time.perf_counter() - t
    cold = None
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=tmp)
        code = ("import time; t=time.perf_counter(); from pipeline.jamming import make_packing; "
                "make_packing(16, 1e-2, seed=0); t1=time.perf_counter()-t; "
                "t=time.perf_counter(); make_packing(16, 1e-2, seed=0); "
                "print(t1 - (time.perf_counter()-t))")
        try:
            r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                               text=True, timeout=600, cwd=tempfile.gettempdir())
            cold = float(r.stdout.strip().splitlines()[-1])
        except (OSError, subprocess.SubprocessError, ValueError, IndexError) as exc:  # informational
            cold = f"failed: {exc!r}"
    return {"first_call_in_process_s": warm - run, "cold_compile_subprocess_s": cold,
            "note": "kernels are @njit(cache=True): the in-process first call loads the "
                    "on-disk cache; the subprocess with an empty NUMBA_CACHE_DIR compiles "
                    "everything (import + compile minus one warm make_packing(16, 1e-2))"}


def run_make_packing(n, p, seed):
    t, c = time.perf_counter(), time.process_time()
    pk = make_packing(n, p, seed=seed)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    return pk, {"N": n, "pressure_target": p, "wall_s": wall, "cpu_s": cpu, "fire_steps": pk.n_iterations,
                "newton_iterations": pk.meta["newton_iterations"], "residual": pk.residual,
                "residual_floor": pk.meta["residual_floor"],
                "pressure": pk.pressure, "pressure_rel_error": pk.pressure / p - 1.0,
                "phi": pk.phi, "z": pk.meta["z"], "n_rattlers": pk.meta["n_rattlers"],
                "s_per_fire_step_per_particle": wall / max(pk.n_iterations, 1) / n}


def ours_fixed_box(x0, radius, box, tol, time_limit, s_per_step):
    """Our FIRE 2.0 kernel at fixed box on the peer's task, level by level.

    Each level is a fire_minimize call continuing from the previous one (the FIRE
    state, dt and alpha, restarts at each level); the step budget is set from
    the time limit and the measured cost per step.
    """
    y = x0.copy()
    skin = SKIN * 2.0 * float(np.mean(radius))
    budget = int(max(1000, time_limit / s_per_step))
    steps_total = 0
    wall = 0.0
    reached = []
    status = None
    ratio = math.inf
    cpu = 0.0
    for lv in _levels(tol):
        t, c = time.perf_counter(), time.process_time()
        _, steps, status, ratio, _, _ = jm.fire_minimize(
            y, radius, box, 0.0, 1.0, False, 1.0, lv, 1.0, FIRE_DT,
            max(budget - steps_total, 1), skin, np.zeros_like(y), np.zeros(6))
        wall += time.perf_counter() - t
        cpu += time.process_time() - c
        steps_total += steps
        if status != jm.STATUS_CONVERGED:
            break
        reached.append({"tol": lv, "time_s": wall, "cpu_s": cpu, "steps": steps_total})
    res, pres, nc = residual_all(y, radius, box)
    names = {jm.STATUS_CONVERGED: "converged",
             jm.STATUS_MAX_STEPS: "time limit reached (step budget = limit / s per step)",
             jm.STATUS_STALLED: "stalled", jm.STATUS_UNJAMMED: "unjammed (no contacts left)",
             jm.STATUS_BOX_TOO_SMALL: "box too small"}
    return {"status": names.get(status, str(status)), "wall_s": wall, "cpu_s": cpu,
            "steps": steps_total,
            "residual_reached": res, "residual_kernel": ratio, "pressure": pres,
            "contacts": nc, "levels_reached": reached, "tol": tol,
            "time_limit_s": time_limit}


def time_force_kernel(pk):
    x = np.ascontiguousarray(pk.position)
    radius = np.ascontiguousarray(pk.radius)
    box = float(pk.box_length)
    skin = SKIN * 2.0 * float(np.mean(radius))
    pi, pj = jm.neighbour_pairs(x, radius, box, 1.0, skin)
    fy = np.empty_like(x)
    t_force, reps, med, nb = _best_time(lambda: jm.verlet_forces(x, radius, box, 1.0, pi, pj, fy))
    t_list, _, med_list, _ = _best_time(lambda: jm.neighbour_pairs(x, radius, box, 1.0, skin))
    return {"N": pk.n_particles, "pairs": int(pi.shape[0]), "s_per_force_eval": t_force,
            "s_per_force_eval_median": med, "s_per_neighbour_list_build": t_list,
            "s_per_neighbour_list_build_median": med_list, "calls_per_batch": reps,
            "batches": nb, "statistic": "minimum over short batches"}


# --------------------------------------------------------------------------- peer
class Peer:
    """jax-md fixed-box FIRE on harmonic soft disks, k = 1."""

    def __init__(self):
        import jax

        jax.config.update("jax_enable_x64", True)
        import jax.numpy as jnp
        from jax_md import energy, minimize, partition, space

        self.jax, self.jnp = jax, jnp
        self.energy, self.minimize, self.partition, self.space = energy, minimize, partition, space
        self.fire_params = {"dt_start": 0.1, "dt_max": 0.4, "n_min": 5, "f_inc": 1.1,
                            "f_dec": 0.5, "alpha_start": 0.1, "f_alpha": 0.99,
                            "note": "jax_md.minimize.fire_descent defaults (FIRE 1.0, Bitzek 2006)"}

    def setup(self, radius, box):
        """Build the energy, neighbour list and FIRE functions for these radii and box."""
        jax, jnp = self.jax, self.jnp
        # jax-md's force canonicalisation calls jax.eval_shape, whose cache compares the
        # neighbour list's pytree metadata with earlier entries of the same shapes, and
        # that comparison raises (array-valued metadata): start from empty caches
        jax.clear_caches()
        small, large = float(radius.min()), float(radius.max())
        species = (radius > 0.5 * (small + large)).astype(np.int32)
        rr = np.array([small, large])
        sigma = rr[:, None] + rr[None, :]
        # V = eps/alpha (1 - r/sigma)^alpha with alpha = 2: V = eps/(2 sigma^2) delta^2,
        # so k = 1 needs eps = sigma^2 (force magnitude f = sigma - r = delta)
        eps = sigma ** 2
        displacement, shift = self.space.periodic(box)
        skin = SKIN * 2.0 * float(np.mean(radius))
        neighbor_fn, energy_fn = self.energy.soft_sphere_neighbor_list(
            displacement, box, species=jnp.asarray(species), sigma=jnp.asarray(sigma),
            epsilon=jnp.asarray(eps), alpha=2.0, dr_threshold=skin,
            format=self.partition.OrderedSparse)
        init_fn, apply_fn = self.minimize.fire_descent(
            energy_fn, shift, **{k: v for k, v in self.fire_params.items() if k != "note"})

        def chunk(state, nbrs):
            def body(_, carry):
                state, nbrs = carry
                nbrs = nbrs.update(state.position)
                return apply_fn(state, neighbor=nbrs), nbrs
            return jax.lax.fori_loop(0, PEER_CHUNK, body, (state, nbrs))

        self.neighbor_fn = neighbor_fn
        self.energy_fn = energy_fn
        self.init_fn = jax.jit(init_fn)
        self._chunk_raw = chunk
        self.chunk = jax.jit(chunk)
        self.force = jax.jit(lambda x, nbrs: -jax.grad(energy_fn)(x, neighbor=nbrs))

    def warmup(self, x0):
        """JIT-compile init, chunk and force at this N; returns compile seconds."""
        jnp = self.jnp
        t = time.perf_counter()
        x = jnp.asarray(x0)
        nbrs = self.neighbor_fn.allocate(x)
        state = self.init_fn(x, neighbor=nbrs)
        state, _ = self.chunk(state, nbrs)
        self.force(x, nbrs).block_until_ready()
        state.position.block_until_ready()
        # a freshly allocated list can carry different static (hashed) fields and
        # trigger a re-trace, so the minimisation reuses this one
        self._nbrs0 = nbrs
        return time.perf_counter() - t

    def time_force(self, x0):
        """Best and median seconds per jitted force evaluation at positions ``x0``."""
        x = self.jnp.asarray(x0)
        nbrs = self.neighbor_fn.allocate(x)
        t, _, med, _ = _best_time(lambda: self.force(x, nbrs).block_until_ready())
        return t, med

    def minimise(self, x0, radius, box, tol, time_limit):
        """Fixed-box FIRE from ``x0`` until residual < ``tol`` or ``time_limit``; the levels reached."""
        jnp = self.jnp
        levels = _levels(tol)
        reached = []
        x = jnp.asarray(x0)
        nbrs = self._nbrs0  # allocated at x0 by warmup()
        t0, c0 = time.perf_counter(), time.process_time()
        state = self.init_fn(x, neighbor=nbrs)
        state.position.block_until_ready()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        n_recompile_s = 0.0
        check = 0.0
        steps = 0
        n_realloc = 0
        status = "time limit reached"
        best = math.inf
        res = math.inf
        nc = -1
        while True:
            t, c = time.perf_counter(), time.process_time()
            new_state, new_nbrs = self.chunk(state, nbrs)
            new_state.position.block_until_ready()
            dt = time.perf_counter() - t
            cpu += time.process_time() - c
            if bool(new_nbrs.did_buffer_overflow):
                # larger list: new shapes, so the next chunk re-compiles; the
                # wasted chunk and the allocation count, the compile does not
                t = time.perf_counter()
                nbrs = self.neighbor_fn.allocate(state.position)
                wall += dt + time.perf_counter() - t
                n_realloc += 1
                # fresh jit: comparing the new list's static fields with the cached
                # trace's raises in jax (array-valued pytree metadata)
                self.jax.clear_caches()
                self.chunk = self.jax.jit(self._chunk_raw)
                t = time.perf_counter()
                jax_warm = self.chunk(state, nbrs)
                jax_warm[0].position.block_until_ready()
                n_recompile_s += time.perf_counter() - t
                continue
            wall += dt
            state, nbrs = new_state, new_nbrs
            steps += PEER_CHUNK
            t = time.perf_counter()
            res, _, nc = residual_all(np.asarray(state.position), radius, box)
            check += time.perf_counter() - t
            best = min(best, res)
            if nc == 0:
                status = "unjammed (no contacts left)"
                break
            while levels and res < levels[0]:
                reached.append({"tol": levels.pop(0), "time_s": wall, "cpu_s": cpu,
                                "steps": steps})
            if not levels:
                status = "converged"
                break
            if not np.all(np.isfinite(np.asarray(state.position))):
                status = "non-finite positions"
                break
            if wall > time_limit:
                break
        res, pres, nc = residual_all(np.asarray(state.position), radius, box)
        return {"status": status, "wall_s": wall, "cpu_s": cpu, "steps": steps,
                "residual_reached": res,
                "best_residual": best, "pressure": pres, "contacts": nc,
                "levels_reached": reached, "tol": tol, "time_limit_s": time_limit,
                "neighbour_list_reallocations": n_realloc,
                "recompile_after_reallocation_s_excluded": n_recompile_s, "residual_check_s_excluded": check,
                "steps_granularity": PEER_CHUNK}


# --------------------------------------------------------------------------- analysis
def _common(a, b):
    """Tightest residual level reached by both, with each one's time."""
    ta = {r["tol"]: r for r in a["levels_reached"]}
    tb = {r["tol"]: r for r in b["levels_reached"]}
    both = sorted(set(ta) & set(tb))
    if not both:
        return None
    lv = both[0]
    return {"tol": lv, "time_a_s": ta[lv]["time_s"], "time_b_s": tb[lv]["time_s"],
            "cpu_a_s": ta[lv]["cpu_s"], "cpu_b_s": tb[lv]["cpu_s"],
            "steps_a": ta[lv]["steps"], "steps_b": tb[lv]["steps"]}


def summarise(record):
    """One row per (N, p) with the ratios and whether ours was faster (derived only)."""
    rows = []
    for c in record["cases"]:
        if "ours" not in c:
            rows.append({"N": c["N"], "pressure": c["pressure_requested"],
                         "status": c.get("status")})
            continue
        o, q, f = c["ours"], c.get("peer", {}), c.get("ours_fixed_box", {})
        row = {"N": c["N"], "pressure": c["pressure_used"], "ours_s": o["wall_s"],
               "ours_cpu_s": o["cpu_s"], "peer_cpu_s": q.get("cpu_s"),
               "ours_fire_steps": o["fire_steps"], "ours_newton": o["newton_iterations"],
               "ours_residual": o["residual"], "ours_pressure_rel_error": o["pressure_rel_error"],
               "tol": f.get("tol", q.get("tol")),
               "ours_fixed_box_s": f.get("wall_s"), "ours_fixed_box_steps": f.get("steps"),
               "ours_fixed_box_residual": f.get("residual_reached"),
               "ours_fixed_box_status": f.get("status"),
               "ours_fixed_box_pressure": f.get("pressure"),
               "peer_s": q.get("wall_s"), "peer_steps": q.get("steps"),
               "peer_residual": q.get("residual_reached"), "peer_status": q.get("status",
                                                                             q.get("error")),
               "peer_pressure": q.get("pressure")}
        if q.get("status") == "converged":
            row["peer_over_ours"] = q["wall_s"] / o["wall_s"]
            row["peer_over_ours_cpu"] = q["cpu_s"] / o["cpu_s"]
            row["faster_than_peer"] = q["wall_s"] > o["wall_s"]
        elif "wall_s" in q:
            row["peer_over_ours_at_least"] = q["wall_s"] / o["wall_s"]
            row["faster_than_peer"] = True if q["wall_s"] >= o["wall_s"] else None
        com = c.get("common_tolerance")
        if com:
            row["common_tol"] = com["tol"]
            row["kernel_ratio_peer_over_ours_fixed_box"] = \
                com["kernel_ratio_peer_over_ours_fixed_box"]
            row["kernel_ratio_cpu"] = com["kernel_ratio_cpu"]
        rows.append(row)
    verdict = [r.get("faster_than_peer") for r in rows if "ours_s" in r]
    return {"rows": rows,
            "faster_than_peer_all": bool(verdict) and all(v is True for v in verdict),
            "note": "faster_than_peer: our make_packing (target p, enthalpy) against the peer's "
                    "fixed-box task at our phi, which lands at a different (mostly higher) "
                    "pressure, see peer_pressure; None = peer stopped by its time limit "
                    "before our time was reached (undecided). The like-for-like kernel "
                    "comparison on the identical fixed-box task is "
                    "kernel_ratio_peer_over_ours_fixed_box (time to the tightest residual "
                    "level both reached)."}


def fit_exponent(ns, ts):
    ns, ts = np.log(np.asarray(ns, float)), np.log(np.asarray(ts, float))
    if ns.size < 2:
        return None
    a, b = np.polyfit(ns, ts, 1)
    return {"exponent": float(a), "prefactor": float(np.exp(b))}


def plot(record, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.4))
    cases = [c for c in record["cases"] if "ours" in c]
    pressures = sorted({c["pressure_requested"] for c in cases}, reverse=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, p in enumerate(pressures):
        cs = sorted([c for c in cases if c["pressure_requested"] == p], key=lambda c: c["N"])
        col = colors[k % len(colors)]
        ns = [c["N"] for c in cs]
        ax1.loglog(ns, [c["ours"]["wall_s"] for c in cs], "o-", color=col,
                   label=f"ours make_packing p={p:g}")
        pe = [(c["N"], c["peer"]["wall_s"], c["peer"]["status"]) for c in cs if "wall_s" in c.get("peer", {})]
        if pe:
            ax1.loglog([q[0] for q in pe], [q[1] for q in pe], "s--", color=col, mfc="none",
                       label=f"jax-md FIRE fixed box p={p:g}")
            for q in pe:
                if q[2] != "converged":
                    ax1.annotate("limit" if "limit" in q[2] else q[2].split()[0], (q[0], q[1]),
                                 fontsize=7, color=col)
        of = [(c["N"], c["ours_fixed_box"]["wall_s"], c["ours_fixed_box"]["status"])
              for c in cs if "wall_s" in c.get("ours_fixed_box", {})]
        if of:
            ax1.loglog([q[0] for q in of], [q[1] for q in of], "^:", color=col, mfc="none",
                       label=f"ours FIRE fixed box p={p:g}")
            for q in of:
                if q[2] != "converged":
                    ax1.annotate("limit" if "limit" in q[2] else q[2].split()[0], (q[0], q[1]),
                                 fontsize=7, color=col, va="top")
    ax1.set_xlabel("N")
    ax1.set_ylabel("wall time to tolerance (s)")
    ax1.set_title("one packing (open: fixed-box task; 'limit': time limit, not converged)",
                  fontsize=9)
    ax1.legend(fontsize=6)
    fe = record["force_eval"]
    if fe["ours"]:
        ns = [r["N"] for r in fe["ours"]]
        ts = [r["s_per_force_eval"] for r in fe["ours"]]
        ax2.loglog(ns, ts, "o", label="ours: Numba force kernel")
        fit = fe.get("fit_ours")
        if fit:
            nn = np.array([min(ns), max(ns)], float)
            ax2.loglog(nn, fit["prefactor"] * nn ** fit["exponent"], "-",
                       label=f"fit N^{fit['exponent']:.3f}")
        ax2.loglog(ns, [r["s_per_neighbour_list_build"] for r in fe["ours"]], "x",
                   label="ours: neighbour-list build")
    if fe.get("peer"):
        ns = [r["N"] for r in fe["peer"]]
        ax2.loglog(ns, [r["s_per_force_eval"] for r in fe["peer"]], "s", mfc="none",
                   label="jax-md: jitted force (neighbour list)")
        fit = fe.get("fit_peer")
        if fit:
            nn = np.array([min(ns), max(ns)], float)
            ax2.loglog(nn, fit["prefactor"] * nn ** fit["exponent"], "--",
                       label=f"fit N^{fit['exponent']:.3f}")
    ax2.set_xlabel("N")
    ax2.set_ylabel("s per force evaluation")
    ax2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# --------------------------------------------------------------------------- issue 11 targets
TARGETS_OUT = ROOT / "results" / "benchmarks" / "packing_targets.json"


def _with_threads(n_threads, fn):
    """``fn()`` with Numba's thread count set to ``n_threads`` (restored after)."""
    import numba

    old = numba.get_num_threads()
    numba.set_num_threads(max(1, min(int(n_threads), numba.config.NUMBA_NUM_THREADS)))
    try:
        return fn()
    finally:
        numba.set_num_threads(old)


def fire_step_cost(pk, threads, steps=200, repeats=5):
    """Cost (ns per particle per FIRE step) of both kernels on the state of packing ``pk``.

    Each kernel runs ``steps`` steps ``repeats`` times from the packing's positions
    (tolerance 1e-30: it never converges), minimum over the repeats.
    """
    n = pk.n_particles
    radius = np.ascontiguousarray(pk.radius)
    skin = SKIN * 2.0 * float(np.mean(radius))
    out = {}
    kernels = [("serial", jm.fire_minimize, 1), ("parallel", jm.fire_minimize_parallel, 1)]
    if threads > 1:
        kernels.append(("parallel", jm.fire_minimize_parallel, threads))
    import numba

    for name, kernel, th in kernels:
        def one():
            y = np.ascontiguousarray(pk.position.copy())
            t = time.perf_counter()
            _, done, _, _, _, rebuilds = kernel(y, radius, float(pk.box_length), 0.0, float(pk.pressure), True,
                                                float(n), 1e-30, 1e-30, FIRE_DT, steps, skin,
                                                np.zeros_like(y), np.zeros(6))
            return (time.perf_counter() - t) / max(done, 1), rebuilds
        _with_threads(th, one)  # compiled / cache loaded outside the timing
        best = min(_with_threads(th, one)[0] for _ in range(repeats))
        out[f"{name}_{th}thread"] = {"s_per_step": best, "ns_per_particle_step": best / n * 1e9,
                                     "threads": _with_threads(th, numba.get_num_threads)}
    return out


def run_targets(args):
    """The issue-11 rows (module docstring, ``--targets``); writes ``args.targets_out``."""
    import numba

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from scale_benchmark import bisection_packing

    record = {"benchmark": "packing targets (issue 11)", **_harness.run_info(PACKAGES[:3]),
              "numba_threads": {"requested": args.threads, "available": numba.config.NUMBA_NUM_THREADS,
                                "threading_layer_note": "numba.threading_layer() after the first parallel call"},
              "pressure": 1e-4, "rows": {}}

    def save():
        record["loadavg_end"] = _harness.load_average()
        _harness.write_json(record, args.targets_out)

    make_packing(64, 1e-2, seed=1)  # compiled / cache loaded outside the timings
    _with_threads(args.threads, lambda: make_packing(8192, 1e-2, seed=1))  # the parallel kernel too
    record["numba_threads"]["threading_layer"] = numba.threading_layer()
    bisection_packing(64, 1e-2, 1)
    rows = []
    for seed in args.seeds:
        row = {"seed": seed}
        for name, fn in (("make_packing", lambda: make_packing(1024, 1e-4, seed=seed)),
                         ("fire_bisection", lambda: bisection_packing(1024, 1e-4, seed))):
            load0 = _harness.load_average()[0]
            t, c = time.perf_counter(), time.process_time()
            out = _with_threads(1, fn)
            row[name] = {"wall_s": time.perf_counter() - t, "cpu_s": time.process_time() - c,
                         "load_start": load0, "load_end": _harness.load_average()[0]}
            if name == "make_packing":
                row[name].update(steps=out.n_iterations, residual=out.residual,
                                 newton=out.meta["newton_iterations"])
            else:
                row[name].update(out)
        row["speedup_cpu"] = row["fire_bisection"]["cpu_s"] / row["make_packing"]["cpu_s"]
        rows.append(row)
        print(f"N=1024 seed {seed}: make_packing {row['make_packing']['cpu_s']:.2f} s cpu, "
              f"fire+bisection {row['fire_bisection']['cpu_s']:.2f} s cpu ({row['speedup_cpu']:.1f}x)",
              flush=True)
        record["rows"]["N1024_vs_fire_bisection"] = rows
        save()
    record["rows"]["N1024_speedup_cpu_total"] = (sum(r["fire_bisection"]["cpu_s"] for r in rows)
                                                 / sum(r["make_packing"]["cpu_s"] for r in rows))
    for n in args.target_sizes:
        load0 = _harness.load_average()
        t, c = time.perf_counter(), time.process_time()
        used = _with_threads(args.threads, numba.get_num_threads)
        pk = _with_threads(args.threads, lambda: make_packing(n, 1e-4, seed=1))
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        row = {"N": n, "threads": used, "threads_requested": args.threads, "wall_s": wall, "cpu_s": cpu,
               "fire_steps": pk.n_iterations, "newton_iterations": pk.meta["newton_iterations"],
               "s_per_fire_step": wall / pk.n_iterations,
               "ns_per_particle_step": wall / pk.n_iterations / n * 1e9,
               "residual": pk.residual, "residual_floor": pk.meta["residual_floor"],
               "pressure_rel_error": pk.pressure / 1e-4 - 1.0,
               "load_start": load0, "load_end": _harness.load_average(),
               "target_wall_s": {16384: 30.0, 65536: 180.0}.get(n)}
        print(f"N={n}: {wall:.1f} s wall, {cpu:.1f} s cpu, {pk.n_iterations} FIRE steps, "
              f"{row['ns_per_particle_step']:.1f} ns/particle/step, {used} threads", flush=True)
        row["fire_step_cost"] = fire_step_cost(pk, args.threads)
        print(f"   step cost: {row['fire_step_cost']}", flush=True)
        record["rows"][f"N{n}"] = row
        save()
    save()
    print(f"wrote {args.targets_out}; load average at end: {record['loadavg_end']}")


# --------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 1024, 4096, 16384])
    ap.add_argument("--pressures", type=float, nargs="+", default=[1e-2, 1e-4, 1e-6])
    ap.add_argument("--quick", action="store_true",
                    help="fast subset (N = 256, 1024; p = 1e-2, 1e-4) to check the script")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--seed", type=int, default=SEED)
    ap.add_argument("--peer-time-limit", type=float, default=30.0,
                    help="time limit (s) of each fixed-box minimisation (peer and ours); "
                         "also capped at 3x our make_packing time (min 10 s)")
    ap.add_argument("--no-peer", action="store_true", help="skip jax-md")
    ap.add_argument("--targets", action="store_true",
                    help="the issue-11 target rows instead (module docstring); writes --targets-out")
    ap.add_argument("--targets-out", type=Path, default=TARGETS_OUT)
    ap.add_argument("--threads", type=int, default=2,
                    help="Numba threads of the make_packing target rows (--targets)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3],
                    help="seeds of the N = 1024 comparison with FIRE + bisection (--targets)")
    ap.add_argument("--target-sizes", type=int, nargs="+", default=[16384, 65536],
                    help="N of the make_packing target rows (--targets)")
    args = ap.parse_args(argv)
    with _harness.pin_threads():  # before jax is imported: it reads XLA_FLAGS then
        if args.targets:
            run_targets(args)
        else:
            run(args)


def run(args):
    """One benchmark run with the options of :func:`main` (threads pinned by it)."""
    if args.quick:
        args.sizes = [256, 1024]
        args.pressures = [1e-2, 1e-4]
        args.peer_time_limit = min(args.peer_time_limit, 20.0)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    png = args.out.with_suffix(".png")

    record = {
        "benchmark": "packing (issue 2)",
        **_harness.run_info(PACKAGES), "seed": args.seed,
        "protocol": {
            "ours": "pipeline.jamming.make_packing(N, p, seed) (enthalpy FIRE 2.0 with the box "
                    "as a dof down a half-decade pressure ladder, Newton polish); residual = "
                    "max|F_i| / <f> over non-rattlers, clamped to the round-off floor "
                    "8 eps_64 L / <f>",
            "peer_task": "fixed box at our final phi, from the same random initial positions "
                         "(make_packing's, rescaled); converged when max_i|F_i| / <f> over all "
                         "particles and contacts < tol = max(our residual, 1e-10); the same "
                         "task is run by our FIRE kernel at fixed box (ours_fixed_box)",
            "ratio": "peer_over_ours = peer fixed-box wall time / our make_packing wall time "
                     "(only meaningful when the peer converged); kernel_ratio = peer / "
                     "ours_fixed_box at the tightest residual level both reached",
            "pressure_fallback": "if make_packing raises at p, the error is recorded and "
                                 "p * sqrt(10) is tried (up to the next requested pressure)",
            "peer_chunk_steps": PEER_CHUNK,
            "time_limit": "each fixed-box run (peer, ours_fixed_box) stops at min(--peer-time-limit, "
                          "max(10 s, 3 x our make_packing time)); residual levels reached are "
                          "recorded with their times",
            "cpu_time": "cpu_s = time.process_time() of the same intervals (all threads of "
                        "this process): less sensitive than wall time to the other jobs on "
                        "the machine; ratios are given for both",
            "timing_exclusions": "jax JIT compile (warm-up at the same N and box), the peer's "
                                 "host-side residual checks every peer_chunk_steps steps, "
                                 "Numba compile (warm-up make_packing(16) first)",
        },
        "compile": {}, "cases": [], "force_eval": {"ours": [], "peer": []},
    }

    def save():
        record["loadavg_end"] = _harness.load_average()
        _harness.write_json(record, args.out)

    print(f"load average at start: {record['loadavg_start']}", flush=True)
    record["compile"]["numba"] = numba_compile_times()
    print("numba:", record["compile"]["numba"], flush=True)
    peer = None
    if not args.no_peer:
        try:
            peer = Peer()
            record["peer_fire_parameters"] = peer.fire_params
        except Exception as exc:  # recorded: the benchmark runs without its peer
            logger.debug("peer unavailable", exc_info=True)
            record["peer_error"] = repr(exc)
            print("peer unavailable:", exc, flush=True)
    record["compile"]["jax"] = {}
    save()

    for n in args.sizes:
        made = []
        for p in sorted(args.pressures, reverse=True):
            case = {"N": n, "pressure_requested": p}
            record["cases"].append(case)
            tried = []
            pk = None
            p_try = p
            higher = [q for q in args.pressures if q > p]
            p_cap = min(higher) if higher else 1.0
            while p_try < p_cap * (1 - 1e-9):
                try:
                    pk, ours = run_make_packing(n, p_try, args.seed)
                    break
                except (ConvergenceError, UnjammedError) as exc:
                    tried.append({"pressure": p_try, "error": f"{type(exc).__name__}: {exc}"})
                    print(f"N={n} p={p_try:g}: {exc}", flush=True)
                    p_try *= math.sqrt(10.0)
            if tried:
                case["failed_pressures"] = tried
            if pk is None:
                case["status"] = "no pressure reached"
                save()
                continue
            case["pressure_used"] = p_try
            case["ours"] = ours
            made.append(pk)
            print(f"N={n} p={p_try:g}: ours {ours['wall_s']:.2f} s, {ours['fire_steps']} FIRE, "
                  f"{ours['newton_iterations']} Newton, residual {ours['residual']:.2e}",
                  flush=True)
            save()
            x0, radius, box = fixed_box_task(n, args.seed, pk)
            tol = max(float(pk.residual), 1e-10)
            # fixed-box time limit: the run budget, and no more than 3x our make_packing
            # time (reaching it already says the fixed-box minimiser is > 3x slower)
            limit = min(args.peer_time_limit, max(10.0, 3.0 * ours["wall_s"]))
            s_step = ours["wall_s"] / max(ours["fire_steps"], 1)
            try:
                case["ours_fixed_box"] = ours_fixed_box(x0, radius, box, tol, limit,
                                                        s_step)
                o = case["ours_fixed_box"]
                print(f"   ours fixed box: {o['status']} {o['wall_s']:.2f} s {o['steps']} steps "
                      f"residual {o['residual_reached']:.2e}", flush=True)
            except Exception as exc:  # recorded in the case, the run goes on
                logger.debug("N=%d p=%g: ours fixed box failed", n, p_try, exc_info=True)
                case["ours_fixed_box"] = {"error": repr(exc)}
            save()
            if peer is None:
                continue
            try:
                if n not in record["compile"]["jax"]:
                    peer.setup(radius, box)
                    record["compile"]["jax"][n] = peer.warmup(x0)
                else:
                    peer.setup(radius, box)  # box differs per pressure: re-jit
                    case["peer_jit_s"] = peer.warmup(x0)
                pr = peer.minimise(x0, radius, box, tol, limit)
                case["peer"] = pr
                print(f"   peer: {pr['status']} {pr['wall_s']:.2f} s {pr['steps']} steps "
                      f"residual {pr['residual_reached']:.2e}", flush=True)
                if pr["status"] == "converged":
                    case["peer_over_ours"] = pr["wall_s"] / ours["wall_s"]
                    case["peer_over_ours_cpu"] = pr["cpu_s"] / ours["cpu_s"]
                if "levels_reached" in case.get("ours_fixed_box", {}):
                    com = _common(pr, case["ours_fixed_box"])
                    if com:
                        com["kernel_ratio_peer_over_ours_fixed_box"] = (
                            com["time_a_s"] / com["time_b_s"])
                        com["kernel_ratio_cpu"] = com["cpu_a_s"] / max(com["cpu_b_s"], 1e-9)
                        com["note"] = "a = peer (jax-md), b = ours_fixed_box"
                    case["common_tolerance"] = com
            except Exception as exc:  # recorded in the case, the run goes on
                logger.debug("N=%d p=%g: peer failed", n, p_try, exc_info=True)
                case["peer"] = {"error": repr(exc), "traceback": traceback.format_exc()[-2000:]}
                print("   peer error:", exc, flush=True)
            save()
        # force evaluation timing on the highest-pressure packing made at this N
        if made:
            pk = made[0]
            fr = time_force_kernel(pk)
            fr["pressure"] = pk.pressure
            record["force_eval"]["ours"].append(fr)
            if peer is not None:
                try:
                    peer.setup(pk.radius, float(pk.box_length))
                    peer.warmup(pk.position)
                    t_best, t_med = peer.time_force(pk.position)
                    record["force_eval"]["peer"].append(
                        {"N": n, "s_per_force_eval": t_best, "s_per_force_eval_median": t_med})
                except Exception as exc:  # recorded, the run goes on
                    logger.debug("N=%d: peer force timing failed", n, exc_info=True)
                    record["force_eval"]["peer"].append({"N": n, "error": repr(exc)})
            print(f"N={n}: {fr['s_per_force_eval']:.3e} s/force eval", flush=True)
            save()

    fe = record["force_eval"]
    fe["fit_ours"] = fit_exponent([r["N"] for r in fe["ours"]],
                                  [r["s_per_force_eval"] for r in fe["ours"]])
    fe["fit_ours_neighbour_list"] = fit_exponent(
        [r["N"] for r in fe["ours"]], [r["s_per_neighbour_list_build"] for r in fe["ours"]])
    good = [r for r in fe["peer"] if "s_per_force_eval" in r]
    fe["fit_peer"] = fit_exponent([r["N"] for r in good], [r["s_per_force_eval"] for r in good])
    record["summary"] = summarise(record)
    save()
    plot(record, png)
    print(f"wrote {args.out} and {png}; load average at end: {record['loadavg_end']}")


if __name__ == "__main__":
    main()
