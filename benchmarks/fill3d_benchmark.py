"""Issue 21 / 26: the sparse factor fill of sphere packings, which calibrates the 3D memory estimates.

For each N of ``--sizes`` (default 200 500 1000 2000), ``make_packing(N, 1e-3, seed=1, dim=3)`` and,
as the reference of the 2D constant, the disk packing of the same N and seed:

* the fill nnz(L + U) of one SuperLU factorisation of the full K + B at beta = 1 (the unit of
  ``benchmarks/scale_benchmark.py``: ``splu(K_full + B_full, permc_spec="MMD_AT_PLUS_A",
  diag_pivot_thresh=0)``), against ``n = (d + d(d-1)/2) N + 1`` (:func:`pipeline.memory_model.unknowns`):
  ``nnz / (n log2 n)`` (the 2D ``FILL``) and ``nnz / n^(4/3)`` (the 3D ``FILL_3D``);
* (spheres) the fill of what the solvers factorise, the interior K + B of the linear system (rattlers
  removed, one particle grounded): ``pipeline.linalg`` SuperLU (postordered minimum degree) nnz(L + U),
  and PARDISO's nnz(L) (METIS nested dissection, its ``iparm[17]``) where PARDISO is installed;
* (spheres) the peak resident-memory growth of ``make_packing`` and of the ``direct`` G* at 3
  frequencies (``/proc/self/clear_refs`` resets the high-water mark, then ``VmHWM`` less ``VmRSS``
  before; every kernel and solver is run once on 64 spheres first), and the peak of the numpy
  assembly of ``linear_system`` (tracemalloc), beside the estimates of :mod:`pipeline.resources`
  for d = 3.

For each N of ``--fill-sizes`` (default 4000) only the two fills of the spheres. Writes
``results/benchmarks/fill3d.json`` after every size::

    OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python benchmarks/fill3d_benchmark.py
"""

from __future__ import annotations

import argparse
import math
import time
import tracemalloc
from pathlib import Path

import _harness
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "benchmarks" / "fill3d.json"


def _status(field: str) -> int | None:
    """``VmRSS`` or ``VmHWM`` of this process in bytes (None off Linux)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def peak_growth(call):
    """``(result, bytes)``: ``call()`` and the growth of the resident high-water mark over the RSS before it."""
    try:
        Path("/proc/self/clear_refs").write_text("5")  # reset VmHWM to the current RSS
        before = _status("VmRSS")
    except OSError:
        before = None
    out = call()
    after = _status("VmHWM")
    return out, (after - before if before is not None and after is not None else None)


def unit_fill(packing) -> int:
    """nnz(L + U) of the scale benchmark's unit: SuperLU of the full K + B at beta = 1."""
    import scipy.sparse.linalg as spla

    from pipeline.matrices import damping_matrix, stiffness_matrix
    from pipeline.packing import contact_geometry

    geometry = contact_geometry(packing)
    full = (stiffness_matrix(geometry) + damping_matrix(geometry, beta=1.0)).tocsc()
    lu = spla.splu(full, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0)
    return int(lu.L.nnz + lu.U.nnz)


def main(argv=None) -> int:
    _harness.pin_threads()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[200, 500, 1000, 2000])
    parser.add_argument("--fill-sizes", type=int, nargs="*", default=[4000])
    parser.add_argument("--pressure", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)

    from pipeline import linalg
    from pipeline.jamming import make_packing
    from pipeline.matrices import linear_system
    from pipeline.memory_model import matrix_bytes, sparse_factor_bytes, unknowns
    from pipeline.resources import packing_memory, response_memory
    from pipeline.response import complex_shear_modulus

    record = {"meta": {**_harness.run_info(("numpy", "scipy", "numba", "pypardiso")),
                       "pressure": args.pressure, "seed": args.seed, "beta": 1.0,
                       "unit": "splu(K_full + B_full, permc_spec='MMD_AT_PLUS_A', diag_pivot_thresh=0)"},
               "rows": []}
    omega = np.array([1e-2, 1.0, 1e2])
    # compile the kernels and import the solvers before anything is measured
    complex_shear_modulus(linear_system(make_packing(64, 1e-2, seed=0, dim=3), beta=1.0), omega, method="direct")
    make_packing(64, 1e-2, seed=0)
    for n_particles in args.sizes:
        row = {"N": n_particles}
        t0 = time.perf_counter()
        spheres, row["packing_peak_bytes"] = peak_growth(
            lambda n=n_particles: make_packing(n, args.pressure, seed=args.seed, dim=3))
        row["packing_s"] = time.perf_counter() - t0
        row["packing_estimate_bytes"] = packing_memory(n_particles, dim=3)
        disks = make_packing(n_particles, args.pressure, seed=args.seed)
        for d, packing in ((2, disks), (3, spheres)):
            n = unknowns(n_particles, dim=d)
            fill = unit_fill(packing)
            row[f"d{d}"] = {"n": n, "unit_fill": fill, "per_n_log2_n": fill / (n * math.log2(n)),
                            "per_n_4_3": fill / n ** (4.0 / 3.0), "per_n_5_3": fill / n ** (5.0 / 3.0),
                            "n_rattlers": int(np.count_nonzero(packing.rattler))}
        tracemalloc.start()
        system = linear_system(spheres, beta=1.0)
        row["linear_system_tracemalloc_peak_bytes"] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        row["matrix_estimate_bytes"] = matrix_bytes(n_particles, dim=3)
        interior = (system.stiffness + system.damping).tocsc()
        lu = linalg.factorize(interior, "interior K + B", backend="superlu")
        row["d3"]["n_interior"] = int(interior.shape[0])
        row["d3"]["interior_nnz"] = int(interior.nnz)
        row["d3"]["interior_superlu_fill"] = int(lu._factor.L.nnz + lu._factor.U.nnz)
        if "pardiso" in linalg.available_backends():
            lp = linalg.factorize(interior, "interior K + B", backend="pardiso")
            row["d3"]["interior_pardiso_nnz_L"] = int(lp.analysis.iparm[17])
        row["d3"]["factor_estimate_entries"] = sparse_factor_bytes(unknowns(n_particles, dim=3), False, dim=3) / 8
        _, row["direct_peak_bytes"] = peak_growth(
            lambda s=system: complex_shear_modulus(s, omega, method="direct"))
        row["direct_estimate_bytes"] = response_memory(n_particles, omega.size, "direct", dim=3)
        row["direct_factor_value_bytes"] = 16 * row["d3"]["interior_superlu_fill"]  # the complex LU's values
        record["rows"].append(row)
        record["meta"]["loadavg_end"] = _harness.load_average()
        _harness.write_json(record, args.out)
        print(row, flush=True)
    for n_particles in args.fill_sizes:  # last: their factors would raise the RSS the peaks start from
        spheres = make_packing(n_particles, args.pressure, seed=args.seed, dim=3)
        n = unknowns(n_particles, dim=3)
        fill = unit_fill(spheres)
        system = linear_system(spheres, beta=1.0)
        row = {"N": n_particles, "fill_only": True,
               "d3": {"n": n, "unit_fill": fill, "per_n_4_3": fill / n ** (4.0 / 3.0),
                      "per_n_5_3": fill / n ** (5.0 / 3.0), "n_interior": int(system.n_interior)}}
        if "pardiso" in linalg.available_backends():
            analysis = linalg.analyze((system.stiffness + system.damping).tocsc(), "interior K + B",
                                      backend="pardiso")
            row["d3"]["interior_pardiso_nnz_L"] = int(analysis.iparm[17])
        row["d3"]["factor_estimate_entries"] = sparse_factor_bytes(n, False, dim=3) / 8
        record.setdefault("fill_rows", []).append(row)
        _harness.write_json(record, args.out)
        print(row, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
