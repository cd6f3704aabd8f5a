"""Synthetic ``gstar.nc`` / ``modes.nc`` datasets with known exponents, for the analysis tests.

The synthetic datasets have the exact schema of ``gstar.nc`` / ``modes.nc``
(pipeline.datasets), NaN padding and a failed packing included, and are built
from known exponents with noise. Imported by the ``tests/test_analysis_*.py``
files as ``tests.synthetic``.
"""

import types

import numpy as np
import xarray as xr

MU, LAM = 1.05, 1.95
DZ = np.array([0.02, 0.04, 0.08, 0.16, 0.32])


def _per_packing_coords(dz):
    n_p, n_k = dz.shape
    return {
        "pressure": ("pressure", (dz.mean(axis=1) / 2) ** 2),
        "packing": ("packing", np.arange(n_k)),
        "delta_z": (("pressure", "packing"), dz),
        "phi": (("pressure", "packing"), 0.842 + 0 * dz),
        "n_particles": (("pressure", "packing"), np.full(dz.shape, 100.0)),
    }


def make_gstar(rng, *, dz_means=DZ, n_packings=6, betas=(1.0,), mu=MU, lam=LAM, master=None,
               noise=0.05, omega=np.logspace(-6, 1, 36), k_eff=None):
    """gstar.nc-like dataset: G* = A Dz^mu F(omega / Dz^lambda), F(x) = (1 + i x)^(mu/lambda).

    ``master(a) -> F`` may give a different master curve per pressure index a.
    The last packing of the first pressure is a failed task (all NaN).
    ``k_eff(dz) -> k_eff / k`` makes a dataset of a contact law other than the
    harmonic one (contact_exponent 2.5) whose scaling holds in the units k_eff,
    tau_eff = tau0 k / k_eff (pipeline.analysis.units): G*(omega) / k_eff =
    A Dz^mu F(omega tau_eff / Dz^lambda), eta0 unchanged, and the per-packing
    ``contact_stiffness`` coordinate.
    """
    n_p, n_k, n_b, n_w = len(dz_means), n_packings, len(betas), omega.size
    dz = dz_means[:, None] * (1 + 0.03 * rng.standard_normal((n_p, n_k)))
    gs = np.full((n_p, n_k, n_b, n_w), np.nan, complex)
    scal = {k: np.full((n_p, n_k, n_b), np.nan) for k in ("G0", "eta0", "G_inf", "eta_inf")}
    delta = mu / lam
    for a in range(n_p):
        F = (lambda x: (1 + 1j * x) ** delta) if master is None else master(a)
        for k in range(n_k):
            amp = 1 + noise * rng.standard_normal()
            ke = 1.0 if k_eff is None else k_eff(dz[a, k])
            x = omega / ke / dz[a, k] ** lam
            g = ke * amp * dz[a, k] ** mu * F(x) * (1 + noise * rng.standard_normal(n_w))
            gs[a, k, :] = g
            scal["G0"][a, k] = ke * amp * dz[a, k] ** mu
            scal["eta0"][a, k] = amp * dz[a, k] ** (mu - lam) * delta
            scal["G_inf"][a, k], scal["eta_inf"][a, k] = 1.0, 1.0
    gs[0, -1] = np.nan
    for v in scal.values():
        v[0, -1] = np.nan
    dims4 = ("pressure", "packing", "beta", "omega")
    dims3 = dims4[:3]
    coords = _per_packing_coords(dz)
    coords.update(beta=("beta", np.array(betas, float)), omega=("omega", omega))
    data = {"storage_modulus": (dims4, gs.real), "loss_modulus": (dims4, gs.imag),
            "residual": (dims4, np.zeros(gs.shape))}
    data.update({k: (dims3, v) for k, v in scal.items()})
    if k_eff is None:
        return xr.Dataset(data, coords=coords)
    coords["contact_stiffness"] = (("pressure", "packing"), np.vectorize(k_eff)(dz))
    return xr.Dataset(data, coords=coords, attrs={"contact_exponent": 2.5})


def sample_rates(rng, n, s_star, dprime, *, band=0.3, s_min=1e-7):
    """Eigenrates of one packing with D(s) = A s^-Delta' x^2/(1+x^2), x = s/s*, on [s_min, 1].

    The amplitude A is independent of s* (exact scaling form of eq. dos), so
    the number of slow modes depends on s*; the remaining modes (a fraction
    ``band`` as s* -> 0) form a fast band on [0.5, 2].
    """
    grid = np.logspace(np.log10(s_min), 0, 4000)
    x = grid / s_star
    pdf = grid ** -dprime * x**2 / (1 + x**2)
    cdf = np.concatenate([[0], np.cumsum(0.5 * (pdf[1:] + pdf[:-1]) * np.diff(grid))])
    full = (1 - s_min ** (1 - dprime)) / (1 - dprime)       # the integral for s* -> 0
    n_slow = int(round(n * (1 - band) * cdf[-1] / full))
    slow = np.interp(rng.random(n_slow), cdf / cdf[-1], grid)
    fast = rng.uniform(0.5, 2.0, n - n_slow)
    return np.sort(np.concatenate([slow, fast]))


def make_modes(rng, *, dz_means, n_packings=8, betas=(1.0,), modes_of=None, n_modes=500, k_eff=None):
    """modes.nc-like dataset; ``modes_of(a, k, b, dz) -> dict`` gives eigenrate etc. of one packing.

    Packings have different mode counts (NaN padding); the last packing of the
    first pressure failed.
    ``k_eff(dz) -> k_eff / k`` makes a dataset of a contact law other than the
    harmonic one (contact_exponent 2.5), as ``make_gstar(k_eff=...)`` does:
    ``modes_of`` then gives the rates in the units tau_eff = tau0 k / k_eff
    (pipeline.analysis.units), stored as s tau0 = s tau_eff (k_eff / k), with the
    per-packing ``contact_stiffness`` coordinate (NaN for the failed packing).
    """
    n_p, n_k, n_b = len(dz_means), n_packings, len(betas)
    dz = dz_means[:, None] * (1 + 0.02 * rng.standard_normal((n_p, n_k)))
    m_max = n_modes + 20
    names = ("eigenrate", "mode_viscosity", "shear_coupling", "nonaffinity")
    arr = {nm: np.full((n_p, n_k, n_b, m_max), np.nan) for nm in names}
    for a, k, b in np.ndindex(n_p, n_k, n_b):
        if a == 0 and k == n_k - 1:
            continue
        m = n_modes + int(rng.integers(0, 20))
        vals = modes_of(a, k, b, dz[a, k], m)
        if k_eff is not None:
            vals = {**vals, "eigenrate": np.asarray(vals["eigenrate"]) * k_eff(dz[a, k])}
        order = np.argsort(vals["eigenrate"])
        for nm in names:
            arr[nm][a, k, b, :m] = np.asarray(vals.get(nm, np.ones(m)))[order]
    coords = _per_packing_coords(dz)
    coords.update(beta=("beta", np.array(betas, float)), mode=("mode", np.arange(m_max)))
    dims = ("pressure", "packing", "beta", "mode")
    if k_eff is None:
        return xr.Dataset({nm: (dims, v) for nm, v in arr.items()}, coords=coords)
    stiffness = np.vectorize(k_eff)(dz)
    stiffness[0, -1] = np.nan   # the failed packing: no task file, no k_eff
    coords["contact_stiffness"] = (("pressure", "packing"), stiffness)
    return xr.Dataset({nm: (dims, v) for nm, v in arr.items()}, coords=coords, attrs={"contact_exponent": 2.5})


def count_files(modes, edges):
    """The dos task files (task, dataset of bin counts) of the modes' packings, and their grid.

    What :func:`pipeline.datasets.dos_from_counts` merges: one file per packing with a finite rate (the
    failed task has none), its counts of the eigenrates in ``edges``.
    """
    s = modes["eigenrate"].transpose("pressure", "packing", "beta", "mode").values
    files = []
    for a, k in np.ndindex(*s.shape[:2]):
        rates = s[a, k, 0][np.isfinite(s[a, k, 0])]
        if rates.size == 0:   # the failed task: no file
            continue
        task = types.SimpleNamespace(labels={"pressure": float(modes["pressure"][a]), "packing": k, "beta": 1.0},
                                     describe=lambda: "synthetic")
        files.append((task, xr.Dataset({"count": ("s", np.histogram(rates, bins=edges)[0].astype(float)),
                                        "s_lower": ("s", edges[:-1]), "s_upper": ("s", edges[1:])},
                                       attrs={"n_modes": float(rates.size)})))
    grid = {"pressure": list(modes["pressure"].values), "packing": list(modes["packing"].values), "beta": [1.0]}
    return files, grid
