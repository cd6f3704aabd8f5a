"""The vectorised Houdayer-Hartmann terms (pipeline.analysis.collapse) against a plain loop over curve pairs."""

import numpy as np
import pytest

from pipeline.analysis.collapse import (
    Curve,
    ScalingFamily,
    houdayer_hartmann_batch,
    houdayer_hartmann_terms,
    pad_curves,
)


def _loop_terms(curves):
    """[HH04] written out: for each point, the weighted line through the two bracketing points of each other curve."""
    chi2, n_terms = 0.0, 0
    for j, cj in enumerate(curves):
        for i, x in enumerate(cj.x):
            sums = np.zeros(5)
            for k, ck in enumerate(curves):
                if k == j or ck.x.size < 2 or not (ck.x[0] <= x <= ck.x[-1]):
                    continue
                hi = min(max(int(np.searchsorted(ck.x, x, side="right")), 1), ck.x.size - 1)
                for m in (hi - 1, hi):
                    w = 1.0 / ck.dy[m] ** 2
                    sums += w * np.array([1.0, ck.x[m], ck.y[m], ck.x[m] ** 2, ck.x[m] * ck.y[m]])
            s0, sx, sy, sxx, sxy = sums
            det = s0 * sxx - sx * sx
            if s0 <= 0 or det <= 0:
                continue
            master = ((sxx * sy - sx * sxy) + (s0 * sxy - sx * sy) * x) / det
            var = (sxx - 2 * x * sx + x * x * s0) / det
            chi2 += (cj.y[i] - master) ** 2 / (cj.dy[i] ** 2 + var)
            n_terms += 1
    return chi2, n_terms


def test_vectorised_terms_equal_the_loop_on_random_curves():
    rng = np.random.default_rng(0)
    for trial in range(60):
        curves = []
        for _ in range(int(rng.integers(1, 6))):
            n = int(rng.integers(0, 12))
            x = np.sort(rng.uniform(0, 1, n) + rng.uniform(-0.5, 0.5))
            if trial % 4 == 0:
                x = np.round(x, 1)                       # ties between curves
            y = np.sin(3 * x) + 0.1 * rng.standard_normal(n)
            if n and rng.random() < 0.3:
                y[int(rng.integers(0, n))] = np.nan      # a missing point
            curves.append(Curve.clean(x, y, rng.uniform(0.01, 0.2, n)))
        chi2, n_terms = _loop_terms(curves)
        t = houdayer_hartmann_terms(curves)
        assert t.n_terms == n_terms and t.chi2 == pytest.approx(chi2, rel=1e-10, abs=1e-12)
        assert t.n_points == sum(c.x.size for c in curves)


def test_batch_and_scaling_family_agree_with_one_family_at_a_time():
    rng = np.random.default_rng(1)
    X = np.tile(np.linspace(-2, 2, 15), (4, 1)) + rng.uniform(-1, 1, (4, 1))
    Y = 0.5 * X + 0.05 * rng.standard_normal(X.shape)
    dy = np.full(X.shape, 0.05)
    fam = ScalingFamily(X, Y, dy)
    shifts = rng.uniform(-0.5, 0.5, (7, 4))
    chi2, n_terms, n_points = fam.terms(shifts, 0.5 * shifts, np.linspace(-0.2, 0.2, 7))
    for p in range(7):
        x, y = X - shifts[p][:, None], Y - 0.5 * shifts[p][:, None] + (-0.2 + 0.4 * p / 6) * X
        one = houdayer_hartmann_terms([Curve.clean(a, b, c) for a, b, c in zip(x, y, dy)])
        assert chi2[p] == pytest.approx(one.chi2, rel=1e-10) and n_terms[p] == one.n_terms
        assert n_points[p] == X.size
    xs, ys, ds = pad_curves([Curve.clean(a, b, c) for a, b, c in zip(X, Y, dy)])
    assert houdayer_hartmann_batch(xs, ys, ds)[1] == houdayer_hartmann_terms(
        [Curve.clean(a, b, c) for a, b, c in zip(X, Y, dy)]).n_terms
