"""Planning a study: task order, content keys, seeds, task files."""

import dataclasses
import warnings

import numpy as np
import pytest
import xarray as xr

from pipeline.config import parse_config
from pipeline.errors import JamrheoWarning
from pipeline.packing_io import write_packing
from pipeline.storage import write_dataset
from pipeline.tasks import KINDS, Task, packing_seed, plan_tasks, study_dir, task_file_is_valid

CONFIG = """
[study]
name = "plan"
[ensemble]
n_particles = 64
pressures = [1e-2, 1e-3]
packings_per_pressure = 3
seed = 5
[response]
betas = [1.0, 0.1]
n_omega = 10
[beta_sweep]
pressure = 1e-3
packings = 2
betas = [1.0, 1e-2]
"""


def _keys(tasks, kind):
    return {tuple(t.labels.items()): t.key for t in tasks if t.kind == kind}


def test_plan_order_and_counts():
    tasks = plan_tasks(parse_config(CONFIG))
    kinds = [t.kind for t in tasks]
    n_pack = 2 * 3
    assert kinds[:n_pack] == ["packing"] * n_pack and "packing" not in kinds[n_pack:]
    assert set(kinds) == set(KINDS) - {"dos"}  # modes are computed here, so no dos tasks
    # the packing index varies slowest: a run stopped part-way is a balanced ensemble
    assert [t.labels["packing"] for t in tasks[:n_pack]] == [0, 0, 1, 1, 2, 2]
    packings = [t.labels["packing"] for t in tasks[n_pack:]]
    assert packings == sorted(packings)
    # two betas everywhere, plus the sweep's extra beta on the first two packings at p = 1e-3
    n_response = n_pack * 2 + 2
    assert kinds.count("response") == kinds.count("modes") == n_response
    swept = {(t.labels["pressure"], t.labels["packing"]) for t in tasks if t.labels.get("beta") == 1e-2}
    assert swept == {(1e-3, 0), (1e-3, 1)}
    # every dependent reads a packing of the plan, with the same pressure and index
    by_key = {t.key: t for t in tasks}
    for t in tasks[n_pack:]:
        (dep,) = t.deps
        assert by_key[dep].kind == "packing"
        assert {k: by_key[dep].labels[k] for k in ("pressure", "packing")} == \
            {k: t.labels[k] for k in ("pressure", "packing")}
    assert len(by_key) == len(tasks)  # keys are unique


def test_plan_is_deterministic_and_keys_follow_their_parameters():
    cfg = parse_config(CONFIG)
    assert plan_tasks(cfg) == plan_tasks(parse_config(CONFIG))
    # changing a response parameter changes the response keys only
    other = plan_tasks(parse_config(CONFIG.replace("n_omega = 10", "n_omega = 12")))
    base = plan_tasks(cfg)
    assert _keys(other, "packing") == _keys(base, "packing")
    assert _keys(other, "modes") == _keys(base, "modes")
    assert set(_keys(other, "response").values()).isdisjoint(_keys(base, "response").values())
    # changing the base seed changes every key (all depend on the packings)
    reseeded = plan_tasks(parse_config(CONFIG.replace("seed = 5", "seed = 6")))
    assert {t.key for t in reseeded}.isdisjoint({t.key for t in base})


def test_adding_a_pressure_or_packings_keeps_existing_tasks():
    base = plan_tasks(parse_config(CONFIG))
    more = plan_tasks(parse_config(CONFIG.replace("pressures = [1e-2, 1e-3]", "pressures = [1e-2, 1e-3, 1e-4]")
                                   .replace("packings_per_pressure = 3", "packings_per_pressure = 4")))
    assert {t.key for t in base} < {t.key for t in more}


def test_packing_seed():
    assert packing_seed(0, 1e-3, 0) == packing_seed(0, 1e-3, 0)
    seeds = {packing_seed(base, p, k) for base in (0, 1) for p in (1e-2, 1e-3) for k in range(5)}
    assert len(seeds) == 20
    assert all(0 <= s < 2**32 for s in seeds)


def test_task_relpath_describe_and_study_dir(tmp_path):
    task = Task(kind="modes", params={}, key="abc", labels={"pressure": 0.01, "packing": 2, "beta": 1.0},
                deps=("pk",))
    assert task.relpath == "modes/abc.nc" and task.dep_relpaths == ("packing/pk.nc",)
    placed = dataclasses.replace(task, subdir="N64")
    assert placed.relpath == "N64/modes/abc.nc" and placed.dep_relpaths == ("N64/packing/pk.nc",)
    assert task.describe() == "modes pressure=0.01 packing=2 beta=1.0"
    assert study_dir(parse_config(CONFIG), tmp_path) == tmp_path / "plan"


def _task_file(path, key):
    ds = xr.Dataset({"x": ("i", np.arange(3.0), {"units": "1", "long_name": "x"})}, attrs={"task_key": key})
    write_dataset(ds, path)
    return path


def test_task_file_is_valid(tmp_path):
    path = _task_file(tmp_path / "response" / "k1.nc", "k1")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert task_file_is_valid(path, "k1")
        assert not task_file_is_valid(tmp_path / "response" / "absent.nc", "k1")
    with pytest.warns(JamrheoWarning, match="does not belong to task k2"):
        assert not task_file_is_valid(path, "k2")
    path.write_bytes(path.read_bytes()[:200])
    with pytest.warns(JamrheoWarning, match="corrupt or partial"):
        assert not task_file_is_valid(path, "k1")


def test_packing_task_file_is_valid(tmp_path, packing_factory):
    # packing files store the key as the meta entry `task_key` (netCDF attribute `meta_task_key`)
    cached = packing_factory(32, 1e-2, seed=0)
    write_packing(dataclasses.replace(cached, meta={**cached.meta, "task_key": "pk"}), tmp_path / "p.nc")
    assert task_file_is_valid(tmp_path / "p.nc", "pk")
    with pytest.warns(JamrheoWarning, match="does not belong"):
        assert not task_file_is_valid(tmp_path / "p.nc", "other")


def test_task_file_with_changed_data_is_recomputed(tmp_path):
    # bytes flipped in the middle of a finished file: it still opens, the checksum catches it
    path = tmp_path / "k1.nc"
    ds = xr.Dataset({"x": ("i", np.arange(1.0, 501.0), {"units": "1", "long_name": "x"})}, attrs={"task_key": "k1"})
    write_dataset(ds, path, encoding={"x": {"zlib": False, "shuffle": False}})
    assert task_file_is_valid(path, "k1")
    blob = bytearray(path.read_bytes())
    at = blob.find(np.float64(250.0).tobytes())
    blob[at + 6] ^= 0x10
    path.write_bytes(bytes(blob))
    with pytest.warns(JamrheoWarning, match="do not match their checksum"):
        assert not task_file_is_valid(path, "k1")
    # wherever a byte of a (compressed) task file is flipped, the file is either reported
    # invalid or still reads back exactly the data written (most of a small HDF5 file is
    # reserved space): never silently different
    write_dataset(ds, path)
    original = path.read_bytes()
    silent = 0
    for at in range(0, len(original), max(1, len(original) // 150)):
        blob = bytearray(original)
        blob[at] ^= 0x5A
        path.write_bytes(bytes(blob))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", JamrheoWarning)
            valid = task_file_is_valid(path, "k1")
        if valid:
            with xr.open_dataset(path) as back:
                np.testing.assert_array_equal(back["x"].values, ds["x"].values)
                assert back.attrs["task_key"] == "k1"
            silent += 1
    assert silent < len(range(0, len(original), max(1, len(original) // 150)))  # some flips are caught


def test_nonaffinity_table_adds_prestressed_modes_tasks():
    base = plan_tasks(parse_config(CONFIG))
    extra = plan_tasks(parse_config(CONFIG + "[nonaffinity]\npackings = 2\n"))
    added = [t for t in extra if t.key not in {b.key for b in base}]
    # one pre-stressed beta = 1 modes task on each of the first two packings of both pressures
    assert sorted((t.labels["pressure"], t.labels["packing"]) for t in added) == \
        [(1e-3, 0), (1e-3, 1), (1e-2, 0), (1e-2, 1)]
    assert all(t.kind == "modes" and t.params["prestress"] and t.labels["prestress"]
               and t.params["beta"] == 1.0 for t in added)
    by_key = {t.key: t for t in extra}
    for t in added:  # the pre-stressed task reads the same packing as the plain beta = 1 one
        plain = [u for u in base if u.kind == "modes" and u.labels == {k: v for k, v in t.labels.items()
                                                                      if k != "prestress"}]
        assert len(plain) == 1 and plain[0].deps == t.deps and plain[0].key != t.key
        assert by_key[t.deps[0]].kind == "packing"
    # nothing is added when the response (and so every modes task) is already pre-stressed
    stressed = CONFIG.replace("n_omega = 10", "n_omega = 10\nprestress = true")
    assert len(plan_tasks(parse_config(stressed + "[nonaffinity]\npackings = 2\n"))) == \
        len(plan_tasks(parse_config(stressed)))


# ----------------------------------------------------------------------------- dos tasks and several sizes
#: Two sizes: 3 packings per pressure at N = 32, 2 at N = 64.
SIZES = CONFIG.replace("n_particles = 64", "n_particles = [32, 64]").replace(
    "packings_per_pressure = 3", "packings_per_pressure = [3, 2]")


def _without_sizes(tasks):
    """The tasks as one size's plan has them: no subdir, no size label."""
    return [dataclasses.replace(t, subdir="", labels={k: v for k, v in t.labels.items() if k != "n_particles"})
            for t in tasks]


def test_new_settings_leave_the_keys_of_a_study_with_modes_unchanged():
    # [dos] method and [modes] dense_limit only decide which tasks exist where modes are computed
    base = plan_tasks(parse_config(CONFIG))
    other = plan_tasks(parse_config(CONFIG + '[dos]\nmethod = "slicing"\n[modes]\ndense_limit = 64\n'))
    assert other == base


def test_dos_tasks_replace_modes_above_the_dense_limit_or_without_modes():
    base = plan_tasks(parse_config(CONFIG))
    for extra in ("[modes]\ndense_limit = 32\n", "[modes]\nenabled = false\n"):
        tasks = plan_tasks(parse_config(CONFIG + extra + '[dos]\nmethod = "slicing"\nn_bins = 20\n'))
        assert "modes" not in {t.kind for t in tasks}
        # the packing and response tasks are the same; each modes task became a dos task with its labels
        assert [t for t in tasks if t.kind != "dos"] == [t for t in base if t.kind != "modes"]
        assert [(t.labels, t.deps) for t in tasks if t.kind == "dos"] == \
            [(t.labels, t.deps) for t in base if t.kind == "modes"]
        dos = next(t for t in tasks if t.kind == "dos")
        assert dos.params == {"beta": dos.labels["beta"], "prestress": False, "s_min": 1e-7, "s_max": 10.0,
                              "n_bins": 20, "method": "slicing"}
    # D(s) not wanted: no modes, no dos tasks
    tasks = plan_tasks(parse_config(CONFIG + '[modes]\nenabled = false\n[analyses]\nrun = ["collapse"]\n'))
    assert {t.kind for t in tasks} == {"packing", "response"}
    # the dos parameters are part of the key
    a = plan_tasks(parse_config(CONFIG + "[modes]\nenabled = false\n"))
    b = plan_tasks(parse_config(CONFIG + "[modes]\nenabled = false\n[dos]\nn_bins = 61\n"))
    assert set(_keys(a, "dos").values()).isdisjoint(_keys(b, "dos").values())
    assert _keys(a, "response") == _keys(b, "response")


def test_several_sizes_are_the_union_of_their_studies():
    from pipeline.config import size_config

    cfg = parse_config(SIZES, "sizes.toml")
    tasks = plan_tasks(cfg)
    for n in (32, 64):
        mine = [t for t in tasks if t.labels["n_particles"] == n]
        assert {t.subdir for t in mine} == {f"N{n}"}
        assert all(t.relpath.startswith(f"N{n}/{t.kind}/") for t in mine)
        # the same tasks, keys and parameters as the size's own study (in another order)
        alone = plan_tasks(size_config(cfg, n))
        assert sorted(_without_sizes(mine), key=lambda t: t.key) == sorted(alone, key=lambda t: t.key)
    # a size's study does not depend on the other sizes
    single = plan_tasks(parse_config(SIZES.replace("[32, 64]", "[32]").replace("[3, 2]", "[3]")))
    assert {t.key for t in single} == {t.key for t in tasks if t.labels["n_particles"] == 32}
    assert len({t.key for t in tasks}) == len(tasks)


def test_several_sizes_queue_order():
    tasks = plan_tasks(parse_config(SIZES, "sizes.toml"))
    # every packing is followed by its dependents, and nothing reads a packing before it
    seen = set()
    for t in tasks:
        assert set(t.deps) <= seen or not t.deps
        seen.add(t.key)
    packings = [(t.labels["n_particles"], t.labels["packing"]) for t in tasks if t.kind == "packing"]
    # fraction of each size's ensemble done after each packing: 1/3, 1/2 (N = 64), 2/3, 1 (32), 1 (64)
    fractions = [(k + 1) / {32: 3, 64: 2}[n] for n, k in packings]
    assert fractions == sorted(fractions)
    assert [n for n, _ in packings] == [32, 32, 64, 64, 32, 32, 32, 32, 64, 64]
    # a run stopped after any packing has done about the same fraction at both sizes
    for stop in range(1, len(packings) + 1):
        done = {n: sum(1 for m, _ in packings[:stop] if m == n) / (2 * {32: 3, 64: 2}[n]) for n in (32, 64)}
        assert abs(done[32] - done[64]) <= 0.5


def test_dos_task_parameters_bind_to_dos_dataset():
    import inspect

    from pipeline.dos import dos_dataset

    tasks = plan_tasks(parse_config(SIZES.replace("seed = 5", "seed = 5\n[modes]\nenabled = false"), "s.toml"))
    dos = [t for t in tasks if t.kind == "dos"]
    assert len(dos) == len([t for t in tasks if t.kind == "response"])
    for t in dos:
        inspect.signature(dos_dataset).bind(None, **t.params)


@pytest.mark.parametrize("name", ["paper.toml", "quick.toml"])
def test_shipped_single_size_plans_do_not_depend_on_the_new_settings(name):
    # a running study resumes on these keys: the dos method and the dense limit (at or above N) change nothing
    from pathlib import Path

    text = (Path(__file__).resolve().parent.parent / "configs" / name).read_text()
    base = plan_tasks(parse_config(text, name))
    assert "dos" not in {t.kind for t in base} and {t.subdir for t in base} == {""}
    n = parse_config(text, name).ensemble.n_particles
    changed = text.replace("[dos]\n", '[dos]\nmethod = "slicing"\n').replace(
        '[modes]\nmethod = "dense"\n', f'[modes]\nmethod = "dense"\ndense_limit = {n}\n')
    assert changed != text
    assert plan_tasks(parse_config(changed, name)) == base


def test_slq_dos_tasks_draw_their_own_probes_and_carry_the_slq_settings():
    from pipeline.dos import SLQ_PROBES, SLQ_STEPS

    slq = '[modes]\nenabled = false\n[dos]\nmethod = "slq"\nn_bins = 20\n'
    tasks = [t for t in plan_tasks(parse_config(CONFIG + slq)) if t.kind == "dos"]
    seeds = [t.params["seed"] for t in tasks]
    # one seed per (pressure, packing, beta): no two tasks share their probes, none is the packing's own seed
    assert len(set(seeds)) == len(tasks) == 2 * 3 * 2 + 2 * 1
    packing_seeds = {t.params["seed"] for t in plan_tasks(parse_config(CONFIG)) if t.kind == "packing"}
    assert packing_seeds.isdisjoint(seeds)
    assert {(t.params["n_probe"], t.params["lanczos_steps"]) for t in tasks} == {(SLQ_PROBES, SLQ_STEPS)}
    # the seeds stay with their task when the study grows (another pressure, more packings)
    grown = CONFIG.replace("pressures = [1e-2, 1e-3]", "pressures = [1e-2, 1e-3, 1e-4]").replace(
        "packings_per_pressure = 3", "packings_per_pressure = 4")
    more = {tuple(t.labels.items()): t.params["seed"] for t in plan_tasks(parse_config(grown + slq))
            if t.kind == "dos"}
    for t in tasks:
        assert more[tuple(t.labels.items())] == t.params["seed"]
    # n_probe and lanczos_steps are the config's, and part of the key
    other = [t for t in plan_tasks(parse_config(CONFIG + slq + "n_probe = 8\nlanczos_steps = 40\n")) if t.kind == "dos"]
    assert {(t.params["n_probe"], t.params["lanczos_steps"]) for t in other} == {(8, 40)}
    assert {t.key for t in other}.isdisjoint(t.key for t in tasks)
    # the exact methods keep seed 0 and their keys (their counts do not depend on it)
    exact = [t for t in plan_tasks(parse_config(CONFIG + slq.replace('"slq"', '"slicing"'))) if t.kind == "dos"]
    assert all("seed" not in t.params and "n_probe" not in t.params for t in exact)


def test_slq_dos_task_runs_with_its_seed_and_settings(tmp_path, packing_factory):
    from pipeline.study import execute_task

    write_packing(packing_factory(64, 1e-2, seed=3), tmp_path / "p.nc")
    params = {"beta": 1.0, "prestress": False, "s_min": 1e-7, "s_max": 10.0, "n_bins": 8, "method": "slq",
              "seed": 11, "n_probe": 6, "lanczos_steps": 30}
    outs = []
    for seed in (11, 11, 12):
        out = tmp_path / f"d{len(outs)}.nc"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", JamrheoWarning)
            execute_task("dos", {**params, "seed": seed}, "k", str(out), (str(tmp_path / "p.nc"),))
        with xr.open_dataset(out) as ds:
            outs.append(ds.load())
    assert outs[0].attrs["seed"] == 11 and outs[0].attrs["slq_n_probe"] == 6
    assert outs[0].attrs["slq_lanczos_steps"] == 30
    np.testing.assert_array_equal(outs[0]["count"].values, outs[1]["count"].values)
    assert not np.array_equal(np.nan_to_num(outs[0]["count"].values), np.nan_to_num(outs[2]["count"].values))
