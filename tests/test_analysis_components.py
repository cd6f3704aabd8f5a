"""G' and G'' collapsed separately (issue 23 item 1): the component selector of collapse_exponents."""

import numpy as np
import pytest

from pipeline.analysis.gstar import collapse_exponents, paired_difference
from pipeline.errors import AnalysisError
from tests.synthetic import make_gstar

# storage and loss parts with their own exponents: the same Delta z draws (same seed), other mu, lambda
STORAGE, LOSS = (1.0, 2.0), (1.2, 2.6)


def _split_gstar(seed=21):
    a = make_gstar(np.random.default_rng(seed), mu=STORAGE[0], lam=STORAGE[1], noise=0.02)
    b = make_gstar(np.random.default_rng(seed), mu=LOSS[0], lam=LOSS[1], noise=0.02)
    assert np.array_equal(a["delta_z"].values, b["delta_z"].values, equal_nan=True)
    return a.assign(loss_modulus=b["loss_modulus"])


def test_storage_and_loss_collapses_recover_their_own_exponents():
    g = _split_gstar()
    st = collapse_exponents(g, component="storage", n_bootstrap=6, seed=1)
    lo = collapse_exponents(g, component="loss", n_bootstrap=6, seed=1)
    for res, (mu, lam) in ((st, STORAGE), (lo, LOSS)):
        assert abs(res.mu.value - mu) < 0.06 and abs(res.lambda_.value - lam) < 0.1
        assert res.quality < 5
        assert res.replicates.shape == (6, 2)
    # the same resamples in both fits: the paired difference of lambda resolves the true -0.6
    diff = paired_difference(st, lo)
    assert abs(diff.value - (STORAGE[1] - LOSS[1])) < 0.15
    assert diff.error > 0 and abs(diff.value) > 3 * diff.error
    # the joint fit of one (mu, lambda) cannot collapse both: its S is far worse than either alone
    joint = collapse_exponents(g, n_bootstrap=0, max_quality=1e6)
    assert joint.quality > 3 * max(st.quality, lo.quality)


def test_components_agree_when_the_ansatz_holds_and_the_landscape_has_its_minimum_there():
    g = make_gstar(np.random.default_rng(22), noise=0.02)
    grid = (np.linspace(0.8, 1.3, 11), np.linspace(1.6, 2.3, 15))
    both = collapse_exponents(g, n_bootstrap=4, seed=2, landscape_grid=grid)
    st = collapse_exponents(g, component="storage", n_bootstrap=4, seed=2)
    lo = collapse_exponents(g, component="loss", n_bootstrap=4, seed=2)
    for res in (st, lo):
        assert abs(res.lambda_.value - both.lambda_.value) < 0.1
    s = both.landscape
    i, j = np.unravel_index(int(np.argmin(s.values)), s.shape)
    assert abs(float(s["mu"][i]) - both.mu.value) <= 0.05 + 1e-9
    assert abs(float(s["lambda"][j]) - both.lambda_.value) <= 0.05 + 1e-9
    assert float(s.min()) >= both.quality - 1e-6   # the optimiser's minimum is at least as good as the grid's


def test_unknown_component_is_refused():
    with pytest.raises(AnalysisError, match="component must be one of"):
        collapse_exponents(make_gstar(np.random.default_rng(1)), component="phase", n_bootstrap=0)
