"""Every planned task's parameters are exactly what its executor accepts, and keys follow the size distribution.

From mutation testing of pipeline/tasks.py: a misspelt parameter of the
pre-stressed modes tasks ([nonaffinity]) or of a polydisperse packing went
unnoticed because no test runs those studies.
"""

import inspect

from pipeline.config import parse_config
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
