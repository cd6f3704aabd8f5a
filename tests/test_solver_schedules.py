"""Tests of the schedules of block_krylov (pipeline.modes_methods): partial S-reorthogonalisation and checks.

Both are pure functions; these tests pin them on synthetic sequences, so that a change of either schedule
fails here, and check that the solver follows them.
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import modes_methods
from pipeline.errors import InputError
from pipeline.matrices import linear_system
from pipeline.modes_methods import ReorthState, block_krylov, next_check, reorth_step

REORTH = 1e-12


def _plan(losses, *, reorth=REORTH, skip=True):
    """Feed a synthetic loss of S-orthogonality per block; 'O' orthogonalised, 'K' kept, 'S' test skipped.

    A skipped block consumes its entry unmeasured, as in the solver (its loss is never computed).
    """
    state, plan, states = ReorthState(), [], []
    for loss in losses:
        if state.skips_test:
            _, state = reorth_step(state, None, reorth=reorth, skip=skip)
            plan.append("S")
        else:
            orth, state = reorth_step(state, loss, reorth=reorth, skip=skip)
            plan.append("O" if orth else "K")
        states.append(state)
    return "".join(plan), states


#: A loss sequence through every rule of the schedule (REORTH = 1e-12; nan: a skipped block's entry).
LOSSES = [
    1e-15,  # K: below reorth
    5e-12,  # O: above reorth
    1e-13,  # O: forced after a pass; two orthogonal blocks and this one below reorth: one skip
    np.nan,  # S
    5e-14,  # K: the test after a single skip found <= reorth / 10: the next run skips two
    3e-12,  # O
    2e-13,  # O: forced; a run of two skips
    np.nan,  # S
    np.nan,  # S
    5e-11,  # O: > 10 reorth after a double skip: back to single skips (skipping still allowed)
    1e-13,  # O: forced; one skip
    np.nan,  # S
    2e-11,  # O: > 10 reorth after a single skip: no more skipping
    1e-13,  # O: forced, but no skip from here
    2e-12,  # O
    1e-14,  # O: forced
    1e-14,  # K
]


def test_reorth_schedule_on_a_synthetic_loss_sequence():
    plan, states = _plan(LOSSES)
    assert plan == "KOOSKOOSSOOSOOOOK"
    # the span of the runs: 1, then 2 (after the quiet test), back to 1 (after the loud one)
    assert [s.run for s in states] == [1, 1, 1, 1, 1, 1, 2, 2, 2, 2, 1, 1, 1, 1, 1, 1, 1]
    assert [s.span for s in states] == [1, 1, 1, 1, 2, 2, 2, 2, 2, 1, 1, 1, 1, 1, 1, 1, 1]
    may_skip = [s.may_skip for s in states]
    assert may_skip == [True] * 12 + [False] * 5
    # skipping switched off: the same losses, every block tested
    plan, _ = _plan(LOSSES, skip=False)
    assert plan == "KOOOOOOOOOOOOKOOK"  # the nan entries are tested too: a nan loss is orthogonalised


def test_reorth_schedule_forced_pass_and_nan():
    # a pass forces the next block's, whatever its loss; a forced block above reorth starts no run of skips
    plan, states = _plan([2e-12, 3e-12, 1e-15, 1e-15])
    assert plan == "OOKK" and not any(s.skips_test for s in states)
    # a loss that is not a number (S not positive definite shows up as one) is never trusted
    orth, _ = reorth_step(ReorthState(), float("nan"), reorth=REORTH)
    assert orth
    # the solver must measure exactly the blocks the schedule tests
    with pytest.raises(InputError):
        reorth_step(ReorthState(), None, reorth=REORTH)
    with pytest.raises(InputError):
        reorth_step(ReorthState(skip_left=1), 1e-15, reorth=REORTH)


def test_check_schedule():
    n = 10_000
    # the first check: k plus three quarters of k (at least a block), within the pencil
    assert next_check([], 1e-10, 8, 200, n) == 350
    assert next_check([], 1e-10, 8, 200, 300) == 300
    assert next_check([], 1e-10, 1, 1, n) == 2
    # one check, or an estimate that did not fall: a quarter of k further (at least two blocks)
    assert next_check([(350, 1e-4)], 1e-10, 8, 200, n) == 350 + 56
    assert next_check([(350, 1e-6), (406, 1e-5)], 1e-10, 8, 200, n) == 406 + 56
    assert next_check([(350, np.inf), (406, 1e-5)], 1e-10, 8, 200, n) == 406 + 56
    assert next_check([(16, 1e-4)], 1e-10, 8, 8, n) == 16 + 16
    # a fall: log(estimate) extrapolated linearly to the target, rounded up to whole blocks
    assert next_check([(350, 1e-4), (406, 1e-6)], 1e-9, 8, 200, n) == 406 + 88  # 84 vectors ahead
    assert next_check([(350, 1e-4), (406, 1e-9)], 1e-10, 8, 200, n) == 406 + 16  # 11.2 ahead
    # within 1 .. max(4, 96 / block) blocks
    assert next_check([(350, 1e-4), (406, 1e-6)], 1e-30, 8, 200, n) == 406 + 12 * 8
    assert next_check([(350, 1e-4), (406, 1e-6)], 1e-30, 64, 200, n) == 406 + 4 * 64
    assert next_check([(350, 1e-4), (406, 1e-12)], 1e-10, 8, 200, n) == 406 + 8


def test_block_krylov_follows_its_schedules(packing_factory, monkeypatch):
    """The losses the solver measured, replayed through the schedule, give its decisions and its counts."""
    system = linear_system(packing_factory(256, 1e-3, seed=3), beta=1.0)
    calls, checks = [], []

    def recording_step(state, loss, *, reorth, skip=True):
        result = reorth_step(state, loss, reorth=reorth, skip=skip)
        calls.append((loss, result[0]))
        return result

    def recording_check(history, target, block, k, n):
        checks.append(list(history))
        return next_check(history, target, block, k, n)

    monkeypatch.setattr(modes_methods, "reorth_step", recording_step)
    monkeypatch.setattr(modes_methods, "next_check", recording_check)
    res = block_krylov(system, 60, tol=1e-8, seed=2, block=8)
    monkeypatch.undo()
    info = res.info
    assert len(calls) == info["steps"]
    plan, _ = _plan([np.nan if loss is None else loss for loss, _ in calls])
    assert plan == "".join("S" if loss is None else "O" if orth else "K" for loss, orth in calls)
    assert plan.count("S") == info["skipped_tests"] > 0
    # every orthogonalised block had one global pass or more; the kept and skipped ones none
    assert plan.count("O") <= info["global_passes"] <= plan.count("O") + info["extra_passes"]
    assert info["worst_loss"] == max(loss for loss, _ in calls if loss is not None)
    # checks: the history the schedule saw grew by one entry per check, each at the first block end at or
    # after the basis size it asked for (target tol / 100)
    history = checks[-1]
    assert all(h == history[:len(h)] for h in checks)
    assert len(history) == info["checks"] - 1  # the last check stopped the iteration
    for i, (m, _) in enumerate(history):
        assert m == -(-next_check(history[:i], 1e-10, 8, 60, system.n_condensed) // 8) * 8
