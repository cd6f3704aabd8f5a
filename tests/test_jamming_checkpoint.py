"""Resume files of the jamming protocol (pipeline.jamming_checkpoint): an interrupted packing resumes bit for bit."""

import logging

import numpy as np
import pytest

import pipeline.jamming as pj
from kernels import jamming as jm
from pipeline.jamming import make_packing
from pipeline.jamming_checkpoint import PackingCheckpoint, checkpoint_path, code_fingerprint


class StopRunError(Exception):
    """What a killed worker is to the run: it stops between two progress calls."""


def _stop_after(calls, steps=None):
    """A progress callable that stops the run at its ``calls``-th call, and records the stages (and steps)."""
    seen = []

    def progress(stage, step, residual, pressure):
        seen.append(stage)
        if steps is not None:
            steps.append(step)
        if len(seen) == calls:
            raise StopRunError(stage)
    return progress, seen


def _same(a, b):
    assert np.array_equal(a.position, b.position) and a.box_length == b.box_length
    assert a.n_iterations == b.n_iterations and a.meta == b.meta and a.pressure == b.pressure


def _interrupt_and_resume(tmp_path, args, kwargs, reference, stops, fresh=True):
    """Stop the run at each progress call of ``stops`` in turn, resuming from the checkpoint each time.

    ``fresh``: no checkpoint exists before the first run.
    """
    path = tmp_path / "packing.resume"
    first_steps = []
    for calls in stops:
        steps = []
        progress, seen = _stop_after(calls, steps)
        with pytest.raises(StopRunError):
            make_packing(*args, **kwargs, checkpoint=path, checkpoint_every=0, progress=progress)
        assert path.exists()
        first_steps.append(steps[0])
    steps = []
    resumed = make_packing(*args, **kwargs, checkpoint=path, checkpoint_every=0,
                           progress=_stop_after(-1, steps)[0])
    first_steps.append(steps[0])
    _same(resumed, reference)
    # every run after the first went on from the one before: its first call reports more steps than one call
    chunk = pj.FIRE_CHUNK_MIN
    assert (first_steps[0] <= chunk) == fresh and all(step > chunk for step in first_steps[1:]), first_steps
    return path


@pytest.fixture
def small_chunks(monkeypatch):
    """Kernel calls of 200 steps (FIRE_CHUNK_MIN), so that a small packing makes many of them."""
    monkeypatch.setattr(pj, "FIRE_CHUNK_WORK", 1)


def test_an_interrupted_packing_resumes_to_the_same_bits(tmp_path, small_chunks):
    """Stopped in the ladder, then in the FIRE stage at the target, the run resumes to the uninterrupted packing."""
    args, kwargs = (64, 1e-4), dict(seed=3)
    progress, seen = _stop_after(-1)
    reference = make_packing(*args, **kwargs, progress=progress)
    decompress, settle = seen.index("settle") // 2, seen.index("settle") + 1
    assert seen[decompress] == "decompress" and seen[settle] == "settle"
    _interrupt_and_resume(tmp_path, args, kwargs, reference, [decompress, settle])


def test_a_run_stopped_in_newton_resumes_from_the_fire_call_before(tmp_path, small_chunks):
    """A stop during the Newton polish (not checkpointed) resumes from the last FIRE call: the same packing."""
    args, kwargs = (64, 1e-5), dict(seed=4)
    progress, seen = _stop_after(-1)
    reference = make_packing(*args, **kwargs, progress=progress)
    assert "newton" in seen
    _interrupt_and_resume(tmp_path, args, kwargs, reference, [seen.index("newton") + 1])


def test_the_parallel_kernel_resumes_with_its_verlet_list(tmp_path, small_chunks, monkeypatch):
    """The parallel kernel carries its Verlet list between calls: the checkpoint holds it, and the bits agree."""
    monkeypatch.setattr(pj, "PARALLEL_MIN_N", 0)
    assert pj.fire_kernel(128) is jm.fire_minimize_parallel
    args, kwargs = (128, 1e-4), dict(seed=5)
    progress, seen = _stop_after(-1)
    reference = make_packing(*args, **kwargs, progress=progress)
    stops = [len(seen) // 3, 2 * len(seen) // 3]
    path = tmp_path / "packing.resume"
    progress, _ = _stop_after(stops[0])
    with pytest.raises(StopRunError):
        make_packing(*args, **kwargs, checkpoint=path, checkpoint_every=0, progress=progress)
    with np.load(path) as saved:
        assert int(saved["n_verlet"]) == 5 and saved["verlet_0"].size > 0  # a list was built and saved
    _interrupt_and_resume(tmp_path, args, kwargs, reference, stops[1:], fresh=False)


def test_spheres_resume_to_the_same_bits(tmp_path, small_chunks):
    """Spheres (serial kernel, the saddle step's counters in the state) resume like disks."""
    args, kwargs = (64, 1e-3), dict(seed=2, dim=3)
    progress, seen = _stop_after(-1)
    reference = make_packing(*args, **kwargs, progress=progress)
    _interrupt_and_resume(tmp_path, args, kwargs, reference, [len(seen) // 2])


def test_a_checkpoint_of_another_run_is_ignored(tmp_path, small_chunks, caplog):
    """A resume file of another seed is not used: a warning names what differs, and the packing is this seed's."""
    path = tmp_path / "packing.resume"
    progress, _ = _stop_after(3)
    with pytest.raises(StopRunError):
        make_packing(64, 1e-3, seed=1, checkpoint=path, checkpoint_every=0, progress=progress)
    with caplog.at_level(logging.WARNING, logger="pipeline.jamming_checkpoint"):
        other = make_packing(64, 1e-3, seed=2, checkpoint=path, checkpoint_every=0)
    assert "another run" in caplog.text and "seed" in caplog.text
    _same(other, make_packing(64, 1e-3, seed=2))


def test_an_unreadable_checkpoint_is_ignored(tmp_path, caplog):
    """A truncated file (a disk that filled up) is ignored with a warning, not an exception."""
    path = tmp_path / "packing.resume"
    path.write_bytes(b"PK\x03\x04 not a whole file")
    with caplog.at_level(logging.WARNING, logger="pipeline.jamming_checkpoint"):
        packing = make_packing(32, 1e-2, seed=1, checkpoint=path)
    assert "cannot be read" in caplog.text
    _same(packing, make_packing(32, 1e-2, seed=1))


def test_saves_wait_for_their_interval(tmp_path, small_chunks):
    """With the default interval (60 s) a packing of a fraction of a second writes no file at all."""
    path = tmp_path / "packing.resume"
    make_packing(64, 1e-3, seed=1, checkpoint=path)
    assert not path.exists()


def test_bad_interval_is_an_input_error(tmp_path):
    from pipeline.errors import InputError

    with pytest.raises(InputError, match="checkpoint_every"):
        make_packing(32, 1e-2, seed=1, checkpoint=tmp_path / "x", checkpoint_every=-1)


def test_the_key_holds_the_code_fingerprint(tmp_path):
    """A checkpoint written by other jamming code is of another run."""
    ck = PackingCheckpoint(tmp_path / "a", {"n": 1})
    assert ck.key["code"] == code_fingerprint() and len(code_fingerprint()) == 64
    assert checkpoint_path(tmp_path / "p.npz").name == "p.npz.resume"


def test_a_study_packing_task_resumes_and_removes_its_resume_file(tmp_path, small_chunks, monkeypatch):
    """A packing task killed right after a save resumes in the next run; its .resume goes once the file is written."""
    import pipeline.jamming_checkpoint as ck
    from pipeline.packing_io import read_packing
    from pipeline.study import execute_task

    monkeypatch.setattr(ck, "CHECKPOINT_SECONDS", 0.0)
    real_save = ck.PackingCheckpoint.save

    def save_then_die(self, state, where):
        real_save(self, state, where)
        if self.saves == 3:
            raise StopRunError("killed")
    monkeypatch.setattr(ck.PackingCheckpoint, "save", save_then_die)
    params = dict(n=64, pressure=1e-4, seed=3, distribution="bidisperse", protocol="ladder")
    out = tmp_path / "packing" / "key.nc"
    with pytest.raises(StopRunError):
        execute_task("packing", params, "key", str(out), ())
    assert checkpoint_path(out).exists() and not out.exists()
    monkeypatch.setattr(ck.PackingCheckpoint, "save", real_save)
    execute_task("packing", params, "key", str(out), ())
    assert out.exists() and not checkpoint_path(out).exists()
    made = read_packing(out)
    direct = make_packing(64, 1e-4, seed=3)
    assert np.array_equal(made.position, direct.position) and made.n_iterations == direct.n_iterations
