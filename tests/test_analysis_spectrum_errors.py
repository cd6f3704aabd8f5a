"""Error bars and normalisation of the spectrum analyses, against values derived by hand."""

import warnings

import numpy as np
import xarray as xr

from pipeline.analysis.spectrum import dos_collapse, nonaffinity_collapse
from pipeline.errors import JamrheoWarning
from tests.synthetic import make_modes, sample_rates


def _nonaff_modes(rng):
    pressures = np.array([1e-4, 1e-3, 1e-2])

    def modes_of(a, k, b, dz, m):
        p = pressures[a]
        s = 10 ** rng.uniform(-5.5, 0, m)
        y = (0.5 + s / p) * np.exp(0.3 * rng.standard_normal(m))
        return {"eigenrate": s, "nonaffinity": 1 / np.sqrt(y * p)}

    modes = make_modes(rng, dz_means=2 * np.sqrt(pressures), n_packings=4, n_modes=300, modes_of=modes_of)
    return modes.assign_coords(pressure=pressures)


def test_binned_error_is_the_standard_error_of_the_mean():
    """Every packing twice: each bin's error shrinks by exactly sqrt((n - 1) / (2n - 1)).

    By hand: a bin of n values with sample variance ``v = S / (n - 1)`` (S the
    sum of squared deviations) has SEM ``sqrt(v / n)``. Duplicating every value
    keeps the mean, doubles S and n: ``v' = 2 S / (2n - 1)``, SEM'
    ``= sqrt(v' / 2n) = sqrt(S / (n (2n - 1)))``, so SEM' / SEM
    ``= sqrt((n - 1) / (2n - 1))``. (A standard deviation instead of the SEM
    would give ``sqrt(2 (n - 1) / (2n - 1))``, about 1.)
    """
    modes = _nonaff_modes(np.random.default_rng(11))
    twice = xr.concat([modes, modes.assign_coords(packing=modes.packing + modes.packing.size)], dim="packing")
    one = nonaffinity_collapse(modes, n_bootstrap=0).binned
    two = nonaffinity_collapse(twice, n_bootstrap=0).binned
    n = one["count"].values
    ok = np.isfinite(one["log10_y_error"].values) & (n >= 2)
    assert ok.sum() >= 4
    np.testing.assert_array_equal(two["count"].values, 2 * n)
    np.testing.assert_allclose(two["log10_y"].values[ok], one["log10_y"].values[ok], rtol=1e-12)
    ratio = two["log10_y_error"].values[ok] / one["log10_y_error"].values[ok]
    np.testing.assert_allclose(ratio, np.sqrt((n[ok] - 1) / (2 * n[ok] - 1)), rtol=1e-9)


def test_dos_with_a_bin_range_is_normalised_over_all_modes():
    """With ``s_range`` cutting the fast band, sum D ds per pressure is the fraction of modes inside the range.

    D(s) is a density per mode (``pipeline.datasets.density_of_states``): the
    fraction outside the bins differs between pressures (the slow modes grow
    in number as s* falls), so normalising over the in-range modes only would
    shift each pressure's log D(s) by a different amount and bias the fit.
    """
    rng = np.random.default_rng(9)
    dz = np.array([0.03, 0.06, 0.12, 0.24])
    modes = make_modes(rng, dz_means=dz, n_packings=6, n_modes=800,
                       modes_of=lambda a, k, b, d, m: {"eigenrate": sample_rates(rng, m, d**1.9, 0.47)})
    s_range = (1e-7, 0.4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", JamrheoWarning)
        res = dos_collapse(modes, n_bootstrap=0, s_range=s_range, s_max=0.3, plateau_x_min=10.0)
    d = res.dos
    total = (d["dos"] * (d["s_upper"] - d["s_lower"])).sum("s").values
    s = modes["eigenrate"].isel(beta=0).values
    inside = np.sum((s >= s_range[0]) & (s <= s_range[1]), axis=(1, 2)) / np.sum(np.isfinite(s), axis=(1, 2))
    assert np.ptp(inside) > 0.05  # the fraction inside really differs between pressures
    np.testing.assert_allclose(total, inside, rtol=1e-12)
