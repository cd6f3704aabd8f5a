"""The spectrum analyses (pipeline.analysis.spectrum): D(s), non-affinity, mode viscosities."""

import math

import numpy as np
import pytest

from pipeline.analysis.spectrum import dos_bin_range, dos_collapse, mode_viscosity_statistics, nonaffinity_collapse
from pipeline.errors import AnalysisError, CollapseError
from tests.synthetic import make_modes, sample_rates

DZ_DOS = np.array([0.03, 0.06, 0.12, 0.24])
DP, LP = 0.47, 1.9


def test_dos_collapse_recovers_delta_prime_lambda_prime():
    rng = np.random.default_rng(9)
    modes = make_modes(rng, dz_means=DZ_DOS, n_packings=10, n_modes=1000,
                       modes_of=lambda a, k, b, dz, m: {"eigenrate": sample_rates(rng, m, dz**LP, DP)})
    res = dos_collapse(modes, n_bootstrap=5, seed=1, s_max=0.3, plateau_x_min=10.0)
    assert abs(res.Delta_prime.value - DP) < 0.04
    assert abs(res.lambda_prime.value - LP) < 0.25
    assert 0 < res.Delta_prime.error < 0.05 and 0 < res.lambda_prime.error < 0.2
    assert abs(res.lambda_prime.value - LP) < 3 * res.lambda_prime.error + 0.02
    assert res.quality < 5 and res.n_plateau_points >= 3
    assert set(res.dos.data_vars) >= {"dos", "mode_count"}


def test_dos_collapse_raises_without_collapse_and_with_one_pressure():
    rng = np.random.default_rng(10)
    wrong = [0.1, 0.9, 0.2, 0.8]
    s_stars = [1e-3, 1e-2, 1e-4, 3e-2]
    modes = make_modes(rng, dz_means=DZ_DOS, modes_of=lambda a, k, b, dz, m: {
        "eigenrate": sample_rates(rng, m, s_stars[a], wrong[a])})
    with pytest.raises(CollapseError, match="does not collapse"):
        dos_collapse(modes, n_bootstrap=0, s_max=0.3)
    with pytest.raises(AnalysisError, match="two pressures"):
        dos_collapse(modes.isel(pressure=[1]), n_bootstrap=0)


# ----------------------------------------------------------------------------- non-affinity

def _nonaff_modes(rng, c, tilt=0.0):
    pressures = np.array([1e-4, 1e-3, 1e-2])

    def modes_of(a, k, b, dz, m):
        p = pressures[a]
        s = 10 ** rng.uniform(-5.5, 0, m)
        y = (c + s / p) * np.exp(0.3 * rng.standard_normal(m)) * (p / 1e-3) ** tilt
        return {"eigenrate": s, "nonaffinity": 1 / np.sqrt(y * p)}

    modes = make_modes(rng, dz_means=2 * np.sqrt(pressures), n_packings=4, n_modes=300, modes_of=modes_of)
    return modes.assign_coords(pressure=pressures)


def test_nonaffinity_collapse_recovers_constant_and_slope():
    res = nonaffinity_collapse(_nonaff_modes(np.random.default_rng(11), c=0.5), n_bootstrap=8, seed=2)
    assert abs(res.constant.value / 0.5 - 1) < 0.15
    assert abs(res.slope.value - 1) < 0.05 and abs(res.amplitude.value - 1) < 0.2
    assert 0 < res.slope.error < 0.05
    assert res.collapse_quality < 3 and res.constant_resolved
    # without the constant (no pre-stress) c is reported as unresolved
    zero = nonaffinity_collapse(_nonaff_modes(np.random.default_rng(11), c=0.0), n_bootstrap=3)
    assert not zero.constant_resolved and math.isnan(zero.constant.error)
    assert abs(zero.slope.value - 1) < 0.05


def test_nonaffinity_collapse_raises_on_pressure_offsets():
    with pytest.raises(CollapseError):
        nonaffinity_collapse(_nonaff_modes(np.random.default_rng(12), c=0.5, tilt=0.5), n_bootstrap=0)


# ----------------------------------------------------------------------------- mode viscosities

@pytest.mark.parametrize("exponent", [0.0, 0.3])
def test_mode_viscosity_statistics_detects_correlation(exponent):
    rng = np.random.default_rng(13)

    def modes_of(a, k, b, dz, m):
        s = 10 ** rng.uniform(-4, 0, m)
        return {"eigenrate": s, "mode_viscosity": s**exponent * np.exp(rng.standard_normal(m))}

    st = mode_viscosity_statistics(make_modes(rng, dz_means=DZ_DOS[:2], n_packings=4, n_modes=200,
                                                 modes_of=modes_of), n_bootstrap=20, n_permutations=100, seed=0)
    rho, err, p = st.spearman.values, st.spearman_error.values, st.permutation_p.values
    assert np.all(err > 0)
    if exponent == 0:
        assert np.all(np.abs(rho) < 4 * err) and np.all(p > 0.001)
        assert np.allclose(st.log10_spread, 1 / math.log(10), rtol=0.1)   # sigma of ln eta = 1
    else:
        assert np.all(rho > 0.3) and np.all(p < 0.02)
    dens = st.histogram.isel(pressure=0)
    assert float((dens * (dens.log10_eta[1] - dens.log10_eta[0])).sum()) == pytest.approx(1.0)


def test_dos_bin_range():
    s = np.array([[np.nan, 1e-4], [2.0, np.nan]])
    lo, hi, n = dos_bin_range(s, 12, None)
    assert (lo, hi, n) == (pytest.approx(1e-4 / 1.001), pytest.approx(2.0 * 1.001), 12)
    assert dos_bin_range(s, 5, (1e-8, 10)) == (1e-8, 10.0, 5)
    with pytest.raises(AnalysisError, match="no positive finite eigenrates"):
        dos_bin_range(np.full(3, np.nan), 5, None)
