"""Speed at scale (issue 11): every target with its baseline timed in the same run.

Sections (``--sections``; all but ``packing`` by default):

``linalg``
    One factorisation of ``K + sigma B`` (the matrix of the krylov shifts) by
    every installed backend of :mod:`pipeline.linalg`: analysis, factor,
    refactor at another shift, solves with 1, 2 and 36 right-hand sides, in
    units of the hand-written reference, and the project's SuperLU call before
    the fix (``MMD_AT_PLUS_A`` in ``SymmetricMode``, no postorder).
``gstar``
    G*(36 omega) (1e-5 .. 1e2) by ``auto`` under every installed backend:
    at N = 4096 (p = 1e-3, beta = 1) against the hand-written SuperLU per
    omega (the faster of ``splu`` of the interior ``K + i omega B`` with
    scipy's defaults and ``splu`` of the full (u, theta, gamma) matrix with
    ``MMD_AT_PLUS_A`` and no pivoting, one solve per frequency; target >=
    15x), and at N = 16384 (p = 1e-4) in units (target
    <= 1 unit).  The worst relative difference to ``direct`` is recorded.
``modes``
    The 200 slowest eigenrates at N = 16384 by every sparse eigensolver
    (``SPARSE_EIGENSOLVERS``) under every installed backend, in units (target <= 10).
``packing``
    ``make_packing`` N = 1024, p = 1e-4 on ``--seeds`` seeds against a plain
    numba FIRE + bisection generator on the same seeds (target >= 3x), and
    ``make_packing`` at ``--pack-sizes`` (targets 30 s at 16384, 180 s at
    65536), one Numba thread.  Superseded by ``packing_benchmark.py --targets
    --threads 2`` (``packing_targets.json``, read for the targets when present).
``large``
    N = 65536 (p = 1e-4, beta = 1): G*(36 omega) and the 200 slowest
    eigenrates, each in its own process: wall time and peak memory (target
    24 GiB).
``startup``
    ``pipeline pack`` / ``response`` on N = 16 as processes against the
    computation itself (target: overhead <= 0.5 s).
``numba_free``
    Whole processes of ``--help``, ``--version``, ``info``, ``convert``,
    ``status``, ``response`` and ``modes`` (N = 256, p = 1e-3) against
    ``python -c "import numpy, scipy.sparse, xarray"`` and ``import numba``,
    interleaved, wall and child CPU time; whether each imported numba
    (``-X importtime``).  Targets: info and convert <= 0.15 s above the
    baseline, response on N = 256 <= 0.5 s.  Writes
    ``results/benchmarks/startup.json``.
``certified``
    ``krylov`` with its certified error rule (``rtol`` = 1e-8) against the
    same run's baselines: at N = 4096 (p = 1e-3, beta = 1) the hand-written
    SuperLU per omega and ``krylov`` under the residual rule (``rtol=None``,
    tol = 1e-10), target >= 15x the hand-written baseline; at N = 16384
    (p = 1e-4) in units, target <= 2.  And the certification table: at
    ``--cert-sizes`` x p = 1e-2 .. 1e-5 x beta = 0.01, 1, 100, every
    certified bound (G*, G', G'') against the error from a reference
    refined with long-double residuals (error ~1e-16).  Writes
    ``results/benchmarks/gstar_certified.json`` (not scale.json).

Each section's run (command, commit, start and end time, load) is recorded in
``section_runs``, so a file merged from several runs says where each number
comes from.

The **unit** of a packing is one hand-written real SuperLU factorisation of
the full (u, theta, gamma) ``K + B``: ``splu(K_full + B_full,
permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0)``, timed in the same run
(median of ``--repeat``).  Every timing records the load average; all
alternatives are timed in interleaved rounds.  Writes
``results/benchmarks/scale.json``.  Packings are cached under
``results/benchmarks/packings/`` (``N{N}_p{p:.0e}_s{seed}.nc``).

Usage (one BLAS thread; on a quiet machine for the numbers of record)::

    OMP_NUM_THREADS=1 python benchmarks/scale_benchmark.py [--sections gstar modes ...] [--quick]
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import _harness
import numpy as np
import response_benchmark
import scipy.sparse.linalg as spla

from kernels import jamming as jm
from pipeline import linalg
from pipeline.jamming import FIRE_DT, SKIN, initial_state, make_packing
from pipeline.matrices import damping_matrix, linear_system, stiffness_matrix
from pipeline.modes import relaxational_modes
from pipeline.modes_methods import METHODS as MODES_METHODS
from pipeline.packing import contact_geometry, contact_state, residual_floor
from pipeline.packing_io import read_packing
from pipeline.response import complex_shear_modulus

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "benchmarks" / "scale.json"
OUT_CERTIFIED = ROOT / "results" / "benchmarks" / "gstar_certified.json"
OUT_STARTUP = ROOT / "results" / "benchmarks" / "startup.json"
#: The make_packing target rows of record (``benchmarks/packing_benchmark.py --targets``), where present.
PACKING_TARGETS = OUT.parent / "packing_targets.json"
OMEGA = np.geomspace(1e-5, 1e2, 36)
TOL = 1e-10
#: The sparse eigensolvers timed in the modes section (those the package has).
SPARSE_EIGENSOLVERS = ("shift-invert", "block-krylov")
#: The eigensolver of the N = 65536 row (the fastest at N = 16384 in the modes section).
LARGE_EIGENSOLVER = "block-krylov"
logger = logging.getLogger("scale_benchmark")


def load():
    """The 1-minute load average now."""
    return os.getloadavg()[0]


def get_packing(n, pressure, seed=1):
    """make_packing(n, pressure, seed=seed), cached as netCDF: the response benchmark's cache (one copy)."""
    return response_benchmark.get_packing(n, pressure, seed=seed)


def unit_matrix(geometry):
    """The full (u, theta, gamma) K + B at beta = 1 (the unit's matrix), CSC."""
    return (stiffness_matrix(geometry) + damping_matrix(geometry, beta=1.0)).tocsc()


def time_unit(full):
    """One hand-written real SuperLU factorisation of the full K + B: (seconds, fill)."""
    t0 = time.perf_counter()
    lu = spla.splu(full, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0)
    return time.perf_counter() - t0, int(lu.L.nnz + lu.U.nnz)


def rounds(cases, repeat):
    """Run the zero-argument callables ``cases`` in ``repeat`` interleaved rounds.

    Returns name -> {"times", "median", "loads", "last"} (``last``: the
    callable's last return value).  A callable that returns a dict with
    ``"seconds"`` timed its own computation (set-up such as assembly
    excluded): that time is used instead of the whole call's.
    """
    out = {name: {"times": [], "loads": []} for name in cases}
    for _ in range(repeat):
        for name, fn in cases.items():
            t0 = time.perf_counter()
            value = fn()
            took = time.perf_counter() - t0
            if isinstance(value, dict) and "seconds" in value:
                took = value.pop("seconds")
            out[name]["times"].append(took)
            out[name]["loads"].append(load())
            out[name]["last"] = value
    for rec in out.values():
        rec["median"] = float(np.median(rec["times"]))
    return out


# ----------------------------------------------------------------------------------------------
# linalg


def linalg_section(sizes, repeat):
    rows = []
    for n in sizes:
        packing, _ = get_packing(n, 1e-4)
        geom = contact_geometry(packing)
        system = linear_system(geom, beta=1.0)
        full = unit_matrix(geom)
        k, b = system.stiffness.tocsc(), system.damping.tocsc()
        a1, a2 = (k + b).tocsc(), (k + math.sqrt(1e-3) * b).tocsc()
        rng = np.random.default_rng(1)
        rhs = {m: rng.standard_normal((a1.shape[0], m)) for m in (1, 2, 36)}

        def backend_case(name):
            def run():
                t0 = time.perf_counter()
                an = linalg.analyze(a1, "K + B", backend=name)
                t1 = time.perf_counter()
                f1 = an.factorize(a1)
                t2 = time.perf_counter()
                f2 = an.factorize(a2)
                t3 = time.perf_counter()
                rec = {"analyze": t1 - t0, "factor": t2 - t1, "refactor": t3 - t2, "backend": f1.backend,
                       "ordering": f1.ordering}
                for m, r in rhs.items():
                    t = time.perf_counter()
                    x = f2.solve(r[:, 0] if m == 1 else r)
                    rec[f"solve{m}"] = time.perf_counter() - t
                rec["residual"] = float(np.linalg.norm(a2 @ x - rhs[36]) / np.linalg.norm(rhs[36]))
                return rec
            return run

        def old_superlu():
            lu = spla.splu(a1, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
            return {"fill": int(lu.L.nnz + lu.U.nnz)}

        cases = {"unit": lambda: {"fill": time_unit(full)[1]},
                 "superlu before the fix (MMD_AT_PLUS_A, SymmetricMode, no postorder)": old_superlu}
        cases.update({f"backend {name}": backend_case(name) for name in linalg.available_backends()})
        res = rounds(cases, repeat)
        unit = res["unit"]["median"]
        row = {"N": n, "n_interior": int(a1.shape[0]), "nnz": int(a1.nnz), "unit_s": unit,
               "unit_fill": res["unit"]["last"]["fill"], "loads": res["unit"]["loads"], "cases": {}}
        for name, rec in res.items():
            if name == "unit":
                continue
            last = rec.pop("last")
            rec["units"] = rec["median"] / unit
            rec.update(last)
            row["cases"][name] = rec
        rows.append(row)
        logger.info("linalg N=%d unit %.3f s: %s", n, unit,
                    ", ".join(f"{k} {v['median']:.3f} s" for k, v in row["cases"].items()))
    return rows


# ----------------------------------------------------------------------------------------------
# G* and modes


def handwritten_superlu_gstar(system, omega):
    """The baseline: scipy's splu (default options) of K + i omega B at each frequency, one solve each."""
    k, b = system.stiffness.tocsc(), system.damping.tocsc()
    ks, bs = system.stiffness_strain, system.damping_strain
    out = np.empty(omega.size, complex)
    for n, w in enumerate(omega):
        a = ks + 1j * w * bs
        x = spla.splu((k + 1j * w * b).tocsc()).solve(-a)
        out[n] = (system.stiffness_corner + 1j * w * system.damping_corner + a @ x) / system.volume
    return out


def full_matrices(system):
    """The full (u, theta, gamma) K and B with particle 0 grounded (its u_x, u_y: the rigid translations)."""
    g = system.geometry
    k_full, b_full = stiffness_matrix(g), damping_matrix(g, beta=system.beta)
    keep = np.r_[2:k_full.shape[0]]
    return k_full[keep][:, keep].tocsc(), b_full[keep][:, keep].tocsc()


def handwritten_full_superlu_gstar(system, omega, full):
    """The issue's hand-written variant of the baseline, G* = 1/gamma at unit stress.

    The full (u, theta, gamma) ``K + i omega B`` (``full``, from
    :func:`full_matrices`, assembled outside the timing like the project's
    matrices), ``splu(permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0)`` per frequency.
    """
    k_full, b_full = full
    rhs = np.zeros(k_full.shape[0])
    rhs[-1] = system.volume  # sigma_hat = (0, ..., 0, Omega), sigma = 1
    out = np.empty(omega.size, complex)
    for n, w in enumerate(omega):
        q = spla.splu((k_full + 1j * w * b_full).tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0).solve(
            rhs.astype(complex))
        out[n] = 1.0 / q[-1]
    return out


def _auto_gstar(system, backend):
    def run():
        t0 = time.perf_counter()
        fresh = linear_system(system.geometry, beta=system.beta)  # no cached factors; assembly not timed
        t1 = time.perf_counter()
        with linalg.use_backend(backend):
            r = complex_shear_modulus(fresh, OMEGA, tol=TOL)
        return {"seconds": time.perf_counter() - t1, "assembly_s": t1 - t0,
                "method": r.requested, "backend": r.info.get("backend"), "shifts": r.info.get("shifts"),
                "basis_size": r.info.get("basis_size"), "max_residual": float(r.residual.max()),
                "fallback": bool(r.fallback.any()), "modulus": r.modulus}
    return run


def gstar_section(repeat, quick=False):
    rows = []
    for n, p, baseline in ((4096, 1e-3, "handwritten"), (16384, 1e-4, "unit")):
        if quick and n > 4096:
            continue
        packing, _ = get_packing(n, p)
        geom = contact_geometry(packing)
        system = linear_system(geom, beta=1.0)
        t0 = time.perf_counter()
        ref = complex_shear_modulus(system, OMEGA, method="direct", tol=TOL)
        t_direct = time.perf_counter() - t0
        cases = {f"auto {be}": _auto_gstar(system, be) for be in linalg.available_backends()}
        if baseline == "handwritten":
            cases["hand-written SuperLU per omega"] = lambda: {"modulus": handwritten_superlu_gstar(system, OMEGA)}
            full = full_matrices(system)
            cases["hand-written full-matrix SuperLU per omega (MMD_AT_PLUS_A, no pivoting)"] = lambda: {
                "modulus": handwritten_full_superlu_gstar(system, OMEGA, full)}
        else:
            full = unit_matrix(geom)
            cases["unit"] = lambda: {"fill": time_unit(full)[1]}
        res = rounds(cases, repeat)
        full_name = "hand-written full-matrix SuperLU per omega (MMD_AT_PLUS_A, no pivoting)"
        if baseline == "handwritten":  # the faster of the two hand-written variants
            base = min(res["hand-written SuperLU per omega"]["median"], res[full_name]["median"])
        else:
            base = res["unit"]["median"]
        row = {"N": n, "pressure": p, "beta": 1.0, "n_interior": system.n_interior, "direct_s": t_direct,
               "direct_backend": ref.info.get("backend"), "baseline": baseline, "baseline_s": base, "cases": {}}
        for name, rec in res.items():
            last = rec.pop("last")
            g = last.pop("modulus", None)
            if g is not None:
                rec["max_rel_diff_vs_direct"] = float(np.max(np.abs(g - ref.modulus) / np.abs(ref.modulus)))
            rec.update(last)
            if baseline == "handwritten":
                rec["speedup_vs_handwritten"] = base / rec["median"]
            else:
                rec["units"] = rec["median"] / base
            row["cases"][name] = rec
        rows.append(row)
        logger.info("G* N=%d: baseline %.3f s; %s", n, base,
                    ", ".join(f"{k} {v['median']:.3f} s" for k, v in row["cases"].items()))
    return rows


def _modes_case(system, backend, k, method="shift-invert"):
    def run():
        t0 = time.perf_counter()
        fresh = linear_system(system.geometry, beta=system.beta)  # no cached factors; assembly not timed
        t1 = time.perf_counter()
        with linalg.use_backend(backend):
            m = relaxational_modes(fresh, k=k, method=method)
        return {"seconds": time.perf_counter() - t1, "assembly_s": t1 - t0, "method": method,
                "backend": m.info.get("backend"), "max_residual": float(np.max(m.residual)),
                "slowest": float(m.eigenrate[0]), "fastest_of_k": float(m.eigenrate[-1]),
                "iterations": int(m.iterations), "eigenrate": m.eigenrate}
    return run


def modes_section(repeat, k=200, n=16384):
    packing, _ = get_packing(n, 1e-4)
    geom = contact_geometry(packing)
    system = linear_system(geom, beta=1.0)
    full = unit_matrix(geom)
    cases = {"unit": lambda: {"fill": time_unit(full)[1]}}
    for method in SPARSE_EIGENSOLVERS:
        if method in MODES_METHODS:
            cases.update({f"{method} {be}": _modes_case(system, be, k, method) for be in linalg.available_backends()})
    res = rounds(cases, repeat)
    unit = res["unit"]["median"]
    ref = None
    row = {"N": n, "pressure": 1e-4, "beta": 1.0, "k": k, "unit_s": unit, "cases": {}}
    for name, rec in res.items():
        last = rec.pop("last")
        w = last.pop("eigenrate", None)
        if w is not None:
            ref = w if ref is None else ref
            rec["max_rel_diff_vs_first_backend"] = float(np.max(np.abs(w / ref - 1)))
        rec.update(last)
        rec["units"] = rec["median"] / unit
        row["cases"][name] = rec
    logger.info("modes N=%d k=%d: unit %.3f s; %s", n, k, unit,
                ", ".join(f"{k_} {v['median']:.3f} s" for k_, v in row["cases"].items()))
    return row


# ----------------------------------------------------------------------------------------------
# packing


def bisection_packing(n, p_target, seed, tolerance=1e-10, pressure_tolerance=0.01, max_steps=10**7):
    """Baseline: plain numba FIRE at fixed box + bisection (then secant) in phi for the target pressure.

    Starts from make_packing's own initial state (same seed, phi = 0.86); each
    trial phi rescales the last minimised positions affinely and runs the
    fixed-box FIRE kernel to ``max |F| / <f> < tolerance`` (clamped to the
    round-off floor; at most ``100 N + 50000`` steps, else a phi 1e-4 away is
    tried) or to an unjammed state (p = 0).  The bracket is
    bisected in phi (secant in log p once both ends have p > 0) until
    ``|p / p_target - 1| < pressure_tolerance``.  Returns (steps, minimisations,
    pressure, residual).
    """
    state, _ = initial_state(n, seed=seed)
    radius = state.radius
    area = np.pi * np.sum(radius ** 2)
    y = state.reference.copy()
    box = state.box_reference
    skin = SKIN * 2.0 * float(np.mean(radius))
    steps = runs = 0
    per_run = 100 * n + 50_000  # FIRE steps of one minimisation at most
    lo, hi = None, None  # (phi, log p) with p < target / p > target
    phi = area / box ** 2
    while steps < max_steps:
        new_box = math.sqrt(area / phi)
        y = y * (new_box / box)
        box = new_box
        ftol = tolerance
        for _ in range(4):  # the kernel's residual counts every particle: tighten until the criterion is met
            _, s, status, ratio, _, _ = jm.fire_minimize(y, radius, box, 0.0, 1.0, False, 1.0, ftol, 1.0, FIRE_DT,
                                                         min(per_run, max_steps - steps), skin, np.zeros_like(y),
                                                         np.zeros(6))
            steps += s
            runs += 1
            if status != jm.STATUS_CONVERGED:
                break
            st = contact_state(y, radius, box)
            target = max(tolerance, residual_floor(box, st.mean_force))
            if st.residual < target:
                break
            ftol = 0.5 * min(ftol, target)
        if status in (jm.STATUS_MAX_STEPS, jm.STATUS_STALLED):  # stuck at this phi: a slightly different one
            phi *= 1.0 + 1e-4 * (1 if lo is None else -1)
            continue
        if status == jm.STATUS_UNJAMMED:
            p = 0.0
        else:
            st = contact_state(y, radius, box)
            p = st.pressure
        if p > 0 and abs(p / p_target - 1) < pressure_tolerance and status == jm.STATUS_CONVERGED:
            return {"steps": steps, "minimisations": runs, "pressure": p, "residual": float(st.residual)}
        if p < p_target:
            lo = (phi, math.log(p) if p > 0 else None)
        else:
            hi = (phi, math.log(p))
        if hi is None:
            phi *= 1.01
        elif lo is None:
            phi *= 0.995
        elif lo[1] is not None:  # secant in log p
            t = (math.log(p_target) - lo[1]) / (hi[1] - lo[1])
            phi = lo[0] + min(max(t, 0.1), 0.9) * (hi[0] - lo[0])
        else:
            phi = 0.5 * (lo[0] + hi[0])
    return {"steps": steps, "minimisations": runs, "pressure": None, "residual": None, "failed": True}


def packing_section(seeds, sizes):
    make_packing(64, 1e-2, seed=1)  # compiled / cache loaded outside the timings
    bisection_packing(64, 1e-2, 1)
    rows = {"N1024": []}
    for seed in seeds:
        rec = {"seed": seed}
        for name, fn in (("make_packing", lambda: make_packing(1024, 1e-4, seed=seed)),
                         ("fire_bisection", lambda: bisection_packing(1024, 1e-4, seed))):
            t0, c0 = time.perf_counter(), time.process_time()
            out = fn()
            rec[name] = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "load": load()}
            if name == "make_packing":
                rec[name].update(steps=out.n_iterations, residual=out.residual, newton=out.meta["newton_iterations"])
            else:
                rec[name].update(out)
        rec["speedup_cpu"] = rec["fire_bisection"]["cpu_s"] / rec["make_packing"]["cpu_s"]
        rows["N1024"].append(rec)
        logger.info("packing N=1024 seed %d: make_packing %.2f s, fire+bisection %.2f s (cpu)", seed,
                    rec["make_packing"]["cpu_s"], rec["fire_bisection"]["cpu_s"])
    mk = sum(r["make_packing"]["cpu_s"] for r in rows["N1024"])
    fb = sum(r["fire_bisection"]["cpu_s"] for r in rows["N1024"])
    rows["N1024_speedup_cpu_total"] = fb / mk
    for n in sizes:
        t0, c0, l0 = time.perf_counter(), time.process_time(), load()
        pk = make_packing(n, 1e-4, seed=1)
        rows[f"N{n}"] = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                         "load_start": l0, "load_end": load(), "steps": pk.n_iterations, "residual": pk.residual,
                         "newton": pk.meta["newton_iterations"]}
        logger.info("packing N=%d: %s", n, rows[f"N{n}"])
    return rows


# ----------------------------------------------------------------------------------------------
# certified G* (krylov's error rule)

CERT_PRESSURES = (1e-2, 1e-3, 1e-4, 1e-5)
FULL_NAME = "hand-written full-matrix SuperLU per omega (MMD_AT_PLUS_A, no pivoting)"
CERT_BETAS = (0.01, 1.0, 100.0)
RTOL = 1e-8


def long_double_reference(system, omega, steps=3):
    """G* to ~1e-16: complex LU per omega (pipeline.linalg), refinement with long-double residuals, stationary form.

    ``Omega G* = c + (a + r)^T x`` errs by ``r^T A^-1 r`` (second order in the
    long-double residual r), so the reference is limited by the long-double
    arithmetic and the conditioning, far below the 1e-12 asked of it.
    """
    ld, cld = np.longdouble, np.clongdouble
    k, b = system.stiffness.astype(ld).tocsr(), system.damping.astype(ld).tocsr()
    ks, bs = system.stiffness_strain.astype(ld), system.damping_strain.astype(ld)
    out = np.empty(omega.size, cld)
    analysis = None
    for n, w in enumerate(omega):
        lu = linalg.factorize((system.stiffness + 1j * w * system.damping).tocsc(), "reference", analysis=analysis)
        analysis = lu.analysis
        a = ks + 1j * ld(w) * bs
        x = lu.solve(-np.asarray(a, complex)).astype(cld)
        for _ in range(steps + 1):
            r = k @ x + 1j * ld(w) * (b @ x) + a
            if _ < steps:
                x = x - lu.solve(np.asarray(r, complex)).astype(cld)
        out[n] = (ld(system.stiffness_corner) + 1j * ld(w) * ld(system.damping_corner) + np.sum((a + r) * x)) \
            / ld(system.volume)
    return out


def _component_errors(g, ref):
    d = np.asarray(g, np.clongdouble) - ref
    return np.vstack([np.abs(d) / np.abs(ref), np.abs(d.real) / np.abs(ref.real),
                      np.abs(d.imag) / np.abs(ref.imag)]).astype(float)


def _gstar_case(system, rtol):
    def run():
        fresh = linear_system(system.geometry, beta=system.beta)  # no cached factors; assembly not timed
        t0, c0 = time.perf_counter(), time.process_time()
        r = complex_shear_modulus(fresh, OMEGA, method="krylov", tol=TOL, rtol=rtol)
        rec = {"seconds": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
               "basis_size": r.info.get("basis_size"), "shifts": r.info.get("shifts"),
               "rounds": r.info.get("rounds"), "certifications": r.info.get("certifications"),
               "fallback": int(r.fallback.sum()), "max_residual": float(r.residual.max()), "modulus": r.modulus}
        if rtol is not None:
            rec["max_error_bound"] = float(np.nanmax(np.vstack([r.error_bound, r.storage_error_bound,
                                                                 r.loss_error_bound])))
        return rec
    return run


def _cpu_case(fn):
    def run():
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        return {**out, "seconds": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}
    return run


def certified_timing(repeat, sizes=(4096, 16384)):
    """Certified krylov against the same run's hand-written SuperLU (N = 4096) or unit (N = 16384)."""
    rows = []
    for n, p, baseline in ((4096, 1e-3, "handwritten"), (16384, 1e-4, "unit")):
        if n not in sizes:
            continue
        packing, _ = get_packing(n, p)
        geom = contact_geometry(packing)
        system = linear_system(geom, beta=1.0)
        ref = long_double_reference(system, OMEGA)
        cases = {f"krylov certified rtol {RTOL:g}": _gstar_case(system, RTOL),
                 f"krylov residual rule tol {TOL:g}": _gstar_case(system, None)}
        if baseline == "handwritten":  # the two hand-written variants of the gstar section; the faster is the base
            cases["hand-written SuperLU per omega"] = _cpu_case(
                lambda: {"modulus": handwritten_superlu_gstar(system, OMEGA)})
            full = full_matrices(system)
            cases[FULL_NAME] = _cpu_case(lambda: {"modulus": handwritten_full_superlu_gstar(system, OMEGA, full)})
        else:
            full = unit_matrix(geom)
            cases["unit"] = _cpu_case(lambda: {"fill": time_unit(full)[1]})
        res = rounds(cases, repeat)
        if baseline == "handwritten":
            base_name = min(("hand-written SuperLU per omega", FULL_NAME), key=lambda k: res[k]["median"])
        else:
            base_name = "unit"
        base = res[base_name]["median"]
        row = {"N": n, "pressure": p, "beta": 1.0, "n_interior": system.n_interior, "baseline": baseline,
               "baseline_case": base_name, "baseline_s": base, "cases": {}}
        for name, rec in res.items():
            last = rec.pop("last")
            g = last.pop("modulus", None)
            if g is not None:
                err = _component_errors(g, ref)
                rec["max_rel_error_vs_reference"] = {"G*": float(err[0].max()), "G'": float(err[1].max()),
                                                     "G''": float(err[2].max())}
            rec.update(last)
            row["cases"][name] = rec
        base_cpu = row["cases"][base_name].get("cpu_s")
        for rec in row["cases"].values():
            key = "speedup_vs_handwritten" if baseline == "handwritten" else "units"
            rec[key] = base / rec["median"] if baseline == "handwritten" else rec["median"] / base
            if base_cpu and rec.get("cpu_s"):
                rec[key + "_cpu_last"] = (base_cpu / rec["cpu_s"]) if baseline == "handwritten" \
                    else rec["cpu_s"] / base_cpu
        rows.append(row)
        logger.info("certified G* N=%d: %s", n, {k: (round(v["median"], 3), v.get("basis_size"))
                                                 for k, v in row["cases"].items()})
    return rows


def certification_table(sizes, pressures=CERT_PRESSURES, betas=CERT_BETAS, path=None):
    """Every certified bound against the long-double reference error, per (N, p, beta) and frequency.

    Resumable: rows already in ``path`` are kept.
    """
    done = {}
    if path is not None and path.exists():
        for row in json.loads(path.read_text()).get("certification", []):
            done[(row["N"], row["pressure"], row["beta"])] = row
    rows = []
    for n in sizes:
        for p in pressures:
            packing, _ = get_packing(n, p)
            geom = contact_geometry(packing)
            for beta in betas:
                if (n, p, beta) in done:
                    rows.append(done[(n, p, beta)])
                    continue
                system = linear_system(geom, beta=beta)
                t0 = time.perf_counter()
                ref = long_double_reference(system, OMEGA)
                t_ref = time.perf_counter() - t0
                t0 = time.perf_counter()
                r = complex_shear_modulus(system, OMEGA, method="krylov", tol=TOL, rtol=RTOL)
                t_k = time.perf_counter() - t0
                err = _component_errors(r.modulus, ref)
                bound = np.vstack([r.error_bound, r.storage_error_bound, r.loss_error_bound])
                ratio = bound / np.maximum(err, 1e-300)
                row = {"N": n, "pressure": p, "beta": beta, "n_interior": system.n_interior,
                       "basis_size": r.info.get("basis_size"), "certifications": r.info.get("certifications"),
                       "fallback": int(r.fallback.sum()), "krylov_s": t_k, "reference_s": t_ref, "load": load(),
                       "max_error": {c: float(e.max()) for c, e in zip(("G*", "G'", "G''"), err)},
                       "max_bound": {c: float(b.max()) for c, b in zip(("G*", "G'", "G''"), bound)},
                       "min_bound_over_error": {c: float(q.min()) for c, q in zip(("G*", "G'", "G''"), ratio)},
                       "bound_below_error": int(np.sum(bound < err)),
                       "all_bounds_above_error": bool(np.all(bound >= err)),
                       "all_within_rtol": bool(np.all(bound <= RTOL))}
                rows.append(row)
                logger.info("certification N=%d p=%g beta=%g: m=%s fallback=%d, max err %.1e, max bound %.1e, "
                            "min bound/err %.2g", n, p, beta, row["basis_size"], row["fallback"], err.max(),
                            bound.max(), ratio.min())
                if path is not None:
                    rec = json.loads(path.read_text()) if path.exists() else {}
                    rec["certification"] = rows + [v for k, v in done.items() if v not in rows]
                    _harness.write_json(rec, path)
    return rows


def certified_section(repeat, sizes, quick=False):
    """Writes OUT_CERTIFIED: timing at N = 4096, the certification table (resumable), timing at N = 16384."""
    record = json.loads(OUT_CERTIFIED.read_text()) if OUT_CERTIFIED.exists() else {}
    record["meta"] = {**_harness.run_info(("numpy", "scipy")), "rtol": RTOL, "tol": TOL,
                      "omega": [float(OMEGA[0]), float(OMEGA[-1]), len(OMEGA)],
                      "unit": "splu(K_full + B_full, permc_spec='MMD_AT_PLUS_A', diag_pivot_thresh=0)",
                      "reference": "complex LU per omega (pipeline.linalg.factorize), 3 refinement steps with "
                                   "long-double residuals, stationary form c + (a + r)^T x in long double",
                      "loadavg_start": _harness.load_average()}
    _harness.write_json(record, OUT_CERTIFIED)
    record["timing"] = certified_timing(repeat, (4096,))
    _harness.write_json(record, OUT_CERTIFIED)
    record["certification"] = certification_table(sizes, path=OUT_CERTIFIED)
    if not quick:
        record["timing"] += certified_timing(repeat, (16384,))
    record = {**json.loads(OUT_CERTIFIED.read_text()), "timing": record["timing"],
              "certification": record["certification"], "meta": record["meta"]}
    record["meta"]["loadavg_end"] = _harness.load_average()
    record["meta"]["finished"] = _harness.utc_now()
    record["summary"] = {
        "every_bound_above_error": all(r["all_bounds_above_error"] for r in record["certification"]),
        "cases": len(record["certification"]),
        "fallback_frequencies": sum(r["fallback"] for r in record["certification"]),
        "min_bound_over_error": min(min(r["min_bound_over_error"].values()) for r in record["certification"]),
    }
    _harness.write_json(record, OUT_CERTIFIED)
    return {"written": str(OUT_CERTIFIED.relative_to(ROOT)), **record["summary"]}


# ----------------------------------------------------------------------------------------------
# start-up of the command line on a tiny input


def _wall(cmd, cwd):
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=True)
    return time.perf_counter() - t0, out.stdout


def startup_section(repeat=5):
    """``pipeline pack`` / ``response`` on N = 16 as processes against the computation itself.

    The computation is timed inside a fresh process (imports excluded, the
    first call's loading of Numba's cached kernels included, as the command
    pays it); the overhead is the command's wall time minus that, the
    target 0.5 s.  Also the bare interpreter and ``import numba``.
    """
    import tempfile

    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        pk = str(Path(tmp) / "p16.nc")
        inner_pack = ("import time; from pipeline.jamming import make_packing; t = time.perf_counter(); "
                      "make_packing(16, 1e-2, seed=1); print(time.perf_counter() - t)")
        inner_resp = ("import time; from pipeline.packing_io import read_packing; "
                      "from pipeline.datasets import response_dataset; t = time.perf_counter(); "
                      f"response_dataset(read_packing({pk!r}), beta=1.0, omega_min=1e-5, omega_max=1e2, n_omega=36)"
                      "; print(time.perf_counter() - t)")
        cases = {
            "python -c pass": [py, "-c", "pass"],
            "import numba": [py, "-c", "import numba"],
            "pack command": [py, "-m", "pipeline", "pack", "--n", "16", "--pressure", "1e-2", "--seed", "1",
                             "--out", pk],
            "pack computation": [py, "-c", inner_pack],
            "response command": [py, "-m", "pipeline", "response", pk, "--out", str(Path(tmp) / "r.nc")],
            "response computation": [py, "-c", inner_resp],
            "info command": [py, "-m", "pipeline", "info", pk],
        }
        _wall(cases["pack command"], ROOT)  # warm the kernel cache and the page cache
        rec = {name: {"wall": [], "inner": []} for name in cases}
        for _ in range(repeat):
            for name, cmd in cases.items():
                if name == "response command":
                    Path(tmp, "r.nc").unlink(missing_ok=True)
                wall, out = _wall(cmd, ROOT)
                rec[name]["wall"].append(wall)
                if name.endswith("computation"):
                    rec[name]["inner"].append(float(out.strip().splitlines()[-1]))
    row = {name: {"wall_median_s": float(np.median(v["wall"])),
                  **({"computation_median_s": float(np.median(v["inner"]))} if v["inner"] else {})}
           for name, v in rec.items()}
    for what in ("pack", "response"):
        row[f"{what} overhead"] = {"value_s": row[f"{what} command"]["wall_median_s"]
                                   - row[f"{what} computation"]["computation_median_s"]}
    row["load"] = load()
    logger.info("start-up: %s", row)
    return row


def _child_run(cmd, cwd):
    """Wall and CPU time (user + system of the child) of one process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def numba_free_section(repeat=5):
    """The commands that run no kernel, as whole processes against the bare imports (OUT_STARTUP)."""
    import tempfile

    py = sys.executable
    packing, _ = get_packing(256, 1e-3)
    with tempfile.TemporaryDirectory() as tmp:
        pk = str(Path(tmp) / "p256.nc")
        from pipeline.packing_io import write_packing

        write_packing(packing, pk)
        cfg = Path(tmp) / "tiny.toml"
        cfg.write_text('[study]\nname = "tiny"\n[ensemble]\nn_particles = 48\npressures = [1e-2]\n'
                       'packings_per_pressure = 2\nseed = 7\n')
        out = str(Path(tmp) / "out")
        cases = {
            "baseline: import numpy, scipy.sparse, xarray": [py, "-c", "import numpy, scipy.sparse, xarray"],
            "import numba": [py, "-c", "import numba"],
            "--help": [py, "-m", "pipeline", "--help"],
            "--version": [py, "-m", "pipeline", "--version"],
            "info N=256": [py, "-m", "pipeline", "info", pk],
            "convert N=256": [py, "-m", "pipeline", "convert", pk, "--out", str(Path(tmp) / "p.xyz")],
            "status (empty study)": [py, "-m", "pipeline", "status", str(cfg), "--results", out],
            "response N=256 (36 omega)": [py, "-m", "pipeline", "response", pk, "--out", str(Path(tmp) / "r.nc")],
            "modes N=256 (all, dense)": [py, "-m", "pipeline", "modes", pk, "--out", str(Path(tmp) / "m.nc")],
        }
        imports_numba = {}
        for name, cmd in cases.items():  # warm the page cache; record what each imports
            for f in ("r.nc", "m.nc", "p.xyz"):
                Path(tmp, f).unlink(missing_ok=True)
            done = subprocess.run([cmd[0], "-X", "importtime", *cmd[1:]], cwd=ROOT, capture_output=True, text=True)
            imports_numba[name] = any(line.rstrip().endswith("| numba") or line.rstrip().endswith(" numba")
                                      for line in done.stderr.splitlines())
        rec = {name: {"wall": [], "cpu": [], "loads": []} for name in cases}
        for _ in range(repeat):
            for name, cmd in cases.items():
                for f in ("r.nc", "m.nc", "p.xyz"):
                    Path(tmp, f).unlink(missing_ok=True)
                wall, cpu = _child_run(cmd, ROOT)
                rec[name]["wall"].append(wall)
                rec[name]["cpu"].append(cpu)
                rec[name]["loads"].append(load())
    base = "baseline: import numpy, scipy.sparse, xarray"
    b_wall, b_cpu = float(np.median(rec[base]["wall"])), float(np.median(rec[base]["cpu"]))
    rows = {name: {"wall_median_s": float(np.median(v["wall"])), "cpu_median_s": float(np.median(v["cpu"])),
                   "wall_above_baseline_s": float(np.median(v["wall"])) - b_wall,
                   "cpu_above_baseline_s": float(np.median(v["cpu"])) - b_cpu,
                   "imports_numba": imports_numba[name], "loads": v["loads"], "wall_s": v["wall"], "cpu_s": v["cpu"]}
            for name, v in rec.items()}
    targets = {"info <= 0.15 s above baseline": rows["info N=256"]["cpu_above_baseline_s"] <= 0.15,
               "convert <= 0.15 s above baseline": rows["convert N=256"]["cpu_above_baseline_s"] <= 0.15,
               "response N=256 <= 0.5 s above baseline":
                   rows["response N=256 (36 omega)"]["cpu_above_baseline_s"] <= 0.5}
    record = {"meta": {**_harness.run_info(("numpy", "scipy", "numba", "xarray")), "repeat": repeat,
                       "note": "targets judged on child CPU time (the machine is shared; wall is recorded too)"},
              "commands": rows, "targets_met_on_cpu": targets}
    _harness.write_json(record, OUT_STARTUP)
    logger.info("numba-free start-up: %s", {k: (round(v["wall_above_baseline_s"], 3),
                                                round(v["cpu_above_baseline_s"], 3), v["imports_numba"])
                                            for k, v in rows.items()})
    return {"written": str(OUT_STARTUP.relative_to(ROOT)), "targets_met_on_cpu": targets}


# ----------------------------------------------------------------------------------------------
# N = 65536 in subprocesses (peak memory)


def _child(task, n, k, path=None):
    """Run one large task in this process; print its record as JSON."""
    packing, t_pack = (read_packing(path), 0.0) if path else get_packing(n, 1e-4)
    system = linear_system(contact_geometry(packing), beta=1.0)
    t0 = time.perf_counter()
    if task == "gstar":
        r = complex_shear_modulus(system, OMEGA, tol=TOL)
        rec = {"method": r.requested, "backend": r.info.get("backend"), "shifts": r.info.get("shifts"),
               "basis_size": r.info.get("basis_size"), "max_residual": float(r.residual.max()),
               "fallback": bool(r.fallback.any())}
    elif task == "modes":
        m = relaxational_modes(system, k=k, method=LARGE_EIGENSOLVER)
        rec = {"method": LARGE_EIGENSOLVER, "backend": m.info.get("backend"), "max_residual": float(np.max(m.residual)),
               "slowest": float(m.eigenrate[0]), "k": k}
    else:
        full = unit_matrix(system.geometry)
        rec = {"fill": time_unit(full)[1]}
    rec.update(task=task, N=packing.n_particles, packing=str(path or "cached make_packing"),
               n_interior=system.n_interior, wall_s=time.perf_counter() - t0,
               packing_s=t_pack, peak_rss_gib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
               load_end=load())
    print(json.dumps(rec))


def large_section(n=65536, k=200, path=None):
    rows = []
    for task in ("unit", "gstar", "modes"):
        l0 = load()
        extra = ["--large-packing", str(path)] if path else []
        proc = subprocess.run([sys.executable, __file__, "--child", task, "--child-n", str(n), "--child-k", str(k),
                               *extra], capture_output=True, text=True)
        if proc.returncode:
            rows.append({"task": task, "status": "failed", "stderr": proc.stderr[-2000:]})
            continue
        rec = json.loads(proc.stdout.strip().splitlines()[-1])
        rec["load_start"] = l0
        rows.append(rec)
        logger.info("N=%d %s: %s", n, task, rec)
    return rows


# ----------------------------------------------------------------------------------------------


def targets(record):
    """The issue's targets, each with the measured value and whether it is met."""
    out = {}
    for row in record.get("gstar", []):
        best = min((v for k, v in row["cases"].items() if k.startswith("auto")), key=lambda v: v["median"])
        if row["baseline"] == "handwritten":
            out["gstar_4096_speedup_vs_handwritten_superlu"] = {
                "value": best["speedup_vs_handwritten"], "target": ">= 15", "met": best["speedup_vs_handwritten"] >= 15,
                "backend": best.get("backend")}
        else:
            out["gstar_16384_units"] = {"value": best["units"], "target": "<= 1", "met": best["units"] <= 1,
                                        "backend": best.get("backend")}
    if record.get("modes"):
        best = min((v for k, v in record["modes"]["cases"].items() if k != "unit"), key=lambda v: v["median"])
        out["eigenrates200_16384_units"] = {"value": best["units"], "target": "<= 10", "met": best["units"] <= 10,
                                            "method": best.get("method"), "backend": best.get("backend")}
    pk = record.get("packing")
    if PACKING_TARGETS.exists():  # the packing rows of record (packing_benchmark.py --targets, Numba threads)
        rows = json.loads(PACKING_TARGETS.read_text())["rows"]
        speedup = rows["N1024_speedup_cpu_total"]
        out["make_packing_1024_speedup_vs_fire_bisection"] = {
            "value": speedup, "target": ">= 3", "met": speedup >= 3, "source": PACKING_TARGETS.name,
            "seeds": [r["seed"] for r in rows["N1024_vs_fire_bisection"]]}
        for n, limit in ((16384, 30.0), (65536, 180.0)):
            if f"N{n}" in rows:
                r = rows[f"N{n}"]
                out[f"make_packing_{n}_s"] = {"value": r["wall_s"], "target": f"<= {limit:g}",
                                              "met": r["wall_s"] <= limit, "threads": r["threads"],
                                              "fire_steps": r["fire_steps"], "seed": 1,
                                              "source": PACKING_TARGETS.name}
        pk = None
    if pk:
        out["make_packing_1024_speedup_vs_fire_bisection"] = {
            "value": pk["N1024_speedup_cpu_total"], "target": ">= 3", "met": pk["N1024_speedup_cpu_total"] >= 3}
        for n, limit in ((16384, 30.0), (65536, 180.0)):
            if f"N{n}" in pk:
                out[f"make_packing_{n}_s"] = {"value": pk[f"N{n}"]["wall_s"], "target": f"<= {limit:g}",
                                              "met": pk[f"N{n}"]["wall_s"] <= limit}
    for what in ("pack", "response"):
        if record.get("startup"):
            over = record["startup"][f"{what} overhead"]["value_s"]
            out[f"{what}_startup_overhead_s"] = {"value": over, "target": "<= 0.5", "met": over <= 0.5}
    for rec in record.get("large", []):
        if "peak_rss_gib" in rec and rec["task"] != "unit":
            out[f"N65536_{rec['task']}"] = {"value_s": rec["wall_s"], "peak_rss_gib": rec["peak_rss_gib"],
                                            "target": "within 24 GiB", "met": rec["peak_rss_gib"] <= 24}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sections", nargs="+", default=["linalg", "gstar", "modes", "large", "startup"],
                    choices=["linalg", "gstar", "modes", "packing", "large", "startup", "certified",
                             "numba_free"])
    ap.add_argument("--cert-sizes", type=int, nargs="+", default=[256, 1024, 4096],
                    help="N of the certification table (section certified)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--pack-sizes", type=int, nargs="*", default=[16384, 65536])
    ap.add_argument("--linalg-sizes", type=int, nargs="+", default=[4096, 16384])
    ap.add_argument("--quick", action="store_true", help="1 round, N <= 4096 only, 2 seeds, no large packings")
    ap.add_argument("--large-packing", help="packing file for the large section (default: make_packing N=65536, "
                                            "cached)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--child-n", type=int, default=65536, help=argparse.SUPPRESS)
    ap.add_argument("--child-k", type=int, default=200, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    with _harness.pin_threads():
        if args.child:
            _child(args.child, args.child_n, args.child_k, args.large_packing)
            return
        if args.quick:
            args.repeat, args.seeds, args.pack_sizes = 1, args.seeds[:2], []
            args.linalg_sizes = [n for n in args.linalg_sizes if n <= 4096]
            args.sections = [s for s in args.sections if s not in ("modes", "large")]
        record = json.loads(OUT.read_text()) if OUT.exists() else {}
        if PACKING_TARGETS.exists() and "packing" not in args.sections:
            record.pop("packing", None)  # superseded by packing_targets.json (threads, newer kernels)
        record["meta"] = {**_harness.run_info(("numpy", "scipy", "numba", "cvxopt", "pypardiso", "mkl",
                                                "scikit-sparse")),
                          "backends": list(linalg.available_backends()), "quick": args.quick,
                          "unit": "splu(K_full + B_full, permc_spec='MMD_AT_PLUS_A', diag_pivot_thresh=0)",
                          "omega": [float(OMEGA[0]), float(OMEGA[-1]), len(OMEGA)], "tol": TOL}
        # each section records its own run (commit, time, load): a file merged from several runs says
        # which run each number comes from, not only the last one's meta
        runs = record.setdefault("section_runs", {})
        builders = {"linalg": lambda: linalg_section(args.linalg_sizes, args.repeat),
                    "gstar": lambda: gstar_section(args.repeat, args.quick),
                    "modes": lambda: modes_section(args.repeat),
                    "packing": lambda: packing_section(args.seeds, args.pack_sizes),
                    "large": lambda: large_section(path=args.large_packing),
                    "startup": startup_section,
                    "certified": lambda: certified_section(args.repeat, args.cert_sizes, args.quick),
                    "numba_free": numba_free_section}
        for name, build in builders.items():
            if name not in args.sections:
                continue
            run = {"command": record["meta"]["command"], "git": _harness.git_state(),
                   "started": _harness.utc_now(), "loadavg_start": _harness.load_average()}
            record[name] = build()
            runs[name] = {**run, "finished": _harness.utc_now(), "loadavg_end": _harness.load_average()}
            _harness.write_json(record, OUT)
        record["targets"] = targets(record)
        record["meta"]["loadavg_end"] = _harness.load_average()
        record["meta"]["finished"] = _harness.utc_now()
        _harness.write_json(record, OUT)
        logger.info("targets: %s", json.dumps(record["targets"], indent=1, default=float))


if __name__ == "__main__":
    main()
