"""eta_n ~ s_n^kappa (issue 23 item 2): pipeline.analysis.mode_viscosity on synthetic modes."""

import numpy as np
import xarray as xr

from pipeline.analysis.mode_viscosity import median_viscosity_loss_slope, pooled_slope, viscosity_rate_exponent
from tests.synthetic import make_modes, sample_rates

DZ = np.array([0.05, 0.1, 0.2])


def _data(kappa, seed=5, amplitude_by_pressure=(1.0, 1.0, 1.0)):
    rng = np.random.default_rng(seed)

    def modes_of(a, k, b, dz, m):
        s = sample_rates(rng, m, dz ** 2, 0.5, s_min=1e-7)
        eta = amplitude_by_pressure[a] * s ** kappa * np.exp(0.4 * rng.standard_normal(m))
        return {"eigenrate": s, "mode_viscosity": eta}

    modes = make_modes(rng, dz_means=DZ, n_packings=6, modes_of=modes_of, n_modes=2000)
    shape = modes["delta_z"].shape + (1,)
    dz = modes["delta_z"].values[..., None]
    # s* = G0 / eta0 = Delta z^2 (the crossover of the synthetic D(s)); volume 1
    gstar = xr.Dataset({"G0": (("pressure", "packing", "beta"), np.ones(shape)),
                        "eta0": (("pressure", "packing", "beta"), 1.0 / dz ** 2)},
                       coords={"pressure": modes["pressure"], "packing": modes["packing"], "beta": [1.0]})
    return modes.assign_coords(volume=(("pressure", "packing"), np.ones(shape[:2]))), gstar


def test_kappa_recovered_per_pressure_and_pooled():
    modes, gstar = _data(0.2)
    r = viscosity_rate_exponent(modes, gstar, n_bootstrap=10, seed=1)
    assert abs(r.kappa.value - 0.2) < 0.05 and 0 < r.kappa.error < 0.05
    assert abs(r.kappa.value - 0.2) < 4 * r.kappa.error + 0.01
    per = r.per_pressure["kappa"].values
    assert np.all(np.abs(per[np.isfinite(per)] - 0.2) < 0.1)


def test_independent_eta_gives_kappa_zero_even_when_the_typical_eta_depends_on_pressure():
    # the typical eta_n grows 10x per pressure: a pooled fit without per-pressure intercepts would read a slope
    modes, gstar = _data(0.0, amplitude_by_pressure=(1.0, 10.0, 100.0))
    r = viscosity_rate_exponent(modes, gstar, n_bootstrap=10, seed=2)
    assert abs(r.kappa.value) < 4 * r.kappa.error + 0.02


def test_pooled_slope_ignores_offsets_between_groups():
    x = np.linspace(0, 1, 5)
    assert abs(pooled_slope([(x, 0.5 * x), (x + 3, 0.5 * x + 10)]) - 0.5) < 1e-12


def test_median_replacement_removes_the_kappa_shift_of_the_loss_slope():
    # with eta_n ~ s^kappa the G'' slope is steeper than with eta_n -> its median (by up to kappa: ~0.09 of
    # 0.3 here, where the window 1e-3 .. 1e-1 is not deep in a clean power law)
    modes, gstar = _data(0.3, seed=7)
    gstar["eta0"] = gstar["eta0"] * 0 + 1e4    # tau* = 1e4: a critical window 1e-3 .. 1e-1
    r = median_viscosity_loss_slope(modes, gstar, n_bootstrap=5, seed=1)
    assert r.difference.value > max(0.05, 5 * r.difference.error)
    same, _ = _data(0.0, seed=7)
    r0 = median_viscosity_loss_slope(same, gstar, n_bootstrap=5, seed=1)
    assert abs(r0.difference.value) < 3 * r0.difference.error + 0.02
