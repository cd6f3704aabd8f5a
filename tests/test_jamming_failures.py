"""The failure branches of make_packing (pipeline.jamming, steps 3 and 5).

Newton failures, the FIRE retry, FIRE's stall, a box too small.

Newton's linear solve (SuperLU, a library call) is made to fail in each of
the ways the polish detects; pressure control must then continue with FIRE
and still deliver a packing that meets the criterion, checked on the
returned positions by :func:`pipeline.packing.describe_packing` (forces
recomputed from scratch), or fail with a message that says why.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
import scipy.sparse.linalg as spla

import kernels.jamming
from pipeline.errors import ConvergenceError, InputError
from pipeline.jamming import make_packing
from pipeline.packing import describe_packing


class _FixedStep:
    """A factorisation whose solve returns a constant step (NaN, too large, or zero)."""

    def __init__(self, value):
        self.value = value

    def solve(self, rhs):
        return np.full_like(rhs, self.value)


def _singular(*args, **kwargs):
    raise RuntimeError("Factor is exactly singular")


NEWTON_FAILURES = {
    "singular": (_singular, "singular enthalpy Hessian at Newton iteration 0"),
    "non-finite": (lambda *a, **k: _FixedStep(np.nan), "non-finite Newton step at iteration 0"),
    "too large": (lambda *a, **k: _FixedStep(1.0), "larger than 1/10 of the smallest radius at iteration 0"),
    "no decrease": (lambda *a, **k: _FixedStep(0.0), "no Newton step (damped down to 1/8) decreased"),
}


@pytest.mark.parametrize("kind", sorted(NEWTON_FAILURES))
def test_newton_failure_is_rescued_by_the_fire_retry(kind, monkeypatch, caplog):
    """Every Newton polish fails; FIRE continues with a 10x tighter hand-over until its state meets the criterion."""
    fake, reason = NEWTON_FAILURES[kind]
    monkeypatch.setattr(spla, "splu", fake)
    with caplog.at_level(logging.DEBUG, logger="pipeline.jamming"):
        pk = make_packing(16, 1e-2, seed=3)
    assert any("Newton did not converge" in r.message and reason in r.message for r in caplog.records)
    assert pk.meta["newton_iterations"] == 0  # FIRE alone got there
    info = describe_packing(pk)  # forces recomputed from the returned positions
    assert info["residual"] < 1e-10 and abs(info["pressure"] / 1e-2 - 1) < 0.01
    assert info["contacts"] >= 2 * (16 - info["rattlers"]) - 1


def test_newton_failure_with_fire_out_of_budget_says_so(monkeypatch):
    monkeypatch.setattr(spla, "splu", _singular)
    with pytest.raises(ConvergenceError, match=r"in stage 'settle': max_steps=400 FIRE steps used up before FIRE "
                                               r"reached the Newton hand-over residual .*; 400 FIRE steps"):
        make_packing(16, 1e-2, seed=3, max_steps=400)


def test_fire_stall_and_newton_failure_end_in_a_clear_error(monkeypatch):
    """After the first hand-over FIRE reports a stall within 20 steps, and every Newton polish fails.

    The stall is simulated: the kernel's own needs 2000 steps with P <= 0.
    Each attempt tightens the hand-over residual tenfold; below 1/10 of the
    tolerance make_packing gives up and names both causes.
    """
    real = kernels.jamming.fire_minimize
    calls = []

    def stalling(*args):
        ftol, max_steps = args[7], args[10]
        calls.append(ftol)
        if ftol >= 1e-3:  # the first hand-over (1e-3 at N = 16, p = 1e-2) is reached as usual
            return real(*args)
        out = real(*args[:10], min(max_steps, 20), *args[11:])
        return (out[0], out[1], kernels.jamming.STATUS_STALLED, *out[3:])

    monkeypatch.setattr(kernels.jamming, "fire_minimize", stalling)
    monkeypatch.setattr(spla, "splu", _singular)
    with pytest.raises(ConvergenceError, match=r"in stage 'newton': the Newton polish failed after \d+ FIRE \+ "
                                               r"Newton attempts .*FIRE stalled: 2000 steps with P <= 0.*singular "
                                               r"enthalpy Hessian.*FIRE was already asked for 1/10 of the tolerance"):
        make_packing(16, 1e-2, seed=3)
    # the hand-over residual fell tenfold per attempt, from 1e-3
    np.testing.assert_allclose(calls[:3], [1e-3, 1e-4, 1e-5], rtol=1e-12)


def test_box_too_small_for_the_minimum_image_convention():
    """12 disks at p = 0.5: compression shrinks the box below two diameters plus the skin (found, not simulated)."""
    with pytest.raises(InputError, match="N = 12: the box became too small for the minimum image convention"):
        make_packing(12, 0.5, seed=0)


def test_fire_out_of_budget_on_the_ladder_names_the_decompress_stage():
    with pytest.raises(ConvergenceError, match=r"protocol='ladder'\) did not converge in stage 'decompress': "
                                               r"max_steps=50 FIRE steps used up during the decompression ladder"):
        make_packing(64, 1e-4, seed=0, max_steps=50)


@pytest.mark.parametrize("protocol", ["fire", "ladder"])
def test_every_protocol_fails_loudly_never_out_of_balance(protocol, monkeypatch):
    """Newton always fails and FIRE gets the steps it needed with Newton: a ConvergenceError naming the stage."""
    steps = make_packing(64, 1e-3, seed=1, protocol=protocol).n_iterations
    monkeypatch.setattr(spla, "splu", _singular)
    with pytest.raises(ConvergenceError, match=rf"protocol='{protocol}'\) did not converge in stage '(settle|newton)'"):
        make_packing(64, 1e-3, seed=1, protocol=protocol, max_steps=steps)
