"""Fault injection (issue 10): bad input, damaged files, concurrent runs, memory, remote workers.

Every case asserts what the user sees (one line on stderr naming the problem, no traceback, a
non-zero exit status) and that no input or committed file changed. The CLI is run in-process
through :func:`pipeline.cli.main` (the same code path as ``python -m pipeline``, without paying
the interpreter start-up per case); the concurrent runs are real processes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

import pipeline.study as study
from pipeline.cli import main
from pipeline.config import parse_config
from pipeline.errors import InputError, JamrheoWarning
from pipeline.packing import FORCE_BALANCE_TOLERANCE, describe_packing
from pipeline.packing_io import read_packing, write_packing
from pipeline.resources import format_bytes
from pipeline.storage import CHECKSUM_ATTR, exclusive_lock, verify_checksum, write_dataset
from pipeline.tasks import plan_tasks

DATA = Path(__file__).resolve().parent / "data"
PACKING = DATA / "bidisperse_n64_p1e-3_seed0.nc"
DATASETS = ("gstar.nc", "modes.nc", "dos.nc")


# ----------------------------------------------------------------------------- helpers
def _cli(capsys, *args):
    """Run the CLI in-process: ``(exit status, stdout, stderr lines)``."""
    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:  # argparse errors
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err.strip().splitlines()


def _one_line_error(capsys, *args, phrase=""):
    code, _, lines = _cli(capsys, *args)
    assert code not in (0, None), lines
    assert len(lines) == 1, lines
    assert "error" in lines[0] and "Traceback" not in lines[0]
    assert phrase in lines[0], lines[0]
    return lines[0]


def _snapshot(root: Path) -> dict:
    """``{relative path: sha256}`` of every file under ``root`` (links as their targets)."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _unwritable(tmp_path: Path) -> Path:
    """A directory this process cannot write in (root ignores permission bits: use /proc then)."""
    if os.geteuid() == 0:
        return Path("/proc/jamrheo-no-such-dir")
    ro = tmp_path / "read-only"
    ro.mkdir()
    ro.chmod(0o555)
    return ro


def _flip_a_stored_value(path: Path, name: str) -> None:
    """Rewrite ``path`` uncompressed (same data, same checksum), then flip one bit of one value of ``name``."""
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    stored = ds.attrs[CHECKSUM_ATTR]
    value = ds[name].values.ravel()[np.flatnonzero(np.isfinite(ds[name].values.ravel()))[0]]
    write_dataset(ds, path, encoding={v: {"zlib": False, "shuffle": False}
                                      for v in ds.variables if ds[v].ndim and ds[v].dtype.kind in "biuf"})
    with xr.open_dataset(path) as back:
        assert back.attrs[CHECKSUM_ATTR] == stored  # the digest does not depend on the layout
    blob = bytearray(path.read_bytes())
    at = blob.find(np.float64(value).tobytes())
    assert at > 0
    blob[at + 3] ^= 0x04
    path.write_bytes(bytes(blob))


@pytest.fixture
def packing_file(tmp_path):
    path = tmp_path / "p.nc"
    shutil.copyfile(PACKING, path)
    return path


def _unbalanced(tmp_path, how: str) -> Path:
    packing = read_packing(PACKING)
    position = packing.position.copy()
    if how == "overlap":  # one disk pushed into its neighbours
        position[0, 0] += 0.05
        out = tmp_path / "overlap.nc"
    else:  # one disk written outside the box: wrapped back onto the others
        position[0] += 0.37 * packing.box_length
        out = tmp_path / "outside.txt"
    bad = dataclasses.replace(packing, position=position, contacts=None, rattler=None, meta={})
    write_packing(bad, out)
    if how != "overlap":  # a text file made elsewhere: the disk really is outside [0, L)
        lines = out.read_text().splitlines()
        first = next(i for i, line in enumerate(lines) if not line.startswith("#"))
        x, y, r = (float(v) for v in lines[first].split())
        lines[first] = f"{x + packing.box_length!r} {y!r} {r!r}"
        out.write_text("\n".join(lines) + "\n")
    return out


@pytest.fixture
def study_copy(tiny_study, tmp_path):
    """A copy of the tiny study's results root: ``(config, results root, config file)``."""
    cfg, ref_root, _ = tiny_study
    shutil.copytree(ref_root / "tiny", tmp_path / "results" / "tiny")
    (tmp_path / "tiny.toml").write_text(cfg.source)
    return cfg, tmp_path / "results", tmp_path / "tiny.toml"


def _assert_same_datasets(reference_root: Path, root: Path) -> None:
    for name in DATASETS:
        with xr.open_dataset(reference_root / name) as ref, xr.open_dataset(root / name) as got:
            xr.testing.assert_identical(ref.drop_attrs(deep=False), got.drop_attrs(deep=False))


# ----------------------------------------------------------------------------- 1. inputs are never outputs
@pytest.mark.parametrize("command", ["response", "modes", "convert"])
@pytest.mark.parametrize("alias", ["same", "dot", "link"])
def test_output_equal_to_an_input_is_refused(capsys, packing_file, command, alias):
    out = {"same": packing_file, "dot": packing_file.parent / "." / packing_file.name,
           "link": packing_file.parent / "link.nc"}[alias]
    if alias == "link":
        out.symlink_to(packing_file)
    before = _snapshot(packing_file.parent)
    args = [command, packing_file, "--out", out]
    _one_line_error(capsys, *args, phrase="refusing to overwrite an input")
    assert _snapshot(packing_file.parent) == before


@pytest.mark.parametrize("case", ["directory", "unwritable", "parent-is-a-file"])
def test_unusable_output_path_is_one_line_before_any_work(capsys, packing_file, tmp_path, case):
    if case == "directory":
        out, phrase = tmp_path, "is a directory"
    elif case == "unwritable":
        out, phrase = _unwritable(tmp_path) / "r.nc", "cannot write in"
    else:
        (tmp_path / "file").write_text("x")
        out, phrase = tmp_path / "file" / "r.nc", "is not a directory"
    before = _snapshot(tmp_path)
    for args in (["response", packing_file, "--out", out], ["pack", "--n", 16, "--pressure", 1e-2, "--out", out],
                 ["convert", packing_file, "--out", out]):
        _one_line_error(capsys, *args, phrase=phrase)
    assert _snapshot(tmp_path) == before


# ----------------------------------------------------------------------------- 3. checksums
def test_flipped_bits_in_a_task_file_are_recomputed_before_the_merge(tiny_study, study_copy):
    cfg, results, _ = study_copy
    _, ref_root, _ = tiny_study
    victim = next((results / "tiny" / "response").glob("*.nc"))
    _flip_a_stored_value(victim, "storage_modulus")
    with xr.open_dataset(victim) as ds:
        assert ds.attrs["task_key"] == victim.stem  # readable, right key: only the checksum tells
    with pytest.warns(JamrheoWarning, match="do not match their checksum"):
        summary = study.run_study(cfg, results_root=results)
    assert summary.done == 1 and summary.failed == 0
    assert verify_checksum(victim) is True
    _assert_same_datasets(ref_root / "tiny", results / "tiny")


@pytest.mark.parametrize("damage", ["bit", "truncated"])
def test_report_on_a_corrupt_merged_dataset_is_one_line(capsys, study_copy, damage):
    _, results, config = study_copy
    gstar = results / "tiny" / "gstar.nc"
    if damage == "bit":
        _flip_a_stored_value(gstar, "storage_modulus")
    else:
        gstar.write_bytes(gstar.read_bytes()[:1000])
    before = _snapshot(results)
    _one_line_error(capsys, "report", config, "--results", results, phrase="gstar.nc is corrupt")
    assert _snapshot(results) == before  # no report written over the committed one


def test_report_on_a_study_never_run_is_one_line(capsys, tmp_path):
    (tmp_path / "never.toml").write_text('[study]\nname = "never"\n[ensemble]\npressures = [1e-3]\n')
    _one_line_error(capsys, "report", tmp_path / "never.toml", "--results", tmp_path / "results",
                    phrase="has no datasets")
    assert not (tmp_path / "results").exists()


# ----------------------------------------------------------------------------- 4. remote workers
def test_results_not_shared_with_dask_workers_fail_with_one_line(tiny_study, tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    cfg, _, _ = tiny_study
    # the workers do not see the marker file the client writes: a results directory they do not share
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        with monkeypatch.context() as patch:
            patch.setattr(study, "path_visible", lambda path: False)
            with pytest.raises(InputError, match="must be on a file system the Dask workers share"):
                study.run_study(cfg, results_root=tmp_path / "results", scheduler=cluster.scheduler_address)
        assert not list((tmp_path / "results" / "tiny").glob("*/*.nc"))  # nothing computed
        assert not list((tmp_path / "results" / "tiny").glob(".workers-see-this-*"))  # the marker is gone
        # workers that report files written where the client cannot see them (here: nowhere)
        monkeypatch.setattr(study, "execute_task", lambda kind, params, key, out, deps: out)
        with pytest.raises(InputError, match=r"4 of 4 task files the Dask workers wrote are not visible here"):
            study.run_study(cfg, results_root=tmp_path / "results", scheduler=cluster.scheduler_address)


@pytest.mark.parametrize("address, phrase", [
    ("notanaddress", "not a Dask scheduler address"),
    ("foo://host:1", "unknown scheme 'foo'"),
    ("tcp://127.0.0.1:1", "cannot reach the Dask scheduler"),
    ("tcp://no-such-host.invalid:8786", "unknown host"),
])
def test_bad_scheduler_is_one_line(capsys, tmp_path, address, phrase):
    _one_line_error(capsys, "run", "--scheduler", address, "--results", tmp_path / "r", phrase=phrase)
    assert not (tmp_path / "r").exists()


# ----------------------------------------------------------------------------- 5. force balance
@pytest.mark.parametrize("how", ["overlap", "outside"])
@pytest.mark.parametrize("command", ["response", "modes"])
def test_packing_out_of_force_balance_is_refused_unless_allowed(capsys, tmp_path, how, command):
    bad = _unbalanced(tmp_path, how)
    residual = describe_packing(read_packing(bad))["residual"]
    assert residual > 1e-3  # far out of balance
    before = _snapshot(tmp_path)
    line = _one_line_error(capsys, command, bad, "--out", tmp_path / "out.nc", phrase="not in force balance")
    assert f"{residual:.3g}" in line and f"tolerance {FORCE_BALANCE_TOLERANCE:.3g}" in line
    assert _snapshot(tmp_path) == before
    code, _, _ = _cli(capsys, command, bad, "--out", tmp_path / "out.nc", "--allow-unbalanced")
    assert code == 0
    with xr.open_dataset(tmp_path / "out.nc") as ds:
        assert ds.attrs["allow_unbalanced"] == 1 and ds.attrs["packing_residual"] == pytest.approx(residual)


def test_force_balance_refusal_is_pinned_from_both_sides(capsys, tmp_path):
    """A packing just below the tolerance is accepted, one just above refused (within 1.5x each side).

    One disk moved by delta: the residual grows linearly with delta (1.7e-9 per 1e-12 here), so delta
    picks a residual of 0.8 and 1.25 times the tolerance; both are recomputed before they are used. The
    tolerance is the documented one (1e-8: --allow-unbalanced's help, the README), not read from the code.
    """
    from pipeline.packing import check_force_balance

    tolerance = 1e-8

    packing = read_packing(PACKING)

    def moved(target):
        position = packing.position.copy()
        position[5, 0] += target / 1.686e-9 * 1e-12
        return dataclasses.replace(packing, position=position, contacts=None, rattler=None, meta={})

    below, above = moved(0.8 * tolerance), moved(1.25 * tolerance)
    r_below, r_above = describe_packing(below)["residual"], describe_packing(above)["residual"]
    assert 0.7 * tolerance < r_below < tolerance < r_above < 1.5 * tolerance
    assert check_force_balance(below) == pytest.approx(r_below, rel=1e-12)
    with pytest.raises(InputError, match=f"force residual max\\|F_i\\|/<f> = {r_above:.3g} > tolerance 1e-08"):
        check_force_balance(above)
    write_packing(below, tmp_path / "below.nc")
    write_packing(above, tmp_path / "above.nc")
    code, _, lines = _cli(capsys, "response", tmp_path / "below.nc", "--n-omega", "3", "--out", tmp_path / "r.nc")
    assert code == 0, lines
    _one_line_error(capsys, "response", tmp_path / "above.nc", "--n-omega", "3", "--out", tmp_path / "s.nc",
                    phrase="not in force balance")
    assert not (tmp_path / "s.nc").exists()


def test_balanced_packing_records_the_check(capsys, packing_file, tmp_path):
    code, _, _ = _cli(capsys, "response", packing_file, "--out", tmp_path / "r.nc", "--n-omega", 4)
    assert code == 0
    with xr.open_dataset(tmp_path / "r.nc") as ds:
        assert ds.attrs["allow_unbalanced"] == 0 and ds.attrs["packing_residual"] < FORCE_BALANCE_TOLERANCE


def test_study_refuses_an_unbalanced_packing_task(study_copy, tmp_path):
    cfg, results, _ = study_copy
    tasks = plan_tasks(cfg)
    response = next(t for t in tasks if t.kind == "response")
    packing_path = results / "tiny" / "packing" / f"{response.deps[0]}.nc"
    packing = read_packing(packing_path)
    moved = packing.position.copy()
    moved[0, 0] += 0.05
    write_packing(dataclasses.replace(packing, position=moved), packing_path)  # same key, valid checksum
    (results / "tiny" / response.relpath).unlink()
    (results / "tiny" / "tasks.nc").unlink()  # no merged dataset holds the response: it must run
    summary = study.run_study(cfg, results_root=results, merge=False)
    assert summary.failed == 1 and "not in force balance" in summary.failures[0]
    assert not (results / "tiny" / response.relpath).exists()


# ----------------------------------------------------------------------------- 6. concurrent runs
#: The smallest study with two stages: 2 packings of 16 disks, their G* and modes.
PAIR = """
[study]
name = "pair"
[ensemble]
n_particles = 16
pressures = [1e-2]
packings_per_pressure = 2
[response]
n_omega = 4
method = "direct"
[modes]
method = "dense"
"""


@pytest.mark.slow  # two CLI runs in subprocesses
def test_two_runs_of_one_study_share_the_work(tmp_path):
    cfg = parse_config(PAIR, "pair.toml")
    (tmp_path / "pair.toml").write_text(PAIR)
    command = [sys.executable, "-m", "pipeline", "run", "pair.toml", "--results", "results", "--no-report"]
    runs = [subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for _ in range(2)]
    outputs = [run.communicate(timeout=300) for run in runs]
    assert [run.returncode for run in runs] == [0, 0], outputs
    done = [int(out.split("tasks done")[0].split()[-1]) for out, _ in outputs]
    assert sum(done) == len(plan_tasks(cfg))  # every task computed exactly once, by one run or the other
    assert not list((tmp_path / "results" / "pair").rglob("*.lock"))
    # whichever run merged last saw every task file
    study.run_study(cfg, results_root=tmp_path / "alone")
    _assert_same_datasets(tmp_path / "alone" / "pair", tmp_path / "results" / "pair")


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_live_locks_are_respected_and_stale_ones_broken(study_copy):
    cfg, results, _ = study_copy
    tasks = plan_tasks(cfg)
    packing = next(t for t in tasks if t.kind == "packing")
    dependents = [t for t in tasks if packing.key in t.deps]
    for task in [packing, *dependents]:
        (results / "tiny" / task.relpath).unlink()
    (results / "tiny" / "tasks.nc").unlink()  # no merged dataset holds them: they must run
    lock = study.lock_path(results / "tiny" / packing.relpath)
    # a live process holds the packing: this run leaves it and its dependents to that run
    with exclusive_lock(lock) as held:
        assert held
        summary = study.run_study(cfg, results_root=results, merge=False)
    assert summary.done == 0 and summary.locked == 1 + len(dependents)
    assert "left to another run" in summary.line()
    # the lock of a process that died is stale: broken, and the work done
    lock.write_text(f'{{"host": "{os.uname().nodename}", "pid": {_dead_pid()}, "started": 0}}')
    summary = study.run_study(cfg, results_root=results)
    assert summary.done == 1 + len(dependents) and summary.locked == 0
    assert not lock.exists()


def test_stale_temporaries_are_cleaned_when_a_run_starts(study_copy):
    cfg, results, _ = study_copy
    host = os.uname().nodename.replace(".", "_")
    stale = results / "tiny" / f".gstar.nc.{host}~{_dead_pid()}.x1.tmp"
    live = results / "tiny" / "packing" / f".k.nc.{host}~{os.getpid()}.x2.tmp"
    for tmp in (stale, live):
        tmp.write_bytes(b"partial")
    study.run_study(cfg, results_root=results)
    assert not stale.exists() and live.exists()  # a live writer's temporary is kept


# ----------------------------------------------------------------------------- 7. memory
def test_requests_that_cannot_fit_are_refused_with_estimate_and_limit(capsys, packing_file, tmp_path, monkeypatch):
    before = _snapshot(tmp_path)
    line = _one_line_error(capsys, "response", packing_file, "--n-omega", "1e8", "--out", tmp_path / "r.nc",
                           phrase="needs about")
    assert "TiB of memory (estimate), more than the" in line and "available" in line
    monkeypatch.setenv("JAMRHEO_MEMORY_LIMIT", "1M")
    _one_line_error(capsys, "modes", packing_file, "--out", tmp_path / "m.nc", phrase="more than the 1.0 MiB")
    _one_line_error(capsys, "pack", "--n", 4096, "--pressure", 1e-3, "--out", tmp_path / "k.nc",
                    phrase="a packing of 4096 disks needs about")
    (tmp_path / "tiny.toml").write_text(
        '[study]\nname = "big"\n[ensemble]\nn_particles = 64\npressures = [1e-3]\n')
    _one_line_error(capsys, "run", tmp_path / "tiny.toml", "--results", tmp_path / "results",
                    phrase="study 'big' with 1 worker needs about")
    assert _snapshot(tmp_path) == {**before, "tiny.toml": _snapshot(tmp_path)["tiny.toml"]}
    assert not (tmp_path / "results").exists()


def test_dos_requests_that_cannot_fit_in_memory_or_on_disk_are_refused(capsys, packing_file, tmp_path, monkeypatch):
    """The issue's 1e8 bins: refused on memory (the bins' own arrays, ~120 B each) and on disk (48 B each)."""
    before = _snapshot(tmp_path)
    monkeypatch.setenv("JAMRHEO_MEMORY_LIMIT", "2G")
    args = ("dos", packing_file, "--s-min", "1e-9", "--s-max", "10", "--out", tmp_path / "d.nc")
    line = _one_line_error(capsys, *args, "--n-bins", "1e8", phrase="D(s) of 64 disks in 100000000 bins by dense "
                                                                     "needs about 15 GiB of memory (estimate)")
    assert "more than the 2.0 GiB available ($JAMRHEO_MEMORY_LIMIT)" in line
    monkeypatch.delenv("JAMRHEO_MEMORY_LIMIT")
    monkeypatch.setenv("JAMRHEO_DISK_LIMIT", "1M")
    line = _one_line_error(capsys, *args, "--n-bins", "1e5", phrase="needs up to 4.6 MiB of disk space in")
    assert "more than the 1.0 MiB free ($JAMRHEO_DISK_LIMIT)" in line
    assert _snapshot(tmp_path) == before
    # the estimate is an upper bound of the file written (compressed: ~13 bytes per bin of the 48 counted)
    from pipeline.resources import dos_disk

    monkeypatch.setenv("JAMRHEO_DISK_LIMIT", str(dos_disk(20000)))
    code, _, lines = _cli(capsys, *args, "--n-bins", "20000")
    assert code == 0, lines
    assert (tmp_path / "d.nc").stat().st_size <= dos_disk(20000)
    # the free space of the output's file system is the limit when nothing sets it
    monkeypatch.delenv("JAMRHEO_DISK_LIMIT")
    free = shutil.disk_usage(tmp_path).free
    monkeypatch.setattr(shutil, "disk_usage", lambda path: shutil._ntuple_diskusage(10**12, 10**12 - 4096, 4096))
    line = _one_line_error(capsys, *args, "--n-bins", "1000", phrase="more than the 4.0 KiB free (free space on the "
                                                                     f"file system of {tmp_path})")
    assert free > 4096


def test_more_bins_than_modes_is_warned_before_the_computation(capsys, caplog, packing_file, tmp_path):
    n_modes = 2 * (64 - int(read_packing(packing_file).rattler.sum())) - 1
    args = ("dos", packing_file, "--s-min", "1e-9", "--s-max", "10", "--n-bins")
    with caplog.at_level("WARNING", logger="pipeline"):
        code, _, _ = _cli(capsys, *args, n_modes + 1, "--out", tmp_path / "d.nc")
    assert code == 0
    assert [r.getMessage() for r in caplog.records] == [
        f"{n_modes + 1} bins for {n_modes} modes: more bins than modes leaves most of them empty "
        f"(at most {n_modes} bins can hold a mode); use fewer bins"]
    caplog.clear()
    with caplog.at_level("WARNING", logger="pipeline"):
        code, _, _ = _cli(capsys, *args, n_modes, "--out", tmp_path / "e.nc")
    assert code == 0 and caplog.records == []
    from pipeline.dos import dos_dataset

    with pytest.warns(JamrheoWarning, match=f"{n_modes + 1} bins for {n_modes} modes"):  # the library warns too
        dos_dataset(read_packing(packing_file), beta=1.0, s_min=1e-9, s_max=10.0, n_bins=n_modes + 1)


def test_a_study_that_cannot_fit_on_disk_is_refused_before_any_work(capsys, tiny_study, tmp_path, monkeypatch):
    cfg, ref_root, _ = tiny_study
    # the estimate bounds what the study wrote, and counts its finished task files as held
    total, held = study.study_disk(cfg, tmp_path / "empty")
    written = sum(p.stat().st_size for p in (ref_root / "tiny").rglob("*.nc"))
    assert held == 0 and written <= total
    done_total, done_held = study.study_disk(cfg, ref_root)
    tasks = sum(p.stat().st_size for p in (ref_root / "tiny").rglob("*.nc") if p.parent.name in
                ("packing", "response", "modes", "dos"))
    assert done_held == tasks and done_total <= total
    monkeypatch.setenv("JAMRHEO_DISK_LIMIT", "1K")
    (tmp_path / "tiny.toml").write_text(cfg.source)
    _one_line_error(capsys, "run", tmp_path / "tiny.toml", "--results", tmp_path / "results",
                    phrase=f"study 'tiny' needs up to {format_bytes(total)} of disk space in")
    assert not (tmp_path / "results").exists()
    # a finished study needs only room for its merged datasets beyond what it holds
    shutil.copytree(ref_root / "tiny", tmp_path / "copy" / "tiny")
    monkeypatch.setenv("JAMRHEO_DISK_LIMIT", str(done_total - done_held + 1))
    assert study.run_study(cfg, results_root=tmp_path / "copy").skipped == len(plan_tasks(cfg))


# ----------------------------------------------------------------------------- 9. one line, never a traceback
def test_bad_values_and_paths_are_one_line(capsys, packing_file, tmp_path):
    before = _snapshot(tmp_path)
    for command in ("response", "modes"):
        _one_line_error(capsys, command, packing_file, "--beta", "1e300", "--out", tmp_path / "o.nc",
                        phrase="--beta 1e+300 exceeds 1e+12")
    # negative numbers are values, and the physics answers
    _one_line_error(capsys, "pack", "--n", 16, "--pressure", "-1e-3", "--out", tmp_path / "k.nc",
                    phrase="pressure -0.001 is outside 1e-09 <= p <= 0.1")
    _one_line_error(capsys, "response", packing_file, "--beta", "-1e-3", "--out", tmp_path / "o.nc",
                    phrase="argument --beta: must be >= 0")
    _one_line_error(capsys, "pack", "--n", 15, "--pressure", 1e-3, "--out", tmp_path / "k.nc",
                    phrase="must be >= 16")
    assert _snapshot(tmp_path) == before


def test_unwritable_study_directory_is_one_line(capsys, tmp_path):
    (tmp_path / "s.toml").write_text('[study]\nname = "s"\n[ensemble]\nn_particles = 16\npressures = [1e-2]\n'
                                     'packings_per_pressure = 1\n')
    _one_line_error(capsys, "run", tmp_path / "s.toml", "--results", _unwritable(tmp_path), "--no-report",
                    phrase="cannot create the study directory")


@pytest.mark.parametrize("change, phrase", [
    (("pressures = [1e-2]", "pressures = [5.0]"), "key 'ensemble.pressures': pressure 5 is outside"),
    (('name = "s"', 'name = " "'), "key 'study.name': must be a plain directory name"),
])
def test_configs_outside_the_model_are_refused_before_any_work(capsys, tmp_path, change, phrase):
    text = '[study]\nname = "s"\n[ensemble]\nn_particles = 16\npressures = [1e-2]\n'
    (tmp_path / "s.toml").write_text(text.replace(*change))
    _one_line_error(capsys, "run", tmp_path / "s.toml", "--results", tmp_path / "results", phrase=phrase)
    assert not (tmp_path / "results").exists()


# ----------------------------------------------------------------------------- smaller things
def test_text_format_keeps_pressure_seed_and_phi(capsys, packing_file, tmp_path):
    assert _cli(capsys, "convert", packing_file, "--out", tmp_path / "p.txt")[0] == 0
    assert _cli(capsys, "convert", tmp_path / "p.txt", "--out", tmp_path / "back.nc")[0] == 0
    original, back = read_packing(packing_file), read_packing(tmp_path / "back.nc")
    for key in ("pressure", "seed", "phi", "residual", "n_iterations"):
        assert getattr(back, key) == getattr(original, key) is not None
    np.testing.assert_array_equal(back.position, original.position)


def test_maxiter_option_reaches_the_eigensolver(capsys, packing_file, tmp_path, monkeypatch):
    # the lobpcg / shift-invert failure says "raise maxiter": the CLI has the option to do it
    import pipeline.datasets as datasets

    seen = {}
    real = datasets.relaxational_modes

    def spy(system, **kwargs):
        seen.update(kwargs)
        return real(system, **kwargs)

    monkeypatch.setattr(datasets, "relaxational_modes", spy)
    code, _, _ = _cli(capsys, "modes", packing_file, "--k", 4, "--method", "shift-invert", "--maxiter", 321,
                      "--out", tmp_path / "m.nc")
    assert code == 0 and seen["maxiter"] == 321


def test_report_force_is_passed_on(capsys, study_copy, monkeypatch):
    import pipeline.report as report

    _, results, config = study_copy
    seen = []
    monkeypatch.setattr(report, "write_report", lambda *a, **k: seen.append(k["force"]) or Path("r.md"))
    assert _cli(capsys, "report", config, "--results", results)[0] == 0
    assert _cli(capsys, "report", config, "--results", results, "--force")[0] == 0
    assert seen == [False, True]


def test_prestressed_modes_never_enter_modes_nc(tiny_study, study_copy):
    # [nonaffinity] adds pre-stressed modes tasks with the labels of plain ones: they get their own file
    cfg, results, _ = study_copy
    _, ref_root, _ = tiny_study
    with_table = parse_config(cfg.source + "[nonaffinity]\npackings = 1\n", "tiny.toml")
    summary = study.run_study(with_table, results_root=results)
    assert summary.done == 2 and summary.skipped == len(plan_tasks(cfg))  # one per pressure
    _assert_same_datasets(ref_root / "tiny", results / "tiny")  # modes.nc unchanged
    with xr.open_dataset(results / "tiny" / "modes_prestress.nc") as extra, \
            xr.open_dataset(results / "tiny" / "modes.nc") as plain:
        assert extra.attrs["prestress"] == 1 and extra.sizes["packing"] == 1
        stressed = extra["eigenrate"].sel(beta=1.0).isel(packing=0).values
        unstressed = plain["eigenrate"].sel(beta=1.0).isel(packing=0).values
        assert np.all(np.isfinite(stressed)) and not np.allclose(stressed, unstressed)


def test_long_packings_show_progress(capsys, tmp_path, monkeypatch):
    # issue 10: `pack --n 1e7` ran silently; here the threshold is lowered so that N = 64 reports
    import pipeline.cli as cli

    monkeypatch.setattr(cli._PackingProgress, "MIN_N", 16)
    monkeypatch.setattr(cli._PackingProgress, "EVERY", 0.0)
    code, _, lines = _cli(capsys, "pack", "--n", 64, "--pressure", 1e-3, "--seed", 2, "--out", tmp_path / "k.nc")
    assert code == 0 and lines
    stages = [line.split(": ", 1)[1].split(",")[0] for line in lines]
    assert set(stages) <= {"decompress", "settle", "newton"} and "newton" in stages
    steps = [int(line.split(" FIRE steps")[0].rsplit(" ", 1)[1]) for line in lines]
    assert steps == sorted(steps) and steps[-1] == read_packing(tmp_path / "k.nc").n_iterations
    assert all("residual" in line and "min left" in line for line in lines if " 0 FIRE steps" not in line)
    assert all("Newton iteration" in line for line, stage in zip(lines, stages) if stage == "newton")
