"""Commands that run no kernel import no Numba (issue 25): info, convert, response and modes below 4096 disks.

One fresh interpreter runs the commands through :func:`pipeline.cli.main` and
reports whether ``numba`` or any ``kernels`` module was imported; the numpy
paths it relies on are checked against the kernels bit for bit in
tests/test_packing.py, tests/test_matrices.py and tests/test_linalg.py.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from pipeline.packing_io import write_packing

SCRIPT = """
import json, sys
from pipeline.cli import main
rcs = {}
for name, argv in json.loads(sys.argv[1]):
    rcs[name] = main(argv)
loaded = sorted(m for m in sys.modules if m == "numba" or m.startswith("numba.") or m.startswith("kernels"))
print(json.dumps({"rcs": rcs, "loaded": loaded}))
"""


@pytest.mark.slow  # fast tier under 60 s (#21 item 6): among its slowest
def test_commands_without_kernels_import_no_numba(packing_factory, tmp_path):
    path = tmp_path / "p.nc"
    write_packing(packing_factory(64, 1e-2, seed=1), path)
    commands = [("info", ["info", str(path)]),
                ("convert", ["convert", str(path), "--out", str(tmp_path / "p.xyz")]),
                ("response", ["response", str(path), "--out", str(tmp_path / "r.nc"), "--n-omega", "8"]),
                ("modes", ["modes", str(path), "--out", str(tmp_path / "m.nc")])]
    out = subprocess.run([sys.executable, "-c", SCRIPT, json.dumps(commands)], capture_output=True, text=True,
                         check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["rcs"] == {name: 0 for name, _ in commands}
    assert result["loaded"] == [], result["loaded"]
    assert (tmp_path / "r.nc").exists() and (tmp_path / "m.nc").exists() and (tmp_path / "p.xyz").exists()
