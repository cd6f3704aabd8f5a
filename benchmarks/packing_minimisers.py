"""One rung of the pressure ladder by three minimisers from the same state (issue 22, item 2).

Is FIRE the right minimiser near jamming?  For each N, rung start pressure
p0 and seed, the state at p0 is made by FIRE down :func:`pipeline.jamming.pressure_ladder`
(every stage one call of :func:`kernels.jamming.fire_minimize` to the
``"ladder"`` protocol's rung residual 1e-3); from that state the next rung
(p0 / 10^(1/2), relaxed to the same residual and |p / p1 - 1| < 1e-3) is made
by

* ``fire``: FIRE 2.0 on the enthalpy (the protocol's minimiser, one kernel call);
* ``plbfgs``: L-BFGS (memory 10) on the same enthalpy H(y, eps) = U + p L^2,
  preconditioned by the contact network (Packwood et al., J. Chem. Phys. 144,
  164109 (2016)): P = e^(2 eps) K_c + mu I, K_c the stiffness of the current
  contacts without their pre-stress (blocks n n^T), bordered by the box
  log-strain row of :func:`pipeline.jamming.enthalpy_system` (without pre-stress),
  mu = ``--mu`` x p, factorised (:func:`pipeline.linalg.factorize`, SuperLU)
  when the contact count has changed by 1 % or after 50 iterations
  (``--refactor always``: every iteration); Armijo backtracking on H
  (c1 = 1e-4) from the quasi-Newton step, capped at 1/2 of the smallest radius;
* ``lbfgs``: the same L-BFGS without the preconditioner (H0 = gamma I, the usual
  s.y / y.y scaling).

H is C^1 for harmonic contacts, so the line search is well posed. Every
evaluation of H and its gradient is one call of the force kernel
(:func:`kernels.jamming.verlet_forces` over a Verlet list rebuilt when the
displacements exceed the skin), i.e. it costs one FIRE step's force evaluation.
Recorded per run: FIRE steps, or iterations, evaluations and factorisations;
process CPU time (one thread); the residual reached. A candidate stops when it
has used ``--budget`` times FIRE's CPU time (at least 10 s): a stopped run
is recorded as such. Each finished row goes to a JSON-lines cache beside the
output (the run resumes); ``results/benchmarks/packing_minimisers.json`` is
written at the end with the load before and after.

Usage::

    OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 nice -n 5 python benchmarks/packing_minimisers.py
        --n 1024 --from-pressures 1e-2 1e-5 --seeds 1 2 --minimisers fire plbfgs lbfgs   (one line)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import _harness
import numpy as np
import scipy.sparse as sp

OUT = Path(__file__).resolve().parents[1] / "results" / "benchmarks" / "packing_minimisers.json"
RUNG_RESIDUAL = 1e-3
PRESSURE_TOLERANCE = 1e-3


class Enthalpy:
    """H(y, eps) = U + p L^2 and its gradient over v = (y.ravel(), eps), with a Verlet list kept across calls."""

    def __init__(self, radius, box_ref, p, skin):
        self.radius, self.box, self.p, self.skin = radius, box_ref, p, skin
        self.n = radius.shape[0]
        self.force = np.empty((self.n, 2))
        self.evaluations = 0
        self.built = None

    def _build(self, y, scale):
        from kernels import jamming as jm

        y[:, :] = np.mod(y, self.box)
        self.pi, self.pj = jm.neighbour_pairs(y, self.radius, self.box, scale, self.skin)
        self.built = (y.copy(), scale)

    def __call__(self, v):
        """(H, gradient, residual max|F|/<f> over all disks, pressure, contacts) at v."""
        from kernels import jamming as jm

        n = self.n
        y = v[:2 * n].reshape(n, 2)  # a view: a rebuild wraps v's positions too
        scale = math.exp(v[-1])
        if self.built is None:
            self._build(y, scale)
        else:
            y0, s0 = self.built
            # the list stays valid while twice the largest displacement stays within the skin,
            # shrunk by the box's scaling since the build (kernels.jamming's rule)
            disp = scale * math.sqrt(float(np.max(np.sum((y - y0) ** 2, axis=1))))
            r = scale / s0
            margin = min(2 * self.radius.min() * (r - 1), 2 * self.radius.max() * (r - 1)) + self.skin * r
            if 2 * disp >= margin:
                self._build(y, scale)
        virial, fsum, nc, energy = jm.verlet_forces(y, self.radius, self.box, scale, self.pi, self.pj, self.force)
        self.evaluations += 1
        area = (self.box * scale) ** 2
        grad = np.empty(2 * n + 1)
        grad[:2 * n] = -scale * self.force.ravel()
        grad[-1] = -virial + 2.0 * self.p * area
        ratio = math.sqrt(float(np.max(np.sum(self.force ** 2, axis=1)))) / (fsum / nc) if nc else math.inf
        return energy + self.p * area, grad, ratio, virial / (2.0 * area), nc


def preconditioner(v, ham, mu):
    """P = e^(2 eps) K_c + mu e^(2 eps) I, bordered by the eps row (no pre-stress terms)."""
    from kernels import jamming as jm

    n = ham.n
    scale = math.exp(v[-1])
    box = ham.box * scale
    x = np.mod(v[:2 * n].reshape(n, 2) * scale, box)
    x[x >= box] = 0.0
    ci, cj, rij, dist = jm.contacts(x, ham.radius, box)
    nv = rij / dist[:, None]
    blocks = nv[:, :, None] * nv[:, None, :] * scale * scale
    rows, cols, vals = [], [], []
    for a, b, sign in ((ci, ci, 1.0), (cj, cj, 1.0), (ci, cj, -1.0), (cj, ci, -1.0)):
        for s in range(2):
            for t in range(2):
                rows.append(2 * a + s)
                cols.append(2 * b + t)
                vals.append(sign * blocks[:, s, t])
    mixed = np.zeros((n, 2))
    kd = dist[:, None] * nv
    np.add.at(mixed, ci, -kd)
    np.add.at(mixed, cj, kd)
    mixed = scale * mixed.ravel()
    ie = 2 * n
    rows += [np.arange(2 * n), np.full(2 * n, ie), np.arange(2 * n + 1)]
    cols += [np.full(2 * n, ie), np.arange(2 * n), np.arange(2 * n + 1)]
    vals += [mixed, mixed, np.r_[np.full(2 * n, mu * scale * scale), np.sum(dist * dist) + 4 * ham.p * box * box]]
    matrix = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                           shape=(2 * n + 1, 2 * n + 1))
    return matrix, ci.shape[0]


def lbfgs_rung(y, log_strain, radius, box_ref, skin, p, *, precon, mu_over_p=100.0, refactor="changes",
               memory=10, cpu_budget=60.0):
    """L-BFGS (preconditioned or not) on the enthalpy to the rung criterion; a dict of counts."""
    from pipeline.linalg import factorize

    ham = Enthalpy(radius, box_ref, p, skin)
    n = ham.n
    v = np.r_[y.ravel(), log_strain]
    h, g, ratio, pressure, nc = ham(v)
    s_hist, y_hist, rho_hist = [], [], []
    fac, n_contacts_built, since, factorisations = None, None, 0, 0
    cap = 0.5 * radius.min()
    c0 = time.process_time()
    status, it = "converged", 0
    while not (ratio < RUNG_RESIDUAL and abs(pressure / p - 1) < PRESSURE_TOLERANCE):
        if time.process_time() - c0 > cpu_budget:
            status = "cpu budget used up"
            break
        if precon and (fac is None or refactor == "always" or since >= 50
                       or abs(nc - n_contacts_built) > 0.01 * n_contacts_built):
            matrix, n_contacts_built = preconditioner(v, ham, mu_over_p * p)
            fac = factorize(matrix, "the L-BFGS preconditioner", backend="superlu")
            factorisations += 1
            since = 0
        q = g.copy()
        alphas = []
        for s_, y_, rho in zip(reversed(s_hist), reversed(y_hist), reversed(rho_hist)):
            alphas.append(rho * s_.dot(q))
            q -= alphas[-1] * y_
        if precon:
            r = fac.solve(q)
        elif y_hist:
            r = q * (s_hist[-1].dot(y_hist[-1]) / y_hist[-1].dot(y_hist[-1]))
        else:
            r = q * (1e-2 * radius.min() / np.abs(q).max())
        for (s_, y_, rho), a in zip(zip(s_hist, y_hist, rho_hist), reversed(alphas)):
            r += s_ * (a - rho * y_.dot(r))
        d = -r
        slope = g.dot(d)
        if slope >= 0:  # not a descent direction: forget the memory
            s_hist, y_hist, rho_hist = [], [], []
            d = -(fac.solve(g) if precon else g * (1e-2 * radius.min() / np.abs(g).max()))
            slope = g.dot(d)
        step = min(1.0, cap / (math.exp(v[-1]) * np.abs(d[:2 * n]).max()))
        for _ in range(40):
            trial = v + step * d
            h_new, g_new, ratio_new, p_new, nc_new = ham(trial)
            if h_new <= h + 1e-4 * step * slope:
                break
            step *= 0.5
        else:
            status = "line search failed"
            break
        s_, y_ = trial - v, g_new - g
        sy = s_.dot(y_)
        if sy > 1e-12 * math.sqrt(s_.dot(s_) * y_.dot(y_)):
            s_hist.append(s_)
            y_hist.append(y_)
            rho_hist.append(1.0 / sy)
            if len(s_hist) > memory:
                del s_hist[0], y_hist[0], rho_hist[0]
        v, h, g, ratio, pressure, nc = trial, h_new, g_new, ratio_new, p_new, nc_new
        since += 1
        it += 1
    return {"iterations": it, "evaluations": ham.evaluations, "factorisations": factorisations,
            "status": status, "residual": ratio, "pressure_error": pressure / p - 1,
            "cpu_s": time.process_time() - c0}


def ladder_state(n, p0, seed):
    """FIRE down the ladder to p0 (one kernel call per stage): reference positions, log-strain, state."""
    from kernels import jamming as jm
    from pipeline.jamming import FIRE_DT, initial_state, pressure_ladder

    state, _ = initial_state(n, seed=seed)
    steps = 0
    for p in pressure_ladder(p0):
        state.fire_control[1] = 0.0
        eps, k, status, ratio, pressure, _ = jm.fire_minimize(
            state.reference, state.radius, state.box_reference, state.log_strain, p, True, state.box_mass,
            RUNG_RESIDUAL, PRESSURE_TOLERANCE, FIRE_DT, 10 ** 8, state.skin, state.velocity, state.fire_control)
        state.log_strain = eps
        steps += k
    return state, steps


def fire_rung(state, p1):
    """FIRE from ``state`` (a copy) to the rung at p1; a dict of counts."""
    from kernels import jamming as jm
    from pipeline.jamming import FIRE_DT

    y, ctrl, vel = state.reference.copy(), np.zeros(6), np.zeros_like(state.reference)
    c0 = time.process_time()
    eps, k, status, ratio, pressure, _ = jm.fire_minimize(
        y, state.radius, state.box_reference, state.log_strain, p1, True, state.box_mass, RUNG_RESIDUAL,
        PRESSURE_TOLERANCE, FIRE_DT, 10 ** 8, state.skin, vel, ctrl)
    return {"fire_steps": int(k), "status": "converged" if status == jm.STATUS_CONVERGED else f"status {status}",
            "residual": float(ratio), "pressure_error": float(pressure / p1 - 1), "cpu_s": time.process_time() - c0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1024])
    ap.add_argument("--from-pressures", type=float, nargs="+", default=[1e-2, 1e-5])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--minimisers", nargs="+", default=["fire", "plbfgs", "lbfgs"])
    ap.add_argument("--mu", type=float, nargs="+", default=[100.0], help="plbfgs: mu / p")
    ap.add_argument("--refactor", choices=("changes", "always"), default="changes")
    ap.add_argument("--budget", type=float, default=20.0, help="a candidate stops at this many times FIRE's CPU")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    _harness.pin_threads(1)
    cache = args.out.with_suffix(".jsonl")
    rows = [json.loads(line) for line in cache.read_text().splitlines()] if cache.exists() else []
    done = {(r["n"], r["from_pressure"], r["seed"], r["minimiser"], r.get("mu_over_p"), r.get("refactor"))
            for r in rows}
    load_start = _harness.load_average()
    runs = [("fire", None, None)] + [(m, mu if m == "plbfgs" else None, args.refactor if m == "plbfgs" else None)
                                     for m in args.minimisers if m != "fire" for mu in args.mu]
    runs = list(dict.fromkeys(runs))
    for n in args.n:
        for p0 in args.from_pressures:
            for seed in args.seeds:
                if all((n, p0, seed, m, mu, rf) in done for m, mu, rf in runs):
                    continue
                state, ladder_steps = ladder_state(n, p0, seed)
                p1 = p0 / 10 ** 0.5
                fire_cpu = None
                for m, mu, rf in runs:
                    row = {"n": n, "from_pressure": p0, "to_pressure": p1, "seed": seed, "minimiser": m,
                           "mu_over_p": mu, "refactor": rf, "ladder_fire_steps": ladder_steps,
                           "load": os.getloadavg()[0]}
                    if m == "fire":
                        row.update(fire_rung(state, p1))
                        fire_cpu = row["cpu_s"]
                    else:
                        budget = max(10.0, args.budget * (fire_cpu or 1.0))
                        row.update(lbfgs_rung(state.reference.copy(), state.log_strain, state.radius,
                                              state.box_reference, state.skin, p1, precon=m == "plbfgs",
                                              mu_over_p=mu or 0.0, refactor=rf or "changes", cpu_budget=budget))
                    row["load_end"] = os.getloadavg()[0]
                    print(json.dumps(row), flush=True)
                    if (n, p0, seed, m, mu, rf) not in done:
                        rows.append(row)
                        with cache.open("a") as f:
                            f.write(json.dumps(row) + "\n")
    record = {**_harness.run_info(), "loadavg_start": load_start, "loadavg_end": _harness.load_average(),
              "rows": rows}
    _harness.write_json(record, args.out)


if __name__ == "__main__":
    main()
