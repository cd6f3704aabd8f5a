"""Every planned task's parameters are exactly what its executor accepts, and keys follow the size distribution.

From mutation testing of pipeline/tasks.py: a misspelt parameter of the
pre-stressed modes tasks ([nonaffinity]) or of a polydisperse packing went
unnoticed because no test runs those studies.
"""

import inspect
from pathlib import Path

import netCDF4
import pytest

from pipeline.config import load_config, parse_config
from pipeline.datasets import modes_dataset, response_dataset
from pipeline.jamming import make_packing
from pipeline.tasks import plan_tasks

CONFIG = """
[study]
name = "params"
[ensemble]
n_particles = 64
distribution = "{distribution}"
polydispersity = {w}
pressures = [1e-2, 1e-3]
packings_per_pressure = 2
[response]
betas = [1.0]
[nonaffinity]
prestress = true
packings = 1
"""


def _plan(distribution="polydisperse", w=0.2):
    return plan_tasks(parse_config(CONFIG.format(distribution=distribution, w=w), "params.toml"))


def test_every_task_binds_to_its_executor():
    """The call of pipeline.study.execute_task, with the planned parameters, binds to the function it calls."""
    tasks = _plan()
    assert {t.kind for t in tasks} == {"packing", "response", "modes"}
    assert any(t.kind == "modes" and t.params.get("prestress") for t in tasks)  # the [nonaffinity] tasks
    for t in tasks:
        kwargs = dict(t.params)
        if t.kind == "packing":
            inspect.signature(make_packing).bind(kwargs.pop("n"), kwargs.pop("pressure"), **kwargs)
        elif t.kind == "response":
            inspect.signature(response_dataset).bind(None, **kwargs)
        else:
            count = kwargs.pop("count")
            inspect.signature(modes_dataset).bind(None, k=count or None, **kwargs)


def test_packing_keys_follow_polydispersity_only_when_polydisperse():
    def keys(tasks):
        return {t.key for t in tasks if t.kind == "packing"}

    assert keys(_plan("polydisperse", 0.2)).isdisjoint(keys(_plan("polydisperse", 0.3)))
    assert keys(_plan("bidisperse", 0.2)) == keys(_plan("bidisperse", 0.3))  # the width means nothing there
    assert all("polydispersity" not in t.params for t in _plan("bidisperse") if t.kind == "packing")


# ----------------------------------------------------------------------------- the contact law (issue 26)
REPO = Path(__file__).resolve().parent.parent

HERTZ_CONFIG = """
[study]
name = "params"
[ensemble]
n_particles = {n}
pressures = [1e-2, 1e-3]
packings_per_pressure = 2
{alpha}
[response]
betas = [1.0, 0.1]
[beta_sweep]
pressure = 1e-3
packings = 1
betas = [1e-2]
[modes]
dense_limit = 64
"""
#: the pre-stressed modes of Fig. 6, where every packing has modes (not with dos tasks at N = 128)
NONAFFINITY = "[nonaffinity]\nprestress = true\npackings = 1\n"


def _keys(alpha_line="", n="64"):
    text = HERTZ_CONFIG.format(alpha=alpha_line, n=n) + (NONAFFINITY if n == "64" else "")
    tasks = plan_tasks(parse_config(text, "params.toml"))
    return [(t.kind, t.key, t.subdir, tuple(sorted(t.labels.items()))) for t in tasks], tasks


@pytest.mark.parametrize("n", ["64", "[32, 128]"])  # modes tasks; a finite-size study with dos tasks at N = 128
def test_an_explicit_harmonic_exponent_leaves_every_task_key_as_it_was(n):
    plain, tasks = _keys(n=n)
    assert {t.kind for t in tasks} == ({"packing", "response", "modes", "no_sliding"} if n == "64"
                                       else {"packing", "response", "modes", "dos", "no_sliding"})
    assert _keys("contact_exponent = 2.0", n)[0] == plain
    assert _keys("contact_exponent = 2", n)[0] == plain
    assert all("contact_exponent" not in t.params for t in tasks)


@pytest.mark.parametrize("n", ["64", "[32, 128]"])
def test_a_hertzian_exponent_changes_the_packing_keys_and_those_of_their_dependents(n):
    plain, harmonic = _keys(n=n)
    _, hertz = _keys("contact_exponent = 2.5", n)
    assert [(t.kind, t.subdir, t.labels) for t in hertz] == [(t.kind, t.subdir, t.labels) for t in harmonic]
    assert {t.key for t in hertz}.isdisjoint({t.key for t in harmonic})     # every task: its packing changed
    for h, t in zip(hertz, harmonic):
        if h.kind == "packing":
            assert h.params == {**t.params, "contact_exponent": 2.5}
            inspect.signature(make_packing).bind(h.params["n"], h.params["pressure"],
                                                 **{k: v for k, v in h.params.items() if k not in ("n", "pressure")})
        else:
            assert h.params == t.params and h.deps != t.deps                # the same task of another packing


def test_the_committed_sample_packings_keep_their_task_keys():
    """The finite-size study's sample packings (results/finite_size/packings_sample) are still of its plan."""
    samples = sorted((REPO / "results" / "finite_size" / "packings_sample").glob("*.nc"))
    if not samples:
        pytest.skip("no committed sample packings of configs/finite_size.toml")
    keys = {t.key for t in plan_tasks(load_config(REPO / "configs" / "finite_size.toml")) if t.kind == "packing"}
    for path in samples:
        with netCDF4.Dataset(path) as nc:
            assert nc.getncattr("meta_task_key") in keys, path.name
