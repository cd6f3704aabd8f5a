"""Collapse quality of Fig. 6 independent of the sample size, and the effect size of Spearman(eta_n, s_n)."""

import numpy as np
import pytest
from scipy.stats import spearmanr

from pipeline.analysis.spectrum import _bootstrap_spearman, mode_viscosity_statistics, nonaffinity_collapse
from tests.synthetic import make_modes

PRESSURES = np.array([1e-4, 1e-3, 1e-2])


def _modes(seed, n_packings, offset_dex=0.0):
    """Modes obeying eq. nonaff, 1/(Gamma^2 p) = 0.5 + s/p, with 0.3 (natural log) scatter per mode.

    ``offset_dex`` shifts the curve of pressure index a by ``offset_dex * (a - 1)``
    decades: a small systematic misfit between pressures, far below the scatter.
    """
    rng = np.random.default_rng(seed)

    def modes_of(a, k, b, dz, m):
        p = PRESSURES[a]
        s = 10 ** rng.uniform(-5.5, -1, m)
        y = (0.5 + s / p) * np.exp(0.3 * rng.standard_normal(m)) * 10 ** (offset_dex * (a - 1))
        return {"eigenrate": s, "nonaffinity": 1 / np.sqrt(y * p)}

    modes = make_modes(rng, dz_means=2 * np.sqrt(PRESSURES), n_packings=n_packings + 1, n_modes=400,
                       modes_of=modes_of)
    # the last packing of the first pressure failed (NaN): drop it so every pressure has n_packings
    return modes.assign_coords(pressure=PRESSURES).isel(packing=slice(0, n_packings))


@pytest.mark.parametrize("offset", [0.0, 0.04])
def test_gamma_quality_does_not_grow_with_the_number_of_packings(offset):
    one = nonaffinity_collapse(_modes(5, 1, offset), n_bootstrap=0)
    many = nonaffinity_collapse(_modes(5, 50, offset), n_bootstrap=0)
    assert one.packing_qualities.size == 1 and many.packing_qualities.size == 50
    # S of one packing per pressure fluctuates from packing to packing (a factor ~2); its median does not drift
    lo, hi = np.percentile(many.packing_qualities, [5, 95])
    assert lo / 1.5 < one.collapse_quality < 1.5 * hi
    assert 0.5 < many.collapse_quality / one.collapse_quality < 2
    if offset:
        assert 2 < many.collapse_quality < 6                               # still a collapse (S < 10)
        assert many.dex_spread == pytest.approx(offset, abs=0.01)          # the misfit, in decades
        # the Houdayer-Hartmann S of the ensemble means rejects the same collapse for its sample size
        assert many.pooled_quality > 10 * one.pooled_quality > 10
    else:
        assert 0.5 < many.collapse_quality < 1.5 and many.dex_spread < 0.03
    for r in (one, many):
        assert abs(r.slope.value - 1) < 0.05 and abs(r.constant.value / 0.5 - 1) < 0.3


def test_plateau_modes_count_the_modes_slower_than_the_pressure():
    modes = _modes(6, 3)
    res = nonaffinity_collapse(modes, n_bootstrap=0)
    s = modes["eigenrate"].values[:, :, 0]
    expect = (np.isfinite(s) & (s < PRESSURES[:, None, None])).sum(axis=2)
    assert np.array_equal(res.plateau_modes.values, expect)
    assert res.crossover == pytest.approx((res.constant.value / res.amplitude.value) ** (1 / res.slope.value))


def test_bootstrap_spearman_equals_scipy_on_the_resampled_packings():
    rng = np.random.default_rng(8)
    x, y = rng.standard_normal(120), rng.standard_normal(120)
    y += 0.4 * x
    pack = np.repeat(np.arange(12), 10)
    reps = _bootstrap_spearman(x, y, pack, 5, np.random.default_rng(3))
    again = np.random.default_rng(3)
    for r in reps:   # the same draws, done the slow way: concatenate the drawn packings and rank them
        pick = again.integers(0, 12, 12)
        idx = np.concatenate([np.flatnonzero(pack == k) for k in pick])
        assert r == pytest.approx(spearmanr(x[idx], y[idx]).statistic, rel=1e-12)


@pytest.mark.parametrize("exponent, uncorrelated", [(0.0, True), (0.1, False)])
def test_spearman_effect_size_threshold(exponent, uncorrelated):
    rng = np.random.default_rng(9)

    def modes_of(a, k, b, dz, m):
        s = 10 ** rng.uniform(-4, 0, m)
        return {"eigenrate": s, "mode_viscosity": s**exponent * np.exp(0.3 * rng.standard_normal(m))}

    st = mode_viscosity_statistics(make_modes(rng, dz_means=np.array([0.1, 0.2]), n_packings=6, n_modes=400,
                                              modes_of=modes_of), n_bootstrap=30, n_permutations=0, seed=0)
    assert st.threshold == 0.1 and st.uncorrelated is uncorrelated
