"""The Houdayer-Hartmann quality S computed by hand on three tiny curves, and its normalisation on noise."""

import numpy as np
import pytest

from pipeline.analysis.collapse import (
    OVERLAP_PENALTY,
    Curve,
    Minimum,
    Terms,
    bootstrap_collapse,
    check_inside_grid,
    collapse_quality,
    houdayer_hartmann_batch,
    houdayer_hartmann_terms,
    minimise_collapse,
    objective_value,
    pad_curves,
)
from pipeline.errors import CollapseError

#: chi2 of THREE, by hand (test docstring): 1/2 + 122^2/8632 + 1/2 + 41^2/8632 + 4/5
CHI2 = 0.5 + 122**2 / 8632 + 0.5 + 41**2 / 8632 + 0.8

THREE = [
    Curve(np.array([0.0, 1.0]), np.array([0.0, 2.0]), np.ones(2)),   # curve 1
    Curve(np.array([0.0, 1.0]), np.array([1.0, 1.0]), np.ones(2)),   # curve 2
    Curve(np.array([0.5, 3.0]), np.array([0.0, 0.0]), np.ones(2)),   # curve 3
]


def test_houdayer_hartmann_by_hand():
    """Three two-point curves, all errors 1; each term is ``(y - Y)^2 / (dy^2 + dY^2)``.

    The master curve at a point of curve j is the weighted least-squares line
    through both points of every other curve whose x range contains it, with
    sums K, K_x, K_y, K_xx, K_xy, det = K K_xx - K_x^2, and
    ``dY^2 = (K_xx - 2 x K_x + x^2 K) / det``:

    * curve 1, x = 0: only curve 2 spans it; Y = 1, dY^2 = 1: (0 - 1)^2 / 2 = 1/2.
    * curve 1, x = 1: curves 2 and 3, points (0,1), (1,1), (0.5,0), (3,0):
      K = 4, K_x = 9/2, K_y = 2, K_xx = 41/4, K_xy = 1, det = 83/4;
      Y(1) = [(K_xx K_y - K_x K_xy) + (K K_xy - K_x K_y)] / det = (16 - 5) / (83/4) = 44/83,
      dY^2 = (41/4 - 9 + 4) / (83/4) = 21/83: (2 - 44/83)^2 / (104/83) = 122^2 / 8632.
    * curve 2, x = 0: only curve 1; Y = 0, dY^2 = 1: 1/2.
    * curve 2, x = 1: curves 1 and 3, points (0,0), (1,2), (0.5,0), (3,0): K_xy = 2, the
      rest as above; Y(1) = (11.5 - 1) / (83/4) = 42/83, dY^2 = 21/83: (41/83)^2 (83/104) = 41^2 / 8632.
    * curve 3, x = 0.5: curves 1 and 2, points (0,0), (1,2), (0,1), (1,1): K = 4, K_x = 2,
      K_y = 4, K_xx = 2, K_xy = 3, det = 4; Y = 0.5 + 0.5 = 1, dY^2 = (2 - 2 + 1) / 4 = 1/4:
      (0 - 1)^2 / (5/4) = 4/5.
    * curve 3, x = 3: no other curve reaches it, no term.

    chi2 = 1.8 + 16565/8632 = 3.71902..., 5 terms out of 6 points, S = chi2 / 5
    (not / 6: normalised by terms, not points).
    """
    t = houdayer_hartmann_terms(THREE)
    assert (t.n_terms, t.n_points) == (5, 6)
    assert t.chi2 == pytest.approx(CHI2, rel=1e-13)
    assert collapse_quality(THREE) == pytest.approx(CHI2 / 5, rel=1e-13)
    # the order of the curves does not matter
    assert collapse_quality(THREE[::-1]) == pytest.approx(CHI2 / 5, rel=1e-13)


def test_objective_penalises_too_little_overlap():
    """5 of 6 points overlap: admissible for min_overlap <= 5/6, else the penalty 1e6 (1 + (need - 5)/need)."""
    t = houdayer_hartmann_terms(THREE)
    assert objective_value(t, 0.8) == pytest.approx(CHI2 / 5, rel=1e-13)   # need ceil(4.8) = 5
    assert objective_value(t, 0.9) == pytest.approx(OVERLAP_PENALTY * (1 + 1 / 6))  # need 6


def test_quality_of_pure_noise_averages_to_one():
    """Four curves of one master curve plus Gaussian noise of the stated dy: the mean S over 20 seeds is 1 +- 0.03.

    That is ~3 standard errors (S scatters by 0.044 per seed with 800 points).
    Without the master curve's variance dY^2 in the denominator the mean is
    1.16. (Normalised by points instead of terms it would change only by the
    0.25 % of points without overlap: the hand-computed test catches that.)
    """
    x = np.linspace(0, 1, 200)
    values = []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        curves = [Curve(x + 0.003 * j, np.sin(3 * (x + 0.003 * j)) + 0.01 * rng.standard_normal(200),
                        np.full(200, 0.01)) for j in range(4)]
        values.append(collapse_quality(curves))
    assert abs(np.mean(values) - 1.0) < 0.03


def test_curves_without_overlap_or_with_one_point():
    """A far curve adds points but no terms, wherever it stands; a one-point curve is compared, never compared to.

    One point (0.5, 0) against the line through (0, 0), (1, 2): Y = 1,
    K = 2, K_x = 1, K_xx = 1, det = 1, dY^2 = 1 - 1 + 1/4 * 2 = 1/2, term
    (0 - 1)^2 / (1 + 1/2) = 2/3; the two-point curve has no other curve of
    two points to be compared with. Curves that overlap nothing give NaN.
    """
    far = Curve(np.array([10.0, 11.0]), np.array([0.0, 0.0]), np.ones(2))
    for family in ([far, *THREE], [THREE[0], far, *THREE[1:]], [*THREE, far]):
        t = houdayer_hartmann_terms(family)
        assert (t.n_terms, t.n_points) == (5, 8) and t.chi2 == pytest.approx(CHI2, rel=1e-13)
    single = [Curve(np.array([0.0, 1.0]), np.array([0.0, 2.0]), np.ones(2)),
              Curve(np.array([0.5]), np.array([0.0]), np.ones(1))]
    t = houdayer_hartmann_terms(single)
    assert (t.n_terms, t.n_points) == (1, 3) and t.chi2 == pytest.approx(2 / 3, rel=1e-13)
    assert np.isnan(collapse_quality([THREE[0], far]))


def test_objective_with_no_overlap_requirement_accepts_one_term():
    assert objective_value(Terms(2.0, 1, 10), 0.0) == 2.0
    assert objective_value(Terms(2.0, 0, 10), 0.0) == pytest.approx(2 * OVERLAP_PENALTY)


def test_check_inside_grid_accepts_the_whole_closed_range():
    grids = (np.linspace(0, 1, 5), np.linspace(1, 3, 5))
    for params in ((0.0, 1.0), (0.1, 1.1), (1.0, 3.0), (0.9, 2.9)):
        check_inside_grid(params, grids, ("a", "b"), "test")
    for params in ((-0.01, 2.0), (0.5, 3.01)):
        with pytest.raises(CollapseError, match="lies outside the search range"):
            check_inside_grid(params, grids, ("a", "b"), "test")


def test_bootstrap_hands_its_generator_to_every_refit():
    rng = np.random.default_rng(0)
    seen = []

    def refit(r):
        seen.append(r)
        return Minimum(np.array([0.5]), 1.0, Terms(1.0, 1, 1))

    reps, failed = bootstrap_collapse(refit, 3, rng, 10.0, (np.linspace(0, 1, 3),), "test")
    assert failed == 0 and reps.shape == (3, 1) and all(r is rng for r in seen)


def test_terms_add_up():
    assert Terms(1.5, 2, 3) + Terms(4.0, 5, 6) == Terms(5.5, 7, 9)


def test_minimise_collapse_finds_a_known_minimum_to_its_tolerance():
    """chi2 = 1e4 [(a - 0.3)^2 + (b - 1.7)^2] + 5 over 5 terms: minimum 1 at (0.3, 1.7), found to ~xatol."""

    def terms_of(p):  # one point (n_params,) or a batch (P, n_params)
        p = np.asarray(p, float)
        chi2 = 1e4 * ((p[..., 0] - 0.3) ** 2 + (p[..., 1] - 1.7) ** 2) + 5.0
        return Terms(chi2, np.full(np.shape(chi2), 5), np.full(np.shape(chi2), 6))

    grid = (np.linspace(0, 1, 6), np.linspace(1, 3, 5))
    best = minimise_collapse(terms_of, grid, min_overlap=0.5, xatol=1e-7)
    np.testing.assert_allclose(best.params, [0.3, 1.7], atol=1e-6)
    assert best.quality == pytest.approx(1.0, abs=1e-9)
    again = minimise_collapse(terms_of, grid, start=[0.9, 2.9], xatol=1e-7)
    np.testing.assert_allclose(again.params, [0.3, 1.7], atol=1e-6)


def test_bootstrap_replicates_on_the_edges_count():
    """Closed range (as check_inside_grid) and quality up to max_quality included."""
    grids = (np.linspace(0, 1, 5),)
    fits = iter([Minimum(np.array([0.0]), 10.0, Terms(10.0, 1, 1)), Minimum(np.array([1.0]), 1.0, Terms(1.0, 1, 1)),
                 Minimum(np.array([0.9]), 1.0, Terms(1.0, 1, 1)), Minimum(np.array([0.1]), 1.0, Terms(1.0, 1, 1))])
    reps, failed = bootstrap_collapse(lambda rng: next(fits), 4, None, 10.0, grids, "test")
    assert failed == 0 and reps[:, 0].tolist() == [0.0, 1.0, 0.9, 0.1]


#: A three-point curve and a two-point one (test below): chi2 = 2/3 + 1/6 + 1/6 = 1 over 3 terms, 5 points
UNEVEN = [Curve(np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0, 0.0]), np.ones(3)),
          Curve(np.array([0.5, 1.5]), np.array([0.0, 0.0]), np.ones(2))]


def test_bracketing_points_of_a_longer_curve_by_hand():
    """Each point of the short curve is compared with the two points of the long one that bracket it.

    * long curve, x = 1: the short one spans it; line through (0.5, 0), (1.5, 0): K = 2,
      K_x = 2, K_xx = 5/2, det = 1, Y = 0, dY^2 = 5/2 - 4 + 2 = 1/2: 1 / (3/2) = 2/3.
      x = 0 and x = 2 lie outside the short curve: no term.
    * short curve, x = 0.5: bracket (0, 0), (1, 1): Y = 1/2, dY^2 = 1 - 1 + 1/2 = 1/2: (1/4) / (3/2) = 1/6.
    * short curve, x = 1.5: bracket (1, 1), (2, 0): Y = 1/2, K_x = 3, K_xx = 5, det = 1,
      dY^2 = 5 - 9 + 9/2 = 1/2: 1/6.
    """
    t = houdayer_hartmann_terms(UNEVEN)
    assert (t.n_terms, t.n_points) == (3, 5) and t.chi2 == pytest.approx(1.0, rel=1e-13)


def test_batch_with_padding_invalid_points_and_a_batch_axis():
    """The vectorised form: NaN padding and points with dy <= 0 or NaN take no part; leading axes are a batch."""
    x = np.array([[0.0, 1.0, 2.0, 7.0], [0.5, 1.5, np.nan, 3.0]])
    y = np.array([[0.0, 1.0, 0.0, 9.0], [0.0, 0.0, 1.0, np.nan]])
    dy = np.array([[1.0, 1.0, 1.0, 0.0], [1.0, 1.0, 1.0, 1.0]])  # (7, 9) has dy = 0, (3, nan) y = nan
    chi2, n_terms, n_points = houdayer_hartmann_batch(x, y, dy)
    assert (int(n_terms), int(n_points)) == (3, 5) and float(chi2) == pytest.approx(1.0, rel=1e-13)
    two = [np.pad(a, ((0, 0), (0, 2)), constant_values=np.nan) for a in pad_curves(THREE[:2])]  # (2, 4)
    xb, yb, db = (np.stack([p, q]) for p, q in zip(two, (x, y, dy)))
    chi2, n_terms, n_points = houdayer_hartmann_batch(xb, yb, db)  # (2 families, 2 curves, 4 points)
    first = houdayer_hartmann_terms(THREE[:2])
    np.testing.assert_allclose(chi2, [first.chi2, 1.0], rtol=1e-13)
    assert n_terms.tolist() == [first.n_terms, 3] and n_points.tolist() == [4, 5]


def test_no_curves_no_terms():
    assert houdayer_hartmann_terms([]) == Terms(0.0, 0, 0)
