"""The beta window of the viscosity fits and the exact beta -> infinity limit of eta_inf (analysis.crossover)."""

import numpy as np
import pytest

from pipeline.analysis.crossover import beta_crossover
from pipeline.gallery import jittered_network
from pipeline.matrices import linear_system
from pipeline.response import high_frequency_limits, no_sliding_viscosity
from tests.synthetic import make_gstar

BETAS = (0.0, 1e-4, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1, 3e-1, 1.0, 3.0, 10.0, 100.0)
DZ = 0.063


def _saturating_sweep(seed):
    """eta_inf = 0.4 beta^(1/2) (1 + (beta/beta_s)^2)^(-1/4), beta_s = 5: slope 1/2 below, saturating above.

    eta0 = 10 beta (slope one), both with 1 % packing noise, over the
    paper's sweep with the added betas; the weak-damping floor is irrelevant here.
    """
    rng = np.random.default_rng(seed)
    gstar = make_gstar(rng, dz_means=np.array([DZ]), betas=BETAS, n_packings=6, noise=0.0)
    b = np.array(BETAS)
    with np.errstate(divide="ignore"):
        eta_inf = 0.4 * np.sqrt(b) * (1 + (b / 5.0) ** 2) ** -0.25 + 1e-3
    noise = 1 + 0.01 * rng.standard_normal((6, b.size))
    gstar["eta_inf"][0] = eta_inf[None, :] * noise
    gstar["eta0"][0] = (10.0 * b + 1e-3)[None, :] * noise
    return gstar


def test_beta_window_recovers_one_half_despite_the_saturating_tail():
    gstar = _saturating_sweep(21)
    res = beta_crossover(gstar, None, beta_min_factor=10.0, beta_max=1.0, n_bootstrap=20, seed=0)
    assert res.strong_window == pytest.approx((10 * res.delta_z**2, 1.0))
    assert set(res.window_betas) == {0.1, 0.3, 1.0}
    assert abs(res.eta_inf_exponent.value - 0.5) < 0.03
    assert abs(res.eta0_exponent.value - 1.0) < 0.02
    assert 0 < res.eta_inf_exponent.error_statistical < 0.03
    assert abs(res.eta_inf_exponent.value - 0.5) < 2 * res.eta_inf_exponent.error + 0.01
    # the old window (beta > Delta z^2, no upper end) takes in the saturation and misses 1/2 by far
    wide = beta_crossover(gstar, None, beta_min_factor=1.0, beta_max=np.inf, n_bootstrap=0)
    assert wide.eta_inf_exponent.value < 0.4
    slopes = res.local_slopes["eta_inf"].values
    b = np.array(BETAS)
    assert np.all(np.abs(slopes[(b > 1e-3) & (b <= 0.3)] - 0.5) < 0.06)   # 1/2 in the window
    assert slopes[-1] < 0.1                                                # ~0 deep in the saturation
    assert np.isnan(res.collapse_quality) and res.dos is None              # no modes given: no D(s) collapse


def test_no_sliding_limit_is_eta_inf_at_infinite_beta():
    net = jittered_network(8, seed=0)
    lim = no_sliding_viscosity(net)
    assert lim.sliding_residual < 1e-10 and lim.iterations < 50
    assert lim.n_unknowns == 3 * 64 - 2 and lim.n_contacts < lim.n_unknowns
    eta = {b: high_frequency_limits(linear_system(net, beta=b))[1] for b in (1.0, 1e2, 1e4, 1e6)}
    assert eta[1.0] < eta[1e2] < eta[1e4] < eta[1e6] < lim.viscosity       # bounded by the limit, increasing
    assert eta[1e6] == pytest.approx(lim.viscosity, rel=1e-5)
    # the approach is ~ 1/beta: the gap shrinks a hundredfold per two decades of beta
    ratio = (lim.viscosity - eta[1e4]) / (lim.viscosity - eta[1e6])
    assert 80 < ratio < 120


def test_no_sliding_limit_enters_the_crossover():
    gstar = _saturating_sweep(22)
    res = beta_crossover(gstar, None, beta_min_factor=10.0, beta_max=1.0, n_bootstrap=0,
                         no_sliding=[0.9, 0.92, np.nan, 0.88])
    assert res.eta_inf_limit.value == pytest.approx(0.9) and res.eta_inf_limit.error > 0
    top = float(res.viscosities["eta_inf"].values[-1])
    assert res.saturation == pytest.approx(top / 0.9)
