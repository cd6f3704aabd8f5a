"""How long the test suite takes: the slowest tests, and the fast and slow tiers, into results/benchmarks/tests.txt.

Runs the whole suite once in this process (``python -m pytest`` with the pyproject settings, one BLAS
thread), records every test's setup + call + teardown time and whether it is marked ``slow``, and
writes the totals of each tier, the load before and after, and the slowest tests. ``--fast`` also
times the fast tier alone (``pytest --fast``) in a second run. The machine is shared: the load says how
far the times are inflated; compare tests with each other within one file, not across files.

    python benchmarks/test_durations.py [--fast] [--top 40] [--out results/benchmarks/tests.txt] [PYTEST ARGS]
"""

from __future__ import annotations

import argparse
import collections
import datetime
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class _Recorder:
    """A pytest plugin that sums each test's phase durations and notes its ``slow`` marker."""

    def __init__(self):
        self.durations: dict[str, float] = collections.defaultdict(float)
        self.slow: dict[str, bool] = {}
        self.outcome: dict[str, str] = {}

    def pytest_runtest_logreport(self, report):
        self.durations[report.nodeid] += report.duration
        self.slow[report.nodeid] = "slow" in report.keywords
        worst = ("passed", "skipped", "failed")  # a test's outcome is its worst phase's
        old = self.outcome.get(report.nodeid, "passed")
        new = "xfailed" if hasattr(report, "wasxfail") else report.outcome
        self.outcome[report.nodeid] = max(old, new, key=lambda o: worst.index(o) if o in worst else 1)

    @property
    def outcomes(self) -> dict[str, int]:
        """How many tests passed, failed, were skipped or xfailed."""
        return dict(collections.Counter(self.outcome.values()))


def _run(args: list[str]) -> tuple[_Recorder, float, float, int]:
    import pytest

    recorder = _Recorder()
    wall, cpu = time.perf_counter(), time.process_time()
    code = pytest.main(["-q", "-p", "no:cacheprovider", *args], plugins=[recorder])
    return recorder, time.perf_counter() - wall, time.process_time() - cpu, int(code)


def _name(nodeid: str) -> str:
    """A test id on one line (parametrised ids may hold newlines), at most 150 characters."""
    text = nodeid.replace("\n", "\\n")
    return text if len(text) <= 150 else text[:147] + "..."


def _load() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def _git() -> str:
    def git(*a):
        return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    dirty = git("status", "--porcelain", "--untracked-files=no")
    return git("rev-parse", "--short=12", "HEAD") + (" (with uncommitted changes)" if dirty else "")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fast", action="store_true", help="also time the fast tier alone (pytest --fast)")
    parser.add_argument("--top", type=int, default=40, help="how many of the slowest tests to list")
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "benchmarks" / "tests.txt")
    args, pytest_args = parser.parse_known_args(argv)  # anything else goes to pytest (a file, -k ...)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.chdir(ROOT)

    started, load_start = datetime.datetime.now(datetime.timezone.utc), _load()
    full, wall, cpu, code = _run(pytest_args)
    load_full = _load()
    fast = None
    if args.fast:
        fast = _run(["--fast", *pytest_args])
    load_end = _load()

    tiers = {tier: [d for n, d in full.durations.items() if full.slow.get(n) is (tier == "slow")]
             for tier in ("slow", "fast")}
    lines = [
        "# The test suite's durations (benchmarks/test_durations.py)",
        f"# run {started.isoformat(timespec='seconds')} at commit {_git()}, python {sys.version.split()[0]}, "
        f"OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}, {os.cpu_count()} cores shared with other work",
        f"# load average (1, 5, 15 min): start {load_start}; after the full suite {load_full}; end {load_end}",
        "",
        f"full suite (python -m pytest): {len(full.durations)} tests, exit status {code}, "
        f"{full.outcomes}; wall {wall:.0f} s, CPU of this process {cpu:.0f} s "
        "(the CLI tests' subprocesses not included)",
    ]
    for tier, durations in tiers.items():
        lines.append(f"  {tier} tier: {len(durations)} tests, their setup + call + teardown sum to "
                     f"{sum(durations):.0f} s")
    lines.append(f"  collection, doctest import and the rest: {wall - sum(full.durations.values()):.0f} s")
    if fast is not None:
        rec, fwall, fcpu, fcode = fast
        lines.append(f"fast tier alone (python -m pytest --fast): {len(rec.durations)} tests, exit status {fcode}, "
                     f"wall {fwall:.0f} s, CPU {fcpu:.0f} s")
    lines += ["", f"the {args.top} slowest tests (setup + call + teardown; a session fixture's cost falls on the "
                  "first test that uses it):", ""]
    ranked = sorted(full.durations.items(), key=lambda kv: -kv[1])[: args.top]
    lines += [f"{d:8.2f} s  {'slow' if full.slow.get(n) else 'fast'}  {_name(n)}" for n, d in ranked]
    fast_ranked = [(n, d) for n, d in sorted(full.durations.items(), key=lambda kv: -kv[1]) if not full.slow.get(n)]
    lines += ["", "the 15 slowest tests of the fast tier:", ""]
    lines += [f"{d:8.2f} s  {_name(n)}" for n, d in fast_ranked[:15]]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines[:12]))
    return code


if __name__ == "__main__":
    sys.exit(main())
