"""The Houdayer-Hartmann collapse measure (pipeline.analysis.collapse)."""

import numpy as np
import pytest

from pipeline.analysis.collapse import (
    Curve,
    Minimum,
    Terms,
    bootstrap_collapse,
    check_inside_grid,
    collapse_quality,
)
from pipeline.errors import CollapseError


def test_houdayer_hartmann_quality_is_one_for_noise_and_large_for_offsets():
    rng = np.random.default_rng(1)
    x = np.linspace(0, 1, 200)
    curves = [Curve(x + 0.003 * j, np.sin(3 * (x + 0.003 * j)) + 0.01 * rng.standard_normal(200),
                    np.full(200, 0.01)) for j in range(4)]
    assert 0.85 < collapse_quality(curves) < 1.15  # 1 +- 3.4 sigma (0.044 over seeds; by-hand S: *_reference.py)
    shifted = [Curve(c.x, c.y + 0.1 * j, c.dy) for j, c in enumerate(curves)]
    assert collapse_quality(shifted) > 50


def test_check_inside_grid_and_bootstrap_collapse_count_failures():
    grids = (np.linspace(0, 1, 5), np.linspace(1, 3, 5))
    check_inside_grid((0.5, 2.0), grids, ("a", "b"), "test")
    with pytest.raises(CollapseError, match="the best b = 3.5 lies outside the search range"):
        check_inside_grid((0.5, 3.5), grids, ("a", "b"), "test")
    fits = iter([Minimum(np.array([0.5, 2.0]), 1.0, Terms(1.0, 1, 1)),
                 Minimum(np.array([0.5, 2.0]), 99.0, Terms(99.0, 1, 1)),     # quality too high
                 Minimum(np.array([1.5, 2.0]), 1.0, Terms(1.0, 1, 1)),       # outside the grid
                 Minimum(np.array([0.25, 1.5]), 2.0, Terms(2.0, 1, 1))])
    reps, failed = bootstrap_collapse(lambda rng: next(fits), 4, None, 10.0, grids, "test")
    assert failed == 2 and np.array_equal(reps, [[0.5, 2.0], [0.25, 1.5]])
    bad = Minimum(np.array([0.5, 2.0]), 99.0, Terms(99.0, 1, 1))
    with pytest.raises(CollapseError, match="test collapse fails in 3 of 3 bootstrap replicates"):
        bootstrap_collapse(lambda rng: bad, 3, None, 10.0, grids, "test")
    reps, failed = bootstrap_collapse(lambda rng: bad, 0, None, 10.0, grids, "test")
    assert reps.shape == (0, 2) and failed == 0
