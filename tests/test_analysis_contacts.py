"""What counts as a contact (issue 23 item 4): Delta z under stricter contact rules, the weakest contacts."""

import numpy as np
import pytest

from pipeline.analysis.contacts import contact_threshold_sensitivity, delta_z_at_threshold, weak_contact_distribution
from pipeline.errors import JamrheoWarning
from pipeline.jamming import make_packing
from pipeline.packing import describe_packing


@pytest.fixture(scope="module")
def packings():
    return {p: [make_packing(64, p, seed=3, distribution="polydisperse")] for p in (1e-2, 1e-3)}


def test_the_datasets_rule_reproduces_describe_packing_and_stricter_rules_only_remove(packings):
    r = contact_threshold_sensitivity(packings)
    for a, p in enumerate(r.table["pressure"].values):
        ref = describe_packing(packings[p][0])["delta_z"]
        assert r.table["delta_z"].values[0, a] == pytest.approx(ref, abs=1e-12)
        overlap_rules = [i for i, rule in enumerate(r.rules) if rule.startswith("overlap")]
        dz = r.table["delta_z"].values[overlap_rules, a]
        assert np.all(np.diff(dz[np.isfinite(dz)]) <= 1e-12)        # a higher threshold never adds contacts
    assert r.largest_change.value >= 0
    # harmonic contacts: force > f <f> is overlap > f <delta>
    i_force = r.rules.index("force > 0.001 <f>")
    i_over = r.rules.index("overlap > 0.001 <delta>")
    assert np.array_equal(r.table["delta_z"].values[i_force], r.table["delta_z"].values[i_over])


def test_a_threshold_above_every_overlap_leaves_no_backbone(packings):
    pk = packings[1e-2][0]
    ov, gaps, mean = weak_contact_distribution(pk)
    assert np.all(ov > 0) and np.all(gaps > 0) and mean > 0
    assert np.all(np.diff(ov) >= 0) and np.all(np.diff(gaps) >= 0)
    from pipeline.packing import contact_state, validate_geometry
    st = contact_state(*validate_geometry(pk.position, pk.radius, pk.box_length))
    dz, n_prime = delta_z_at_threshold(st.i, st.j, st.overlap, 64, 10 * float(st.overlap.max()))
    assert n_prime == 0 and np.isnan(dz)
    # just below the smallest backbone overlap nothing changes
    dz0, _ = delta_z_at_threshold(st.i, st.j, st.overlap, 64, 0.0)
    dz1, _ = delta_z_at_threshold(st.i, st.j, st.overlap, 64, 0.999 * ov[0] * mean)
    assert dz1 == dz0


def test_a_sample_packing_of_another_plan_is_never_used_and_is_remade_from_the_task(tiny_study, tmp_path):
    """A committed sample made by an earlier plan (another protocol, seed) is stale without the task files.

    The sample of (N, p, index 0) made by a different seed carries another task key: with ``make=False``
    it is left out, with ``make=True`` it is replaced by the plan's own packing, which is the study's.
    """
    import shutil

    from pipeline.analysis.contacts import sample_packings, sample_path
    from pipeline.packing_io import read_packing, write_packing
    from pipeline.tasks import plan_tasks

    cfg, root, _ = tiny_study
    task = next(t for t in plan_tasks(cfg) if t.kind == "packing" and t.labels["packing"] == 0)
    study = tmp_path / "tiny"   # a checkout of the study: merged data and samples, no task files
    stale = make_packing(cfg.ensemble.n_particles, task.labels["pressure"], seed=12345)
    stale.meta.update(task_key="made-by-an-earlier-plan")
    path = sample_path(study, cfg.ensemble.n_particles, task.labels["pressure"])
    path.parent.mkdir(parents=True)
    write_packing(stale, path)

    with pytest.warns(JamrheoWarning, match="does not belong to task"):
        kept = sample_packings(cfg, tmp_path, make=False)
    assert task.labels["pressure"] not in kept.get(cfg.ensemble.n_particles, {})

    with pytest.warns(JamrheoWarning, match="does not belong to task"):
        made = sample_packings(cfg, tmp_path, make=True)[cfg.ensemble.n_particles][task.labels["pressure"]]
    own = read_packing(root / "tiny" / task.relpath)
    np.testing.assert_array_equal(made.position, own.position)
    assert read_packing(path).meta["task_key"] == task.key
    shutil.rmtree(study)


@pytest.fixture(scope="module")
def spheres():
    return {p: [make_packing(96, p, seed=1, dim=3)] for p in (1e-2, 1e-3)}


def test_spheres_are_counted_with_their_own_rattler_rule_and_z_c(spheres):
    """Spheres, d = 3 (issue 26): rattlers have < 4 contacts, Delta z = z - 6, as the packing's own record says."""
    import xarray as xr

    from pipeline.analysis.contacts import datasets_rule

    pressures = sorted(spheres, reverse=True)
    desc = [describe_packing(spheres[p][0]) for p in pressures]
    # the merged dataset's coords of packing 0: what the report compares each sample with
    ds = xr.Dataset(coords={"pressure": pressures, "packing": [0],
                            "delta_z": (("pressure", "packing"), [[d["delta_z"]] for d in desc]),
                            "phi": (("pressure", "packing"), [[d["phi"]] for d in desc])})
    r = contact_threshold_sensitivity(spheres, dataset=ds)
    assert r.dim == 3 and r.rule == datasets_rule(3) and "(< 4 contacts)" in r.rule
    assert r.as_summary()["rule"] == r.rule and "z - 6" in r.table["delta_z"].attrs["long_name"]
    assert all(r.matched.values()) and len(r.matched) == 2
    for a, p in enumerate(r.table["pressure"].values):
        pk = spheres[p][0]
        dz = r.table["delta_z"].values[:, a]
        # the datasets' rule is the packing's own Delta z = z - 2d over its non-rattlers
        assert dz[0] == pytest.approx(pk.meta["delta_z"], abs=1e-12)
        assert dz[0] == pytest.approx(pk.meta["z"] - 6, abs=1e-12)
        # every stricter rule only removes contacts: the variants lie at or below overlap > 0
        assert np.all(dz[np.isfinite(dz)] <= dz[0] + 1e-12)
        overlap_rules = [i for i, rule in enumerate(r.rules) if rule.startswith("overlap")]
        assert np.all(np.diff(dz[overlap_rules]) <= 1e-12)
        # harmonic spheres: force > f <f> is overlap > f <delta>
        assert dz[r.rules.index("force > 0.001 <f>")] == dz[r.rules.index("overlap > 0.001 <delta>")]


def test_the_sphere_count_differs_from_the_disk_rule_applied_to_spheres(spheres):
    """delta_z_at_threshold with dim = 3 peels particles with < 4 contacts; the disk rule would keep them."""
    from pipeline.packing import contact_state, validate_geometry

    pk = spheres[1e-3][0]
    st = contact_state(*validate_geometry(pk.position, pk.radius, pk.box_length, dim=3))
    dz3, n3 = delta_z_at_threshold(st.i, st.j, st.overlap, 96, 0.0, dim=3)
    assert n3 == 96 - pk.meta["n_rattlers"]
    assert dz3 == pytest.approx(pk.meta["delta_z"], abs=1e-12)
    dz2, n2 = delta_z_at_threshold(st.i, st.j, st.overlap, 96, 0.0)   # disks: z - 4, rattlers < 3 contacts
    assert n2 >= n3 and dz2 > dz3 + 1.5       # z - 4 against z - 6 on (nearly) the same backbone


def test_disks_keep_the_disk_rule_and_mixed_dimensions_are_refused(packings, spheres):
    from pipeline.analysis.contacts import ContactThresholds, datasets_rule
    from pipeline.errors import AnalysisError

    r = contact_threshold_sensitivity(packings)
    assert r.dim == 2 and r.rule == ContactThresholds.rule == datasets_rule(2) and "(< 3 contacts)" in r.rule
    assert "z - 4" in r.table["delta_z"].attrs["long_name"]
    with pytest.raises(AnalysisError, match="mix dimensions"):
        contact_threshold_sensitivity({1e-2: packings[1e-2], 1e-3: spheres[1e-3]})
