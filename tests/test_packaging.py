"""The wheel: every module of the source tree is in it, nothing else is, and the default config is.

A non-editable install once failed with ``ImportError: cannot import name 'analysis' from 'pipeline'``
because the wheel left out the ``pipeline/analysis/`` subpackage (issue 20). This builds the wheel
from a copy of the working tree (so that a new subpackage not yet committed is checked too, and the
repository gets no ``build/`` or ``*.egg-info``) and lists it against the tree.

The build runs without build isolation, on the setuptools of the test environment (the ``test``
extra requires the version ``[build-system]`` asks for), so it needs no network.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "kernels")
#: what the copy leaves out: environments, build products and data (results are not packages anyway)
IGNORED = shutil.ignore_patterns(".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", "_build",
                                 ".pytest_cache", ".hypothesis", "*.nc", "*.png", "*.json", "*.jsonl")


def source_modules() -> set[str]:
    """Every ``.py`` file under the packages of the source tree, as a wheel path."""
    return {p.relative_to(ROOT).as_posix() for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
            if "__pycache__" not in p.parts}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    tree = tmp / "tree"
    shutil.copytree(ROOT, tree, symlinks=True, ignore=IGNORED)
    out = tmp / "dist"
    run = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                          "--disable-pip-version-check", "-q", "-w", str(out), str(tree)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    (path,) = out.glob("jamrheo-*.whl")
    return path


@pytest.mark.slow  # builds the wheel (pip in a subprocess)
def test_wheel_holds_every_module_of_the_source_tree_and_nothing_else(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {n for n in names if n.endswith(".py")}
    expected = source_modules()
    assert "pipeline/analysis/__init__.py" in expected  # the subpackage that was once left out
    assert expected - modules == set(), "modules of the source tree missing from the wheel"
    assert modules - expected == set(), "modules in the wheel that are not in the source tree"
    # only the two packages and the metadata: no tests, benchmarks, results, notebooks or configs
    tops = {n.split("/", 1)[0] for n in names}
    dist_info = {t for t in tops if t.endswith(".dist-info")}
    assert tops - dist_info == set(PACKAGES), tops
    assert not any(part in ("tests", "benchmarks", "results", "notebooks", "docs")
                   for n in names for part in n.split("/")[:-1]), sorted(names)


@pytest.mark.slow  # builds the wheel (pip in a subprocess)
def test_wheel_carries_the_default_config_licence_and_console_script(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        # pipeline/quick.toml is a symbolic link in the tree: the wheel holds its content
        assert z.read("pipeline/quick.toml") == (ROOT / "configs" / "quick.toml").read_bytes()
        tomllib.loads(z.read("pipeline/quick.toml").decode())
        (dist_info,) = {n.split("/", 1)[0] for n in names if n.split("/", 1)[0].endswith(".dist-info")}
        assert any(n.startswith(f"{dist_info}/") and n.rsplit("/", 1)[-1] == "LICENSE" for n in names), names
        entry_points = z.read(f"{dist_info}/entry_points.txt").decode()
        metadata = z.read(f"{dist_info}/METADATA").decode()
    assert "jamrheo = pipeline.cli:main" in entry_points
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert f"\nVersion: {version}\n" in metadata
    assert "License-Expression: BSD-3-Clause" in metadata


def _git(*args, cwd=ROOT):
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True).stdout.strip()


def test_version_names_the_commit_of_a_checkout(capsys):
    from pipeline import version as version_module
    from pipeline.cli import main

    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    # the commit is asked once per process (later commits are not its code): HEAD may have moved
    # since an earlier test of this session asked, so ask afresh
    version_module.git_commit.cache_clear()
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    line = capsys.readouterr().out.strip()
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no"))
    changes = ", with uncommitted changes" if dirty else ""
    head = _git("rev-parse", "HEAD")
    assert line in (f"jamrheo {version} (development build: git {head[:12]}{changes})",
                    f"jamrheo {version} (release: git tag v{version}, {head[:12]})"), line


def test_version_of_a_package_inside_another_repository_is_not_that_repository_s(tmp_path):
    # a wheel installed into a virtual environment inside some git repository: its commit is not the code's
    repo = tmp_path / "repo"
    site = repo / "venv" / "site-packages" / "pipeline"
    site.mkdir(parents=True)
    shutil.copy(ROOT / "pipeline" / "version.py", site / "version.py")
    _git("init", "-q", cwd=repo)
    _git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "--allow-empty", "-m", "x", cwd=repo)
    code = ("import importlib.util, sys; spec = importlib.util.spec_from_file_location('v', sys.argv[1]); "
            "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m); "
            "print(m.git_commit(), m.describe())")
    out = subprocess.run([sys.executable, "-c", code, str(site / "version.py")], capture_output=True, text=True,
                         check=True).stdout
    assert out.startswith("None jamrheo ") and "(release: installed package, not a git checkout)" in out, out
