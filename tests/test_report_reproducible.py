"""Reproducible bytes (issue 20): the same data and code give the same summary bytes on another CPU.

OpenBLAS chooses its kernels per processor (with or without FMA, other blocking), so any BLAS call in
an analysis makes the last digits depend on the machine. ``OPENBLAS_CORETYPE=Prescott`` forces the
oldest x86-64 kernels: the analyses run in a subprocess under it, and in one with the default kernels
and another BLAS thread count, must print the same bytes.
"""

import os
import subprocess
import sys

import pytest

SCRIPT = r"""
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
from tests.synthetic import make_gstar, make_modes, sample_rates
from pipeline import analysis as an
from pipeline.analysis.relaxation import prony_series

rng = np.random.default_rng(3)
g = make_gstar(rng, noise=0.03)
out = {"collapse": an.collapse_exponents(g, n_bootstrap=4, seed=1).lambda_.as_dict(),
       "quasistatic": an.quasistatic_scaling(g).mu.as_dict(),
       "delta_z": an.delta_z_scaling(g, n_bootstrap=8).exponent.as_dict()}
x = np.logspace(-3, 0, 40)
y = 2 * x ** 0.37 * (1 + 0.01 * rng.standard_normal(40))
out["power_law"] = an.fit_power_law(x, y, 0.01 * y).exponent.as_dict()
s = np.sort(rng.uniform(1e-4, 1, 300))
pr = prony_series(s, np.exp(rng.standard_normal(300)), volume=3.0)
out["prony"] = [float(pr.G_e), float(np.sum(pr.moduli)), float(np.sum(pr.rates))]
print(json.dumps(out, sort_keys=True))
"""


def _run(env_extra):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OPENBLAS", "OMP_NUM"))}
    env.update(env_extra)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    res = subprocess.run([sys.executable, "-c", SCRIPT, root], env=env, capture_output=True, text=True,
                         cwd=root, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    return res.stdout


@pytest.mark.slow  # subprocesses
@pytest.mark.skipif(sys.platform != "linux", reason="OPENBLAS_CORETYPE is an x86-64 Linux OpenBLAS setting")
def test_analyses_give_the_same_bytes_with_other_blas_kernels_and_threads():
    a = _run({"OMP_NUM_THREADS": "1"})
    b = _run({"OMP_NUM_THREADS": "2", "OPENBLAS_CORETYPE": "Prescott"})
    assert a == b
    assert '"collapse"' in a
