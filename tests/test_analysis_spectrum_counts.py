"""The D(s) collapse from bin counts (spectrum slicing at large N) against the collapse from the eigenrates.

At sizes where not all modes can be computed, D(s) is known only as counts of
modes per bin. The collapse of sec. IV B must then give what the eigenrates
would give: on the bins of the eigenrates, the per-packing counts of the same
modes must reproduce the exponents *and* the bootstrap (same resampled
packings), and the per-pressure counts of the committed ``dos.nc`` the
exponents (without a bootstrap).
"""

import warnings

import numpy as np
import pytest

from pipeline.analysis.spectrum import PACKING_COUNTS, dos_bin_range, dos_collapse, dos_source
from pipeline.datasets import density_of_states
from pipeline.errors import AnalysisError, JamrheoWarning
from tests.synthetic import make_modes, sample_rates

DZ = np.array([0.03, 0.06, 0.12, 0.24])
DP, LP = 0.47, 1.9
N_BINS = 30


def _modes(seed=9):
    rng = np.random.default_rng(seed)
    modes = make_modes(rng, dz_means=DZ, n_packings=8, n_modes=800,
                       modes_of=lambda a, k, b, dz, m: {"eigenrate": sample_rates(rng, m, dz**LP, DP)})
    # the failed task (no eigenrates) has no Delta z either, as in the merged datasets
    dz = modes["delta_z"].values.copy()
    dz[~np.isfinite(modes["eigenrate"].values).any(axis=(2, 3))] = np.nan
    return modes.assign_coords(delta_z=(("pressure", "packing"), dz))


def _counts(modes, s_range):
    """What a spectrum-slicing study keeps: per packing the modes per bin and the number of modes."""
    lo, hi, n = dos_bin_range(None, N_BINS, s_range)
    edges = np.logspace(np.log10(lo), np.log10(hi), n + 1)
    s = modes["eigenrate"].transpose("pressure", "packing", "beta", "mode").values
    cnt = np.zeros(s.shape[:3] + (n,))
    for idx in np.ndindex(*s.shape[:3]):
        rates = s[idx][np.isfinite(s[idx])]
        cnt[idx] = np.histogram(rates, bins=edges)[0]
    n_modes = np.isfinite(s).sum(axis=3).astype(float)
    with warnings.catch_warnings():   # narrow bins leave modes out (counted in the normalisation): expected
        warnings.filterwarnings("ignore", message=r".* lie outside the DOS range", category=JamrheoWarning)
        binned = density_of_states(modes["eigenrate"], n, lo, hi)   # the per-pressure dos.nc of the same modes
    return binned.assign(
        packing_mode_count=(("pressure", "packing", "beta", "s"), cnt),
        packing_n_modes=(("pressure", "packing", "beta"), n_modes),
        packing_delta_z=(("pressure", "packing"), modes["delta_z"].values),
        packing_n_particles=(("pressure", "packing"), modes["n_particles"].values))


def _range(modes):
    s = modes["eigenrate"].values
    return float(np.nanmin(s) / 1.001), float(np.nanmax(s) * 1.001)


@pytest.mark.parametrize("distance", ["z-4", "z-z_iso", "sqrt_p"])
def test_per_packing_counts_give_the_exponents_and_bootstrap_of_the_eigenrates(distance):
    modes = _modes()
    s_range = _range(modes)
    counts = _counts(modes, s_range)
    kw = {"n_bootstrap": 6, "seed": 3, "s_max": 0.3, "distance": distance}
    a = dos_collapse(modes, n_bins=N_BINS, s_range=s_range, **kw)
    b = dos_collapse(counts.drop_vars(["dos", "mode_count"]), **kw)
    assert (a.source, b.source) == ("eigenrates", "packing counts")
    np.testing.assert_allclose(b.dos["dos"].values, a.dos["dos"].values, rtol=1e-12, equal_nan=True)
    np.testing.assert_allclose([b.Delta_prime.value, b.lambda_prime.value],
                               [a.Delta_prime.value, a.lambda_prime.value], rtol=1e-9)
    np.testing.assert_allclose(b.bootstrap, a.bootstrap, rtol=1e-9)
    assert b.lambda_prime.error > 0 and b.lambda_prime.error == pytest.approx(a.lambda_prime.error, rel=1e-9)
    if distance == "z-4":   # and the exponents are those of the synthetic D(s)
        assert abs(a.Delta_prime.value - DP) < 0.05 and abs(a.lambda_prime.value - LP) < 0.3


def test_per_pressure_counts_give_the_exponents_without_a_bootstrap():
    modes = _modes()
    s_range = _range(modes)
    counts = _counts(modes, s_range)
    a = dos_collapse(modes, n_bins=N_BINS, s_range=s_range, n_bootstrap=0, s_max=0.3)
    c = dos_collapse(counts.drop_vars(list(PACKING_COUNTS)), n_bootstrap=20, s_max=0.3)
    assert c.source == "pressure counts" and c.bootstrap.size == 0 and np.isnan(c.lambda_prime.error)
    np.testing.assert_allclose([c.Delta_prime.value, c.lambda_prime.value],
                               [a.Delta_prime.value, a.lambda_prime.value], rtol=1e-9)


def test_counts_normalise_over_all_modes_and_need_a_per_packing_distance():
    """The per-packing sum is density_of_states exactly, modes outside the bins counted in the normalisation."""
    modes = _modes(4)
    lo, hi = _range(modes)
    narrow = (lo * 30, hi / 3)                      # bins that leave out slow and fast modes
    counts = _counts(modes, narrow)
    src = dos_source(counts.drop_vars(["dos", "mode_count"]))
    np.testing.assert_allclose(src.binned(None)["dos"].values, counts["dos"].isel(beta=0).values, rtol=1e-12)
    # resampling a packing twice weighs its counts and its modes twice
    idx = [np.array([0, 0]) for _ in DZ]
    one = src.binned([np.array([0]) for _ in DZ])
    np.testing.assert_allclose(src.binned(idx)["dos"].values, one["dos"].values, rtol=1e-12)
    np.testing.assert_allclose(src.binned(idx)["mode_count"].values, 2 * one["mode_count"].values)
    with pytest.raises(AnalysisError, match="packing_delta_z"):
        dos_source(counts.drop_vars(["packing_delta_z"]).drop_vars(["dos", "mode_count"]))
    with pytest.raises(AnalysisError, match="n_particles"):   # z - z_iso needs N' per packing
        dos_source(counts.drop_vars(["packing_n_particles", "dos", "mode_count"]), distance="z-z_iso")
    assert counts["delta_z"].dims == ("pressure",)      # the committed dos.nc's ensemble mean
