"""Tests of the command line (``python -m pipeline``), run as a user would: in a subprocess.

Each subprocess pays the Python (and, for pack/info, Numba) start-up, so these
tests are few and use tiny packings; the library itself is tested elsewhere.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.cli import build_parser
from pipeline.modes import MODES_METHODS
from pipeline.response import RESPONSE_METHODS

SUBCOMMANDS = ["pack", "info", "convert", "response", "modes"]


def _run(*args, cwd=None, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "pipeline", *map(str, args)],
        capture_output=True, text=True, cwd=cwd, timeout=timeout,
    )


def _assert_one_line_error(result):
    assert result.returncode != 0, result.stdout
    assert "Traceback" not in result.stderr, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "error" in lines[0]
    return lines[0]


@pytest.mark.slow  # CLI subprocesses
@pytest.mark.parametrize("command", [None, *SUBCOMMANDS])
def test_help_works_for_every_subcommand(command):
    result = _run(*([command] if command else []), "--help")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("usage: python -m pipeline")
    assert result.stderr == ""
    if command is None:
        for sub in SUBCOMMANDS:
            assert sub in result.stdout


@pytest.mark.slow  # CLI subprocesses
def test_console_script_usage_says_jamrheo(tmp_path):
    script = shutil.which("jamrheo", path=str(Path(sys.executable).parent))
    if script is None:
        pytest.skip("the jamrheo console script is not installed beside this Python")
    result = subprocess.run([script, "modes", "--help"], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("usage: jamrheo modes")
    bad = subprocess.run([script, "pack", "--n", "0", "--pressure", "1e-3", "--out", "x.nc"],
                         capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert _assert_one_line_error(bad).startswith("jamrheo pack: error: argument --n")


def _choices(parser, command, option):
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    return next(a for a in sub._actions if option in a.option_strings).choices


def test_method_choices_are_the_solvers():
    parser = build_parser("python -m pipeline")
    assert set(_choices(parser, "response", "--method")) == set(RESPONSE_METHODS)
    assert set(_choices(parser, "modes", "--method")) == set(MODES_METHODS)


def _info_values(stdout: str) -> dict:
    """``key  value`` lines of ``info``/``pack`` output as a dict of strings."""
    values = {}
    for line in stdout.splitlines()[1:]:
        parts = line.split(None, 1)
        if len(parts) == 2:
            values[parts[0]] = parts[1].strip()
    return values


def _number(values: dict, *patterns) -> float:
    """The value of the first key matching one of ``patterns`` (regexes, case-insensitive)."""
    for pattern in patterns:
        for key, value in values.items():
            if re.fullmatch(pattern, key, flags=re.IGNORECASE):
                return float(value.split()[0])
    raise AssertionError(f"none of {patterns} in {sorted(values)}")


@pytest.mark.slow  # CLI subprocesses
def test_pack_info_convert_info(tmp_path):
    made = _run("pack", "--n", 64, "--pressure", 1e-3, "--seed", 1, "--out", "f.nc", cwd=tmp_path)
    assert made.returncode == 0, made.stderr
    assert (tmp_path / "f.nc").is_file()

    info = _run("info", "f.nc", cwd=tmp_path)
    assert info.returncode == 0, info.stderr
    values = _info_values(info.stdout)
    n = _number(values, r"n", r"n_particles")
    rattlers = _number(values, r"n_rattlers", r"rattlers")
    phi = _number(values, r"phi")
    p = _number(values, r"p", r"pressure")
    z = _number(values, r"z")
    dz = _number(values, r"delta_z", r"dz")
    residual = _number(values, r"residual.*")
    assert n == 64
    assert 0 <= rattlers < 64
    assert 0.8 < phi < 0.9
    assert abs(p - 1e-3) <= 0.01 * 1e-3  # within 1% of the target
    assert z > 4 and dz == pytest.approx(z - 4, abs=1e-5)
    assert 0 <= residual < 1e-6

    converted = _run("convert", "f.nc", "--out", "f.txt", cwd=tmp_path)
    assert converted.returncode == 0, converted.stderr
    assert (tmp_path / "f.txt").read_text().startswith("# box_length ")
    info_text = _run("info", "f.txt", cwd=tmp_path)
    assert info_text.returncode == 0, info_text.stderr
    values_text = _info_values(info_text.stdout)
    # same positions and radii, so every recomputed number agrees (only the file name differs)
    assert values_text == values


@pytest.mark.slow  # CLI subprocesses
@pytest.mark.parametrize(
    "args, phrase",
    [
        (["pack", "--n", 64, "--pressure", "-1e-3", "--out", "x.nc"], "pressure -0.001 is outside 1e-09 <= p"),
        (["pack", "--n", 64, "--pressure", "5", "--out", "x.nc"], "the range in which the harmonic soft-disk model"),
        (["pack", "--n", 64, "--pressure", "nan", "--out", "x.nc"], "not a finite number"),
        (["pack", "--n", 64, "--pressure", "inf", "--out", "x.nc"], "not a finite number"),
        (["pack", "--n", 64, "--pressure", "1e-3", "--polydispersity=-inf",
          "--distribution", "polydisperse", "--out", "x.nc"], "not a finite number"),
        (["pack", "--n", 15, "--pressure", 1e-3, "--out", "x.nc"], "argument --n: must be >= 16, got 15"),
        (["pack", "--n", "64.5", "--pressure", 1e-3, "--out", "x.nc"], "argument --n: not an integer"),
        (["info", "missing.nc"], "missing.nc: no such file"),
        (["info", "bad.txt"], "bad.txt, line 3: negative or zero radius"),
        (["convert", "bad.txt", "--out", "y.nc"], "bad.txt, line 3"),
        (["info", "coincident.txt"], "coincident.txt: disks 0 and 1 sit at the same position"),
    ],
    ids=["negative-pressure", "pressure-out-of-model", "nan-pressure", "inf-pressure", "inf-polydispersity",
         "n15", "n-not-integer",
         "missing-file", "bad-file", "convert-bad-file", "coincident-disks"],
)
def test_bad_input_is_one_line_error(tmp_path, args, phrase):
    (tmp_path / "bad.txt").write_text("# box_length 5\n1 1 0.5\n2 2 -0.5\n")
    (tmp_path / "coincident.txt").write_text("# box_length 10\n1 1 0.5\n1 1 0.5\n5 5 0.5\n")
    result = _run(*args, cwd=tmp_path)
    line = _assert_one_line_error(result)
    assert phrase in line
    assert not (tmp_path / "x.nc").exists() and not (tmp_path / "y.nc").exists()


@pytest.mark.slow  # CLI subprocesses
def test_report_of_a_finite_size_study_looks_for_each_size_dir(tmp_path):
    cfg = tmp_path / "fs.toml"
    cfg.write_text('[study]\nname = "fs"\n[ensemble]\nn_particles = [32, 64]\npressures = [1e-2]\n'
                   'packings_per_pressure = 1\n')
    line = _assert_one_line_error(_run("report", cfg, "--results", tmp_path / "res", cwd=tmp_path))
    assert "fs/N<n>/" in line and "has no datasets" in line
    # a size dir with a damaged dataset is found there (not reported as 'no datasets')
    (tmp_path / "res" / "fs" / "N64").mkdir(parents=True)
    (tmp_path / "res" / "fs" / "N64" / "gstar.nc").write_bytes(b"not a netCDF file")
    line = _assert_one_line_error(_run("report", cfg, "--results", tmp_path / "res", cwd=tmp_path))
    assert "N64/gstar.nc is corrupt" in line


# --------------------------------------------------------------------------- the contact law (issue 26)
def test_pack_with_a_hertzian_exponent_and_info_name_the_law(tmp_path, capsys):
    """``pack --contact-exponent 2.5`` (in-process main()) writes a packing whose meta says 2.5; info prints it."""
    from pipeline.cli import main
    from pipeline.packing import check_force_balance, contact_exponent_of
    from pipeline.packing_io import read_packing

    out = tmp_path / "h.nc"
    assert main(["pack", "--n", "32", "--pressure", "1e-2", "--seed", "3", "--contact-exponent", "2.5",
                 "--out", str(out)]) == 0
    packing = read_packing(out)
    assert packing.meta["contact_exponent"] == 2.5 and contact_exponent_of(packing) == 2.5
    check_force_balance(packing)  # under the Hertzian law
    assert _info_values(capsys.readouterr().out)["contact_exponent"] == "2.5 (Hertzian)"
    assert main(["info", str(out)]) == 0
    values = _info_values(capsys.readouterr().out)
    assert values["contact_exponent"] == "2.5 (Hertzian)" and _number(values, r"residual") < 1e-8
    # a harmonic packing (no exponent given) records none and says so
    plain = tmp_path / "p.txt"
    assert main(["pack", "--n", "32", "--pressure", "1e-2", "--seed", "3", "--out", str(plain)]) == 0
    assert "contact_exponent" not in plain.read_text()
    assert _info_values(capsys.readouterr().out)["contact_exponent"] == "2 (harmonic)"


@pytest.mark.parametrize("value", ["5", "1", "-2.5"])
def test_pack_refuses_a_contact_exponent_outside_one_to_four_in_one_line(tmp_path, capsys, value):
    from pipeline.cli import main

    assert main(["pack", "--n", "32", "--pressure", "1e-2", "--contact-exponent", value,
                 "--out", str(tmp_path / "x.nc")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pack: error: contact_exponent must be a number in (1, 4]" in err[0], err
    assert not (tmp_path / "x.nc").exists()
